//! Sources of raw sensor data for the publisher, chosen by a textual spec:
//!
//! | spec | source |
//! |---|---|
//! | `sim:SCENARIO` | the simulator ([`crate::sim`]), e.g. `sim:circuit` |
//! | `replay:FILE` | a replay CSV v1 file ([`common::replay`]) |
//! | `ibl:PORT[@BAUD]` | the sensor board on a serial port (IBL frames, [`common::ibl`]) |
//! | `ibl:tcp:HOST:PORT` | the emulated sensor board over TCP |
//! | `ubx:PORT[@BAUD]`, `ubx:tcp:HOST:PORT` | a u-blox receiver (NAV-PVT, [`common::ubx`]) |
//! | `nmea:PORT[@BAUD]`, `nmea:tcp:HOST:PORT` | an NMEA 0183 receiver (GGA + RMC) |
//! | `mavlink:PORT[:BAUD]`, `mavlink:udp:…`, `mavlink:udpout:…`, `mavlink:tcp:…` | a MAVLink flight controller ([`mavlink`]) |
//!
//! Every source yields [`Timed`] events: the sample and its delivery time on the sensor
//! clock. Recorded sources (simulator, replay) are paced by the caller ([`Pacer`]); live
//! sources (serial, TCP) deliver as data arrives and reopen their link when it fails
//! ([`link::Link`]), counting reconnects in their [`LinkStats`].

pub mod gnss;
pub mod ibl;
pub mod link;
pub mod mavlink;
pub mod mavlink_frame;
pub mod mavlink_tlog;
pub mod replay;
pub mod sim;

use std::path::PathBuf;
use std::str::FromStr;
use std::time::{Duration, Instant};

use common::msg::{BaroSample, GnssFix, ImuSample, LinkStats, MagSample, VibrationMetrics};
use serde::Serialize;

/// Errors of the sources.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The spec is not understood.
    #[error("bad source `{spec}`: {reason}")]
    Spec {
        /// The spec.
        spec: String,
        /// Why.
        reason: String,
    },
    /// The simulator refused the configuration.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// The replay file is unreadable or broken.
    #[error("replay: {0}")]
    Replay(#[from] common::replay::ReplayError),
    /// An I/O error opening a file.
    #[error("{path}: {err}")]
    Io {
        /// Path.
        path: String,
        /// Error.
        err: std::io::Error,
    },
}

/// Ground truth (simulator and replay `truth` rows), published as JSON on
/// `uavnav/<vehicle>/sim/truth` so monitors can show estimation errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct TruthJson {
    /// Time, sensor clock, µs.
    pub t_us: u64,
    /// Latitude, degrees.
    pub lat_deg: Option<f64>,
    /// Longitude, degrees.
    pub lon_deg: Option<f64>,
    /// Ellipsoidal height, m.
    pub h_m: Option<f64>,
    /// Velocity NED, m/s.
    pub vel_ned_mps: Option<[f64; 3]>,
    /// Roll, degrees.
    pub roll_deg: Option<f64>,
    /// Pitch, degrees.
    pub pitch_deg: Option<f64>,
    /// Yaw, degrees.
    pub yaw_deg: Option<f64>,
}

impl From<&common::replay::Truth> for TruthJson {
    fn from(t: &common::replay::Truth) -> Self {
        Self {
            t_us: t.t_us,
            lat_deg: t.lat_deg,
            lon_deg: t.lon_deg,
            h_m: t.h_m,
            vel_ned_mps: match (t.vn, t.ve, t.vd) {
                (Some(n), Some(e), Some(d)) => Some([n, e, d]),
                _ => None,
            },
            roll_deg: t.roll_deg,
            pitch_deg: t.pitch_deg,
            yaw_deg: t.yaw_deg,
        }
    }
}

/// One sample from a source.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// IMU.
    Imu(ImuSample),
    /// Magnetometer.
    Mag(MagSample),
    /// Barometer.
    Baro(BaroSample),
    /// GNSS fix.
    Gnss(GnssFix),
    /// Vibration metrics.
    Vibration(VibrationMetrics),
    /// Ground truth.
    Truth(TruthJson),
    /// A flight controller's own estimate (`ref/<node>`): a reference, never an input.
    Reference(mavlink::ReferenceJson),
}

/// An event with its delivery time (sensor clock, µs), for pacing.
#[derive(Debug, Clone, PartialEq)]
pub struct Timed {
    /// Delivery time, µs.
    pub t_us: u64,
    /// The event.
    pub ev: Event,
}

/// What [`Source::next_event`] produced.
#[derive(Debug)]
pub enum Next {
    /// An event.
    Event(Timed),
    /// Nothing within the source's poll interval (live sources, ≤ 200 ms).
    Idle,
    /// End of a recorded source.
    End,
    /// A fatal error (the source ends).
    Error(SourceError),
}

/// A source of events.
pub trait Source: Send {
    /// The next event. Live sources return [`Next::Idle`] at least every 200 ms while
    /// no data arrives, so the caller can check for shutdown; they never end.
    fn next_event(&mut self) -> Next;
    /// True for live sources (already in real time: not paced).
    fn live(&self) -> bool;
    /// Link statistics of a serial or TCP source.
    fn link_stats(&self) -> Option<LinkStats> {
        None
    }
    /// Source-specific status detail (JSON), for the status topic.
    fn detail(&self) -> Option<serde_json::Value> {
        None
    }
    /// Short description for logs.
    fn describe(&self) -> String;
}

/// Where a live source reads from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// A serial port at a baud rate.
    Serial {
        /// Device path.
        path: String,
        /// Baud rate.
        baud: u32,
    },
    /// A TCP server.
    Tcp {
        /// Host.
        host: String,
        /// Port.
        port: u16,
    },
}

impl Endpoint {
    fn parse(spec: &str, rest: &str, default_baud: u32) -> Result<Self, SourceError> {
        let bad = |r: &str| SourceError::Spec {
            spec: spec.into(),
            reason: r.into(),
        };
        if let Some(hp) = rest.strip_prefix("tcp:") {
            let (h, p) = hp
                .rsplit_once(':')
                .ok_or_else(|| bad("expected tcp:HOST:PORT"))?;
            let port = p.parse().map_err(|_| bad("bad TCP port"))?;
            if h.is_empty() {
                return Err(bad("empty host"));
            }
            return Ok(Endpoint::Tcp {
                host: h.into(),
                port,
            });
        }
        let (path, baud) = match rest.rsplit_once('@') {
            Some((p, b)) => (p, b.parse().map_err(|_| bad("bad baud rate"))?),
            None => (rest, default_baud),
        };
        if path.is_empty() {
            return Err(bad("empty port"));
        }
        Ok(Endpoint::Serial {
            path: path.into(),
            baud,
        })
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::Serial { path, baud } => write!(f, "{path}@{baud}"),
            Endpoint::Tcp { host, port } => write!(f, "tcp:{host}:{port}"),
        }
    }
}

/// A parsed source spec.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceSpec {
    /// `sim:SCENARIO`.
    Sim(String),
    /// `replay:FILE`.
    Replay(PathBuf),
    /// `ibl:…`.
    Ibl(Endpoint),
    /// `ubx:…`.
    Ubx(Endpoint),
    /// `nmea:…`.
    Nmea(Endpoint),
    /// `mavlink:…`.
    Mavlink(mavlink::MavEndpoint),
}

impl FromStr for SourceSpec {
    type Err = SourceError;
    fn from_str(s: &str) -> Result<Self, SourceError> {
        let (kind, rest) = s.split_once(':').ok_or_else(|| SourceError::Spec {
            spec: s.into(),
            reason: "expected KIND:ARG (sim:, replay:, ibl:, ubx:, nmea:, mavlink:)".into(),
        })?;
        Ok(match kind {
            "sim" => SourceSpec::Sim(rest.into()),
            "replay" => SourceSpec::Replay(rest.into()),
            "ibl" => SourceSpec::Ibl(Endpoint::parse(s, rest, 921_600)?),
            "ubx" => SourceSpec::Ubx(Endpoint::parse(s, rest, 115_200)?),
            "nmea" => SourceSpec::Nmea(Endpoint::parse(s, rest, 9_600)?),
            "mavlink" => SourceSpec::Mavlink(mavlink::MavEndpoint::parse(s, rest)?),
            other => {
                return Err(SourceError::Spec {
                    spec: s.into(),
                    reason: format!("unknown kind `{other}`"),
                })
            }
        })
    }
}

/// Options of the simulator source.
#[derive(Debug, Clone, Default)]
pub struct SimOptions {
    /// Seed.
    pub seed: u64,
    /// Duration, s (scenario default if `None`).
    pub duration_s: Option<f64>,
    /// IMU rate, Hz (scenario default if `None`); for `mavlink:` the IMU rate requested
    /// from the board (100 Hz if `None`).
    pub imu_hz: Option<f64>,
    /// UTC at simulation time 0, `[year, month, day, hour, minute, second]` (scenario
    /// default if `None`).
    pub utc_start: Option<[u16; 6]>,
}

/// Open the source a spec names.
pub fn open(spec: &SourceSpec, sim: &SimOptions) -> Result<Box<dyn Source>, SourceError> {
    Ok(match spec {
        SourceSpec::Sim(name) => Box::new(sim::SimSource::new(name, sim)?),
        SourceSpec::Replay(p) => Box::new(replay::ReplaySource::open(p)?),
        SourceSpec::Ibl(e) => Box::new(ibl::IblSource::new(e.clone())),
        SourceSpec::Ubx(e) => Box::new(gnss::GnssSource::ubx(e.clone())),
        SourceSpec::Nmea(e) => Box::new(gnss::GnssSource::nmea(e.clone())),
        SourceSpec::Mavlink(e) => Box::new(mavlink::MavlinkSource::new(
            e.clone(),
            sim.imu_hz.unwrap_or(100.0),
        )),
    })
}

/// Paces recorded events to wall-clock time: event at sensor time `t` is released at
/// `start + (t − t0) / speed`. A speed of 0 (or infinity) releases at once.
#[derive(Debug, Clone)]
pub struct Pacer {
    speed: f64,
    origin: Option<(u64, Instant)>,
}

impl Pacer {
    /// A pacer at `speed` × real time.
    pub fn new(speed: f64) -> Self {
        Self {
            speed,
            origin: None,
        }
    }

    /// How long to wait before releasing an event of time `t_us`, as of `now`.
    pub fn delay(&mut self, t_us: u64, now: Instant) -> Duration {
        if !(self.speed.is_finite() && self.speed > 0.0) {
            return Duration::ZERO;
        }
        let (t0, w0) = *self.origin.get_or_insert((t_us, now));
        if t_us < t0 {
            // Time went back (a source restart): re-anchor.
            self.origin = Some((t_us, now));
            return Duration::ZERO;
        }
        let due = w0 + Duration::from_secs_f64((t_us - t0) as f64 * 1e-6 / self.speed);
        due.saturating_duration_since(now)
    }

    /// Sleep until an event of time `t_us` is due.
    pub fn wait(&mut self, t_us: u64) {
        let d = self.delay(t_us, Instant::now());
        if !d.is_zero() {
            std::thread::sleep(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse() {
        assert_eq!(
            "sim:circuit".parse::<SourceSpec>().unwrap(),
            SourceSpec::Sim("circuit".into())
        );
        assert_eq!(
            "ibl:tcp:127.0.0.1:5760".parse::<SourceSpec>().unwrap(),
            SourceSpec::Ibl(Endpoint::Tcp {
                host: "127.0.0.1".into(),
                port: 5760
            })
        );
        assert_eq!(
            "ubx:/dev/ttyACM0@38400".parse::<SourceSpec>().unwrap(),
            SourceSpec::Ubx(Endpoint::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 38400
            })
        );
        assert_eq!(
            "nmea:/dev/ttyUSB1".parse::<SourceSpec>().unwrap(),
            SourceSpec::Nmea(Endpoint::Serial {
                path: "/dev/ttyUSB1".into(),
                baud: 9600
            })
        );
        for bad in [
            "circuit",
            "foo:x",
            "ibl:tcp:host",
            "ibl:tcp::5",
            "ubx:@9600",
            "ibl:x@fast",
        ] {
            assert!(bad.parse::<SourceSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn pacer_releases_on_schedule() {
        let w0 = Instant::now();
        let mut p = Pacer::new(2.0);
        assert_eq!(p.delay(1_000_000, w0), Duration::ZERO);
        assert_eq!(p.delay(2_000_000, w0), Duration::from_millis(500));
        assert_eq!(
            p.delay(2_000_000, w0 + Duration::from_millis(600)),
            Duration::ZERO
        );
        // Back in time: re-anchored.
        assert_eq!(p.delay(10, w0), Duration::ZERO);
        assert_eq!(p.delay(1_000_010, w0), Duration::from_millis(500));
        let mut fast = Pacer::new(0.0);
        assert_eq!(fast.delay(5_000_000, w0), Duration::ZERO);
        assert_eq!(fast.delay(9_000_000, w0), Duration::ZERO);
    }
}
