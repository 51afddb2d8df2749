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
