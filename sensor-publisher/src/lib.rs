//! # sensor-publisher
//!
//! Sources of raw sensor data — the flight and sensor simulator ([`sim`]), replay files,
//! the sensor board over IBL, GNSS receivers — and (feature `zenoh`) the process that
//! publishes them on Zenoh.
#![warn(missing_docs)]

pub mod calib;
pub mod sim;
pub mod sources;
pub mod transform;
