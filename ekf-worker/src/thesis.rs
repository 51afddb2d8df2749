//! The `thesis` variant: the 13-state extended Kalman filter of the thesis (chapter 5),
//! reproduced as stated.
//!
//! - State (thesis (22)): NED position relative to the first GNSS fix, **body-frame**
//!   velocity, Z-Y-X Euler angles, gyro biases, sea-level reference pressure `p₀`.
//! - Input (thesis (24)): measured specific force and angular rate, held constant over
//!   each IMU interval (zero-order hold, thesis chapter 5.2).
//! - Measurements (thesis (23), (26)): GNSS position (converted to NED), GNSS NED
//!   velocity, GNSS course as heading when the horizontal speed exceeds 8 m/s, static
//!   pressure through the barometric formula.
//! - Time step: Euler discretisation (28)–(29), analytic Jacobians `F_k` (30), `G_k`
//!   (31), `Q_k = ½ T_s (F_k G_k Q G_kᵀ + G_k Q G_kᵀ F_kᵀ)` (32); data step (10)–(12) with
//!   `H_k` from (33).
//!
//! The model functions are in [`model`]; `EQUATIONS-thesis.md` maps every equation to the
//! code and lists every place where the printed equations had to be interpreted.
//!
//! What the thesis did not specify and this implementation adds (all documented there):
//! initial levelling from the accelerometer, heading from GNSS course at the first epoch
//! above 8 m/s, input validation and time-jump handling, normalised innovation test ratios
//! and an optional innovation gate (off by default, as in the thesis).
//!
//! The magnetometer is not used (the thesis could not calibrate it); magnetometer samples
//! are validated and counted but otherwise ignored.

pub mod model;

use common::geo::{self, LocalNed};
use common::msg::{
    BaroReference, BaroSample, GnssFix, ImuSample, MagSample, Name, NavFlags, NavSigma, NavState,
    ResetCounters, SolutionStatus, TestRatios, Validate,
};
use nalgebra::{SMatrix, SVector, Vector3};

use crate::estimator::VelocityFromPositions;
use crate::estimator::{Estimator, GnssReport, InputError, ParamError, ParamValue};
use model::{
    baro_model, dcm_bn, h_vel_ned, p0_from, vel_ned, wrap_angle, wrap_pi, AttitudeTerms,
    Linearisation, StateMat, StateVec, A_COL0, A_ROW_COLS, I_ATT, I_BIAS, I_P0, I_POS, I_VEL,
    I_YAW, NA, NX,
};

/// Tuning and behaviour of the thesis filter. Noise densities are continuous-time
/// (the diagonal of the thesis' `Q`, used in (32)); measurement σ are the diagonal of `R`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThesisParams {
    /// σ_a: accelerometer noise density, m/s²/√Hz.
    pub sigma_accel: f64,
    /// σ_ω: gyro noise density, rad/s/√Hz.
    pub sigma_gyro: f64,
    /// σ_bω: gyro-bias random walk, rad/s/√s.
    pub sigma_gyro_bias: f64,
    /// σ_p0: reference-pressure random walk, Pa/√s.
    pub sigma_p0: f64,
    /// σ_pN = σ_pE: GNSS horizontal position, m.
    pub r_pos_ne: f64,
    /// σ_pD: GNSS vertical position, m.
    pub r_pos_d: f64,
    /// σ_vN = σ_vE: GNSS horizontal velocity, m/s.
    pub r_vel_ne: f64,
    /// σ_vD: GNSS vertical velocity, m/s.
    pub r_vel_d: f64,
    /// σ_ψ: GNSS course used as heading, rad.
    pub r_heading: f64,
    /// σ_ph: static pressure, Pa.
    pub r_baro: f64,
    /// Use the receiver's reported accuracies (hacc/vacc/sacc) instead of the fixed `R`
    /// when they are larger (off: the thesis used a fixed `R`).
    pub use_receiver_accuracy: bool,
    /// Horizontal speed above which the GNSS course is fused as heading, m/s (thesis: 8).
    pub heading_speed_min: f64,
    /// Fuse the barometer.
    pub use_baro: bool,
    /// Fuse the GNSS course as heading.
    pub use_heading: bool,
    /// Reject measurements whose test ratio exceeds 1 (off: the thesis had no gates).
    pub gating: bool,
    /// Compensate the GNSS latency: predict the GNSS position and velocity back to the
    /// fix's time of validity (`p − v Δt`, `v − a Δt`) instead of comparing them with
    /// the current state (off: the thesis had no time stamps, interpretation I-10).
    pub gnss_delay_comp: bool,
    /// The receiver's GNSS latency, s: a fix stamped `t` is valid at `t − gnss_delay_s`,
    /// and it is predicted forward by it as `gnss_delay_comp` does (0: stamps are times
    /// of validity; with `gnss_delay_auto`, the fitted latency replaces it once
    /// observable). The `eskf`'s and `px4`'s parameter of the same name.
    pub gnss_delay_s: f64,
    /// Estimate the GNSS latency on line (`crate::latency`) and predict each fix
    /// forward by it, as `gnss_delay_comp` does, once it is observable and at least
    /// 20 ms (clamped to `latency::MAX_APPLIED_S`; an extension of the thesis, which had
    /// no time stamps).
    pub gnss_delay_auto: bool,
    /// 1σ of the receiver's latency about `gnss_delay_s` before the fit has measured
    /// it, s (the `eskf`'s parameter of the same name): the reported position σ keeps
    /// `v δL` of the latency error (I-23).
    pub gnss_delay_sd_s: f64,
    /// Gate size in standard deviations; also normalises the reported test ratios.
    pub gate_sigma: f64,
    /// Initial σ of roll and pitch, rad.
    pub init_sigma_att: f64,
    /// Initial σ of yaw once aligned from the GNSS course, rad.
    pub init_sigma_yaw: f64,
    /// Initial σ of the body velocity, m/s.
    pub init_sigma_vel: f64,
    /// Initial σ of the gyro biases, rad/s.
    pub init_sigma_bias: f64,
    /// Initial σ of `p₀`, Pa.
    pub init_sigma_p0: f64,
    /// Levelling window: the accelerometer mean over this time gives roll and pitch, s.
    pub level_window_s: f64,
    /// An IMU gap longer than this re-initialises the filter, s.
    pub max_imu_gap_s: f64,
    /// Longest Euler step; longer IMU intervals are split into equal sub-steps, s.
    pub max_step_s: f64,
    /// Covariance time step (interpretation I-19): the state is propagated with every IMU
    /// sample by (28), the covariance (9) once per this interval with `T_s` the interval
    /// and the input averaged over it; 0 propagates both with every sample, s.
    pub cov_dt_s: f64,
    /// 1σ per horizontal axis of the receiver's slowly varying position error, which the
    /// white-noise `R` of (10)–(12) averages away: added to the reported position σ only
    /// (interpretation I-20; the receiver's `hacc`/√2 replaces it when reported), m.
    pub gnss_corr_sd_ne: f64,
    /// 1σ of the receiver's slowly varying vertical error (I-20; `vacc` when reported), m.
    pub gnss_corr_sd_d: f64,
    /// Unmodelled attitude error floor (IMU-to-body alignment, accelerometer cross-axis
    /// errors), added to the reported roll/pitch/yaw σ only (I-21), rad.
    pub att_floor: f64,
    /// Relative gyro scale-factor error the 13 states do not model: a turn at |ω̄| leaves
    /// `imu_scale_sd · |ω̄| · 10 s` of attitude error in the reported σ (I-21).
    pub imu_scale_sd: f64,
    /// Accelerometer bias the 13 states do not model, 1σ per axis, m/s²: its tilt,
    /// `b/g`, is added to the reported roll/pitch σ (I-22), raised to the error a rest
    /// start measures (`| |f̄| − g |`).
    pub accel_bias_sd: f64,
}

impl Default for ThesisParams {
    fn default() -> Self {
        Self {
            sigma_accel: 0.3,
            sigma_gyro: 2.0e-3,
            sigma_gyro_bias: 2.0e-5,
            sigma_p0: 1.0,
            r_pos_ne: 2.5,
            r_pos_d: 5.0,
            r_vel_ne: 0.2,
            r_vel_d: 0.3,
            r_heading: 5f64.to_radians(),
            r_baro: 15.0,
            use_receiver_accuracy: false,
            heading_speed_min: 8.0,
            use_baro: true,
            use_heading: true,
            gating: false,
            gnss_delay_comp: false,
            gnss_delay_s: 0.0,
            gnss_delay_auto: true,
            gnss_delay_sd_s: 0.1,
            gate_sigma: 5.0,
            init_sigma_att: 3f64.to_radians(),
            init_sigma_yaw: 5f64.to_radians(),
            init_sigma_vel: 1.0,
            init_sigma_bias: 0.2f64.to_radians(),
            init_sigma_p0: 50.0,
            level_window_s: 1.0,
            max_imu_gap_s: 1.0,
            max_step_s: 0.05,
            cov_dt_s: 0.01,
            // The project's model of the thesis receiver, as the `eskf`'s correlated
            // GNSS error (`gnss_gm_h_sd`, `gnss_gm_v_sd`).
            gnss_corr_sd_ne: 1.4,
            gnss_corr_sd_d: 2.8,
            // As the `eskf`'s `att_floor_deg` and `imu_scale_sd` (EQUATIONS.md §17).
            att_floor: 1f64.to_radians(),
            imu_scale_sd: 0.01,
            // The thesis unit's FXOS8700 uncalibrated: bias ≤ 0.09 m/s² (sensor model).
            accel_bias_sd: 0.1,
        }
    }
}

/// Names, documentation order, of [`ThesisParams`] fields exposed through
/// [`Estimator::params`]. Angles are in degrees there (`_deg`, `_deg_s`).
const PARAM_NAMES: &[&str] = &[
    "sigma_accel",
    "sigma_gyro",
    "sigma_gyro_bias",
    "sigma_p0",
    "r_pos_ne",
    "r_pos_d",
    "r_vel_ne",
    "r_vel_d",
    "r_heading_deg",
    "r_baro",
    "use_receiver_accuracy",
    "heading_speed_min",
    "use_baro",
    "use_heading",
    "gating",
    "gnss_delay_comp",
    "gnss_delay_s",
    "gnss_delay_auto",
    "gnss_delay_sd_s",
    "gate_sigma",
    "init_sigma_att_deg",
    "init_sigma_yaw_deg",
    "init_sigma_vel",
    "init_sigma_bias_deg_s",
    "init_sigma_p0",
    "level_window_s",
    "max_imu_gap_s",
    "max_step_s",
    "cov_dt_s",
    "gnss_corr_sd_ne",
    "gnss_corr_sd_d",
    "att_floor_deg",
    "imu_scale_sd",
    "accel_bias_sd",
];

/// Longest wait of the start for a fix with a velocity (one derived from the positions
/// when the receiver reports none), µs.
const NO_VEL_START_WAIT_US: u64 = 3_000_000;

/// Time constant of the low-passed NED acceleration of the latency compensation, s (the
/// `eskf`'s: a first-order low-pass lags by `τ`, the mean over a typical latency `2τ` by
/// as much).
const LATENCY_ACCEL_TAU_S: f64 = 0.1;
/// Recency window of the "… in the last second" flags, µs.
const RECENT_US: u64 = 1_000_000;
/// Without a GNSS fusion for this long the solution is dead reckoning, µs.
const DR_US: u64 = 2_000_000;
/// Largest |pitch| the Euler-angle state may reach before the filter declares divergence
/// (89.5°): `sec θ` in (25) is singular at 90°.
const MAX_PITCH_RAD: f64 = 1.562_069_680_534_925_5;
/// A time stamp this far behind the last one is a clock restart (re-initialise), µs.
const CLOCK_RESTART_US: u64 = 1_000_000;
/// Largest heading variance at which the specific force feeds the GNSS latency fit,
/// rad² (3° 1σ, as the eskf's).
const LATENCY_YAW_VAR: f64 =
    (3.0 * core::f64::consts::PI / 180.0) * (3.0 * core::f64::consts::PI / 180.0);

/// Largest mean rate per axis at a rest start, rad/s (8.6 °/s: raw MEMS gyro biases).
const REST_RATE_MAX_RAD_S: f64 = 0.15;
/// Largest |f̄| − g at a rest start, m/s² (raw accelerometer bias and scale error).
const REST_SPECIFIC_FORCE_TOL: f64 = crate::estimator::rest::SPECIFIC_FORCE_TOL_MPS2;

/// Accelerometer/gyro averages for the initial levelling.
#[derive(Debug, Clone, Copy, Default)]
struct Level {
    sum_f: Vector3<f64>,
    sum_w: Vector3<f64>,
    sum_f2: f64,
    n: u32,
    t0_us: u64,
    /// Mean specific force, mean rate, |f| standard deviation of the last full window.
    done: Option<(Vector3<f64>, Vector3<f64>, f64)>,
}

impl Level {
    fn add(&mut self, t_us: u64, f: &Vector3<f64>, w: &Vector3<f64>, window_us: u64) {
        if self.n == 0 {
            self.t0_us = t_us;
        }
        self.sum_f += f;
        self.sum_w += w;
        self.sum_f2 += f.norm_squared();
        self.n += 1;
        if t_us.saturating_sub(self.t0_us) >= window_us && self.n >= 5 {
            self.done = Some(self.mean());
            let done = self.done;
            *self = Level::default();
            self.done = done;
        }
    }
    fn mean(&self) -> (Vector3<f64>, Vector3<f64>, f64) {
        let n = f64::from(self.n.max(1));
        let mf = self.sum_f / n;
        let var = (self.sum_f2 / n - mf.norm_squared()).max(0.0);
        (mf, self.sum_w / n, var.sqrt())
    }
    /// The last full window, else the partial one if it has enough samples.
    fn estimate(&self) -> Option<(Vector3<f64>, Vector3<f64>, f64)> {
        self.done.or_else(|| (self.n >= 5).then(|| self.mean()))
    }
}

/// A covariance interval (I-19): the state at its start and the integrals of the input
/// over it.
#[derive(Debug, Clone, Copy)]
struct CovInterval {
    x0: StateVec,
    /// The attitude terms of `x0`, from the state step of the interval's first sample.
    at0: AttitudeTerms,
    /// `∫ f dt`, m/s.
    int_f: Vector3<f64>,
    /// `∫ ω dt`, rad.
    int_w: Vector3<f64>,
    /// Length, s.
    dt: f64,
}

/// Result of one measurement fusion.
#[derive(Debug, Clone, Copy)]
struct Fusion {
    ratio: f32,
    applied: bool,
}

/// The thesis EKF (variant name `thesis`).
#[derive(Debug, Clone)]
pub struct ThesisEkf {
    id: Name,
    prm: ThesisParams,
    running: bool,
    x: StateVec,
    p: StateMat,
    ned: Option<LocalNed>,
    /// `h₀` of thesis (26): MSL height of the origin, m.
    h0_msl: f64,
    /// Local gravity at the origin, m/s².
    g: f64,
    heading_aligned: bool,
    p0_valid: bool,
    /// Static initial alignment (rest detected during levelling).
    static_init: bool,
    /// Standard deviation of |f| over the levelling window, m/s².
    level_f_std: f64,
    /// `| |f̄| − g |` of a rest start (the accelerometer's error rest shows), m/s²; 0
    /// after an in-motion start (I-22).
    level_f_err: f64,
    last_imu_us: Option<u64>,
    /// `u_{k−1}`: specific force, rate.
    last_u: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Kinematic NED acceleration `C_bⁿ f + g`, low-passed over [`LATENCY_ACCEL_TAU_S`]
    /// (the latency compensation's `a`), m/s².
    accel_n_lp: Option<Vector3<f64>>,
    /// The covariance interval not yet propagated (I-19).
    cov: Option<CovInterval>,
    t_us: u64,
    level: Level,
    last_gnss_us: Option<u64>,
    /// On-line GNSS latency fit (`gnss_delay_auto`).
    latency: crate::latency::LatencyFit,
    /// 1σ of the error of the latency applied, s (`LatencyFit::error_sd`, at the last
    /// fix; I-23).
    latency_err_sd_s: f64,
    /// The fitted latency applied (`gnss_delay_auto`), s; `None` before the fit decided.
    latency_applied_s: Option<f64>,
    /// Velocity from the positions for receivers that report none.
    vel_from_pos: VelocityFromPositions,
    /// First fix seen while not running (the start's wait for a velocity from the
    /// positions when the receiver reports none).
    first_fix_no_vel_us: Option<u64>,
    /// Lag of the fix being fused's derived velocity, s (0: the receiver's own).
    gnss_vel_lag_s: f64,
    last_baro_us: Option<u64>,
    last_baro_pa: Option<f64>,
    t_gnss_fused: Option<u64>,
    t_baro_fused: Option<u64>,
    t_heading_fused: Option<u64>,
    t_bad_input: Option<u64>,
    t_reinit: Option<u64>,
    t_clip: Option<u64>,
    t_rejected_gnss: Option<u64>,
    ratios: TestRatios,
    t_ratio: [Option<u64>; 4],
    resets: ResetCounters,
    rejected: u32,
    /// Numerically failed updates (singular innovation covariance).
    failed_updates: u32,
    /// GNSS use and refusals by reason.
    gnss_report: GnssReport,
    /// The receiver's slowly varying error (N/E, D 1σ) as of the last fused position
    /// (I-20), m.
    gnss_corr: Option<(f64, f64)>,
    /// The low-passed body rate of the unmodelled attitude σ (I-21).
    unmodelled_att: crate::estimator::UnmodelledAttitude,
}

fn recent(t: Option<u64>, now: u64, win: u64) -> bool {
    t.is_some_and(|t| now.saturating_sub(t) <= win)
}

fn name_or_default(s: &str) -> Name {
    common::msg::name(s).unwrap_or_else(|| {
        let mut n = Name::new();
        for c in s.chars() {
            if n.push(c).is_err() {
                break;
            }
        }
        n
    })
}

impl ThesisEkf {
    /// A new, uninitialised filter with the default parameters.
    pub fn new(id: &str) -> Self {
        Self::with_params(id, ThesisParams::default())
    }

    /// A new, uninitialised filter with the given parameters.
    pub fn with_params(id: &str, prm: ThesisParams) -> Self {
        Self {
            id: name_or_default(id),
            prm,
            running: false,
            x: StateVec::zeros(),
            p: StateMat::identity(),
            ned: None,
            h0_msl: 0.0,
            g: geo::STANDARD_GRAVITY,
            heading_aligned: false,
            p0_valid: false,
            static_init: false,
            level_f_std: 0.0,
            level_f_err: 0.0,
            last_imu_us: None,
            last_u: None,
            accel_n_lp: None,
            cov: None,
            t_us: 0,
            level: Level::default(),
            last_gnss_us: None,
            latency: crate::latency::LatencyFit::online(),
            latency_err_sd_s: prm.gnss_delay_sd_s,
            latency_applied_s: None,
            vel_from_pos: Default::default(),
            gnss_vel_lag_s: 0.0,
            first_fix_no_vel_us: None,
            last_baro_us: None,
            last_baro_pa: None,
            t_gnss_fused: None,
            t_baro_fused: None,
            t_heading_fused: None,
            t_bad_input: None,
            t_reinit: None,
            t_clip: None,
            t_rejected_gnss: None,
            ratios: TestRatios::default(),
            t_ratio: [None; 4],
            resets: ResetCounters::default(),
            rejected: 0,
            gnss_report: GnssReport::default(),
            gnss_corr: None,
            unmodelled_att: Default::default(),
            failed_updates: 0,
        }
    }

    /// Current parameters.
    pub fn parameters(&self) -> &ThesisParams {
        &self.prm
    }

    /// The raw 13-state vector (thesis (22)), or `None` before initialisation.
    pub fn state_vector(&self) -> Option<[f64; NX]> {
        self.running.then(|| self.x.into())
    }

    /// The diagonal of the state covariance `P` (thesis (12)), or `None` before
    /// initialisation.
    pub fn covariance_diagonal(&self) -> Option<[f64; NX]> {
        self.running.then(|| self.p.diagonal().into())
    }

    /// Whether the initial levelling found the vehicle at rest (then the mean rate
    /// initialised the gyro biases), and the spread of |f| in that window (m/s²).
    pub fn initial_alignment(&self) -> Option<(bool, f64)> {
        self.running.then_some((self.static_init, self.level_f_std))
    }

    /// True once the heading has been aligned from the GNSS course.
    pub fn heading_aligned(&self) -> bool {
        self.heading_aligned
    }

    /// Measurement updates skipped because the innovation covariance was not positive
    /// definite.
    pub fn failed_updates(&self) -> u32 {
        self.failed_updates
    }

    fn reject(&mut self, e: InputError) -> Result<(), InputError> {
        self.rejected = self.rejected.saturating_add(1);
        self.t_bad_input = Some(self.t_us);
        Err(e)
    }

    fn advance_clock(&mut self, t: u64) {
        self.t_us = self.t_us.max(t);
    }

    /// Drop the solution; the next valid GNSS fix initialises again.
    fn reinitialise(&mut self) {
        let was = self.running || self.last_imu_us.is_some();
        self.running = false;
        self.heading_aligned = false;
        self.first_fix_no_vel_us = None;
        self.latency.restart();
        self.p0_valid = false;
        self.ned = None;
        self.last_imu_us = None;
        self.last_u = None;
        self.accel_n_lp = None;
        self.cov = None;
        self.level = Level::default();
        self.x = StateVec::zeros();
        self.p = StateMat::identity();
        if was {
            self.resets.reinit = self.resets.reinit.saturating_add(1);
            self.t_reinit = Some(self.t_us);
        }
    }

    /// `(q_a, q_ω, q_b, q_p0)`: the diagonal of the thesis' `Q` (ch. 5.1, I-4).
    fn q_diag(&self) -> (f64, f64, f64, f64) {
        (
            self.prm.sigma_accel.powi(2),
            self.prm.sigma_gyro.powi(2),
            self.prm.sigma_gyro_bias.powi(2),
            self.prm.sigma_p0.powi(2),
        )
    }

    /// One Euler time step of length `ts` with the held input `u_{k−1}`.
    ///
    /// The covariance step is (9) with (30)–(32) exactly, evaluated by blocks: `F_k = I + Φ`
    /// with `Φ = A T_s` non-zero only in rows 0–8 × columns 3–11 ([`model::Linearisation`]),
    /// so `F P Fᵀ` is two sparse 9-row products instead of two dense 13 × 13 ones, and
    /// `G Q Gᵀ` is formed once from the blocks of `G` (see `EQUATIONS-thesis.md`,
    /// "Evaluation"). No allocation.
    fn predict(&mut self, ts: f64, f_b: &Vector3<f64>, w_b: &Vector3<f64>) {
        // (25), (30), (31) at x_{k−1}, u_{k−1}.
        let lin = Linearisation::new(&self.x, f_b, w_b, self.g);
        self.advance_state(ts, &lin.xdot);
        self.propagate_cov(ts, &lin);
    }

    /// (28)–(29): `x_k = x_{k−1} + f(x_{k−1}, u_{k−1}) T_s` with `xdot = f(x_{k−1},
    /// u_{k−1})` (the bias and p₀ rows of f are zero), angles wrapped.
    fn advance_state(&mut self, ts: f64, xdot: &SVector<f64, NA>) {
        for i in 0..NA {
            self.x[i] += xdot[i] * ts;
        }
        self.x[I_ATT] = wrap_angle(self.x[I_ATT]);
        self.x[I_YAW] = wrap_angle(self.x[I_YAW]);
    }

    /// `dt` split into equal Euler sub-steps of at most `max_step_s` (I-9): their number
    /// and length.
    fn substeps(&self, dt: f64) -> (u32, f64) {
        let n = (dt / self.prm.max_step_s.max(1e-4)).ceil().max(1.0) as u32;
        (n, dt / f64::from(n))
    }

    /// One IMU interval of length `dt` with the held input `(f, w)`: state and covariance
    /// with every sample when `cov_dt_s` is 0, else the state now and the covariance when
    /// the interval reaches `cov_dt_s` (I-19). Returns whether `P` was propagated.
    fn step(&mut self, dt: f64, f: &Vector3<f64>, w: &Vector3<f64>) -> bool {
        // (28) with the held input u_{k−1} over [t_{k−1}, t_k].
        let (n, ts) = self.substeps(dt);
        if self.prm.cov_dt_s <= 0.0 {
            for _ in 0..n {
                self.predict(ts, f, w);
            }
            return true;
        }
        let mut flushed = false;
        for _ in 0..n {
            // The sines and cosines of the state, for f (25) now and, if this sample opens
            // a covariance interval, for its linearisation at the same state later.
            let at = AttitudeTerms::of_state(&self.x);
            let c = self.cov.get_or_insert_with(|| CovInterval {
                x0: self.x,
                at0: at,
                int_f: Vector3::zeros(),
                int_w: Vector3::zeros(),
                dt: 0.0,
            });
            c.int_f += f * ts;
            c.int_w += w * ts;
            c.dt += ts;
            let due = c.dt >= self.prm.cov_dt_s * (1.0 - 1e-6);
            let xdot = model::state_rate_at(&at, &self.x, f, w, self.g);
            self.advance_state(ts, &xdot);
            if due {
                flushed |= self.flush_cov();
            }
        }
        flushed
    }

    /// Propagate the covariance over the pending interval (I-19): (9) with (30)–(32)
    /// linearised at the interval's first state and its mean input, `T_s` its length
    /// (in sub-steps of at most `max_step_s`). Returns whether `P` was propagated.
    fn flush_cov(&mut self) -> bool {
        let Some(c) = self.cov.take() else {
            return false;
        };
        if c.dt.is_nan() || c.dt <= 0.0 {
            return false;
        }
        let (f, w) = (c.int_f / c.dt, c.int_w / c.dt);
        let lin = Linearisation::at(&c.at0, &c.x0, &f, &w, self.g);
        let (n, ts) = self.substeps(c.dt);
        for _ in 0..n {
            self.propagate_cov(ts, &lin);
        }
        true
    }

    /// The covariance part of [`Self::predict`]: (9) with (30)–(32) at `lin`, evaluated by
    /// blocks over the non-zero entries of `Φ` (see `EQUATIONS-thesis.md`, "Evaluation").
    ///
    /// With `F_k = I + Φ`, `Φ = A T_s` non-zero only in rows 0–8 × columns 3–11 (the
    /// entries [`model::A_ROW_COLS`]) and `W = G_k Q G_kᵀ` ([`Linearisation::gqgt`]):
    ///
    /// 1. `M = F_k P + T_s W` on rows 0–8: row `i` is row `i` of `P` plus
    ///    `Σ_k Φ[i, k] P[3 + k, :]` (rows of the symmetric `P` are its contiguous columns),
    ///    plus `T_s W[i, :]`;
    /// 2. `X = M F_kᵀ` on the 9 × 9 block: `X[i, j] = M[i, j] + Σ_k Φ[j, k] M[i, 3 + k]`
    ///    `= (F P Fᵀ + T_s W + T_s W Φᵀ)[i, j]`; its symmetric part `(X + Xᵀ)/2` is
    ///    `F P Fᵀ + T_s W + ½ T_s (W Φᵀ + Φ W)`, which is (9) with (32) there;
    /// 3. columns 9–12 of rows 0–8: `(F P Fᵀ)[i, c] = M[i, c]` (`F`'s rows 9–12 are those
    ///    of `I`) plus `½ T_s (Φ W)[i, c] = ½ T_s q_b Φ[i, c − 3]` on the bias columns;
    ///    rows 9–12 are their transpose;
    /// 4. rows and columns 9–12: `P` plus `T_s W` (its diagonal `q_b`, `q_p0`).
    ///
    /// `P` stays exactly symmetric. No allocation.
    fn propagate_cov(&mut self, ts: f64, lin: &Linearisation) {
        // (30): F_k = ∂f_k/∂x with f_k = x + f T_s (28)  →  F_k = I + A T_s = I + Φ;
        // phi[k][i] = Φ[i, 3 + k].
        let phi = (lin.a * ts).data.0;
        // (31)–(32): W = G_k Q G_kᵀ, once per step.
        let (qa, qw, qb, qp0) = self.q_diag();
        let w = lin.gqgt(qa, qw, qb, qp0);
        // p[c][r] = P[r, c] = P[c, r].
        let p = &mut self.p.data.0;
        // 1. M = F P + T_s W on rows 0–8 (m[i][c] = M[i, c]); W is non-zero in rows 0–8
        //    only on the velocity/attitude block.
        let mut m = f_p(p, &phi);
        for r in 0..3 {
            for c in 0..3 {
                m[I_VEL + r][I_VEL + c] += ts * w.vv[(r, c)];
                m[I_VEL + r][I_ATT + c] += ts * w.va[(r, c)];
                m[I_ATT + r][I_VEL + c] += ts * w.va[(c, r)];
                m[I_ATT + r][I_ATT + c] += ts * w.aa[(r, c)];
            }
        }
        // 2. X = M Fᵀ on the 9 × 9 block (x[i][j] = X[i, j]); P⁻ there is its symmetric
        //    part.
        let x = m_ft(&m, &phi);
        for j in 0..NA {
            for i in 0..j {
                let v = (x[j][i] + x[i][j]) * 0.5;
                p[j][i] = v;
                p[i][j] = v;
            }
            p[j][j] = x[j][j];
        }
        // 3. Rows 0–8 × columns 9–12: M plus ½ T_s Φ W (q_b Φ[:, c − 3] on the bias
        //    columns), and their transpose.
        let half = 0.5 * ts;
        for (i, mi) in m.iter().enumerate() {
            for k in 0..3 {
                let c = I_BIAS + k;
                let v = mi[c] + half * (phi[c - A_COL0][i] * w.q_b);
                p[c][i] = v;
                p[i][c] = v;
            }
            p[I_P0][i] = mi[I_P0];
            p[i][I_P0] = mi[I_P0];
        }
        // 4. Rows and columns 9–12: P plus T_s W (its diagonal).
        for k in 0..3 {
            p[I_BIAS + k][I_BIAS + k] += ts * w.q_b;
        }
        p[I_P0][I_P0] += ts * w.q_p0;
    }

    /// Keep the angles wrapped.
    fn wrap_angles(&mut self) {
        self.x[I_ATT] = wrap_angle(self.x[I_ATT]);
        self.x[I_YAW] = wrap_angle(self.x[I_YAW]);
    }

    /// Divergence check: finite, inside physical bounds, away from the Euler-angle
    /// singularity at θ = ±90° (interpretation I-14).
    fn healthy(&self) -> bool {
        self.state_healthy() && self.cov_healthy()
    }

    /// The part of [`Self::healthy`] that depends on the state only.
    fn state_healthy(&self) -> bool {
        let x = &self.x.data.0[0];
        all_finite(x)
            && below(&x[I_POS..I_POS + 3], 1.0e7)
            && below(&x[I_VEL..I_VEL + 3], 1.0e3)
            && x[I_ATT + 1].abs() < MAX_PITCH_RAD
            && below(&x[I_BIAS..I_BIAS + 3], 1.0)
            && (!self.p0_valid || (x[I_P0] > 10_000.0 && x[I_P0] < 200_000.0))
    }

    /// The part of [`Self::healthy`] that depends on `P` only.
    fn cov_healthy(&self) -> bool {
        let d: [f64; NX] = core::array::from_fn(|i| self.p[(i, i)]);
        all_finite(self.p.as_slice())
            && d.iter().all(|v| *v >= 0.0)
            && below(&d[I_POS..I_POS + 3], 1.0e10)
            && below(&d[I_VEL..I_VEL + 3], 1.0e6)
            && below(&d[I_ATT..I_ATT + 3], 100.0)
    }

    /// Data step (10)–(12) for one measurement group with diagonal `R`.
    ///
    /// Returns the group's test ratio `max_i ν_i² / (gate² S_ii)`.
    /// `P` is updated in Joseph form, algebraically equal to (12) (interpretation I-8),
    /// evaluated as `P − K Bᵀ − B Kᵀ + K S Kᵀ` with `B = P Hᵀ` (the exact expansion of
    /// `(I − KH) P (I − KH)ᵀ + K R Kᵀ` for any gain `K`, also the one with the ψ row
    /// zeroed): a symmetric rank-M update, evaluated on the upper triangle and mirrored,
    /// instead of two dense 13 × 13 products. `B` runs over the columns of `H` that are not
    /// zero (one to six of the 13 for the thesis' measurements). No allocation.
    fn fuse<const M: usize>(
        &mut self,
        nu: SVector<f64, M>,
        h: SMatrix<f64, M, NX>,
        r: SVector<f64, M>,
    ) -> Fusion {
        // B = P Hᵀ (column c of H adds P[:, c] H[:, c]ᵀ); S = H P Hᵀ + R = H B + R.
        let b = p_ht(&self.p, &h);
        let mut s = SMatrix::<f64, M, M>::from_diagonal(&r);
        for (hc, c) in h.data.0.iter().zip(0..NX) {
            for (r1, hv) in hc.iter().enumerate() {
                if *hv != 0.0 {
                    for r2 in 0..M {
                        s[(r1, r2)] += hv * b[(c, r2)];
                    }
                }
            }
        }
        let gate2 = self.prm.gate_sigma.max(1e-3).powi(2);
        let mut ratio = 0.0f64;
        for i in 0..M {
            let si = s[(i, i)];
            if si > 0.0 {
                ratio = ratio.max(nu[i] * nu[i] / (gate2 * si));
            }
        }
        let ratio32 = if ratio.is_finite() {
            ratio as f32
        } else {
            f32::MAX
        };
        if self.prm.gating && ratio > 1.0 {
            return Fusion {
                ratio: ratio32,
                applied: false,
            };
        }
        let Some(chol) = s.cholesky() else {
            self.failed_updates = self.failed_updates.saturating_add(1);
            return Fusion {
                ratio: ratio32,
                applied: false,
            };
        };
        // (10): K = P Hᵀ (H P Hᵀ + R)⁻¹ = B S⁻¹, S⁻¹ from the Cholesky factor.
        let s_inv = chol.inverse();
        let mut k = SMatrix::<f64, NX, M>::zeros();
        for c in 0..M {
            for r2 in 0..M {
                let f = s_inv[(r2, c)];
                for (kv, bv) in k.data.0[c].iter_mut().zip(&b.data.0[r2]) {
                    *kv += bv * f;
                }
            }
        }
        if !self.heading_aligned {
            // Yaw is not observable before the course alignment (I-6).
            for kc in k.data.0.iter_mut() {
                kc[I_YAW] = 0.0;
            }
        }
        // (11): x̂ = x̂⁻ + K (z − h(x̂⁻)).
        for (kc, n) in k.data.0.iter().zip(nu.iter()) {
            for (xv, kv) in self.x.data.0[0].iter_mut().zip(kc) {
                *xv += kv * n;
            }
        }
        self.wrap_angles();
        // (12) in Joseph form, expanded: P + (K S − B) Kᵀ − K Bᵀ.
        let mut d = -b;
        for c in 0..M {
            for r2 in 0..M {
                let f = s[(r2, c)];
                for (dv, kv) in d.data.0[c].iter_mut().zip(&k.data.0[r2]) {
                    *dv += kv * f;
                }
            }
        }
        joseph_update(&mut self.p, &d, &k, &b);
        Fusion {
            ratio: ratio32,
            applied: true,
        }
    }

    fn set_ratio(&mut self, idx: usize, r: f32) {
        match idx {
            0 => self.ratios.gnss_pos = Some(r),
            1 => self.ratios.gnss_vel = Some(r),
            2 => self.ratios.height = Some(r),
            _ => self.ratios.heading = Some(r),
        }
        self.t_ratio[idx] = Some(self.t_us);
    }

    /// Start the filter at a GNSS fix ("the filter starts once GNSS gives the initial
    /// position", chapter 3 / Fig. 38), with roll and pitch from levelling.
    fn initialise(&mut self, fix: &GnssFix) -> bool {
        let Some((mf, mw, f_std)) = self.level.estimate() else {
            return false;
        };
        let fn_ = mf.norm();
        if fn_.is_nan() || fn_ <= 1.0 {
            return false;
        }
        let ned = LocalNed::new(fix.lat_deg, fix.lon_deg, fix.height_ellipsoid_m);
        self.cov = None;
        self.h0_msl = fix.height_msl_m.unwrap_or(fix.height_ellipsoid_m);
        self.g = geo::normal_gravity(geo::deg2rad(fix.lat_deg), fix.height_ellipsoid_m);
        // Levelling: at rest f_b = C_nᵇ [0, 0, −g]ᵀ = [g sθ, −g sφ cθ, −g cφ cθ]ᵀ.
        let phi = (-mf.y).atan2(-mf.z);
        let theta = mf.x.atan2((mf.y * mf.y + mf.z * mf.z).sqrt());
        // A fix without `vd` still gives the horizontal velocity (the vertical starts at
        // 0 within `init_sigma_vel`): before, such a fix started the filter at zero
        // velocity and never at rest.
        let v_fix = fix_vel_ned(fix, 0.0);
        let mut v_ned = v_fix.unwrap_or_else(Vector3::zeros);
        // At rest: GNSS speed near zero, |f̄| ≈ g and a mean rate a raw gyro's bias can
        // explain. Engine vibration is zero-mean, so the spread of |f| is reported but not
        // required to be small. The limits allow raw consumer MEMS (gyro biases to 5 °/s
        // per axis, accelerometer bias and scale to 0.7 m/s² on |f|): with 0.05 rad/s on
        // the rate's norm and 0.5 m/s² a unit with a +3 °/s bias (norm 0.09 rad/s) never
        // started at rest, its bias stayed unestimated and its tilt drifted.
        // A velocity from the positions (`gnss_vel_lag_s` > 0) is good to its `sacc` only
        // (0.3–1 m/s per axis): at rest its norm reads up to 3σ (99 %; the consumer
        // circuit's first one read 2.18 m/s at σ 0.71 m/s), and the IMU still has to
        // show rest.
        let derived_sd = if self.gnss_vel_lag_s > 0.0 {
            fix.sacc_mps.unwrap_or(0.0)
        } else {
            0.0
        };
        let gnss_static =
            v_fix.is_some_and(|v| v.norm() < crate::estimator::rest::SPEED_MPS + 3.0 * derived_sd);
        self.static_init = gnss_static
            && (fn_ - self.g).abs() < REST_SPECIFIC_FORCE_TOL
            && mw.amax() < REST_RATE_MAX_RAD_S;
        // At rest the velocity is zero: a derived one only confirmed it within its noise.
        if self.static_init && derived_sd > 0.0 {
            v_ned = Vector3::zeros();
        }
        self.level_f_std = f_std;
        self.level_f_err = if self.static_init {
            (fn_ - self.g).abs()
        } else {
            0.0
        };
        let mut x = StateVec::zeros();
        x[I_ATT] = phi;
        x[I_ATT + 1] = theta;
        let (course, speed) = course_and_speed(fix);
        let aligned = self.prm.use_heading && speed > self.prm.heading_speed_min;
        if let (true, Some(c)) = (aligned, course) {
            x[I_YAW] = c;
        }
        let c_nb = dcm_bn(phi, theta, x[I_YAW]).transpose();
        x.fixed_rows_mut::<3>(I_VEL).copy_from(&(c_nb * v_ned));
        if self.static_init {
            // At rest the mean rate is the gyro bias (earth rate ≪ MEMS bias).
            x.fixed_rows_mut::<3>(I_BIAS).copy_from(&mw);
        }
        let mut p = StateMat::zeros();
        let (rpn, rpd, _, _) = self.gnss_r(fix);
        let d = [
            rpn * rpn,
            rpn * rpn,
            rpd * rpd,
            self.prm.init_sigma_vel.powi(2),
            self.prm.init_sigma_vel.powi(2),
            self.prm.init_sigma_vel.powi(2),
            self.prm.init_sigma_att.powi(2),
            self.prm.init_sigma_att.powi(2),
            // Unaligned: ψ is held (zero gain, I-6) and treated as known in the updates
            // so that the velocity states still follow the GNSS; σ_ψ is reported as 180°.
            self.prm.init_sigma_yaw.powi(2),
            self.prm.init_sigma_bias.powi(2),
            self.prm.init_sigma_bias.powi(2),
            self.prm.init_sigma_bias.powi(2),
            self.prm.init_sigma_p0.powi(2),
        ];
        for (i, v) in d.iter().enumerate() {
            p[(i, i)] = *v;
        }
        self.x = x;
        self.p = p;
        self.ned = Some(ned);
        self.heading_aligned = aligned && course.is_some();
        self.running = true;
        self.p0_valid = false;
        if let (true, Some(ph)) = (self.prm.use_baro, self.last_baro_pa) {
            self.init_p0(ph);
        }
        self.t_gnss_fused = Some(self.t_us);
        true
    }

    /// (35): p₀ = p_h / (1 − k₁ h_msl)^{k₂} at the current height.
    fn init_p0(&mut self, ph: f64) {
        let h_msl = self.h0_msl - self.x[I_POS + 2];
        if let Some(p0) = p0_from(ph, h_msl) {
            self.x[I_P0] = p0;
            self.p.row_mut(I_P0).fill(0.0);
            self.p.column_mut(I_P0).fill(0.0);
            self.p[(I_P0, I_P0)] = self.prm.init_sigma_p0.powi(2);
            self.p0_valid = true;
        }
    }

    /// `(σ_pNE, σ_pD, σ_vNE, σ_vD)` for a fix.
    fn gnss_r(&self, fix: &GnssFix) -> (f64, f64, f64, f64) {
        let p = &self.prm;
        if p.use_receiver_accuracy {
            (
                fix.hacc_m.map_or(p.r_pos_ne, |a| a.max(p.r_pos_ne)),
                fix.vacc_m.map_or(p.r_pos_d, |a| a.max(p.r_pos_d)),
                fix.sacc_mps.map_or(p.r_vel_ne, |a| a.max(p.r_vel_ne)),
                fix.sacc_mps.map_or(p.r_vel_d, |a| a.max(p.r_vel_d)),
            )
        } else {
            (p.r_pos_ne, p.r_pos_d, p.r_vel_ne, p.r_vel_d)
        }
    }

    /// First epoch above the course speed: set ψ to the course, keeping the NED
    /// velocity (interpretation I-6): the receiver's, with the filter's vertical velocity
    /// when the fix has none. (The filter's own NE velocity is not the one to keep: while
    /// ψ was unknown the prediction turned the take-off acceleration by ψ's error, and
    /// re-resolving that lagging velocity with the new ψ left a sideways body velocity the
    /// next updates read as a heading error — 12.6° on the circuit without `vd`.)
    fn align_heading(&mut self, course: f64, fix: &GnssFix) {
        let own = vel_ned(&self.x);
        let v_n = fix_vel_ned(fix, own.z).unwrap_or(own);
        self.x[I_YAW] = course;
        let c_nb = dcm_bn(self.x[I_ATT], self.x[I_ATT + 1], course).transpose();
        self.x.fixed_rows_mut::<3>(I_VEL).copy_from(&(c_nb * v_n));
        for i in [I_YAW, I_VEL, I_VEL + 1, I_VEL + 2] {
            self.p.row_mut(i).fill(0.0);
            self.p.column_mut(i).fill(0.0);
        }
        self.p[(I_YAW, I_YAW)] = self.prm.init_sigma_yaw.powi(2);
        let sv = self.prm.r_vel_ne.max(0.1).powi(2);
        for i in 0..3 {
            self.p[(I_VEL + i, I_VEL + i)] = sv;
        }
        self.heading_aligned = true;
        // Resolved with the old heading: start the mean again.
        self.accel_n_lp = None;
        self.resets.attitude = self.resets.attitude.saturating_add(1);
    }

    /// The GNSS latency applied to the fixes, s: with `gnss_delay_auto`, the on-line
    /// fit once observable (the whole latency from the stamps, so it replaces
    /// `gnss_delay_s`; below 20 ms, none), else `gnss_delay_s`; at most
    /// `latency::MAX_APPLIED_S`.
    fn fitted_latency(&self) -> f64 {
        let l = match (self.prm.gnss_delay_auto, self.latency_applied_s) {
            (true, Some(l)) => l,
            _ => self.prm.gnss_delay_s,
        };
        l.min(crate::latency::MAX_APPLIED_S)
    }

    /// With `gnss_delay_auto`, apply the fit's latency whenever it decides (below 20 ms:
    /// none), and hold it while it does not: an estimate that stops agreeing from window
    /// to window (a window 10 ms off the last) does not drop it back to `gnss_delay_s`.
    fn update_latency(&mut self) {
        if let (true, Some(l)) = (self.prm.gnss_delay_auto, self.latency.estimate_nonzero()) {
            self.latency_applied_s = Some(if l >= 0.02 { l } else { 0.0 });
        }
    }

    fn fuse_gnss(&mut self, fix: &GnssFix) {
        // The data step needs P⁻ at the state's time (I-19).
        self.flush_cov();
        let Some(ned) = self.ned else { return };
        let (rpn, rpd, rvn, rvd) = self.gnss_r(fix);
        let mut any = false;
        let mut rejected = false;
        // Position: h = [p_N, p_E, p_D] (26), H = [I 0 …] (33).
        let z = ned.to_ned(fix.lat_deg, fix.lon_deg, fix.height_ellipsoid_m);
        // Optional latency compensation: Δt from the time of validity to now — from the
        // stamp (`gnss_delay_comp`) plus the fitted latency (`gnss_delay_auto`).
        let since_stamp = if self.prm.gnss_delay_comp {
            (self.t_us.saturating_sub(fix.t_us) as f64 * 1e-6).min(1.0)
        } else {
            0.0
        };
        let dt = since_stamp + self.fitted_latency();
        // Predicted position p − v Δt and its Jacobian [I, −Δt ∂(C_bⁿ v_b)/∂x]; without the
        // compensation (Δt = 0) p and [I 0 …].
        let mut pred = Vector3::new(self.x[I_POS], self.x[I_POS + 1], self.x[I_POS + 2]);
        let mut h = SMatrix::<f64, 3, NX>::zeros();
        if dt > 0.0 {
            pred -= vel_ned(&self.x) * dt;
            h = -h_vel_ned(&self.x) * dt;
        }
        let nu = SVector::<f64, 3>::new(z[0] - pred.x, z[1] - pred.y, z[2] - pred.z);
        for i in 0..3 {
            h[(i, I_POS + i)] = 1.0;
        }
        let r = SVector::<f64, 3>::new(rpn * rpn, rpn * rpn, rpd * rpd);
        // Position test ratio (max over N, E, D); also the height ratio without barometer.
        let fu = self.fuse(nu, h, r);
        any |= fu.applied;
        rejected |= !fu.applied && self.prm.gating;
        let pos_refused = !fu.applied;
        if fu.applied {
            self.gnss_corr = Some(crate::estimator::receiver_slow_error_sd(
                fix,
                self.prm.gnss_corr_sd_ne,
                self.prm.gnss_corr_sd_d,
            ));
        }
        self.set_ratio(0, fu.ratio);
        if !self.prm.use_baro || !self.p0_valid {
            self.set_ratio(2, fu.ratio);
        }
        // Velocity: h = C_bⁿ v_b (26), H from (33) with C_bⁿ inserted (ch. 5.2.1). A
        // velocity derived from the positions is valid `gnss_vel_lag_s` earlier still.
        let dt_v = dt + self.gnss_vel_lag_s;
        // NED acceleration C_bⁿ f_b + [0, 0, g], low-passed, for the latency compensation.
        let a_n = match (dt_v > 0.0, self.accel_n_lp) {
            (true, Some(a)) => a,
            _ => Vector3::zeros(),
        };
        let mut vel_refused = false;
        if let (Some(vn), Some(ve), None) = (fix.vel_n_mps, fix.vel_e_mps, fix.vel_d_mps) {
            // Vertical velocity unknown: the two horizontal rows of (26)/(33) only.
            let pred = vel_ned(&self.x) - a_n * dt_v;
            let nu = SVector::<f64, 2>::new(vn - pred.x, ve - pred.y);
            let hv = h_vel_ned(&self.x);
            let h = SMatrix::<f64, 2, NX>::from_fn(|i, j| hv[(i, j)]);
            let r = SVector::<f64, 2>::new(rvn * rvn, rvn * rvn);
            let fu = self.fuse(nu, h, r);
            any |= fu.applied;
            rejected |= !fu.applied && self.prm.gating;
            vel_refused = !fu.applied;
            self.set_ratio(1, fu.ratio);
        }
        if let Some(v) = fix.vel_ned_mps() {
            let pred = vel_ned(&self.x) - a_n * dt;
            let nu = SVector::<f64, 3>::new(v[0] - pred.x, v[1] - pred.y, v[2] - pred.z);
            let h = h_vel_ned(&self.x);
            let r = SVector::<f64, 3>::new(rvn * rvn, rvn * rvn, rvd * rvd);
            let fu = self.fuse(nu, h, r);
            any |= fu.applied;
            rejected |= !fu.applied && self.prm.gating;
            vel_refused = !fu.applied;
            self.set_ratio(1, fu.ratio);
        }
        // Heading from course above 8 m/s (ch. 5.2.1).
        let (course, speed) = course_and_speed(fix);
        if let (true, Some(c)) = (
            self.prm.use_heading && speed > self.prm.heading_speed_min,
            course,
        ) {
            if !self.heading_aligned {
                self.align_heading(c, fix);
            } else {
                let nu = SVector::<f64, 1>::new(wrap_pi(c - self.x[I_YAW]));
                let mut h = SMatrix::<f64, 1, NX>::zeros();
                h[(0, I_YAW)] = 1.0;
                let r = SVector::<f64, 1>::new(self.prm.r_heading.powi(2));
                let fu = self.fuse(nu, h, r);
                if fu.applied {
                    self.t_heading_fused = Some(self.t_us);
                }
                rejected |= !fu.applied && self.prm.gating;
                self.set_ratio(3, fu.ratio);
            }
        }
        if any {
            self.t_gnss_fused = Some(self.t_us);
            self.gnss_report.used += 1;
        }
        if pos_refused {
            self.gnss_report.refused.pos_gate += 1;
        } else if vel_refused {
            self.gnss_report.refused.vel_gate += 1;
        }
        if rejected {
            self.t_rejected_gnss = Some(self.t_us);
        }
    }

    fn fuse_baro(&mut self, ph: f64) {
        self.flush_cov();
        if !self.p0_valid {
            self.init_p0(ph);
            return;
        }
        // h = p₀ (1 − k₁(−p_D + h₀))^{k₂} (26); H row from (33).
        let Some((pred, d_pd, d_p0)) = baro_model(self.x[I_POS + 2], self.x[I_P0], self.h0_msl)
        else {
            return;
        };
        let nu = SVector::<f64, 1>::new(ph - pred);
        let mut h = SMatrix::<f64, 1, NX>::zeros();
        h[(0, I_POS + 2)] = d_pd;
        h[(0, I_P0)] = d_p0;
        let r = SVector::<f64, 1>::new(self.prm.r_baro.powi(2));
        let fu = self.fuse(nu, h, r);
        if fu.applied {
            self.t_baro_fused = Some(self.t_us);
        }
        self.set_ratio(2, fu.ratio);
    }

    /// The divergence check (I-14) after an input: of the state, and of `P` if it may
    /// have changed since the last check (`cov`). `P` changes only in a covariance step
    /// or a data step, so every non-finite value is still caught before it can be read.
    fn check_health(&mut self, cov: bool) {
        if !self.running {
            return;
        }
        let ok = if cov {
            self.healthy()
        } else {
            self.state_healthy()
        };
        if !ok {
            self.reinitialise();
        }
    }

    fn flags_and_status(&self) -> (NavFlags, SolutionStatus) {
        let now = self.t_us;
        let mut fl = NavFlags::default();
        fl.set(
            NavFlags::BAD_INPUT,
            recent(self.t_bad_input, now, RECENT_US),
        );
        fl.set(
            NavFlags::REINITIALISED,
            recent(self.t_reinit, now, RECENT_US),
        );
        fl.set(NavFlags::IMU_CLIPPING, recent(self.t_clip, now, RECENT_US));
        if !self.running {
            return (fl, SolutionStatus::Invalid);
        }
        let d = self.p.diagonal();
        let att_ok = d[I_ATT].sqrt() < 5f64.to_radians() && d[I_ATT + 1].sqrt() < 5f64.to_radians();
        let hdg_ok = self.heading_aligned && d[I_YAW].sqrt() < 10f64.to_radians();
        let pos_ok = (d[I_POS] + d[I_POS + 1]).sqrt() < 100.0;
        let hgt_ok = d[I_POS + 2].sqrt() < 50.0;
        let vel_ok = (d[I_VEL] + d[I_VEL + 1] + d[I_VEL + 2]).sqrt() < 5.0;
        fl.set(NavFlags::ATTITUDE_VALID, att_ok);
        fl.set(NavFlags::HEADING_VALID, hdg_ok);
        fl.set(NavFlags::VELOCITY_VALID, vel_ok);
        fl.set(NavFlags::POSITION_VALID, pos_ok);
        fl.set(NavFlags::HEIGHT_VALID, hgt_ok);
        fl.set(NavFlags::ALIGNED, self.heading_aligned);
        fl.set(
            NavFlags::GNSS_FUSED,
            recent(self.t_gnss_fused, now, RECENT_US),
        );
        fl.set(
            NavFlags::BARO_FUSED,
            recent(self.t_baro_fused, now, RECENT_US),
        );
        fl.set(NavFlags::HEADING_FROM_GNSS, self.heading_aligned);
        let dr = !recent(self.t_gnss_fused, now, DR_US);
        fl.set(NavFlags::DEAD_RECKONING, dr);
        fl.set(
            NavFlags::GNSS_REJECTED,
            recent(self.t_rejected_gnss, now, RECENT_US),
        );
        // Without a heading (before the first fix above 8 m/s) position, velocity and
        // attitude are still usable: `Degraded` with `HEADING_VALID` clear ("no heading
        // aiding"); `Aligning` only while even those are not yet usable.
        let usable = att_ok && pos_ok && vel_ok;
        let status = if !self.heading_aligned && !usable {
            SolutionStatus::Aligning
        } else if dr || !att_ok || !hdg_ok || !pos_ok || !vel_ok {
            SolutionStatus::Degraded
        } else {
            SolutionStatus::Valid
        };
        (fl, status)
    }

    fn param_value(&self, name: &str) -> Option<ParamValue> {
        let p = &self.prm;
        let f = ParamValue::F64;
        Some(match name {
            "sigma_accel" => f(p.sigma_accel),
            "sigma_gyro" => f(p.sigma_gyro),
            "sigma_gyro_bias" => f(p.sigma_gyro_bias),
            "sigma_p0" => f(p.sigma_p0),
            "r_pos_ne" => f(p.r_pos_ne),
            "r_pos_d" => f(p.r_pos_d),
            "r_vel_ne" => f(p.r_vel_ne),
            "r_vel_d" => f(p.r_vel_d),
            "r_heading_deg" => f(p.r_heading.to_degrees()),
            "r_baro" => f(p.r_baro),
            "use_receiver_accuracy" => ParamValue::Bool(p.use_receiver_accuracy),
            "heading_speed_min" => f(p.heading_speed_min),
            "use_baro" => ParamValue::Bool(p.use_baro),
            "use_heading" => ParamValue::Bool(p.use_heading),
            "gating" => ParamValue::Bool(p.gating),
            "gnss_delay_comp" => ParamValue::Bool(p.gnss_delay_comp),
            "gnss_delay_s" => f(p.gnss_delay_s),
            "gnss_delay_auto" => ParamValue::Bool(p.gnss_delay_auto),
            "gnss_delay_sd_s" => f(p.gnss_delay_sd_s),
            "gate_sigma" => f(p.gate_sigma),
            "init_sigma_att_deg" => f(p.init_sigma_att.to_degrees()),
            "init_sigma_yaw_deg" => f(p.init_sigma_yaw.to_degrees()),
            "init_sigma_vel" => f(p.init_sigma_vel),
            "init_sigma_bias_deg_s" => f(p.init_sigma_bias.to_degrees()),
            "init_sigma_p0" => f(p.init_sigma_p0),
            "level_window_s" => f(p.level_window_s),
            "max_imu_gap_s" => f(p.max_imu_gap_s),
            "max_step_s" => f(p.max_step_s),
            "cov_dt_s" => f(p.cov_dt_s),
            "gnss_corr_sd_ne" => f(p.gnss_corr_sd_ne),
            "gnss_corr_sd_d" => f(p.gnss_corr_sd_d),
            "att_floor_deg" => f(p.att_floor.to_degrees()),
            "imu_scale_sd" => f(p.imu_scale_sd),
            "accel_bias_sd" => f(p.accel_bias_sd),
            _ => return None,
        })
    }
}

/// A fix's NED velocity when it gives the horizontal one, its vertical velocity `vd_unknown`
/// when it gives none (m/s).
fn fix_vel_ned(fix: &GnssFix, vd_unknown: f64) -> Option<Vector3<f64>> {
    Some(Vector3::new(
        fix.vel_n_mps?,
        fix.vel_e_mps?,
        fix.vel_d_mps.unwrap_or(vd_unknown),
    ))
}

/// GNSS course (rad, from the velocity when the fix has no course) and horizontal speed.
fn course_and_speed(fix: &GnssFix) -> (Option<f64>, f64) {
    let speed = match (fix.ground_speed_mps, fix.vel_n_mps, fix.vel_e_mps) {
        (Some(s), _, _) => s,
        (None, Some(n), Some(e)) => n.hypot(e),
        _ => 0.0,
    };
    let course = match (fix.course_deg, fix.vel_n_mps, fix.vel_e_mps) {
        (Some(c), _, _) => Some(wrap_pi(c.to_radians())),
        (None, Some(n), Some(e)) => Some(e.atan2(n)),
        _ => None,
    };
    (course, speed)
}

/// For each column `k` of `Φ` (state column `3 + k`), the rows `lo..hi` that cover its
/// non-zero entries ([`model::A_ROW_COLS`] read by columns).
const PHI_COL_ROWS: [(usize, usize); NA] = {
    let mut out = [(NA, 0); NA];
    let mut i = 0;
    while i < NA {
        let cols = A_ROW_COLS[i];
        let mut n = 0;
        while n < cols.len() {
            let k = cols[n];
            if i < out[k].0 {
                out[k].0 = i;
            }
            if i + 1 > out[k].1 {
                out[k].1 = i + 1;
            }
            n += 1;
        }
        i += 1;
    }
    out
};

/// Row `i` of [`model::A_ROW_COLS`] as an array of its length `L` (checked when compiled),
/// so that the products over it are unrolled.
const fn row_cols<const L: usize>(i: usize) -> [usize; L] {
    let s = A_ROW_COLS[i];
    assert!(s.len() == L, "row length");
    let mut out = [0; L];
    let mut k = 0;
    while k < L {
        out[k] = s[k];
        k += 1;
    }
    out
}

/// Row `i` < 9 of `F P = (I + Φ) P` for the symmetric `P` (`p[c]` its column, equal to its
/// row, `c`) and `Φ` (`phi[k][i] = Φ[i, 3 + k]`) over the non-zero columns `cols` of row
/// `i` of `Φ`: row `i` of `P` plus `Σ_k Φ[i, k] P[3 + k, :]`.
#[inline(always)]
fn f_p_row<const L: usize>(
    p: &[[f64; NX]; NX],
    phi: &[[f64; NA]; NA],
    i: usize,
    cols: [usize; L],
) -> [f64; NX] {
    let mut row = p[i];
    for k in cols {
        let f = phi[k][i];
        for (r, v) in row.iter_mut().zip(&p[A_COL0 + k]) {
            *r += f * v;
        }
    }
    row
}

/// Rows 0–8 of `F P` (`m[i][c] = (F P)[i, c]`), by [`f_p_row`].
#[inline(always)]
fn f_p(p: &[[f64; NX]; NX], phi: &[[f64; NA]; NA]) -> [[f64; NX]; NA] {
    [
        f_p_row(p, phi, 0, const { row_cols::<6>(0) }),
        f_p_row(p, phi, 1, const { row_cols::<6>(1) }),
        f_p_row(p, phi, 2, const { row_cols::<5>(2) }),
        f_p_row(p, phi, 3, const { row_cols::<5>(3) }),
        f_p_row(p, phi, 4, const { row_cols::<6>(4) }),
        f_p_row(p, phi, 5, const { row_cols::<6>(5) }),
        f_p_row(p, phi, 6, const { row_cols::<5>(6) }),
        f_p_row(p, phi, 7, const { row_cols::<3>(7) }),
        f_p_row(p, phi, 8, const { row_cols::<4>(8) }),
    ]
}

/// `out[LO..HI] += s · col[LO..HI]` (fixed bounds, so that it is unrolled).
#[inline(always)]
fn axpy_rows<const LO: usize, const HI: usize>(out: &mut [f64; NA], col: &[f64; NA], s: f64) {
    for i in LO..HI {
        out[i] += col[i] * s;
    }
}

/// The 9 × 9 block of `M Fᵀ` by rows, for `M` by its rows 0–8 (`m[i][c] = M[i, c]`):
/// row `i` is `M[i, 0..9] + Φ M[i, 3..12]ᵀ`, each column `k` of `Φ` over its rows
/// [`PHI_COL_ROWS`].
#[inline(always)]
fn m_ft(m: &[[f64; NX]; NA], phi: &[[f64; NA]; NA]) -> [[f64; NA]; NA] {
    const R: [(usize, usize); NA] = PHI_COL_ROWS;
    let mut x = [[0.0; NA]; NA];
    for (xi, mi) in x.iter_mut().zip(m) {
        let mut o = [0.0; NA];
        o.copy_from_slice(&mi[..NA]);
        let s = &mi[A_COL0..];
        axpy_rows::<{ R[0].0 }, { R[0].1 }>(&mut o, &phi[0], s[0]);
        axpy_rows::<{ R[1].0 }, { R[1].1 }>(&mut o, &phi[1], s[1]);
        axpy_rows::<{ R[2].0 }, { R[2].1 }>(&mut o, &phi[2], s[2]);
        axpy_rows::<{ R[3].0 }, { R[3].1 }>(&mut o, &phi[3], s[3]);
        axpy_rows::<{ R[4].0 }, { R[4].1 }>(&mut o, &phi[4], s[4]);
        axpy_rows::<{ R[5].0 }, { R[5].1 }>(&mut o, &phi[5], s[5]);
        axpy_rows::<{ R[6].0 }, { R[6].1 }>(&mut o, &phi[6], s[6]);
        axpy_rows::<{ R[7].0 }, { R[7].1 }>(&mut o, &phi[7], s[7]);
        axpy_rows::<{ R[8].0 }, { R[8].1 }>(&mut o, &phi[8], s[8]);
        *xi = o;
    }
    x
}

/// `B = P Hᵀ` over the columns of `H` that are not zero: column `c` of `H` adds
/// `P[:, c] H[:, c]ᵀ` (the skipped terms are exact zeros).
#[inline(always)]
fn p_ht<const M: usize>(p: &StateMat, h: &SMatrix<f64, M, NX>) -> SMatrix<f64, NX, M> {
    let mut b = SMatrix::<f64, NX, M>::zeros();
    for (pc, hc) in p.data.0.iter().zip(&h.data.0) {
        for (bc, hv) in b.data.0.iter_mut().zip(hc) {
            if *hv != 0.0 {
                for (bv, pv) in bc.iter_mut().zip(pc) {
                    *bv += pv * hv;
                }
            }
        }
    }
    b
}

/// `P ← P + D Kᵀ − K Bᵀ` (the expanded Joseph form of [`ThesisEkf::fuse`], symmetric for
/// `D = K S − B` with a symmetric `S`), evaluated on the upper triangle and mirrored.
#[inline(always)]
fn joseph_update<const M: usize>(
    p: &mut StateMat,
    d: &SMatrix<f64, NX, M>,
    k: &SMatrix<f64, NX, M>,
    b: &SMatrix<f64, NX, M>,
) {
    let p = &mut p.data.0;
    let (d, k, b) = (&d.data.0, &k.data.0, &b.data.0);
    for j in 0..NX {
        for i in 0..=j {
            let mut v = p[j][i];
            for c in 0..M {
                v += d[c][i] * k[c][j] - k[c][i] * b[c][j];
            }
            p[j][i] = v;
            p[i][j] = v;
        }
    }
}

/// True if every `|v|` is below `bound` (false for NaN).
fn below(s: &[f64], bound: f64) -> bool {
    s.iter().all(|v| v.abs() < bound)
}

/// True if every entry is finite. `0 v` is ±0 for a finite `v` and NaN otherwise, and a
/// sum of zeros and NaNs is NaN exactly when one term is, in any order: four independent
/// lanes vectorise.
fn all_finite(s: &[f64]) -> bool {
    let mut acc = [0.0f64; 4];
    let mut chunks = s.chunks_exact(4);
    for c in &mut chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v * 0.0;
        }
    }
    let rest: f64 = chunks.remainder().iter().map(|v| v * 0.0).sum();
    acc[0] + acc[1] + acc[2] + acc[3] + rest == 0.0
}

impl Estimator for ThesisEkf {
    fn variant(&self) -> &'static str {
        "thesis"
    }

    fn feed_imu(&mut self, imu: &ImuSample) -> Result<(), InputError> {
        if let Err(e) = imu.validate() {
            return self.reject(InputError::Invalid(e.field));
        }
        let t = imu.t_us;
        if imu.clip.gyro() || imu.clip.accel() {
            self.t_clip = Some(t);
        }
        if let Some(last) = self.last_imu_us {
            if t == last {
                return self.reject(InputError::Duplicate(t));
            }
            if t < last {
                let err = InputError::TimeBackwards {
                    t_us: t,
                    last_us: last,
                };
                if last - t > CLOCK_RESTART_US {
                    // A clock restart: the old solution cannot be continued.
                    self.reinitialise();
                    self.t_us = t;
                }
                return self.reject(err);
            }
        }
        let (w, f) = imu.rate_and_force();
        let (w, f) = (Vector3::from(w), Vector3::from(f));
        let mut cov_changed = false;
        if let Some(last) = self.last_imu_us {
            let dt = (t - last) as f64 * 1e-6;
            if dt > self.prm.max_imu_gap_s {
                self.advance_clock(t);
                self.reinitialise();
            } else if let (true, Some((f0, w0))) = (self.running, self.last_u) {
                // The latency fit takes this interval's specific force in NED, resolved
                // with this filter's attitude: while the heading is poor a window would
                // compare the receiver's velocities with a rotated integral and bias the
                // fit, so such stretches are left out (as the eskf does).
                if self.heading_aligned && self.p[(I_YAW, I_YAW)] < LATENCY_YAW_VAR {
                    let dv = dcm_bn(self.x[I_ATT], self.x[I_ATT + 1], self.x[I_YAW]) * f0 * dt;
                    self.latency.imu(t, [dv.x, dv.y]);
                } else {
                    self.latency.restart();
                }
                let b = Vector3::new(self.x[I_BIAS], self.x[I_BIAS + 1], self.x[I_BIAS + 2]);
                self.unmodelled_att.add_rate((w0 - b).norm(), dt);
                cov_changed = self.step(dt, &f0, &w0);
                // The latency compensation's acceleration: one sample's vibration, at a
                // phase the receiver's rate can hold fixed, biased the velocity 1.3 m/s
                // (the simulated circuit at 0.2 s); the mean over about a latency does not.
                let a = dcm_bn(self.x[I_ATT], self.x[I_ATT + 1], self.x[I_YAW]) * f0
                    + Vector3::new(0.0, 0.0, self.g);
                let k = (dt / LATENCY_ACCEL_TAU_S).min(1.0);
                let lp = self.accel_n_lp.get_or_insert(a);
                *lp += (a - *lp) * k;
            }
        }
        self.advance_clock(t);
        if !self.running {
            // The levelling is read only to initialise, and every way out of `running`
            // (`reinitialise`, `reset`) clears it: it needs the samples before that only.
            let window_us = (self.prm.level_window_s.max(0.01) * 1e6) as u64;
            self.level.add(t, &f, &w, window_us);
        }
        self.last_imu_us = Some(t);
        self.last_u = Some((f, w));
        self.check_health(cov_changed);
        Ok(())
    }

    fn feed_gnss(&mut self, fix: &GnssFix) -> Result<(), InputError> {
        let g = &mut self.gnss_report;
        g.fed = g.fed.saturating_add(1);
        g.nsv_unknown += u32::from(fix.num_sv == 0);
        g.hacc_unknown += u32::from(fix.hacc_m.is_none());
        g.vd_unknown += u32::from(fix.vel_d_mps.is_none());
        if let Err(e) = fix.validate() {
            self.gnss_report.refused.invalid += 1;
            return self.reject(InputError::Invalid(e.field));
        }
        if let Some(last) = self.last_gnss_us {
            if fix.t_us < last {
                self.gnss_report.refused.invalid += 1;
                return self.reject(InputError::TimeBackwards {
                    t_us: fix.t_us,
                    last_us: last,
                });
            }
            if fix.t_us == last {
                self.gnss_report.refused.invalid += 1;
                return Ok(());
            }
        }
        self.last_gnss_us = Some(fix.t_us);
        if let (Some(vn), Some(ve)) = (fix.vel_n_mps, fix.vel_e_mps) {
            self.latency.gnss(fix.t_us, [vn, ve]);
        }
        self.update_latency();
        self.latency_err_sd_s = self.latency.error_sd(
            self.fitted_latency(),
            self.prm.gnss_delay_s,
            self.prm.gnss_delay_sd_s,
        );
        // A receiver that reports no velocity: one from its positions.
        let (derived, lag_s) = self
            .vel_from_pos
            .fill(fix, VelocityFromPositions::MAX_SD_MPS);
        if lag_s > 0.0 {
            self.gnss_report.vel_derived = self.gnss_report.vel_derived.saturating_add(1);
        }
        self.gnss_vel_lag_s = lag_s;
        let fix = &derived;
        self.advance_clock(fix.t_us);
        if !fix.fix.is_3d() {
            self.gnss_report.refused.no_3d_fix += 1;
            return Ok(());
        }
        if !self.running {
            // A receiver that reports no velocity gets one from its positions after a
            // few fixes: the start waits for it (up to `NO_VEL_START_WAIT_US`), since
            // only a fix with a velocity can start the filter at rest — gyro biases from
            // the mean rate, the level measured. Started in motion instead, the consumer
            // unit's 4 °/s biases were left to the filter: roll 10° off at rest and the
            // heading aligned 15–25° off at σ 2°.
            let no_vel = !VelocityFromPositions::reported(fix);
            let since = *self.first_fix_no_vel_us.get_or_insert(fix.t_us);
            if no_vel && fix.t_us.saturating_sub(since) < NO_VEL_START_WAIT_US {
                self.gnss_report.refused.settling += 1;
            } else if self.initialise(fix) {
                self.gnss_report.used += 1;
            } else {
                self.gnss_report.refused.before_alignment += 1;
            }
        } else {
            self.fuse_gnss(fix);
        }
        self.check_health(true);
        Ok(())
    }

    fn feed_baro(&mut self, baro: &BaroSample) -> Result<(), InputError> {
        if let Err(e) = baro.validate() {
            return self.reject(InputError::Invalid(e.field));
        }
        if let Some(last) = self.last_baro_us {
            if baro.t_us < last {
                return self.reject(InputError::TimeBackwards {
                    t_us: baro.t_us,
                    last_us: last,
                });
            }
        }
        self.last_baro_us = Some(baro.t_us);
        self.advance_clock(baro.t_us);
        self.last_baro_pa = Some(baro.pressure_pa);
        if self.running && self.prm.use_baro {
            self.fuse_baro(baro.pressure_pa);
            self.check_health(true);
        }
        Ok(())
    }

    fn feed_mag(&mut self, mag: &MagSample) -> Result<(), InputError> {
        // Validated and counted only: the thesis fused no magnetometer.
        if let Err(e) = mag.validate() {
            return self.reject(InputError::Invalid(e.field));
        }
        Ok(())
    }

    fn gnss_report(&self) -> GnssReport {
        let mut r = self.gnss_report;
        r.latency_s = Some(self.fitted_latency());
        r.latency_fit_s = self.latency.nonzero();
        r
    }

    fn state(&self) -> NavState {
        let (flags, status) = self.flags_and_status();
        let mut s = NavState {
            // The state is propagated to the last IMU sample.
            t_us: self.last_imu_us.unwrap_or(self.t_us),
            estimator_id: self.id.clone(),
            variant: name_or_default("thesis"),
            status,
            flags,
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            resets: self.resets,
            rejected_inputs: self.rejected,
            ..Default::default()
        };
        let now = self.t_us;
        let keep = |r: Option<f32>, t: Option<u64>| r.filter(|_| recent(t, now, RECENT_US));
        s.test_ratios = TestRatios {
            gnss_pos: keep(self.ratios.gnss_pos, self.t_ratio[0]),
            gnss_vel: keep(self.ratios.gnss_vel, self.t_ratio[1]),
            height: keep(self.ratios.height, self.t_ratio[2]),
            heading: keep(self.ratios.heading, self.t_ratio[3]),
            mag: None,
        };
        let (Some(ned), true) = (self.ned, self.running) else {
            return s;
        };
        let x = &self.x;
        let (phi, theta, psi) = (x[I_ATT], x[I_ATT + 1], x[I_ATT + 2]);
        let (lat, lon, h) = ned.to_llh([x[I_POS], x[I_POS + 1], x[I_POS + 2]]);
        s.lat_deg = lat;
        s.lon_deg = lon;
        s.height_m = h;
        s.roll_deg = geo::rad2deg(phi);
        s.pitch_deg = geo::rad2deg(theta);
        s.yaw_deg = geo::wrap_360(geo::rad2deg(psi));
        s.quat_nb = geo::euler_to_quat(phi, theta, psi);
        let vn = vel_ned(x);
        s.vel_ned_mps = [vn.x, vn.y, vn.z];
        s.vel_body_mps = [x[I_VEL], x[I_VEL + 1], x[I_VEL + 2]];
        let b = [x[I_BIAS], x[I_BIAS + 1], x[I_BIAS + 2]];
        s.gyro_bias_rad_s = b;
        if let Some((f, w)) = self.last_u {
            s.rate_body_rad_s = [w.x - b[0], w.y - b[1], w.z - b[2]];
            s.accel_body_mps2 = [f.x, f.y, f.z];
        }
        s.baro_ref = if self.p0_valid {
            BaroReference::P0Pa(x[I_P0])
        } else {
            BaroReference::None
        };
        let d = self.p.diagonal();
        let sq = |v: f64| v.max(0.0).sqrt();
        let jv = h_vel_ned(x);
        let pv = jv * self.p * jv.transpose();
        // I-20: the receiver's slowly varying error, which the filter's white `R` does
        // not model, stays in the position (added in quadrature).
        let (c_ne, c_d) = self.gnss_corr.unwrap_or((0.0, 0.0));
        // I-23: fixes fused δL late hold the position v δL behind the vehicle.
        let lat = if self.gnss_corr.is_some() {
            vn * self.latency_err_sd_s
        } else {
            Vector3::zeros()
        };
        // I-21: attitude errors no state absorbs (alignment, gyro scale in turns).
        let att_extra = self
            .unmodelled_att
            .variance(self.prm.att_floor, self.prm.imu_scale_sd);
        // I-22: the tilt an unmodelled accelerometer bias holds, b/g (Groves 2013 §5.6.2).
        let tilt_ba = (self.prm.accel_bias_sd.max(self.level_f_err) / self.g.max(1.0)).powi(2);
        s.sigma = NavSigma {
            pos_ned_m: [
                sq(d[I_POS] + c_ne * c_ne + lat.x * lat.x),
                sq(d[I_POS + 1] + c_ne * c_ne + lat.y * lat.y),
                sq(d[I_POS + 2] + c_d * c_d + lat.z * lat.z),
            ],
            vel_ned_mps: [sq(pv[(0, 0)]), sq(pv[(1, 1)]), sq(pv[(2, 2)])],
            att_rad: [
                sq(d[I_ATT] + att_extra + tilt_ba),
                sq(d[I_ATT + 1] + att_extra + tilt_ba),
                if self.heading_aligned {
                    sq(d[I_ATT + 2] + att_extra)
                } else {
                    core::f64::consts::PI
                },
            ],
            gyro_bias_rad_s: [sq(d[I_BIAS]), sq(d[I_BIAS + 1]), sq(d[I_BIAS + 2])],
            accel_bias_mps2: [0.0; 3],
            baro_ref: sq(d[I_P0]),
        };
        s
    }

    fn reset(&mut self) {
        let prm = self.prm;
        let id = self.id.clone();
        let rejected = self.rejected;
        let mut resets = self.resets;
        resets.reinit = resets.reinit.saturating_add(1);
        let t = self.t_us;
        let gnss = self.gnss_report;
        *self = Self::with_params(&id, prm);
        self.gnss_report = gnss;
        self.resets = resets;
        self.rejected = rejected;
        self.t_us = t;
        self.t_reinit = Some(t);
    }

    fn params(&self) -> Vec<(String, ParamValue)> {
        PARAM_NAMES
            .iter()
            .filter_map(|n| self.param_value(n).map(|v| (n.to_string(), v)))
            .collect()
    }

    fn set_param(&mut self, name: &str, value: ParamValue) -> Result<(), ParamError> {
        let invalid = |why: &str| Err(ParamError::Invalid(name.to_string(), why.to_string()));
        let Some(current) = self.param_value(name) else {
            return Err(ParamError::Unknown(name.to_string()));
        };
        match (current, value) {
            (ParamValue::Bool(_), ParamValue::Bool(b)) => {
                let p = &mut self.prm;
                match name {
                    "use_receiver_accuracy" => p.use_receiver_accuracy = b,
                    "use_baro" => p.use_baro = b,
                    "use_heading" => p.use_heading = b,
                    "gating" => p.gating = b,
                    "gnss_delay_comp" => p.gnss_delay_comp = b,
                    "gnss_delay_auto" => p.gnss_delay_auto = b,
                    _ => return Err(ParamError::Unknown(name.to_string())),
                }
                Ok(())
            }
            (ParamValue::F64(_), ParamValue::F64(v)) => {
                if !v.is_finite() || v < 0.0 {
                    return invalid("must be finite and non-negative");
                }
                if name == "gnss_delay_s" && v > crate::latency::MAX_APPLIED_S {
                    return invalid("must be at most 0.4 s");
                }
                if name == "gnss_delay_sd_s" && v > 0.5 {
                    return invalid("must be at most 0.5 s");
                }
                if name == "cov_dt_s" {
                    if v > 0.1 {
                        return invalid("must be at most 0.1 s");
                    }
                    // The pending interval belongs to the old setting: close it first.
                    let flushed = self.flush_cov();
                    self.check_health(flushed);
                    self.prm.cov_dt_s = v;
                    return Ok(());
                }
                let positive = !matches!(
                    name,
                    "heading_speed_min"
                        | "sigma_p0"
                        | "sigma_gyro_bias"
                        | "gnss_corr_sd_ne"
                        | "gnss_corr_sd_d"
                        | "att_floor_deg"
                        | "imu_scale_sd"
                        | "accel_bias_sd"
                        | "gnss_delay_s"
                        | "gnss_delay_sd_s"
                );
                if positive && v == 0.0 {
                    return invalid("must be positive");
                }
                let p = &mut self.prm;
                match name {
                    "sigma_accel" => p.sigma_accel = v,
                    "sigma_gyro" => p.sigma_gyro = v,
                    "sigma_gyro_bias" => p.sigma_gyro_bias = v,
                    "sigma_p0" => p.sigma_p0 = v,
                    "r_pos_ne" => p.r_pos_ne = v,
                    "r_pos_d" => p.r_pos_d = v,
                    "r_vel_ne" => p.r_vel_ne = v,
                    "r_vel_d" => p.r_vel_d = v,
                    "r_heading_deg" => p.r_heading = v.to_radians(),
                    "r_baro" => p.r_baro = v,
                    "heading_speed_min" => p.heading_speed_min = v,
                    "gate_sigma" => p.gate_sigma = v,
                    "init_sigma_att_deg" => p.init_sigma_att = v.to_radians(),
                    "init_sigma_yaw_deg" => p.init_sigma_yaw = v.to_radians(),
                    "init_sigma_vel" => p.init_sigma_vel = v,
                    "init_sigma_bias_deg_s" => p.init_sigma_bias = v.to_radians(),
                    "init_sigma_p0" => p.init_sigma_p0 = v,
                    "level_window_s" => p.level_window_s = v,
                    "max_imu_gap_s" => p.max_imu_gap_s = v,
                    "max_step_s" => p.max_step_s = v,
                    "gnss_corr_sd_ne" => p.gnss_corr_sd_ne = v,
                    "gnss_corr_sd_d" => p.gnss_corr_sd_d = v,
                    "att_floor_deg" => p.att_floor = v.to_radians(),
                    "imu_scale_sd" => p.imu_scale_sd = v,
                    "accel_bias_sd" => p.accel_bias_sd = v,
                    "gnss_delay_s" => p.gnss_delay_s = v,
                    "gnss_delay_sd_s" => p.gnss_delay_sd_s = v,
                    _ => return Err(ParamError::Unknown(name.to_string())),
                }
                Ok(())
            }
            _ => invalid("wrong type"),
        }
    }
}

#[cfg(test)]
mod tests {
    //! The block-sparse evaluation of the time and data steps against the dense
    //! evaluation of the printed equations (9), (10)–(12), (28)–(32).
    use super::*;
    use model::{f_cont, jacobian_a, noise_input, NW};
    use nalgebra::SMatrix;

    /// (28)–(32) and (9) with dense 13 × 13 matrices, as printed.
    fn dense_predict(
        x: &StateVec,
        p: &StateMat,
        ts: f64,
        f_b: &Vector3<f64>,
        w_b: &Vector3<f64>,
        g: f64,
        q: &SVector<f64, NW>,
    ) -> (StateVec, StateMat) {
        let xdot = f_cont(x, f_b, w_b, g);
        let fk = StateMat::identity() + jacobian_a(x, w_b, g) * ts;
        let gk = noise_input(x);
        let gqg = gk * SMatrix::<f64, NW, NW>::from_diagonal(q) * gk.transpose();
        let qk = (fk * gqg + gqg * fk.transpose()) * (0.5 * ts);
        let mut xn = x + xdot * ts;
        xn[I_ATT] = wrap_pi(xn[I_ATT]);
        xn[I_YAW] = wrap_pi(xn[I_YAW]);
        let pn = fk * p * fk.transpose() + qk;
        (xn, (pn + pn.transpose()) * 0.5)
    }

    /// (10)–(12) with the dense Joseph form.
    fn dense_fuse<const M: usize>(
        x: &StateVec,
        p: &StateMat,
        nu: &SVector<f64, M>,
        h: &SMatrix<f64, M, NX>,
        r: &SVector<f64, M>,
        zero_yaw_gain: bool,
    ) -> (StateVec, StateMat) {
        let s = h * p * h.transpose() + SMatrix::<f64, M, M>::from_diagonal(r);
        let mut k = p * h.transpose() * s.try_inverse().unwrap();
        if zero_yaw_gain {
            k.row_mut(I_YAW).fill(0.0);
        }
        let xn = x + k * nu;
        let ikh = StateMat::identity() - k * h;
        let pn =
            ikh * p * ikh.transpose() + k * SMatrix::<f64, M, M>::from_diagonal(r) * k.transpose();
        (xn, (pn + pn.transpose()) * 0.5)
    }

    fn flying_filter(aligned: bool) -> ThesisEkf {
        let mut e = ThesisEkf::new("t");
        e.running = true;
        e.heading_aligned = aligned;
        e.g = 9.81;
        let x = [
            120.0, -40.0, -300.0, 48.0, 1.5, -0.7, 0.35, -0.12, 2.0, 0.004, -0.007, 0.002,
            101_000.0,
        ];
        e.x = StateVec::from_column_slice(&x);
        // A full, well-conditioned covariance: L Lᵀ + diagonal, all entries non-zero.
        let l = StateMat::from_fn(|i, j| {
            let v = ((i * 7 + j * 3) % 11) as f64 / 11.0 - 0.45;
            v * 10f64.powf(-(((i + j) % 4) as f64))
        });
        let d = StateVec::from_column_slice(&[
            4.0, 4.0, 9.0, 0.3, 0.3, 0.3, 1e-3, 1e-3, 3e-3, 1e-6, 1e-6, 1e-6, 400.0,
        ]);
        let p = l * l.transpose() + StateMat::from_diagonal(&d);
        e.p = (p + p.transpose()) * 0.5;
        e
    }

    fn rel_diff(a: &StateMat, b: &StateMat) -> f64 {
        let mut m = 0.0f64;
        for i in 0..NX {
            for j in 0..NX {
                let scale = (a[(i, i)] * a[(j, j)]).sqrt().max(1e-300);
                m = m.max((a[(i, j)] - b[(i, j)]).abs() / scale);
            }
        }
        m
    }

    #[test]
    fn sparse_time_step_equals_the_dense_equations() {
        let mut e = flying_filter(true);
        let (qa, qw, qb, qp) = e.q_diag();
        let q = SVector::<f64, NW>::from_column_slice(&[qa, qa, qa, qw, qw, qw, qb, qb, qb, qp]);
        let (mut x, mut p) = (e.x, e.p);
        let mut worst = (0.0f64, 0.0f64);
        for k in 0..2000 {
            let t = k as f64 * 0.005;
            let f = Vector3::new(
                0.3 * t.sin(),
                -0.8 + 0.1 * t.cos(),
                -9.6 + 0.2 * (2.0 * t).sin(),
            );
            let w = Vector3::new(0.2 * (0.7 * t).sin(), 0.05, 0.12 * t.cos());
            e.predict(0.005, &f, &w);
            (x, p) = dense_predict(&x, &p, 0.005, &f, &w, e.g, &q);
            let dx = (0..NX)
                .map(|i| (e.x[i] - x[i]).abs() / x[i].abs().max(1.0))
                .fold(0.0, f64::max);
            worst = (worst.0.max(dx), worst.1.max(rel_diff(&e.p, &p)));
        }
        // The same equations, so only rounding separates them.
        assert!(worst.0 < 1e-12 && worst.1 < 1e-11, "{worst:?}");
        // P stays exactly symmetric.
        assert_eq!(e.p, e.p.transpose());
        // And the filter really moved (the comparison is not vacuous).
        assert!((e.x[I_POS] - 120.0).abs() > 100.0);
    }

    #[test]
    fn covariance_interval_keeps_the_state_and_approximates_the_per_sample_covariance() {
        // The same 2000 samples at 200 Hz through `step` with the covariance once per
        // sample (the literal form) and once per 10 ms (I-19).
        let mut every = flying_filter(true);
        every.prm.cov_dt_s = 0.0;
        let mut interval = flying_filter(true);
        interval.prm.cov_dt_s = 0.01;
        let mut direct = flying_filter(true);
        for k in 0..2000 {
            let t = k as f64 * 0.005;
            let f = Vector3::new(0.3 * t.sin(), -0.8, -9.6 + 0.2 * (2.0 * t).sin());
            let w = Vector3::new(0.2 * (0.7 * t).sin(), 0.05, 0.12 * t.cos());
            every.step(0.005, &f, &w);
            interval.step(0.005, &f, &w);
            direct.predict(0.005, &f, &w);
            // The state is propagated with every sample either way, exactly as (28).
            assert_eq!(interval.x, every.x, "sample {k}");
            assert_eq!(every.x, direct.x);
            assert_eq!(every.p, direct.p);
            if k % 2 == 1 {
                // Each covariance interval closes on every second sample.
                assert!(interval.cov.is_none(), "sample {k}");
            }
        }
        // P after 10 s differs from the per-sample covariance by much less than itself.
        let d = rel_diff(&interval.p, &every.p);
        assert!(d < 1e-2, "{d}");
        assert!(d > 0.0, "the comparison is vacuous");
        assert_eq!(interval.p, interval.p.transpose());
        // A data step first closes the pending interval.
        interval.step(0.005, &Vector3::new(0.0, 0.0, -9.8), &Vector3::zeros());
        assert!(interval.cov.is_some());
        let before = interval.p;
        interval.flush_cov();
        assert!(interval.cov.is_none() && interval.p != before);
    }

    #[test]
    fn state_rate_equals_the_linearisation() {
        let e = flying_filter(true);
        let (f, w) = (Vector3::new(0.4, -0.3, -9.7), Vector3::new(0.1, -0.05, 0.2));
        let lin = Linearisation::new(&e.x, &f, &w, e.g);
        assert_eq!(model::state_rate(&e.x, &f, &w, e.g), lin.xdot);
    }

    #[test]
    fn expanded_joseph_update_equals_the_dense_joseph_form() {
        for aligned in [true, false] {
            // A 3-row group (the GNSS velocity) and a 1-row group (the barometer).
            let mut e = flying_filter(aligned);
            let h = h_vel_ned(&e.x);
            let nu = SVector::<f64, 3>::new(0.4, -0.3, 0.2);
            let r = SVector::<f64, 3>::new(0.04, 0.04, 0.09);
            let (x_ref, p_ref) = dense_fuse(&e.x, &e.p, &nu, &h, &r, !aligned);
            let fu = e.fuse(nu, h, r);
            assert!(fu.applied);
            let dx = (0..NX)
                .map(|i| (e.x[i] - x_ref[i]).abs() / x_ref[i].abs().max(1.0))
                .fold(0.0, f64::max);
            assert!(dx < 1e-13, "aligned {aligned}: x {dx}");
            assert!(rel_diff(&e.p, &p_ref) < 1e-12, "aligned {aligned}");
            assert_eq!(e.p, e.p.transpose());

            let mut h1 = SMatrix::<f64, 1, NX>::zeros();
            h1[(0, I_POS + 2)] = 11.6;
            h1[(0, I_P0)] = 0.95;
            let nu1 = SVector::<f64, 1>::new(25.0);
            let r1 = SVector::<f64, 1>::new(225.0);
            let (x_ref, p_ref) = dense_fuse(&e.x, &e.p, &nu1, &h1, &r1, !aligned);
            e.fuse(nu1, h1, r1);
            let dx = (0..NX)
                .map(|i| (e.x[i] - x_ref[i]).abs() / x_ref[i].abs().max(1.0))
                .fold(0.0, f64::max);
            assert!(dx < 1e-13, "aligned {aligned}: baro x {dx}");
            assert!(rel_diff(&e.p, &p_ref) < 1e-12, "aligned {aligned}: baro");
            if !aligned {
                // The zeroed ψ gain leaves ψ untouched.
                assert_eq!(e.x[I_YAW], 2.0);
            }
        }
    }

    #[test]
    fn a_non_finite_covariance_is_caught_with_the_covariance_step() {
        // P changes only in the covariance and data steps, and the divergence check scans
        // it after each of them. A NaN planted in P stands for a step's result: the
        // samples that only advance the state do not scan P, the one that closes the
        // covariance interval (every 10 ms) does and reinitialises.
        let mut e = flying_filter(true);
        e.p[(I_P0, I_VEL)] = f64::NAN;
        e.p[(I_VEL, I_P0)] = f64::NAN;
        let imu = |t_us: u64| ImuSample {
            t_us,
            data: common::msg::ImuData::Rate {
                gyro_rad_s: [0.1, 0.0, 0.0],
                accel_mps2: [0.0, 0.0, -9.81],
            },
            temp_c: None,
            clip: Default::default(),
        };
        e.feed_imu(&imu(1_000_000)).unwrap();
        e.feed_imu(&imu(1_005_000)).unwrap();
        assert!(e.running && e.cov.is_some(), "state step only");
        e.feed_imu(&imu(1_010_000)).unwrap();
        assert!(!e.running, "reinitialised after the covariance step");
        assert_eq!(e.state().resets.reinit, 1);
    }

    #[test]
    fn divergence_check_sees_every_non_finite_entry() {
        let e = flying_filter(true);
        assert!(e.healthy());
        for (i, j) in [(0, 0), (12, 3), (3, 12), (7, 11), (12, 12)] {
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let mut f = e.clone();
                f.p[(i, j)] = bad;
                assert!(!f.healthy(), "P[{i},{j}] = {bad}");
            }
        }
        let mut f = e.clone();
        f.x[I_P0] = f64::NAN;
        assert!(!f.healthy());
        // Large but finite entries are not mistaken for non-finite ones.
        let mut f = e;
        f.p[(12, 0)] = 1.0e300;
        f.p[(0, 12)] = 1.0e300;
        assert!(f.healthy());
    }
}
