//! # `eskf` — the error-state Kalman filter of uavnav
//!
//! A loosely coupled GNSS/INS error-state Kalman filter in the style of PX4 EKF2, with the
//! equations of Solà, *Quaternion kinematics for the error-state Kalman filter*
//! (arXiv:1711.02508, 2017), using its **global** (NED-resolved) angular error (§7).
//! Every step is mapped to its source in `ekf-worker/EQUATIONS.md`.
//!
//! Nominal state: attitude quaternion body FRD → NED, NED velocity, local NED position
//! about an origin (the first accepted GNSS fix; output as WGS-84 latitude, longitude,
//! ellipsoidal height), gyro bias, accelerometer bias, barometer offset, Earth magnetic
//! field (NED), magnetometer body bias, the correlated GNSS position error and, for
//! fixed-wing aircraft when `EskfParams::wind` is set, the horizontal wind (observed by a
//! zero-sideslip pseudo-measurement; the message schema has no airspeed), and the GNSS
//! latency beyond the one in use (`gnss_delay_auto`) and the magnetometer's misalignment
//! against the IMU: 31 error states.
//!
//! Timing (PX4 EKF2 design): IMU samples (rates with trapezoidal + coning/sculling
//! integration, or increments) are accumulated to `filter_dt_s`; the covariance and the
//! measurement fusion run on a **delayed horizon** `fusion_delay_s` behind the newest
//! IMU sample, where buffered measurements are fused at their time of validity; the
//! output at the current time is a nominal state propagated with every IMU sample, to
//! which each correction of the delayed state is carried forward by the error-state
//! transition of the buffered increments (no covariance, a few additions per increment),
//! and which is re-propagated exactly from the delayed state every second and after
//! every reset (instead of PX4's complementary output filter; `EQUATIONS.md` §6).
//!
//! Every aiding source has a normalised innovation test ratio and gate; GNSS has
//! quality checks (fix, satellites, DOP, accuracies, a settling time) and frozen-fix
//! detection; bad samples are rejected and counted; time faults and long gaps
//! re-initialise with [`NavFlags::REINITIALISED`]; the covariance is updated in Joseph
//! form and kept symmetric and bounded.
//!
//! The filter is allocation-free per step (nalgebra static matrices, fixed ring buffers;
//! checked by a counting global allocator in `tests/eskf_alloc.rs`).

mod baro;
mod fuse;
mod gnss;
mod mag;
mod params;
mod ring;
pub mod synth;
mod wind;
mod yaw_gsf;

pub use params::EskfParams;

use common::msg::{
    BaroReference, BaroSample, GnssFix, ImuData, ImuSample, MagSample, Name, NavFlags, NavSigma,
    NavState, ResetCounters, SolutionStatus, TestRatios, Validate,
};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::estimator::{Estimator, GnssReport, InputError, ParamError, ParamValue};
use common::geo::{self, CurvilinearNed as Origin};
use fuse::{Cov, ErrVec, BA, BG, BH, BM, GP, LT, MA, MN, N, POS, TH, VEL, WD};
use ring::Ring;

/// Standard gravity, m/s² (used only for alignment plausibility checks).
const G0: f64 = geo::STANDARD_GRAVITY;

/// Capacity of the delayed-horizon IMU buffer (≥ 0.5 s at the 5 ms minimum period).
const IMU_BUF: usize = 128;
/// Window of the "in the last second" flags, µs.
const RECENT_US: u64 = 1_000_000;
/// Period of the exact re-propagation of the output state from the delayed state, µs
/// (between two, corrections reach the output by linear error propagation, §6 of
/// `EQUATIONS.md`).
const REBUILD_US: u64 = 1_000_000;
/// Distance the position may move before the gravity / Earth-rate geometry of [`Env`] is
/// evaluated again, m (normal gravity changes 3·10⁻⁶ m/s² per metre of height).
const ENV_MOVE_M: f64 = 1.0;

/// Lower and upper variance bounds per error state (PX4 EKF2 style limits), in the
/// order of `fuse`'s indices.
const VAR_BOUNDS: [(f64, f64); N] = {
    let mut b = [(0.0, 0.0); N];
    let mut i = 0;
    while i < N {
        b[i] = if i < VEL {
            (1e-10, 4.0)
        } else if i < POS {
            (1e-8, 1e4)
        } else if i < BG {
            (1e-6, 1e10)
        } else if i < BA {
            (1e-16, 0.04)
        } else if i < BH {
            (1e-12, 4.0)
        } else if i >= WD {
            // Zero (not estimated) stays zero.
            (0.0, 1e4)
        } else {
            (1e-6, 1e4)
        };
        i += 1;
    }
    b
};

/// Exponential map of a rotation vector to a unit quaternion, `q{θ} = [cos ½|θ|,
/// sin(½|θ|) θ/|θ|]` (Solà 2017 eq. 101). Below |θ| = 0.1 rad — every IMU increment —
/// by the Taylor series of cos x and sin x / x in x = ½|θ| to x⁶ (truncation < 10⁻¹⁵,
/// no trigonometric call); above by `from_scaled_axis`.
#[inline]
pub(crate) fn quat_exp(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    let t2 = v.norm_squared();
    if t2 < 0.01 {
        let x2 = 0.25 * t2;
        let c = 1.0 - x2 * (0.5 - x2 * (1.0 / 24.0 - x2 * (1.0 / 720.0)));
        let s = 0.5 * (1.0 - x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0 - x2 * (1.0 / 5040.0))));
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(c, s * v.x, s * v.y, s * v.z))
    } else {
        UnitQuaternion::from_scaled_axis(*v)
    }
}

/// Skew-symmetric (cross-product) matrix `[v]×` (Solà 2017, eq. 6 ff., §1.2.2).
#[inline]
pub(crate) fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Roll, pitch, yaw (rad) of a body→NED rotation matrix, ZYX (3-2-1) convention.
#[inline]
pub(crate) fn euler_from_dcm(r: &Matrix3<f64>) -> (f64, f64, f64) {
    (
        r[(2, 1)].atan2(r[(2, 2)]),
        (-r[(2, 0)]).clamp(-1.0, 1.0).asin(),
        r[(1, 0)].atan2(r[(0, 0)]),
    )
}

/// Wrap an angle to (−π, π].
#[inline]
pub(crate) fn wrap_pi(a: f64) -> f64 {
    let t = core::f64::consts::TAU;
    let mut x = a % t;
    if x > core::f64::consts::PI {
        x -= t;
    } else if x <= -core::f64::consts::PI {
        x += t;
    }
    x
}

/// Nominal state (Solà 2017 §5.2, extended with the barometer and magnetometer states
/// of PX4 EKF2).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Nominal {
    /// Attitude, body FRD → NED.
    q: UnitQuaternion<f64>,
    /// Velocity NED, m/s.
    v: Vector3<f64>,
    /// Position, local NED about the origin, m.
    p: Vector3<f64>,
    /// Gyro bias, body FRD, rad/s.
    bg: Vector3<f64>,
    /// Accelerometer bias, body FRD, m/s².
    ba: Vector3<f64>,
    /// Barometer offset: barometric altitude − ellipsoidal height, m.
    bh: f64,
    /// Earth magnetic field, NED, µT.
    mn: Vector3<f64>,
    /// Magnetometer bias, body FRD, µT.
    bm: Vector3<f64>,
    /// Correlated GNSS position error, NED, m.
    eg: Vector3<f64>,
    /// Wind, north and east, m/s (zero unless estimated).
    wind: nalgebra::Vector2<f64>,
    /// GNSS latency beyond [`Eskf::gnss_delay`]: a fix stamped `t` is valid at
    /// `t − gnss_delay − lat`, s.
    lat: f64,
    /// Magnetometer misalignment about body x, y and z, rad (`fuse::MA`).
    mag_align: Vector3<f64>,
}

impl Default for Nominal {
    fn default() -> Self {
        Self {
            q: UnitQuaternion::identity(),
            v: Vector3::zeros(),
            p: Vector3::zeros(),
            bg: Vector3::zeros(),
            ba: Vector3::zeros(),
            bh: 0.0,
            mn: Vector3::new(20.0, 0.0, 45.0),
            bm: Vector3::zeros(),
            eg: Vector3::zeros(),
            wind: nalgebra::Vector2::zeros(),
            lat: 0.0,
            mag_align: Vector3::zeros(),
        }
    }
}

impl Nominal {
    fn is_finite(&self) -> bool {
        self.q.coords.iter().all(|x| x.is_finite())
            && self.v.iter().all(|x| x.is_finite())
            && self.p.iter().all(|x| x.is_finite())
            && self.bg.iter().all(|x| x.is_finite())
            && self.ba.iter().all(|x| x.is_finite())
            && self.bh.is_finite()
            && self.mn.iter().all(|x| x.is_finite())
            && self.bm.iter().all(|x| x.is_finite())
            && self.eg.iter().all(|x| x.is_finite())
            && self.wind.iter().all(|x| x.is_finite())
    }
}

/// One IMU increment on the filter time line (angle and velocity increments resolved
/// in the body frame at the **start** of the interval).
#[derive(Debug, Clone, Copy)]
struct DelayedImu {
    t_us: u64,
    dt: f64,
    dtheta: Vector3<f64>,
    dvel: Vector3<f64>,
    clip_gyro: bool,
    clip_accel: bool,
    /// Last raw angular rate in the interval, rad/s (lever-arm velocity).
    rate: Vector3<f64>,
    /// `R Δt` of the output state at the interval start (output correction, §6).
    r_dt: Matrix3<f64>,
    /// NED velocity increment `R (Δv − b_a Δt)` of the output state (output correction).
    dvn: Vector3<f64>,
}

impl Default for DelayedImu {
    fn default() -> Self {
        Self {
            t_us: 0,
            dt: 0.0,
            dtheta: Vector3::zeros(),
            dvel: Vector3::zeros(),
            clip_gyro: false,
            clip_accel: false,
            rate: Vector3::zeros(),
            r_dt: Matrix3::zeros(),
            dvn: Vector3::zeros(),
        }
    }
}

/// Accumulator of raw increments into one [`DelayedImu`] (PX4 `ImuDownSampler`).
#[derive(Debug, Clone, Copy)]
struct Accum {
    dt: f64,
    /// Rotation from the current body frame to the body frame at the interval start.
    q: UnitQuaternion<f64>,
    dvel: Vector3<f64>,
    clip_gyro: bool,
    clip_accel: bool,
    t_end: u64,
    rate: Vector3<f64>,
    /// Output attitude (body → NED) at the interval start.
    r0: Matrix3<f64>,
    /// Sum of the output's NED velocity increments over the interval.
    dvn: Vector3<f64>,
}

impl Default for Accum {
    fn default() -> Self {
        Self {
            dt: 0.0,
            q: UnitQuaternion::identity(),
            dvel: Vector3::zeros(),
            clip_gyro: false,
            clip_accel: false,
            t_end: 0,
            rate: Vector3::zeros(),
            r0: Matrix3::identity(),
            dvn: Vector3::zeros(),
        }
    }
}

/// Corrections injected into the delayed state since the output was last corrected:
/// attitude (NED), velocity, position, gyro and accelerometer bias errors.
#[derive(Debug, Clone, Copy, Default)]
struct PendingCorrection {
    any: bool,
    th: Vector3<f64>,
    v: Vector3<f64>,
    p: Vector3<f64>,
    bg: Vector3<f64>,
    ba: Vector3<f64>,
}

/// A buffered GNSS fix.
#[derive(Debug, Clone, Copy, Default)]
struct GnssMeas {
    t_us: u64,
    lat_deg: f64,
    lon_deg: f64,
    h_m: f64,
    vel_ne: Option<[f64; 2]>,
    vel_d: Option<f64>,
    hacc: f64,
    vacc: f64,
    sacc: f64,
    /// The receiver reported `hacc`, `vacc`, `sacc` (else a default refined from the
    /// innovations is used).
    hacc_known: bool,
    vacc_known: bool,
    sacc_known: bool,
    /// The velocity is valid this long before the position (derived from the positions,
    /// `VelocityFromPositions`), s.
    vel_lag_s: f64,
}

/// A buffered barometric altitude.
#[derive(Debug, Clone, Copy, Default)]
struct BaroMeas {
    t_us: u64,
    h_m: f64,
}

/// A buffered magnetometer sample.
#[derive(Debug, Clone, Copy)]
struct MagMeas {
    t_us: u64,
    m: Vector3<f64>,
}

impl Default for MagMeas {
    fn default() -> Self {
        Self {
            t_us: 0,
            m: Vector3::zeros(),
        }
    }
}

/// Environment of the strapdown equations at the current position.
#[derive(Debug, Clone, Copy)]
struct Env {
    /// Gravity, NED, m/s².
    g_n: Vector3<f64>,
    /// Rotation rate of NED w.r.t. inertial space, ω_ie + ω_en, rad/s.
    w_in: Vector3<f64>,
    /// Coriolis rate 2 ω_ie + ω_en, rad/s.
    w_cor: Vector3<f64>,
    /// Local-coordinate metres per metre travelled, north and east.
    ne_scale: (f64, f64),
    /// Position at which the geometry below was evaluated (NaN: evaluate again).
    at_p: Vector3<f64>,
    /// Earth rate ω_ie in NED at `at_p`.
    w_ie: Vector3<f64>,
    /// 1/(R_E + h), 1/(R_N + h), tan φ at `at_p` (transport rate, Groves eq. 5.44).
    inv_re: f64,
    inv_rn: f64,
    tan_lat: f64,
}

impl Default for Env {
    fn default() -> Self {
        Self {
            g_n: Vector3::new(0.0, 0.0, G0),
            w_in: Vector3::zeros(),
            w_cor: Vector3::zeros(),
            ne_scale: (1.0, 1.0),
            at_p: Vector3::repeat(f64::NAN),
            w_ie: Vector3::zeros(),
            inv_re: 0.0,
            inv_rn: 0.0,
            tan_lat: 0.0,
        }
    }
}

/// Where the heading came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum YawSource {
    None,
    Mag,
    Gnss,
}

/// Running sums for the initial alignment.
#[derive(Debug, Clone, Copy)]
struct AlignStats {
    n: u32,
    t0: u64,
    /// The newest sample's time.
    t1: u64,
    sf: Vector3<f64>,
    sf2: Vector3<f64>,
    sw: Vector3<f64>,
    sw2: Vector3<f64>,
    /// Samples and specific-force sum of the window's first half (`align_time_s` / 2):
    /// whether the specific force turned between the halves tells a rotation from a
    /// gyro bias ([`Eskf::try_align`]).
    n_first: u32,
    sf_first: Vector3<f64>,
    /// The first and the newest GNSS velocity received while the window filled
    /// (time of validity µs, north and east m/s, speed accuracy m/s): a receiver
    /// reporting motion tells straight steady driving or flight, which looks like rest to
    /// the IMU, from rest (`AlignStats::gnss_motion`).
    gnss_first: Option<(u64, [f64; 2], f64)>,
    gnss_last: Option<(u64, [f64; 2], f64)>,
}

/// What the receiver said about the motion during the alignment window.
#[derive(Debug, Clone, Copy, PartialEq)]
enum AlignMotion {
    /// No GNSS velocity, or slower than the receiver can tell from rest.
    Unknown,
    /// Moving: the horizontal acceleration (m/s²) and the course rate (rad/s) from the
    /// velocities of the window's first and newest fix (`None`: one fix only).
    Moving(Option<(f64, f64)>),
}

/// Largest course rate at which motion counts as straight for the alignment, rad/s
/// (1 °/s): the gyro bias is taken from the mean rate in motion only if the vehicle
/// does not turn.
const ALIGN_STRAIGHT_TURN: f64 = 0.0175;

impl Default for AlignStats {
    fn default() -> Self {
        Self {
            n: 0,
            t0: 0,
            t1: 0,
            sf: Vector3::zeros(),
            sf2: Vector3::zeros(),
            sw: Vector3::zeros(),
            sw2: Vector3::zeros(),
            n_first: 0,
            sf_first: Vector3::zeros(),
            gnss_first: None,
            gnss_last: None,
        }
    }
}

impl AlignStats {
    /// Whether the mean rate's part about horizontal axes, `w_tilt` (rad/s), is a gyro
    /// bias rather than a rotation: a rotation turns the specific force (gravity, at
    /// rest or in steady motion) by `|w_tilt|` times the time between the window's
    /// halves; a bias leaves it where it was. True when that turn would be well above the
    /// noise of the halves' means (6σ, from the specific-force variance `var_f`) and the
    /// measured turn is less than a third of it (Groves 2013 §5.6.2: levelling needs the
    /// specific force to be gravity; the gyro bias is the mean rate only at rest).
    fn rate_is_bias(&self, w_tilt: &Vector3<f64>, var_f: f64) -> bool {
        let n2 = self.n.saturating_sub(self.n_first);
        if self.n_first < 2 || n2 < 2 {
            return false;
        }
        let f1 = self.sf_first / f64::from(self.n_first);
        let f2 = (self.sf - self.sf_first) / f64::from(n2);
        let g = 0.5 * (f1.norm() + f2.norm());
        if g < 1.0 {
            return false;
        }
        let turned = f1.angle(&f2);
        let span_s = self.t1.saturating_sub(self.t0) as f64 * 1e-6;
        let expected = w_tilt.norm() * 0.5 * span_s;
        let sd =
            (var_f.max(0.0) * (1.0 / f64::from(self.n_first) + 1.0 / f64::from(n2))).sqrt() / g;
        expected > 6.0 * sd && turned < expected / 3.0
    }

    /// A GNSS velocity received during the window (time of validity).
    fn add_gnss(&mut self, t_us: u64, vel_ne: [f64; 2], sacc: f64) {
        if self.n == 0 {
            return;
        }
        self.gnss_first.get_or_insert((t_us, vel_ne, sacc));
        self.gnss_last = Some((t_us, vel_ne, sacc));
    }

    /// The motion the receiver reported during the window. Moving: the newest speed
    /// above `2 + 3 σ_s` m/s (as the static assumption ends after alignment).
    fn gnss_motion(&self) -> AlignMotion {
        let Some((t1, v1, s1)) = self.gnss_last else {
            return AlignMotion::Unknown;
        };
        let moving = |v: [f64; 2], s: f64| v[0].hypot(v[1]) > 2.0 + 3.0 * s;
        if !moving(v1, s1) {
            return AlignMotion::Unknown;
        }
        let Some((t0, v0, s0)) = self.gnss_first else {
            return AlignMotion::Moving(None);
        };
        let dt = t1.saturating_sub(t0) as f64 * 1e-6;
        if dt < 0.25 || !moving(v0, s0) {
            return AlignMotion::Moving(None);
        }
        // The velocity difference's noise (two fixes) is in the acceleration.
        let accel = ((v1[0] - v0[0]).hypot(v1[1] - v0[1]) + 2.0 * s0.hypot(s1)) / dt;
        let turn = (wrap_pi(v1[1].atan2(v1[0]) - v0[1].atan2(v0[0])) / dt).abs();
        AlignMotion::Moving(Some((accel, turn)))
    }
}

/// Time constant of the kinematic acceleration in the GNSS latency rows, s: a
/// first-order low-pass lags by `τ`, the mean over the last `2τ` (a typical latency)
/// by as much.
const LATENCY_ACCEL_TAU_S: f64 = 0.1;
/// The latency state's σ times this is also in the GNSS velocity noise (`a k σ_δL`,
/// EQUATIONS.md §16).
const LATENCY_NOISE_FACTOR: f64 = 2.0;
/// Random walk of the GNSS latency state, s/√s (a receiver's latency is constant; the
/// walk lets an estimate made on too little motion move again).
const LATENCY_RW: f64 = 0.001;

/// Largest heading variance at which the specific force feeds the GNSS latency fit,
/// rad² (3° 1σ).
const LATENCY_YAW_VAR: f64 =
    (3.0 * core::f64::consts::PI / 180.0) * (3.0 * core::f64::consts::PI / 180.0);

/// The IMU's own noise, measured (EQUATIONS.md §10): half the low-passed squared
/// difference of successive samples, per axis, times the sample interval — the density
/// of white noise per sample. A point-sampled telemetry stream (10 Hz rows of a
/// vibrating airframe) aliases the vibration into its samples; an averaging logger
/// reduces it by the average's length and lengthens the interval by as much, so both give
/// the same density. The process noise uses the larger of it and the configured density.
#[derive(Debug, Clone, Copy, Default)]
struct ImuNoise {
    prev: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Rate and specific-force noise density², (rad/s)²·s and (m/s²)²·s.
    w2: f64,
    f2: f64,
    n: u32,
}

impl ImuNoise {
    /// Time constant of the estimate, s.
    const TAU_S: f64 = 2.0;
    /// Shortest sample interval whose measured noise is used, s: faster IMUs resolve
    /// the vibration, which then integrates out (a periodic signal, not a random walk:
    /// on the circuit's 100 Hz data the differences read 0.47 m/s²/√Hz and using it
    /// made the roll 0.6 → 2.0° RMS); slower ones alias it into their samples.
    const MIN_DT_S: f64 = 0.015;

    /// The measured density is an upper bound of what matters for the integration: a
    /// resolved vibration or a manoeuvre between samples reads as noise too. Within
    /// `ratio` of the configured density the configured one holds; beyond, the samples
    /// carry what it cannot describe and the measured one is used. Returns the density²
    /// to use. Accelerometer ([`Self::ACCEL_RATIO`] = 10): averaged 10–50 Hz data of the
    /// circuit read 2–4 × (using it made the roll 0.6 → 1.25°), point-sampled vibration
    /// 63 × at 10 Hz. Gyro ([`Self::GYRO_RATIO`] = 100, its configured density being a
    /// data-sheet figure): manoeuvres between 10 Hz samples read 11 × (fixed-wing) to
    /// 60 × (the 2015 octocopter; using it made the roll 1.35 → 1.9°), the fmu-v5 sample's
    /// point-sampled 10 Hz rates 370 × (roll 12.5 → 2.9° using it).
    fn pick(configured: f64, measured2: f64, ratio: f64) -> f64 {
        let c2 = configured * configured;
        if measured2 > ratio * ratio * c2 {
            measured2
        } else {
            c2
        }
    }
    /// See [`Self::pick`].
    const ACCEL_RATIO: f64 = 10.0;
    /// See [`Self::pick`].
    const GYRO_RATIO: f64 = 100.0;

    /// The measured densities² to use at this nominal sample interval (0: none).
    fn densities(&self, nominal_dt: f64) -> (f64, f64) {
        if nominal_dt >= Self::MIN_DT_S && self.n >= 20 {
            (self.w2, self.f2)
        } else {
            (0.0, 0.0)
        }
    }

    fn update(&mut self, w: &Vector3<f64>, f: &Vector3<f64>, dt: f64) {
        if let Some((pw, pf)) = self.prev {
            if dt > 0.0 && dt < 1.0 {
                let dw = 0.5 * (w - pw).norm_squared() / 3.0 * dt;
                let df = 0.5 * (f - pf).norm_squared() / 3.0 * dt;
                if dw.is_finite() && df.is_finite() {
                    let a = if self.n < 20 {
                        1.0 / f64::from(self.n + 1)
                    } else {
                        (dt / Self::TAU_S).min(1.0)
                    };
                    self.w2 += (dw - self.w2) * a;
                    self.f2 += (df - self.f2) * a;
                    self.n = self.n.saturating_add(1);
                }
            }
        }
        self.prev = Some((*w, *f));
    }
}

/// Largest specific-force variance (per axis at alignment, summed in the stationary
/// detector) still taken for rest, (m/s²)²: an idling piston engine shakes the IMU by
/// 1–2.5 m/s² RMS while the vehicle stands still; manoeuvres show in the rate variance
/// and in the mean specific force instead.
const VIBRATION_VAR: f64 =
    crate::estimator::rest::VIBRATION_RMS_MPS2 * crate::estimator::rest::VIBRATION_RMS_MPS2;

/// The σ reported for a heading nothing has observed: that of an angle uniform on the
/// circle, π/√3 rad (104°).
const UNKNOWN_HEADING_SD_RAD: f64 = 1.813_799_364_234_217_8;

/// The stationary detector must hold this long before a rest is declared, µs.
const REST_HOLD_US: u64 = 1_000_000;
/// The fix confirming a rest is at most this old, µs.
const REST_FIX_AGE_US: u64 = 2_000_000;

/// Low-passed IMU statistics for the stationary detector.
#[derive(Debug, Clone, Copy)]
struct StillDetector {
    f: Vector3<f64>,
    w: Vector3<f64>,
    f_var: f64,
    w_var: f64,
    init: bool,
}

impl Default for StillDetector {
    fn default() -> Self {
        Self {
            f: Vector3::zeros(),
            w: Vector3::zeros(),
            f_var: 1.0,
            w_var: 1.0,
            init: false,
        }
    }
}

impl StillDetector {
    fn update(&mut self, w: &Vector3<f64>, f: &Vector3<f64>, dt: f64) {
        if !self.init {
            self.f = *f;
            self.w = *w;
            self.init = true;
        }
        let a = (dt / 0.5).clamp(0.0, 1.0);
        self.f += (f - self.f) * a;
        self.w += (w - self.w) * a;
        self.f_var += ((f - self.f).norm_squared() - self.f_var) * a;
        self.w_var += ((w - self.w).norm_squared() - self.w_var) * a;
    }
    fn still(&self) -> bool {
        // The specific-force variance allows an idling engine's vibration (2.5 m/s²
        // RMS): at rest the rate is steady and the mean specific force is gravity.
        self.init
            && (self.f.norm() - G0).abs() < 0.4
            && self.f_var < VIBRATION_VAR
            && self.w.norm() < 0.05
            && self.w_var < 0.02 * 0.02
    }
}

/// Event counters of the filter (diagnostics beyond [`NavState`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EskfCounters {
    /// IMU samples rejected (invalid value, duplicate, time backwards).
    pub imu_rejected: u32,
    /// IMU intervals longer than 2.5 nominal periods (missing samples) bridged.
    pub imu_gaps: u32,
    /// IMU samples with a clipping flag.
    pub imu_clipped: u32,
    /// Filter (delayed horizon) prediction steps.
    pub filter_steps: u64,
    /// GNSS fixes rejected as invalid input.
    pub gnss_invalid: u32,
    /// GNSS fixes not used because of the quality checks.
    pub gnss_quality: u32,
    /// GNSS fixes rejected as frozen (repeated).
    pub gnss_frozen: u32,
    /// GNSS position innovations rejected by the gate.
    pub gnss_pos_gate: u32,
    /// GNSS velocity innovations rejected by the gate.
    pub gnss_vel_gate: u32,
    /// GNSS fixes fused later than their time of validity (older than the horizon).
    pub gnss_late: u32,
    /// Changes of the GNSS latency in use by the on-line fit (`gnss_delay_auto`).
    pub gnss_delay_changes: u32,
    /// Heading turned to the model's declination at the first fix.
    pub declination_resets: u32,
    /// Field strength off the model's by more than `mag_strength_frac` at the first fix.
    pub mag_strength_fails: u32,
    /// Barometer samples rejected (invalid or by the gate).
    pub baro_rejected: u32,
    /// Magnetometer samples rejected (invalid, disturbed, or by the gate).
    pub mag_rejected: u32,
    /// Magnetometer samples fused as heading only.
    pub mag_heading_only: u32,
    /// Magnetometer samples fused on all three axes.
    pub mag_3d: u32,
    /// Magnetometer samples set aside after a field-strength deviation beyond
    /// `mag_wait_dev_ut` until the GNSS gave the heading.
    pub mag_awaiting_heading: u32,
    /// Magnetometer bias and Earth field re-initialised from the model once the GNSS gave
    /// the heading (`mag_wait_dev_ut`).
    pub mag_bias_resets: u32,
    /// Buffered measurements dropped because a buffer overflowed.
    pub buffer_overflow: u32,
    /// Zero-sideslip pseudo-measurements fused (wind estimation).
    pub sideslip_fused: u32,
    /// Zero-sideslip pseudo-measurements rejected by the gate.
    pub sideslip_rejected: u32,
}

/// The error-state Kalman filter. Construct with [`new`] or [`Eskf::with_params`].
#[derive(Debug, Clone)]
pub struct Eskf {
    id: Name,
    params: EskfParams,
    // --- input time line
    last_imu_t: Option<u64>,
    prev_rate: Option<(Vector3<f64>, Vector3<f64>)>,
    nominal_dt: f64,
    backwards_run: u32,
    // --- alignment
    aligned: bool,
    align: AlignStats,
    static_aligned: bool,
    /// While `static_aligned`, a fix reported the vehicle at rest: the levelling was at
    /// rest indeed, and motion that follows does not make it doubtful.
    rest_confirmed: bool,
    yaw_source: YawSource,
    need_gnss_reset: bool,
    last_mag: Option<MagMeas>,
    last_baro_h: Option<f64>,
    // --- filter on the delayed horizon
    x: Nominal,
    p: Cov,
    t_filter_us: u64,
    env: Env,
    filter_rate: Vector3<f64>,
    /// Kinematic acceleration (NED, m/s²) on the delayed horizon, low-passed
    /// (`LATENCY_ACCEL_TAU_S`).
    filter_accel_n: Vector3<f64>,
    origin: Origin,
    origin_set: bool,
    acc: Accum,
    imu_buf: Ring<DelayedImu, IMU_BUF>,
    gnss_buf: Ring<GnssMeas, 16>,
    baro_buf: Ring<BaroMeas, 96>,
    mag_buf: Ring<MagMeas, 96>,
    dirty: bool,
    pending: PendingCorrection,
    last_rebuild_us: u64,
    gm_decay: (f64, f64),
    // --- output predictor at the current time
    out: Nominal,
    out_t_us: u64,
    out_rate: Vector3<f64>,
    /// The low-passed body rate of the unmodelled attitude σ (§17).
    unmodelled_att: crate::estimator::UnmodelledAttitude,
    out_accel: Vector3<f64>,
    // --- aiding bookkeeping
    gnss_good_since: Option<u64>,
    last_gnss_t: Option<u64>,
    /// Time stamp (as received) of the last fix.
    last_gnss_stamp: Option<u64>,
    /// Interval between GNSS fixes, low-passed, µs (0: not yet two fixes).
    gnss_interval_us: u64,
    /// On-line GNSS latency fit and the latency it set (`gnss_delay_auto`), s.
    latency: crate::latency::LatencyFit,
    gnss_delay_fit_s: Option<f64>,
    /// The declination was given (`mag_declination_deg`), not taken from the model.
    decl_user: bool,
    /// The model's declination at the first fix (`mag_declination_auto`).
    decl_model: Option<common::wmm::Declination>,
    /// UTC of the last fix that carried one.
    last_utc: Option<common::msg::UtcTime>,
    /// Deviation of the measured field strength from the model's, fraction.
    mag_strength_dev: Option<f64>,
    gnss_prev: Option<GnssMeas>,
    frozen_run: u32,
    pos_reject_since: Option<u64>,
    vel_reject_since: Option<u64>,
    hgt_reject_since: Option<u64>,
    baro_reject_since: Option<u64>,
    mag3d_fail_run: u32,
    /// The field strength was off the model's by more than `mag_wait_dev_ut` and the
    /// magnetometer waits for a GNSS heading, with the model's Earth field (NED, µT) to
    /// restart from.
    mag_wait: Option<Vector3<f64>>,
    first_good_gnss_t: Option<u64>,
    gnss_report: GnssReport,
    /// Velocity from the positions for receivers that report none.
    vel_from_pos: crate::estimator::VelocityFromPositions,
    /// Lag of the fix being accepted's derived velocity, s (0: the receiver's own).
    gnss_vel_lag_s: f64,
    acc_adapt: gnss::AccAdapt,
    gsf: yaw_gsf::YawGsf,
    gsf_resets: u32,
    moving_since: Option<u64>,
    ever_gnss_aided: bool,
    last_zupt_us: u64,
    last_sideslip_us: u64,
    last_zero_yaw_us: u64,
    still: StillDetector,
    /// Since when (IMU time, µs) the stationary detector has held.
    still_since_us: Option<u64>,
    imu_noise: ImuNoise,
    // --- event times (sensor clock, µs) for the "last second" flags
    t_gnss_pos_fused: Option<u64>,
    t_gnss_vel_fused: Option<u64>,
    t_mag_fused: Option<u64>,
    t_baro_fused: Option<u64>,
    t_clip: Option<u64>,
    t_bad_input: Option<u64>,
    t_reinit: Option<u64>,
    t_gnss_rejected: Option<u64>,
    ratios: [Option<(f32, u64)>; 5],
    // --- counters
    resets: ResetCounters,
    rejected_inputs: u32,
    counters: EskfCounters,
}

/// Index of a source in `Eskf::ratios`.
#[derive(Clone, Copy)]
enum Ratio {
    GnssPos = 0,
    GnssVel = 1,
    Height = 2,
    Heading = 3,
    Mag = 4,
}

/// A new `eskf` estimator with default parameters (the thesis unit's sensors).
pub fn new(id: &str) -> Eskf {
    Eskf::with_params(id, EskfParams::default())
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

impl Eskf {
    /// A new `eskf` estimator with the given parameters.
    pub fn with_params(id: &str, params: EskfParams) -> Self {
        Self {
            id: make_name(id),
            params,
            last_imu_t: None,
            prev_rate: None,
            nominal_dt: 0.0,
            backwards_run: 0,
            aligned: false,
            align: AlignStats::default(),
            static_aligned: false,
            rest_confirmed: false,
            yaw_source: YawSource::None,
            need_gnss_reset: true,
            last_mag: None,
            last_baro_h: None,
            x: Nominal::default(),
            p: Cov::identity(),
            t_filter_us: 0,
            env: Env::default(),
            filter_rate: Vector3::zeros(),
            filter_accel_n: Vector3::zeros(),
            origin: Origin::new(0.0, 0.0, 0.0),
            origin_set: false,
            acc: Accum::default(),
            imu_buf: Ring::default(),
            gnss_buf: Ring::default(),
            baro_buf: Ring::default(),
            mag_buf: Ring::default(),
            dirty: false,
            pending: PendingCorrection::default(),
            last_rebuild_us: 0,
            gm_decay: (f64::NAN, 1.0),
            out: Nominal::default(),
            out_t_us: 0,
            out_rate: Vector3::zeros(),
            unmodelled_att: Default::default(),
            out_accel: Vector3::zeros(),
            gnss_good_since: None,
            last_gnss_t: None,
            last_gnss_stamp: None,
            gnss_interval_us: 0,
            latency: crate::latency::LatencyFit::online(),
            gnss_delay_fit_s: None,
            decl_user: params.mag_declination_deg != 0.0,
            decl_model: None,
            last_utc: None,
            mag_strength_dev: None,
            gnss_prev: None,
            frozen_run: 0,
            pos_reject_since: None,
            vel_reject_since: None,
            hgt_reject_since: None,
            baro_reject_since: None,
            mag3d_fail_run: 0,
            mag_wait: None,
            first_good_gnss_t: None,
            gnss_report: GnssReport::default(),
            vel_from_pos: Default::default(),
            gnss_vel_lag_s: 0.0,
            acc_adapt: gnss::AccAdapt::default(),
            gsf: yaw_gsf::YawGsf::default(),
            gsf_resets: 0,
            moving_since: None,
            ever_gnss_aided: false,
            last_zupt_us: 0,
            still_since_us: None,
            last_sideslip_us: 0,
            last_zero_yaw_us: 0,
            still: StillDetector::default(),
            imu_noise: ImuNoise::default(),
            t_gnss_pos_fused: None,
            t_gnss_vel_fused: None,
            t_mag_fused: None,
            t_baro_fused: None,
            t_clip: None,
            t_bad_input: None,
            t_reinit: None,
            t_gnss_rejected: None,
            ratios: [None; 5],
            resets: ResetCounters::default(),
            rejected_inputs: 0,
            counters: EskfCounters::default(),
        }
    }

    /// Current parameters.
    pub fn parameters(&self) -> &EskfParams {
        &self.params
    }

    /// Event counters.
    pub fn counters(&self) -> &EskfCounters {
        &self.counters
    }

    /// Time of the delayed fusion horizon, µs.
    pub fn filter_time_us(&self) -> u64 {
        self.t_filter_us
    }

    /// True once the initial alignment (levelling) is complete.
    pub fn is_aligned(&self) -> bool {
        self.aligned
    }

    /// Standard deviations of all 31 error states, in the order attitude (NED, rad),
    /// velocity NED, position NED, gyro bias, accelerometer bias, barometer offset,
    /// Earth field, magnetometer bias, correlated GNSS position error, wind (N, E; zero
    /// unless estimated), GNSS latency (s; zero unless `gnss_delay_auto`), magnetometer
    /// misalignment (body x, y, z, rad).
    pub fn error_sigmas(&self) -> [f64; N] {
        core::array::from_fn(|i| self.p[(i, i)].max(0.0).sqrt())
    }

    /// The declination in use, rad: the given one, or the model's (`mag_declination_auto`).
    pub fn declination_rad(&self) -> f64 {
        self.model_declination()
            .map_or(self.params.mag_declination_deg, |d| d.deg)
            .to_radians()
    }

    /// Deviation of the measured field strength from the World Magnetic Model's at the
    /// first fix, fraction (`mag_strength_frac` is the limit); `None` before.
    pub fn mag_strength_deviation(&self) -> Option<f64> {
        self.mag_strength_dev
    }

    /// The model's declination, if it is the one in use.
    pub fn model_declination(&self) -> Option<common::wmm::Declination> {
        self.decl_model
            .filter(|_| self.params.mag_declination_auto && !self.decl_user)
    }

    /// The GNSS latency in use, s: the on-line fit once it has set one
    /// (`gnss_delay_auto`), else `gnss_delay_s`.
    pub fn gnss_delay(&self) -> f64 {
        match (self.params.gnss_delay_auto, self.gnss_delay_fit_s) {
            (true, Some(l)) => l,
            _ => self.params.gnss_delay_s,
        }
    }

    /// The GNSS latency estimated, s: the one in use and the latency state's part
    /// beyond it.
    pub fn latency_s(&self) -> f64 {
        self.gnss_delay() + self.x.lat
    }

    /// 1σ of the GNSS latency estimated, s (the latency state's): `gnss_delay_sd_s`
    /// at the start, less as the fixes and the fit tell it; 0 when `gnss_delay_auto`
    /// is off (the latency is the user's, vouched for).
    pub fn latency_sd_s(&self) -> f64 {
        self.p[(LT, LT)].max(0.0).sqrt()
    }

    fn now(&self) -> u64 {
        self.last_imu_t.unwrap_or(0)
    }

    fn mark_bad_input(&mut self) {
        self.rejected_inputs = self.rejected_inputs.saturating_add(1);
        self.t_bad_input = Some(self.now());
    }

    fn set_ratio(&mut self, which: Ratio, r: f64, t_us: u64) {
        self.ratios[which as usize] = Some((r as f32, t_us));
    }

    // -----------------------------------------------------------------------------------
    // (Re-)initialisation
    // -----------------------------------------------------------------------------------

    /// Re-initialise after a fault: keep origin, biases and magnetic field, realign.
    fn reinit(&mut self) {
        self.aligned = false;
        self.align = AlignStats::default();
        self.static_aligned = false;
        self.rest_confirmed = false;
        self.yaw_source = YawSource::None;
        self.need_gnss_reset = true;
        self.acc = Accum::default();
        self.imu_buf.clear();
        self.gnss_buf.clear();
        self.baro_buf.clear();
        self.mag_buf.clear();
        self.prev_rate = None;
        self.pos_reject_since = None;
        self.vel_reject_since = None;
        self.hgt_reject_since = None;
        self.baro_reject_since = None;
        self.moving_since = None;
        self.gsf.clear();
        self.gnss_prev = None;
        self.frozen_run = 0;
        self.mag3d_fail_run = 0;
        self.still = StillDetector::default();
        self.still_since_us = None;
        if !self.x.is_finite() {
            let keep = Nominal::default();
            self.x = keep;
        }
        // Biases far outside their plausible range are not kept.
        if self.x.bg.norm() > 0.2 || self.x.ba.norm() > 3.0 {
            self.x.bg = Vector3::zeros();
            self.x.ba = Vector3::zeros();
        }
        self.out = self.x;
        self.out_t_us = self.now();
        self.resets.reinit = self.resets.reinit.wrapping_add(1);
        self.t_reinit = Some(self.now());
    }

    fn initial_covariance(&mut self, tilt_sd: f64, yaw_sd: f64, vel_sd: f64, bg_sd: f64) {
        let mut d = ErrVec::zeros();
        let set = |d: &mut ErrVec, s: usize, n: usize, sd: f64| {
            for i in s..s + n {
                d[i] = sd * sd;
            }
        };
        set(&mut d, TH, 2, tilt_sd);
        d[TH + 2] = yaw_sd * yaw_sd;
        set(&mut d, VEL, 3, vel_sd);
        set(&mut d, POS, 3, 10.0);
        set(&mut d, BG, 3, bg_sd);
        set(&mut d, BA, 3, self.params.accel_bias_init_sd);
        d[BH] = if self.origin_set {
            5.0 * 5.0
        } else {
            0.1 * 0.1
        };
        set(&mut d, MN, 3, 3.0);
        set(&mut d, BM, 3, 3.0);
        set(&mut d, GP, 2, self.params.gnss_gm_h_sd.max(0.01));
        d[GP + 2] = self.params.gnss_gm_v_sd.max(0.01).powi(2);
        // Wind: unknown within ±10 m/s (3σ) when estimated, kept from a previous
        // alignment.
        let wind_sd = if self.params.wind { 3.3 } else { 0.0 };
        set(&mut d, WD, 2, wind_sd);
        if !self.params.wind {
            self.x.wind = nalgebra::Vector2::zeros();
        }
        // The latency: the receiver's unknown stamping delay about `gnss_delay_s` when
        // it is fitted on line, the user's (exact) otherwise.
        if self.params.gnss_delay_auto {
            d[LT] = self.params.gnss_delay_sd_s.powi(2);
        }
        set(&mut d, MA, 3, self.params.mag_align_sd_deg.to_radians());
        self.x.lat = 0.0;
        self.x.eg = Vector3::zeros();
        self.x.mag_align = Vector3::zeros();
        self.p = Cov::from_diagonal(&d);
    }

    /// Initial alignment from averaged IMU data: levelling from the mean specific force
    /// (Groves 2013 §5.6.2, eq. 5.101), gyro bias from the mean rate when stationary,
    /// heading from the magnetometer when available (tilt-compensated, §6.1.1).
    fn try_align(&mut self, t_us: u64) {
        let a = self.align;
        if a.n < 5 || (t_us.saturating_sub(a.t0)) as f64 * 1e-6 < self.params.align_time_s {
            return;
        }
        let n = a.n as f64;
        let mf = a.sf / n;
        let mw = a.sw / n;
        let vf = (a.sf2 / n - mf.component_mul(&mf)).max();
        let vw = (a.sw2 / n - mw.component_mul(&mw)).max();
        let fnorm = mf.norm();
        if (fnorm - G0).abs() > 2.0 {
            // Accelerating hard: no levelling possible, try again.
            self.align = AlignStats::default();
            return;
        }
        // At rest the mean rate is the raw gyro bias: anything up to 2.5 × its prior σ
        // per axis (7.5 °/s by default: consumer MEMS reach 5 °/s), steady to 0.03 rad/s;
        // the specific force is gravity to the raw accelerometer's bias and scale error
        // (4 × the bias prior σ: 1.2 m/s² by default, consumer parts are 0.5 m/s² per
        // axis and 3 % off in scale). A larger rate about a horizontal axis is still a
        // bias if the specific force did not turn with it (`rate_is_bias`): a raw part's
        // 5 °/s with a few more from temperature or a knock must not leave the filter
        // levelling on the move with the bias unknown while the vehicle stands still.
        let lim = 2.5 * self.params.gyro_bias_init_sd;
        let up = mf / fnorm.max(1e-9);
        let w_vert = mw.dot(&up);
        let w_tilt = mw - up * w_vert;
        let imu_still = (fnorm - G0).abs() < 4.0 * self.params.accel_bias_init_sd
            && vf < VIBRATION_VAR
            && vw < 0.03 * 0.03
            && w_vert.abs() < lim
            && (mw.amax() < lim || a.rate_is_bias(&w_tilt, vf));
        // Straight motion is rest to the IMU's rates: the gyro bias is the mean rate
        // while the receiver shows no turn. Not rest for the velocity (the receiver's,
        // no zero-velocity update) nor for the levelling: the mean specific force holds
        // the acceleration (a car joining a highway at 1.5 m/s² tilts it by 9°), which
        // goes into the tilt's σ.
        let motion = a.gnss_motion();
        let stationary = imu_still
            && match motion {
                AlignMotion::Unknown => true,
                AlignMotion::Moving(k) => k.is_some_and(|(_, turn)| turn < ALIGN_STRAIGHT_TURN),
            };
        let at_rest = stationary && motion == AlignMotion::Unknown;
        let roll = (-mf.y).atan2(-mf.z);
        let pitch = mf.x.atan2((mf.y * mf.y + mf.z * mf.z).sqrt());
        let mut yaw = 0.0;
        let mut yaw_ok = false;
        let mut mag_used = None;
        if self.params.use_mag {
            if let Some(m) = self.last_mag {
                let mc = m.m - self.x.bm;
                if t_us.saturating_sub(m.t_us) < 1_000_000 && (5.0..300.0).contains(&mc.norm()) {
                    yaw = mag::mag_heading(roll, pitch, &mc) + self.declination_rad();
                    yaw_ok = true;
                    mag_used = Some(mc);
                }
            }
        }
        self.x.q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        self.x.v = Vector3::zeros();
        if !self.origin_set {
            self.x.p = Vector3::zeros();
            if let Some(h) = self.last_baro_h {
                self.origin = Origin::new(0.0, 0.0, h);
            }
            self.x.bh = 0.0;
        }
        if stationary {
            let r = self.x.q.to_rotation_matrix().into_inner();
            let w_ie = if self.origin_set && self.params.earth_rate {
                r.transpose() * Vector3::from(geo::earth_rate_ned(self.origin.lat_at(self.x.p.x)))
            } else {
                Vector3::zeros()
            };
            self.x.bg = mw - w_ie;
        }
        if let Some(mc) = mag_used {
            self.x.mn = self.x.q * mc;
        }
        // Tilt σ: the levelling's 1.5° at rest; in motion the horizontal acceleration
        // the receiver saw (or, not known, the most the specific force's magnitude
        // allows, |f|² = g² + a²) tilts the mean specific force by atan(a / g).
        let accel_tilt = |acc: f64| (acc / G0).atan();
        let tilt_sd = match motion {
            AlignMotion::Unknown if stationary => 1.5_f64.to_radians(),
            AlignMotion::Unknown => 5.0_f64.to_radians(),
            AlignMotion::Moving(k) => {
                let a_max = k.map_or_else(
                    || (fnorm * fnorm - G0 * G0).max(0.0).sqrt(),
                    |(accel, _)| accel,
                );
                let floor = if imu_still { 1.5_f64 } else { 5.0 };
                floor.to_radians().hypot(accel_tilt(a_max))
            }
        };
        let yaw_sd = if yaw_ok { 8.0_f64.to_radians() } else { 1.0 };
        let vel_sd = if at_rest { 0.3 } else { 10.0 };
        // At rest the mean rate is the bias (less the Earth rate) to the rate noise over
        // the averaging time; in motion the bias is unknown within the raw sensor's
        // range (`gyro_bias_init_sd`).
        let bg_sd = if stationary {
            (vw.max(0.0) / n).sqrt().max(0.03_f64.to_radians())
        } else {
            self.params.gyro_bias_init_sd
        };
        self.initial_covariance(tilt_sd, yaw_sd, vel_sd, bg_sd);
        if !yaw_ok {
            // No heading: the yaw estimator bank starts from this tilt.
            self.gsf.init_ahrs(&self.x.q);
        }
        self.static_aligned = at_rest;
        self.yaw_source = if yaw_ok {
            YawSource::Mag
        } else {
            YawSource::None
        };
        self.aligned = true;
        self.need_gnss_reset = true;
        self.t_filter_us = t_us;
        self.acc = Accum::default();
        self.out = self.x;
        self.out_t_us = t_us;
        self.update_env();
    }

    // -----------------------------------------------------------------------------------
    // Prediction
    // -----------------------------------------------------------------------------------

    /// Gravity, Earth rate, transport rate and the curvilinear scale at the current
    /// position and velocity. The position-dependent geometry (trigonometry of the
    /// latitude, radii, normal gravity) is evaluated again only after the position moved
    /// [`ENV_MOVE_M`] or the origin changed; the velocity-dependent transport rate every
    /// call.
    fn update_env(&mut self) {
        let e = &mut self.env;
        // NaN (never evaluated) compares false: evaluate.
        let near = (self.x.p - e.at_p).norm_squared() < ENV_MOVE_M * ENV_MOVE_M;
        if !near {
            let (lat, h) = if self.origin_set {
                (
                    self.origin.lat_at(self.x.p.x),
                    self.origin.h0_m() - self.x.p.z,
                )
            } else {
                (0.0, self.origin.h0_m() - self.x.p.z)
            };
            let g = if self.origin_set {
                geo::normal_gravity(lat, h)
            } else {
                // Latitude unknown: mid-latitude normal gravity at this height.
                geo::normal_gravity(45f64.to_radians(), h)
            };
            e.g_n = Vector3::new(0.0, 0.0, g);
            e.ne_scale = if self.origin_set {
                self.origin.ne_scale(self.x.p.into())
            } else {
                (1.0, 1.0)
            };
            e.w_ie = Vector3::from(geo::earth_rate_ned(lat));
            e.inv_re = 1.0 / (geo::prime_vertical_radius(lat) + h);
            e.inv_rn = 1.0 / (geo::meridian_radius(lat) + h);
            e.tan_lat = lat.tan();
            e.at_p = self.x.p;
        }
        if self.params.earth_rate && self.origin_set {
            // Transport rate, Groves 2013 eq. 5.44 (`common::geo::transport_rate_ned`
            // with the radii of `at_p`).
            let v = &self.x.v;
            let w_en = Vector3::new(v.y * e.inv_re, -v.x * e.inv_rn, -v.y * e.tan_lat * e.inv_re);
            e.w_in = e.w_ie + w_en;
            e.w_cor = 2.0 * e.w_ie + w_en;
        } else {
            e.w_in = Vector3::zeros();
            e.w_cor = Vector3::zeros();
        }
    }

    /// Nominal strapdown step over one increment (Solà 2017 §5.4.1, eq. 260, in the
    /// local-navigation-frame form of Groves 2013 §5.4 with Earth rate, transport rate
    /// and Coriolis): `q ← q ⊗ q{Δθ − b_g Δt − Rᵀ ω_in Δt}`,
    /// `v ← v + R (Δv − b_a Δt) + (g − (2ω_ie + ω_en) × v) Δt`,
    /// `p ← p + S ½ (v + v') Δt` with `S` the curvilinear scale of the local N/E
    /// coordinates (Groves 2013, eq. 5.56). `Δv` is resolved in the body frame at the start of the
    /// interval, so it is rotated with the start attitude.
    #[inline]
    fn strapdown(
        st: &mut Nominal,
        env: &Env,
        bg: &Vector3<f64>,
        ba: &Vector3<f64>,
        dt: f64,
        dtheta: &Vector3<f64>,
        dvel: &Vector3<f64>,
    ) -> Vector3<f64> {
        let dv_n = st.q * (dvel - ba * dt);
        let dth = if env.w_in == Vector3::zeros() {
            dtheta - bg * dt
        } else {
            dtheta - (bg + st.q.inverse_transform_vector(&env.w_in)) * dt
        };
        st.q *= quat_exp(&dth);
        let v_new = st.v + dv_n + (env.g_n - env.w_cor.cross(&st.v)) * dt;
        let dp = (st.v + v_new) * (0.5 * dt);
        st.p += Vector3::new(dp.x * env.ne_scale.0, dp.y * env.ne_scale.1, dp.z);
        st.v = v_new;
        dv_n
    }

    /// One filter step on the delayed horizon: nominal propagation and covariance
    /// prediction `P ← F P Fᵀ + Q` with the global-error Jacobians (Solà 2017 §7.2,
    /// discretised as in §5.4.3): `F_θθ = I`, `F_θbg = −R Δt`, `F_vθ = −[R Δv]×`,
    /// `F_vba = −R Δt`, `F_pv = I Δt`; `Q` from the noise densities.
    fn filter_predict(&mut self, s: &DelayedImu) {
        self.update_env();
        let dt = s.dt;
        let r = self.x.q.to_rotation_matrix().into_inner();
        let (bg, ba) = (self.x.bg, self.x.ba);
        let dv_n = Self::strapdown(&mut self.x, &self.env, &bg, &ba, dt, &s.dtheta, &s.dvel);
        self.filter_rate = s.rate - self.x.bg;
        if dt > 0.0 {
            // The kinematic acceleration at the horizon, low-passed over
            // `LATENCY_ACCEL_TAU_S`: the latency's measurement rows take the mean
            // acceleration over the last latency, not one sample's noise and vibration
            // (which told the latency state a value at rest).
            let a = dv_n / dt + self.env.g_n;
            let k = (dt / LATENCY_ACCEL_TAU_S).min(1.0);
            self.filter_accel_n += (a - self.filter_accel_n) * k;
        }
        if self.yaw_source != YawSource::Mag && self.gsf.is_running() {
            // The bank sees the increments corrected by this filter's biases.
            self.gsf
                .predict(&(s.dtheta - bg * dt), &(s.dvel - ba * dt), dt);
        }

        // F P Fᵀ exploiting the sparsity of F = I + A (only θ, v, p rows/cols change),
        // in place: row deltas from the old P, then column deltas from F P.
        // A_θ,bg = A_v,ba = −R Δt, A_v,θ = −[Δv_n]×, A_p,v = Δt I.
        fuse::predict_covariance(&mut self.p, &(-r * dt), &(-skew(&dv_n)), dt);
        let pn = &mut self.p;
        // Process noise (Solà 2017 §5.4.3, Q_i = σ² Δt I per noise group; the global
        // attitude error receives R σ_g² Δt I Rᵀ = σ_g² Δt I).
        let pr = &self.params;
        let gk = if s.clip_gyro {
            pr.clip_noise_factor
        } else {
            1.0
        };
        let ak = if s.clip_accel {
            pr.clip_noise_factor
        } else {
            1.0
        };
        // The configured densities, or the measured ones where the IMU is noisier
        // (aliased vibration, `ImuNoise`).
        let (w2, f2) = self.imu_noise.densities(self.nominal_dt);
        let q_th = ImuNoise::pick(pr.gyro_noise, w2, ImuNoise::GYRO_RATIO) * gk * gk * dt;
        let q_v = ImuNoise::pick(pr.accel_noise, f2, ImuNoise::ACCEL_RATIO) * ak * ak * dt;
        let q_bg = pr.gyro_bias_rw.powi(2) * dt;
        let q_ba = pr.accel_bias_rw.powi(2) * dt;
        let q_mn = pr.mag_earth_rw.powi(2) * dt;
        let q_bm = pr.mag_bias_rw.powi(2) * dt;
        for i in 0..3 {
            pn[(TH + i, TH + i)] += q_th;
            pn[(VEL + i, VEL + i)] += q_v;
            pn[(BG + i, BG + i)] += q_bg;
            pn[(BA + i, BA + i)] += q_ba;
            pn[(MN + i, MN + i)] += q_mn;
            pn[(BM + i, BM + i)] += q_bm;
        }
        pn[(BH, BH)] += pr.baro_offset_rw.powi(2) * dt;
        let q_ma = pr.mag_align_rw_deg.to_radians().powi(2) * dt;
        for i in 0..3 {
            pn[(MA + i, MA + i)] += q_ma;
        }
        if pr.gnss_delay_auto {
            pn[(LT, LT)] += LATENCY_RW * LATENCY_RW * dt;
        }
        if pr.wind {
            let q_w = pr.wind_rw.powi(2) * dt;
            pn[(WD, WD)] += q_w;
            pn[(WD + 1, WD + 1)] += q_w;
        }
        // Gauss–Markov GNSS position error: e ← a e, a = exp(−Δt/τ), Q = σ² (1 − a²)
        // (Groves 2013, §14.2.7 / eq. 3.97 ff.; Maybeck 1979, §4.11). `a` is kept for
        // the last Δt/τ (the filter period is constant).
        let key = dt / pr.gnss_gm_tau_s;
        if self.gm_decay.0 != key {
            self.gm_decay = (key, (-key).exp());
        }
        let a = self.gm_decay.1;
        self.x.eg *= a;
        pn.fixed_rows_mut::<3>(GP).scale_mut(a);
        pn.fixed_columns_mut::<3>(GP).scale_mut(a);
        let sd = [pr.gnss_gm_h_sd, pr.gnss_gm_h_sd, pr.gnss_gm_v_sd];
        for k in 0..3 {
            pn[(GP + k, GP + k)] += sd[k].max(0.01).powi(2) * (1.0 - a * a);
        }
        // Every step above keeps P exactly symmetric.
        self.t_filter_us = s.t_us;
        self.counters.filter_steps += 1;
    }

    /// Inject the error estimate into the nominal state and reset it (Solà 2017 §7.3
    /// for the global error: `q ← q{δθ} ⊗ q`, additive for the rest; reset Jacobian
    /// `G = I + [½ δθ]×` on the attitude block, `P ← G P Gᵀ`).
    fn inject(&mut self, dx: &ErrVec) {
        let dth = Vector3::new(dx[TH], dx[TH + 1], dx[TH + 2]);
        self.x.q = quat_exp(&dth) * self.x.q;
        let pc = &mut self.pending;
        pc.any = true;
        pc.th += dth;
        pc.v += dx.fixed_rows::<3>(VEL);
        pc.p += dx.fixed_rows::<3>(POS);
        pc.bg += dx.fixed_rows::<3>(BG);
        pc.ba += dx.fixed_rows::<3>(BA);
        self.x.v += dx.fixed_rows::<3>(VEL);
        self.x.p += dx.fixed_rows::<3>(POS);
        self.x.bg += dx.fixed_rows::<3>(BG);
        self.x.ba += dx.fixed_rows::<3>(BA);
        self.x.bh += dx[BH];
        self.x.mn += dx.fixed_rows::<3>(MN);
        self.x.bm += dx.fixed_rows::<3>(BM);
        self.x.eg += dx.fixed_rows::<3>(GP);
        self.x.wind += dx.fixed_rows::<2>(WD);
        self.x.lat += dx[LT];
        self.x.mag_align += dx.fixed_rows::<3>(MA);
        let g = Matrix3::identity() + skew(&(dth * 0.5));
        fuse::transform_block3(&mut self.p, TH, &g);
    }

    /// Covariance bounds (PX4 EKF2 style variance limits).
    fn condition_covariance(&mut self) {
        fuse::condition(&mut self.p, &VAR_BOUNDS);
    }

    fn healthy(&self) -> bool {
        self.x.is_finite()
            && (0..N).all(|i| self.p[(i, i)].is_finite())
            && self.x.v.norm() < 2000.0
            && self.x.p.norm() < 1e8
    }

    /// Run every buffered IMU increment that has fallen behind the fusion horizon.
    fn run_horizon(&mut self, now_us: u64) {
        // The horizon stays behind the GNSS latency, so a fix stamped at arrival is
        // still fused at its time of validity.
        let pr = &self.params;
        let delay_s = pr.fusion_delay_s.max(self.gnss_delay() + pr.filter_dt_s);
        let delay_us = (delay_s * 1e6) as u64;
        let horizon = now_us.saturating_sub(delay_us);
        while let Some(s) = self.imu_buf.front().copied() {
            if s.t_us > horizon && self.imu_buf.len() < IMU_BUF - 1 {
                break;
            }
            self.imu_buf.pop_front();
            self.filter_predict(&s);
            self.fuse_due();
            self.condition_covariance();
            if !self.healthy() {
                self.reinit();
                return;
            }
            if self.t_filter_us.saturating_sub(self.last_rebuild_us) >= REBUILD_US {
                self.dirty = true;
            }
            if self.pending.any && !self.dirty {
                self.correct_output();
            }
            self.pending = PendingCorrection::default();
        }
        if self.dirty {
            self.rebuild_output();
            self.dirty = false;
        }
    }

    /// Fuse every buffered measurement whose time of validity the horizon has reached.
    fn fuse_due(&mut self) {
        let t = self.t_filter_us;
        while self.gnss_buf.front().is_some_and(|m| m.t_us <= t) {
            if let Some(m) = self.gnss_buf.pop_front() {
                self.fuse_gnss(&m);
            }
        }
        while self.baro_buf.front().is_some_and(|m| m.t_us <= t) {
            if let Some(m) = self.baro_buf.pop_front() {
                self.fuse_baro(&m);
            }
        }
        while self.mag_buf.front().is_some_and(|m| m.t_us <= t) {
            if let Some(m) = self.mag_buf.pop_front() {
                self.fuse_mag(&m);
            }
        }
        self.fuse_zero_velocity();
        self.fuse_zero_innovation_heading();
        self.fuse_sideslip();
    }

    /// Zero-velocity pseudo-measurement while stationary before any GNSS aiding, or
    /// while GNSS only holds position and velocity because the heading is unknown
    /// (keeps velocity and tilt bounded on the ground; PX4 EKF2 `ZeroVelocityUpdate`).
    ///
    /// With GNSS aiding, at a receiver-confirmed rest ([`Eskf::at_rest_confirmed`]) as
    /// well, as EKF2 does while its land detector reports the vehicle at rest: between
    /// fixes the velocity, and through it the tilt, is held, which a slow receiver (1 Hz)
    /// alone left to drift by 0.2 m/s and its position by 0.27 m on a SITL vehicle
    /// standing still.
    fn fuse_zero_velocity(&mut self) {
        let gnss_aiding = self.ever_gnss_aided && self.yaw_source != YawSource::None;
        if gnss_aiding {
            if !self.at_rest_confirmed() {
                return;
            }
        } else if !self.static_aligned || !self.still.still() {
            return;
        }
        // The velocity the state holds is the receiver's while the heading is unknown: a
        // vehicle pulling away gently still looks still to the IMU, and zero velocity
        // fused against a receiver reporting 0.5–2 m/s turned a circuit's tilt by 4° and
        // its accelerometer bias by 0.8 m/s² in 1.5 s (`REST_SPEED_MPS`).
        if self.ever_gnss_aided && self.x.v.xy().norm() > gnss::REST_SPEED_MPS {
            return;
        }
        if self.t_filter_us.saturating_sub(self.last_zupt_us) < 100_000 {
            return;
        }
        self.last_zupt_us = self.t_filter_us;
        let mut dx = ErrVec::zeros();
        for i in 0..3 {
            let h = fuse::HRow::unit(VEL + i, 1.0);
            fuse::fuse_scalar(&mut self.p, &mut dx, &h, -self.x.v[i], 0.2 * 0.2);
        }
        self.inject(&dx);
    }

    /// While nothing observes the heading (no magnetometer, the yaw bank not yet
    /// converged), a zero-innovation heading pseudo-measurement bounds the yaw variance
    /// (PX4 EKF2 `controlZeroInnovationHeadingUpdate`: σ 0.5 rad at 5 Hz, only while the
    /// yaw variance exceeds `EKF2_HEAD_NOISE`², 0.3 rad). The state does not move (the
    /// innovation is zero); what it stops is the other updates turning an unknown yaw
    /// through their correlations: the PX4 SITL log standing without its magnetometer had
    /// its yaw turned by 50° in 10 s by the zero-velocity updates, and its tilt with it.
    /// The heading stays unvouched (`HEADING_VALID` needs a yaw source).
    fn fuse_zero_innovation_heading(&mut self) {
        const OBS_VAR: f64 = 0.25;
        const MAX_YAW_VAR: f64 = 0.3 * 0.3;
        if !self.aligned || self.yaw_source != YawSource::None {
            return;
        }
        if self.t_filter_us.saturating_sub(self.last_zero_yaw_us) < 200_000
            || self.p[(TH + 2, TH + 2)] <= MAX_YAW_VAR
        {
            return;
        }
        self.last_zero_yaw_us = self.t_filter_us;
        let mut dx = ErrVec::zeros();
        fuse::fuse_scalar(
            &mut self.p,
            &mut dx,
            &fuse::HRow::unit(TH + 2, 1.0),
            0.0,
            OBS_VAR,
        );
        self.inject(&dx);
    }

    /// At rest, told by the IMU and confirmed by the receiver: the stationary detector has
    /// held for [`REST_HOLD_US`] up to the fusion horizon, and the last fix fused, at most
    /// [`REST_FIX_AGE_US`] before the horizon, reported a horizontal speed below
    /// `estimator::rest::SPEED_MPS` (straight and level unaccelerated flight looks still
    /// to the IMU alone).
    fn at_rest_confirmed(&self) -> bool {
        let t = self.t_filter_us;
        self.still_held()
            && self.gnss_prev.is_some_and(|m| {
                t.saturating_sub(m.t_us) <= REST_FIX_AGE_US
                    && m.vel_ne
                        .is_some_and(|v| v[0].hypot(v[1]) < gnss::REST_SPEED_MPS)
            })
    }

    /// The stationary detector has held for [`REST_HOLD_US`] up to the fusion horizon.
    fn still_held(&self) -> bool {
        self.still_since_us
            .is_some_and(|s| s.saturating_add(REST_HOLD_US) <= self.t_filter_us)
    }

    /// Output predictor: the delayed state propagated through the buffered increments
    /// and the partial accumulator to the newest IMU time.
    fn rebuild_output(&mut self) {
        let mut o = self.x;
        let (bg, ba) = (self.x.bg, self.x.ba);
        for i in 0..self.imu_buf.len() {
            if let Some(s) = self.imu_buf.get(i) {
                Self::strapdown(&mut o, &self.env, &bg, &ba, s.dt, &s.dtheta, &s.dvel);
            }
        }
        if self.acc.dt > 0.0 {
            let dth = self.acc.q.scaled_axis();
            Self::strapdown(
                &mut o,
                &self.env,
                &bg,
                &ba,
                self.acc.dt,
                &dth,
                &self.acc.dvel,
            );
        }
        self.out = o;
        self.last_rebuild_us = self.t_filter_us;
    }

    /// Output predictor between two exact re-propagations: the correction `δx` just
    /// injected into the delayed state is carried to the current time by the
    /// error-state transition of the buffered increments (`EQUATIONS.md` §6),
    /// `δθ' = δθ − M δb_g`, `δv' = δv − [D]× δθ − M δb_a`,
    /// `δp' = δp + S (δv T − [C]× δθ)` with `M = Σ R_k Δt_k`, `D = Σ Δv_n,k`,
    /// `C = Σ_k Δt_k (D_<k + ½ Δv_n,k)`, `T = Σ Δt_k` over the buffer and the partial
    /// accumulator, `S` the curvilinear N/E scale — the first-order part of re-running
    /// the strapdown equations, at a few additions per buffered increment.
    fn correct_output(&mut self) {
        let pc = self.pending;
        let mut m = Matrix3::zeros();
        let mut d = Vector3::zeros();
        let mut c = Vector3::zeros();
        let mut t = 0.0;
        let mut add = |r_dt: &Matrix3<f64>, dvn: &Vector3<f64>, dt: f64| {
            m += r_dt;
            c += (d + dvn * 0.5) * dt;
            d += dvn;
            t += dt;
        };
        for i in 0..self.imu_buf.len() {
            if let Some(s) = self.imu_buf.get(i) {
                add(&s.r_dt, &s.dvn, s.dt);
            }
        }
        if self.acc.dt > 0.0 {
            add(&(self.acc.r0 * self.acc.dt), &self.acc.dvn, self.acc.dt);
        }
        let th = pc.th - m * pc.bg;
        let dv = pc.v - d.cross(&pc.th) - m * pc.ba;
        let dp = pc.p + pc.v * t - c.cross(&pc.th);
        let o = &mut self.out;
        o.q = quat_exp(&th) * o.q;
        o.v += dv;
        let (sn, se) = self.env.ne_scale;
        o.p += Vector3::new(
            pc.p.x + (dp.x - pc.p.x) * sn,
            pc.p.y + (dp.y - pc.p.y) * se,
            dp.z,
        );
        o.bg = self.x.bg;
        o.ba = self.x.ba;
        o.bh = self.x.bh;
        o.mn = self.x.mn;
        o.bm = self.x.bm;
        o.eg = self.x.eg;
        o.wind = self.x.wind;
    }

    /// Add one raw increment: accumulate it for the filter (coning via the accumulated
    /// rotation, sculling via rotating each Δv into the interval-start frame — PX4
    /// `ImuDownSampler`), propagate the output, and step the filter when due.
    fn add_increment(
        &mut self,
        t_us: u64,
        dt: f64,
        dtheta: Vector3<f64>,
        dvel: Vector3<f64>,
        rate: Vector3<f64>,
        imu: &ImuSample,
    ) {
        let clip_g = imu.clip.gyro();
        let clip_a = imu.clip.accel();
        if clip_g || clip_a {
            self.counters.imu_clipped += 1;
            self.t_clip = Some(t_us);
        }
        if self.acc.dt == 0.0 {
            self.acc.r0 = self.out.q.to_rotation_matrix().into_inner();
        }
        self.acc.dvel += self.acc.q * dvel;
        self.acc.q *= quat_exp(&dtheta);
        self.acc.dt += dt;
        self.acc.t_end = t_us;
        self.acc.clip_gyro |= clip_g;
        self.acc.clip_accel |= clip_a;
        self.acc.rate = rate;
        // Output predictor, raw rate.
        let (bg, ba) = (self.x.bg, self.x.ba);
        let dvn = Self::strapdown(&mut self.out, &self.env, &bg, &ba, dt, &dtheta, &dvel);
        self.acc.dvn += dvn;
        // The fit resolves the specific force with this filter's attitude: while the
        // heading is unknown or poor (no magnetometer, before the yaw bank converged) a
        // window would compare the receiver's velocities with a rotated integral and
        // bias the latency; such stretches are left out.
        if self.yaw_source != YawSource::None && self.p[(TH + 2, TH + 2)] < LATENCY_YAW_VAR {
            self.latency.imu(t_us, [dvn.x, dvn.y]);
        } else {
            self.latency.restart();
        }
        self.out_t_us = t_us;
        self.out_rate = rate - bg;
        self.unmodelled_att.add_rate(self.out_rate.norm(), dt);
        self.out_accel = dvel / dt - ba;
        if self.acc.dt + 0.5 * self.nominal_dt.min(self.acc.dt) >= self.params.filter_dt_s {
            let d = DelayedImu {
                t_us: self.acc.t_end,
                dt: self.acc.dt,
                dtheta: self.acc.q.scaled_axis(),
                dvel: self.acc.dvel,
                clip_gyro: self.acc.clip_gyro,
                clip_accel: self.acc.clip_accel,
                rate: self.acc.rate,
                r_dt: self.acc.r0 * self.acc.dt,
                dvn: self.acc.dvn,
            };
            self.acc = Accum::default();
            self.imu_buf.push(d);
        }
        self.run_horizon(t_us);
    }

    // -----------------------------------------------------------------------------------
    // Output
    // -----------------------------------------------------------------------------------

    fn recent(&self, t: Option<u64>) -> bool {
        t.is_some_and(|t| self.out_t_us.saturating_sub(t) < RECENT_US)
    }

    /// A GNSS fusion (its fix's time of validity `t`) is recent while the delayed
    /// horizon — where fixes are fused — is less than the "last second" window or 1.5
    /// fix intervals past it, whichever is longer. Against the output time a 1 Hz
    /// receiver was never recent for the horizon's lag in every second: the solution
    /// read `Degraded` and dead reckoning between every two fixes.
    fn gnss_recent(&self, t: Option<u64>) -> bool {
        let window = RECENT_US.max(self.gnss_interval_us.saturating_mul(3) / 2);
        t.is_some_and(|t| self.t_filter_us.saturating_sub(t) < window)
    }

    fn within(&self, t: Option<u64>, s: f64) -> bool {
        t.is_some_and(|t| (self.out_t_us.saturating_sub(t) as f64) * 1e-6 < s)
    }

    fn attitude_sigmas(&self) -> [f64; 3] {
        let r = self.x.q.to_rotation_matrix().into_inner();
        let (_, _, yaw) = euler_from_dcm(&r);
        let pth = self.p.fixed_view::<3, 3>(TH, TH).into_owned();
        // Tilt in the heading frame.
        let rz = Matrix3::new(
            yaw.cos(),
            -yaw.sin(),
            0.0,
            yaw.sin(),
            yaw.cos(),
            0.0,
            0.0,
            0.0,
            1.0,
        );
        let ph = rz.transpose() * pth * rz;
        let hy = mag::yaw_jacobian(&r);
        let var_yaw = (hy.transpose() * pth * hy)[(0, 0)];
        // Unmodelled errors (EQUATIONS.md §17): an alignment floor and the gyro
        // scale-factor error a turn leaves, `imu_scale_sd · |ω̄| · τ`.
        let pr = &self.params;
        let extra = self
            .unmodelled_att
            .variance(pr.att_floor_deg.to_radians(), pr.imu_scale_sd);
        // Without a yaw source the heading is unknown, whatever the filter's `P_ψψ`
        // (which the zero-innovation heading update holds near 0.3 rad for the filter's
        // sake): reported as the σ of a heading uniform on the circle, π/√3.
        let sd_yaw = if self.yaw_source == YawSource::None {
            UNKNOWN_HEADING_SD_RAD
        } else {
            (var_yaw.max(0.0) + extra).sqrt()
        };
        [
            (ph[(0, 0)].max(0.0) + extra).sqrt(),
            (ph[(1, 1)].max(0.0) + extra).sqrt(),
            sd_yaw,
        ]
    }

    fn status_and_flags(&self, sig: &NavSigma) -> (SolutionStatus, NavFlags) {
        let mut f = NavFlags::default();
        let pr = &self.params;
        // Tilt is vouched for while its σ is small and it is observed: GNSS velocity or
        // position fused in the last `max_unaided_att_s`, or at rest (zero-velocity
        // updates). Unaided, the strapdown tilt in accelerated motion is only as good as
        // the gyro bias estimate, which is not checked by anything.
        let tilt_aided = self.within(self.t_gnss_vel_fused, pr.max_unaided_att_s)
            || self.within(self.t_gnss_pos_fused, pr.max_unaided_att_s)
            || (self.static_aligned && !self.ever_gnss_aided)
            || self.still.still();
        let tilt_ok =
            self.aligned && tilt_aided && sig.att_rad[0].max(sig.att_rad[1]) < 5f64.to_radians();
        let yaw_ok = self.aligned
            && self.yaw_source != YawSource::None
            && sig.att_rad[2] < 10f64.to_radians();
        let pos_aided = self.within(self.t_gnss_pos_fused, pr.max_dead_reckon_s);
        let vel_aided = self.within(self.t_gnss_vel_fused, pr.max_dead_reckon_s);
        let hsig = sig.pos_ned_m[0].hypot(sig.pos_ned_m[1]);
        let vsig = sig.vel_ned_mps.iter().fold(0.0f64, |a, b| a.max(*b));
        f.set(NavFlags::ATTITUDE_VALID, tilt_ok);
        f.set(NavFlags::HEADING_VALID, yaw_ok);
        f.set(
            NavFlags::VELOCITY_VALID,
            self.aligned && vel_aided && vsig < 5.0,
        );
        f.set(
            NavFlags::POSITION_VALID,
            self.aligned && self.origin_set && pos_aided && hsig < 50.0,
        );
        f.set(
            NavFlags::HEIGHT_VALID,
            self.aligned
                && self.origin_set
                && (self.recent(self.t_baro_fused) || pos_aided)
                && sig.pos_ned_m[2] < 30.0,
        );
        f.set(NavFlags::ALIGNED, self.aligned);
        let gnss_recent =
            self.gnss_recent(self.t_gnss_pos_fused) || self.gnss_recent(self.t_gnss_vel_fused);
        f.set(NavFlags::GNSS_FUSED, gnss_recent);
        f.set(NavFlags::MAG_FUSED, self.recent(self.t_mag_fused));
        f.set(NavFlags::BARO_FUSED, self.recent(self.t_baro_fused));
        f.set(
            NavFlags::HEADING_FROM_GNSS,
            self.yaw_source == YawSource::Gnss,
        );
        f.set(
            NavFlags::DEAD_RECKONING,
            self.aligned && self.origin_set && !self.gnss_recent(self.t_gnss_pos_fused),
        );
        f.set(NavFlags::IMU_CLIPPING, self.recent(self.t_clip));
        f.set(NavFlags::BAD_INPUT, self.recent(self.t_bad_input));
        f.set(NavFlags::REINITIALISED, self.recent(self.t_reinit));
        f.set(NavFlags::GNSS_REJECTED, self.recent(self.t_gnss_rejected));
        f.set(NavFlags::STATIONARY, self.still.still());
        let status = if !self.aligned {
            SolutionStatus::Invalid
        } else if !self.origin_set || !self.ever_gnss_aided {
            SolutionStatus::Aligning
        } else if gnss_recent
            && f.has(NavFlags::ATTITUDE_VALID | NavFlags::HEADING_VALID)
            && f.has(NavFlags::POSITION_VALID | NavFlags::VELOCITY_VALID)
        {
            SolutionStatus::Valid
        } else {
            SolutionStatus::Degraded
        };
        (status, f)
    }

    fn build_state(&self) -> NavState {
        let o = &self.out;
        let r = o.q.to_rotation_matrix().into_inner();
        let (roll, pitch, yaw) = euler_from_dcm(&r);
        let mut yaw_deg = yaw.to_degrees();
        if yaw_deg < 0.0 {
            yaw_deg += 360.0;
        }
        if yaw_deg >= 360.0 {
            yaw_deg -= 360.0;
        }
        let (lat, lon, h) = if self.origin_set {
            self.origin.to_llh(o.p.into())
        } else {
            (0.0, 0.0, self.origin.h0_m() - o.p.z)
        };
        let sd = |i: usize| self.p[(i, i)].max(0.0).sqrt();
        let sigma = NavSigma {
            pos_ned_m: [sd(POS), sd(POS + 1), sd(POS + 2)],
            vel_ned_mps: [sd(VEL), sd(VEL + 1), sd(VEL + 2)],
            att_rad: self.attitude_sigmas(),
            gyro_bias_rad_s: [sd(BG), sd(BG + 1), sd(BG + 2)],
            accel_bias_mps2: [sd(BA), sd(BA + 1), sd(BA + 2)],
            baro_ref: sd(BH),
        };
        let (status, flags) = self.status_and_flags(&sigma);
        let ratio = |i: Ratio| {
            self.ratios[i as usize]
                .filter(|(_, t)| self.out_t_us.saturating_sub(*t) < RECENT_US)
                .map(|(r, _)| r)
        };
        let q = o.q.into_inner();
        NavState {
            t_us: self.out_t_us,
            estimator_id: self.id.clone(),
            variant: make_name("eskf"),
            status,
            flags,
            quat_nb: [q.w, q.i, q.j, q.k],
            roll_deg: roll.to_degrees(),
            pitch_deg: pitch.to_degrees(),
            yaw_deg,
            vel_ned_mps: [o.v.x, o.v.y, o.v.z],
            vel_body_mps: {
                let b = r.transpose() * o.v;
                [b.x, b.y, b.z]
            },
            lat_deg: lat,
            lon_deg: lon,
            height_m: h,
            rate_body_rad_s: [self.out_rate.x, self.out_rate.y, self.out_rate.z],
            accel_body_mps2: [self.out_accel.x, self.out_accel.y, self.out_accel.z],
            gyro_bias_rad_s: [self.x.bg.x, self.x.bg.y, self.x.bg.z],
            accel_bias_mps2: [self.x.ba.x, self.x.ba.y, self.x.ba.z],
            baro_ref: if self.params.use_baro {
                BaroReference::OffsetM(self.x.bh)
            } else {
                BaroReference::None
            },
            mag_earth_ut: self
                .params
                .use_mag
                .then_some([self.x.mn.x, self.x.mn.y, self.x.mn.z]),
            mag_bias_ut: self
                .params
                .use_mag
                .then_some([self.x.bm.x, self.x.bm.y, self.x.bm.z]),
            wind_ne_mps: self.params.wind.then_some([self.x.wind.x, self.x.wind.y]),
            sigma,
            test_ratios: TestRatios {
                gnss_pos: ratio(Ratio::GnssPos),
                gnss_vel: ratio(Ratio::GnssVel),
                height: ratio(Ratio::Height),
                heading: ratio(Ratio::Heading),
                mag: ratio(Ratio::Mag),
            },
            resets: self.resets,
            rejected_inputs: self.rejected_inputs,
        }
    }

    /// Local NED position (m, about the origin) and NED velocity of the output state,
    /// with the origin, if set, as (lat deg, lon deg, h m).
    pub fn local_position(&self) -> ([f64; 3], Option<(f64, f64, f64)>) {
        let p = self.out.p;
        (
            [p.x, p.y, p.z],
            self.origin_set.then(|| {
                (
                    self.origin.lat0_rad().to_degrees(),
                    self.origin.lon0_rad().to_degrees(),
                    self.origin.h0_m(),
                )
            }),
        )
    }
}

impl Estimator for Eskf {
    fn variant(&self) -> &'static str {
        "eskf"
    }

    fn feed_imu(&mut self, imu: &ImuSample) -> Result<(), InputError> {
        if let Err(e) = imu.validate() {
            self.counters.imu_rejected += 1;
            self.mark_bad_input();
            return Err(InputError::Invalid(e.field));
        }
        let t = imu.t_us;
        let mut gap_s = None;
        if let Some(last) = self.last_imu_t {
            if t == last {
                self.counters.imu_rejected += 1;
                self.mark_bad_input();
                return Err(InputError::Duplicate(t));
            }
            if t < last {
                self.backwards_run += 1;
                if last - t > 1_000_000 || self.backwards_run >= 10 {
                    // The sensor clock restarted: start again on the new time line.
                    self.mark_bad_input();
                    self.last_imu_t = Some(t);
                    self.reinit();
                    self.last_imu_t = None;
                    self.backwards_run = 0;
                } else {
                    self.counters.imu_rejected += 1;
                    self.mark_bad_input();
                    return Err(InputError::TimeBackwards {
                        t_us: t,
                        last_us: last,
                    });
                }
            } else {
                let g = (t - last) as f64 * 1e-6;
                if g > self.params.imu_gap_reset_s {
                    self.last_imu_t = Some(t);
                    self.mark_bad_input();
                    self.reinit();
                    self.last_imu_t = None;
                } else {
                    gap_s = Some(g);
                }
            }
        }
        self.backwards_run = 0;
        let (w, f) = imu.rate_and_force();
        let w = Vector3::from(w);
        let f = Vector3::from(f);
        // Increment over the interval since the previous sample.
        let inc = match imu.data {
            ImuData::Rate { .. } => match (gap_s, self.prev_rate) {
                (Some(dt), Some((w0, f0))) => {
                    // Trapezoidal integration with the two-sample coning term
                    // (1/12)(ω₀ × ω₁)Δt² and the rotation term ½ Δθ × Δv
                    // (Savage 1998, strapdown algorithm design, Part 1).
                    let dth = (w0 + w) * (0.5 * dt) + w0.cross(&w) * (dt * dt / 12.0);
                    let dv_lin = (f0 + f) * (0.5 * dt);
                    let dv = dv_lin + dth.cross(&dv_lin) * 0.5;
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
                Some((
                    dt_s * k,
                    Vector3::from(dtheta_rad) * k,
                    Vector3::from(dvel_mps) * k,
                ))
            }
        };
        self.prev_rate = Some((w, f));
        if let Some(dt) = gap_s {
            if self.nominal_dt <= 0.0 {
                self.nominal_dt = dt;
            } else if dt > 2.5 * self.nominal_dt {
                self.counters.imu_gaps += 1;
                self.t_bad_input = Some(t);
            } else {
                self.nominal_dt += (dt - self.nominal_dt) * 0.01;
            }
        }
        self.last_imu_t = Some(t);
        if let Some((dt, _, _)) = inc {
            // Bias-corrected: a raw consumer gyro reads several °/s at rest.
            let (bg, ba) = if self.aligned {
                (self.out.bg, self.out.ba)
            } else {
                (Vector3::zeros(), Vector3::zeros())
            };
            self.still.update(&(w - bg), &(f - ba), dt);
            self.still_since_us = if self.still.still() {
                Some(self.still_since_us.unwrap_or(t))
            } else {
                None
            };
            if self.params.imu_noise_auto {
                self.imu_noise.update(&w, &f, dt);
            }
        }
        if !self.aligned {
            let a = &mut self.align;
            if a.n == 0 {
                a.t0 = t;
            }
            a.n += 1;
            a.t1 = t;
            a.sf += f;
            a.sf2 += f.component_mul(&f);
            a.sw += w;
            a.sw2 += w.component_mul(&w);
            if (t.saturating_sub(a.t0) as f64) * 1e-6 < 0.5 * self.params.align_time_s {
                a.n_first += 1;
                a.sf_first += f;
            }
            self.try_align(t);
            return Ok(());
        }
        if let Some((dt, dth, dv)) = inc {
            self.add_increment(t, dt, dth, dv, w, imu);
        }
        Ok(())
    }

    fn feed_gnss(&mut self, fix: &GnssFix) -> Result<(), InputError> {
        if let Err(e) = fix.validate() {
            self.gnss_report.fed = self.gnss_report.fed.saturating_add(1);
            self.refuse(gnss::Refusal::Invalid);
            self.counters.gnss_invalid += 1;
            self.mark_bad_input();
            return Err(InputError::Invalid(e.field));
        }
        self.accept_gnss(fix)
    }

    fn feed_baro(&mut self, baro: &BaroSample) -> Result<(), InputError> {
        if let Err(e) = baro.validate() {
            self.counters.baro_rejected += 1;
            self.mark_bad_input();
            return Err(InputError::Invalid(e.field));
        }
        self.accept_baro(baro)
    }

    fn feed_mag(&mut self, mag: &MagSample) -> Result<(), InputError> {
        if let Err(e) = mag.validate() {
            self.counters.mag_rejected += 1;
            self.mark_bad_input();
            return Err(InputError::Invalid(e.field));
        }
        self.accept_mag(mag)
    }

    fn state(&self) -> NavState {
        self.build_state()
    }

    fn mag_report(&self) -> crate::estimator::MagReport {
        use crate::estimator::{DeclinationSource, MagReport};
        if !self.params.use_mag {
            return MagReport::default();
        }
        let model = self.model_declination();
        MagReport {
            declination_deg: Some(self.declination_rad().to_degrees()),
            declination_sd_deg: model.map(|d| d.sd_deg),
            declination_source: Some(if model.is_some() {
                DeclinationSource::Model
            } else {
                DeclinationSource::Parameter
            }),
            strength_deviation: self.mag_strength_dev,
            strength_failed: self.counters.mag_strength_fails > 0,
        }
    }

    fn gnss_report(&self) -> GnssReport {
        let mut r = self.gnss_report;
        r.latency_s = Some(self.latency_s());
        r.latency_fit_s = self.latency.best();
        if r.hacc_unknown > 0 {
            let (dh, _, ds) = gnss::default_accuracy(common::msg::FixType::Fix3D);
            r.hacc_assumed_m = Some(self.acc_adapt.hacc(dh, &self.params));
            r.sacc_assumed_mps = Some(self.acc_adapt.sacc(ds));
        }
        r
    }

    fn reset(&mut self) {
        let resets = self.resets;
        let rejected = self.rejected_inputs;
        let last = self.last_imu_t;
        let gnss = self.gnss_report;
        *self = Self::with_params(self.id.as_str(), self.params);
        self.gnss_report = gnss;
        self.resets = resets;
        self.resets.reinit = self.resets.reinit.wrapping_add(1);
        self.rejected_inputs = rejected;
        self.t_reinit = last;
    }

    fn params(&self) -> Vec<(String, ParamValue)> {
        self.params.list()
    }

    fn set_param(&mut self, name: &str, value: ParamValue) -> Result<(), ParamError> {
        self.params.set(name, value)?;
        if name == "mag_declination_deg" {
            self.decl_user = true;
        }
        if name == "gnss_delay_s" || name == "gnss_delay_auto" || name == "gnss_delay_sd_s" {
            // The user's latency replaces the estimated one (which may refine it again).
            self.gnss_delay_fit_s = None;
            self.x.lat = 0.0;
            let var = if self.params.gnss_delay_auto {
                self.params.gnss_delay_sd_s.powi(2)
            } else {
                0.0
            };
            fuse::reset_block(&mut self.p, LT, 1, var);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helpers() {
        assert!((wrap_pi(3.0 * core::f64::consts::PI) - core::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-15);
        let q = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.5);
        let (r, p, y) = euler_from_dcm(&q.to_rotation_matrix().into_inner());
        assert!((r - 0.1).abs() < 1e-12 && (p + 0.2).abs() < 1e-12 && (y - 2.5).abs() < 1e-12);
        let v = Vector3::new(1.0, 2.0, 3.0);
        let u = Vector3::new(-0.5, 0.1, 0.7);
        assert!((skew(&v) * u - v.cross(&u)).norm() < 1e-15);
    }

    #[test]
    fn unaligned_state_is_invalid_and_finite() {
        let e = new("eskf-a");
        let s = e.state();
        assert_eq!(s.status, SolutionStatus::Invalid);
        assert_eq!(s.variant.as_str(), "eskf");
        assert_eq!(s.estimator_id.as_str(), "eskf-a");
        assert!(s.validate().is_ok());
    }
}
