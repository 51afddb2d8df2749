//! GNSS aiding: quality checks, frozen-fix detection, lever arm, position and velocity
//! fusion with innovation gates, and the resets (PX4 EKF2 `gps_checks.cpp`,
//! `gps_control.cpp`, `gnss_height_control.cpp`).

use common::msg::{FixType, GnssFix};
use nalgebra::Vector3;

use super::fuse::{self, ErrVec, HRow, BH, GP, LT, POS, TH, VEL};
use super::{skew, Eskf, GnssMeas, Ratio, YawSource};
use crate::estimator::InputError;
use common::geo::CurvilinearNed as Origin;

/// Horizontal speed under which a fix reports the vehicle at rest, m/s (a receiver's
/// speed noise at rest is a few cm/s).
pub(super) const REST_SPEED_MPS: f64 = crate::estimator::rest::SPEED_MPS;

/// Why a fix was not used (counted in [`crate::estimator::GnssRefusals`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Refusal {
    Invalid,
    No3dFix,
    FewSatellites,
    Dop,
    Hacc,
    Vacc,
    Sacc,
    Settling,
    BeforeAlignment,
    Frozen,
    TooLate,
    PosGate,
    VelGate,
}

/// Accuracies (1σ horizontal position m, vertical position m, velocity m/s) assumed for
/// a fix whose receiver reports none, by fix type: a single-point consumer receiver
/// under open sky (u-blox M8/M9 class: 2.5 m CEP-like 1σ, vertical 1.6× horizontal,
/// 0.5 m/s as NMEA-only receivers smooth their Doppler speed), SBAS/DGNSS, RTK float
/// and RTK fixed. Refined from the innovations while the fixes arrive
/// ([`AccAdapt`], `EQUATIONS.md` §15).
pub(super) fn default_accuracy(fix: FixType) -> (f64, f64, f64) {
    match fix {
        FixType::Dgnss => (1.0, 1.6, 0.3),
        FixType::RtkFloat => (0.5, 0.8, 0.2),
        FixType::RtkFixed => (0.05, 0.1, 0.1),
        _ => (2.5, 4.0, 0.5),
    }
}

/// Covariance matching of the GNSS measurement noise (Mehra 1972, *Approaches to
/// adaptive filtering*, IEEE TAC 17(5); Mohamed & Schwarz 1999, *Adaptive Kalman
/// filtering for INS/GPS*, J. Geodesy 73, eq. 19): `R̂ = E[ν²] − H P Hᵀ` over the recent
/// innovations, per channel (horizontal position white part, vertical position white
/// part, velocity), used only for fixes whose receiver did not report the accuracy.
/// Before [`AccAdapt::MIN_N`] samples, and as a floor/ceiling afterwards, the default
/// of the fix type bounds it: `R̂ ∈ [(¼ d)², (3 d)²]`.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct AccAdapt {
    /// Running means of `ν² − HPHᵀ`: horizontal white, vertical white, velocity.
    r: [f64; 3],
    n: [u32; 3],
}

impl AccAdapt {
    const MIN_N: u32 = 20;
    /// Length of the running mean, samples.
    const WINDOW: u32 = 200;

    fn update(&mut self, ch: usize, nu: f64, hph: f64) {
        self.n[ch] = self.n[ch].saturating_add(1);
        let a = 1.0 / f64::from(self.n[ch].min(Self::WINDOW));
        self.r[ch] += (nu * nu - hph - self.r[ch]) * a;
    }

    fn white(&self, ch: usize, default_white_sd: f64) -> f64 {
        let d2 = default_white_sd * default_white_sd;
        if self.n[ch] < Self::MIN_N {
            d2
        } else {
            self.r[ch].clamp(d2 / 16.0, 9.0 * d2)
        }
    }

    /// Horizontal accuracy (total, white and correlated) for a default `d`, m.
    pub(super) fn hacc(&self, d: f64, p: &super::EskfParams) -> f64 {
        let gm = p.gnss_gm_h_sd * p.gnss_gm_h_sd;
        let w = (d * d - gm).max(p.gnss_pos_noise_min.powi(2));
        (self.white(0, w.sqrt()) + gm).sqrt()
    }

    /// Vertical accuracy for a default `d`, m.
    pub(super) fn vacc(&self, d: f64, p: &super::EskfParams) -> f64 {
        let gm = p.gnss_gm_v_sd * p.gnss_gm_v_sd;
        let w = (d * d - gm).max(p.gnss_hgt_noise_min.powi(2));
        (self.white(1, w.sqrt()) + gm).sqrt()
    }

    /// Velocity accuracy for a default `d`, m/s.
    pub(super) fn sacc(&self, d: f64) -> f64 {
        self.white(2, d).sqrt()
    }
}

impl Eskf {
    fn lever_arm(&self) -> Vector3<f64> {
        Vector3::new(
            self.params.antenna_x,
            self.params.antenna_y,
            self.params.antenna_z,
        )
    }

    /// PX4 EKF2 GNSS quality checks (`EKF2_GPS_CHECK`): 3-D fix, satellites, DOP,
    /// reported horizontal, vertical and speed accuracy. A check whose input the
    /// receiver did not report is skipped (no satellite count: `num_sv` 0 with a 3-D
    /// fix, which no receiver computes; no DOP; no accuracy — a default per fix type is
    /// assumed instead, [`default_accuracy`]). `Err` names the first failed check.
    pub(super) fn gnss_quality(&self, fix: &GnssFix) -> Result<(), Refusal> {
        let p = &self.params;
        let dop = fix.pdop.or(fix.hdop);
        if !fix.fix.is_3d() {
            return Err(Refusal::No3dFix);
        }
        if fix.num_sv != 0 && f64::from(fix.num_sv) < p.gnss_min_sats {
            return Err(Refusal::FewSatellites);
        }
        if dop.is_some_and(|d| d > p.gnss_max_dop) {
            return Err(Refusal::Dop);
        }
        if fix.hacc_m.is_some_and(|h| h > p.gnss_max_hacc) {
            return Err(Refusal::Hacc);
        }
        if fix.vacc_m.is_some_and(|v| v > p.gnss_max_vacc) {
            return Err(Refusal::Vacc);
        }
        if fix.sacc_mps.is_some_and(|s| s > p.gnss_max_sacc) {
            return Err(Refusal::Sacc);
        }
        Ok(())
    }

    /// Count a refused fix under its reason.
    pub(super) fn refuse(&mut self, why: Refusal) {
        let r = &mut self.gnss_report.refused;
        let c = match why {
            Refusal::Invalid => &mut r.invalid,
            Refusal::No3dFix => &mut r.no_3d_fix,
            Refusal::FewSatellites => &mut r.few_satellites,
            Refusal::Dop => &mut r.dop,
            Refusal::Hacc => &mut r.hacc,
            Refusal::Vacc => &mut r.vacc,
            Refusal::Sacc => &mut r.sacc,
            Refusal::Settling => &mut r.settling,
            Refusal::BeforeAlignment => &mut r.before_alignment,
            Refusal::Frozen => &mut r.frozen,
            Refusal::TooLate => &mut r.too_late,
            Refusal::PosGate => &mut r.pos_gate,
            Refusal::VelGate => &mut r.vel_gate,
        };
        *c = c.saturating_add(1);
    }

    /// One fix updated the state.
    fn count_used(&mut self, t_us: u64) {
        self.gnss_report.used = self.gnss_report.used.saturating_add(1);
        if self.gnss_report.first_use_after_s.is_none() {
            if let Some(t0) = self.first_good_gnss_t {
                self.gnss_report.first_use_after_s = Some(t_us.saturating_sub(t0) as f64 * 1e-6);
            }
        }
    }

    /// Feed the on-line latency fit (`crate::latency`) and adopt its estimate when it
    /// differs from the latency in use by 20 ms or more (`gnss_delay_auto`).
    fn update_latency(&mut self, fix: &GnssFix) {
        // A velocity derived from the positions is half a second old by construction:
        // the fit would take its lag for latency.
        let (Some(vn), Some(ve), true) = (fix.vel_n_mps, fix.vel_e_mps, self.gnss_vel_lag_s == 0.0)
        else {
            return;
        };
        self.latency.gnss(fix.t_us, [vn, ve]);
        if !self.params.gnss_delay_auto {
            return;
        }
        let used = self.gnss_delay();
        if let Some(l) = self.latency.estimate() {
            let l = l.clamp(0.0, crate::latency::MAX_APPLIED_S);
            if (l - (used + self.x.lat)).abs() >= 0.02 {
                // The fit's latency as a measurement of the latency state (σ 20 ms,
                // twice the fit's agreement window), once per change.
                let mut dx = ErrVec::zeros();
                let h = HRow::unit(LT, 1.0);
                fuse::fuse_scalar(&mut self.p, &mut dx, &h, l - used - self.x.lat, 0.02 * 0.02);
                self.inject(&dx);
                self.move_horizon(l);
                return;
            }
        }
        // The filter's own latency estimate, once it is known to 30 ms. A latency beyond
        // the clamp stays in the state (the horizon cannot go there, and moving it by
        // nothing is no change).
        let sd = self.p[(LT, LT)].max(0.0).sqrt();
        if sd < 0.03 && self.x.lat.abs() >= 0.02 {
            let l = (used + self.x.lat).clamp(0.0, crate::latency::MAX_APPLIED_S);
            if (l - used).abs() >= 0.02 {
                self.move_horizon(l);
            }
        }
    }

    /// Fuse the fixes at the latency `l` from now on: the state's part beyond it
    /// shrinks by as much (`δL ← δL − (l − L)`).
    fn move_horizon(&mut self, l: f64) {
        self.x.lat -= l - self.gnss_delay();
        self.gnss_delay_fit_s = Some(l);
        self.counters.gnss_delay_changes += 1;
    }

    pub(super) fn accept_gnss(&mut self, fix: &GnssFix) -> Result<(), InputError> {
        if !self.params.use_gnss {
            return Ok(());
        }
        self.gnss_report.fed = self.gnss_report.fed.saturating_add(1);
        if let Some(last) = self.last_gnss_stamp {
            if fix.t_us == last {
                self.refuse(Refusal::Invalid);
                self.counters.gnss_invalid += 1;
                self.mark_bad_input();
                return Err(InputError::Duplicate(fix.t_us));
            }
            if fix.t_us < last {
                self.refuse(Refusal::Invalid);
                self.counters.gnss_invalid += 1;
                self.mark_bad_input();
                return Err(InputError::TimeBackwards {
                    t_us: fix.t_us,
                    last_us: last,
                });
            }
        }
        if let Some(dt) = self
            .last_gnss_stamp
            .map(|last| fix.t_us.saturating_sub(last))
            .filter(|dt| *dt <= 2_500_000)
        {
            // The receiver's fix interval (longer: an outage, not a rate).
            self.gnss_interval_us = if self.gnss_interval_us == 0 {
                dt
            } else {
                (self.gnss_interval_us * 7 + dt) / 8
            };
        }
        self.last_gnss_stamp = Some(fix.t_us);
        if fix.utc.is_some() {
            self.last_utc = fix.utc;
        }
        // A receiver that reports no velocity: one from its positions, valid `lag_s`
        // before the fix (EQUATIONS.md §15).
        let (derived, lag_s) = self.vel_from_pos.fill(fix, self.params.gnss_max_sacc);
        if lag_s > 0.0 {
            self.gnss_report.vel_derived = self.gnss_report.vel_derived.saturating_add(1);
        }
        self.gnss_vel_lag_s = lag_s;
        let fix = &derived;
        self.update_latency(fix);
        // Time of validity; a latency that grew since the last fix must not put this
        // one before it.
        let t = fix.t_us.saturating_sub((self.gnss_delay() * 1e6) as u64);
        let t = self.last_gnss_t.map_or(t, |last| t.max(last + 1));
        self.last_gnss_t = Some(t);
        let quality = self.gnss_quality(fix);
        if quality.is_ok() {
            self.gnss_good_since.get_or_insert(t);
            self.first_good_gnss_t.get_or_insert(t);
            // Motion seen while the alignment window fills (settled or not: only the
            // velocity's size and turn are used, EQUATIONS.md §5).
            if !self.aligned {
                if let (Some(n), Some(e)) = (fix.vel_n_mps, fix.vel_e_mps) {
                    let sacc = fix.sacc_mps.unwrap_or(default_accuracy(fix.fix).2);
                    self.align.add_gnss(t, [n, e], sacc);
                }
            }
        } else {
            self.gnss_good_since = None;
            self.counters.gnss_quality += 1;
        }
        let settled = self
            .gnss_good_since
            .is_some_and(|t0| (t - t0) as f64 * 1e-6 >= self.params.gnss_check_time_s);
        if fix.num_sv == 0 {
            self.gnss_report.nsv_unknown += 1;
        }
        if fix.hacc_m.is_none() {
            self.gnss_report.hacc_unknown += 1;
        }
        if fix.vel_d_mps.is_none() {
            self.gnss_report.vd_unknown += 1;
        }
        if let Err(why) = quality {
            self.refuse(why);
            return Ok(());
        }
        if !settled {
            self.refuse(Refusal::Settling);
            return Ok(());
        }
        if !self.aligned {
            self.refuse(Refusal::BeforeAlignment);
            return Ok(());
        }
        if t + 1_000_000 < self.t_filter_us {
            // Older than anything the horizon can still use.
            self.counters.gnss_late += 1;
            self.refuse(Refusal::TooLate);
            return Ok(());
        }
        if t < self.t_filter_us {
            self.counters.gnss_late += 1;
        }
        let (dh, dv, ds) = default_accuracy(fix.fix);
        let a = &self.acc_adapt;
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
                .unwrap_or_else(|| a.hacc(dh, &self.params))
                .max(self.params.gnss_pos_noise_min),
            vacc: fix
                .vacc_m
                .unwrap_or_else(|| a.vacc(dv, &self.params))
                .max(self.params.gnss_hgt_noise_min),
            sacc: fix
                .sacc_mps
                .unwrap_or_else(|| a.sacc(ds))
                .max(self.params.gnss_vel_noise_min),
            hacc_known: fix.hacc_m.is_some(),
            vacc_known: fix.vacc_m.is_some(),
            sacc_known: fix.sacc_mps.is_some(),
            vel_lag_s: self.gnss_vel_lag_s,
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
    /// `counted`: a reset of the state (counted in [`common::msg::ResetCounters`]), not
    /// the position hold while the heading is unknown.
    fn reset_to_gnss(&mut self, m: &GnssMeas, vel: Option<Vector3<f64>>, counted: bool) {
        let z = Vector3::from(self.origin.to_ned(m.lat_deg, m.lon_deg, m.h_m));
        let rl = self.x.q * self.lever_arm();
        let old_h = self.origin.h0_m() - self.x.p.z;
        self.x.p = z - rl;
        let new_h = self.origin.h0_m() - self.x.p.z;
        self.x.bh += old_h - new_h;
        self.x.eg = Vector3::zeros();
        self.reset_pos_cov(m);
        let k = u16::from(counted);
        self.resets.pos_ne = self.resets.pos_ne.wrapping_add(k);
        self.resets.pos_d = self.resets.pos_d.wrapping_add(k);
        if let Some(v) = vel {
            self.x.v.x = v.x;
            self.x.v.y = v.y;
            fuse::reset_block(&mut self.p, VEL, 2, m.sacc * m.sacc);
            self.resets.vel_ne = self.resets.vel_ne.wrapping_add(k);
            if m.vel_d.is_some() {
                self.x.v.z = v.z;
                fuse::reset_block(&mut self.p, VEL + 2, 1, m.sacc * m.sacc);
                self.resets.vel_d = self.resets.vel_d.wrapping_add(k);
            }
            self.t_gnss_vel_fused = Some(m.t_us);
        }
        self.t_gnss_pos_fused = Some(m.t_us);
        self.ever_gnss_aided = true;
        self.pos_reject_since = None;
        self.vel_reject_since = None;
        self.dirty = true;
    }

    /// Heading from the GNSS velocity while the heading is unknown (no magnetometer):
    /// the yaw estimator bank once its spread is small (`EQUATIONS.md` §14), else — after
    /// `gnss_yaw_course_s` of steady motion above `gnss_yaw_min_speed` without a
    /// converged bank (a straight run gives it nothing to see) — the course over
    /// ground, with a σ that covers a fixed-wing's crab angle.
    /// The yaw estimator bank's heading and its 1σ (rad), when it is confident
    /// (`gsf_yaw_max_sd_deg`) and the vehicle moves at `gsf_min_speed` or more: at rest
    /// the bank has nothing to see, its weights follow the velocity drift of its
    /// references' tilt errors (raw gyro biases), and a "converged" yaw there is noise
    /// (EKF2 runs its yaw reset only in flight).
    fn gsf_heading(&self, speed: f64) -> Option<(f64, f64)> {
        if speed < self.params.gsf_min_speed {
            return None;
        }
        let (yaw, var) = self.gsf.yaw()?;
        let sd = var.sqrt();
        (sd < self.params.gsf_yaw_max_sd_deg.to_radians()).then_some((yaw, sd))
    }

    fn gnss_yaw_alignment(&mut self, m: &GnssMeas, v: &Vector3<f64>) -> bool {
        let speed = v.xy().norm();
        if speed >= self.params.gnss_yaw_min_speed {
            self.moving_since.get_or_insert(m.t_us);
        } else {
            self.moving_since = None;
        }
        if let Some((yaw, sd)) = self.gsf_heading(speed) {
            if !self.static_aligned && !self.rest_confirmed {
                // Levelled in motion (a turn tilts the mean specific force): the bank's
                // references have levelled with the centripetal part removed since; take
                // their tilt with a σ that covers their residual.
                if let Some((roll, pitch)) = self.gsf.tilt() {
                    self.reset_tilt(roll, pitch, 3f64.to_radians());
                }
            }
            self.reset_yaw(yaw, sd.max(2f64.to_radians()));
            self.yaw_source = YawSource::Gnss;
            self.gsf_resets = self.gsf_resets.saturating_add(1);
            return true;
        }
        let steady = self
            .moving_since
            .is_some_and(|t0| (m.t_us - t0) as f64 * 1e-6 >= self.params.gnss_yaw_course_s);
        if steady {
            self.reset_yaw(v.y.atan2(v.x), 20f64.to_radians());
            self.yaw_source = YawSource::Gnss;
            return true;
        }
        false
    }

    /// Fuse one GNSS fix at its time of validity (the filter is at that time).
    pub(super) fn fuse_gnss(&mut self, m: &GnssMeas) {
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
            self.refuse(Refusal::Frozen);
            self.t_gnss_rejected = Some(m.t_us);
            return;
        }
        // Unknown vertical velocity: horizontal only (the vertical state is kept).
        let vel = m
            .vel_ne
            .map(|ne| Vector3::new(ne[0], ne[1], m.vel_d.unwrap_or(self.x.v.z)));
        if let Some(v) = vel {
            if self.gsf.is_running() {
                self.gsf.fuse_velocity(m.t_us, &v, m.sacc, m.vel_lag_s);
            }
            // Straight and level unaccelerated flight looks like rest to the IMU alone:
            // a receiver reporting motion ends the static assumption (no zero-velocity
            // updates against a 50 m/s fix, tilt re-levelled from the yaw bank).
            if self.static_aligned && v.xy().norm() < REST_SPEED_MPS {
                self.rest_confirmed = true;
            }
            if self.static_aligned && v.xy().norm() > 2.0 + 3.0 * m.sacc {
                self.static_aligned = false;
            }
        }
        if !self.origin_set {
            let h_old = self.origin.h0_m() - self.x.p.z;
            self.origin = Origin::new(m.lat_deg, m.lon_deg, m.h_m);
            self.origin_set = true;
            // Height re-expressed about the new origin before the reset shifts it.
            self.x.p.z = self.origin.h0_m() - h_old;
            self.update_env();
            self.apply_model_declination(m.lat_deg, m.lon_deg, m.h_m);
            if self.params.use_mag {
                self.check_mag_strength(m.lat_deg, m.lon_deg, m.h_m);
            }
        }
        if self.yaw_source == YawSource::None {
            let aligned = vel.is_some_and(|v| self.gnss_yaw_alignment(m, &v));
            // Heading aligned now: position and velocity reset to the fix (counted);
            // still unknown: position and velocity held at the fix (the state follows
            // the receiver with its σ, the attitude is left alone). At a rest the
            // receiver confirms, the velocity is the zero-velocity update's: a reset at
            // every fix cut the velocity's correlation with the tilt and the gyro bias,
            // through which the update levels the filter, and the PX4 SITL log standing
            // without its magnetometer drifted in roll by 0.06 °/s (1.8° in 30 s).
            let zupt_rest = !aligned
                && self.static_aligned
                && self.still_held()
                && self.x.v.xy().norm() < REST_SPEED_MPS
                && vel.is_some_and(|v| v.xy().norm() < REST_SPEED_MPS);
            if zupt_rest {
                self.reset_to_gnss(m, None, false);
                self.t_gnss_vel_fused = Some(m.t_us);
            } else {
                self.reset_to_gnss(m, vel, aligned);
            }
            self.need_gnss_reset = false;
            self.count_used(m.t_us);
            return;
        }
        if self.need_gnss_reset {
            self.reset_to_gnss(m, vel, true);
            self.need_gnss_reset = false;
            self.count_used(m.t_us);
            return;
        }

        let r = self.x.q.to_rotation_matrix().into_inner();
        let l = self.lever_arm();
        let rl = r * l;
        let vl = r * self.filter_rate.cross(&l);
        let z = Vector3::from(self.origin.to_ned(m.lat_deg, m.lon_deg, m.h_m));
        // z = p + R l + e_g − v δL + white; the white part is what the reported
        // accuracy leaves after the correlated part. A fix valid `δL` before the horizon
        // (the latency state, EQUATIONS.md §16): `z_p = p(t − δL) ≈ p − v δL`,
        // `z_v ≈ v − a δL`.
        let v_ant = self.x.v + vl;
        let a_n = self.filter_accel_n;
        let lat = self.x.lat;
        let nu_p = z - (self.x.p + rl + self.x.eg - v_ant * lat);
        let pr = &self.params;
        let wh = (m.hacc.powi(2) - pr.gnss_gm_h_sd.powi(2)).max(pr.gnss_pos_noise_min.powi(2));
        let wv = (m.vacc.powi(2) - pr.gnss_gm_v_sd.powi(2)).max(pr.gnss_hgt_noise_min.powi(2));
        let r_p = [wh, wh, wv];
        // p_ant = p + q{δθ} R l ≈ p + R l − [R l]× δθ.
        let h_th_p = -skew(&rl);
        let h_th_v = -skew(&vl);
        // At a confirmed rest the latency is unobservable: `v δL` and `a δL` would be
        // the noise and the tilt error, so the rows leave the latency out.
        let lat_rows = !self.at_rest_confirmed();
        let row = |base: usize, i: usize, hth: &nalgebra::Matrix3<f64>| {
            let mut h = HRow::new();
            h.push(base + i, 1.0);
            if base == POS {
                h.push(GP + i, 1.0);
            }
            for j in 0..3 {
                h.push(TH + j, hth[(i, j)]);
            }
            if lat_rows {
                h.push(LT, if base == POS { -v_ant[i] } else { -a_n[i] });
            }
            h
        };
        let mut rat_p = [0.0; 3];
        for (i, rp) in rat_p.iter_mut().enumerate() {
            let h = row(POS, i, &h_th_p);
            let hph = h.quad(&self.p);
            let s = fuse::innovation_variance(&self.p, &h, r_p[i]);
            *rp = fuse::test_ratio(nu_p[i], s, self.params.gnss_pos_gate);
            // Innovation statistics for unknown accuracies (clipped at the gate, so
            // one outlier cannot swamp the mean).
            let known = if i < 2 { m.hacc_known } else { m.vacc_known };
            if !known {
                let g = self.params.gnss_pos_gate;
                let nu = nu_p[i].clamp(-g * s.sqrt(), g * s.sqrt());
                self.acc_adapt.update(usize::from(i == 2), nu, hph);
            }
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
        // The latency in the velocity noise as well (`a k σ_δL`) until the state has
        // found it: the linear model `a δL` holds for the mean acceleration over the
        // latency only, and the consumer parts' unmodelled errors in a manoeuvre read
        // as latency at full weight (consumer circuit at 1 Hz GNSS, mag_tilt off: roll
        // 4.23° RMS, 26 % inside 3σ with k = 1; 2.3°, 99 % with k = 2).
        let sl = super::LATENCY_NOISE_FACTOR * self.latency_sd_s();
        let vel_var = |i: usize| m.sacc * m.sacc + (a_n[i] * sl).powi(2);
        if let Some(v) = vel {
            // A velocity derived from the positions is valid `vel_lag_s` earlier still.
            nu_v = v - (v_ant - a_n * (lat + m.vel_lag_s));
            for i in 0..n_vel {
                let h = row(VEL, i, &h_th_v);
                let hph = h.quad(&self.p);
                let s = fuse::innovation_variance(&self.p, &h, vel_var(i));
                ratio_v = ratio_v.max(fuse::test_ratio(nu_v[i], s, self.params.gnss_vel_gate));
                if !m.sacc_known {
                    let g = self.params.gnss_vel_gate;
                    let nu = nu_v[i].clamp(-g * s.sqrt(), g * s.sqrt());
                    self.acc_adapt.update(2, nu, hph);
                }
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
            self.refuse(Refusal::PosGate);
            self.t_gnss_rejected = Some(m.t_us);
            let since = *self.pos_reject_since.get_or_insert(m.t_us);
            if (m.t_us - since) as f64 * 1e-6 > timeout {
                // Persistently inconsistent: trust GNSS again (PX4 EKF2 reset on
                // timeout, `EKF2_GPS_RESET`-like, EQUATIONS.md §11).
                self.gnss_report.timeout_resets += 1;
                self.reset_to_gnss(m, if vel_ok { None } else { vel }, true);
                self.count_used(m.t_us);
                return;
            }
        } else {
            self.pos_reject_since = None;
        }
        // Height without a barometer: persistently rejected GNSS height is reset too.
        let baro_recent = self
            .t_baro_fused
            .is_some_and(|t| m.t_us.saturating_sub(t) < 2_000_000);
        if !hgt_ok && !baro_recent {
            let since = *self.hgt_reject_since.get_or_insert(m.t_us);
            if (m.t_us - since) as f64 * 1e-6 > timeout {
                self.gnss_report.timeout_resets += 1;
                self.reset_to_gnss(m, None, true);
                self.hgt_reject_since = None;
                self.count_used(m.t_us);
                return;
            }
        } else {
            self.hgt_reject_since = None;
        }
        if n_vel > 0 && !vel_ok {
            self.counters.gnss_vel_gate += 1;
            if pos_ok {
                self.refuse(Refusal::VelGate);
            }
            self.t_gnss_rejected = Some(m.t_us);
            let since = *self.vel_reject_since.get_or_insert(m.t_us);
            if (m.t_us - since) as f64 * 1e-6 > timeout {
                if let Some(v) = vel {
                    // A wrong heading is the usual cause of persistently rejected
                    // velocity without a magnetometer: take the yaw estimator's when it
                    // is confident and differs (PX4 EKF2 emergency yaw reset).
                    if self.yaw_source != YawSource::Mag {
                        if let Some((yaw, sd)) = self.gsf_heading(v.xy().norm()) {
                            let (_, _, y0) = super::euler_from_dcm(&r);
                            if super::wrap_pi(yaw - y0).abs() > 3.0 * sd {
                                self.reset_yaw(yaw, sd.max(2f64.to_radians()));
                                self.gsf_resets = self.gsf_resets.saturating_add(1);
                            }
                        }
                    }
                    self.gnss_report.timeout_resets += 1;
                    self.reset_to_gnss(m, Some(v), true);
                    self.count_used(m.t_us);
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
                fuse::fuse_scalar(&mut self.p, &mut dx, &h, nu_v[i], vel_var(i));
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
            self.count_used(m.t_us);
            self.inject(&dx);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{new, LT};
    use common::msg::GnssFix;

    /// A latency state the horizon cannot follow (below 0 s) leaves the horizon alone and
    /// counts no change at every fix (it counted one per fix); one it can follow moves it
    /// once, and the state keeps only the rest.
    #[test]
    fn the_latency_state_moves_the_horizon_only_where_it_can_go() {
        let mut e = new("eskf-l");
        e.x.lat = -0.05;
        e.p[(LT, LT)] = 1e-4;
        let fix = GnssFix {
            t_us: 1_000_000,
            vel_n_mps: Some(1.0),
            vel_e_mps: Some(0.0),
            ..Default::default()
        };
        for k in 0..5 {
            e.update_latency(&GnssFix {
                t_us: fix.t_us + k * 100_000,
                ..fix
            });
        }
        assert_eq!(e.counters.gnss_delay_changes, 0);
        assert_eq!(e.gnss_delay(), 0.0);
        e.x.lat = 0.05;
        e.update_latency(&GnssFix {
            t_us: 2_000_000,
            ..fix
        });
        assert_eq!(e.counters.gnss_delay_changes, 1);
        assert!((e.gnss_delay() - 0.05).abs() < 1e-12, "{}", e.gnss_delay());
        assert!(e.x.lat.abs() < 1e-12);
        assert!((e.latency_s() - 0.05).abs() < 1e-12);
    }
}
