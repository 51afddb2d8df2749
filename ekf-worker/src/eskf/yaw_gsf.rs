//! Heading without a magnetometer: a Gaussian-sum filter over yaw hypotheses observed by
//! GNSS velocity (PX4 EKF2 `EKFGSF_yaw.cpp`, P. Riseborough; the design is described in
//! `EQUATIONS.md` §14).
//!
//! A bank of [`MODELS`] small models, each an attitude reference (a complementary filter
//! that levels with the specific force, corrected for the centripetal acceleration) and a
//! three-state EKF over north velocity, east velocity and yaw, started at yaw hypotheses
//! spread evenly over the circle. Every model predicts the velocity with its own yaw from
//! the same IMU increments; every GNSS velocity updates each model and weighs it by the
//! Gaussian likelihood of its innovation, `w_i ← w_i N(ν_i; 0, S_i) / Σ`. The composite
//! yaw is the weighted circular mean, its variance the weighted spread plus the models'
//! variances. Once the spread is small the main filter takes its yaw from here.
//!
//! Differences from EKF2 (all for rate independence and raw sensors): process noises are
//! densities (EKF2's per-step values at its 10 ms step converted, so 10 Hz and 1 kHz
//! IMUs get the same noise per second); the centripetal correction uses each model's
//! own body-frame velocity `ω × Rᵢᵀ v` (EKF2 assumes an airspeed along body x, which
//! needs an airspeed sensor); the attitude references' gyro bias is the main
//! filter's residual: the increments are corrected by the main filter's biases.

use nalgebra::{Matrix2, Matrix3, UnitQuaternion, Vector2, Vector3};

use super::{euler_from_dcm, quat_exp, wrap_pi};

/// Number of yaw hypotheses (EKF2 `N_MODELS_EKFGSF`).
pub(crate) const MODELS: usize = 5;
/// Gravity used to scale the tilt-correction gain, m/s².
const G0: f64 = common::geo::STANDARD_GRAVITY;
/// Tilt correction gain of the attitude references, rad/s per unit of normalised
/// specific-force error (EKF2 `_tilt_gain`).
const TILT_GAIN: f64 = 0.2;
/// The references' tilt gain for the first [`LEVEL_S`] after they start, and the time
/// before the velocity EKFs start: the main filter's tilt they start from is a levelling
/// on the mean specific force, which holds any acceleration at the time (13° on a car
/// joining a road at 1.5 m/s²). At 0.2 the references took ~10 s to level it out, and in
/// that time every model's yaw σ collapsed from 36° to 4° on accelerations that were the
/// tilt error's — none could then turn to the heading when a real manoeuvre came.
const TILT_GAIN_LEVEL: f64 = 1.0;
/// See [`TILT_GAIN_LEVEL`], s.
const LEVEL_S: f64 = 3.0;
/// Gyro bias learning gain of the attitude references (EKF2 `_gyro_bias_gain`).
const GYRO_BIAS_GAIN: f64 = 0.04;
/// Limit of the attitude references' gyro bias, rad/s.
const GYRO_BIAS_LIMIT: f64 = 0.1;
/// Velocity process noise density, m/s/√s: EKF2's 2 m/s² per 10 ms step
/// (`(2·0.01)²` per step = `2²·0.01` m²/s² per second).
const VEL_NOISE_DENSITY: f64 = 0.2;
/// Yaw process noise density, rad/√s: EKF2's 0.1 rad/s per 10 ms step.
const YAW_NOISE_DENSITY: f64 = 0.01;
/// Innovations beyond this squared test ratio are scaled down to it (EKF2: 5σ).
const INNOV_TEST_MAX: f64 = 25.0;
/// A velocity gap after which the bank restarts from the hypotheses, s.
const GAP_RESTART_S: f64 = 2.0;

#[derive(Debug, Clone, Copy)]
struct Model {
    /// Attitude of the reference, body FRD → NED.
    q: UnitQuaternion<f64>,
    /// Gyro bias of the reference, rad/s.
    bg: Vector3<f64>,
    /// North velocity, east velocity (m/s), yaw (rad).
    x: Vector3<f64>,
    p: Matrix3<f64>,
    w: f64,
    /// This model's horizontal NED acceleration, low-passed over `ACC_TAU_S`, m/s²: a
    /// velocity valid some time before the present is compared with `v − a·lag`.
    acc: [f64; 2],
}

/// Time constant of the models' acceleration for a lagged velocity, s.
const ACC_TAU_S: f64 = 0.25;

impl Default for Model {
    fn default() -> Self {
        Self {
            q: UnitQuaternion::identity(),
            bg: Vector3::zeros(),
            x: Vector3::zeros(),
            p: Matrix3::identity(),
            w: 1.0 / MODELS as f64,
            acc: [0.0; 2],
        }
    }
}

/// The yaw estimator bank.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct YawGsf {
    m: [Model; MODELS],
    accel_lp: Vector3<f64>,
    /// Attitude references levelled (from the main filter's tilt).
    ahrs_init: bool,
    /// Velocity EKFs started (first GNSS velocity).
    vel_started: bool,
    /// Horizontal ground speed used for the centripetal correction, m/s.
    speed_h: f64,
    /// A GNSS velocity has been received (the speed and its rate are known).
    speed_known: bool,
    /// Time left of the fast levelling phase ([`TILT_GAIN_LEVEL`]), s.
    levelling_s: f64,
    /// Rate of change of the GNSS ground speed, low-passed ([`ALONG_TRACK_TAU_S`]), m/s²:
    /// the along-track acceleration, taken along body x like the speed.
    accel_along: f64,
    last_vel_t_us: u64,
    /// GNSS velocity updates since the start.
    updates: u32,
}

/// Time constant of the along-track acceleration from GNSS speed differences, s (10 Hz
/// fixes with 0.1 m/s speed noise differ by 1.4 m/s² RMS fix to fix; 0.5 s brings it
/// to ~0.3 m/s²).
const ALONG_TRACK_TAU_S: f64 = 0.5;
/// Longest interval between two fixes whose speed difference is taken for the
/// along-track acceleration, s (1 Hz receivers included).
const ALONG_TRACK_MAX_DT_S: f64 = 1.5;
/// Largest along-track acceleration used, m/s² (beyond: a speed jump, not driving).
const ALONG_TRACK_MAX: f64 = 8.0;

impl YawGsf {
    /// Start the attitude references from the main filter's attitude (tilt); the
    /// yaws are set when the velocity EKFs start. The increments fed are corrected by
    /// the main filter's biases; the references learn what is left.
    pub(crate) fn init_ahrs(&mut self, q: &UnitQuaternion<f64>) {
        *self = Self::default();
        for m in &mut self.m {
            m.q = *q;
        }
        self.ahrs_init = true;
        self.levelling_s = LEVEL_S;
    }

    /// Forget everything (re-initialisation of the main filter).
    pub(crate) fn clear(&mut self) {
        *self = Self::default();
    }

    pub(crate) fn is_running(&self) -> bool {
        self.ahrs_init
    }

    /// Predict every model over one IMU increment (body FRD angle and velocity
    /// increments over `dt` s).
    pub(crate) fn predict(&mut self, dtheta: &Vector3<f64>, dvel: &Vector3<f64>, dt: f64) {
        if !self.ahrs_init || dt <= 0.0 {
            return;
        }
        self.levelling_s = (self.levelling_s - dt).max(0.0);
        let f = dvel / dt.max(1e-4);
        let k = (10.0 * dt).min(1.0);
        self.accel_lp = self.accel_lp * (1.0 - k) + f * k;
        let a_norm = self.accel_lp.norm();
        let q_v = VEL_NOISE_DENSITY * VEL_NOISE_DENSITY * dt;
        let q_y = YAW_NOISE_DENSITY * YAW_NOISE_DENSITY * dt;
        for m in &mut self.m {
            let r = m.q.to_rotation_matrix().into_inner();
            let w = dtheta / dt - m.bg;
            // Centripetal correction with the GNSS ground speed taken along body x (as
            // EKF2 takes the airspeed): a velocity resolved with the model's own yaw
            // would tilt each wrong hypothesis just enough to cancel its own velocity
            // error, and the bank would never tell them apart. The along-track
            // acceleration (the speed's rate of change) is taken along body x the same
            // way: without it a car braking at 3.5 m/s² levels its references towards a
            // vertical 20° off at nearly the full gain (|f| is only 6 % above g), and
            // the yaw the bank infers from that very manoeuvre is off by as much.
            let v_b = Vector3::new(self.speed_h, 0.0, 0.0);
            let comp = self.speed_known && v_b.norm() > 1.0;
            let accel = if comp {
                self.accel_lp - w.cross(&v_b) - Vector3::new(self.accel_along, 0.0, 0.0)
            } else {
                self.accel_lp
            };
            // EKF2 `ahrsCalcAccelGain`: unity at 1 g, zero at ±0.5 g (±1 g with the
            // centripetal correction above 1 g), quadratic in between.
            let atten = if comp && a_norm > G0 { 1.0 } else { 2.0 };
            let dg = (a_norm - G0) / G0;
            let k0 = if self.levelling_s > 0.0 {
                TILT_GAIN_LEVEL
            } else {
                TILT_GAIN
            };
            let gain = k0 * (1.0 - (atten * dg.abs()).min(1.0)).powi(2);
            let tilt_corr = if gain > 0.0 && a_norm > 1.0 {
                let down_b = Vector3::new(r[(2, 0)], r[(2, 1)], r[(2, 2)]);
                down_b.cross(&accel) * (gain / a_norm)
            } else {
                Vector3::zeros()
            };
            if w.norm() < 0.175 {
                m.bg -= tilt_corr * (GYRO_BIAS_GAIN * dt);
                m.bg = m.bg.map(|b| b.clamp(-GYRO_BIAS_LIMIT, GYRO_BIAS_LIMIT));
            }
            let dth = dtheta + (tilt_corr - m.bg) * dt;
            m.q *= quat_exp(&dth);
            if !self.vel_started {
                continue;
            }
            // Velocity/yaw EKF (EKF2 `predictEKF`): yaw from the reference, velocity
            // by the NED velocity increment, yaw by the NED-z angle increment.
            let r = m.q.to_rotation_matrix().into_inner();
            let (_, _, yaw) = euler_from_dcm(&r);
            m.x.z = yaw;
            let dv_n = r * dvel;
            // The yaw itself follows the reference (already rotated above).
            m.x.x += dv_n.x;
            m.x.y += dv_n.y;
            let ka = (dt / (ACC_TAU_S + dt)).min(1.0);
            let dtc = dt.max(1e-4);
            m.acc[0] += (dv_n.x / dtc - m.acc[0]) * ka;
            m.acc[1] += (dv_n.y / dtc - m.acc[1]) * ka;
            // F = [[1,0,−Δv_E],[0,1,Δv_N],[0,0,1]].
            let mut f = Matrix3::identity();
            f[(0, 2)] = -dv_n.y;
            f[(1, 2)] = dv_n.x;
            m.p = f * m.p * f.transpose();
            m.p[(0, 0)] += q_v;
            m.p[(1, 1)] += q_v;
            m.p[(2, 2)] += q_y;
            m.p = (m.p + m.p.transpose()) * 0.5;
        }
    }

    /// Fuse one GNSS velocity (NED, m/s; 1σ per horizontal axis `sd`) at time `t_us`,
    /// valid `lag_s` before it (a velocity derived from positions; each model compares
    /// it with its own velocity less its own acceleration times the lag).
    pub(crate) fn fuse_velocity(&mut self, t_us: u64, v: &Vector3<f64>, sd: f64, lag_s: f64) {
        if !self.ahrs_init {
            return;
        }
        let speed = v.xy().norm();
        let gap_s = t_us.saturating_sub(self.last_vel_t_us) as f64 * 1e-6;
        if self.speed_known && gap_s > 0.0 && gap_s <= ALONG_TRACK_MAX_DT_S {
            let a = ((speed - self.speed_h) / gap_s).clamp(-ALONG_TRACK_MAX, ALONG_TRACK_MAX);
            let k = (gap_s / ALONG_TRACK_TAU_S).min(1.0);
            self.accel_along += (a - self.accel_along) * k;
        } else {
            self.accel_along = 0.0;
        }
        self.speed_h = speed;
        self.speed_known = true;
        if self.vel_started && gap_s > GAP_RESTART_S {
            self.vel_started = false;
        }
        self.last_vel_t_us = t_us;
        if self.levelling_s > 0.0 {
            // The references are still levelling: no velocity EKF yet.
            return;
        }
        let var = sd.max(0.1).powi(2);
        if !self.vel_started {
            let inc = core::f64::consts::TAU / MODELS as f64;
            for (i, m) in self.m.iter_mut().enumerate() {
                let yaw = wrap_pi(-core::f64::consts::PI + 0.5 * inc + i as f64 * inc);
                let r = m.q.to_rotation_matrix().into_inner();
                let (_, _, y0) = euler_from_dcm(&r);
                m.q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), wrap_pi(yaw - y0)) * m.q;
                m.x = Vector3::new(v.x, v.y, yaw);
                // The acceleration was resolved with the old yaw.
                m.acc = [0.0; 2];
                m.p = Matrix3::from_diagonal(&Vector3::new(var, var, (0.5 * inc).powi(2)));
                m.w = 1.0 / MODELS as f64;
            }
            self.vel_started = true;
            self.updates = 0;
            return;
        }
        let mut dens = [0.0; MODELS];
        for (i, m) in self.m.iter_mut().enumerate() {
            let nu = Vector2::new(
                v.x - (m.x.x - m.acc[0] * lag_s),
                v.y - (m.x.y - m.acc[1] * lag_s),
            );
            let s = Matrix2::new(
                m.p[(0, 0)] + var,
                m.p[(0, 1)],
                m.p[(1, 0)],
                m.p[(1, 1)] + var,
            );
            let det = s.determinant();
            let Some(si) = s.try_inverse().filter(|_| det > 0.0) else {
                continue;
            };
            let nis = (nu.transpose() * si * nu)[(0, 0)];
            dens[i] = (-0.5 * nis.min(1e3)).exp() / (core::f64::consts::TAU * det.sqrt());
            let scale = if nis > INNOV_TEST_MAX {
                (INNOV_TEST_MAX / nis).sqrt()
            } else {
                1.0
            };
            // K = P Hᵀ S⁻¹ with H = [I₂ 0].
            let pht = m.p.fixed_view::<3, 2>(0, 0).into_owned();
            let k = pht * si;
            let yaw_old = m.x.z;
            m.x += k * (nu * scale);
            let mut ikh = Matrix3::<f64>::identity();
            for r in 0..3 {
                for c in 0..2 {
                    ikh[(r, c)] -= k[(r, c)];
                }
            }
            m.p = ikh * m.p;
            m.p = (m.p + m.p.transpose()) * 0.5;
            for j in 0..3 {
                m.p[(j, j)] = m.p[(j, j)].max(1e-6);
            }
            m.x.z = wrap_pi(m.x.z);
            let dy = wrap_pi(m.x.z - yaw_old);
            m.q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), dy) * m.q;
        }
        let total: f64 = self.m.iter().zip(&dens).map(|(m, d)| m.w * d).sum();
        if total > 1e-300 && total.is_finite() {
            for (m, d) in self.m.iter_mut().zip(&dens) {
                m.w = m.w * d / total;
            }
        } else {
            for m in &mut self.m {
                m.w = 1.0 / MODELS as f64;
            }
        }
        self.updates = self.updates.saturating_add(1);
    }

    /// Roll and pitch (rad) of the most probable model's attitude reference (levelled
    /// by the centripetally corrected specific force).
    pub(crate) fn tilt(&self) -> Option<(f64, f64)> {
        if !self.vel_started {
            return None;
        }
        let best = self.m.iter().max_by(|a, b| a.w.total_cmp(&b.w))?;
        let (r, p, _) = euler_from_dcm(&best.q.to_rotation_matrix().into_inner());
        Some((r, p))
    }

    /// Composite yaw (rad) and its variance (rad²), once the velocity EKFs have run
    /// for a few updates.
    pub(crate) fn yaw(&self) -> Option<(f64, f64)> {
        if !self.vel_started || self.updates < 5 {
            return None;
        }
        let (s, c) = self.m.iter().fold((0.0, 0.0), |(s, c), m| {
            (s + m.w * m.x.z.sin(), c + m.w * m.x.z.cos())
        });
        let yaw = s.atan2(c);
        let var = self
            .m
            .iter()
            .map(|m| m.w * (m.p[(2, 2)] + wrap_pi(m.x.z - yaw).powi(2)))
            .sum::<f64>();
        (yaw.is_finite() && var.is_finite()).then_some((yaw, var))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vehicle at 10 m/s turning at 0.1 rad/s, level, IMU at `rate_hz`: the bank finds
    /// the heading from the velocity alone within a minute, from every start, to within
    /// 1° (measured: < 0.3° at every rate and start).
    fn turning(rate_hz: f64, yaw0: f64) -> f64 {
        let mut g = YawGsf::default();
        let dt = 1.0 / rate_hz;
        let wz = 0.1;
        let speed = 10.0;
        g.init_ahrs(&UnitQuaternion::identity());
        let mut t = 0.0;
        let mut next_gnss = 0.0;
        while t < 60.0 {
            // Specific force: centripetal accel to the right (body +y) minus gravity.
            let f = Vector3::new(0.0, speed * wz, -G0);
            g.predict(&Vector3::new(0.0, 0.0, wz * dt), &(f * dt), dt);
            t += dt;
            if t >= next_gnss {
                let yaw_t = yaw0 + wz * t;
                let v = Vector3::new(speed * yaw_t.cos(), speed * yaw_t.sin(), 0.0);
                g.fuse_velocity((t * 1e6) as u64, &v, 0.3, 0.0);
                next_gnss += 0.2;
            }
        }
        let (y, var) = g.yaw().expect("converged");
        let err = wrap_pi(y - (yaw0 + wz * t)).abs();
        assert!(var.sqrt() < 0.1, "σ {} rad", var.sqrt());
        err
    }

    #[test]
    fn finds_heading_in_a_turn_at_10_hz_and_1_khz() {
        for yaw0 in [0.3, 2.0, -2.5] {
            for rate in [10.0, 100.0, 1000.0] {
                let e = turning(rate, yaw0);
                assert!(e < 1f64.to_radians(), "{rate} Hz, yaw0 {yaw0}: {e} rad");
            }
        }
    }

    /// A car pulling away in a straight line (1.5 m/s² to 15 m/s, then cruising): the
    /// along-track acceleration alone makes the heading observable.
    #[test]
    fn finds_heading_from_a_straight_line_acceleration() {
        for yaw0 in [0.3f64, 2.0, -2.5] {
            for rate in [10.0, 100.0] {
                let mut g = YawGsf::default();
                g.init_ahrs(&UnitQuaternion::identity());
                let dt = 1.0 / rate;
                let (mut t, mut speed, mut next_gnss) = (0.0, 0.0, 0.0);
                while t < 20.0 {
                    let a = if speed < 15.0 { 1.5 } else { 0.0 };
                    g.predict(&Vector3::zeros(), &(Vector3::new(a, 0.0, -G0) * dt), dt);
                    speed += a * dt;
                    t += dt;
                    if t >= next_gnss {
                        let v = Vector3::new(speed * yaw0.cos(), speed * yaw0.sin(), 0.0);
                        g.fuse_velocity((t * 1e6) as u64, &v, 0.3, 0.0);
                        next_gnss += 0.1;
                    }
                }
                let (y, _) = g.yaw().expect("converged");
                let e = wrap_pi(y - yaw0).abs();
                assert!(e < 3f64.to_radians(), "{rate} Hz, yaw0 {yaw0}: {e} rad");
            }
        }
    }

    /// A car at 14 m/s in a straight line at heading `yaw0`, level, braking at 3.5 m/s²
    /// to 7 m/s from `brake_s` until `end_s` (100 Hz IMU, 10 Hz GNSS velocity of 1σ
    /// `sd`); `each(bank, t)` after every IMU sample.
    fn straight_braking(
        g: &mut YawGsf,
        yaw0: f64,
        brake_s: f64,
        end_s: f64,
        sd: f64,
        mut each: impl FnMut(&YawGsf, f64),
    ) {
        let dt = 0.01;
        let (mut t, mut speed, mut next_gnss) = (0.0, 14.0, 0.0);
        while t < end_s {
            let a = if t > brake_s && speed > 7.0 {
                -3.5
            } else {
                0.0
            };
            g.predict(&Vector3::zeros(), &(Vector3::new(a, 0.0, -G0) * dt), dt);
            speed += a * dt;
            t += dt;
            if t >= next_gnss {
                let v = Vector3::new(speed * yaw0.cos(), speed * yaw0.sin(), 0.0);
                g.fuse_velocity((t * 1e6) as u64, &v, sd, 0.0);
                next_gnss += 0.1;
            }
            each(g, t);
        }
    }

    /// A car cruising at 14 m/s brakes at 3.5 m/s² to 7 m/s in a straight line, level.
    /// The attitude references level on the specific force; without the along-track
    /// acceleration taken out, the braking leans them towards a vertical 20° off at
    /// nearly the full gain (|f| is 6 % above g): 5.9° off by the end of the braking, and
    /// the bank takes its heading from that very manoeuvre. With it, 1.2° (the low-pass's
    /// lag at the braking's start and end).
    #[test]
    fn braking_in_a_straight_line_keeps_the_references_level() {
        for yaw0 in [0.3f64, 2.0, -2.5] {
            let mut g = YawGsf::default();
            g.init_ahrs(&UnitQuaternion::identity());
            let mut worst_tilt = 0.0f64;
            straight_braking(&mut g, yaw0, 5.0, 12.0, 0.3, |g, _| {
                if let Some((r, p)) = g.tilt() {
                    worst_tilt = worst_tilt.max(r.abs()).max(p.abs());
                }
            });
            assert!(
                worst_tilt < 1.5f64.to_radians(),
                "yaw0 {yaw0}: references tilted {}°",
                worst_tilt.to_degrees()
            );
            let (y, _) = g.yaw().expect("converged");
            let e = wrap_pi(y - yaw0).abs();
            assert!(e < 3f64.to_radians(), "yaw0 {yaw0}: {}°", e.to_degrees());
        }
    }

    /// References started 12° off in pitch (the main filter levelled while the car
    /// accelerated), then 12 s at a steady 14 m/s, then braking at 3.5 m/s². With the
    /// references levelling at the normal gain and the velocity EKFs started at once, the
    /// tilt error's false accelerations collapsed every model's yaw σ from 36° to 4°
    /// before any manoeuvre, and the braking could not turn the nearest model to the
    /// heading: 23° off at σ 3–7° (the consumer car cut in at 15 s). Now the references
    /// level first (gain 1 for 3 s, the velocity EKFs after): the models' yaw σ is still
    /// 19° when the braking starts (4.5° before), and the bank finds the heading.
    #[test]
    fn references_level_before_the_yaw_models_start() {
        for yaw0 in [100f64.to_radians(), 0.3, -2.5] {
            let mut g = YawGsf::default();
            g.init_ahrs(&UnitQuaternion::from_euler_angles(
                0.0,
                12f64.to_radians(),
                0.0,
            ));
            let mut sd_before = None;
            straight_braking(&mut g, yaw0, 12.0, 16.0, 0.5, |g, t| {
                if t > 11.9 && sd_before.is_none() {
                    sd_before = Some(
                        g.m.iter()
                            .map(|m| m.p[(2, 2)].sqrt())
                            .fold(f64::INFINITY, f64::min),
                    );
                }
            });
            let sd = sd_before.unwrap().to_degrees();
            assert!(
                sd > 15.0,
                "yaw0 {yaw0}: model yaw σ {sd}° before any manoeuvre"
            );
            let (y, var) = g.yaw().expect("converged");
            let e = wrap_pi(y - yaw0).abs().to_degrees();
            assert!(
                e < 5.0,
                "yaw0 {yaw0}: {e}° (σ {}°)",
                var.sqrt().to_degrees()
            );
        }
    }
}
