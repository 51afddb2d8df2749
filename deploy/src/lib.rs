//! # uavnav-deploy
//!
//! The launcher (`uavnav launch FILE.toml`, [`launch`]) and the one-command demo
//! (`uavnav demo`, [`demo`]). Zenoh configurations, systemd units and the deployment
//! guide are in this crate's directory (`deploy/zenoh`, `deploy/systemd`,
//! `deploy/README.md`).
#![warn(missing_docs)]

pub mod bench;
pub mod demo;
pub mod launch;
