//! # Flight and sensor simulator
//!
//! Deterministic (by seed), streaming simulation of the thesis navigation unit — three
//! ADXRS453 gyros, the FXOS8700 accelerometer and magnetometer, the HSC barometer and a
//! GNSS receiver — on kinematic trajectories over the WGS-84 Earth.
//!
//! ```no_run
//! use sensor_publisher::sim::{self, SimEvent};
//! let cfg = sim::scenario("circuit", 7).unwrap().with_imu_rate(500.0);
//! for ev in sim::Simulation::new(cfg).unwrap() {
//!     if let SimEvent::Imu(s) = ev { /* … */ let _ = s; }
//! }
//! ```
//!
//! - [`scenario`] builds a named [`ScenarioConfig`] (`circuit`, `uav-survey`,
//!   `multirotor`, `car`, `fixed-wing`, `static`, `accel-calibration`, `gyro-calibration`,
//!   `mag-calibration`); its `with_*` methods override duration, rates, faults and more;
//!   every field is public.
//! - [`Simulation`] is an iterator of [`SimEvent`]s in delivery order; nothing is
//!   pre-generated, so hours of `static` cost only CPU time.
//! - [`write_replay`] writes a run to a replay CSV v1 file with `truth` rows.
//! - [`Simulation::true_calibration`] gives the true sensor errors for the calibration
//!   tools to compare with.
//!
//! Trajectories are described in [`trajectory`], sensor models in [`sensors`], raw device
//! words in [`raw`], the Earth models in [`earth`].
//!
//! Each sensor draws from its own ChaCha8 stream (seed, stream = sensor index), so changing
//! one sensor's rate does not change the noise of the others.

// `!(x > 0.0)` is used on purpose: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod earth;
pub mod math;
pub mod noise;
pub mod raw;
pub mod scenarios;
pub mod sensors;
pub mod trajectory;

use common::msg::{
    BaroSample, ClipFlags, FixType, GnssFix, ImuData, ImuSample, MagSample, UtcTime,
};
use common::replay::{ReplayError, ReplayMeta, ReplayRecord, ReplayWriter, Truth};
use math::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
pub use scenarios::{Rotation, StaticInterval};
use sensors::{BaroModel, GnssModel, ImuModel, MagModel};
pub use sensors::{GnssReport, ImuCounts, SensorConfig, SensorGrade};
use std::collections::VecDeque;
use std::io::Write;
pub use trajectory::{Kinematics, Trajectory};

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// No scenario of that name.
    #[error("unknown scenario `{0}` (known: circuit, uav-survey, multirotor, car, fixed-wing, static, accel-calibration, gyro-calibration, mag-calibration)")]
    UnknownScenario(String),
    /// A configuration value is out of range.
    #[error("invalid configuration `{field}`: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// Writing the replay file failed.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// Writing the raw stream failed.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
}

/// The named scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScenarioKind {
    /// The thesis flight: a sport aircraft (45–60 m/s) taking off, flying left-hand
    /// circuits 250 m above the field with 30° bank turns, descending and landing; at
    /// least 15 minutes (more circuits for a longer duration).
    Circuit,
    /// A fixed-wing UAV (20 m/s) flying a lawn-mower pattern with 45° bank reversal
    /// turns and altitude changes between 100 and 150 m, then landing.
    UavSurvey,
    /// A multirotor: hover, climbs, translations at up to 5 m/s, a 90° and a 360° yaw
    /// rotation per loop, landing.
    Multirotor,
    /// A car on roads: 10 s parked, town streets at 14 m/s with right-angle corners,
    /// a highway stretch at 30 m/s with a long curve, braking to stops; level roads, the
    /// body rolling and pitching on its suspension. IMU 100 Hz, GNSS 10 Hz, magnetometer
    /// and barometer on (switch them off with their rates); ≥ 180 s (more loops for a
    /// longer duration).
    Car,
    /// A small fixed-wing UAV seen through its autopilot's telemetry: the `uav-survey`
    /// flight (take-off, lawn-mower legs with 45° bank reversals, landing) with the IMU
    /// at 10 Hz (low-passed at 5 Hz before sampling, as an autopilot's telemetry stream
    /// is), GNSS at 5 Hz reporting the satellite count but no accuracies and no
    /// vertical velocity, a barometer at 10 Hz and no magnetometer; default 130 s.
    FixedWing,
    /// At rest, level, for the chosen time (default 1 h).
    Static,
    /// The thesis' 36-orientation sequence: 12 positions 30° apart about each axis,
    /// 5 s static at each.
    AccelCalibration,
    /// 30 s static, then ±360° and ±90° rotations about each body axis with static
    /// pauses.
    GyroCalibration,
    /// Seven 360° turns about body z at tilts 0…180° about x, then turns about the other
    /// axes: the field direction covers the sphere.
    MagCalibration,
}

impl ScenarioKind {
    /// The scenario's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Circuit => "circuit",
            Self::UavSurvey => "uav-survey",
            Self::Multirotor => "multirotor",
            Self::Car => "car",
            Self::FixedWing => "fixed-wing",
            Self::Static => "static",
            Self::AccelCalibration => "accel-calibration",
            Self::GyroCalibration => "gyro-calibration",
            Self::MagCalibration => "mag-calibration",
        }
    }
    /// All scenarios.
    pub const ALL: [ScenarioKind; 9] = [
        Self::Circuit,
        Self::UavSurvey,
        Self::Multirotor,
        Self::Car,
        Self::FixedWing,
        Self::Static,
        Self::AccelCalibration,
        Self::GyroCalibration,
        Self::MagCalibration,
    ];
    /// Look a scenario up by name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == s)
    }
}

/// Where the scenario starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Site {
    /// Geodetic latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Ground height above MSL, m (the ellipsoidal height adds the GNSS geoid undulation).
    pub h_msl_m: f64,
    /// Initial heading (runway direction), degrees true.
    pub heading_deg: f64,
}

/// Sample rates, Hz (0 disables a stream).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    /// Gyros and accelerometer.
    pub imu_hz: f64,
    /// Magnetometer.
    pub mag_hz: f64,
    /// Barometer.
    pub baro_hz: f64,
    /// GNSS (1–10 Hz typical).
    pub gnss_hz: f64,
    /// Truth rows.
    pub truth_hz: f64,
}

impl Default for Rates {
    fn default() -> Self {
        Self {
            imu_hz: 200.0,
            mag_hz: 100.0,
            baro_hz: 50.0,
            gnss_hz: 5.0,
            truth_hz: 50.0,
        }
    }
}

/// A sensor stream, for dropouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SensorKind {
    /// Gyros and accelerometer.
    Imu,
    /// Magnetometer.
    Mag,
    /// Barometer.
    Baro,
    /// GNSS.
    Gnss,
}

/// A fault injected over `[start_s, start_s + duration_s)` (times of validity).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// The receiver reports no fix (fix type 0, last position, no velocity).
    GnssOutage {
        /// Start, s.
        start_s: f64,
        /// Duration, s.
        duration_s: f64,
    },
    /// The reported position jumps by `offset_ned_m` while accuracies stay normal.
    GnssJump {
        /// Start, s.
        start_s: f64,
        /// Duration, s.
        duration_s: f64,
        /// Offset north, east, down, m.
        offset_ned_m: V3,
    },
    /// The receiver repeats the last fix (position and velocity frozen).
    GnssFrozen {
        /// Start, s.
        start_s: f64,
        /// Duration, s.
        duration_s: f64,
    },
    /// A sensor delivers nothing.
    Dropout {
        /// Which stream.
        sensor: SensorKind,
        /// Start, s.
        start_s: f64,
        /// Duration, s.
        duration_s: f64,
    },
    /// Engine vibration amplitudes multiplied by `gain`.
    VibrationBurst {
        /// Start, s.
        start_s: f64,
        /// Duration, s.
        duration_s: f64,
        /// Amplitude factor.
        gain: f64,
    },
}

impl Fault {
    fn window(&self) -> (f64, f64) {
        match *self {
            Fault::GnssOutage {
                start_s,
                duration_s,
            }
            | Fault::GnssJump {
                start_s,
                duration_s,
                ..
            }
            | Fault::GnssFrozen {
                start_s,
                duration_s,
            }
            | Fault::Dropout {
                start_s,
                duration_s,
                ..
            }
            | Fault::VibrationBurst {
                start_s,
                duration_s,
                ..
            } => (start_s, start_s + duration_s),
        }
    }
    fn active(&self, t: f64) -> bool {
        let (a, b) = self.window();
        t >= a && t < b
    }
}

/// Everything that defines a run.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioConfig {
    /// Scenario.
    pub kind: ScenarioKind,
    /// Seed of every random process.
    pub seed: u64,
    /// Requested duration, s. Flight scenarios shorter than one complete flight are
    /// truncated; longer requests add circuits / survey legs / loops and the run lasts
    /// until the vehicle has landed (≥ the request). Other scenarios last exactly this
    /// long. `None`: the scenario default (circuit 900 s, uav-survey 600 s, multirotor
    /// 300 s, static 3600 s, calibrations their schedule).
    pub duration_s: Option<f64>,
    /// Sample rates.
    pub rates: Rates,
    /// Start site.
    pub site: Site,
    /// Sensor models.
    pub sensors: SensorConfig,
    /// Injected faults.
    pub faults: Vec<Fault>,
    /// Include Earth rotation (gyro truth and Coriolis). Default true.
    pub earth_rotation: bool,
    /// Also emit [`SimEvent::Raw`] device words.
    pub raw_words: bool,
    /// Grade of the inertial and magnetic sensors [`ScenarioConfig::sensors`] was built
    /// with (set by [`ScenarioConfig::with_sensor_grade`]; for the record).
    pub sensor_grade: SensorGrade,
}

/// The named scenario with its default configuration.
pub fn scenario(name: &str, seed: u64) -> Result<ScenarioConfig, SimError> {
    let kind =
        ScenarioKind::from_name(name).ok_or_else(|| SimError::UnknownScenario(name.to_string()))?;
    Ok(ScenarioConfig::new(kind, seed))
}

impl ScenarioConfig {
    /// Default configuration of a scenario.
    pub fn new(kind: ScenarioKind, seed: u64) -> Self {
        let mut rates = Rates::default();
        match kind {
            ScenarioKind::Static => rates.truth_hz = 1.0,
            ScenarioKind::Car => {
                rates.imu_hz = 100.0;
                rates.gnss_hz = 10.0;
            }
            ScenarioKind::FixedWing => {
                rates.imu_hz = 10.0;
                rates.gnss_hz = 5.0;
                rates.baro_hz = 10.0;
                rates.mag_hz = 0.0;
                rates.truth_hz = 10.0;
            }
            _ => {}
        }
        Self {
            kind,
            seed,
            duration_s: None,
            rates,
            site: scenarios::default_site(kind),
            sensors: scenarios::sensors_for(kind),
            faults: Vec::new(),
            earth_rotation: true,
            raw_words: false,
            sensor_grade: SensorGrade::Thesis,
        }
    }
    /// Set the duration, s.
    pub fn with_duration(mut self, s: f64) -> Self {
        self.duration_s = Some(s);
        self
    }
    /// Set the IMU rate, Hz.
    pub fn with_imu_rate(mut self, hz: f64) -> Self {
        self.rates.imu_hz = hz;
        self
    }
    /// Set the GNSS rate, Hz.
    pub fn with_gnss_rate(mut self, hz: f64) -> Self {
        self.rates.gnss_hz = hz;
        self
    }
    /// Set the magnetometer rate, Hz.
    pub fn with_mag_rate(mut self, hz: f64) -> Self {
        self.rates.mag_hz = hz;
        self
    }
    /// Set the barometer rate, Hz.
    pub fn with_baro_rate(mut self, hz: f64) -> Self {
        self.rates.baro_hz = hz;
        self
    }
    /// Set the truth rate, Hz (0 = no truth events).
    pub fn with_truth_rate(mut self, hz: f64) -> Self {
        self.rates.truth_hz = hz;
        self
    }
    /// Set all rates.
    pub fn with_rates(mut self, r: Rates) -> Self {
        self.rates = r;
        self
    }
    /// Add a fault.
    pub fn with_fault(mut self, f: Fault) -> Self {
        self.faults.push(f);
        self
    }
    /// Replace the sensor models.
    pub fn with_sensors(mut self, s: SensorConfig) -> Self {
        self.sensors = s;
        self
    }
    /// Switch the inertial and magnetic sensors to `grade` (keeping the scenario's
    /// vibration, barometer and GNSS, and the low-pass filter of an autopilot whose
    /// telemetry the IMU stream is), see [`SensorConfig::consumer_mems`].
    pub fn with_sensor_grade(mut self, grade: SensorGrade) -> Self {
        self.sensors = self.sensors.with_grade(grade);
        scenarios::apply_autopilot_filter(self.kind, &mut self.sensors);
        self.sensor_grade = grade;
        self
    }
    /// Emit raw device words too.
    pub fn with_raw_words(mut self, on: bool) -> Self {
        self.raw_words = on;
        self
    }
    /// Include or omit Earth rotation.
    pub fn with_earth_rotation(mut self, on: bool) -> Self {
        self.earth_rotation = on;
        self
    }
    /// Set the seed.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    fn validate(&self) -> Result<(), SimError> {
        let bad = |field, reason: &str| {
            Err(SimError::InvalidConfig {
                field,
                reason: reason.to_string(),
            })
        };
        let r = &self.rates;
        for (f, v) in [
            ("rates.imu_hz", r.imu_hz),
            ("rates.mag_hz", r.mag_hz),
            ("rates.baro_hz", r.baro_hz),
            ("rates.gnss_hz", r.gnss_hz),
            ("rates.truth_hz", r.truth_hz),
        ] {
            if !(v.is_finite() && (0.0..=100_000.0).contains(&v)) {
                return bad(f, "must be between 0 and 100 kHz");
            }
        }
        if let Some(d) = self.duration_s {
            if !(0.0..1.0e7).contains(&d) {
                return bad("duration_s", "must be between 0 and 10⁷ s");
            }
        }
        if !(self.site.lat_deg.abs() < 85.0) || !(self.site.lon_deg.abs() <= 180.0) {
            return bad(
                "site",
                "latitude must be within ±85°, longitude within ±180°",
            );
        }
        let a = &self.sensors.accel;
        if !(a.range_g > 0.0) || inv3(&a.ts()).is_none() {
            return bad("sensors.accel", "range must be positive and T·S invertible");
        }
        let sc = &self.sensors;
        for (f, v) in [
            ("sensors.gnss.pos_gm_tau_s", sc.gnss.pos_gm_tau_s),
            ("sensors.baro.weather_tau_s", sc.baro.weather_tau_s),
            ("sensors.baro.full_scale_pa", sc.baro.full_scale_pa),
            ("sensors.mag.lsb_ut", sc.mag.lsb_ut),
            ("sensors.gyro.range_dps", sc.gyro.range_dps),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(f, "must be positive and finite");
            }
        }
        for (f, v) in [
            ("sensors.gyro.arw_dps_rthz", sc.gyro.arw_dps_rthz),
            (
                "sensors.gyro.bias_instability_dph",
                sc.gyro.bias_instability_dph,
            ),
            ("sensors.accel.noise_ug_rthz", sc.accel.noise_ug_rthz),
            (
                "sensors.accel.bias_instability_ug",
                sc.accel.bias_instability_ug,
            ),
            ("sensors.mag.noise_ut", sc.mag.noise_ut),
            ("sensors.baro.noise_pa", sc.baro.noise_pa),
            ("sensors.gnss.latency_s", sc.gnss.latency_s),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(f, "must be non-negative and finite");
            }
        }
        if !(self.sensors.gyro.lsb_per_dps > 0.0) {
            return bad("sensors.gyro.lsb_per_dps", "must be positive");
        }
        for f in &self.faults {
            let (s, e) = f.window();
            if !(s.is_finite() && e.is_finite() && e >= s) {
                return bad("faults", "start and duration must be finite, duration ≥ 0");
            }
        }
        Ok(())
    }
}

/// A raw device, for [`RawFrame`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RawDevice {
    /// ADXRS453 number 0, 1, 2 (x, y, z): a 4-byte big-endian SPI response.
    Adxrs453(u8),
    /// FXOS8700 13-byte hybrid burst (with every IMU sample: that tick's accelerometer
    /// counts and the latest magnetometer counts).
    Fxos8700,
    /// HSC 4-byte I²C read.
    Hsc,
    /// UBX NAV-PVT frame.
    Ubx,
    /// NMEA sentences.
    Nmea,
}

/// Raw device bytes (see [`raw`] for the encodings).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawFrame {
    /// Time the bytes were read, sensor clock, µs.
    pub t_us: u64,
    /// Device.
    pub device: RawDevice,
    /// The bytes, in bus order.
    pub bytes: Vec<u8>,
}

/// Ground truth at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// Time, µs.
    pub t_us: u64,
    /// Geodetic latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Height above the ellipsoid, m.
    pub h_m: f64,
    /// NED velocity, m/s.
    pub vel_ned_mps: V3,
    /// Derivative of the NED velocity, m/s².
    pub accel_ned_mps2: V3,
    /// Attitude quaternion body → NED `[w, x, y, z]`.
    pub quat_nb: [f64; 4],
    /// Roll, degrees.
    pub roll_deg: f64,
    /// Pitch, degrees.
    pub pitch_deg: f64,
    /// Yaw (true heading), degrees, [0, 360).
    pub yaw_deg: f64,
    /// Inertial body rate (ideal gyro), rad/s.
    pub rate_body_rad_s: V3,
    /// Body rate relative to NED, rad/s.
    pub rate_nb_body_rad_s: V3,
    /// Specific force (ideal accelerometer), m/s².
    pub specific_force_body_mps2: V3,
    /// Normal gravity, m/s².
    pub gravity_mps2: f64,
    /// Airspeed (= ground speed, no wind), m/s.
    pub airspeed_mps: f64,
    /// Engine speed, rpm.
    pub engine_rpm: f64,
}

impl TruthSample {
    fn from_kin(t_us: u64, k: &Kinematics) -> Self {
        let e = euler_from_dcm(&k.c_nb);
        let mut yaw = e[2].to_degrees();
        if yaw < 0.0 {
            yaw += 360.0;
        }
        if yaw >= 360.0 {
            yaw -= 360.0;
        }
        Self {
            t_us,
            lat_deg: k.lat_rad.to_degrees(),
            lon_deg: k.lon_rad.to_degrees(),
            h_m: k.h_m,
            vel_ned_mps: k.vel_ned_mps,
            accel_ned_mps2: k.accel_ned_mps2,
            quat_nb: quat_from_dcm(&k.c_nb),
            roll_deg: e[0].to_degrees(),
            pitch_deg: e[1].to_degrees(),
            yaw_deg: yaw,
            rate_body_rad_s: k.rate_ib_body_rad_s,
            rate_nb_body_rad_s: k.rate_nb_body_rad_s,
            specific_force_body_mps2: k.specific_force_body_mps2,
            gravity_mps2: k.gravity_mps2,
            airspeed_mps: k.airspeed_mps,
            engine_rpm: k.engine_rpm,
        }
    }
    /// As a replay `truth` record.
    pub fn to_replay(&self) -> Truth {
        Truth {
            t_us: self.t_us,
            lat_deg: Some(self.lat_deg),
            lon_deg: Some(self.lon_deg),
            h_m: Some(self.h_m),
            vn: Some(self.vel_ned_mps[0]),
            ve: Some(self.vel_ned_mps[1]),
            vd: Some(self.vel_ned_mps[2]),
            roll_deg: Some(self.roll_deg),
            pitch_deg: Some(self.pitch_deg),
            yaw_deg: Some(self.yaw_deg),
        }
    }
}

/// One output of the simulation, in delivery order.
#[derive(Debug, Clone, PartialEq)]
pub enum SimEvent {
    /// Gyros and accelerometer (point samples), with the raw counts behind them.
    Imu(ImuSample),
    /// Magnetometer.
    Mag(MagSample),
    /// Barometer.
    Baro(BaroSample),
    /// GNSS fix; `fix.t_us` is the time of validity, `arrival_us` the delivery time
    /// (validity + latency).
    Gnss {
        /// The fix.
        fix: GnssFix,
        /// Delivery time, µs.
        arrival_us: u64,
    },
    /// Ground truth.
    Truth(TruthSample),
    /// Raw device words.
    Raw(RawFrame),
}

impl SimEvent {
    /// Delivery time, µs.
    pub fn t_us(&self) -> u64 {
        match self {
            SimEvent::Imu(s) => s.t_us,
            SimEvent::Mag(s) => s.t_us,
            SimEvent::Baro(s) => s.t_us,
            SimEvent::Gnss { arrival_us, .. } => *arrival_us,
            SimEvent::Truth(s) => s.t_us,
            SimEvent::Raw(r) => r.t_us,
        }
    }
    /// The replay record of the event (`None` for raw frames).
    pub fn to_replay(&self) -> Option<ReplayRecord> {
        Some(match self {
            SimEvent::Imu(s) => ReplayRecord::Imu(*s),
            SimEvent::Mag(s) => ReplayRecord::Mag(*s),
            SimEvent::Baro(s) => ReplayRecord::Baro(*s),
            SimEvent::Gnss { fix, .. } => ReplayRecord::Gnss(*fix),
            SimEvent::Truth(s) => ReplayRecord::Truth(s.to_replay()),
            SimEvent::Raw(_) => return None,
        })
    }
}

/// The true sensor errors of a run (what calibration should recover).
#[derive(Debug, Clone, PartialEq)]
pub struct TrueCalibration {
    /// Gyro turn-on bias, rad/s (the bias-instability processes add to it).
    pub gyro_bias_rad_s: V3,
    /// Gyro `S_g`, `T_g` parameters, `M_g`, and the product `S T M` (thesis notation).
    pub gyro: sensors::GyroConfig,
    /// `S_g T_g M_g`.
    pub gyro_stm: M3,
    /// Accelerometer bias, m/s².
    pub accel_bias_mps2: V3,
    /// Accelerometer parameters (thesis Table 9 notation).
    pub accel: sensors::AccelConfig,
    /// Accelerometer `T S` (the compensation `a_p = T S (a_m − b)` is exact for these).
    pub accel_ts: M3,
    /// Magnetometer hard iron, µT.
    pub mag_hard_iron_ut: V3,
    /// Magnetometer soft-iron matrix.
    pub mag_soft_iron: M3,
    /// Earth field at the site, NED, µT.
    pub mag_earth_ned_ut: V3,
    /// Barometer offset drawn for this run, Pa.
    pub baro_offset_pa: f64,
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    hz: f64,
    k: u64,
    next_us: u64,
}

impl Stream {
    fn new(hz: f64) -> Self {
        Self {
            hz,
            k: 0,
            next_us: if hz > 0.0 { 0 } else { u64::MAX },
        }
    }
    fn advance(&mut self) {
        self.k += 1;
        self.next_us = if self.hz > 0.0 {
            (self.k as f64 * 1e6 / self.hz).round() as u64
        } else {
            u64::MAX
        };
    }
}

/// A running simulation: an iterator of [`SimEvent`]s.
pub struct Simulation {
    cfg: ScenarioConfig,
    traj: Trajectory,
    end_us: u64,
    imu: Stream,
    mag: Stream,
    baro: Stream,
    gnss: Stream,
    truth: Stream,
    imu_model: ImuModel,
    mag_model: MagModel,
    baro_model: BaroModel,
    gnss_model: GnssModel,
    gnss_queue: VecDeque<GnssFix>,
    latency_us: u64,
    last_fix: Option<GnssFix>,
    pending: VecDeque<SimEvent>,
    rotations: Vec<Rotation>,
    statics: Vec<StaticInterval>,
    h0_ell: f64,
    gyro_seq: u8,
    last_mag_counts: [i16; 3],
}

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

impl Simulation {
    /// Build a run (trajectory and sensor states) from its configuration.
    pub fn new(mut cfg: ScenarioConfig) -> Result<Self, SimError> {
        cfg.validate()?;
        // The World Magnetic Model is evaluated on the run's start date.
        if let earth::MagFieldModel::Wmm { date } = &mut cfg.sensors.mag.field {
            let u = cfg.sensors.gnss.utc_start;
            *date = [u[0], u[1], u[2]];
        }
        let h0 = cfg.site.h_msl_m + cfg.sensors.gnss.geoid_undulation_m;
        let (built, len) = scenarios::build(cfg.kind, &cfg.site, cfg.duration_s, h0);
        let mut traj = built.traj;
        traj.set_earth_rotation(cfg.earth_rotation);
        let r = cfg.rates;
        let imu_hz = if r.imu_hz > 0.0 { r.imu_hz } else { 1.0 };
        Ok(Self {
            imu_model: ImuModel::new(&cfg.sensors, imu_hz, rng(cfg.seed, 1)),
            mag_model: MagModel::new(rng(cfg.seed, 2)),
            baro_model: BaroModel::new(&cfg.sensors.baro, r.baro_hz.max(1.0), rng(cfg.seed, 3)),
            gnss_model: GnssModel::new(&cfg.sensors.gnss, r.gnss_hz.max(0.1), rng(cfg.seed, 4)),
            latency_us: (cfg.sensors.gnss.latency_s.max(0.0) * 1e6).round() as u64,
            end_us: (len * 1e6).round() as u64,
            imu: Stream::new(r.imu_hz),
            mag: Stream::new(r.mag_hz),
            baro: Stream::new(r.baro_hz),
            gnss: Stream::new(r.gnss_hz),
            truth: Stream::new(r.truth_hz),
            traj,
            gnss_queue: VecDeque::new(),
            last_fix: None,
            pending: VecDeque::new(),
            rotations: built.rotations,
            statics: built.statics,
            h0_ell: h0,
            gyro_seq: 0,
            last_mag_counts: [0; 3],
            cfg,
        })
    }

    /// The configuration of this run (with the scenario's vehicle defaults applied).
    pub fn config(&self) -> &ScenarioConfig {
        &self.cfg
    }
    /// Length of the run, s.
    pub fn duration_s(&self) -> f64 {
        self.end_us as f64 * 1e-6
    }
    /// Known rotations of the calibration scenarios.
    pub fn rotations(&self) -> &[Rotation] {
        &self.rotations
    }
    /// Static intervals of the static and calibration scenarios.
    pub fn static_intervals(&self) -> &[StaticInterval] {
        &self.statics
    }
    /// Start position: latitude, longitude (degrees), ellipsoidal height (m).
    pub fn origin(&self) -> [f64; 3] {
        [self.cfg.site.lat_deg, self.cfg.site.lon_deg, self.h0_ell]
    }
    /// Magnetic declination of the simulated Earth field at the start position, degrees
    /// east of true north: what a user sets as the site's declination
    /// (`mag_declination_deg` of the `eskf`). With the default field (the World Magnetic
    /// Model) it is the real declination at the site, the one the `eskf` takes from the
    /// same model at its first fix.
    pub fn mag_declination_deg(&self) -> f64 {
        let [lat, lon, h] = self.origin();
        let b = self
            .cfg
            .sensors
            .mag
            .field
            .field_ned_ut(lat.to_radians(), lon.to_radians(), h);
        b[1].atan2(b[0]).to_degrees()
    }
    /// Kinematic truth at any time `t_s` (independent of the event stream; integrates
    /// from the start, so use [`Simulation::trajectory`] for many queries).
    pub fn kinematics_at(&self, t_s: f64) -> Kinematics {
        self.trajectory().at(t_s)
    }
    /// A copy of the run's trajectory, rewound to the start: [`Trajectory::at`] gives
    /// the kinematic truth at any time (fastest with non-decreasing times).
    pub fn trajectory(&self) -> Trajectory {
        let mut tr = self.traj.clone();
        tr.rewind();
        tr
    }
    /// The true sensor errors.
    pub fn true_calibration(&self) -> TrueCalibration {
        let s = &self.cfg.sensors;
        let o = self.origin();
        TrueCalibration {
            gyro_bias_rad_s: s.gyro.bias_dps.map(f64::to_radians),
            gyro_stm: s.gyro.stm(),
            gyro: s.gyro.clone(),
            accel_bias_mps2: s.accel.bias_g.map(|b| b * earth::G0),
            accel_ts: s.accel.ts(),
            accel: s.accel.clone(),
            mag_hard_iron_ut: s.mag.hard_iron_ut,
            mag_soft_iron: s.mag.soft_iron,
            mag_earth_ned_ut: s
                .mag
                .field
                .field_ned_ut(o[0].to_radians(), o[1].to_radians(), o[2]),
            baro_offset_pa: self.baro_model.offset_pa(),
        }
    }

    fn faults_at(&self, t: f64) -> impl Iterator<Item = &Fault> {
        self.cfg.faults.iter().filter(move |f| f.active(t))
    }
    fn dropped(&self, s: SensorKind, t: f64) -> bool {
        self.faults_at(t)
            .any(|f| matches!(f, Fault::Dropout { sensor, .. } if *sensor == s))
    }

    fn utc_at(&self, t_s: f64) -> UtcTime {
        let u = self.cfg.sensors.gnss.utc_start;
        let start = UtcTime {
            year: u[0],
            month: u[1] as u8,
            day: u[2] as u8,
            hour: u[3] as u8,
            minute: u[4] as u8,
            second: u[5] as u8,
            nanos: 0,
        };
        start.advanced_by_us((t_s * 1e6).round() as i64)
    }

    fn do_imu(&mut self, t_us: u64) {
        let t = t_us as f64 * 1e-6;
        let k = self.traj.at(t);
        let mut vib = 1.0;
        for f in self.faults_at(t) {
            if let Fault::VibrationBurst { gain, .. } = f {
                vib *= gain;
            }
        }
        let (g, a, c) = self.imu_model.sample(&self.cfg.sensors, &k, vib);
        if self.dropped(SensorKind::Imu, t) {
            return;
        }
        let mut clip = 0u8;
        for i in 0..3 {
            if c.gyro_clip[i] {
                clip |= 1 << i;
            }
            if c.accel_clip[i] {
                clip |= 1 << (3 + i);
            }
        }
        self.pending.push_back(SimEvent::Imu(ImuSample {
            t_us,
            data: ImuData::Rate {
                gyro_rad_s: g,
                accel_mps2: a,
            },
            temp_c: Some((self.cfg.sensors.board_temp_c(t) * 100.0).round() / 100.0),
            clip: ClipFlags(clip),
        }));
        if self.cfg.raw_words {
            for i in 0..3 {
                let w = raw::adxrs453_response(self.gyro_seq, 1, c.gyro[i], 0);
                self.pending.push_back(SimEvent::Raw(RawFrame {
                    t_us,
                    device: RawDevice::Adxrs453(i as u8),
                    bytes: w.to_be_bytes().to_vec(),
                }));
            }
            self.gyro_seq = (self.gyro_seq + 1) & 7;
            // FXOS8700 hybrid mode: accelerometer of this tick, magnetometer of its
            // latest conversion.
            self.pending.push_back(SimEvent::Raw(RawFrame {
                t_us,
                device: RawDevice::Fxos8700,
                bytes: raw::fxos8700_burst(0x0F, c.accel, self.last_mag_counts).to_vec(),
            }));
        }
    }

    fn do_mag(&mut self, t_us: u64) {
        let t = t_us as f64 * 1e-6;
        let k = self.traj.at(t);
        let (m, counts, _) = self.mag_model.sample(&self.cfg.sensors, &k);
        if self.dropped(SensorKind::Mag, t) {
            return;
        }
        self.pending
            .push_back(SimEvent::Mag(MagSample { t_us, field_ut: m }));
        self.last_mag_counts = counts;
    }

    fn do_baro(&mut self, t_us: u64) {
        let t = t_us as f64 * 1e-6;
        let k = self.traj.at(t);
        let (p, tc, pc, tcc, _, _) = self.baro_model.sample(&self.cfg.sensors, &k);
        if self.dropped(SensorKind::Baro, t) {
            return;
        }
        self.pending.push_back(SimEvent::Baro(BaroSample {
            t_us,
            pressure_pa: p,
            temp_c: Some(tc),
        }));
        if self.cfg.raw_words {
            self.pending.push_back(SimEvent::Raw(RawFrame {
                t_us,
                device: RawDevice::Hsc,
                bytes: raw::hsc_read(0, pc, tcc).to_vec(),
            }));
        }
    }

    fn do_gnss_measure(&mut self, t_us: u64) {
        let t = t_us as f64 * 1e-6;
        let k = self.traj.at(t);
        let gc = self.cfg.sensors.gnss.clone();
        let (e, ve, nsv, hdop, vdop) = self.gnss_model.errors(&gc);
        if self.dropped(SensorKind::Gnss, t) {
            return;
        }
        let mut e = e;
        let mut outage = false;
        let mut frozen = false;
        for f in self.faults_at(t) {
            match f {
                Fault::GnssOutage { .. } => outage = true,
                Fault::GnssFrozen { .. } => frozen = true,
                Fault::GnssJump { offset_ned_m, .. } => e = add(e, *offset_ned_m),
                _ => {}
            }
        }
        let (m, n) = earth::radii(k.lat_rad);
        let lat = k.lat_rad + e[0] / (m + k.h_m);
        let lon = k.lon_rad + e[1] / ((n + k.h_m) * k.lat_rad.cos());
        let h = k.h_m - e[2];
        let v = add(k.vel_ned_mps, ve);
        let gs = v[0].hypot(v[1]);
        let mut course = v[1].atan2(v[0]).to_degrees();
        if course < 0.0 {
            course += 360.0;
        }
        if course >= 360.0 {
            course -= 360.0;
        }
        let scale_h = hdop / 1.0;
        let mut fix = GnssFix {
            t_us,
            utc: Some(self.utc_at(t)),
            fix: FixType::Fix3D,
            num_sv: nsv,
            lat_deg: lat.to_degrees(),
            lon_deg: lon.to_degrees(),
            height_ellipsoid_m: h,
            height_msl_m: Some(h - gc.geoid_undulation_m),
            vel_n_mps: Some(v[0]),
            vel_e_mps: Some(v[1]),
            vel_d_mps: Some(v[2]),
            ground_speed_mps: Some(gs),
            course_deg: Some(course),
            hacc_m: Some(gc.sigma_ne_m() * scale_h),
            vacc_m: Some(gc.sigma_d_m() * scale_h),
            sacc_mps: Some(gc.vel_ne_mps * scale_h),
            hdop: Some(hdop),
            vdop: Some(vdop),
            pdop: Some(hdop.hypot(vdop)),
        };
        if frozen {
            if let Some(last) = self.last_fix {
                fix = GnssFix {
                    t_us,
                    utc: fix.utc,
                    ..last
                };
            }
        } else if outage {
            let last = self.last_fix.unwrap_or(fix);
            fix = GnssFix {
                t_us,
                utc: fix.utc,
                fix: FixType::NoFix,
                num_sv: nsv.min(3),
                lat_deg: last.lat_deg,
                lon_deg: last.lon_deg,
                height_ellipsoid_m: last.height_ellipsoid_m,
                height_msl_m: last.height_msl_m,
                hacc_m: Some(9999.0),
                vacc_m: Some(9999.0),
                sacc_mps: Some(99.0),
                hdop: Some(99.99),
                vdop: Some(99.99),
                pdop: Some(99.99),
                ..Default::default()
            };
        } else {
            self.last_fix = Some(fix);
        }
        if !outage && !frozen {
            self.last_fix = Some(fix);
        }
        self.gnss_queue.push_back(fix);
    }

    fn deliver_gnss(&mut self) {
        if let Some(fix) = self.gnss_queue.pop_front() {
            let fix = self.cfg.sensors.gnss_report.apply(fix);
            let arrival_us = fix.t_us + self.latency_us;
            self.pending.push_back(SimEvent::Gnss { fix, arrival_us });
            if self.cfg.raw_words {
                let itow = ((fix.t_us / 1000) % (7 * 86_400_000)) as u32;
                self.pending.push_back(SimEvent::Raw(RawFrame {
                    t_us: arrival_us,
                    device: RawDevice::Ubx,
                    bytes: raw::ubx_nav_pvt(&fix, itow),
                }));
                self.pending.push_back(SimEvent::Raw(RawFrame {
                    t_us: arrival_us,
                    device: RawDevice::Nmea,
                    bytes: raw::nmea_gga_rmc(&fix).into_bytes(),
                }));
            }
        }
    }

    fn do_truth(&mut self, t_us: u64) {
        let k = self.traj.at(t_us as f64 * 1e-6);
        self.pending
            .push_back(SimEvent::Truth(TruthSample::from_kin(t_us, &k)));
    }
}

impl Iterator for Simulation {
    type Item = SimEvent;

    fn next(&mut self) -> Option<SimEvent> {
        loop {
            if let Some(e) = self.pending.pop_front() {
                return Some(e);
            }
            let gd = self
                .gnss_queue
                .front()
                .map_or(u64::MAX, |f| f.t_us + self.latency_us);
            // Order at equal times: IMU, mag, baro, GNSS delivery, truth, GNSS measurement.
            let cands = [
                self.imu.next_us,
                self.mag.next_us,
                self.baro.next_us,
                gd,
                self.truth.next_us,
                self.gnss.next_us,
            ];
            let (i, t) = cands
                .iter()
                .enumerate()
                .min_by_key(|(i, t)| (**t, *i))
                .map(|(i, t)| (i, *t))?;
            if t > self.end_us || t == u64::MAX {
                return None;
            }
            match i {
                0 => {
                    self.do_imu(t);
                    self.imu.advance();
                }
                1 => {
                    self.do_mag(t);
                    self.mag.advance();
                }
                2 => {
                    self.do_baro(t);
                    self.baro.advance();
                }
                3 => self.deliver_gnss(),
                4 => {
                    self.do_truth(t);
                    self.truth.advance();
                }
                _ => {
                    self.do_gnss_measure(t);
                    self.gnss.advance();
                }
            }
        }
    }
}

/// Counts of what [`write_replay`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WriteStats {
    /// Data lines written.
    pub records: u64,
    /// IMU samples.
    pub imu: u64,
    /// GNSS fixes.
    pub gnss: u64,
    /// Truth rows.
    pub truth: u64,
}

/// Write a whole run as replay CSV v1 (meta `source`, `truth`, `origin`; GNSS rows at
/// their time of validity, so the file stays sorted). Raw frames are not written.
pub fn write_replay<W: Write>(sim: Simulation, out: W) -> Result<WriteStats, SimError> {
    let c = sim.config();
    let o = sim.origin();
    let meta = ReplayMeta {
        origin: Some(o),
        source: vec![
            format!(
                "simulator, scenario {}, seed {}, duration {:.3} s",
                c.kind.name(),
                c.seed,
                sim.duration_s()
            ),
            format!(
                "rates imu {} Hz, mag {} Hz, baro {} Hz, gnss {} Hz (latency {} s, time stamps are time of validity), truth {} Hz",
                c.rates.imu_hz, c.rates.mag_hz, c.rates.baro_hz, c.rates.gnss_hz, c.sensors.gnss.latency_s, c.rates.truth_hz
            ),
        ],
        truth: vec!["simulator ground truth".to_string()],
        other: Vec::new(),
    };
    let mut meta = meta;
    if c.sensor_grade != SensorGrade::Thesis {
        meta.source.push(format!(
            "sensors: {} grade (uncalibrated consumer MEMS: gyro bias {:?} deg/s, accel bias {:?} g)",
            c.sensor_grade.name(),
            c.sensors.gyro.bias_dps,
            c.sensors.accel.bias_g
        ));
    }
    let rep = c.sensors.gnss_report;
    if rep != GnssReport::default() {
        let mut none = Vec::new();
        if !rep.accuracies {
            none.push("hacc_m, vacc_m, sacc_mps");
        }
        if !rep.vel_d {
            none.push("vd");
        }
        if !rep.num_sv {
            none.push("nsv");
        }
        meta.source
            .push(format!("gnss receiver reports no {}", none.join(", ")));
    }
    let mut w = ReplayWriter::with_meta(out, &meta)?;
    let mut stats = WriteStats::default();
    // GNSS rows are delivered `latency` after their time of validity: hold every other
    // record until no earlier GNSS row can still arrive.
    let latency = sim.latency_us;
    let mut held: VecDeque<ReplayRecord> = VecDeque::new();
    let mut gnss_held: VecDeque<ReplayRecord> = VecDeque::new();
    let flush = |w: &mut ReplayWriter<W>,
                 held: &mut VecDeque<ReplayRecord>,
                 gnss_held: &mut VecDeque<ReplayRecord>,
                 upto: u64,
                 stats: &mut WriteStats|
     -> Result<(), SimError> {
        loop {
            let a = held.front().map(|r| r.t_us());
            let b = gnss_held.front().map(|r| r.t_us());
            let take_gnss = match (a, b) {
                (_, Some(tb)) if tb > upto => false,
                (Some(ta), Some(tb)) => tb < ta,
                (None, Some(_)) => true,
                _ => false,
            };
            let rec = if take_gnss {
                gnss_held.pop_front()
            } else {
                match a {
                    Some(ta) if ta <= upto => held.pop_front(),
                    _ => None,
                }
            };
            let Some(rec) = rec else { return Ok(()) };
            match rec {
                ReplayRecord::Imu(_) => stats.imu += 1,
                ReplayRecord::Gnss(_) => stats.gnss += 1,
                ReplayRecord::Truth(_) => stats.truth += 1,
                _ => {}
            }
            stats.records += 1;
            w.write(&rec)?;
        }
    };
    for ev in sim {
        let now = ev.t_us();
        if let Some(r) = ev.to_replay() {
            if matches!(r, ReplayRecord::Gnss(_)) {
                gnss_held.push_back(r);
            } else {
                held.push_back(r);
            }
        }
        // Anything older than now − latency can no longer be preceded by a GNSS row.
        flush(
            &mut w,
            &mut held,
            &mut gnss_held,
            now.saturating_sub(latency + 1),
            &mut stats,
        )?;
    }
    flush(&mut w, &mut held, &mut gnss_held, u64::MAX, &mut stats)?;
    w.finish()?;
    Ok(stats)
}

/// Counts of what [`write_hil`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HilStats {
    /// IMU-tick records.
    pub imu: u64,
    /// Barometer records.
    pub baro: u64,
    /// GNSS chunk records.
    pub gnss: u64,
    /// Bytes written.
    pub bytes: u64,
}

/// Write a run's raw device words as the firmware's hardware-in-the-loop record stream
/// (see [`raw::hil`]; IMU ticks carry the three ADXRS453 words and the FXOS8700 burst,
/// GNSS carries UBX NAV-PVT then NMEA GGA/RMC at their delivery time), ending with an
/// end record. Raw words are switched on for the run (they draw no random numbers, so
/// the engineering values equal those of the same seed without them).
pub fn write_hil<W: Write>(cfg: ScenarioConfig, mut out: W) -> Result<HilStats, SimError> {
    let sim = Simulation::new(cfg.with_raw_words(true))?;
    let mut st = HilStats::default();
    let mut words = [0u32; 3];
    let put = |out: &mut W, b: &[u8], st: &mut HilStats| -> Result<(), SimError> {
        st.bytes += b.len() as u64;
        out.write_all(b).map_err(SimError::Io)
    };
    for ev in sim {
        let SimEvent::Raw(r) = ev else { continue };
        match r.device {
            RawDevice::Adxrs453(i) => {
                if let (Some(w), Ok(b)) =
                    (words.get_mut(i as usize), <[u8; 4]>::try_from(&r.bytes[..]))
                {
                    *w = u32::from_be_bytes(b);
                }
            }
            RawDevice::Fxos8700 => {
                if let Ok(b) = <[u8; 13]>::try_from(&r.bytes[..]) {
                    put(&mut out, &raw::hil::imu(r.t_us, words, &b), &mut st)?;
                    st.imu += 1;
                }
            }
            RawDevice::Hsc => {
                if let Ok(b) = <[u8; 4]>::try_from(&r.bytes[..]) {
                    put(&mut out, &raw::hil::baro(r.t_us, &b), &mut st)?;
                    st.baro += 1;
                }
            }
            RawDevice::Ubx | RawDevice::Nmea => {
                put(&mut out, &raw::hil::gnss(r.t_us, &r.bytes), &mut st)?;
                st.gnss += r.bytes.len().div_ceil(raw::hil::MAX_GNSS_CHUNK) as u64;
            }
        }
    }
    put(&mut out, &raw::hil::end(), &mut st)?;
    out.flush()?;
    Ok(st)
}
