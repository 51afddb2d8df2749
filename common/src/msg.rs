//! Message schema of every uavnav topic.
//!
//! Every message is a plain `serde` struct, encoded with postcard inside the envelope of
//! [`crate::wire`] (schema version, message kind, per-source sequence number). Times are
//! microseconds on the **sensor clock** (`t_us`, monotonic, any epoch) unless a field says
//! UTC. Frames: body FRD, navigation NED. Units: SI unless the name says otherwise.
//!
//! Optional values are `Option`s: a receiver that does not report vertical velocity gives
//! `None`, never `0.0` and never NaN. Producers must not put NaN or infinities into any
//! field; [`Validate::validate`] checks that, and consumers call it on every message.

use serde::{Deserialize, Serialize};

/// Short, bounded name used for vehicles, nodes and estimator ids (no allocation).
pub type Name = heapless::String<32>;

/// Make a [`Name`] from a string, truncating nothing: `None` if it is longer than 32 bytes.
pub fn name(s: &str) -> Option<Name> {
    let mut n = Name::new();
    n.push_str(s).ok()?;
    Some(n)
}

/// Error returned by [`Validate::validate`]: the name of the first offending field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("field `{field}` is not finite, out of its physical range or out of order")]
pub struct InvalidField {
    /// Name of the offending field.
    pub field: &'static str,
}

/// Checks that a message carries only finite values inside physical ranges.
pub trait Validate {
    /// `Ok(())` if every field is finite and plausible.
    fn validate(&self) -> Result<(), InvalidField>;
}

fn fin(field: &'static str, v: f64) -> Result<(), InvalidField> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(InvalidField { field })
    }
}
fn fin3(field: &'static str, v: &[f64; 3]) -> Result<(), InvalidField> {
    v.iter().try_for_each(|x| fin(field, *x))
}
fn fin_opt(field: &'static str, v: Option<f64>) -> Result<(), InvalidField> {
    v.map_or(Ok(()), |x| fin(field, x))
}
fn range(field: &'static str, v: f64, lo: f64, hi: f64) -> Result<(), InvalidField> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(InvalidField { field })
    }
}

// ---------------------------------------------------------------------------------------
// IMU
// ---------------------------------------------------------------------------------------

/// Inertial data of one IMU sample: either point samples or integrated increments.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum ImuData {
    /// Point samples at `t_us`.
    Rate {
        /// Angular rate, body FRD, rad/s.
        gyro_rad_s: [f64; 3],
        /// Specific force, body FRD, m/s².
        accel_mps2: [f64; 3],
    },
    /// Increments integrated over `dt_s`, the interval ending at `t_us`
    /// (coning and sculling already compensated by the producer).
    Delta {
        /// Integration interval, s.
        dt_s: f64,
        /// Angle increment, body FRD, rad.
        dtheta_rad: [f64; 3],
        /// Velocity increment (of specific force), body FRD, m/s.
        dvel_mps: [f64; 3],
    },
}

/// Bit flags of sensor clipping (saturation) during a sample interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ClipFlags(pub u8);

impl ClipFlags {
    /// Gyro x, y, z saturated (bits 0–2).
    pub const GYRO_X: u8 = 1 << 0;
    /// Gyro y saturated.
    pub const GYRO_Y: u8 = 1 << 1;
    /// Gyro z saturated.
    pub const GYRO_Z: u8 = 1 << 2;
    /// Accelerometer x saturated (bits 3–5).
    pub const ACCEL_X: u8 = 1 << 3;
    /// Accelerometer y saturated.
    pub const ACCEL_Y: u8 = 1 << 4;
    /// Accelerometer z saturated.
    pub const ACCEL_Z: u8 = 1 << 5;
    /// Any gyro axis saturated.
    pub fn gyro(self) -> bool {
        self.0 & 0b0000_0111 != 0
    }
    /// Any accelerometer axis saturated.
    pub fn accel(self) -> bool {
        self.0 & 0b0011_1000 != 0
    }
}

/// One IMU sample (topic `raw/imu`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    /// Sample time (end of the interval for increments), sensor clock, µs.
    pub t_us: u64,
    /// Rates or increments.
    pub data: ImuData,
    /// Sensor temperature, °C.
    pub temp_c: Option<f64>,
    /// Saturation flags.
    pub clip: ClipFlags,
}

impl ImuSample {
    /// Angular rate and specific force, whichever form the sample has
    /// (increments are divided by their interval).
    pub fn rate_and_force(&self) -> ([f64; 3], [f64; 3]) {
        match self.data {
            ImuData::Rate {
                gyro_rad_s,
                accel_mps2,
            } => (gyro_rad_s, accel_mps2),
            ImuData::Delta {
                dt_s,
                dtheta_rad,
                dvel_mps,
            } => {
                let k = if dt_s > 0.0 { 1.0 / dt_s } else { 0.0 };
                (
                    [dtheta_rad[0] * k, dtheta_rad[1] * k, dtheta_rad[2] * k],
                    [dvel_mps[0] * k, dvel_mps[1] * k, dvel_mps[2] * k],
                )
            }
        }
    }
}

impl Validate for ImuSample {
    fn validate(&self) -> Result<(), InvalidField> {
        match &self.data {
            ImuData::Rate {
                gyro_rad_s,
                accel_mps2,
            } => {
                fin3("gyro_rad_s", gyro_rad_s)?;
                fin3("accel_mps2", accel_mps2)?;
                // 50 rad/s (2860 °/s) and 50 g are far beyond any MEMS range used here.
                for g in gyro_rad_s {
                    range("gyro_rad_s", *g, -50.0, 50.0)?;
                }
                for a in accel_mps2 {
                    range("accel_mps2", *a, -500.0, 500.0)?;
                }
            }
            ImuData::Delta {
                dt_s,
                dtheta_rad,
                dvel_mps,
            } => {
                range("dt_s", *dt_s, 1e-6, 1.0)?;
                fin3("dtheta_rad", dtheta_rad)?;
                fin3("dvel_mps", dvel_mps)?;
                for g in dtheta_rad {
                    range("dtheta_rad", *g / dt_s, -50.0, 50.0)?;
                }
                for a in dvel_mps {
                    range("dvel_mps", *a / dt_s, -500.0, 500.0)?;
                }
            }
        }
        fin_opt("temp_c", self.temp_c)
    }
}

/// Most samples one [`ImuBatch`] carries.
pub const IMU_BATCH_MAX: usize = 32;

/// Consecutive IMU samples in one message (topic `raw/imu_batch`): the optional batching
/// of `sensor-publisher --imu-batch N`. It trades latency for wake-ups: the oldest sample
/// waits `(N − 1)` sample periods for the batch to fill, and every stage downstream is
/// woken once per batch instead of once per sample. Samples are in time order (strictly
/// increasing `t_us`), 1 to [`IMU_BATCH_MAX`] of them. Samples on `raw/imu` and batches
/// on `raw/imu_batch` are the same stream in two forms; a publisher sends one of them.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ImuBatch {
    /// The samples, oldest first.
    pub samples: heapless::Vec<ImuSample, IMU_BATCH_MAX>,
}

impl ImuBatch {
    /// The newest sample.
    pub fn last(&self) -> Option<&ImuSample> {
        self.samples.last()
    }
}

impl Validate for ImuBatch {
    fn validate(&self) -> Result<(), InvalidField> {
        if self.samples.is_empty() {
            return Err(InvalidField {
                field: "samples (empty)",
            });
        }
        let mut prev: Option<u64> = None;
        for s in &self.samples {
            s.validate()?;
            if prev.is_some_and(|p| s.t_us <= p) {
                return Err(InvalidField {
                    field: "samples[].t_us (not increasing)",
                });
            }
            prev = Some(s.t_us);
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Magnetometer, barometer
// ---------------------------------------------------------------------------------------

/// One magnetometer sample (topic `raw/mag`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MagSample {
    /// Sample time, sensor clock, µs.
    pub t_us: u64,
    /// Magnetic flux density, body FRD, µT.
    pub field_ut: [f64; 3],
}

impl Validate for MagSample {
    fn validate(&self) -> Result<(), InvalidField> {
        for m in &self.field_ut {
            range("field_ut", *m, -5000.0, 5000.0)?;
        }
        Ok(())
    }
}

/// One barometer sample (topic `raw/baro`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BaroSample {
    /// Sample time, sensor clock, µs.
    pub t_us: u64,
    /// Static pressure, Pa.
    pub pressure_pa: f64,
    /// Sensor temperature, °C.
    pub temp_c: Option<f64>,
}

impl Validate for BaroSample {
    fn validate(&self) -> Result<(), InvalidField> {
        range("pressure_pa", self.pressure_pa, 100.0, 120_000.0)?;
        fin_opt("temp_c", self.temp_c)
    }
}

// ---------------------------------------------------------------------------------------
// GNSS
// ---------------------------------------------------------------------------------------

/// GNSS fix type, numbered as in the replay format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, Default)]
pub enum FixType {
    /// No fix.
    #[default]
    NoFix = 0,
    /// Dead reckoning only (receiver-internal), not usable as a fix.
    DeadReckoning = 1,
    /// 2-D fix.
    Fix2D = 2,
    /// 3-D fix.
    Fix3D = 3,
    /// Differential (SBAS/DGNSS).
    Dgnss = 4,
    /// RTK float.
    RtkFloat = 5,
    /// RTK fixed.
    RtkFixed = 6,
}

impl FixType {
    /// From the replay/`fix` number.
    pub fn from_code(c: u8) -> Option<Self> {
        Some(match c {
            0 => Self::NoFix,
            1 => Self::DeadReckoning,
            2 => Self::Fix2D,
            3 => Self::Fix3D,
            4 => Self::Dgnss,
            5 => Self::RtkFloat,
            6 => Self::RtkFixed,
            _ => return None,
        })
    }
    /// The replay/`fix` number.
    pub fn code(self) -> u8 {
        self as u8
    }
    /// True for a 3-D (or better) position fix.
    pub fn is_3d(self) -> bool {
        self >= Self::Fix3D
    }
}

/// UTC date and time as reported by a receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct UtcTime {
    /// Year (e.g. 2026).
    pub year: u16,
    /// Month 1–12.
    pub month: u8,
    /// Day 1–31.
    pub day: u8,
    /// Hour 0–23.
    pub hour: u8,
    /// Minute 0–59.
    pub minute: u8,
    /// Second 0–60 (leap second allowed).
    pub second: u8,
    /// Nanoseconds 0–999 999 999.
    pub nanos: u32,
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant, "chrono-compatible
/// low-level date algorithms", `days_from_civil`).
pub fn days_from_civil(year: i64, month: i64, day: i64) -> i64 {
    let y = if month <= 2 { year - 1 } else { year };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (month + 9) % 12;
    let doy = (153 * mp + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Proleptic Gregorian `(year, month, day)` of a day count since 1970-01-01 (inverse of
/// [`days_from_civil`]).
pub fn civil_from_days(days: i64) -> (i64, u8, u8) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u8;
    let m = (if mp < 10 { mp + 3 } else { mp - 9 }) as u8;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

const US_PER_DAY: i64 = 86_400_000_000;

impl UtcTime {
    /// Microseconds since 1970-01-01T00:00:00 (a leap second counts as second 59).
    pub fn unix_us(&self) -> i64 {
        let day = days_from_civil(self.year.into(), self.month.into(), self.day.into());
        let s = i64::from(self.hour) * 3600
            + i64::from(self.minute) * 60
            + i64::from(self.second.min(59));
        day * US_PER_DAY + s * 1_000_000 + i64::from(self.nanos / 1000)
    }

    /// The time `unix_us` microseconds after 1970-01-01T00:00:00 (µs resolution).
    pub fn from_unix_us(unix_us: i64) -> Self {
        let day = unix_us.div_euclid(US_PER_DAY);
        let rem = unix_us.rem_euclid(US_PER_DAY);
        let (y, m, d) = civil_from_days(day);
        Self {
            year: y.clamp(0, i64::from(u16::MAX)) as u16,
            month: m,
            day: d,
            hour: (rem / 3_600_000_000) as u8,
            minute: (rem / 60_000_000 % 60) as u8,
            second: (rem / 1_000_000 % 60) as u8,
            nanos: (rem % 1_000_000 * 1000) as u32,
        }
    }

    /// This time advanced by `dt_us` microseconds (negative goes back), across day,
    /// month and year boundaries.
    pub fn advanced_by_us(&self, dt_us: i64) -> Self {
        Self::from_unix_us(self.unix_us().saturating_add(dt_us))
    }

    /// True if every field is inside its calendar range.
    pub fn is_valid(&self) -> bool {
        (1980..=2200).contains(&self.year)
            && (1..=12).contains(&self.month)
            && (1..=31).contains(&self.day)
            && self.hour < 24
            && self.minute < 60
            && self.second <= 60
            && self.nanos < 1_000_000_000
    }
}

/// One GNSS fix (topic `raw/gnss`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct GnssFix {
    /// Time of validity of the fix, sensor clock, µs.
    pub t_us: u64,
    /// UTC of the fix, if the receiver gave it.
    pub utc: Option<UtcTime>,
    /// Fix type.
    pub fix: FixType,
    /// Satellites used.
    pub num_sv: u8,
    /// Geodetic latitude WGS-84, degrees.
    pub lat_deg: f64,
    /// Longitude WGS-84, degrees.
    pub lon_deg: f64,
    /// Height above the WGS-84 ellipsoid, m.
    pub height_ellipsoid_m: f64,
    /// Height above mean sea level, m.
    pub height_msl_m: Option<f64>,
    /// Velocity north, m/s.
    pub vel_n_mps: Option<f64>,
    /// Velocity east, m/s.
    pub vel_e_mps: Option<f64>,
    /// Velocity down, m/s.
    pub vel_d_mps: Option<f64>,
    /// Ground speed, m/s.
    pub ground_speed_mps: Option<f64>,
    /// Course over ground, degrees true, [0, 360).
    pub course_deg: Option<f64>,
    /// Horizontal position accuracy (1σ), m.
    pub hacc_m: Option<f64>,
    /// Vertical position accuracy (1σ), m.
    pub vacc_m: Option<f64>,
    /// Speed accuracy (1σ), m/s.
    pub sacc_mps: Option<f64>,
    /// Horizontal dilution of precision.
    pub hdop: Option<f64>,
    /// Vertical dilution of precision.
    pub vdop: Option<f64>,
    /// Position dilution of precision.
    pub pdop: Option<f64>,
}

impl GnssFix {
    /// NED velocity if all three components are known.
    pub fn vel_ned_mps(&self) -> Option<[f64; 3]> {
        Some([self.vel_n_mps?, self.vel_e_mps?, self.vel_d_mps?])
    }
}

impl Validate for GnssFix {
    fn validate(&self) -> Result<(), InvalidField> {
        range("lat_deg", self.lat_deg, -90.0, 90.0)?;
        range("lon_deg", self.lon_deg, -180.0, 180.0)?;
        range(
            "height_ellipsoid_m",
            self.height_ellipsoid_m,
            -2000.0,
            100_000.0,
        )?;
        fin_opt("height_msl_m", self.height_msl_m)?;
        for (f, v) in [
            ("vel_n_mps", self.vel_n_mps),
            ("vel_e_mps", self.vel_e_mps),
            ("vel_d_mps", self.vel_d_mps),
            ("ground_speed_mps", self.ground_speed_mps),
        ] {
            if let Some(v) = v {
                range(f, v, -2000.0, 2000.0)?;
            }
        }
        if let Some(c) = self.course_deg {
            range("course_deg", c, -360.0, 360.0)?;
        }
        for (f, v) in [
            ("hacc_m", self.hacc_m),
            ("vacc_m", self.vacc_m),
            ("sacc_mps", self.sacc_mps),
            ("hdop", self.hdop),
            ("vdop", self.vdop),
            ("pdop", self.pdop),
        ] {
            if let Some(v) = v {
                range(f, v, 0.0, 1.0e6)?;
            }
        }
        if let Some(u) = &self.utc {
            if !u.is_valid() {
                return Err(InvalidField { field: "utc" });
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Navigation state
// ---------------------------------------------------------------------------------------

/// Overall quality of a navigation solution, as the estimator vouches for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, Default)]
pub enum SolutionStatus {
    /// Not usable (not initialised, diverged, or bad input).
    #[default]
    Invalid = 0,
    /// Initialising / aligning; attitude may be usable, position not.
    Aligning = 1,
    /// Usable but degraded (dead reckoning, no heading aiding, large σ).
    Degraded = 2,
    /// Fully aided and healthy.
    Valid = 3,
}

/// Bit flags describing what the estimator is doing (field `NavState::flags`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct NavFlags(pub u32);

impl NavFlags {
    /// Roll and pitch usable.
    pub const ATTITUDE_VALID: u32 = 1 << 0;
    /// Heading usable.
    pub const HEADING_VALID: u32 = 1 << 1;
    /// Velocity usable.
    pub const VELOCITY_VALID: u32 = 1 << 2;
    /// Horizontal position usable.
    pub const POSITION_VALID: u32 = 1 << 3;
    /// Height usable.
    pub const HEIGHT_VALID: u32 = 1 << 4;
    /// Initial alignment complete.
    pub const ALIGNED: u32 = 1 << 5;
    /// GNSS position/velocity fused in the last second.
    pub const GNSS_FUSED: u32 = 1 << 6;
    /// Magnetometer fused in the last second.
    pub const MAG_FUSED: u32 = 1 << 7;
    /// Barometer fused in the last second.
    pub const BARO_FUSED: u32 = 1 << 8;
    /// Heading from GNSS course or velocity.
    pub const HEADING_FROM_GNSS: u32 = 1 << 9;
    /// Inertial dead reckoning (no position aiding).
    pub const DEAD_RECKONING: u32 = 1 << 10;
    /// IMU clipping seen in the last second.
    pub const IMU_CLIPPING: u32 = 1 << 11;
    /// Some input was rejected (NaN, out of range, time jump) in the last second.
    pub const BAD_INPUT: u32 = 1 << 12;
    /// Filter was reset or re-initialised in the last second.
    pub const REINITIALISED: u32 = 1 << 13;
    /// GNSS measurement rejected by its innovation gate in the last second.
    pub const GNSS_REJECTED: u32 = 1 << 14;
    /// Stationary (zero-velocity) condition detected.
    pub const STATIONARY: u32 = 1 << 15;
    /// Vibration level above the configured limit.
    pub const HIGH_VIBRATION: u32 = 1 << 16;

    /// True if every bit of `mask` is set.
    pub fn has(self, mask: u32) -> bool {
        self.0 & mask == mask
    }
    /// Set or clear the bits of `mask`.
    pub fn set(&mut self, mask: u32, on: bool) {
        if on {
            self.0 |= mask
        } else {
            self.0 &= !mask
        }
    }
}

/// Normalised innovation test ratios (innovation² / (gate² · innovation variance)):
/// below 1 passes the gate. `None` when the source was not fused recently.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct TestRatios {
    /// GNSS horizontal position.
    pub gnss_pos: Option<f32>,
    /// GNSS velocity.
    pub gnss_vel: Option<f32>,
    /// Height (barometer or GNSS).
    pub height: Option<f32>,
    /// Heading / yaw aiding (course, magnetometer heading).
    pub heading: Option<f32>,
    /// 3-axis magnetometer.
    pub mag: Option<f32>,
}

impl TestRatios {
    /// The largest ratio present, or 0 if none.
    pub fn max(&self) -> f32 {
        [
            self.gnss_pos,
            self.gnss_vel,
            self.height,
            self.heading,
            self.mag,
        ]
        .into_iter()
        .flatten()
        .fold(0.0, f32::max)
    }
}

/// Counts of state resets, so consumers can tell a jump from motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct ResetCounters {
    /// Attitude (quaternion / yaw) resets.
    pub attitude: u16,
    /// Horizontal velocity resets.
    pub vel_ne: u16,
    /// Vertical velocity resets.
    pub vel_d: u16,
    /// Horizontal position resets.
    pub pos_ne: u16,
    /// Height resets.
    pub pos_d: u16,
    /// Full re-initialisations.
    pub reinit: u16,
}

/// One-sigma uncertainties of a navigation state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct NavSigma {
    /// Position north, east, down, m.
    pub pos_ned_m: [f64; 3],
    /// Velocity NED, m/s.
    pub vel_ned_mps: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub att_rad: [f64; 3],
    /// Gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Accelerometer bias, m/s².
    pub accel_bias_mps2: [f64; 3],
    /// Barometric reference: reference pressure p0 in Pa, or offset in m (see
    /// [`BaroReference`]).
    pub baro_ref: f64,
}

/// The barometric reference an estimator keeps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub enum BaroReference {
    /// Reference pressure p0 of the barometric formula, Pa (thesis).
    P0Pa(f64),
    /// Offset between barometric and ellipsoidal height, m.
    OffsetM(f64),
    /// No barometer in use.
    #[default]
    None,
}

/// A navigation solution (topics `nav/<id>` and, wrapped, `nav/selected`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct NavState {
    /// Time of the solution, sensor clock, µs.
    pub t_us: u64,
    /// Estimator instance id (e.g. `eskf-a`).
    pub estimator_id: Name,
    /// Estimator variant (`thesis`, `eskf`, `px4`).
    pub variant: Name,
    /// Overall status.
    pub status: SolutionStatus,
    /// Detail flags ([`NavFlags`] constants).
    pub flags: NavFlags,
    /// Attitude quaternion body FRD → NED, `[w, x, y, z]`, unit norm.
    pub quat_nb: [f64; 4],
    /// Roll (φ), degrees, ±180.
    pub roll_deg: f64,
    /// Pitch (θ), degrees, ±90.
    pub pitch_deg: f64,
    /// Yaw (ψ), true heading, degrees, [0, 360).
    pub yaw_deg: f64,
    /// Velocity NED, m/s.
    pub vel_ned_mps: [f64; 3],
    /// Velocity in body FRD, m/s.
    pub vel_body_mps: [f64; 3],
    /// Geodetic latitude WGS-84, degrees.
    pub lat_deg: f64,
    /// Longitude WGS-84, degrees.
    pub lon_deg: f64,
    /// Height above the WGS-84 ellipsoid, m.
    pub height_m: f64,
    /// Bias-corrected angular rate, body FRD, rad/s.
    pub rate_body_rad_s: [f64; 3],
    /// Bias-corrected specific force, body FRD, m/s².
    pub accel_body_mps2: [f64; 3],
    /// Estimated gyro bias, body FRD, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Estimated accelerometer bias, body FRD, m/s² (zero if not estimated).
    pub accel_bias_mps2: [f64; 3],
    /// Barometric reference.
    pub baro_ref: BaroReference,
    /// Estimated Earth magnetic field, NED, µT (if estimated).
    pub mag_earth_ut: Option<[f64; 3]>,
    /// Estimated magnetometer bias, body FRD, µT (if estimated).
    pub mag_bias_ut: Option<[f64; 3]>,
    /// Estimated wind north/east, m/s (if estimated).
    pub wind_ne_mps: Option<[f64; 2]>,
    /// One-sigma uncertainties.
    pub sigma: NavSigma,
    /// Innovation test ratios.
    pub test_ratios: TestRatios,
    /// Reset counters.
    pub resets: ResetCounters,
    /// Inputs rejected so far (NaN, out of range, time errors).
    pub rejected_inputs: u32,
}

impl Validate for NavState {
    fn validate(&self) -> Result<(), InvalidField> {
        let q = &self.quat_nb;
        q.iter().try_for_each(|x| fin("quat_nb", *x))?;
        let n = q.iter().map(|x| x * x).sum::<f64>();
        if (n - 1.0).abs() > 1e-3 {
            return Err(InvalidField { field: "quat_nb" });
        }
        fin("roll_deg", self.roll_deg)?;
        fin("pitch_deg", self.pitch_deg)?;
        fin("yaw_deg", self.yaw_deg)?;
        fin3("vel_ned_mps", &self.vel_ned_mps)?;
        fin3("vel_body_mps", &self.vel_body_mps)?;
        range("lat_deg", self.lat_deg, -90.0, 90.0)?;
        range("lon_deg", self.lon_deg, -180.0, 180.0)?;
        fin("height_m", self.height_m)?;
        fin3("rate_body_rad_s", &self.rate_body_rad_s)?;
        fin3("accel_body_mps2", &self.accel_body_mps2)?;
        fin3("gyro_bias_rad_s", &self.gyro_bias_rad_s)?;
        fin3("accel_bias_mps2", &self.accel_bias_mps2)?;
        match self.baro_ref {
            BaroReference::P0Pa(v) | BaroReference::OffsetM(v) => fin("baro_ref", v)?,
            BaroReference::None => {}
        }
        let s = &self.sigma;
        for (f, v) in [
            ("sigma.pos_ned_m", &s.pos_ned_m),
            ("sigma.vel_ned_mps", &s.vel_ned_mps),
            ("sigma.att_rad", &s.att_rad),
        ] {
            fin3(f, v)?;
            if v.iter().any(|x| *x < 0.0) {
                return Err(InvalidField { field: f });
            }
        }
        Ok(())
    }
}

/// Why the selector chose the current source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum SelectReason {
    /// First healthy candidate.
    #[default]
    Initial,
    /// Another candidate was clearly better for the hysteresis time.
    Better,
    /// The previous source's liveliness token disappeared.
    SourceLost,
    /// The previous source stopped its heartbeat / stream.
    SourceTimeout,
    /// The previous source declared itself invalid.
    SourceInvalid,
    /// Operator override.
    Manual,
}

/// The selected navigation stream (topic `nav/selected`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct SelectedNav {
    /// The state of the selected estimator (its `estimator_id` is the source).
    pub nav: NavState,
    /// Number of switches since the selector started.
    pub switches: u32,
    /// Reason for the last switch.
    pub reason: SelectReason,
    /// True if selection is manually overridden.
    pub manual: bool,
}

// ---------------------------------------------------------------------------------------
// Health, link statistics, vibration
// ---------------------------------------------------------------------------------------

/// Role of a node in the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum NodeRole {
    /// Sensor publisher.
    #[default]
    SensorPublisher,
    /// Estimator worker.
    EkfWorker,
    /// Selector.
    Selector,
    /// CAN gateway.
    CanGateway,
    /// RS-232 console.
    Rs232Console,
    /// Ground station.
    Ground,
    /// Sensor-board firmware.
    Firmware,
    /// MAVLink gateway (added last: older payloads keep their variant indices).
    MavlinkGateway,
}

/// Health of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, Default)]
pub enum HealthState {
    /// Starting up.
    #[default]
    Starting,
    /// Working normally.
    Ok,
    /// Working with reduced function.
    Degraded,
    /// Not working.
    Failed,
}

/// Serial/IBL link statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct LinkStats {
    /// Bytes received.
    pub bytes: u64,
    /// Frames decoded correctly.
    pub frames_ok: u64,
    /// Frames with a bad checksum.
    pub checksum_errors: u64,
    /// Frames missing according to sequence counters.
    pub lost_frames: u64,
    /// Times the decoder had to skip bytes to find a frame start.
    pub resyncs: u64,
    /// Times the link was (re)opened.
    pub reconnects: u32,
}

/// Periodic heartbeat of every node (topic `health/<node>`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Heartbeat {
    /// Node name.
    pub node: Name,
    /// Role.
    pub role: NodeRole,
    /// Health.
    pub state: HealthState,
    /// Milliseconds since the node started.
    pub uptime_ms: u64,
    /// Messages received / processed since start.
    pub msgs_in: u64,
    /// Messages published since start.
    pub msgs_out: u64,
    /// Messages dropped as invalid (bad schema, corrupt, NaN) since start.
    pub msgs_rejected: u64,
    /// Link statistics, for nodes that own a serial link.
    pub link: Option<LinkStats>,
}

/// Vibration metrics over a reporting window (topic `raw/vibration`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct VibrationMetrics {
    /// End of the window, sensor clock, µs.
    pub t_us: u64,
    /// RMS of high-passed specific force per axis, m/s².
    pub accel_rms_mps2: [f64; 3],
    /// RMS of high-passed angular rate per axis, rad/s.
    pub gyro_rms_rad_s: [f64; 3],
    /// Peak |specific force| in the window, m/s².
    pub accel_peak_mps2: f64,
    /// Accelerometer clipping events since start.
    pub accel_clip_count: u32,
    /// Gyro clipping events since start.
    pub gyro_clip_count: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imu_batch_validate_wants_samples_in_time_order_and_valid() {
        let s = |t_us, g: f64| ImuSample {
            t_us,
            data: ImuData::Rate {
                gyro_rad_s: [g, 0.0, 0.0],
                accel_mps2: [0.0, 0.0, -9.81],
            },
            temp_c: None,
            clip: ClipFlags::default(),
        };
        let mut b = ImuBatch::default();
        assert_eq!(b.validate().unwrap_err().field, "samples (empty)");
        b.samples.extend([s(10, 0.0), s(20, 0.0)]);
        assert!(b.validate().is_ok());
        assert_eq!(b.last().map(|x| x.t_us), Some(20));
        b.samples.push(s(20, 0.0)).unwrap();
        assert_eq!(
            b.validate().unwrap_err().field,
            "samples[].t_us (not increasing)"
        );
        b.samples.pop();
        b.samples.push(s(30, f64::NAN)).unwrap();
        assert_eq!(b.validate().unwrap_err().field, "gyro_rad_s");
    }

    #[test]
    fn imu_validate_rejects_nan_and_absurd() {
        let mut s = ImuSample {
            t_us: 0,
            data: ImuData::Rate {
                gyro_rad_s: [0.0; 3],
                accel_mps2: [0.0, 0.0, -9.81],
            },
            temp_c: None,
            clip: ClipFlags::default(),
        };
        assert!(s.validate().is_ok());
        s.data = ImuData::Rate {
            gyro_rad_s: [f64::NAN, 0.0, 0.0],
            accel_mps2: [0.0; 3],
        };
        assert_eq!(s.validate().unwrap_err().field, "gyro_rad_s");
        s.data = ImuData::Rate {
            gyro_rad_s: [0.0; 3],
            accel_mps2: [1e9, 0.0, 0.0],
        };
        assert_eq!(s.validate().unwrap_err().field, "accel_mps2");
    }

    #[test]
    fn delta_converts_to_rate() {
        let s = ImuSample {
            t_us: 0,
            data: ImuData::Delta {
                dt_s: 0.005,
                dtheta_rad: [0.005, 0.0, 0.0],
                dvel_mps: [0.0, 0.0, -0.049],
            },
            temp_c: None,
            clip: ClipFlags(ClipFlags::ACCEL_Z),
        };
        let (w, f) = s.rate_and_force();
        assert!((w[0] - 1.0).abs() < 1e-12);
        assert!((f[2] + 9.8).abs() < 1e-9);
        assert!(s.clip.accel() && !s.clip.gyro());
    }

    #[test]
    fn gnss_validate() {
        let mut g = GnssFix {
            lat_deg: 50.0,
            lon_deg: 14.0,
            height_ellipsoid_m: 300.0,
            ..Default::default()
        };
        assert!(g.validate().is_ok());
        g.lat_deg = 91.0;
        assert_eq!(g.validate().unwrap_err().field, "lat_deg");
    }

    #[test]
    fn utc_arithmetic() {
        assert_eq!(days_from_civil(1970, 1, 1), 0);
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        let u = UtcTime {
            year: 2026,
            month: 12,
            day: 31,
            hour: 23,
            minute: 59,
            second: 59,
            nanos: 500_000_000,
        };
        let v = u.advanced_by_us(700_000);
        assert_eq!(
            (v.year, v.month, v.day, v.hour, v.minute, v.second, v.nanos),
            (2027, 1, 1, 0, 0, 0, 200_000_000)
        );
        assert_eq!(v.advanced_by_us(-700_000), u);
        // 2026-12-12T00:00:00Z is 1 797 033 600 s after the epoch (`date -u -d 2026-12-12 +%s`).
        let d = UtcTime {
            year: 2026,
            month: 12,
            day: 12,
            ..Default::default()
        };
        assert_eq!(d.unix_us(), 1_797_033_600_000_000);
    }

    #[test]
    fn test_ratio_max() {
        let t = TestRatios {
            gnss_pos: Some(0.3),
            mag: Some(1.5),
            ..Default::default()
        };
        assert_eq!(t.max(), 1.5);
        assert_eq!(TestRatios::default().max(), 0.0);
    }
}
