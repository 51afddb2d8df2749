//! uavnav ground station: flight reports, MCAP record/replay, PX4 ULog import and a live
//! web monitor.
//!
//! - [`monitor`]: live state aggregation and the web page (read-only unless unlocked).
//! - [`tui`]: the terminal monitor on the same state.
//! - [`command`]: selection and reset commands behind an unlock code.
//! - [`report`]: HTML flight report from an `ekf-worker replay` output (inline SVG).
//! - `live` (feature `zenoh`): recording from and playing onto Zenoh.
//! - [`mcap_io`]: MCAP recordings Foxglove decodes natively, conversion to replay CSV v1.
//! - [`foxglove_schemas`]: samples as JSON with JSON Schema and Foxglove's well-known
//!   schemas (shared by the recorder and the live server).
//! - `foxglove` (feature `zenoh`): the live Foxglove WebSocket server.
//! - [`ulog`]: PX4 ULog import into replay records.
//! - [`svg`]: the small SVG chart renderer the report uses.
#![warn(missing_docs)]

pub mod command;
#[cfg(feature = "zenoh")]
pub mod foxglove;
pub mod foxglove_schemas;
#[cfg(feature = "zenoh")]
pub mod live;
pub mod mcap_io;
pub mod monitor;
pub mod report;
pub mod svg;
pub mod tui;
pub mod ulog;
