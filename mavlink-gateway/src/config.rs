//! Configuration (TOML; every key optional):
//!
//! ```toml
//! system_id = 1            # our MAVLink system id (the vehicle's, so the autopilot and GCS group us with it)
//! component_id = 197       # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY (any free component id works)
//! mav_type = 18            # HEARTBEAT type: MAV_TYPE_ONBOARD_CONTROLLER
//! autopilot = 8            # HEARTBEAT autopilot: MAV_AUTOPILOT_INVALID (not a flight controller)
//! nav_stale_ms = 100       # older: EKF_STATUS_REPORT flags cleared, GPS_INPUT says no fix, ODOMETRY stops
//! nav_timeout_ms = 1000    # older (or invalid for longer): every navigation message stops
//! gnss_timeout_ms = 5000   # GPS_RAW_INT (the receiver's fix) stops
//! alarm_repeat_ms = 5000   # STATUSTEXT "navigation lost" repeat
//! gps_id = 0               # GPS_INPUT instance
//! leap_seconds = 18        # GPS − UTC, for GPS_INPUT's week and time of week
//! odometry_frame = "frd"   # ODOMETRY frame_id: "frd" MAV_FRAME_LOCAL_FRD (ArduPilot and PX4), "ned" MAV_FRAME_LOCAL_NED (PX4)
//!
//! [rates_hz]               # 0 turns a message off
//! heartbeat = 1
//! attitude = 20
//! attitude_quaternion = 10
//! global_position_int = 10
//! gps_raw_int = 5
//! ekf_status_report = 2
//! named_value_float = 2
//! gps_input = 5
//! odometry = 0
//! ```

use serde::{Deserialize, Serialize};

/// Highest rate of any message, Hz.
pub const MAX_RATE_HZ: f64 = 200.0;

/// Rates per message, Hz (0 = off).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Rates {
    /// `HEARTBEAT` (every link).
    pub heartbeat: f64,
    /// `ATTITUDE` (ground station).
    pub attitude: f64,
    /// `ATTITUDE_QUATERNION` (ground station).
    pub attitude_quaternion: f64,
    /// `GLOBAL_POSITION_INT` (ground station).
    pub global_position_int: f64,
    /// `GPS_RAW_INT`: the GNSS receiver's fix (ground station).
    pub gps_raw_int: f64,
    /// `EKF_STATUS_REPORT` (ground station).
    pub ekf_status_report: f64,
    /// `NAMED_VALUE_FLOAT` test ratios (ground station), each ratio at this rate.
    pub named_value_float: f64,
    /// `GPS_INPUT` (autopilot).
    pub gps_input: f64,
    /// `ODOMETRY` (autopilot).
    pub odometry: f64,
}

impl Default for Rates {
    fn default() -> Self {
        Self {
            heartbeat: 1.0,
            attitude: 20.0,
            attitude_quaternion: 10.0,
            global_position_int: 10.0,
            gps_raw_int: 5.0,
            ekf_status_report: 2.0,
            named_value_float: 2.0,
            gps_input: 5.0,
            odometry: 0.0,
        }
    }
}

impl Rates {
    /// (name, rate) of every message.
    pub fn all(&self) -> [(&'static str, f64); 9] {
        [
            ("heartbeat", self.heartbeat),
            ("attitude", self.attitude),
            ("attitude_quaternion", self.attitude_quaternion),
            ("global_position_int", self.global_position_int),
            ("gps_raw_int", self.gps_raw_int),
            ("ekf_status_report", self.ekf_status_report),
            ("named_value_float", self.named_value_float),
            ("gps_input", self.gps_input),
            ("odometry", self.odometry),
        ]
    }
}

/// `ODOMETRY.frame_id`: our local frame is north-aligned NED with its origin at the first
/// valid position, which is also a valid FRD world frame (heading reference north).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum OdometryFrame {
    /// `MAV_FRAME_LOCAL_FRD` (ArduPilot accepts only this; PX4 too).
    #[default]
    Frd,
    /// `MAV_FRAME_LOCAL_NED` (PX4: the heading is absolute).
    Ned,
}

/// Gateway configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Our system id.
    pub system_id: u8,
    /// Our component id.
    pub component_id: u8,
    /// `HEARTBEAT.type` (`MAV_TYPE`).
    pub mav_type: u8,
    /// `HEARTBEAT.autopilot` (`MAV_AUTOPILOT`).
    pub autopilot: u8,
    /// Navigation age above which it is stale, ms.
    pub nav_stale_ms: u32,
    /// Navigation age (or time invalid) above which navigation output stops, ms.
    pub nav_timeout_ms: u32,
    /// GNSS fix age above which `GPS_RAW_INT` stops, ms.
    pub gnss_timeout_ms: u32,
    /// Repeat of the "navigation lost" STATUSTEXT, ms.
    pub alarm_repeat_ms: u32,
    /// `GPS_INPUT.gps_id`.
    pub gps_id: u8,
    /// GPS − UTC leap seconds.
    pub leap_seconds: u8,
    /// `ODOMETRY` frame.
    pub odometry_frame: OdometryFrame,
    /// Message rates.
    pub rates_hz: Rates,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 197,
            mav_type: 18,
            autopilot: 8,
            nav_stale_ms: 100,
            nav_timeout_ms: 1000,
            gnss_timeout_ms: 5000,
            alarm_repeat_ms: 5000,
            gps_id: 0,
            leap_seconds: 18,
            odometry_frame: OdometryFrame::Frd,
            rates_hz: Rates::default(),
        }
    }
}

/// A configuration that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable TOML.
    #[error("configuration: {0}")]
    Toml(String),
    /// A rate out of range.
    #[error("rate of {0} must be 0 (off) or 0.05–{MAX_RATE_HZ} Hz, not {1}")]
    Rate(&'static str, f64),
    /// Staleness times inconsistent.
    #[error("nav_stale_ms must be positive and shorter than nav_timeout_ms")]
    Stale,
    /// System id 0 is the broadcast id.
    #[error("system_id and component_id must not be 0")]
    Id,
    /// Alarm repeat of zero.
    #[error("alarm_repeat_ms must be at least 100")]
    Alarm,
}

impl Config {
    /// Parse TOML and check.
    pub fn from_toml(s: &str) -> Result<Self, ConfigError> {
        let c: Self = toml::from_str(s).map_err(|e| ConfigError::Toml(e.to_string()))?;
        c.check()?;
        Ok(c)
    }

    /// Check ranges.
    pub fn check(&self) -> Result<(), ConfigError> {
        for (n, r) in self.rates_hz.all() {
            if !(r == 0.0 || (r.is_finite() && (0.05..=MAX_RATE_HZ).contains(&r))) {
                return Err(ConfigError::Rate(n, r));
            }
        }
        if self.nav_stale_ms == 0 || self.nav_stale_ms >= self.nav_timeout_ms {
            return Err(ConfigError::Stale);
        }
        if self.system_id == 0 || self.component_id == 0 {
            return Err(ConfigError::Id);
        }
        if self.alarm_repeat_ms < 100 {
            return Err(ConfigError::Alarm);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_overrides_and_checks() {
        let c = Config::from_toml("system_id = 2\n[rates_hz]\nodometry = 30\n").unwrap();
        assert_eq!(c.system_id, 2);
        assert_eq!(c.rates_hz.odometry, 30.0);
        assert_eq!(c.rates_hz.attitude, 20.0);
        assert!(matches!(
            Config::from_toml("[rates_hz]\nattitude = 1000"),
            Err(ConfigError::Rate("attitude", _))
        ));
        assert!(Config::from_toml("nav_stale_ms = 2000").is_err());
        assert!(Config::from_toml("bogus = 1").is_err());
        assert!(Config::from_toml("system_id = 0").is_err());
    }
}
