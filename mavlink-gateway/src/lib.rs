//! # mavlink-gateway
//!
//! Puts uavnav's selected navigation solution on MAVLink links: to an autopilot as an
//! external navigation source (`GPS_INPUT`, `ODOMETRY`), and to a ground station as a
//! component of its own (`HEARTBEAT`, `ATTITUDE`, `ATTITUDE_QUATERNION`,
//! `GLOBAL_POSITION_INT`, `GPS_RAW_INT`, `EKF_STATUS_REPORT`, `NAMED_VALUE_FLOAT` test
//! ratios, `STATUSTEXT` for selector switches and alarms). [`gateway::Gateway`] is the pure
//! core (inputs with arrival times in, messages out; staleness as the CAN gateway);
//! [`link`] writes MAVLink 2 frames (the `mavlink` crate's encoder, `ardupilotmega`
//! dialect) to serial ports, UDP and TCP; [`run::Runner`] drives both in real time.
#![warn(missing_docs)]

pub mod config;
pub mod gateway;
pub mod link;
pub mod run;

pub use config::Config;
pub use gateway::Gateway;
