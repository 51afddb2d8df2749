//! Synthetic flights for testing and benchmarking the estimators.
//!
//! A kinematic trajectory (stationary start, straight acceleration, then a level
//! circuit of straight legs and coordinated turns at a given bank angle), the exact IMU
//! measurements it implies in the same local-level NED mechanisation the filter uses
//! (Earth rotation, transport rate, Coriolis and normal gravity included when
//! `earth_rotation` is set), and seeded sensor error models (white noise, constant
//! biases, Gauss–Markov GNSS position errors, barometer offset, magnetometer bias).
//! [`run`] feeds a scenario to any [`Estimator`] and [`RunResult`] holds the error
//! statistics against the generated truth.

use common::msg::{
    BaroSample, ClipFlags, FixType, GnssFix, ImuData, ImuSample, MagSample, NavState,
};
use nalgebra::{UnitQuaternion, Vector3};

use crate::estimator::Estimator;
use common::geo::{self, CurvilinearNed as Origin};

/// Parameters of a synthetic flight.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Noise seed.
    pub seed: u64,
    /// Length, s.
    pub duration_s: f64,
    /// IMU rate, Hz.
    pub imu_rate_hz: f64,
    /// Produce `ImuData::Delta` increments instead of point rates.
    pub delta_imu: bool,
    /// Stationary time at the start, s.
    pub static_s: f64,
    /// Longitudinal acceleration to cruise speed, m/s².
    pub accel_mps2: f64,
    /// Cruise ground speed, m/s.
    pub speed_mps: f64,
    /// Duration of each straight leg of the circuit, s.
    pub leg_s: f64,
    /// Bank angle of the (90°) turns, degrees.
    pub bank_deg: f64,
    /// Roll-in / roll-out time of a turn, s.
    pub roll_in_s: f64,
    /// Initial heading, degrees.
    pub heading0_deg: f64,
    /// Start point (lat deg, lon deg, ellipsoidal height m).
    pub origin: (f64, f64, f64),
    /// Model Earth rotation, transport rate and Coriolis in the IMU data.
    pub earth_rotation: bool,
    /// Gyro white noise, rad/s/√Hz.
    pub gyro_noise: f64,
    /// Accelerometer white noise, m/s²/√Hz.
    pub accel_noise: f64,
    /// 1σ of the constant gyro bias per axis, rad/s.
    pub gyro_bias_sd: f64,
    /// 1σ of the constant accelerometer bias per axis, m/s².
    pub accel_bias_sd: f64,
    /// GNSS rate, Hz.
    pub gnss_rate_hz: f64,
    /// 1σ of the correlated horizontal GNSS error per axis, m.
    pub gnss_pos_gm_sd: f64,
    /// 1σ of the white horizontal GNSS error per axis, m.
    pub gnss_pos_white_sd: f64,
    /// 1σ of the correlated vertical GNSS error, m.
    pub gnss_hgt_gm_sd: f64,
    /// Correlation time of the GNSS position error, s.
    pub gnss_tau_s: f64,
    /// 1σ of the GNSS velocity error per axis, m/s.
    pub gnss_vel_sd: f64,
    /// Reported horizontal accuracy, m.
    pub gnss_hacc: f64,
    /// Reported vertical accuracy, m.
    pub gnss_vacc: f64,
    /// Reported speed accuracy, m/s.
    pub gnss_sacc: f64,
    /// GNSS antenna position in body FRD, m.
    pub antenna_frd_m: [f64; 3],
    /// Barometer rate, Hz.
    pub baro_rate_hz: f64,
    /// Barometric altitude white noise, m.
    pub baro_noise_m: f64,
    /// Barometric altitude offset (pressure altitude − ellipsoidal height), m.
    pub baro_offset_m: f64,
    /// Magnetometer rate, Hz.
    pub mag_rate_hz: f64,
    /// Earth field, NED, µT.
    pub mag_field_ned_ut: [f64; 3],
    /// Magnetometer white noise per axis, µT.
    pub mag_noise_ut: f64,
    /// 1σ of the residual magnetometer bias per axis, µT.
    pub mag_bias_sd_ut: f64,
    /// Constant wind (north, east), m/s, reached over the 20 s after the take-off
    /// acceleration (a smooth ramp, included in the IMU's specific force); the aircraft
    /// flies with zero sideslip, its nose along the air-relative velocity.
    pub wind_ne_mps: [f64; 2],
}

impl Default for SynthConfig {
    /// The thesis unit's sensors (`shared/docs/thesis.md`) on a light aircraft circuit.
    fn default() -> Self {
        Self {
            seed: 1,
            duration_s: 300.0,
            imu_rate_hz: 200.0,
            delta_imu: false,
            static_s: 20.0,
            accel_mps2: 2.0,
            speed_mps: 50.0,
            leg_s: 40.0,
            bank_deg: 30.0,
            roll_in_s: 3.0,
            heading0_deg: 60.0,
            origin: (49.7, 14.0, 500.0),
            earth_rotation: true,
            gyro_noise: 0.9_f64.to_radians() / 60.0,
            accel_noise: 99e-6 * 9.806_65,
            gyro_bias_sd: 0.05_f64.to_radians(),
            accel_bias_sd: 0.02,
            gnss_rate_hz: 5.0,
            gnss_pos_gm_sd: 1.4,
            gnss_pos_white_sd: 0.54,
            gnss_hgt_gm_sd: 2.8,
            gnss_tau_s: 300.0,
            gnss_vel_sd: 0.08,
            gnss_hacc: 1.5,
            gnss_vacc: 3.0,
            gnss_sacc: 0.15,
            antenna_frd_m: [0.5, 0.0, -0.3],
            baro_rate_hz: 25.0,
            baro_noise_m: 0.3,
            baro_offset_m: 15.0,
            mag_rate_hz: 50.0,
            mag_field_ned_ut: [19.0, 0.8, 45.0],
            mag_noise_ut: 0.4,
            mag_bias_sd_ut: 0.5,
            wind_ne_mps: [0.0, 0.0],
        }
    }
}

/// One generated input, in time order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SynthEvent {
    /// IMU sample; the index into [`Scenario::truth`] of its time.
    Imu(ImuSample, usize),
    /// GNSS fix.
    Gnss(GnssFix),
    /// Barometer sample.
    Baro(BaroSample),
    /// Magnetometer sample.
    Mag(MagSample),
}

/// True state at one IMU time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// Time, µs.
    pub t_us: u64,
    /// Position, local NED about [`SynthConfig::origin`], m.
    pub p_ned_m: [f64; 3],
    /// Velocity NED, m/s.
    pub vel_ned_mps: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub att_rad: [f64; 3],
}

/// A generated flight.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The configuration it came from.
    pub config: SynthConfig,
    /// Inputs in time order.
    pub events: Vec<SynthEvent>,
    /// Truth at every IMU sample.
    pub truth: Vec<Truth>,
}

/// SplitMix64 + Box–Muller: a small, seeded normal generator.
#[derive(Debug, Clone)]
struct Rng(u64, Option<f64>);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        if let Some(z) = self.1.take() {
            return z;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let a = core::f64::consts::TAU * u2;
        self.1 = Some(r * a.sin());
        r * a.cos()
    }
    fn vec3(&mut self, sd: f64) -> Vector3<f64> {
        Vector3::new(self.normal() * sd, self.normal() * sd, self.normal() * sd)
    }
}

/// Kinematic profile: speed, speed rate, yaw rate, yaw-rate rate at time `t`.
struct Profile {
    static_s: f64,
    accel: f64,
    speed: f64,
    t_cruise: f64,
    leg_s: f64,
    turn_rate: f64,
    roll_in: f64,
    turn_const: f64,
}

impl Profile {
    fn new(c: &SynthConfig) -> Self {
        let g = 9.806_65;
        let turn_rate = g * c.bank_deg.to_radians().tan() / c.speed_mps.max(1.0);
        let roll_in = c.roll_in_s.max(0.1);
        let turn_const = (core::f64::consts::FRAC_PI_2 / turn_rate.max(1e-6) - roll_in).max(0.0);
        Self {
            static_s: c.static_s,
            accel: c.accel_mps2,
            speed: c.speed_mps,
            t_cruise: c.static_s + c.speed_mps / c.accel_mps2.max(1e-3),
            leg_s: c.leg_s,
            turn_rate,
            roll_in,
            turn_const,
        }
    }
    /// Wind ramp factor and its rate: smoothstep over 20 s from the end of the take-off
    /// acceleration.
    fn wind_ramp(&self, t: f64) -> (f64, f64) {
        let u = ((t - self.t_cruise) / 20.0).clamp(0.0, 1.0);
        (u * u * (3.0 - 2.0 * u), 6.0 * u * (1.0 - u) / 20.0)
    }
    fn speed(&self, t: f64) -> (f64, f64) {
        if t < self.static_s {
            (0.0, 0.0)
        } else if t < self.t_cruise {
            (self.accel * (t - self.static_s), self.accel)
        } else {
            (self.speed, 0.0)
        }
    }
    /// Yaw rate: a trapezoid (roll-in, constant, roll-out) after every leg.
    fn yaw_rate(&self, t: f64) -> f64 {
        if t < self.t_cruise {
            return 0.0;
        }
        let turn_len = 2.0 * self.roll_in + self.turn_const;
        let period = self.leg_s + turn_len;
        let tau = (t - self.t_cruise) % period;
        if tau < self.leg_s {
            return 0.0;
        }
        let u = tau - self.leg_s;
        let r = self.turn_rate;
        if u < self.roll_in {
            r * u / self.roll_in
        } else if u < self.roll_in + self.turn_const {
            r
        } else {
            r * (turn_len - u).max(0.0) / self.roll_in
        }
    }
    fn bank(&self, t: f64) -> f64 {
        let (v, _) = self.speed(t);
        (v * self.yaw_rate(t) / 9.806_65).atan()
    }
}

/// Generate a flight.
pub fn generate(c: &SynthConfig) -> Scenario {
    let mut rng = Rng(
        c.seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0x1234_5678,
        None,
    );
    let prof = Profile::new(c);
    let origin = Origin::new(c.origin.0, c.origin.1, c.origin.2);
    let dt = 1.0 / c.imu_rate_hz;
    let n = (c.duration_s * c.imu_rate_hz).round() as usize;
    let bg = rng.vec3(c.gyro_bias_sd);
    let ba = rng.vec3(c.accel_bias_sd);
    let bm = rng.vec3(c.mag_bias_sd_ut);
    let mn = Vector3::from(c.mag_field_ned_ut);
    let lever = Vector3::from(c.antenna_frd_m);
    let sd_g = c.gyro_noise * c.imu_rate_hz.sqrt();
    let sd_a = c.accel_noise * c.imu_rate_hz.sqrt();
    let mut gm = Vector3::zeros();
    let mut events = Vec::with_capacity(n + n / 2);
    let mut truth = Vec::with_capacity(n + 1);
    let mut psi = c.heading0_deg.to_radians();
    let wind = Vector3::new(c.wind_ne_mps[0], c.wind_ne_mps[1], 0.0);
    let mut p = Vector3::zeros();
    let (mut next_gnss, mut next_baro, mut next_mag) = (0.0, 0.0, 0.0);
    let mut prev_w: Option<(Vector3<f64>, Vector3<f64>)> = None;
    const SUB: usize = 8;
    for k in 0..=n {
        let t = k as f64 * dt;
        if k > 0 {
            // Advance yaw and position from t − dt to t (trapezoid on sub-steps).
            let h = dt / SUB as f64;
            for j in 0..SUB {
                let t0 = t - dt + j as f64 * h;
                let (v0, _) = prof.speed(t0);
                let (v1, _) = prof.speed(t0 + h);
                let r0 = prof.yaw_rate(t0);
                let r1 = prof.yaw_rate(t0 + h);
                let psi1 = psi + 0.5 * (r0 + r1) * h;
                let vel0 =
                    Vector3::new(v0 * psi.cos(), v0 * psi.sin(), 0.0) + wind * prof.wind_ramp(t0).0;
                let vel1 = Vector3::new(v1 * psi1.cos(), v1 * psi1.sin(), 0.0)
                    + wind * prof.wind_ramp(t0 + h).0;
                p += (vel0 + vel1) * (0.5 * h);
                psi = psi1;
            }
        }
        let (v, vdot) = prof.speed(t);
        let r = prof.yaw_rate(t);
        let eps = 1e-4;
        let rdot = (prof.yaw_rate(t + eps) - prof.yaw_rate((t - eps).max(0.0)))
            / (t + eps - (t - eps).max(0.0));
        let phi = prof.bank(t);
        let phidot =
            (prof.bank(t + eps) - prof.bank((t - eps).max(0.0))) / (t + eps - (t - eps).max(0.0));
        let (ramp, ramp_rate) = prof.wind_ramp(t);
        let vel = Vector3::new(v * psi.cos(), v * psi.sin(), 0.0) + wind * ramp;
        let acc = Vector3::new(
            vdot * psi.cos() - v * r * psi.sin(),
            vdot * psi.sin() + v * r * psi.cos(),
            0.0,
        ) + wind * ramp_rate;
        let _ = rdot;
        let q = UnitQuaternion::from_euler_angles(phi, 0.0, psi);
        let lat = origin.lat_at(p.x);
        let hgt = origin.h0_m() - p.z;
        let g_n = Vector3::new(0.0, 0.0, geo::normal_gravity(lat, hgt));
        let (w_in, w_cor) = if c.earth_rotation {
            let w_ie = Vector3::from(geo::earth_rate_ned(lat));
            let w_en = Vector3::from(geo::transport_rate_ned(lat, hgt, vel.into()));
            (w_ie + w_en, 2.0 * w_ie + w_en)
        } else {
            (Vector3::zeros(), Vector3::zeros())
        };
        // Euler kinematics with θ = 0: ω_nb = [φ̇, ψ̇ sin φ, ψ̇ cos φ].
        let w_nb = Vector3::new(phidot, r * phi.sin(), r * phi.cos());
        let w_ib = w_nb + q.inverse_transform_vector(&w_in);
        let f_b = q.inverse_transform_vector(&(acc - g_n + w_cor.cross(&vel)));
        truth.push(Truth {
            t_us: (t * 1e6).round() as u64,
            p_ned_m: [p.x, p.y, p.z],
            vel_ned_mps: [vel.x, vel.y, vel.z],
            att_rad: [phi, 0.0, psi],
        });
        let t_us = (t * 1e6).round() as u64;
        let wm = w_ib + bg + rng.vec3(sd_g);
        let fm = f_b + ba + rng.vec3(sd_a);
        let data = if c.delta_imu {
            match prev_w {
                Some((w0, f0)) => {
                    let dth = (w0 + wm) * (0.5 * dt) + w0.cross(&wm) * (dt * dt / 12.0);
                    let dv_lin = (f0 + fm) * (0.5 * dt);
                    let dv = dv_lin + dth.cross(&dv_lin) * 0.5;
                    Some(ImuData::Delta {
                        dt_s: dt,
                        dtheta_rad: dth.into(),
                        dvel_mps: dv.into(),
                    })
                }
                None => None,
            }
        } else {
            Some(ImuData::Rate {
                gyro_rad_s: wm.into(),
                accel_mps2: fm.into(),
            })
        };
        prev_w = Some((wm, fm));
        if let Some(data) = data {
            events.push(SynthEvent::Imu(
                ImuSample {
                    t_us,
                    data,
                    temp_c: Some(25.0),
                    clip: ClipFlags::default(),
                },
                truth.len() - 1,
            ));
        }
        if t + 1e-9 >= next_mag {
            next_mag += 1.0 / c.mag_rate_hz;
            let m = q.inverse_transform_vector(&mn) + bm + rng.vec3(c.mag_noise_ut);
            events.push(SynthEvent::Mag(MagSample {
                t_us,
                field_ut: m.into(),
            }));
        }
        if t + 1e-9 >= next_baro {
            next_baro += 1.0 / c.baro_rate_hz;
            let hb = hgt + c.baro_offset_m + rng.normal() * c.baro_noise_m;
            events.push(SynthEvent::Baro(BaroSample {
                t_us,
                pressure_pa: common::atmosphere::isa_pressure(hb),
                temp_c: Some(15.0),
            }));
        }
        if t + 1e-9 >= next_gnss {
            let gdt = 1.0 / c.gnss_rate_hz;
            next_gnss += gdt;
            let a = (-gdt / c.gnss_tau_s).exp();
            let s = (1.0 - a * a).sqrt();
            gm = Vector3::new(
                a * gm.x + s * c.gnss_pos_gm_sd * rng.normal(),
                a * gm.y + s * c.gnss_pos_gm_sd * rng.normal(),
                a * gm.z + s * c.gnss_hgt_gm_sd * rng.normal(),
            );
            let white = Vector3::new(
                rng.normal() * c.gnss_pos_white_sd,
                rng.normal() * c.gnss_pos_white_sd,
                rng.normal() * c.gnss_pos_white_sd * 2.0,
            );
            let p_ant = p + q * lever + gm + white;
            let v_ant = vel + q * w_nb.cross(&lever) + rng.vec3(c.gnss_vel_sd);
            let (la, lo, h) = origin.to_llh(p_ant.into());
            let gs = v_ant.xy().norm();
            let mut course = v_ant.y.atan2(v_ant.x).to_degrees();
            if course < 0.0 {
                course += 360.0;
            }
            events.push(SynthEvent::Gnss(GnssFix {
                t_us,
                utc: None,
                fix: FixType::Fix3D,
                num_sv: 12,
                lat_deg: la,
                lon_deg: lo,
                height_ellipsoid_m: h,
                height_msl_m: None,
                vel_n_mps: Some(v_ant.x),
                vel_e_mps: Some(v_ant.y),
                vel_d_mps: Some(v_ant.z),
                ground_speed_mps: Some(gs),
                course_deg: Some(course),
                hacc_m: Some(c.gnss_hacc),
                vacc_m: Some(c.gnss_vacc),
                sacc_mps: Some(c.gnss_sacc),
                hdop: Some(0.9),
                vdop: Some(1.3),
                pdop: Some(1.6),
            }));
        }
    }
    Scenario {
        config: c.clone(),
        events,
        truth,
    }
}

/// How to run a scenario.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunOptions {
    /// GNSS outages `(start_s, duration_s)`: fixes inside are not fed.
    pub outages: Vec<(f64, f64)>,
    /// Statistics start at this time, s (after alignment).
    pub eval_from_s: f64,
    /// Evaluate every `eval_every`-th IMU sample (0 or 1: every sample).
    pub eval_every: usize,
}

/// Error statistics of one run against the truth.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunResult {
    /// Evaluated epochs.
    pub epochs: usize,
    /// Roll RMS error, degrees.
    pub roll_rms_deg: f64,
    /// Pitch RMS error, degrees.
    pub pitch_rms_deg: f64,
    /// Heading RMS error, degrees.
    pub yaw_rms_deg: f64,
    /// Horizontal position RMS error, m.
    pub pos_h_rms_m: f64,
    /// Vertical position RMS error, m.
    pub pos_v_rms_m: f64,
    /// Velocity RMS error (3-D), m/s.
    pub vel_rms_mps: f64,
    /// Largest horizontal position error, m.
    pub pos_h_max_m: f64,
    /// Fraction of (epoch, component) pairs inside ±3σ over position NED, velocity
    /// NED, roll, pitch and yaw.
    pub within_3sigma: f64,
    /// The smallest per-component fraction inside ±3σ.
    pub within_3sigma_min: f64,
    /// Per-component fractions inside ±3σ (position N, E, D, velocity N, E, D, roll,
    /// pitch, yaw).
    pub within_3sigma_each: [f64; 9],
    /// Horizontal error at the end of each outage, m.
    pub outage_end_h_m: Vec<f64>,
    /// Inputs the estimator rejected.
    pub rejected: usize,
    /// The last state.
    pub last: Option<NavState>,
}

fn in_outage(o: &[(f64, f64)], t: f64) -> bool {
    o.iter().any(|(s, d)| t >= *s && t < s + d)
}

/// Feed a scenario to an estimator and compare its output with the truth.
pub fn run(est: &mut dyn Estimator, sc: &Scenario, opt: &RunOptions) -> RunResult {
    let origin = Origin::new(sc.config.origin.0, sc.config.origin.1, sc.config.origin.2);
    let every = opt.eval_every.max(1);
    let mut res = RunResult::default();
    let (mut s_r, mut s_p, mut s_y, mut s_h, mut s_v, mut s_vel) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut inside = [0usize; 9];
    let mut outage_ends: Vec<(f64, Option<f64>)> =
        opt.outages.iter().map(|(s, d)| (s + d, None)).collect();
    for ev in &sc.events {
        let r = match ev {
            SynthEvent::Imu(s, _) => est.feed_imu(s),
            SynthEvent::Gnss(g) => {
                if in_outage(&opt.outages, g.t_us as f64 * 1e-6) {
                    continue;
                }
                est.feed_gnss(g)
            }
            SynthEvent::Baro(b) => est.feed_baro(b),
            SynthEvent::Mag(m) => est.feed_mag(m),
        };
        if r.is_err() {
            res.rejected += 1;
        }
        let SynthEvent::Imu(_, k) = ev else { continue };
        let tr = &sc.truth[*k];
        let t = tr.t_us as f64 * 1e-6;
        let is_last_before_end = |end: f64| t < end && t + 1.5 / sc.config.imu_rate_hz >= end;
        let need_outage = outage_ends
            .iter()
            .any(|(e, v)| v.is_none() && is_last_before_end(*e));
        if (t < opt.eval_from_s || k % every != 0) && !need_outage {
            continue;
        }
        let s = est.state();
        let p = Vector3::from(origin.to_ned(s.lat_deg, s.lon_deg, s.height_m));
        let e_p = p - Vector3::from(tr.p_ned_m);
        let e_h = e_p.xy().norm();
        for (end, v) in outage_ends.iter_mut() {
            if v.is_none() && is_last_before_end(*end) {
                *v = Some(e_h);
            }
        }
        if t < opt.eval_from_s || k % every != 0 {
            continue;
        }
        let e_v = Vector3::from(s.vel_ned_mps) - Vector3::from(tr.vel_ned_mps);
        let d = |a: f64, b: f64| super::wrap_pi(a.to_radians() - b).to_degrees();
        let e_r = d(s.roll_deg, tr.att_rad[0]);
        let e_pi = d(s.pitch_deg, tr.att_rad[1]);
        let e_y = d(s.yaw_deg, tr.att_rad[2]);
        s_r += e_r * e_r;
        s_p += e_pi * e_pi;
        s_y += e_y * e_y;
        s_h += e_h * e_h;
        s_v += e_p.z * e_p.z;
        s_vel += e_v.norm_squared();
        res.pos_h_max_m = res.pos_h_max_m.max(e_h);
        let errs = [
            e_p.x,
            e_p.y,
            e_p.z,
            e_v.x,
            e_v.y,
            e_v.z,
            e_r.to_radians(),
            e_pi.to_radians(),
            e_y.to_radians(),
        ];
        let sig = [
            s.sigma.pos_ned_m[0],
            s.sigma.pos_ned_m[1],
            s.sigma.pos_ned_m[2],
            s.sigma.vel_ned_mps[0],
            s.sigma.vel_ned_mps[1],
            s.sigma.vel_ned_mps[2],
            s.sigma.att_rad[0],
            s.sigma.att_rad[1],
            s.sigma.att_rad[2],
        ];
        for i in 0..9 {
            if errs[i].abs() <= 3.0 * sig[i] {
                inside[i] += 1;
            }
        }
        res.epochs += 1;
    }
    let n = res.epochs.max(1) as f64;
    res.roll_rms_deg = (s_r / n).sqrt();
    res.pitch_rms_deg = (s_p / n).sqrt();
    res.yaw_rms_deg = (s_y / n).sqrt();
    res.pos_h_rms_m = (s_h / n).sqrt();
    res.pos_v_rms_m = (s_v / n).sqrt();
    res.vel_rms_mps = (s_vel / n).sqrt();
    res.within_3sigma = inside.iter().sum::<usize>() as f64 / (9.0 * n);
    res.within_3sigma_min = inside.iter().map(|c| *c as f64 / n).fold(1.0, f64::min);
    res.within_3sigma_each = core::array::from_fn(|i| inside[i] as f64 / n);
    res.outage_end_h_m = outage_ends
        .iter()
        .map(|(_, v)| v.unwrap_or(f64::NAN))
        .collect();
    res.last = Some(est.state());
    res
}

/// Start time (s) of the `n`-th turn of a scenario's circuit (0-based), for placing
/// outages in a turn.
pub fn turn_start_s(c: &SynthConfig, n: usize) -> f64 {
    let p = Profile::new(c);
    let period = p.leg_s + 2.0 * p.roll_in + p.turn_const;
    p.t_cruise + p.leg_s + n as f64 * period
}

/// Duration (s) of one turn of a scenario's circuit.
pub fn turn_duration_s(c: &SynthConfig) -> f64 {
    let p = Profile::new(c);
    2.0 * p.roll_in + p.turn_const
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trajectory_is_consistent() {
        let c = SynthConfig {
            duration_s: 120.0,
            ..Default::default()
        };
        let sc = generate(&c);
        assert_eq!(sc.truth.len(), 24_001);
        let last = sc.truth.last().unwrap();
        let v = Vector3::from(last.vel_ned_mps);
        assert!((v.norm() - 50.0).abs() < 1e-9);
        // The bank in a turn reaches the configured 30°.
        let max_bank = sc.truth.iter().map(|t| t.att_rad[0]).fold(0.0, f64::max);
        assert!(
            (max_bank.to_degrees() - 30.0).abs() < 0.1,
            "{}",
            max_bank.to_degrees()
        );
        let n_gnss = sc
            .events
            .iter()
            .filter(|e| matches!(e, SynthEvent::Gnss(_)))
            .count();
        assert_eq!(n_gnss, 601);
    }
}
