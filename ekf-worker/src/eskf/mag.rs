//! Magnetometer aiding: 3-axis fusion of `m_b = Rᵀ m_n + b_m` with the Earth field and
//! body bias as states (PX4 EKF2 `mag_fusion.cpp`), falling back to heading-only fusion
//! when the field is disturbed or the 3-axis innovations fail their gate
//! (PX4 EKF2 `fuseYaw`, 321 sequence), and heading alignment/reset.

use common::msg::MagSample;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::fuse::{self, ErrVec, HRow, BM, MA, MN, TH};
use super::{euler_from_dcm, skew, wrap_pi, Eskf, MagMeas, Ratio, YawSource};
use crate::estimator::InputError;

/// Magnetic heading (rad) of a bias-corrected body field at the given roll and pitch:
/// `m_l = R_y(θ) R_x(φ) m_b`, `ψ_m = atan2(−m_l,y, m_l,x)` (Groves 2013 §6.1.1, eq. 6.6).
pub(crate) fn mag_heading(roll: f64, pitch: f64, m_b: &Vector3<f64>) -> f64 {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let my = m_b.y * cr - m_b.z * sr;
    let mx = m_b.x * cp + (m_b.y * sr + m_b.z * cr) * sp;
    (-my).atan2(mx)
}

/// `∂ψ/∂δθ` for the global attitude error, from `ψ = atan2(R₁₀, R₀₀)` with
/// `R ← (I + [δθ]×) R`: `[−R₂₀R₀₀/d, −R₂₀R₁₀/d, 1]`, `d = R₀₀² + R₁₀²`.
pub(crate) fn yaw_jacobian(r: &Matrix3<f64>) -> Vector3<f64> {
    let d = (r[(0, 0)].powi(2) + r[(1, 0)].powi(2)).max(1e-9);
    Vector3::new(-r[(2, 0)] * r[(0, 0)] / d, -r[(2, 0)] * r[(1, 0)] / d, 1.0)
}

impl Eskf {
    pub(super) fn accept_mag(&mut self, m: &MagSample) -> Result<(), InputError> {
        if !self.params.use_mag {
            return Ok(());
        }
        let meas = MagMeas {
            t_us: m.t_us,
            m: Vector3::from(m.field_ut),
        };
        self.last_mag = Some(meas);
        if self.aligned && self.mag_buf.push(meas) {
            self.counters.buffer_overflow += 1;
        }
        Ok(())
    }

    /// Rotate the attitude about the NED down axis to a new yaw, keeping roll and pitch;
    /// reset the yaw variance and its correlations.
    pub(super) fn reset_yaw(&mut self, yaw_new: f64, sd: f64) {
        let r = self.x.q.to_rotation_matrix().into_inner();
        let (_, _, yaw_old) = euler_from_dcm(&r);
        self.turn_yaw(wrap_pi(yaw_new - yaw_old));
        fuse::reset_block(&mut self.p, TH + 2, 1, sd * sd);
    }

    /// Turn the attitude and the Earth field together about the NED down axis by `delta`
    /// rad (the magnetometer innovations are unchanged); counted as an attitude reset,
    /// the output re-propagated. Returns the rotation.
    fn turn_yaw(&mut self, delta: f64) -> UnitQuaternion<f64> {
        let dq = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), delta);
        self.x.q = dq * self.x.q;
        self.x.mn = dq * self.x.mn;
        // The tilt error is NED-resolved (global error, `inject`): a body-fixed tilt
        // error — the levelling's share of the accelerometer bias, `δθ = M R δb_a / g`
        // (EQUATIONS.md §7) — turns with the heading, and so do its covariances.
        fuse::transform_block3(&mut self.p, TH, &dq.to_rotation_matrix().into_inner());
        self.resets.attitude = self.resets.attitude.wrapping_add(1);
        self.dirty = true;
        dq
    }

    /// Reset roll and pitch (keeping yaw), tilt variance `sd²` on both NED horizontal
    /// axes, cross-covariances of the attitude cleared.
    pub(super) fn reset_tilt(&mut self, roll: f64, pitch: f64, sd: f64) {
        let r = self.x.q.to_rotation_matrix().into_inner();
        let (_, _, yaw) = euler_from_dcm(&r);
        let q_new = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        let dq = q_new * self.x.q.inverse();
        self.x.q = q_new;
        self.x.mn = dq * self.x.mn;
        fuse::reset_block(&mut self.p, TH, 2, sd * sd);
        self.resets.attitude = self.resets.attitude.wrapping_add(1);
        self.dirty = true;
    }

    /// The first fix gives the place: take the declination from the World Magnetic
    /// Model (`mag_declination_auto`, EQUATIONS.md §18). A heading aligned on the
    /// magnetometer with the old declination turns by the difference, with the Earth
    /// field (the magnetometer innovations are unchanged), and its variance grows by the
    /// model's σ² (PX4 EKF2 likewise resets the magnetic heading once the declination is
    /// known from the GNSS position).
    pub(super) fn apply_model_declination(&mut self, lat_deg: f64, lon_deg: f64, h_m: f64) {
        if !self.params.mag_declination_auto || self.decl_user || self.decl_model.is_some() {
            return;
        }
        let old = self.declination_rad();
        let Some(d) = common::wmm::declination(lat_deg, lon_deg, h_m, self.last_utc.as_ref())
        else {
            return;
        };
        self.decl_model = Some(d);
        let delta = wrap_pi(self.declination_rad() - old);
        if self.yaw_source == YawSource::Mag && delta != 0.0 {
            // The velocity was dead-reckoned in the old frame; the output is
            // re-propagated from the turned state (`turn_yaw` marks it dirty).
            let dq = self.turn_yaw(delta);
            self.x.v = dq * self.x.v;
            let sd = d.sd_deg.to_radians();
            self.p[(TH + 2, TH + 2)] += sd * sd;
            self.counters.declination_resets += 1;
        }
    }

    /// Field-strength check against the World Magnetic Model at the first fix (as PX4
    /// EKF2's `EKF2_MAG_CHECK` strength test): a calibrated magnetometer measures the
    /// model's intensity `F` within a few per cent; a deviation `δ = | |m − b_m| − F |`
    /// larger than `mag_strength_frac · F` means uncorrected hard or soft iron. The
    /// magnetometer bias σ is raised to `δ` per axis and the heading variance by
    /// `atan(δ / H)²` (`H` the model's horizontal intensity): the heading is not vouched
    /// for until motion or the bias estimate confirm it (EQUATIONS.md §18).
    ///
    /// A deviation beyond `mag_wait_dev_ut` sets the magnetometer aside until the GNSS has
    /// given the heading: at rest and in straight motion a bias is not separable from a heading
    /// error (the measurement `Rᵀ m_n + b_m` is the same for a heading error and a bias
    /// that cancels it), so fusing it tells the filter a heading it cannot know, and the
    /// linearisation at a heading that moves along that line shrinks the heading σ all the
    /// same (the consumer circuit: heading σ 25 → 5° at rest while 13° off, then the
    /// take-off acceleration read the error as roll: 5.5° at σ 1.3°). A heading the
    /// magnetometer aligned is dropped; the yaw estimator bank aligns it in motion, as
    /// without a magnetometer. Once the GNSS holds the heading the bias is observable
    /// (`b_m = m − Rᵀ m_n` with `R` and `m_n` known), and the field is fused again from the
    /// model's Earth field (the one aligned was read through the bias).
    pub(super) fn check_mag_strength(&mut self, lat_deg: f64, lon_deg: f64, h_m: f64) {
        let Some(m) = self.last_mag else {
            return;
        };
        let Some(b) = common::wmm::field_ned_ut(lat_deg, lon_deg, h_m, self.last_utc.as_ref())
        else {
            return;
        };
        let f = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
        let h = b[0].hypot(b[1]).max(1.0);
        let dev = ((m.m - self.x.bm).norm() - f).abs();
        self.mag_strength_dev = Some(dev / f.max(1.0));
        if dev <= self.params.mag_strength_frac * f {
            return;
        }
        self.counters.mag_strength_fails += 1;
        for i in 0..3 {
            let v = &mut self.p[(BM + i, BM + i)];
            *v = v.max(dev * dev);
        }
        let yaw_sd = (dev / h).atan().min(1.5);
        self.p[(TH + 2, TH + 2)] += yaw_sd * yaw_sd;
        let wait = self.params.mag_wait_dev_ut;
        if wait > 0.0 && dev > wait {
            self.mag_wait = Some(Vector3::new(b[0], b[1], b[2]));
            if self.yaw_source == YawSource::Mag {
                self.yaw_source = YawSource::None;
                fuse::reset_block(&mut self.p, TH + 2, 1, 1.0);
                self.gsf.init_ahrs(&self.x.q);
            }
        }
    }

    /// Heading alignment from the magnetometer; sets the Earth field from the sample.
    fn mag_align(&mut self, m: &MagMeas) {
        let mc = m.m - self.x.bm;
        if !(5.0..300.0).contains(&mc.norm()) {
            return;
        }
        let r = self.x.q.to_rotation_matrix().into_inner();
        let (roll, pitch, _) = euler_from_dcm(&r);
        let yaw = mag_heading(roll, pitch, &mc) + self.declination_rad();
        self.reset_yaw(yaw, 8f64.to_radians());
        self.x.mn = self.x.q * mc;
        fuse::reset_block(&mut self.p, MN, 3, 9.0);
        self.yaw_source = YawSource::Mag;
    }

    pub(super) fn fuse_mag(&mut self, m: &MagMeas) {
        if let Some(mn) = self.mag_wait {
            let held = self.yaw_source == YawSource::Gnss
                && self.p[(TH + 2, TH + 2)] < MAG_RESUME_YAW_SD.powi(2);
            if !held {
                self.counters.mag_awaiting_heading += 1;
                return;
            }
            // The heading is the GNSS's: the model's field in the body frame is known, and
            // what the magnetometer reads beyond it is its bias (misalignment left to `MA`).
            self.mag_wait = None;
            // The model's field turned to the declination in use (a given
            // `mag_declination_deg` overrides the model's).
            let turn = wrap_pi(self.declination_rad() - mn.y.atan2(mn.x));
            let mn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn) * mn;
            let rt = self.x.q.to_rotation_matrix().into_inner().transpose();
            self.x.mn = mn;
            self.x.bm = m.m - rt * mn;
            let yaw_var = self.p[(TH + 2, TH + 2)];
            let bm_var = MAG_RESUME_FIELD_SD_UT.powi(2) + mn.xy().norm_squared() * yaw_var;
            fuse::reset_block(&mut self.p, MN, 3, MAG_RESUME_FIELD_SD_UT.powi(2));
            fuse::reset_block(&mut self.p, BM, 3, bm_var);
            self.counters.mag_bias_resets += 1;
        }
        if self.yaw_source == YawSource::None {
            self.mag_align(m);
            return;
        }
        let mc = m.m - self.x.bm;
        // The tilt columns only with `mag_tilt` (default; EQUATIONS.md §5): without,
        // the field corrects heading, Earth field and bias, and roll and pitch are the
        // accelerometer's and the GNSS's.
        let tilt = self.params.mag_tilt;
        let b = self.x.mn.norm().max(1.0);
        let dev = (mc.norm() - b).abs() / b;
        if dev > self.params.mag_reject_frac {
            self.counters.mag_rejected += 1;
            return;
        }
        let r = self.x.q.to_rotation_matrix().into_inner();
        let rt = r.transpose();
        if dev <= self.params.mag_disturb_frac && self.mag3d_fail_run < 20 {
            // m_b = (I − [ε]×) Rᵀ m_n + b_m with the misalignment ε (`MA`):
            // H_ε = [Rᵀ m_n]× (ε is a body-frame attitude error of the magnetometer alone;
            // without `mag_tilt` its z column only).
            let m0 = rt * self.x.mn;
            let eps = if tilt {
                self.x.mag_align
            } else {
                Vector3::new(0.0, 0.0, self.x.mag_align.z)
            };
            let nu = m.m - field_body(&m0, &eps, &self.x.bm);
            let h_ma = skew(&m0);
            let h_th = rt * skew(&self.x.mn);
            let row = |i: usize| {
                let mut h = HRow::new();
                for j in 0..3 {
                    if j == 2 || tilt {
                        h.push(TH + j, h_th[(i, j)]);
                        h.push(MA + j, h_ma[(i, j)]);
                    }
                    h.push(MN + j, rt[(i, j)]);
                }
                h.push(BM + i, 1.0);
                h
            };
            let rm = self.params.mag_noise.powi(2);
            let mut ratio = 0.0f64;
            for i in 0..3 {
                let s = fuse::innovation_variance(&self.p, &row(i), rm);
                ratio = ratio.max(fuse::test_ratio(nu[i], s, self.params.mag_gate));
            }
            self.set_ratio(Ratio::Mag, ratio, m.t_us);
            if ratio < 1.0 {
                let mut dx = ErrVec::zeros();
                for i in 0..3 {
                    fuse::fuse_scalar(&mut self.p, &mut dx, &row(i), nu[i], rm);
                }
                self.inject(&dx);
                self.mag3d_fail_run = 0;
                self.counters.mag_3d += 1;
                self.t_mag_fused = Some(m.t_us);
                return;
            }
            self.mag3d_fail_run += 1;
        } else if dev <= self.params.mag_disturb_frac {
            // Field strength is fine again: retry 3-axis fusion after a while.
            self.mag3d_fail_run = self.mag3d_fail_run.saturating_sub(1);
        }
        // Heading-only fallback: the declination is the one the Earth-field state holds.
        let (roll, pitch, yaw) = euler_from_dcm(&r);
        if pitch.abs() > 70f64.to_radians() {
            return;
        }
        let decl = self.x.mn.y.atan2(self.x.mn.x);
        let yaw_meas = mag_heading(roll, pitch, &mc) + decl;
        // The misalignment about z turns the magnetometer's heading (`MA`).
        let nu = wrap_pi(yaw_meas - yaw - self.x.mag_align.z);
        let hy = yaw_jacobian(&r);
        let mut h = HRow::new();
        for j in 0..3 {
            h.push(TH + j, hy[j]);
        }
        h.push(MA + 2, 1.0);
        let rh = self.params.heading_noise.powi(2);
        let s = fuse::innovation_variance(&self.p, &h, rh);
        let ratio = fuse::test_ratio(nu, s, self.params.heading_gate);
        self.set_ratio(Ratio::Heading, ratio, m.t_us);
        if ratio < 1.0 {
            let mut dx = ErrVec::zeros();
            if fuse::fuse_scalar(&mut self.p, &mut dx, &h, nu, rh) {
                self.inject(&dx);
                self.counters.mag_heading_only += 1;
                self.t_mag_fused = Some(m.t_us);
            }
        } else {
            self.counters.mag_rejected += 1;
        }
    }
}

/// Heading σ under which the GNSS holds the heading for a magnetometer that failed the
/// field-strength check to be fused again, rad (the heading-valid limit is 10°).
const MAG_RESUME_YAW_SD: f64 = 3.0 * core::f64::consts::PI / 180.0;
/// σ of the model's Earth field it restarts from, µT (the World Magnetic Model's own error
/// and local anomalies, a few per cent of the field).
const MAG_RESUME_FIELD_SD_UT: f64 = 3.0;

/// The field a magnetometer misaligned by the small body-frame rotation `eps` reads:
/// `(I − [ε]×) m0 + b_m`, `m0 = Rᵀ m_n` the Earth field in the body frame, µT.
fn field_body(m0: &Vector3<f64>, eps: &Vector3<f64>, bm: &Vector3<f64>) -> Vector3<f64> {
    m0 - eps.cross(m0) + bm
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tilt error is NED-resolved: turning the heading by 90° turns the tilt's
    /// covariances with it, so a tilt known about north and unknown about east (and
    /// correlated with the accelerometer bias) is known about east afterwards.
    #[test]
    fn a_heading_turn_turns_the_tilt_covariance() {
        use super::super::fuse::BA;
        let mut e = super::super::new("t");
        e.p[(TH, TH)] = 1e-4;
        e.p[(TH + 1, TH + 1)] = 4e-2;
        e.p[(TH, TH + 1)] = 0.0;
        e.p[(TH + 1, TH)] = 0.0;
        e.p[(TH + 1, BA)] = 1e-3;
        e.p[(BA, TH + 1)] = 1e-3;
        e.turn_yaw(core::f64::consts::FRAC_PI_2);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(e.p[(TH, TH)], 4e-2), "{}", e.p[(TH, TH)]);
        assert!(
            close(e.p[(TH + 1, TH + 1)], 1e-4),
            "{}",
            e.p[(TH + 1, TH + 1)]
        );
        // Rz(90°) maps east onto −north.
        assert!(close(e.p[(TH, BA)], -1e-3), "{}", e.p[(TH, BA)]);
        assert!(close(e.p[(BA, TH)], -1e-3));
        assert!(close(e.p[(TH + 1, BA)], 0.0));
    }

    #[test]
    fn heading_of_level_and_tilted_field() {
        // Field 20 µT north, 45 µT down, vehicle heading 30°.
        let mn = Vector3::new(20.0, 0.0, 45.0);
        for (roll, pitch) in [(0.0, 0.0), (0.3, -0.2), (-0.5, 0.4)] {
            let q = UnitQuaternion::from_euler_angles(roll, pitch, 30f64.to_radians());
            let mb = q.inverse_transform_vector(&mn);
            let h = mag_heading(roll, pitch, &mb);
            assert!((h - 30f64.to_radians()).abs() < 1e-9, "{roll} {pitch} {h}");
        }
    }

    /// `H_ε = [Rᵀ m_n]×` is the derivative of the misaligned field, and a misalignment
    /// reads as the same body-frame attitude error `R ← R (I + [ε]×)` of the whole unit
    /// (which is why the field's attitude information is relative to it).
    #[test]
    fn misalignment_jacobian_and_equivalence() {
        let q = UnitQuaternion::from_euler_angles(0.4, -0.3, 1.0);
        let rt = q.to_rotation_matrix().into_inner().transpose();
        let mn = Vector3::new(20.0, 1.5, 45.0);
        let bm = Vector3::new(3.0, -2.0, 1.0);
        let eps = Vector3::new(0.01, -0.02, 0.015);
        let m0 = rt * mn;
        let h = skew(&m0);
        for j in 0..3 {
            let mut d = Vector3::zeros();
            d[j] = 1e-6;
            let num = (field_body(&m0, &(eps + d), &bm) - field_body(&m0, &(eps - d), &bm)) / 2e-6;
            assert!((num - h.column(j)).norm() < 1e-6, "column {j}");
        }
        // The same small rotation as a body-frame attitude error: Rᵀ → (I − [ε]×) Rᵀ.
        let rot = UnitQuaternion::from_scaled_axis(eps).to_rotation_matrix();
        let exact = rot.inverse().into_inner() * rt * mn + bm;
        assert!((exact - field_body(&m0, &eps, &bm)).norm() < 1e-3 * mn.norm());
    }

    /// The restart of a magnetometer set aside (`mag_wait_dev_ut`) once the GNSS holds the
    /// heading: the model's field turned to the declination in use (a given one here), and
    /// the bias what the sample reads beyond that field in the body frame.
    #[test]
    fn restart_from_the_model_field_once_the_heading_is_held() {
        use super::super::params::EskfParams;
        let params = EskfParams {
            mag_declination_deg: 12.0,
            ..EskfParams::default()
        };
        let mut e = Eskf::with_params("t", params);
        e.x.q = UnitQuaternion::from_euler_angles(0.05, -0.02, 0.7);
        e.yaw_source = YawSource::Gnss;
        fuse::reset_block(&mut e.p, TH + 2, 1, 2f64.to_radians().powi(2));
        // The model's field: declination 4°, 20 µT horizontal, 45 µT down.
        let d = 4f64.to_radians();
        let model = Vector3::new(20.0 * d.cos(), 20.0 * d.sin(), 45.0);
        e.mag_wait = Some(model);
        let m = MagMeas {
            t_us: 1,
            m: Vector3::new(30.0, -20.0, 50.0),
        };
        e.fuse_mag(&m);
        assert!(e.mag_wait.is_none());
        assert_eq!(e.counters.mag_bias_resets, 1);
        let decl = e.x.mn.y.atan2(e.x.mn.x).to_degrees();
        assert!((decl - 12.0).abs() < 0.5, "declination {decl}°");
        assert!((e.x.mn.norm() - model.norm()).abs() < 0.5, "{:?}", e.x.mn);
        let rt = e.x.q.to_rotation_matrix().into_inner().transpose();
        let residual = m.m - (rt * e.x.mn + e.x.bm);
        assert!(residual.norm() < 1e-6, "bias leaves {residual:?}");
        // Still waiting while the heading is not the GNSS's.
        let mut w = Eskf::with_params("w", EskfParams::default());
        w.mag_wait = Some(model);
        w.yaw_source = YawSource::None;
        w.fuse_mag(&m);
        assert!(w.mag_wait.is_some());
        assert_eq!(w.counters.mag_awaiting_heading, 1);
        assert_eq!(
            w.yaw_source,
            YawSource::None,
            "no alignment on the magnetometer"
        );
    }

    #[test]
    fn yaw_jacobian_matches_finite_difference() {
        let q = UnitQuaternion::from_euler_angles(0.4, -0.3, 1.0);
        let r = q.to_rotation_matrix().into_inner();
        let hy = yaw_jacobian(&r);
        for j in 0..3 {
            let mut d = Vector3::zeros();
            d[j] = 1e-6;
            let r2 = (UnitQuaternion::from_scaled_axis(d) * q)
                .to_rotation_matrix()
                .into_inner();
            let dy = (euler_from_dcm(&r2).2 - euler_from_dcm(&r).2) / 1e-6;
            assert!((dy - hy[j]).abs() < 1e-5, "{j}: {dy} vs {}", hy[j]);
        }
    }
}
