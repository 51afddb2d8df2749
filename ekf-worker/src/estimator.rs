//! The one interface every estimator variant implements.
//!
//! Samples are fed in time order (sensor clock, µs). After any `feed_*` call the caller
//! may read [`Estimator::state`]; it is always a complete [`NavState`] whose `status`
//! and `flags` say how far it can be trusted (an estimator that cannot vouch for its
//! output says so there — it never returns NaN: non-finite internal values cause a
//! re-initialisation and `SolutionStatus::Invalid`).

use common::msg::{BaroSample, GnssFix, ImuSample, MagSample, NavState};

/// Bounds shared by the variants' rest tests: the `eskf` stationary detector and
/// alignment, the `thesis` rest start and the `px4` vehicle-at-rest input (each test
/// combines them with its own; one value here so that the variants agree on what rest is).
pub mod rest {
    /// GNSS speed (horizontal; the `thesis` takes the 3D one) under which the receiver
    /// reports the vehicle at rest, m/s (a receiver's speed noise at rest is a few cm/s).
    pub const SPEED_MPS: f64 = 0.5;
    /// Largest spread of the specific force about its mean still taken for rest, m/s²
    /// RMS: an idling piston engine shakes the IMU by 1–2.5 m/s² while the vehicle stands
    /// still; manoeuvres show in the rate and in the mean specific force instead.
    pub const VIBRATION_RMS_MPS2: f64 = 2.5;
    /// Largest difference of the mean specific force's magnitude from gravity at rest,
    /// m/s²: a raw consumer accelerometer's bias and scale error read 10.5 m/s² at rest.
    pub const SPECIFIC_FORCE_TOL_MPS2: f64 = 1.2;
}

/// Why an input sample was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum InputError {
    /// A field is NaN, infinite or outside its physical range.
    #[error("sample rejected: field `{0}` is not finite or out of range")]
    Invalid(&'static str),
    /// The sample is older than one already processed.
    #[error("sample time {t_us} µs is before the last processed time {last_us} µs")]
    TimeBackwards {
        /// Time of the sample.
        t_us: u64,
        /// Time already reached.
        last_us: u64,
    },
    /// The same IMU time stamp twice.
    #[error("duplicate IMU sample at {0} µs")]
    Duplicate(u64),
}

/// GNSS fixes an estimator did not use, counted by the reason it can name. A fix is
/// counted once, under the first reason that refused it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct GnssRefusals {
    /// Invalid field, duplicate or backwards time stamp.
    pub invalid: u32,
    /// Fix type below 3-D (none or 2-D).
    pub no_3d_fix: u32,
    /// Fewer satellites than required (only when the receiver reports a count).
    pub few_satellites: u32,
    /// Dilution of precision above the limit (only when reported).
    pub dop: u32,
    /// Reported horizontal accuracy above the limit.
    pub hacc: u32,
    /// Reported vertical accuracy above the limit.
    pub vacc: u32,
    /// Reported speed accuracy above the limit.
    pub sacc: u32,
    /// Quality checks passed for less than the settling time.
    pub settling: u32,
    /// Arrived before the filter was aligned (levelled).
    pub before_alignment: u32,
    /// The same position and velocity again (frozen receiver output).
    pub frozen: u32,
    /// Older than the fusion horizon can use.
    pub too_late: u32,
    /// Position innovation outside its gate.
    pub pos_gate: u32,
    /// Velocity innovation outside its gate.
    pub vel_gate: u32,
}

impl GnssRefusals {
    /// All reasons as `(name, count)`, in declaration order.
    pub fn list(&self) -> [(&'static str, u32); 13] {
        [
            ("invalid", self.invalid),
            ("no_3d_fix", self.no_3d_fix),
            ("few_satellites", self.few_satellites),
            ("dop", self.dop),
            ("hacc", self.hacc),
            ("vacc", self.vacc),
            ("sacc", self.sacc),
            ("settling", self.settling),
            ("before_alignment", self.before_alignment),
            ("frozen", self.frozen),
            ("too_late", self.too_late),
            ("pos_gate", self.pos_gate),
            ("vel_gate", self.vel_gate),
        ]
    }
    /// Sum over all reasons.
    pub fn total(&self) -> u64 {
        self.list().iter().map(|(_, n)| u64::from(*n)).sum()
    }
}

/// 1σ of a receiver's slowly varying position error (north/east per axis, down), m:
/// the fix's `hacc`/√2 and `vacc` when it reports them, else the defaults given. A
/// filter whose GNSS measurement noise is white averages this error away, so the
/// `thesis` and `px4` variants add it to their reported position σ (EQUATIONS-thesis.md
/// I-20).
pub(crate) fn receiver_slow_error_sd(fix: &GnssFix, ne_default: f64, d_default: f64) -> (f64, f64) {
    (
        fix.hacc_m
            .map_or(ne_default, |a| a / core::f64::consts::SQRT_2),
        fix.vacc_m.unwrap_or(d_default),
    )
}

/// How an estimator used its GNSS input: what it fused, what it refused and why, the
/// accuracies it assumed where the receiver reported none.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct GnssReport {
    /// Fixes fed.
    pub fed: u32,
    /// Fixes that updated the state (fused or reset to).
    pub used: u32,
    /// Fixes not used, by reason.
    pub refused: GnssRefusals,
    /// Resets of position to GNSS after continuous rejection.
    pub timeout_resets: u32,
    /// Fixes whose horizontal accuracy was unknown (a default per fix type was used).
    pub hacc_unknown: u32,
    /// Fixes without vertical velocity (horizontal velocity fused only).
    pub vd_unknown: u32,
    /// Fixes without any velocity that were given one from the positions
    /// (`VelocityFromPositions`).
    pub vel_derived: u32,
    /// Fixes without a satellite count (the satellite check was skipped).
    pub nsv_unknown: u32,
    /// Horizontal position 1σ assumed for unknown accuracies at the end of the run
    /// (default refined from the innovations), m.
    pub hacc_assumed_m: Option<f64>,
    /// Velocity 1σ assumed for unknown speed accuracies at the end of the run, m/s.
    pub sacc_assumed_mps: Option<f64>,
    /// Time of the first fused fix after the first fix that passed the quality checks,
    /// s (`None` before).
    pub first_use_after_s: Option<f64>,
    /// Latency subtracted from the fix time stamps at the end of the run, s (`None`
    /// where the variant does not report it).
    pub latency_s: Option<f64>,
    /// Latency that fits the fixes best so far (`crate::latency`), s; `None` while it
    /// is not observable.
    pub latency_fit_s: Option<f64>,
}

/// Where the declination in use came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DeclinationSource {
    /// The `mag_declination_deg` parameter (given, or its default before the first fix).
    Parameter,
    /// The World Magnetic Model at the first fix (`common::wmm`).
    Model,
}

/// How an estimator used its magnetometer: the declination and where it came from, and
/// the field-strength check against the World Magnetic Model.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct MagReport {
    /// Declination in use, degrees east of true north (`None`: no magnetometer use).
    pub declination_deg: Option<f64>,
    /// Its 1σ when it came from the model, degrees.
    pub declination_sd_deg: Option<f64>,
    /// Where it came from.
    pub declination_source: Option<DeclinationSource>,
    /// Measured field strength off the model's intensity at the first fix, fraction.
    pub strength_deviation: Option<f64>,
    /// The strength check found uncorrected iron: magnetometer-bias and heading σ raised.
    pub strength_failed: bool,
}

/// The unmodelled attitude errors that `eskf` (EQUATIONS.md §17) and `thesis`
/// (EQUATIONS-thesis.md I-21) add to their reported roll/pitch/yaw σ: an alignment floor
/// and the gyro scale-factor error a turn leaves, `s · |ω̄| · τ`, with `|ω̄|` the
/// bias-corrected body-rate magnitude low-passed over `τ` (about the time constant of the
/// GNSS aiding that removes it).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct UnmodelledAttitude {
    /// `|ω̄|`, rad/s.
    rate_lp: f64,
}

impl UnmodelledAttitude {
    /// `τ`, s.
    pub(crate) const TAU_S: f64 = 10.0;

    /// One IMU interval of `dt_s` at body-rate magnitude `rate_rad_s` (a non-finite rate
    /// is skipped).
    pub(crate) fn add_rate(&mut self, rate_rad_s: f64, dt_s: f64) {
        if rate_rad_s.is_finite() {
            self.rate_lp += (rate_rad_s - self.rate_lp) * (dt_s / Self::TAU_S).min(1.0);
        }
    }

    /// The variance to add, rad²: `floor² + (s · |ω̄| · τ)²`.
    pub(crate) fn variance(&self, floor_rad: f64, scale_sd: f64) -> f64 {
        floor_rad.powi(2) + (scale_sd * self.rate_lp * Self::TAU_S).powi(2)
    }
}

/// Named, typed parameter value (for `param get|set`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum ParamValue {
    /// A real number.
    F64(f64),
    /// A switch.
    Bool(bool),
}

/// Errors of parameter access.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParamError {
    /// No such parameter.
    #[error("unknown parameter `{0}`")]
    Unknown(String),
    /// Wrong type or out of range.
    #[error("invalid value for `{0}`: {1}")]
    Invalid(String, String),
}

/// An estimator variant.
pub trait Estimator: Send {
    /// Variant name (`thesis`, `eskf`, `px4`).
    fn variant(&self) -> &'static str;
    /// Feed one IMU sample: predicts the state to `imu.t_us`.
    fn feed_imu(&mut self, imu: &ImuSample) -> Result<(), InputError>;
    /// Feed one GNSS fix (its `t_us` is the time of validity).
    fn feed_gnss(&mut self, fix: &GnssFix) -> Result<(), InputError>;
    /// Feed one barometer sample.
    fn feed_baro(&mut self, baro: &BaroSample) -> Result<(), InputError>;
    /// Feed one magnetometer sample.
    fn feed_mag(&mut self, mag: &MagSample) -> Result<(), InputError>;
    /// The current navigation state with its health.
    fn state(&self) -> NavState;
    /// How the GNSS input was used so far (fused, refused by reason). Variants that
    /// do not count it (`px4`: EKF2's gates are internal) report nothing (all zero).
    fn gnss_report(&self) -> GnssReport {
        GnssReport::default()
    }
    /// How the magnetometer was used (declination, field-strength check); variants
    /// without that bookkeeping report nothing.
    fn mag_report(&self) -> MagReport {
        MagReport::default()
    }
    /// Reset to the uninitialised state (keeps parameters).
    fn reset(&mut self);
    /// List of `(name, value)` parameters.
    fn params(&self) -> Vec<(String, ParamValue)>;
    /// Set one parameter.
    fn set_param(&mut self, name: &str, value: ParamValue) -> Result<(), ParamError>;
}

/// Horizontal velocity for receivers that report none (an NMEA `GGA`-only receiver, a
/// position-only bridge): the least-squares slope of the last second of 3-D fixes'
/// positions ([`VelocityFromPositions::WINDOW_US`], at least three fixes over 0.4 s). The
/// slope is the velocity at the window's mean time, about half a window before the fix;
/// its σ (`sacc_mps`) is the slope's own (from the fit's residuals, at least
/// [`VelocityFromPositions::MIN_POS_NOISE_M`] of position noise) plus that lag times
/// [`VelocityFromPositions::ACCEL_TYPICAL_MPS2`]. Without it the yaw estimator bank, which
/// needs a velocity, never aligns a heading, and the filters dead-reckon on an unknown one.
#[derive(Debug, Clone)]
pub struct VelocityFromPositions {
    frame: Option<common::geo::LocalNed>,
    /// `(t_us, n_m, e_m)`, oldest first, at most `RING`.
    ring: [(u64, f64, f64); Self::RING],
    len: usize,
    /// The last fix given a derived velocity.
    last_emit_us: Option<u64>,
}

impl Default for VelocityFromPositions {
    fn default() -> Self {
        Self {
            frame: None,
            ring: [(0, 0.0, 0.0); Self::RING],
            len: 0,
            last_emit_us: None,
        }
    }
}

impl VelocityFromPositions {
    const RING: usize = 64;
    /// Window of the fit, µs.
    pub(crate) const WINDOW_US: u64 = 1_000_000;
    /// Least position noise assumed per fix, m.
    pub(crate) const MIN_POS_NOISE_M: f64 = 0.05;
    /// Acceleration the lag of the slope is costed at, m/s².
    pub(crate) const ACCEL_TYPICAL_MPS2: f64 = 1.0;
    /// Largest σ of a derived velocity for a filter without a speed-accuracy limit of
    /// its own (the others pass their `gnss_max_sacc`), m/s.
    pub(crate) const MAX_SD_MPS: f64 = 1.0;

    /// Whether the receiver reported a horizontal velocity with the fix (as N/E or ground
    /// speed and course): then nothing is derived for it.
    pub fn reported(fix: &GnssFix) -> bool {
        fix.vel_n_mps.zip(fix.vel_e_mps).is_some()
            || fix.ground_speed_mps.zip(fix.course_deg).is_some()
    }

    /// The fix as fed when it has a horizontal velocity (as N/E or ground speed and
    /// course); without one, a copy with the derived velocity when the window allows, and
    /// how long before the fix that velocity is valid, s (0 for the fix as fed).
    pub fn fill(&mut self, fix: &GnssFix, max_sd_mps: f64) -> (GnssFix, f64) {
        let mut out = *fix;
        if !(fix.fix.is_3d() && fix.lat_deg.is_finite() && fix.lon_deg.is_finite()) {
            return (out, 0.0);
        }
        let frame = *self
            .frame
            .get_or_insert_with(|| common::geo::LocalNed::new(fix.lat_deg, fix.lon_deg, 0.0));
        let ned = frame.to_ned(fix.lat_deg, fix.lon_deg, 0.0);
        // A repeated stamp: nothing new. A step back in time: a new time line.
        if self.len > 0 && fix.t_us == self.ring[self.len - 1].0 {
            return (out, 0.0);
        }
        if self.len > 0 && fix.t_us < self.ring[self.len - 1].0 {
            self.len = 0;
            self.last_emit_us = None;
        }
        // Keep the window: drop fixes older than it.
        let keep_from = fix.t_us.saturating_sub(Self::WINDOW_US);
        let first = self.ring[..self.len]
            .iter()
            .position(|r| r.0 >= keep_from)
            .unwrap_or(self.len);
        self.ring.copy_within(first..self.len, 0);
        self.len -= first;
        if self.len == Self::RING {
            self.ring.copy_within(1..Self::RING, 0);
            self.len -= 1;
        }
        self.ring[self.len] = (fix.t_us, ned[0], ned[1]);
        self.len += 1;
        if Self::reported(fix) || self.len < 3 {
            return (out, 0.0);
        }
        // One velocity per window: two from overlapping windows share their fixes and
        // errors, and fused as independent they would vouch for twice what they know.
        if self.last_emit_us.is_some_and(|t| t >= self.ring[0].0) {
            return (out, 0.0);
        }
        let w = &self.ring[..self.len];
        let span = (w[self.len - 1].0 - w[0].0) as f64 * 1e-6;
        if span < 0.4 - 1e-6 {
            return (out, 0.0);
        }
        let m = self.len as f64;
        let t = |r: &(u64, f64, f64)| (r.0 - w[0].0) as f64 * 1e-6;
        let tm = w.iter().map(t).sum::<f64>() / m;
        let (nm, em) = (
            w.iter().map(|r| r.1).sum::<f64>() / m,
            w.iter().map(|r| r.2).sum::<f64>() / m,
        );
        let stt: f64 = w.iter().map(|r| (t(r) - tm).powi(2)).sum();
        if stt <= 0.0 {
            return (out, 0.0);
        }
        let vn = w.iter().map(|r| (t(r) - tm) * (r.1 - nm)).sum::<f64>() / stt;
        let ve = w.iter().map(|r| (t(r) - tm) * (r.2 - em)).sum::<f64>() / stt;
        // Residual position noise per axis, from both axes' fits.
        let sse: f64 = w
            .iter()
            .map(|r| {
                let dt = t(r) - tm;
                (r.1 - nm - vn * dt).powi(2) + (r.2 - em - ve * dt).powi(2)
            })
            .sum();
        let dof = (2.0 * (m - 2.0)).max(1.0);
        let s_pos = (sse / dof).sqrt().max(Self::MIN_POS_NOISE_M);
        let sd_slope = s_pos / stt.sqrt();
        let lag_s = span - tm;
        let sd = sd_slope.hypot(Self::ACCEL_TYPICAL_MPS2 * lag_s);
        // Too uncertain (an acceleration inside the window, a noisy receiver): the fix
        // goes in with its position only, not refused for a speed accuracy it never
        // claimed.
        if !(vn.is_finite() && ve.is_finite() && sd.is_finite()) || sd > max_sd_mps {
            return (out, 0.0);
        }
        out.vel_n_mps = Some(vn);
        out.vel_e_mps = Some(ve);
        out.vel_d_mps = None;
        out.sacc_mps = Some(sd);
        self.last_emit_us = Some(fix.t_us);
        (out, lag_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::FixType;

    impl VelocityFromPositions {
        fn fill_t(&mut self, f: &GnssFix) -> (GnssFix, f64) {
            self.fill(f, 1.0)
        }
    }

    /// A position-only fix at `t_s` on a track moving north-east at (vn, ve) m/s with a
    /// north acceleration `an`.
    fn fix(t_s: f64, vn: f64, ve: f64, an: f64) -> GnssFix {
        let r = 6_378_137.0;
        let n = vn * t_s + 0.5 * an * t_s * t_s;
        let e = ve * t_s;
        GnssFix {
            t_us: (t_s * 1e6).round() as u64,
            fix: FixType::Fix3D,
            lat_deg: 50.0 + (n / r).to_degrees(),
            lon_deg: 14.0 + (e / (r * 50f64.to_radians().cos())).to_degrees(),
            height_ellipsoid_m: 300.0,
            ..Default::default()
        }
    }

    #[test]
    fn velocity_from_positions_once_per_window_with_its_lag() {
        let mut d = VelocityFromPositions::default();
        let mut got = Vec::new();
        for k in 0..=30 {
            let t = k as f64 * 0.2;
            let (f, lag) = d.fill_t(&fix(t, 10.0, -5.0, 0.0));
            if let (Some(n), Some(e)) = (f.vel_n_mps, f.vel_e_mps) {
                got.push((t, n, e, lag, f.sacc_mps.unwrap()));
                assert_eq!(f.vel_d_mps, None);
            }
        }
        // Not before three fixes over 0.4 s; then one per second (windows apart).
        assert_eq!(got.first().map(|g| g.0), Some(0.4));
        for w in got.windows(2) {
            assert!(w[1].0 - w[0].0 >= 0.99, "{got:?}");
        }
        for (_, n, e, lag, sd) in &got {
            assert!((n - 10.0).abs() < 0.02 && (e + 5.0).abs() < 0.02, "{n} {e}");
            assert!(*lag > 0.19 && *lag <= 0.5, "lag {lag}");
            assert!(
                *sd >= VelocityFromPositions::ACCEL_TYPICAL_MPS2 * lag,
                "sd {sd}"
            );
        }
    }

    #[test]
    fn the_derived_velocity_is_the_one_half_a_window_back() {
        // Accelerating at 2 m/s²: the slope is the velocity at the window's mean time.
        let mut d = VelocityFromPositions::default();
        let mut last = None;
        for k in 0..=10 {
            let t = k as f64 * 0.1;
            let (f, lag) = d.fill_t(&fix(t, 5.0, 0.0, 2.0));
            if let Some(n) = f.vel_n_mps {
                last = Some((t, n, lag));
            }
        }
        let (t, n, lag) = last.expect("a derived velocity");
        // (The test's spherical Earth is 0.1 % off the ellipsoid the helper uses.)
        assert!(
            (n - (5.0 + 2.0 * (t - lag))).abs() < 0.01,
            "{n} at {t} − {lag}"
        );
    }

    #[test]
    fn a_receivers_own_velocity_and_bad_fixes_are_left_alone() {
        let mut d = VelocityFromPositions::default();
        for k in 0..10 {
            let mut f = fix(k as f64 * 0.2, 3.0, 0.0, 0.0);
            f.vel_n_mps = Some(3.1);
            f.vel_e_mps = Some(0.0);
            let (g, lag) = d.fill(&f, 1.0);
            assert_eq!((g, lag), (f, 0.0));
        }
        // A 2-D fix, a time step back: nothing derived from them.
        let mut f2 = fix(2.2, 3.0, 0.0, 0.0);
        f2.fix = FixType::Fix2D;
        assert_eq!(d.fill(&f2, 1.0).0.vel_n_mps, None);
        assert_eq!(d.fill_t(&fix(1.0, 3.0, 0.0, 0.0)).0.vel_n_mps, None);
    }

    #[test]
    fn a_new_time_line_derives_again_and_a_repeated_stamp_changes_nothing() {
        let mut d = VelocityFromPositions::default();
        let n = (0..=10)
            .filter(|k| d.fill_t(&fix(100.0 + *k as f64 * 0.2, 4.0, 0.0, 0.0)).1 > 0.0)
            .count();
        assert!(n >= 1);
        // The same stamp again: no velocity, and the window is kept.
        assert_eq!(d.fill_t(&fix(102.0, 4.0, 0.0, 0.0)).1, 0.0);
        // The clock restarts at 0: velocities again within the new time line's first
        // second (the old emission time does not block them).
        let again = (0..=5).any(|k| d.fill_t(&fix(k as f64 * 0.2, 4.0, 0.0, 0.0)).1 > 0.0);
        assert!(again);
    }
}
