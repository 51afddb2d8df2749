//! # `px4` — PX4 EKF2 behind the [`Estimator`] interface
//!
//! The `px4` variant runs the navigation filter of the PX4 autopilot (EKF2, the
//! 24-state error-state filter of `src/modules/ekf2/EKF` in PX4-Autopilot) through the
//! `ekf2` crate, which compiles the vendored C++ sources (cargo feature `px4`; the build
//! needs `clang` and `libclang-dev`). The filter's equations are PX4's own; this module
//! only converts our messages into EKF2's samples and EKF2's outputs into a
//! [`NavState`], and guards the C++ code against input it does not check itself.
//!
//! ## Inputs
//! - **IMU**: EKF2 wants angle and velocity increments over the interval ending at the
//!   sample time (`imuSample`, `EKF/common.h`). Increments ([`ImuData::Delta`]) are passed
//!   on; point samples ([`ImuData::Rate`]) are integrated between consecutive samples with
//!   the trapezoidal rule plus the two-sample coning term `(1/12)(ω₀ × ω₁)Δt²` and the
//!   rotation term `½ Δθ × Δv` (Savage 1998, *Strapdown inertial navigation integration
//!   algorithm design*, part 1, the same integration the `eskf` uses). Missing increments
//!   (an interval longer than 1.5 sample periods) are bridged by holding the last rates.
//!   Clip flags go to EKF2's per-axis `delta_vel_clipping`. EKF2 clamps an IMU interval
//!   to twice its 10 ms prediction period (`EstimatorInterface::setIMUData`), so an
//!   increment longer than 10 ms — a telemetry-rate IMU's 100 ms — goes in as equal parts
//!   of at most 10 ms at their own times (constant rate and specific force over the
//!   interval); fed whole, a 10 Hz stream never reached a fused fix.
//! - **GNSS health time**: EKF2 uses fixes only after they have passed its quality checks
//!   for `EKF2_REQ_GPS_H` (PX4: 10 s); here `gnss_health_time_s`, 2 s, so that position is
//!   valid within 5 s of the first usable fix, as for the other variants.
//! - **GNSS**: latitude/longitude (degrees), height above the WGS-84 ellipsoid (EKF2's
//!   `gnssSample::alt` is WGS-84), NED velocity (from ground speed and course with zero
//!   vertical speed when the receiver gives no NED velocity; a fix with neither is not
//!   used), accuracies, satellites, PDOP (HDOP if absent), fix type (our codes are PX4's:
//!   0 none … 6 RTK fixed). Our `t_us` is the fix's time of validity, so EKF2's GNSS
//!   delay (`EKF2_GPS_DELAY`, 110 ms in PX4) defaults to 0 here. A receiver that stamps
//!   its fixes late: the on-line latency fit the other variants use (`crate::latency`,
//!   on EKF2's attitude; `gnss_delay_auto`) gives EKF2 the latency it finds as its GNSS
//!   delay (replacing `gnss_delay_s`, the user's figure until then: the fit measures the
//!   whole latency from the stamps), and EKF2's observation buffers (`EKF2_DELAY_MAX`,
//!   the library's 110 ms) are sized for `gnss_delay_s` plus the largest fitted latency
//!   (`latency::MAX_APPLIED_S`, 0.4 s). EKF2 has no latency state, so the fit is applied
//!   once zero latency is rejected (`LatencyFit::estimate_nonzero`), precise or not. The
//!   simulated car with fixes 0.2 s late: 195 ms, horizontal RMS 4.20 → 0.94 m (the
//!   receiver's 2.08 m); on the circuit's smooth turns 250 ms, late in the run (6.47 →
//!   2.98 m against 2.94 m).
//! - **Barometer**: static pressure → ISA pressure altitude
//!   ([`common::atmosphere::isa_altitude`]); EKF2 estimates the offset to GNSS height
//!   with its own baro bias estimator.
//! - **Magnetometer**: µT → gauss (1 G = 100 µT), body FRD as EKF2 expects.
//! - Barometer and magnetometer samples are averaged over and passed on at
//!   `baro_rate_hz` / `mag_rate_hz` (20 Hz and 15 Hz), as PX4's `sensors` module does
//!   before EKF2 (`SENS_BARO_RATE`, `SENS_MAG_RATE`; `vehicle_air_data`,
//!   `vehicle_magnetometer`). EKF2 expects at most one sample per sensor per fusion
//!   step: fed the simulator's 100 Hz magnetometer directly, its heading fusion drove
//!   the tilt variance up without bound (tilt σ 1.2° → 30° in 3 minutes).
//!
//! EKF2 is built with its `terrain` option, as PX4 builds it: without it EKF2 never
//! completes the in-flight magnetometer alignment and never starts 3-axis magnetometer
//! fusion. EKF2 keeps its default "in air" state from the start (its in-flight
//! magnetometer alignment then happens right after levelling).
//! - **At rest**: what PX4's land detector tells EKF2 (`vehicle_land_detected.at_rest`)
//!   comes from our rest detector (`RestDetector`: the IMU steady for 1 s and the
//!   receiver confirming < 0.5 m/s), so EKF2 fuses zero velocity and zero angular rate
//!   at rest and learns a raw gyro's bias before the vehicle moves. Without it the
//!   simulated fixed-wing (no magnetometer) flew with its yaw drifting at the vertical
//!   gyro bias, 0.7 °/s, to 37° off while flagged valid. Shown as
//!   [`NavFlags::STATIONARY`].
//!
//! EKF2 takes the Earth magnetic field from its world magnetic model (WMM) whenever it
//! (re)aligns its magnetometer states (`Ekf::resetMagStates`); `mag_declination_deg`
//! with `mag_decl_wmm` off only sets the declination used before that. On a field that
//! is not the WMM's — the simulator's optional dipole field has −14.6° declination at its
//! Příbram site, the WMM about +5° — EKF2's 3-axis magnetometer fusion then fights its
//! GNSS-derived heading and tilts the attitude (≈ 0.8° roll bias on the simulated circuit);
//! the simulator's default field is the WMM itself (`common::wmm`), on which they agree.
//!
//! Times are shifted so that EKF2's clock starts at 10 s at the first IMU sample (EKF2
//! subtracts sensor delays in signed 64-bit arithmetic and treats time 0 as "never").
//!
//! ## Input validation (our side; EKF2 does not check these)
//! Every sample is checked with [`Validate`] (NaN, ±Inf, absurd values) and rejected
//! with [`InputError::Invalid`]; a repeated IMU time stamp is [`InputError::Duplicate`];
//! an IMU sample older than the last one is [`InputError::TimeBackwards`] (a jump back
//! of more than 1 s, or ten in a row, is a restarted sensor clock: the filter is
//! re-initialised on the new time line); an aiding sample older than the last one of
//! its kind is [`InputError::TimeBackwards`]. An IMU gap longer than `imu_gap_reset_s`
//! re-initialises the filter. Rejections are counted in `rejected_inputs` and raise
//! [`NavFlags::BAD_INPUT`] for a second; re-initialisations raise
//! [`NavFlags::REINITIALISED`] and count in `resets.reinit`. If EKF2 ever produced a
//! non-finite state, the filter is re-initialised and nothing non-finite is output.
//!
//! ## Outputs
//! Attitude, NED velocity, WGS-84 position (EKF2's global position, available once it
//! has set its origin from GNSS), biases, Earth field and magnetometer bias (gauss →
//! µT), the baro bias as [`BaroReference::OffsetM`], one-sigma values from EKF2's
//! variances (roll/pitch σ: EKF2's NED rotation variances resolved into the heading
//! frame; yaw σ: EKF2's yaw variance; both plus the attitude errors no EKF2 state
//! absorbs, `att_floor_deg` and `imu_scale_sd` as for the other variants, EQUATIONS.md
//! §17, and for roll/pitch the tilt of an accelerometer error a rest shows beyond EKF2's
//! bias prior, `(e² − EKF2_ABIAS_INIT²)/g²` with `e = | |f̄| − g |`, as the thesis
//! filter's I-22; position σ: EKF2's variance plus the receiver's
//! slowly varying error, `gnss_corr_sd_ne`/`gnss_corr_sd_d` or the fix's accuracies,
//! and `v σ_L` of the latency's error, `gnss_delay_sd_s` and the fit, as the thesis
//! filter's I-23),
//! innovation test ratios from EKF2's aid-source status (`innovation² / (gate² · innovation variance)`, the same definition as ours),
//! EKF2's reset counters accumulated into ours. Validity comes from EKF2:
//! `ATTITUDE_VALID` = EKF2 attitude valid with roll and pitch σ < 5°, `HEADING_VALID` = yaw
//! alignment complete with yaw σ < 10° (the bounds of the other variants),
//! `VELOCITY_VALID` / `POSITION_VALID` = EKF2 local velocity / global horizontal
//! position valid, `HEIGHT_VALID` = absolute vertical position in EKF2's solution status;
//! [`SolutionStatus::Invalid`] until EKF2's attitude is valid, `Aligning` until its yaw,
//! velocity and global position are valid too, `Valid` while GNSS is being fused, and
//! `Degraded` otherwise.

use common::msg::{
    BaroReference, BaroSample, ClipFlags, GnssFix, ImuData, ImuSample, MagSample, Name, NavFlags,
    NavSigma, NavState, ResetCounters, SolutionStatus, TestRatios, Validate,
};
use ekf2::types::{
    BaroSample as PxBaro, GnssSample as PxGnss, ImuSample as PxImu, MagSample as PxMag,
};
use ekf2::{
    BaroControl, ControlStatus, Ekf, GnssControl, HeightReference, MagDeclinationControl,
    MagFusionType, SolnStatus,
};

use crate::estimator::{Estimator, GnssReport, InputError, ParamError, ParamValue};

/// EKF2 clock at the first IMU sample, µs.
const CLOCK_START_US: u64 = 10_000_000;
/// EKF2's prediction period (`EKF2_PREDICT_US`, 10 ms): IMU increments longer than this
/// are fed in parts.
const EKF2_PREDICT_S: f64 = 0.010;
/// Most parts one IMU increment is fed in (0.5 s, the IMU gap that re-initialises).
const MAX_IMU_PARTS: usize = 50;
/// A jump back of the IMU clock larger than this is a restarted sensor clock, µs.
const CLOCK_RESTART_US: u64 = 1_000_000;
/// Window of the "in the last second" flags, µs.
const RECENT_US: u64 = 1_000_000;
/// Gauss per microtesla.
const GAUSS_PER_UT: f64 = 0.01;
/// Roll and pitch are vouched for only below this one-sigma value, degrees (the bound of
/// the `eskf` and `thesis` variants).
const TILT_VALID_SD_DEG: f64 = 5.0;
/// The heading is vouched for only below this one-sigma value, degrees (the bound of the
/// `eskf` and `thesis` variants).
const YAW_VALID_SD_DEG: f64 = 10.0;

/// The `ekf2` handle, owned by exactly one [`Px4Ekf`].
struct Handle(Ekf<'static>);

// SAFETY: `Ekf` is `!Send` only by the `ekf2` crate's conservative default (a raw
// pointer marker). The C++ object it points to is owned exclusively by this handle, has
// no thread affinity (no thread-local storage; the allocator callbacks are Rust's
// global allocator, which is thread-safe), and is only reached through `&self` /
// `&mut self` of the single owning `Px4Ekf`, so moving it to another thread is sound.
// `Handle` stays `!Sync`: it is never shared between threads.
unsafe impl Send for Handle {}

/// Parameters of the `px4` variant. Field names are the parameter names of
/// [`Estimator::set_param`]; each maps to the EKF2 parameter named in its doc. Defaults
/// are those of the EKF2 library (`EKF/common.h`) except six: `gnss_delay_s` is 0
/// (our GNSS time stamps are times of validity), `gnss_health_time_s` is 2 s, not 10 s
/// (the fixes must still pass every quality check for that long; position is then valid
/// within 5 s of the first usable fix, as for the other variants), and GNSS height is fused and is the
/// height reference (`EKF2_GPS_CTRL` = 7, `EKF2_HGT_REF` = GNSS, the defaults of PX4's
/// `ekf2` module parameters; the library's own are horizontal position and velocity only,
/// with the barometer as reference, which leaves EKF2's altitude in the barometer's
/// datum instead of on the ellipsoid); `accel_bias_limit` is 0.8 m/s², not 0.4 (an
/// uncalibrated consumer accelerometer's biases reach 0.5 m/s²); and `mag_check` is on
/// (`EKF2_MAG_CHECK` = 1, the field-strength check PX4's module enables: the library's 0
/// let EKF2 align its heading 19° off from the simulated consumer unit's uncalibrated
/// magnetometer, 45 µT of hard iron, and vouch for it at σ 5.7° for the 28 s before
/// take-off).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Params {
    /// Gyro noise, rad/s (`EKF2_GYR_NOISE`).
    pub gyro_noise: f64,
    /// Accelerometer noise, m/s² (`EKF2_ACC_NOISE`).
    pub accel_noise: f64,
    /// Gyro bias process noise, rad/s² (`EKF2_GYR_B_NOISE`).
    pub gyro_bias_noise: f64,
    /// Accelerometer bias process noise, m/s³ (`EKF2_ACC_B_NOISE`).
    pub accel_bias_noise: f64,
    /// Largest accelerometer bias EKF2 estimates, per axis, m/s² (`EKF2_ABL_LIM`; the
    /// library's 0.4 is below the 0.5 m/s² a raw consumer part has, so 0.8, the top of
    /// PX4's range).
    pub accel_bias_limit: f64,
    /// Lower bound of the GNSS position noise, m (`EKF2_GPS_P_NOISE`).
    pub gnss_pos_noise: f64,
    /// Lower bound of the GNSS velocity noise, m/s (`EKF2_GPS_V_NOISE`).
    pub gnss_vel_noise: f64,
    /// GNSS position gate, σ (`EKF2_GPS_P_GATE`).
    pub gnss_pos_gate: f64,
    /// GNSS velocity gate, σ (`EKF2_GPS_V_GATE`).
    pub gnss_vel_gate: f64,
    /// GNSS delay subtracted from the fix time, s (`EKF2_GPS_DELAY`).
    pub gnss_delay_s: f64,
    /// 1σ of the receiver's latency about `gnss_delay_s` before the fit has measured
    /// it, s (ours; the `eskf`'s and `thesis`'s parameter): EKF2 has no latency state,
    /// so the reported position σ keeps `v δL` of the latency error
    /// (`LatencyFit::error_sd`; EQUATIONS-thesis.md I-23).
    pub gnss_delay_sd_s: f64,
    /// Minimum satellites (`EKF2_REQ_NSATS`).
    pub gnss_min_sats: f64,
    /// Maximum PDOP (`EKF2_REQ_PDOP`).
    pub gnss_max_pdop: f64,
    /// Maximum horizontal accuracy, m (`EKF2_REQ_EPH`).
    pub gnss_max_hacc: f64,
    /// Maximum vertical accuracy, m (`EKF2_REQ_EPV`).
    pub gnss_max_vacc: f64,
    /// Maximum speed accuracy, m/s (`EKF2_REQ_SACC`).
    pub gnss_max_sacc: f64,
    /// How long the fixes must pass the quality checks before EKF2 starts to use them, s
    /// (`EKF2_REQ_GPS_H`; PX4's default 10 s).
    pub gnss_health_time_s: f64,
    /// GNSS antenna position in body FRD, x, m (`EKF2_GPS_POS_X`).
    pub antenna_x: f64,
    /// GNSS antenna position, y, m (`EKF2_GPS_POS_Y`).
    pub antenna_y: f64,
    /// GNSS antenna position, z, m (`EKF2_GPS_POS_Z`).
    pub antenna_z: f64,
    /// Barometric height noise, m (`EKF2_BARO_NOISE`).
    pub baro_noise: f64,
    /// Barometric height gate, σ (`EKF2_BARO_GATE`).
    pub baro_gate: f64,
    /// Magnetometer noise, µT (`EKF2_MAG_NOISE`, which is in gauss).
    pub mag_noise_ut: f64,
    /// Magnetometer gate, σ (`EKF2_MAG_GATE`).
    pub mag_gate: f64,
    /// Heading gate, σ (`EKF2_HDG_GATE`).
    pub heading_gate: f64,
    /// Magnetic declination, degrees east, used when `mag_decl_wmm` is off
    /// (`EKF2_MAG_DECL`; EKF2 ignores an exact 0).
    pub mag_declination_deg: f64,
    /// Inertial dead reckoning after which EKF2 declares position and velocity invalid, s
    /// (`EKF2_NOAID_TOUT`).
    pub dead_reckon_timeout_s: f64,
    /// An IMU gap longer than this re-initialises the filter, s (ours).
    pub imu_gap_reset_s: f64,
    /// Speed accuracy assumed when a fix gives none, m/s (ours).
    pub gnss_default_sacc: f64,
    /// Rate barometer samples are averaged to before EKF2, Hz (PX4 `SENS_BARO_RATE`).
    pub baro_rate_hz: f64,
    /// Rate magnetometer samples are averaged to before EKF2, Hz (PX4 `SENS_MAG_RATE`).
    pub mag_rate_hz: f64,
    /// 1σ per horizontal axis of the receiver's slowly varying position error, which
    /// EKF2's white measurement noise averages away: added to the reported position σ
    /// only (as the `thesis` variant does; `hacc`/√2 replaces it when the fix reports
    /// one), m (ours).
    pub gnss_corr_sd_ne: f64,
    /// 1σ of the receiver's slowly varying vertical error (`vacc` when reported), m (ours).
    pub gnss_corr_sd_d: f64,
    /// Attitude error no EKF2 state absorbs (IMU-to-body alignment, an uncalibrated
    /// accelerometer's misalignment), added in quadrature to the reported roll, pitch and
    /// yaw σ, degrees (ours; the `eskf`'s and `thesis`'s `att_floor_deg`).
    pub att_floor_deg: f64,
    /// Gyro scale-factor and misalignment error EKF2 does not model, fraction: adds
    /// `imu_scale_sd · |ω̄| · 10 s` to the reported attitude σ, `|ω̄|` the bias-corrected
    /// body rate low-passed over 10 s (ours; as the `eskf` and `thesis`).
    pub imu_scale_sd: f64,
    /// Fuse GNSS (`EKF2_GPS_CTRL`: position, height and velocity, or nothing).
    pub use_gnss: bool,
    /// GNSS height is EKF2's height reference (`EKF2_HGT_REF` GNSS; off: barometer, and
    /// the output height is then in the barometer's datum).
    pub gnss_height_ref: bool,
    /// Fuse the barometer (`EKF2_BARO_CTRL`).
    pub use_baro: bool,
    /// Fuse the magnetometer (`EKF2_MAG_TYPE` automatic, or none).
    pub use_mag: bool,
    /// Check the magnetometer's field strength against the world model's (or 0.45 ±
    /// 0.40 G before a position) and use it only while it matches within
    /// `EKF2_MAG_CHK_STR` (0.2 G) (`EKF2_MAG_CHECK` bit 0; the library's default is no
    /// check).
    pub mag_check: bool,
    /// Take the declination from EKF2's world magnetic model (`EKF2_DECL_TYPE` bits 0
    /// and 1) instead of `mag_declination_deg`.
    pub mag_decl_wmm: bool,
    /// Tell EKF2 the vehicle is a fixed-wing aircraft (`set_is_fixed_wing`).
    pub fixed_wing: bool,
    /// Estimate the GNSS latency on line (`crate::latency`, the fit the `eskf` and
    /// `thesis` use, on EKF2's attitude) and add it to `gnss_delay_s` (ours).
    pub gnss_delay_auto: bool,
}

impl Default for Px4Params {
    fn default() -> Self {
        Self {
            gyro_noise: 1.5e-2,
            accel_noise: 3.5e-1,
            gyro_bias_noise: 1.0e-3,
            accel_bias_noise: 1.0e-2,
            accel_bias_limit: 0.8,
            gnss_pos_noise: 0.5,
            gnss_vel_noise: 0.5,
            gnss_pos_gate: 5.0,
            gnss_vel_gate: 5.0,
            gnss_delay_s: 0.0,
            gnss_delay_sd_s: 0.1,
            gnss_min_sats: 6.0,
            gnss_max_pdop: 2.0,
            gnss_max_hacc: 5.0,
            gnss_max_vacc: 8.0,
            gnss_max_sacc: 1.0,
            gnss_health_time_s: 2.0,
            antenna_x: 0.0,
            antenna_y: 0.0,
            antenna_z: 0.0,
            baro_noise: 2.0,
            baro_gate: 5.0,
            mag_noise_ut: 5.0,
            mag_gate: 3.0,
            heading_gate: 2.6,
            mag_declination_deg: 0.0,
            dead_reckon_timeout_s: 5.0,
            imu_gap_reset_s: 0.5,
            gnss_default_sacc: 0.5,
            baro_rate_hz: 20.0,
            mag_rate_hz: 15.0,
            gnss_corr_sd_ne: 1.4,
            gnss_corr_sd_d: 2.8,
            att_floor_deg: 1.0,
            imu_scale_sd: 0.01,
            use_gnss: true,
            gnss_height_ref: true,
            use_baro: true,
            use_mag: true,
            mag_check: true,
            mag_decl_wmm: true,
            fixed_wing: false,
            gnss_delay_auto: true,
        }
    }
}

macro_rules! px4_param_table {
    ($( $name:ident: $lo:expr, $hi:expr; )* | $( $bname:ident; )*) => {
        impl Px4Params {
            /// All parameters as `(name, value)`.
            pub fn list(&self) -> Vec<(String, ParamValue)> {
                vec![
                    $( (stringify!($name).to_string(), ParamValue::F64(self.$name)), )*
                    $( (stringify!($bname).to_string(), ParamValue::Bool(self.$bname)), )*
                ]
            }
            /// Set one parameter by name, checking type and range.
            pub fn set(&mut self, name: &str, value: ParamValue) -> Result<(), ParamError> {
                match name {
                    $( stringify!($name) => match value {
                        ParamValue::F64(x) if ($lo..=$hi).contains(&x) => {
                            self.$name = x;
                            Ok(())
                        }
                        _ => Err(ParamError::Invalid(
                            name.to_string(),
                            format!("expected a number in [{}, {}]", $lo, $hi),
                        )),
                    }, )*
                    $( stringify!($bname) => match value {
                        ParamValue::Bool(b) => {
                            self.$bname = b;
                            Ok(())
                        }
                        _ => Err(ParamError::Invalid(name.to_string(), "expected a bool".into())),
                    }, )*
                    _ => Err(ParamError::Unknown(name.to_string())),
                }
            }
        }
    };
}

// Ranges: PX4's parameter metadata (`ekf2_params.c` / `params_*.yaml`) where it gives one.
px4_param_table! {
    gyro_noise: 1e-4, 0.1;
    accel_noise: 1e-2, 1.0;
    gyro_bias_noise: 0.0, 0.01;
    accel_bias_noise: 0.0, 0.01;
    accel_bias_limit: 0.0, 0.8;
    gnss_pos_noise: 0.01, 10.0;
    gnss_vel_noise: 0.01, 5.0;
    gnss_pos_gate: 1.0, 100.0;
    gnss_vel_gate: 1.0, 100.0;
    gnss_delay_s: 0.0, 0.3;
    gnss_delay_sd_s: 0.0, 0.5;
    gnss_min_sats: 4.0, 12.0;
    gnss_max_pdop: 1.5, 5.0;
    gnss_max_hacc: 2.0, 100.0;
    gnss_max_vacc: 2.0, 100.0;
    gnss_max_sacc: 0.5, 10.0;
    gnss_health_time_s: 0.1, 100.0;
    antenna_x: -10.0, 10.0;
    antenna_y: -10.0, 10.0;
    antenna_z: -10.0, 10.0;
    baro_noise: 0.01, 15.0;
    baro_gate: 1.0, 100.0;
    mag_noise_ut: 0.1, 100.0;
    mag_gate: 1.0, 100.0;
    heading_gate: 1.0, 100.0;
    mag_declination_deg: -180.0, 180.0;
    dead_reckon_timeout_s: 0.5, 3600.0;
    imu_gap_reset_s: 0.02, 10.0;
    gnss_default_sacc: 0.01, 10.0;
    baro_rate_hz: 1.0, 100.0;
    mag_rate_hz: 1.0, 100.0;
    gnss_corr_sd_ne: 0.0, 50.0;
    gnss_corr_sd_d: 0.0, 50.0;
    att_floor_deg: 0.0, 10.0;
    imu_scale_sd: 0.0, 0.2;
    |
    use_gnss;
    gnss_height_ref;
    use_baro;
    use_mag;
    mag_check;
    mag_decl_wmm;
    fixed_wing;
    gnss_delay_auto;
}

/// Event counters of the `px4` variant (diagnostics beyond [`NavState`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Px4Counters {
    /// IMU samples rejected (invalid value, duplicate, time backwards).
    pub imu_rejected: u32,
    /// IMU intervals longer than 1.5 sample periods bridged.
    pub imu_gaps: u32,
    /// GNSS fixes rejected as invalid input or out of time order.
    pub gnss_rejected: u32,
    /// GNSS fixes not passed to EKF2 because they carry no horizontal velocity.
    pub gnss_no_velocity: u32,
    /// Barometer samples rejected.
    pub baro_rejected: u32,
    /// Magnetometer samples rejected.
    pub mag_rejected: u32,
    /// Aiding samples received before the first IMU sample (not used).
    pub before_first_imu: u32,
    /// EKF2 update cycles run.
    pub updates: u64,
    /// Re-initialisations because EKF2 produced a non-finite state.
    pub non_finite: u32,
}

/// Averages samples of one sensor over an output period (PX4 `sensors` module).
#[derive(Debug, Clone, Copy, Default)]
struct Averager {
    n: u32,
    t0_us: u64,
    dt_sum_us: f64,
    sum: [f64; 3],
    last_out_us: Option<u64>,
}

impl Averager {
    /// Add a sample; returns the mean (time, value) when an output is due.
    fn add(&mut self, t_us: u64, v: [f64; 3], rate_hz: f64) -> Option<(u64, [f64; 3])> {
        if self.n == 0 {
            self.t0_us = t_us;
        }
        self.n += 1;
        self.dt_sum_us += (t_us - self.t0_us) as f64;
        for (s, x) in self.sum.iter_mut().zip(v) {
            *s += x;
        }
        let period_us = (1e6 / rate_hz) as u64;
        // Half a sample period of slack so a 100 Hz sensor averaged to 20 Hz gives
        // exactly every fifth sample.
        let due = self
            .last_out_us
            .is_none_or(|l| t_us + period_us / 10 >= l + period_us);
        if !due {
            return None;
        }
        let k = f64::from(self.n);
        let out = (
            self.t0_us + (self.dt_sum_us / k).round() as u64,
            self.sum.map(|s| s / k),
        );
        *self = Self {
            last_out_us: Some(t_us),
            ..Self::default()
        };
        Some(out)
    }
}

/// Largest spread of the specific force about its mean still taken for rest, m/s² RMS
/// (an idling piston engine shakes the IMU by 1–2.5 m/s² while the vehicle stands still;
/// the `eskf` variant's bound).
const REST_VIBRATION_RMS: f64 = crate::estimator::rest::VIBRATION_RMS_MPS2;
/// Largest spread of the angular rate about its mean still taken for rest, rad/s RMS per
/// sample: sensor noise and an engine's vibration (the simulated consumer gyro beside an
/// idling engine reads 0.021 rad/s). The mean rate is not tested: on a raw gyro it is the
/// bias (up to 5 °/s). Rotation shows in the fast mean ([`REST_RATE_STEP`]).
const REST_RATE_RMS: f64 = 0.05;
/// Largest difference of the mean specific force's magnitude from gravity at rest, m/s²:
/// a raw consumer accelerometer's bias and scale error read 10.5 m/s² at rest (the
/// `eskf` allows 4 × its 0.3 m/s² bias prior). A steady horizontal acceleration barely
/// changes the magnitude anyway (1 m/s²: +0.05 m/s²); the receiver and the fast means
/// tell motion.
const REST_FORCE_DEV: f64 = crate::estimator::rest::SPECIFIC_FORCE_TOL_MPS2;
/// A receiver reporting a ground speed above this ends the rest, m/s.
const REST_SPEED_MPS: f64 = crate::estimator::rest::SPEED_MPS;
/// The IMU must look still this long before the vehicle is declared at rest, µs.
const REST_HOLD_US: u64 = 1_000_000;
/// Time constant of the rest detector's low-passed statistics, s.
const REST_TAU_S: f64 = 0.5;
/// Time constant of the rest detector's fast means, s: a change of the mean specific
/// force by [`REST_ACCEL_STEP`] or of the mean rate by [`REST_RATE_STEP`] against the
/// slow means ends the rest at once (a take-off run at 3 m/s² is 1 m/s fast before the
/// slow variance notices it).
const REST_FAST_TAU_S: f64 = 0.1;
/// See [`REST_FAST_TAU_S`], m/s².
const REST_ACCEL_STEP: f64 = 0.7;
/// See [`REST_FAST_TAU_S`], rad/s. A hovering multicopter's attitude control moves the
/// 0.1 s mean rate by more than this (with 0.05 rad/s the 2015 octocopter's hover was taken
/// for rest and its roll/pitch without magnetometer went 0.6/0.9 → 2.1/2.7°); a 0.1 s mean
/// of the consumer gyro's noise moves by 0.002 rad/s.
const REST_RATE_STEP: f64 = 0.01;

/// The vehicle-at-rest input that PX4's land detector gives EKF2
/// (`vehicle_land_detected.at_rest` → `set_vehicle_at_rest`). EKF2 then fuses zero
/// velocity (`ZeroVelocityUpdate.cpp`) and zero angular rate (`ZeroGyroUpdate.cpp`),
/// which is how it learns a raw gyro's bias, the vertical axis's included, before the
/// vehicle moves; without it a magnetometer-less vehicle's yaw drifts at the bias.
/// At rest: the specific force steady (spread ≤ [`REST_VIBRATION_RMS`]) with a mean of
/// gravity (±[`REST_FORCE_DEV`]), the rate steady (spread ≤ [`REST_RATE_RMS`]), for
/// [`REST_HOLD_US`], and the last GNSS velocity, at most 2 s old, below
/// [`REST_SPEED_MPS`]. The receiver must confirm: straight and level flight, and a
/// hover seen through a telemetry-rate IMU (the auav-2016 log decimated to 10 Hz, roll
/// 0.11 → 1.13° with zero-rate fusion in the hover), look still to an IMU alone.
#[derive(Debug, Clone, Copy, Default)]
struct RestDetector {
    f: [f64; 3],
    w: [f64; 3],
    f_fast: [f64; 3],
    w_fast: [f64; 3],
    f_var: f64,
    w_var: f64,
    init: bool,
    still_since_us: Option<u64>,
    /// Sensor time and horizontal speed of the last GNSS velocity.
    last_fix: Option<(u64, f64)>,
}

impl RestDetector {
    fn update(&mut self, t_us: u64, w: [f64; 3], f: [f64; 3], dt: f64) {
        if !self.init {
            *self = Self {
                f,
                w,
                f_fast: f,
                w_fast: w,
                f_var: REST_VIBRATION_RMS * REST_VIBRATION_RMS,
                w_var: REST_RATE_RMS * REST_RATE_RMS,
                init: true,
                last_fix: self.last_fix,
                still_since_us: None,
            };
        }
        let a = (dt / REST_TAU_S).clamp(0.0, 1.0);
        let b = (dt / REST_FAST_TAU_S).clamp(0.0, 1.0);
        let (mut df2, mut dw2, mut sf2, mut sw2) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..3 {
            self.f[i] += (f[i] - self.f[i]) * a;
            self.w[i] += (w[i] - self.w[i]) * a;
            self.f_fast[i] += (f[i] - self.f_fast[i]) * b;
            self.w_fast[i] += (w[i] - self.w_fast[i]) * b;
            df2 += (f[i] - self.f[i]).powi(2);
            dw2 += (w[i] - self.w[i]).powi(2);
            sf2 += (self.f_fast[i] - self.f[i]).powi(2);
            sw2 += (self.w_fast[i] - self.w[i]).powi(2);
        }
        self.f_var += (df2 - self.f_var) * a;
        self.w_var += (dw2 - self.w_var) * a;
        let f_norm = self.f.iter().map(|x| x * x).sum::<f64>().sqrt();
        let still = (f_norm - common::geo::STANDARD_GRAVITY).abs() < REST_FORCE_DEV
            && self.f_var < REST_VIBRATION_RMS * REST_VIBRATION_RMS
            && self.w_var < REST_RATE_RMS * REST_RATE_RMS
            && sf2 < REST_ACCEL_STEP * REST_ACCEL_STEP
            && sw2 < REST_RATE_STEP * REST_RATE_STEP;
        self.still_since_us = match (still, self.still_since_us) {
            (false, _) => None,
            (true, None) => Some(t_us),
            (true, s) => s,
        };
    }

    /// `| |f̄| − g |` of the slow mean, m/s²: at rest, the accelerometer's error on the
    /// vertical axis (bias and scale).
    fn force_err(&self) -> f64 {
        let n = self.f.iter().map(|x| x * x).sum::<f64>().sqrt();
        (n - common::geo::STANDARD_GRAVITY).abs()
    }

    fn gnss_speed(&mut self, t_us: u64, speed_mps: f64) {
        self.last_fix = Some((t_us, speed_mps));
    }

    fn at_rest(&self, t_us: u64) -> bool {
        let imu_still = self
            .still_since_us
            .is_some_and(|s| t_us.saturating_sub(s) >= REST_HOLD_US);
        let receiver_agrees = self
            .last_fix
            .is_some_and(|(tf, v)| t_us.saturating_sub(tf) <= 2_000_000 && v < REST_SPEED_MPS);
        imu_still && receiver_agrees
    }
}

/// Last values of EKF2's 8-bit reset counters, accumulated into [`ResetCounters`].
#[derive(Debug, Clone, Copy, Default)]
struct Px4ResetCounts {
    quat: u8,
    vel_ne: u8,
    vel_d: u8,
    pos_ne: u8,
    pos_d: u8,
}

/// PX4 EKF2 as an [`Estimator`]. Construct with [`Px4Ekf::new`] or
/// [`Px4Ekf::with_params`].
pub struct Px4Ekf {
    id: Name,
    params: Px4Params,
    /// The filter; `None` before the first IMU sample or if allocation failed.
    ekf: Option<Handle>,
    /// Sensor-clock time that maps to [`CLOCK_START_US`].
    base_us: u64,
    last_imu_t: Option<u64>,
    prev_rate: Option<([f64; 3], [f64; 3])>,
    nominal_dt: f64,
    backwards_run: u32,
    last_gnss_t: Option<u64>,
    last_baro_t: Option<u64>,
    last_mag_t: Option<u64>,
    baro_avg: Averager,
    mag_avg: Averager,
    last_rate: [f64; 3],
    last_force: [f64; 3],
    px4_resets: Px4ResetCounts,
    resets: ResetCounters,
    rejected_inputs: u32,
    t_bad_input: Option<u64>,
    t_reinit: Option<u64>,
    t_clip: Option<u64>,
    counters: Px4Counters,
    /// GNSS use as the [`Estimator::gnss_report`] tells it.
    gnss: GnssReport,
    /// EKF2's last GNSS position/velocity fusion times seen (µs, EKF2 clock): a new one
    /// means a fix was fused.
    gnss_fuse_seen: (u64, u64),
    /// Sensor time of the first valid 3D fix fed, µs (for `first_use_after_s`).
    first_3d_fix_t: Option<u64>,
    /// The receiver's slowly varying error (north/east per axis, down), 1σ, m, from the
    /// last fix fed ([`Px4Params::gnss_corr_sd_ne`]).
    gnss_corr: Option<(f64, f64)>,
    /// The at-rest input to EKF2.
    rest: RestDetector,
    /// Attitude errors EKF2 does not model, for the reported σ.
    unmodelled_att: crate::estimator::UnmodelledAttitude,
    /// The accelerometer's error on the vertical axis at the last rest, m/s²
    /// ([`RestDetector::force_err`]; kept through re-initialisations: the unit's).
    rest_force_err_mps2: f64,
    /// On-line GNSS latency fit (`gnss_delay_auto`).
    latency: crate::latency::LatencyFit,
    /// Velocity from the positions for receivers that report none.
    vel_from_pos: crate::estimator::VelocityFromPositions,
    /// Fitted latency applied on top of `gnss_delay_s`, s.
    latency_applied_s: f64,
    /// 1σ of the error of the latency EKF2 is given, s (`LatencyFit::error_sd`, at the
    /// last fix with a velocity).
    latency_err_sd_s: f64,
}

impl core::fmt::Debug for Px4Ekf {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Px4Ekf")
            .field("id", &self.id)
            .field("running", &self.ekf.is_some())
            .field("last_imu_t", &self.last_imu_t)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

fn make_name(s: &str) -> Name {
    let mut n = Name::new();
    for c in s.chars() {
        if n.push(c).is_err() {
            break;
        }
    }
    n
}

fn f3(v: [f64; 3]) -> [f32; 3] {
    [v[0] as f32, v[1] as f32, v[2] as f32]
}

fn d3(v: [f32; 3]) -> [f64; 3] {
    [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn finite(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Square root of a variance reported by EKF2 (0 for negative or non-finite values).
fn sd(var: f32) -> f64 {
    let v = f64::from(var);
    if v.is_finite() && v > 0.0 {
        v.sqrt()
    } else {
        0.0
    }
}

/// A test ratio if it is finite and the source was updated within the last second
/// (`timestamp_sample` and `now` on EKF2's clock).
fn ratio(r: f32, timestamp_sample: u64, now: u64) -> Option<f32> {
    (r.is_finite()
        && r >= 0.0
        && timestamp_sample > 0
        && now.saturating_sub(timestamp_sample) < RECENT_US)
        .then_some(r)
}

impl Px4Ekf {
    /// A new, uninitialised `px4` estimator with PX4's default parameters.
    pub fn new(id: &str) -> Self {
        Self::with_params(id, Px4Params::default())
    }

    /// A new, uninitialised `px4` estimator with the given parameters.
    pub fn with_params(id: &str, params: Px4Params) -> Self {
        Self {
            id: make_name(id),
            params,
            ekf: None,
            base_us: 0,
            last_imu_t: None,
            prev_rate: None,
            nominal_dt: 0.0,
            backwards_run: 0,
            last_gnss_t: None,
            last_baro_t: None,
            last_mag_t: None,
            baro_avg: Averager::default(),
            mag_avg: Averager::default(),
            last_rate: [0.0; 3],
            last_force: [0.0; 3],
            px4_resets: Px4ResetCounts::default(),
            resets: ResetCounters::default(),
            rejected_inputs: 0,
            t_bad_input: None,
            t_reinit: None,
            t_clip: None,
            counters: Px4Counters::default(),
            gnss: GnssReport::default(),
            gnss_fuse_seen: (0, 0),
            first_3d_fix_t: None,
            gnss_corr: None,
            rest: RestDetector::default(),
            unmodelled_att: Default::default(),
            rest_force_err_mps2: 0.0,
            latency: crate::latency::LatencyFit::online(),
            vel_from_pos: Default::default(),
            latency_applied_s: 0.0,
            latency_err_sd_s: params.gnss_delay_sd_s,
        }
    }

    /// Current parameters.
    pub fn parameters(&self) -> &Px4Params {
        &self.params
    }

    /// Event counters.
    pub fn counters(&self) -> &Px4Counters {
        &self.counters
    }

    /// Count the fixes EKF2 fused since the last call, from its fusion time stamps
    /// (EKF2 fuses each GNSS sample once, on its delayed horizon).
    fn count_gnss_fusions(&mut self) {
        let Some(h) = self.ekf.as_ref() else { return };
        let e = &h.0;
        let t = (
            e.aid_src_gnss_pos().time_last_fuse,
            e.aid_src_gnss_vel().time_last_fuse,
        );
        let (p0, v0) = self.gnss_fuse_seen;
        if (t.0 > p0 && t.0 > 0) || (t.1 > v0 && t.1 > 0) {
            self.gnss.used = self.gnss.used.saturating_add(1);
            if self.gnss.first_use_after_s.is_none() {
                // EKF2's fusion time back on the sensor clock (the inverse of `ekf_time`).
                let fused = (t.0.max(t.1) + self.base_us).saturating_sub(CLOCK_START_US);
                if let Some(t0) = self.first_3d_fix_t {
                    self.gnss.first_use_after_s = Some(fused.saturating_sub(t0) as f64 * 1e-6);
                }
            }
        }
        self.gnss_fuse_seen = t;
    }

    /// Feed the latency fit a fix's velocity and, with `gnss_delay_auto`, apply its
    /// estimate (clamped to `latency::MAX_APPLIED_S`) as EKF2's GNSS delay once it
    /// differs from the one in use by 20 ms or more (kept as the part beyond
    /// `gnss_delay_s`, which may be negative).
    fn update_latency(&mut self, t_us: u64, vel_ne: [f64; 2]) {
        self.latency.gnss(t_us, vel_ne);
        self.gnss.latency_fit_s = self.latency.nonzero();
        let applied = if self.params.gnss_delay_auto {
            if let Some(l) = self.latency.estimate_nonzero() {
                // The fit measures the whole latency from the stamps: it replaces
                // `gnss_delay_s` (added to it, a user's 0.2 s and a fitted 0.2 s made 0.4 s).
                let l = l.clamp(0.0, crate::latency::MAX_APPLIED_S) - self.params.gnss_delay_s;
                if (l - self.latency_applied_s).abs() >= 0.02 {
                    self.latency_applied_s = l;
                    if let Some(h) = self.ekf.as_mut() {
                        h.0.params_mut()
                            .set_gps_delay_ms(((self.params.gnss_delay_s + l) * 1000.0) as f32);
                    }
                }
            }
            self.params.gnss_delay_s + self.latency_applied_s
        } else {
            self.params.gnss_delay_s
        };
        self.gnss.latency_s = Some(applied);
        self.latency_err_sd_s = self.latency.error_sd(
            applied,
            self.params.gnss_delay_s,
            self.params.gnss_delay_sd_s,
        );
    }

    /// True while an EKF2 instance is running (after the first IMU sample).
    pub fn is_running(&self) -> bool {
        self.ekf.is_some()
    }

    /// EKF2's raw control status bits (`filter_control_status_u`), 0 when not running.
    pub fn control_status_bits(&self) -> u64 {
        self.ekf.as_ref().map_or(0, |h| h.0.control_status_raw())
    }

    fn now(&self) -> u64 {
        self.last_imu_t.unwrap_or(0)
    }

    fn recent(&self, t: Option<u64>) -> bool {
        t.is_some_and(|t| self.now().saturating_sub(t) < RECENT_US)
    }

    fn reject(&mut self, e: InputError) -> Result<(), InputError> {
        self.rejected_inputs = self.rejected_inputs.saturating_add(1);
        self.t_bad_input = Some(self.now());
        Err(e)
    }

    /// Sensor time → EKF2 time, `None` for a sample from before the EKF2 time line.
    fn ekf_time(&self, t_us: u64) -> Option<u64> {
        (t_us + CLOCK_START_US).checked_sub(self.base_us)
    }

    /// Write every parameter into EKF2.
    fn apply_params(&mut self) {
        let p = self.params;
        let fitted_s = self.latency_applied_s;
        let Some(h) = self.ekf.as_mut() else {
            return;
        };
        let ekf = &mut h.0;
        {
            let mut m = ekf.params_mut();
            m.set_gyro_noise(p.gyro_noise as f32);
            m.set_accel_noise(p.accel_noise as f32);
            m.set_gyro_bias_noise(p.gyro_bias_noise as f32);
            m.set_accel_bias_noise(p.accel_bias_noise as f32);
            m.set_accel_bias_limit_m_s2(p.accel_bias_limit as f32);
            m.set_gps_pos_noise(p.gnss_pos_noise as f32);
            m.set_gps_vel_noise(p.gnss_vel_noise as f32);
            m.set_gps_pos_gate(p.gnss_pos_gate as f32);
            m.set_gps_vel_gate(p.gnss_vel_gate as f32);
            m.set_gps_delay_ms(((p.gnss_delay_s + fitted_s) * 1000.0) as f32);
            // The observation buffers hold what the largest delay needs (EKF2 sizes them
            // from `EKF2_DELAY_MAX`, 110 ms in the library: a longer GNSS delay fell off
            // their end), room for the fitted latency included.
            m.set_delay_max_ms(
                ((p.gnss_delay_s + crate::latency::MAX_APPLIED_S) * 1000.0).max(110.0) as f32,
            );
            m.set_required_nsats(p.gnss_min_sats.round() as i32);
            m.set_required_pdop(p.gnss_max_pdop as f32);
            m.set_required_eph_m(p.gnss_max_hacc as f32);
            m.set_required_epv_m(p.gnss_max_vacc as f32);
            m.set_required_sacc_m_s(p.gnss_max_sacc as f32);
            m.set_gps_pos_body([p.antenna_x as f32, p.antenna_y as f32, p.antenna_z as f32]);
            m.set_gps_control(if p.use_gnss {
                GnssControl::HPOS | GnssControl::VPOS | GnssControl::VEL
            } else {
                GnssControl::empty()
            });
            m.set_hgt_ref(if p.gnss_height_ref && p.use_gnss {
                HeightReference::Gnss
            } else {
                HeightReference::Baro
            });
            m.set_baro_noise(p.baro_noise as f32);
            m.set_baro_innov_gate(p.baro_gate as f32);
            m.set_baro_control(if p.use_baro {
                BaroControl::Enabled
            } else {
                BaroControl::Disabled
            });
            m.set_mag_noise((p.mag_noise_ut * GAUSS_PER_UT) as f32);
            m.set_mag_innov_gate(p.mag_gate as f32);
            m.set_heading_innov_gate(p.heading_gate as f32);
            m.set_mag_declination_deg(p.mag_declination_deg as f32);
            // EKF2 uses `EKF2_MAG_DECL` only with the "saved declination" bit set and the
            // WMM bit clear (`Ekf::getMagDeclination`, `mag_control.cpp`).
            m.set_mag_decl_type(if p.mag_decl_wmm {
                MagDeclinationControl::USE_GEO_DECL | MagDeclinationControl::SAVE_GEO_DECL
            } else {
                MagDeclinationControl::SAVE_GEO_DECL
            });
            m.set_mag_check_mask(if p.mag_check {
                ekf2::MagCheckControl::STRENGTH
            } else {
                ekf2::MagCheckControl::empty()
            });
            m.set_mag_fusion_type(if p.use_mag {
                MagFusionType::Auto
            } else {
                MagFusionType::None
            });
            m.set_no_aid_timeout_us((p.dead_reckon_timeout_s * 1e6).round() as i32);
        }
        ekf.set_is_fixed_wing(p.fixed_wing);
        ekf.set_min_required_gps_health_time((p.gnss_health_time_s * 1e6).round() as u32);
        ekf.update_parameters();
    }

    /// Start a new EKF2 instance whose clock starts at sensor time `t_us`.
    fn start(&mut self, t_us: u64) {
        self.ekf = Ekf::new().ok().map(Handle);
        self.base_us = t_us;
        self.px4_resets = Px4ResetCounts::default();
        self.apply_params();
    }

    /// Drop the filter; the next IMU sample starts a new one. `at_us` is the sensor
    /// time the re-initialisation is reported at.
    fn reinit(&mut self, at_us: u64) {
        if self.ekf.is_some() || self.last_imu_t.is_some() {
            self.resets.reinit = self.resets.reinit.wrapping_add(1);
        }
        self.t_reinit = Some(at_us);
        self.ekf = None;
        self.gnss_fuse_seen = (0, 0);
        self.last_imu_t = None;
        self.prev_rate = None;
        self.nominal_dt = 0.0;
        self.backwards_run = 0;
        self.last_gnss_t = None;
        self.last_baro_t = None;
        self.last_mag_t = None;
        self.baro_avg = Averager::default();
        self.mag_avg = Averager::default();
        self.rest = RestDetector::default();
        self.unmodelled_att = Default::default();
        // A new time line (a restarted sensor clock): the fit's history is of the old
        // one. What it found stays (a receiver's latency does not change with a restart).
        self.latency.restart();
    }

    /// Accumulate EKF2's 8-bit reset counters into ours.
    fn track_resets(&mut self) {
        let Some(h) = self.ekf.as_ref() else {
            return;
        };
        let e = &h.0;
        let now = Px4ResetCounts {
            quat: e.quat_reset_count(),
            vel_ne: e.vel_ne_reset_count(),
            vel_d: e.vel_d_reset_count(),
            pos_ne: e.pos_ne_reset_count(),
            pos_d: e.pos_d_reset_count(),
        };
        let was = self.px4_resets;
        let add = |c: &mut u16, a: u8, b: u8| *c = c.wrapping_add(u16::from(a.wrapping_sub(b)));
        add(&mut self.resets.attitude, now.quat, was.quat);
        add(&mut self.resets.vel_ne, now.vel_ne, was.vel_ne);
        add(&mut self.resets.vel_d, now.vel_d, was.vel_d);
        add(&mut self.resets.pos_ne, now.pos_ne, was.pos_ne);
        add(&mut self.resets.pos_d, now.pos_d, was.pos_d);
        self.px4_resets = now;
    }

    /// True if EKF2's state is finite.
    fn state_finite(&self) -> bool {
        let Some(h) = self.ekf.as_ref() else {
            return true;
        };
        let e = &h.0;
        let (lat, lon, alt) = e.lat_lon_alt();
        finite(&e.quaternion())
            && finite(&e.velocity_ned())
            && finite(&e.gyro_bias())
            && finite(&e.accel_bias())
            && finite(&e.pos_variance())
            && finite(&e.vel_variance())
            && (!e.global_origin_valid() || (lat.is_finite() && lon.is_finite() && alt.is_finite()))
    }

    /// Check an aiding sample's time: before the first IMU sample it is not used
    /// (`Ok(None)`), older than the last one of its kind or than the EKF2 time line it is
    /// rejected, otherwise its EKF2 time is returned.
    fn aiding_time(&mut self, t_us: u64, last: Option<u64>) -> Result<Option<u64>, InputError> {
        if let Some(l) = last {
            if t_us < l {
                return Err(InputError::TimeBackwards { t_us, last_us: l });
            }
        }
        if self.ekf.is_none() {
            self.counters.before_first_imu += 1;
            return Ok(None);
        }
        match self.ekf_time(t_us) {
            Some(t) => Ok(Some(t)),
            None => Err(InputError::TimeBackwards {
                t_us,
                last_us: self.base_us,
            }),
        }
    }

    /// Roll, pitch and yaw one-sigma values (rad) from EKF2's NED rotation variances
    /// (tilt resolved into the heading frame) and its yaw variance.
    fn attitude_sigmas(e: &Ekf<'static>, yaw: f64) -> [f64; 3] {
        let v = d3(e.rot_var_ned());
        let v = v.map(|x| if x.is_finite() && x > 0.0 { x } else { 0.0 });
        let (s, c) = yaw.sin_cos();
        [
            (c * c * v[0] + s * s * v[1]).sqrt(),
            (s * s * v[0] + c * c * v[1]).sqrt(),
            sd(e.yaw_variance()),
        ]
    }

    fn build_state(&self) -> NavState {
        let mut st = NavState {
            t_us: self.now(),
            estimator_id: self.id.clone(),
            variant: make_name("px4"),
            status: SolutionStatus::Invalid,
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            resets: self.resets,
            rejected_inputs: self.rejected_inputs,
            ..Default::default()
        };
        let mut flags = NavFlags::default();
        flags.set(NavFlags::BAD_INPUT, self.recent(self.t_bad_input));
        flags.set(NavFlags::REINITIALISED, self.recent(self.t_reinit));
        flags.set(NavFlags::IMU_CLIPPING, self.recent(self.t_clip));
        let Some(h) = self.ekf.as_ref() else {
            st.flags = flags;
            return st;
        };
        if !self.state_finite() {
            st.flags = flags;
            return st;
        }
        let e = &h.0;
        let q = e.quaternion();
        let mut q = [q[0], q[1], q[2], q[3]].map(f64::from);
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n > 0.5 {
            q.iter_mut().for_each(|x| *x /= n);
        } else {
            q = [1.0, 0.0, 0.0, 0.0];
        }
        let (roll, pitch, yaw) = common::geo::quat_to_euler(q);
        let v = d3(e.velocity_ned());
        let cs = e.control_status();
        let soln = e.soln_status();
        let origin = e.global_origin_valid();
        let (lat, lon, alt) = e.lat_lon_alt();
        let now_ekf = self.ekf_time(self.now()).unwrap_or(0);
        let fused_recently = |t: u64| t > 0 && now_ekf.saturating_sub(t) < RECENT_US;

        // Attitude, velocity, position.
        st.quat_nb = q;
        st.roll_deg = roll.to_degrees();
        st.pitch_deg = pitch.to_degrees();
        st.yaw_deg = common::geo::wrap_360(yaw.to_degrees());
        st.vel_ned_mps = v;
        st.vel_body_mps = common::geo::quat_rotate_inv(q, v);
        if origin {
            st.lat_deg = lat.clamp(-90.0, 90.0);
            st.lon_deg = common::geo::wrap_180(lon);
            st.height_m = f64::from(alt);
        } else {
            st.height_m = -f64::from(e.position_ned()[2]);
            if !st.height_m.is_finite() {
                st.height_m = 0.0;
            }
        }
        let bg = d3(e.gyro_bias());
        let ba = d3(e.accel_bias());
        st.gyro_bias_rad_s = bg;
        st.accel_bias_mps2 = ba;
        st.rate_body_rad_s = [0, 1, 2].map(|i| self.last_rate[i] - bg[i]);
        st.accel_body_mps2 = [0, 1, 2].map(|i| self.last_force[i] - ba[i]);
        let baro_bias = e.baro_bias_estimator_status();
        st.baro_ref = if self.params.use_baro && baro_bias.bias.is_finite() {
            BaroReference::OffsetM(f64::from(baro_bias.bias))
        } else {
            BaroReference::None
        };
        let mag_on = cs.intersects(ControlStatus::MAG_3D | ControlStatus::MAG_HDG);
        let me = e.mag_earth_field();
        let mb = e.mag_bias();
        if self.params.use_mag && finite(&me) && finite(&mb) {
            st.mag_earth_ut = Some(d3(me).map(|x| x / GAUSS_PER_UT));
            st.mag_bias_ut = Some(d3(mb).map(|x| x / GAUSS_PER_UT));
        }

        // One-sigma values.
        let pv = e.pos_variance();
        let vv = e.vel_variance();
        // The receiver's slowly varying error stays in the position whatever EKF2's white
        // measurement model averaged (added in quadrature, as the `thesis` variant does):
        // on the simulated circuit EKF2's own east σ held 64 % of the errors inside 3σ.
        let (c_ne, c_d) = self.gnss_corr.unwrap_or((0.0, 0.0));
        // EKF2 has no latency state: fixes fused δL late hold the position v δL behind
        // (EQUATIONS-thesis.md I-23).
        let lat = if self.gnss_corr.is_some() {
            st.vel_ned_mps.map(|v| v * self.latency_err_sd_s)
        } else {
            [0.0; 3]
        };
        let sd_plus = |v: f32, c: f64, l: f64| sd(v).hypot(c).hypot(l);
        st.sigma = NavSigma {
            pos_ned_m: [
                sd_plus(pv[0], c_ne, lat[0]),
                sd_plus(pv[1], c_ne, lat[1]),
                sd_plus(pv[2], c_d, lat[2]),
            ],
            vel_ned_mps: [sd(vv[0]), sd(vv[1]), sd(vv[2])],
            att_rad: {
                // Errors no EKF2 state absorbs (EQUATIONS.md §17, as for `eskf`/`thesis`):
                // uncalibrated, the simulated fixed-wing's gyro misalignment left roll and
                // pitch 2.5° off after a turn at EKF2's σ of 0.3° (88 % inside 3σ; 0.16°
                // with the unit's calibration applied).
                let extra = self.unmodelled_att.variance(
                    self.params.att_floor_deg.to_radians(),
                    self.params.imu_scale_sd,
                );
                // The tilt an accelerometer bias beyond EKF2's prior holds (thesis I-22,
                // Groves 2013 §5.6.2: b/g): EKF2 takes the biases to be within
                // `EKF2_ABIAS_INIT` (0.2 m/s²) and its tilt σ shrinks to that; a rest that
                // shows a larger error on the vertical axis marks an uncalibrated unit,
                // whose horizontal biases EKF2 may never learn (the consumer circuit: roll
                // 3.8° off at σ 1.15° for 120 s, its y bias learned 0.1 m/s² the wrong way).
                let b0 = f64::from(e.params().accel_bias_init());
                let eb = self.rest_force_err_mps2;
                let tilt_ba =
                    (eb * eb - b0 * b0).max(0.0) / (common::geo::STANDARD_GRAVITY.powi(2));
                let s = Self::attitude_sigmas(e, yaw);
                [
                    (s[0] * s[0] + extra + tilt_ba).sqrt(),
                    (s[1] * s[1] + extra + tilt_ba).sqrt(),
                    (s[2] * s[2] + extra).sqrt(),
                ]
            },
            gyro_bias_rad_s: e.gyro_bias_variance().map(sd),
            accel_bias_mps2: e.accel_bias_variance().map(sd),
            baro_ref: sd(baro_bias.bias_var),
        };

        // Innovation test ratios.
        let gp = e.aid_src_gnss_pos();
        let gv = e.aid_src_gnss_vel();
        let bh = e.aid_src_baro_hgt();
        let gh = e.aid_src_gnss_hgt();
        let mg = e.aid_src_mag();
        let max2 = |r: [f32; 2]| r[0].max(r[1]);
        let max3 = |r: [f32; 3]| r[0].max(r[1]).max(r[2]);
        let height = if cs.contains(ControlStatus::BARO_HGT) {
            ratio(bh.test_ratio, bh.timestamp_sample, now_ekf)
        } else {
            ratio(gh.test_ratio, gh.timestamp_sample, now_ekf)
        };
        st.test_ratios = TestRatios {
            gnss_pos: ratio(max2(gp.test_ratio), gp.timestamp_sample, now_ekf),
            gnss_vel: ratio(max3(gv.test_ratio), gv.timestamp_sample, now_ekf),
            height,
            heading: if cs.contains(ControlStatus::MAG_HDG) {
                let r = e.heading_innov_test_ratio();
                (r.is_finite() && r >= 0.0).then_some(r)
            } else {
                None
            },
            mag: ratio(max3(mg.test_ratio), mg.timestamp_sample, now_ekf),
        };

        // Validity as EKF2 states it, within the σ bounds every variant applies (tilt σ
        // < 5°, yaw σ < 10°: [`TILT_VALID_SD_DEG`], [`YAW_VALID_SD_DEG`]). EKF2 calls its
        // yaw aligned after a reset to its yaw estimator bank whatever the bank's spread:
        // on the fmu-v5 log, barely moving, it reset 71° off with σ 14.7° and vouched for it.
        let sig_att = st.sigma.att_rad;
        let tilt_ok =
            e.attitude_valid() && sig_att[0].max(sig_att[1]) < TILT_VALID_SD_DEG.to_radians();
        let yaw_ok =
            tilt_ok && e.yaw_align_complete() && sig_att[2] < YAW_VALID_SD_DEG.to_radians();
        let vel_ok = tilt_ok && e.local_velocity_valid();
        let pos_ok = tilt_ok && origin && e.global_position_valid();
        let hgt_ok = tilt_ok && origin && soln.contains(SolnStatus::POS_VERT_ABS);
        let gnss_fused = fused_recently(gp.time_last_fuse) || fused_recently(gv.time_last_fuse);
        let gnss_rejected = (gp.innovation_rejected != 0
            && ratio(max2(gp.test_ratio), gp.timestamp_sample, now_ekf).is_some())
            || (gv.innovation_rejected != 0
                && ratio(max3(gv.test_ratio), gv.timestamp_sample, now_ekf).is_some())
            || soln.contains(SolnStatus::GPS_GLITCH)
            || cs.contains(ControlStatus::GNSS_FAULT);
        flags.set(NavFlags::ATTITUDE_VALID, tilt_ok);
        flags.set(NavFlags::HEADING_VALID, yaw_ok);
        flags.set(NavFlags::VELOCITY_VALID, vel_ok);
        flags.set(NavFlags::POSITION_VALID, pos_ok);
        flags.set(NavFlags::HEIGHT_VALID, hgt_ok);
        flags.set(
            NavFlags::ALIGNED,
            cs.contains(ControlStatus::TILT_ALIGN | ControlStatus::YAW_ALIGN),
        );
        flags.set(NavFlags::GNSS_FUSED, gnss_fused);
        flags.set(
            NavFlags::MAG_FUSED,
            fused_recently(mg.time_last_fuse) || (mag_on && cs.contains(ControlStatus::MAG_HDG)),
        );
        flags.set(NavFlags::BARO_FUSED, fused_recently(bh.time_last_fuse));
        flags.set(
            NavFlags::HEADING_FROM_GNSS,
            yaw_ok && !mag_on && cs.intersects(ControlStatus::GNSS_VEL | ControlStatus::GNSS_POS),
        );
        flags.set(
            NavFlags::DEAD_RECKONING,
            cs.contains(ControlStatus::INERTIAL_DEAD_RECKONING),
        );
        flags.set(
            NavFlags::IMU_CLIPPING,
            self.recent(self.t_clip)
                || e.fault_status()
                    .contains(ekf2::FaultStatus::BAD_ACC_CLIPPING),
        );
        flags.set(NavFlags::GNSS_REJECTED, gnss_rejected);
        flags.set(
            NavFlags::STATIONARY,
            cs.contains(ControlStatus::VEHICLE_AT_REST),
        );
        st.status = if !tilt_ok {
            SolutionStatus::Invalid
        } else if !(yaw_ok && vel_ok && pos_ok) {
            SolutionStatus::Aligning
        } else if gnss_fused && !flags.has(NavFlags::DEAD_RECKONING) {
            SolutionStatus::Valid
        } else {
            SolutionStatus::Degraded
        };
        st.flags = flags;
        st
    }
}

impl Estimator for Px4Ekf {
    fn variant(&self) -> &'static str {
        "px4"
    }

    fn feed_imu(&mut self, imu: &ImuSample) -> Result<(), InputError> {
        if let Err(e) = imu.validate() {
            self.counters.imu_rejected += 1;
            return self.reject(InputError::Invalid(e.field));
        }
        let t = imu.t_us;
        let mut gap_s = None;
        if let Some(last) = self.last_imu_t {
            if t == last {
                self.counters.imu_rejected += 1;
                return self.reject(InputError::Duplicate(t));
            }
            if t < last {
                self.backwards_run += 1;
                self.counters.imu_rejected += 1;
                let err = InputError::TimeBackwards {
                    t_us: t,
                    last_us: last,
                };
                if last - t > CLOCK_RESTART_US || self.backwards_run >= 10 {
                    // The sensor clock restarted: start again on the new time line.
                    let r = self.reject(err);
                    self.reinit(t);
                    self.t_bad_input = Some(t);
                    return r;
                }
                return self.reject(err);
            }
            let g = (t - last) as f64 * 1e-6;
            if g > self.params.imu_gap_reset_s {
                self.t_bad_input = Some(t);
                self.reinit(t);
            } else {
                gap_s = Some(g);
            }
        }
        self.backwards_run = 0;
        if imu.clip.gyro() || imu.clip.accel() {
            self.t_clip = Some(t);
        }
        let (w, f) = imu.rate_and_force();
        self.last_rate = w;
        self.last_force = f;
        // The increment over the interval ending at `t`.
        let inc = match imu.data {
            ImuData::Rate { .. } => match (gap_s, self.prev_rate) {
                (Some(dt), Some((w0, f0))) => {
                    // Trapezoidal rule with the coning term (1/12)(ω₀ × ω₁)Δt² and the
                    // rotation term ½ Δθ × Δv (Savage 1998, part 1).
                    let c = cross(w0, w);
                    let dth: [f64; 3] =
                        core::array::from_fn(|i| (w0[i] + w[i]) * 0.5 * dt + c[i] * dt * dt / 12.0);
                    let dv_lin: [f64; 3] = core::array::from_fn(|i| (f0[i] + f[i]) * 0.5 * dt);
                    let r = cross(dth, dv_lin);
                    let dv: [f64; 3] = core::array::from_fn(|i| dv_lin[i] + 0.5 * r[i]);
                    Some((dt, dth, dv))
                }
                _ => None,
            },
            ImuData::Delta {
                dt_s,
                dtheta_rad,
                dvel_mps,
            } => {
                let span = gap_s.unwrap_or(dt_s);
                // Missing increments: hold the last rates over the gap.
                let k = if span > 1.5 * dt_s { span / dt_s } else { 1.0 };
                Some((dt_s * k, dtheta_rad.map(|x| x * k), dvel_mps.map(|x| x * k)))
            }
        };
        self.prev_rate = Some((w, f));
        if let Some(dt) = gap_s {
            if self.nominal_dt <= 0.0 {
                self.nominal_dt = dt;
            } else if dt > 1.5 * self.nominal_dt {
                self.counters.imu_gaps += 1;
            } else {
                self.nominal_dt += (dt - self.nominal_dt) * 0.01;
            }
        }
        if self.ekf.is_none() {
            self.start(t);
        }
        self.last_imu_t = Some(t);
        let Some((dt, dth, dv)) = inc else {
            return Ok(());
        };
        let Some(t_ekf) = self.ekf_time(t) else {
            return Ok(());
        };
        let clip = [
            imu.clip.0 & ClipFlags::ACCEL_X != 0,
            imu.clip.0 & ClipFlags::ACCEL_Y != 0,
            imu.clip.0 & ClipFlags::ACCEL_Z != 0,
        ];
        // EKF2 clamps an IMU interval to twice its 10 ms prediction period
        // (`EstimatorInterface::setIMUData`): a telemetry-rate IMU's 100 ms increment would
        // be integrated as 20 ms. Longer increments go in as equal parts of at most 10 ms
        // (constant rate and specific force over the interval, which is what the
        // trapezoid above assumed between two samples), at their own times.
        let parts = ((dt / EKF2_PREDICT_S).ceil() as usize).clamp(1, MAX_IMU_PARTS);
        self.rest.update(t, w, f, dt);
        if let Some(h) = self.ekf.as_ref() {
            if h.0.attitude_valid() {
                // The latency fit takes this interval's specific force in NED.
                let q = h.0.quaternion().map(f64::from);
                let dv_n = common::geo::quat_rotate(q, dv);
                self.latency.imu(t, [dv_n[0], dv_n[1]]);
            }
            let bg = d3(h.0.gyro_bias());
            let r = [0, 1, 2].map(|i| dth[i] / dt - bg[i]);
            self.unmodelled_att
                .add_rate((r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt(), dt);
        }
        let at_rest = self.rest.at_rest(t);
        if at_rest {
            self.rest_force_err_mps2 = self.rest.force_err();
        }
        let k = parts as f64;
        let (dth_k, dv_k, dt_k) = (dth.map(|x| x / k), dv.map(|x| x / k), dt / k);
        if let Some(h) = self.ekf.as_mut() {
            h.0.set_vehicle_at_rest(at_rest);
            for i in 1..=parts {
                let back_us = ((parts - i) as f64 * dt_k * 1e6).round() as u64;
                let sample = PxImu::with_clipping(
                    t_ekf.saturating_sub(back_us),
                    f3(dth_k),
                    f3(dv_k),
                    dt_k as f32,
                    dt_k as f32,
                    clip,
                );
                h.0.set_imu_data(&sample);
                if h.0.update() {
                    self.counters.updates += 1;
                }
            }
        }
        if !self.state_finite() {
            self.counters.non_finite += 1;
            self.reinit(t);
            return Ok(());
        }
        self.track_resets();
        Ok(())
    }

    fn feed_gnss(&mut self, fix: &GnssFix) -> Result<(), InputError> {
        self.gnss.fed = self.gnss.fed.saturating_add(1);
        self.count_gnss_fusions();
        if let Err(e) = fix.validate() {
            self.gnss.refused.invalid = self.gnss.refused.invalid.saturating_add(1);
            self.counters.gnss_rejected += 1;
            return self.reject(InputError::Invalid(e.field));
        }
        if fix.fix.is_3d() && self.first_3d_fix_t.is_none() {
            self.first_3d_fix_t = Some(fix.t_us);
        }
        let t = match self.aiding_time(fix.t_us, self.last_gnss_t) {
            Ok(Some(t)) => t,
            Ok(None) => return Ok(()),
            Err(e) => {
                self.counters.gnss_rejected += 1;
                return self.reject(e);
            }
        };
        self.last_gnss_t = Some(fix.t_us);
        // A receiver that reports no velocity: one from its positions (EKF2 takes it at
        // the fix's time; its speed accuracy covers the lag, `VelocityFromPositions`).
        let (derived, lag_s) = self.vel_from_pos.fill(fix, self.params.gnss_max_sacc);
        if lag_s > 0.0 {
            self.gnss.vel_derived = self.gnss.vel_derived.saturating_add(1);
        }
        let fix = &derived;
        // Horizontal velocity from N/E, else from ground speed and course.
        let vel_ne = match (
            fix.vel_n_mps.zip(fix.vel_e_mps),
            fix.ground_speed_mps,
            fix.course_deg,
        ) {
            (Some((n, e)), _, _) => [n, e],
            (None, Some(gs), Some(c)) => {
                let (s, co) = c.to_radians().sin_cos();
                [gs * co, gs * s]
            }
            _ => {
                self.counters.gnss_no_velocity += 1;
                return Ok(());
            }
        };
        // EKF2 fuses the GNSS velocity in 3-D only. Without a vertical velocity it gets
        // its own estimate (innovation zero: the horizontal components are what it
        // learns from), never a made-up 0 m/s that would drag a climb or descent.
        let vel_d = match fix.vel_d_mps {
            Some(vd) => vd,
            None => {
                self.gnss.vd_unknown = self.gnss.vd_unknown.saturating_add(1);
                self.ekf
                    .as_ref()
                    .map_or(0.0, |h| f64::from(h.0.velocity_ned()[2]))
            }
        };
        let vel = [vel_ne[0], vel_ne[1], vel_d];
        self.rest.gnss_speed(fix.t_us, vel_ne[0].hypot(vel_ne[1]));
        // (Not a derived velocity: half a second old by construction, the fit would
        // take its lag for latency.)
        if lag_s == 0.0 {
            self.update_latency(fix.t_us, vel_ne);
        }
        // Accuracies a receiver did not report: from the DOPs with a 2 m / 3 m
        // range error, else 5 m / 8 m (the EKF2 requirement limits).
        let hacc = fix
            .hacc_m
            .or(fix.hdop.map(|d| 2.0 * d))
            .unwrap_or(self.params.gnss_max_hacc);
        let vacc = fix
            .vacc_m
            .or(fix.vdop.map(|d| 3.0 * d))
            .unwrap_or(self.params.gnss_max_vacc);
        let sacc = fix.sacc_mps.unwrap_or(self.params.gnss_default_sacc);
        if fix.hacc_m.is_none() {
            self.gnss.hacc_unknown = self.gnss.hacc_unknown.saturating_add(1);
            self.gnss.hacc_assumed_m = Some(hacc);
        }
        if fix.sacc_mps.is_none() {
            self.gnss.sacc_assumed_mps = Some(sacc);
        }
        let pdop = fix.pdop.or(fix.hdop).unwrap_or(0.0);
        // No satellite count (`num_sv` 0, as the eskf reads it): EKF2's minimum-satellites
        // check cannot judge the fix, so it gets the minimum itself and the other checks
        // (accuracies, DOP) decide; a 0 would refuse every fix of such a receiver.
        let num_sv = if fix.num_sv == 0 {
            self.gnss.nsv_unknown = self.gnss.nsv_unknown.saturating_add(1);
            self.params.gnss_min_sats.round().clamp(0.0, 255.0) as u8
        } else {
            fix.num_sv
        };
        let sample = PxGnss::new(
            t,
            fix.lat_deg,
            fix.lon_deg,
            fix.height_ellipsoid_m as f32,
            f3(vel),
            hacc as f32,
            vacc as f32,
            sacc as f32,
            pdop as f32,
            fix.fix.code(),
            num_sv,
        );
        if let Some(h) = self.ekf.as_mut() {
            h.0.set_gps_data(&sample);
        }
        self.gnss_corr = Some(crate::estimator::receiver_slow_error_sd(
            fix,
            self.params.gnss_corr_sd_ne,
            self.params.gnss_corr_sd_d,
        ));
        Ok(())
    }

    fn feed_baro(&mut self, baro: &BaroSample) -> Result<(), InputError> {
        if let Err(e) = baro.validate() {
            self.counters.baro_rejected += 1;
            return self.reject(InputError::Invalid(e.field));
        }
        match self.aiding_time(baro.t_us, self.last_baro_t) {
            Ok(Some(_)) => {}
            Ok(None) => return Ok(()),
            Err(e) => {
                self.counters.baro_rejected += 1;
                return self.reject(e);
            }
        };
        self.last_baro_t = Some(baro.t_us);
        let h = common::atmosphere::isa_altitude(baro.pressure_pa);
        if !h.is_finite() {
            self.counters.baro_rejected += 1;
            return self.reject(InputError::Invalid("pressure_pa"));
        }
        let rate = self.params.baro_rate_hz;
        if let Some((t, [h, _, _])) = self.baro_avg.add(baro.t_us, [h, 0.0, 0.0], rate) {
            if let (Some(t), Some(e)) = (self.ekf_time(t), self.ekf.as_mut()) {
                e.0.set_baro_data(&PxBaro::new(t, h as f32));
            }
        }
        Ok(())
    }

    fn feed_mag(&mut self, mag: &MagSample) -> Result<(), InputError> {
        if let Err(e) = mag.validate() {
            self.counters.mag_rejected += 1;
            return self.reject(InputError::Invalid(e.field));
        }
        match self.aiding_time(mag.t_us, self.last_mag_t) {
            Ok(Some(_)) => {}
            Ok(None) => return Ok(()),
            Err(e) => {
                self.counters.mag_rejected += 1;
                return self.reject(e);
            }
        };
        self.last_mag_t = Some(mag.t_us);
        let rate = self.params.mag_rate_hz;
        if let Some((t, m)) = self.mag_avg.add(mag.t_us, mag.field_ut, rate) {
            let m = f3(m.map(|x| x * GAUSS_PER_UT));
            if let (Some(t), Some(e)) = (self.ekf_time(t), self.ekf.as_mut()) {
                e.0.set_mag_data(&PxMag::new(t, m));
            }
        }
        Ok(())
    }

    fn state(&self) -> NavState {
        self.build_state()
    }

    fn reset(&mut self) {
        let now = self.now();
        self.reinit(now);
    }

    fn gnss_report(&self) -> GnssReport {
        self.gnss
    }

    fn params(&self) -> Vec<(String, ParamValue)> {
        self.params.list()
    }

    fn set_param(&mut self, name: &str, value: ParamValue) -> Result<(), ParamError> {
        self.params.set(name, value)?;
        self.apply_params();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(t_us: u64, w: [f64; 3], f: [f64; 3]) -> ImuSample {
        ImuSample {
            t_us,
            data: ImuData::Rate {
                gyro_rad_s: w,
                accel_mps2: f,
            },
            temp_c: None,
            clip: ClipFlags::default(),
        }
    }

    #[test]
    fn averager_decimates_to_the_rate() {
        let mut a = Averager::default();
        let mut out = Vec::new();
        for k in 0..100u64 {
            if let Some(o) = a.add(k * 10_000, [k as f64, 0.0, 0.0], 20.0) {
                out.push(o);
            }
        }
        // 1 s of a 100 Hz sensor at 20 Hz: the first sample alone, then means of five.
        assert_eq!(out.len(), 20);
        assert_eq!(out[0], (0, [0.0, 0.0, 0.0]));
        assert_eq!(out[1], (30_000, [3.0, 0.0, 0.0]));
        assert!(out
            .windows(2)
            .all(|w| w[1].0 - w[0].0 == 50_000 || w[0].0 == 0));
    }

    #[test]
    fn defaults_are_px4s() {
        // Every default except the documented GNSS delay is what EKF2 itself starts with.
        let e = Ekf::new().unwrap();
        let p = e.params();
        let d = Px4Params::default();
        let close = |a: f64, b: f32| (a - f64::from(b)).abs() <= 1e-6 * a.abs().max(1.0);
        assert!(close(d.gyro_noise, p.gyro_noise()));
        assert!(close(d.accel_noise, p.accel_noise()));
        assert!(close(d.gyro_bias_noise, p.gyro_bias_noise()));
        assert!(close(d.accel_bias_noise, p.accel_bias_noise()));
        assert!(close(d.gnss_pos_noise, p.gps_pos_noise()));
        assert!(close(d.gnss_vel_noise, p.gps_vel_noise()));
        assert!(close(d.gnss_pos_gate, p.gps_pos_gate()));
        assert!(close(d.gnss_vel_gate, p.gps_vel_gate()));
        assert!(close(d.gnss_min_sats, p.required_nsats() as f32));
        assert!(close(d.gnss_max_pdop, p.required_pdop()));
        assert!(close(d.gnss_max_hacc, p.required_eph_m()));
        assert!(close(d.gnss_max_vacc, p.required_epv_m()));
        assert!(close(d.gnss_max_sacc, p.required_sacc_m_s()));
        assert!(close(d.baro_noise, p.baro_noise()));
        assert!(close(d.baro_gate, p.baro_innov_gate()));
        assert!(close(d.mag_noise_ut * GAUSS_PER_UT, p.mag_noise()));
        assert!(close(d.mag_gate, p.mag_innov_gate()));
        assert!(close(d.heading_gate, p.heading_innov_gate()));
        assert!(close(
            d.dead_reckon_timeout_s * 1e6,
            p.no_aid_timeout_us() as f32
        ));
        // The deliberate differences.
        assert_eq!(p.gps_delay_ms(), 110.0);
        assert_eq!(d.gnss_delay_s, 0.0);
        assert_eq!(p.gps_control(), GnssControl::HPOS | GnssControl::VEL);
        assert_eq!(p.hgt_ref(), Some(HeightReference::Baro));
        assert!(d.use_gnss && d.gnss_height_ref);
    }

    #[test]
    fn params_reach_ekf2() {
        let mut f = Px4Ekf::new("px4-a");
        f.feed_imu(&imu(1000, [0.0; 3], [0.0, 0.0, -9.81])).unwrap();
        f.set_param("gnss_pos_gate", ParamValue::F64(7.5)).unwrap();
        f.set_param("mag_noise_ut", ParamValue::F64(2.0)).unwrap();
        let e = &f.ekf.as_ref().unwrap().0;
        assert_eq!(e.params().gps_pos_gate(), 7.5);
        assert!((e.params().mag_noise() - 0.02).abs() < 1e-7);
        assert_eq!(e.params().gps_delay_ms(), 0.0);
        // Room for the largest GNSS delay plus the fitted latency.
        assert_eq!(e.params().delay_max_ms(), 400.0);
        assert_eq!(e.params().hgt_ref(), Some(HeightReference::Gnss));
        assert!(e.params().gps_control().contains(GnssControl::VPOS));
        assert!(matches!(
            f.set_param("gnss_pos_gate", ParamValue::F64(f64::NAN)),
            Err(ParamError::Invalid(..))
        ));
        assert!(matches!(
            f.set_param("use_mag", ParamValue::F64(1.0)),
            Err(ParamError::Invalid(..))
        ));
        assert!(matches!(
            f.set_param("nope", ParamValue::F64(1.0)),
            Err(ParamError::Unknown(..))
        ));
        assert_eq!(f.params().len(), 43);
        assert!((e_abl(&f) - 0.8).abs() < 1e-6, "EKF2_ABL_LIM");
        // PX4's module default, not the library's 0: the field-strength check.
        let e = &f.ekf.as_ref().unwrap().0;
        assert_eq!(e.params().mag_check_mask(), ekf2::MagCheckControl::STRENGTH);
        f.set_param("mag_check", ParamValue::Bool(false)).unwrap();
        let e = &f.ekf.as_ref().unwrap().0;
        assert!(e.params().mag_check_mask().is_empty());
    }

    fn e_abl(f: &Px4Ekf) -> f32 {
        f.ekf.as_ref().unwrap().0.params().accel_bias_limit_m_s2()
    }

    #[test]
    fn unaligned_state_is_invalid_and_finite() {
        let f = Px4Ekf::new("px4-a");
        let s = f.state();
        assert_eq!(s.status, SolutionStatus::Invalid);
        assert_eq!(s.variant.as_str(), "px4");
        assert_eq!(s.estimator_id.as_str(), "px4-a");
        assert!(s.validate().is_ok());
    }

    #[test]
    fn levels_at_rest_and_rejects_bad_imu() {
        const N: u64 = 2000;
        let mut f = Px4Ekf::new("px4-a");
        // At rest with 2° roll: specific force −Rᵀ(0, 0, g) = (0, −g sin φ, −g cos φ), FRD.
        let phi = 2f64.to_radians();
        let g = 9.80665;
        let force = [0.0, -g * phi.sin(), -g * phi.cos()];
        for k in 1..=N {
            f.feed_imu(&imu(k * 5000, [0.0; 3], force)).unwrap();
        }
        let s = f.state();
        assert!(s.flags.has(NavFlags::ATTITUDE_VALID), "{:?}", s.flags);
        assert!((s.roll_deg - 2.0).abs() < 0.2, "roll {}", s.roll_deg);
        assert!(s.pitch_deg.abs() < 0.2);
        assert!(s.validate().is_ok());
        assert!(f.counters().updates > 100);
        let before = s.rejected_inputs;
        assert!(matches!(
            f.feed_imu(&imu(N * 5000 + 5000, [f64::NAN, 0.0, 0.0], force)),
            Err(InputError::Invalid(_))
        ));
        assert!(matches!(
            f.feed_imu(&imu(N * 5000, [0.0; 3], force)),
            Err(InputError::Duplicate(_))
        ));
        assert!(matches!(
            f.feed_imu(&imu(N * 5000 - 5000, [0.0; 3], force)),
            Err(InputError::TimeBackwards { .. })
        ));
        let s = f.state();
        assert_eq!(s.rejected_inputs, before + 3);
        assert!(s.flags.has(NavFlags::BAD_INPUT));
        assert!(
            s.flags.has(NavFlags::ATTITUDE_VALID),
            "bad input must not reset"
        );
        // A long gap re-initialises.
        f.feed_imu(&imu(N * 5000 + 2_000_000, [0.0; 3], force))
            .unwrap();
        let s = f.state();
        assert_eq!(s.resets.reinit, 1);
        assert!(s.flags.has(NavFlags::REINITIALISED));
        assert!(s.validate().is_ok());
    }
}
