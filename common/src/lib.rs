//! # uavnav-common
//!
//! The shared core of uavnav, used by the STM32F405 sensor-board firmware and by every
//! host process. `#![no_std]` and allocation-free; the `std` feature adds host
//! conveniences (key-expression strings, the replay CSV format, the estimator selection
//! policy).
//!
//! Conventions used everywhere:
//! - body frame **FRD** (x forward, y right, z down), navigation frame **NED**;
//! - SI units; a name ending in `_deg` is in degrees, `_ut` in microtesla, `_us` in
//!   microseconds;
//! - the accelerometer reports **specific force** (a level unit at rest reads
//!   `z ≈ −9.81 m/s²`).
//!
//! Modules:
//! - [`msg`]: the message schema of every topic; [`wire`]: its versioned, sequenced
//!   postcard envelope and a loss/reorder detector;
//! - [`keys`]: the Zenoh key space and name validation;
//! - [`ibl`]: the inter-board link (16-byte frames) between sensor board and computer;
//! - [`canaerospace`], [`slcan`], [`candump`]: the CAN side;
//! - [`ubx`], [`nmea`]: GNSS receiver protocols;
//! - [`geo`], [`atmosphere`]: WGS-84 geodesy, normal gravity, barometric formulas.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod atmosphere;
#[cfg(feature = "zenoh")]
pub mod bus;
pub mod canaerospace;
pub mod candump;
pub mod geo;
pub mod ibl;
pub mod keys;
pub mod msg;
pub mod nmea;
#[cfg(feature = "std")]
pub mod replay;
#[cfg(feature = "std")]
pub mod select;
pub mod slcan;
pub mod ubx;
pub mod wire;
#[cfg(feature = "std")]
pub mod wmm;
