//! # ekf-worker
//!
//! The navigation estimators of uavnav behind one [`estimator::Estimator`] interface,
//! the offline replay tool, and (feature `zenoh`) the pipeline worker process.
#![warn(missing_docs)]

pub mod eskf;
pub mod estimator;
pub mod latency;
pub mod offline;
#[cfg(feature = "px4")]
pub mod px4;
pub mod registry;
pub mod thesis;
#[cfg(feature = "zenoh")]
pub mod worker;
