//! # rs232-console
//!
//! The RS-232 service port of uavnav: a line-oriented command console for a technician
//! with a terminal program or a script (`help`, `status`, `nav`, `stream`, `estimators`,
//! `select`, `param`, `reset`, `cal`, `version`), human-readable or one JSON object per
//! line, with a service mode guarding every command that changes the unit, and an NMEA
//! 0183 output mode of the fused solution.
//!
//! Layers: [`mod@line`] (bounded line assembly from raw bytes), [`command`] (parsing),
//! [`session`] (the console state machine over a [`unit::Unit`]), [`nmea_out`]
//! (sentences), [`nmea_stream`] (epoch timing), [`utc`] (leap seconds), [`coverage`] (calibration capture coverage), [`port`] (the serial port
//! loop that survives unplugging), and, with feature `zenoh`, [`live`] (the unit as seen
//! over the Zenoh pipeline).
#![warn(missing_docs)]

pub mod command;
pub mod coverage;
pub mod line;
#[cfg(feature = "zenoh")]
pub mod live;
pub mod nmea_out;
pub mod nmea_stream;
pub mod port;
pub mod session;
pub mod unit;
pub mod utc;
