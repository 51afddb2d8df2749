//! GNSS aiding: quality checks, frozen-fix detection, lever arm, position and velocity
//! fusion with innovation gates, and the resets (PX4 EKF2 `gps_checks.cpp`,
//! `gps_control.cpp`, `gnss_height_control.cpp`).

use common::msg::GnssFix;
use nalgebra::Vector3;

use super::fuse::{self, ErrVec, HRow, BH, GP, POS, TH, VEL};
use super::{skew, Eskf, GnssMeas, Ratio, YawSource};
use crate::estimator::InputError;
use common::geo::CurvilinearNed as Origin;

impl Eskf {
    fn lever_arm(&self) -> Vector3<f64> {
        Vector3::new(
            self.params.antenna_x,
            self.params.antenna_y,
            self.params.antenna_z,
        )
    }

    /// PX4 EKF2 GNSS quality checks (`EKF2_GPS_CHECK`): 3-D fix, satellites, DOP,
    /// reported horizontal, vertical and speed accuracy.
    pub(super) fn gnss_quality_ok(&self, fix: &GnssFix) -> bool {
        let p = &self.params;
        let dop = fix.pdop.or(fix.hdop);
        fix.fix.is_3d()
            && f64::from(fix.num_sv) >= p.gnss_min_sats
            && dop.is_none_or(|d| d <= p.gnss_max_dop)
            && fix.hacc_m.is_some_and(|h| h <= p.gnss_max_hacc)
            && fix.vacc_m.is_none_or(|v| v <= p.gnss_max_vacc)
            && fix.sacc_mps.is_none_or(|s| s <= p.gnss_max_sacc)
    }

    pub(super) fn accept_gnss(&mut self, fix: &GnssFix) -> Result<(), InputError> {
        if !self.params.use_gnss {
            return Ok(());
        }
        let t = fix
            .t_us
            .saturating_sub((self.params.gnss_delay_s * 1e6) as u64);
        if let Some(last) = self.last_gnss_t {
            if t == last {
                self.counters.gnss_invalid += 1;
                self.mark_bad_input();
                return Err(InputError::Duplicate(t));
            }
            if t < last {
                self.counters.gnss_invalid += 1;
                self.mark_bad_input();
                return Err(InputError::TimeBackwards {
                    t_us: t,
                    last_us: last,
                });
            }
        }
        self.last_gnss_t = Some(t);
        let ok = self.gnss_quality_ok(fix);
        if ok {
            self.gnss_good_since.get_or_insert(t);
        } else {
            self.gnss_good_since = None;
            self.counters.gnss_quality += 1;
        }
        let settled = self
            .gnss_good_since
            .is_some_and(|t0| (t - t0) as f64 * 1e-6 >= self.params.gnss_check_time_s);
        if !self.aligned {
            return Ok(());
        }
        if t + 1_000_000 < self.t_filter_us {
            // Older than anything the horizon can still use.
            self.counters.gnss_late += 1;
            return Ok(());
        }
        if t < self.t_filter_us {
            self.counters.gnss_late += 1;
        }
        let p = &self.params;
        let m = GnssMeas {
            t_us: t,
            lat_deg: fix.lat_deg,
            lon_deg: fix.lon_deg,
            h_m: fix.height_ellipsoid_m,
            vel_ne: match (fix.vel_n_mps, fix.vel_e_mps) {
                (Some(n), Some(e)) => Some([n, e]),
                _ => None,
            },
            vel_d: fix.vel_d_mps,
            hacc: fix
                .hacc_m
                .unwrap_or(p.gnss_max_hacc)
                .max(p.gnss_pos_noise_min),
            vacc: fix
                .vacc_m
                .unwrap_or(2.0 * fix.hacc_m.unwrap_or(p.gnss_max_hacc))
                .max(p.gnss_hgt_noise_min),
            sacc: fix.sacc_mps.unwrap_or(0.5).max(p.gnss_vel_noise_min),
            usable: ok && settled,
        };
        if self.gnss_buf.push(m) {
            self.counters.buffer_overflow += 1;
        }
        Ok(())
    }

    /// Covariance of position, GNSS error and barometer offset after the state was
    /// reset to a fix (`p̂ = z − R l`, `ê_g = 0`, `b̂_h` shifted to keep the barometer's
    /// height). With `z = p + e_g + w` the errors are `p̃ = e_g + w`, `ẽ_g = −e_g`, so
    /// per axis `P_pp = σ_gm² + σ_w²`, `P_pe = −σ_gm²`, `P_ee = σ_gm²` (σ_w² what the
    /// reported accuracy leaves after the correlated part, as in the fusion). The
    /// barometer (`z_b = −p_D + b_h`, `fuse_baro`) kept its height, so
    /// `b̃_h = p̃_D + ε` with `ε` the barometer's noise: `P_bb = P_DD + σ_b²`,
    /// `P_bD = P_DD`, `P_be = P_De`. Leaving `p` and `e_g` uncorrelated instead would
    /// tell the next fixes that their sum is uncertain by √2·σ and shrink σ_p to
    /// σ/√2 — an over-confident position (see EQUATIONS.md §11).
    fn reset_pos_cov(&mut self, m: &GnssMeas) {
        let pr = &self.params;
        let gm = [pr.gnss_gm_h_sd, pr.gnss_gm_h_sd, pr.gnss_gm_v_sd].map(|s| s.max(0.01).powi(2));
        let acc = [m.hacc, m.hacc, m.vacc];
        let wmin = [
            pr.gnss_pos_noise_min,
            pr.gnss_pos_noise_min,
            pr.gnss_hgt_noise_min,
        ];
        let baro = pr.baro_noise.powi(2);
        fuse::reset_block(&mut self.p, POS, 3, 0.0);
        fuse::reset_block(&mut self.p, GP, 3, 0.0);
        fuse::reset_block(&mut self.p, BH, 1, 0.0);
        for k in 0..3 {
            let white = (acc[k].powi(2) - gm[k]).max(wmin[k].powi(2));
            let ppp = gm[k] + white;
            self.p[(POS + k, POS + k)] = ppp;
            self.p[(GP + k, GP + k)] = gm[k];
            self.p[(POS + k, GP + k)] = -gm[k];
            self.p[(GP + k, POS + k)] = -gm[k];
        }
        let pdd = self.p[(POS + 2, POS + 2)];
        self.p[(BH, BH)] = pdd + baro;
        self.p[(BH, POS + 2)] = pdd;
        self.p[(POS + 2, BH)] = pdd;
        self.p[(BH, GP + 2)] = -gm[2];
        self.p[(GP + 2, BH)] = -gm[2];
    }

    /// Reset position (and velocity if given) to a GNSS fix; the barometer offset is
    /// shifted so that the barometer stays consistent with the new height.
    fn reset_to_gnss(&mut self, m: &GnssMeas, vel: Option<Vector3<f64>>) {
        let z = Vector3::from(self.origin.to_ned(m.lat_deg, m.lon_deg, m.h_m));
        let rl = self.x.q * self.lever_arm();
        let old_h = self.origin.h0_m() - self.x.p.z;
        self.x.p = z - rl;
        let new_h = self.origin.h0_m() - self.x.p.z;
        self.x.bh += old_h - new_h;
        self.x.eg = Vector3::zeros();
        self.reset_pos_cov(m);
        self.resets.pos_ne = self.resets.pos_ne.wrapping_add(1);
        self.resets.pos_d = self.resets.pos_d.wrapping_add(1);
        if let Some(v) = vel {
            self.x.v.x = v.x;
            self.x.v.y = v.y;
            fuse::reset_block(&mut self.p, VEL, 2, m.sacc * m.sacc);
            self.resets.vel_ne = self.resets.vel_ne.wrapping_add(1);
            if m.vel_d.is_some() {
                self.x.v.z = v.z;
                fuse::reset_block(&mut self.p, VEL + 2, 1, m.sacc * m.sacc);
                self.resets.vel_d = self.resets.vel_d.wrapping_add(1);
            }
            self.t_gnss_vel_fused = Some(m.t_us);
        }
        self.t_gnss_pos_fused = Some(m.t_us);
        self.ever_gnss_aided = true;
        self.pos_reject_since = None;
        self.vel_reject_since = None;
        self.dirty = true;
    }

    /// Fuse one GNSS fix at its time of validity (the filter is at that time).
    pub(super) fn fuse_gnss(&mut self, m: &GnssMeas) {
        if !m.usable {
            return;
        }
        // Frozen receiver output: the same position and velocity again while moving
        // (or for ten fixes in a row).
        let frozen = self.gnss_prev.is_some_and(|p| {
            p.lat_deg == m.lat_deg
                && p.lon_deg == m.lon_deg
                && p.h_m == m.h_m
                && p.vel_ne == m.vel_ne
                && p.vel_d == m.vel_d
        });
        self.gnss_prev = Some(*m);
        self.frozen_run = if frozen { self.frozen_run + 1 } else { 0 };
        let moving = self.x.v.xy().norm() > 1.0;
        if self.frozen_run > 0 && (moving || self.frozen_run >= 10) {
            self.counters.gnss_frozen += 1;
            self.t_gnss_rejected = Some(m.t_us);
            return;
        }
        let vel = m
            .vel_ne
            .map(|ne| Vector3::new(ne[0], ne[1], m.vel_d.unwrap_or(self.x.v.z)));
        if !self.origin_set {
            let h_old = self.origin.h0_m() - self.x.p.z;
            self.origin = Origin::new(m.lat_deg, m.lon_deg, m.h_m);
            self.origin_set = true;
            // Height re-expressed about the new origin before the reset shifts it.
            self.x.p.z = self.origin.h0_m() - h_old;
            self.update_env();
        }
        if self.yaw_source == YawSource::None {
            // In-flight heading alignment from the GNSS velocity direction (course).
            if let Some(v) = vel {
                if v.xy().norm() >= self.params.gnss_yaw_min_speed {
                    self.reset_yaw(v.y.atan2(v.x), 15f64.to_radians());
                    self.yaw_source = YawSource::Gnss;
                    self.reset_to_gnss(m, Some(v));
                    self.need_gnss_reset = false;
                }
            }
            return;
        }
        if self.need_gnss_reset {
            self.reset_to_gnss(m, vel);
            self.need_gnss_reset = false;
            return;
        }

        let r = self.x.q.to_rotation_matrix().into_inner();
        let l = self.lever_arm();
        let rl = r * l;
        let vl = r * self.filter_rate.cross(&l);
        let z = Vector3::from(self.origin.to_ned(m.lat_deg, m.lon_deg, m.h_m));
        // z = p + R l + e_g + white; the white part is what the reported accuracy
        // leaves after the correlated part.
        let nu_p = z - (self.x.p + rl + self.x.eg);
        let pr = &self.params;
        let wh = (m.hacc.powi(2) - pr.gnss_gm_h_sd.powi(2)).max(pr.gnss_pos_noise_min.powi(2));
        let wv = (m.vacc.powi(2) - pr.gnss_gm_v_sd.powi(2)).max(pr.gnss_hgt_noise_min.powi(2));
        let r_p = [wh, wh, wv];
        // p_ant = p + q{δθ} R l ≈ p + R l − [R l]× δθ.
        let h_th_p = -skew(&rl);
        let h_th_v = -skew(&vl);
        let row = |base: usize, i: usize, hth: &nalgebra::Matrix3<f64>| {
            let mut h = HRow::new();
            h.push(base + i, 1.0);
            if base == POS {
                h.push(GP + i, 1.0);
            }
            for j in 0..3 {
                h.push(TH + j, hth[(i, j)]);
            }
            h
        };
        let mut rat_p = [0.0; 3];
        for (i, rp) in rat_p.iter_mut().enumerate() {
            let h = row(POS, i, &h_th_p);
            let s = fuse::innovation_variance(&self.p, &h, r_p[i]);
            *rp = fuse::test_ratio(nu_p[i], s, self.params.gnss_pos_gate);
        }
        let ratio_h = rat_p[0].max(rat_p[1]);
        let ratio_d = rat_p[2];
        let n_vel = match (vel, m.vel_d) {
            (None, _) => 0,
            (Some(_), None) => 2,
            (Some(_), Some(_)) => 3,
        };
        let mut nu_v = Vector3::zeros();
        let mut ratio_v = 0.0f64;
        // One reported speed accuracy for every axis (PX4 EKF2 `gps_control.cpp`
        // inflates the vertical by 1.5²; on the simulator's receiver, whose vertical
        // error is 1.5× the horizontal, that made the velocity worse: 0.0499 → 0.0536
        // m/s RMS over 40 circuits, EQUATIONS.md §11).
        let vel_var = m.sacc * m.sacc;
        if let Some(v) = vel {
            nu_v = v - (self.x.v + vl);
            for i in 0..n_vel {
                let h = row(VEL, i, &h_th_v);
                let s = fuse::innovation_variance(&self.p, &h, vel_var);
                ratio_v = ratio_v.max(fuse::test_ratio(nu_v[i], s, self.params.gnss_vel_gate));
            }
            self.set_ratio(Ratio::GnssVel, ratio_v, m.t_us);
        }
        self.set_ratio(Ratio::GnssPos, ratio_h, m.t_us);
        if !self.params.use_baro {
            self.set_ratio(Ratio::Height, ratio_d, m.t_us);
        }
        let pos_ok = ratio_h < 1.0;
        let hgt_ok = ratio_d < 1.0;
        let vel_ok = n_vel > 0 && ratio_v < 1.0;
        let timeout = self.params.gnss_reset_timeout_s;
        if !pos_ok {
            self.counters.gnss_pos_gate += 1;
            self.t_gnss_rejected = Some(m.t_us);
            let since = *self.pos_reject_since.get_or_insert(m.t_us);
            if (m.t_us - since) as f64 * 1e-6 > timeout {
                // Persistently inconsistent: trust GNSS again (PX4 EKF2 reset on timeout).
                self.reset_to_gnss(m, if vel_ok { None } else { vel });
                return;
            }
        } else {
            self.pos_reject_since = None;
        }
        if n_vel > 0 && !vel_ok {
            self.counters.gnss_vel_gate += 1;
            self.t_gnss_rejected = Some(m.t_us);
            let since = *self.vel_reject_since.get_or_insert(m.t_us);
            if (m.t_us - since) as f64 * 1e-6 > timeout {
                if let Some(v) = vel {
                    self.x.v = v;
                    fuse::reset_block(&mut self.p, VEL, 3, vel_var);
                    self.resets.vel_ne = self.resets.vel_ne.wrapping_add(1);
                    self.resets.vel_d = self.resets.vel_d.wrapping_add(1);
                    self.vel_reject_since = None;
                    self.dirty = true;
                }
                return;
            }
        } else {
            self.vel_reject_since = None;
        }
        let mut dx = ErrVec::zeros();
        if vel_ok {
            for i in 0..n_vel {
                let h = row(VEL, i, &h_th_v);
                fuse::fuse_scalar(&mut self.p, &mut dx, &h, nu_v[i], vel_var);
            }
            self.t_gnss_vel_fused = Some(m.t_us);
        }
        if pos_ok {
            for i in 0..2 {
                let h = row(POS, i, &h_th_p);
                fuse::fuse_scalar(&mut self.p, &mut dx, &h, nu_p[i], r_p[i]);
            }
            self.t_gnss_pos_fused = Some(m.t_us);
        }
        if hgt_ok {
            let h = row(POS, 2, &h_th_p);
            fuse::fuse_scalar(&mut self.p, &mut dx, &h, nu_p[2], r_p[2]);
        }
        if vel_ok || pos_ok || hgt_ok {
            self.ever_gnss_aided = true;
            self.inject(&dx);
        }
    }
}
