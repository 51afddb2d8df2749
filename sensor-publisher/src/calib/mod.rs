//! Sensor calibration and noise characterisation.
//!
//! - [`allan`]: overlapping Allan deviation, noise-coefficient extraction (IEEE Std 952
//!   slope lines), noise parameters for the estimators' process noise;
//! - [`detect`]: static-interval detector (variance detector in the spirit of imu_tk);
//! - [`accel`]: accelerometer calibration `a_p = T S (a_m − b)` (thesis eq. 17, after
//!   Šipoš et al., IEEE Sensors Journal 12(5), 2012) by Levenberg–Marquardt;
//! - [`gyro`]: gyro calibration with known rotation angles (thesis eqs. 18–21, after
//!   Šipoš & Roháč 2010) and without a turntable (gravity direction between static
//!   intervals, after Tedaldi, Pretto & Menegatti, ICRA 2014 / imu_tk);
//! - [`mag`]: magnetometer hard- and soft-iron ellipsoid fit with coverage tracking and
//!   acceptance checks;
//! - [`mod@file`]: the versioned TOML calibration file, applied to [`common::msg::ImuSample`]
//!   and [`common::msg::MagSample`];
//! - [`capture`]: reading sensor streams for calibration from replay CSV files;
//! - [`lm`]: a small dense Levenberg–Marquardt solver; [`plot`]: SVG plots.
//!
//! Frames and units follow `common`: body FRD, SI units (rad/s, m/s², µT) unless a name
//! says otherwise.

pub mod accel;
pub mod allan;
pub mod capture;
pub mod detect;
pub mod file;
pub mod gyro;
pub mod lm;
pub mod mag;
pub mod plot;
pub mod upload;

/// Errors of the calibration library.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// Too little data for the requested computation.
    #[error("not enough data: {0}")]
    NotEnoughData(String),
    /// The data do not excite the model enough (orientations, rotations, coverage).
    #[error("insufficient coverage: {0}")]
    Coverage(String),
    /// A numerical problem (singular matrix, non-convergence, non-finite value).
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// An input value is invalid (NaN, out of range, inconsistent lengths).
    #[error("invalid input: {0}")]
    Invalid(String),
    /// Reading or parsing an input file failed.
    #[error("input file {path}: {msg}")]
    Input {
        /// The file.
        path: String,
        /// What went wrong (with line number where known).
        msg: String,
    },
    /// The calibration file is malformed or fails validation.
    #[error("calibration file: {0}")]
    File(String),
    /// An I/O error.
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    /// Plot rendering failed.
    #[error("plot: {0}")]
    Plot(String),
}

/// Result alias of this module.
pub type Result<T> = std::result::Result<T, CalibError>;

/// Standard gravity, m/s² (used to express accelerometer values in g).
pub const G0_MPS2: f64 = common::geo::STANDARD_GRAVITY;

pub(crate) fn all_finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}
