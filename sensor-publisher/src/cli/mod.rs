pub mod calibrate;
#[cfg(feature = "zenoh")]
pub mod publish;
pub mod simulate;
pub mod transform;
