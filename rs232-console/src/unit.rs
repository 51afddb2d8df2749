//! What the console talks to: a view of the running unit and the actions it may take.
//!
//! The console logic ([`crate::session`]) only sees this trait, so it is tested with a fake
//! unit and runs live against the Zenoh pipeline ([`crate::live`], feature `zenoh`).

use std::time::Duration;

use common::msg::{
    BaroSample, GnssFix, HealthState, ImuSample, LinkStats, MagSample, NavState, NodeRole,
    SelectedNav, VibrationMetrics,
};
use serde::Serialize;

use crate::command::CaptureKind;

/// One node of the pipeline as last heard of.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeView {
    /// Node name.
    pub name: String,
    /// Role, as reported by its heartbeat.
    pub role: Option<NodeRole>,
    /// Health state from its heartbeat.
    pub state: Option<HealthState>,
    /// Liveliness token present.
    pub alive: bool,
    /// Seconds since its last heartbeat.
    pub heartbeat_age_s: Option<f64>,
    /// Messages it rejected as invalid.
    pub msgs_rejected: u64,
    /// Its serial/IBL link statistics, if it owns a link.
    pub link: Option<LinkStats>,
}

/// Measured arrival rates of the raw sensor topics, Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RawRates {
    /// IMU.
    pub imu_hz: f64,
    /// Magnetometer.
    pub mag_hz: f64,
    /// Barometer.
    pub baro_hz: f64,
    /// GNSS.
    pub gnss_hz: f64,
}

/// Everything the console shows, taken at one instant.
#[derive(Debug, Clone, Default)]
pub struct Snapshot {
    /// Nodes heard of.
    pub nodes: Vec<NodeView>,
    /// The selected solution and its age, s.
    pub selected: Option<(SelectedNav, f64)>,
    /// Every estimator's latest solution and its age, s.
    pub estimators: Vec<(NavState, f64)>,
    /// Raw topic rates.
    pub rates: RawRates,
    /// Latest raw samples.
    pub last_imu: Option<ImuSample>,
    /// Latest magnetometer sample.
    pub last_mag: Option<MagSample>,
    /// Latest barometer sample.
    pub last_baro: Option<BaroSample>,
    /// Latest GNSS fix and its age, s.
    pub last_gnss: Option<(GnssFix, f64)>,
    /// Latest vibration metrics.
    pub vibration: Option<VibrationMetrics>,
    /// Messages received by the console that were corrupt or of another schema.
    pub bad_payloads: u64,
}

/// Errors of unit actions, with a message for the operator.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UnitError {
    /// No such estimator or node.
    #[error("no such estimator `{0}`")]
    NoSuchEstimator(String),
    /// The request did not get an answer in time.
    #[error("`{0}` did not answer within {1:?}")]
    Timeout(String, Duration),
    /// The node answered with an error.
    #[error("{0}")]
    Rejected(String),
    /// A file could not be used.
    #[error("file `{0}`: {1}")]
    File(String, String),
    /// A capture is already running.
    #[error("a calibration capture is already running")]
    Busy,
}

/// Result of a finished calibration capture.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaptureReport {
    /// Kind captured.
    pub kind: &'static str,
    /// File written.
    pub file: String,
    /// Duration captured, s.
    pub seconds: f64,
    /// Samples written per stream: imu, mag, baro, gnss.
    pub samples: [u64; 4],
    /// Coverage metric (meaning depends on kind, see [`crate::coverage`]).
    pub coverage: crate::coverage::Coverage,
}

/// The running unit as the console sees it.
pub trait Unit {
    /// Current view.
    fn snapshot(&self) -> Snapshot;
    /// Force `Some(id)` or return to automatic selection (`None`); returns a confirmation.
    fn select(&mut self, id: Option<&str>) -> Result<String, UnitError>;
    /// Parameters of an estimator (`name` = one, or all).
    fn param_get(
        &mut self,
        id: &str,
        name: Option<&str>,
    ) -> Result<Vec<(String, String)>, UnitError>;
    /// Set one parameter; returns a confirmation.
    fn param_set(&mut self, id: &str, name: &str, value: &str) -> Result<String, UnitError>;
    /// Reset an estimator.
    fn reset(&mut self, id: &str) -> Result<String, UnitError>;
    /// The calibration in use, as `key = value` lines.
    fn calibration(&self) -> Vec<(String, String)>;
    /// Load a calibration file; returns a confirmation.
    fn cal_load(&mut self, path: &str) -> Result<String, UnitError>;
    /// Start capturing raw data for `seconds` into `path`.
    fn cal_capture_start(
        &mut self,
        kind: CaptureKind,
        seconds: f64,
        path: &str,
    ) -> Result<(), UnitError>;
    /// Progress of a running capture (0–1), or its report once finished (returned once).
    fn cal_capture_poll(&mut self) -> Option<Result<CaptureProgress, UnitError>>;
    /// The latest selected solution and its age, s (what [`Snapshot::selected`] holds,
    /// without building a whole snapshot).
    fn latest_selected(&self) -> Option<(NavState, f64)> {
        self.snapshot().selected.map(|(s, age)| (s.nav, age))
    }
    /// The latest GNSS fix and its age, s.
    fn latest_gnss(&self) -> Option<(GnssFix, f64)> {
        self.snapshot().last_gnss
    }
    /// From the recent selected solutions: the last one at or before sensor time `t_us`
    /// and the first one after it (either `None` when the history does not reach there).
    fn selected_around(&self, t_us: u64) -> (Option<NavState>, Option<NavState>) {
        match self.latest_selected() {
            Some((n, _)) if n.t_us <= t_us => (Some(n), None),
            Some((n, _)) => (None, Some(n)),
            None => (None, None),
        }
    }
}

/// State of a running capture.
#[derive(Debug, Clone, PartialEq)]
pub enum CaptureProgress {
    /// Still running: fraction done and coverage so far.
    Running(f64, crate::coverage::Coverage),
    /// Finished.
    Done(CaptureReport),
}
