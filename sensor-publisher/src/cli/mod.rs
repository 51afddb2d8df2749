pub mod calibrate;
pub mod mavlink_to_replay;
#[cfg(feature = "zenoh")]
pub mod publish;
pub mod simulate;
pub mod transform;
