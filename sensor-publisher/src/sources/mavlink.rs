//! `mavlink:…`: a flight controller (PX4, ArduPilot, any MAVLink board) as a sensor source.
//!
//! ## Links
//!
//! | spec | link |
//! |---|---|
//! | `mavlink:/dev/ttyACM0:115200` (also `…@115200`; default 115200) | serial port |
//! | `mavlink:udp:0.0.0.0:14550` (alias `udpin:`) | listen for datagrams; requests go to the last sender |
//! | `mavlink:udpout:HOST:PORT` | send to the board (it learns our address from our heartbeat) |
//! | `mavlink:tcp:HOST:PORT` | TCP client (ArduPilot SITL, a telemetry bridge) |
//!
//! MAVLink 1 and 2 are read, signed MAVLink 2 frames accepted (signature skipped, see
//! [`super::mavlink_frame`]). Every second the source sends a `HEARTBEAT` (system 255,
//! component 191 `MAV_COMP_ID_ONBOARD_COMPUTER`, `MAV_TYPE_ONBOARD_CONTROLLER`) and, once
//! the board's own heartbeat is seen, requests the streams it needs with
//! `COMMAND_LONG(MAV_CMD_SET_MESSAGE_INTERVAL)` — again every 5 s for those that do not
//! arrive at half their rate; the `COMMAND_ACK` results are in the status.
//!
//! ## Messages read
//!
//! | message | published | scaling |
//! |---|---|---|
//! | `HIGHRES_IMU` | `raw/imu` (rates), `raw/mag`, `raw/baro` (if no `SCALED_PRESSURE`) | SI; mag gauss ×100 → µT; pressure hPa ×100 → Pa; `fields_updated` bits say which |
//! | `SCALED_IMU`, `SCALED_IMU2`, `SCALED_IMU3` | `raw/imu`, `raw/mag` | mG ×9.80665e-3 → m/s²; mrad/s ×1e-3; mgauss ×0.1 → µT |
//! | `RAW_IMU` | `raw/imu`, `raw/mag` | read with ArduPilot's scaling, which is the same as `SCALED_IMU` (mG, mrad/s, mgauss); PX4 does not send it |
//! | `SCALED_PRESSURE`, `…2`, `…3` | `raw/baro` | hPa ×100 → Pa, cdegC |
//! | `GPS_RAW_INT`, `GPS2_RAW` | `raw/gnss` | degE7, mm; `alt_ellipsoid` for the ellipsoidal height; `h_acc`/`v_acc`/`vel_acc` as 1σ accuracies when non-zero, else `hacc`…`None` and `eph`/`epv` as HDOP/VDOP; NE velocity from `vel` and `cog` (no vertical velocity in these messages) |
//! | `SYSTEM_TIME` | UTC of the fixes | Unix µs − boot ms |
//! | `ATTITUDE`, `GLOBAL_POSITION_INT`, `LOCAL_POSITION_NED` | `ref/<node>` (JSON) | the board's own estimate: a **reference**, never an estimator input |
//!
//! Only one instance of each sensor is published: the IMU of the highest-priority
//! message seen in the last second (`HIGHRES_IMU` instance 0, then 1…, `SCALED_IMU`,
//! `SCALED_IMU2`, `SCALED_IMU3`, `RAW_IMU`), likewise `SCALED_PRESSURE` before `…2`, `…3`
//! and `HIGHRES_IMU`'s pressure, and `GPS_RAW_INT` before `GPS2_RAW`. Messages of other
//! systems than the board (the first system whose heartbeat names an autopilot, or the
//! first to send sensor data) are ignored.
//!
//! A fix without `alt_ellipsoid` (MAVLink 1, older firmware) carries its MSL height as the
//! ellipsoidal one, counted in `gnss_height_msl_only` and warned once: the board gives no
//! geoid separation then.
//!
//! ## Clock
//!
//! The sensor clock of this source is the **board's boot clock** (`time_usec`,
//! `time_boot_ms`), so the IMU intervals are the board's own. When the board reboots (its
//! clock goes back by more than 2 s) the mapping is re-anchored so the published clock
//! stays monotonic: the new boot starts where the old one ended plus the host time in
//! between. Samples not newer than the last published one of their stream (a duplicate,
//! an old datagram after a reconnect) are dropped and counted (`stale_dropped`), never
//! published as new. The host arrival times are fitted against the board clock (minimum
//! of each second's offset, a linear fit over the last minute: drift in ppm, latency):
//! a `GPS_RAW_INT` stamped in Unix time before the first `SYSTEM_TIME` is placed on the
//! board clock with that fit.
//!
//! ## Link quality
//!
//! [`LinkStats`]: checksum errors, sequence gaps (per sender), resyncs, reconnects (TCP
//! and serial re-opens; for UDP a silence over 1 s that ended). The status detail adds
//! the frame counters, the gaps and their total duration, reboots, rates received per
//! message and the stream requests.

use std::collections::{BTreeMap, VecDeque};
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

use ::mavlink::dialects::ardupilotmega::{self as apm, MavMessage};
use common::msg::{
    BaroSample, ClipFlags, FixType, GnssFix, ImuData, ImuSample, LinkStats, MagSample, UtcTime,
    Validate,
};
use serde::Serialize;

use super::mavlink_frame::{encode_v2, Frame, FrameDecoder, FrameStats};
use super::{Event, Next, Source, SourceError, Timed};

/// Standard gravity, m/s² (the mG of `SCALED_IMU`).
pub const G0: f64 = 9.80665;
/// Our system id on the link.
pub const OUR_SYSTEM: u8 = 255;
/// Our component id (`MAV_COMP_ID_ONBOARD_COMPUTER`).
pub const OUR_COMPONENT: u8 = 191;
/// Time stamps above this are Unix time (2001-09-09), below it time since boot.
const UNIX_THRESHOLD_US: u64 = 1_000_000_000_000_000;
/// A stream is "seen" for priority purposes for this long, µs.
const PRIORITY_HOLD_US: u64 = 1_000_000;
/// A silence longer than this is a link gap, µs.
const GAP_US: u64 = 1_000_000;

/// Where the board is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MavEndpoint {
    /// Serial port at a baud rate.
    Serial {
        /// Device.
        path: String,
        /// Baud rate.
        baud: u32,
    },
    /// Listen for datagrams on `bind` (`HOST:PORT`).
    UdpIn {
        /// Local address.
        bind: String,
    },
    /// Send datagrams to `addr` (`HOST:PORT`) and read the answers.
    UdpOut {
        /// Remote address.
        addr: String,
    },
    /// TCP client.
    Tcp {
        /// `HOST:PORT`.
        addr: String,
    },
}

impl MavEndpoint {
    /// Parse what follows `mavlink:`.
    pub fn parse(spec: &str, rest: &str) -> Result<Self, SourceError> {
        let bad = |r: &str| SourceError::Spec {
            spec: spec.into(),
            reason: r.into(),
        };
        let host_port = |hp: &str| -> Result<String, SourceError> {
            let (h, p) = hp
                .rsplit_once(':')
                .ok_or_else(|| bad("expected HOST:PORT"))?;
            if h.is_empty() {
                return Err(bad("empty host"));
            }
            p.parse::<u16>().map_err(|_| bad("bad port"))?;
            Ok(hp.to_string())
        };
        if let Some(hp) = rest
            .strip_prefix("udp:")
            .or_else(|| rest.strip_prefix("udpin:"))
        {
            return Ok(Self::UdpIn {
                bind: host_port(hp)?,
            });
        }
        if let Some(hp) = rest.strip_prefix("udpout:") {
            return Ok(Self::UdpOut {
                addr: host_port(hp)?,
            });
        }
        if let Some(hp) = rest.strip_prefix("tcp:") {
            return Ok(Self::Tcp {
                addr: host_port(hp)?,
            });
        }
        let (path, baud) = match rest.rsplit_once('@').or_else(|| {
            rest.rsplit_once(':')
                .filter(|(_, b)| !b.is_empty() && b.bytes().all(|c| c.is_ascii_digit()))
        }) {
            Some((p, b)) => (p, b.parse().map_err(|_| bad("bad baud rate"))?),
            None => (rest, 115_200),
        };
        if path.is_empty() {
            return Err(bad("empty port"));
        }
        Ok(Self::Serial {
            path: path.into(),
            baud,
        })
    }
}

impl std::fmt::Display for MavEndpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Serial { path, baud } => write!(f, "{path}:{baud}"),
            Self::UdpIn { bind } => write!(f, "udp:{bind}"),
            Self::UdpOut { addr } => write!(f, "udpout:{addr}"),
            Self::Tcp { addr } => write!(f, "tcp:{addr}"),
        }
    }
}

enum Conn {
    Serial(Box<dyn serialport::SerialPort>),
    Tcp(TcpStream),
    Udp {
        sock: UdpSocket,
        peer: Option<SocketAddr>,
    },
}

const READ_TIMEOUT: Duration = Duration::from_millis(100);
const RETRY: Duration = Duration::from_millis(500);

/// A reopening MAVLink link that reads and writes.
struct Transport {
    ep: MavEndpoint,
    conn: Option<Conn>,
    opened: u32,
    last_try: Option<Instant>,
    last_error: Option<String>,
}

impl Transport {
    fn new(ep: MavEndpoint) -> Self {
        Self {
            ep,
            conn: None,
            opened: 0,
            last_try: None,
            last_error: None,
        }
    }

    fn open(&self) -> std::io::Result<Conn> {
        let resolve = |a: &str| {
            a.to_socket_addrs()?
                .next()
                .ok_or_else(|| std::io::Error::new(ErrorKind::NotFound, "no address"))
        };
        Ok(match &self.ep {
            MavEndpoint::Serial { path, baud } => Conn::Serial(
                serialport::new(path, *baud)
                    .timeout(READ_TIMEOUT)
                    .open()
                    .map_err(std::io::Error::other)?,
            ),
            MavEndpoint::Tcp { addr } => {
                let s = TcpStream::connect_timeout(&resolve(addr)?, Duration::from_secs(1))?;
                s.set_read_timeout(Some(READ_TIMEOUT))?;
                s.set_nodelay(true)?;
                Conn::Tcp(s)
            }
            MavEndpoint::UdpIn { bind } => {
                let sock = UdpSocket::bind(resolve(bind)?)?;
                sock.set_read_timeout(Some(READ_TIMEOUT))?;
                Conn::Udp { sock, peer: None }
            }
            MavEndpoint::UdpOut { addr } => {
                let peer = resolve(addr)?;
                let local: SocketAddr = if peer.is_ipv4() {
                    "0.0.0.0:0".parse().map_err(std::io::Error::other)?
                } else {
                    "[::]:0".parse().map_err(std::io::Error::other)?
                };
                let sock = UdpSocket::bind(local)?;
                sock.set_read_timeout(Some(READ_TIMEOUT))?;
                Conn::Udp {
                    sock,
                    peer: Some(peer),
                }
            }
        })
    }

    /// Read what is there (at most [`READ_TIMEOUT`]); (bytes, reopened).
    fn read_chunk(&mut self, buf: &mut [u8]) -> (usize, bool) {
        let mut reopened = false;
        if self.conn.is_none() {
            if let Some(t) = self.last_try {
                let wait = RETRY.saturating_sub(t.elapsed());
                if !wait.is_zero() {
                    std::thread::sleep(wait.min(READ_TIMEOUT * 2));
                    return (0, false);
                }
            }
            self.last_try = Some(Instant::now());
            match self.open() {
                Ok(c) => {
                    self.opened += 1;
                    reopened = true;
                    self.last_error = None;
                    tracing::info!(link = %self.ep, "MAVLink link open");
                    self.conn = Some(c);
                }
                Err(e) => {
                    let msg = e.to_string();
                    if self.last_error.as_deref() != Some(msg.as_str()) {
                        tracing::warn!(link = %self.ep, "cannot open MAVLink link: {msg} (retrying every {RETRY:?})");
                        self.last_error = Some(msg);
                    }
                    return (0, false);
                }
            }
        }
        let r = match self.conn.as_mut() {
            None => return (0, reopened),
            Some(Conn::Serial(p)) => p.read(buf),
            Some(Conn::Tcp(s)) => match s.read(buf) {
                Ok(0) => Err(std::io::Error::new(ErrorKind::UnexpectedEof, "closed")),
                r => r,
            },
            Some(Conn::Udp { sock, peer }) => match sock.recv_from(buf) {
                Ok((n, from)) => {
                    if matches!(self.ep, MavEndpoint::UdpIn { .. }) {
                        *peer = Some(from);
                    }
                    Ok(n)
                }
                Err(e) => Err(e),
            },
        };
        match r {
            Ok(n) => (n, reopened),
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                ) =>
            {
                (0, reopened)
            }
            Err(e) if matches!(self.conn, Some(Conn::Udp { .. })) => {
                // ICMP port unreachable of a udpout peer that is not up yet: not fatal.
                tracing::trace!("udp: {e}");
                std::thread::sleep(READ_TIMEOUT);
                (0, reopened)
            }
            Err(e) => {
                tracing::warn!(link = %self.ep, "MAVLink link failed: {e}; reopening");
                self.conn = None;
                (0, reopened)
            }
        }
    }

    fn write(&mut self, bytes: &[u8]) -> bool {
        let r = match self.conn.as_mut() {
            None => return false,
            Some(Conn::Serial(p)) => p.write_all(bytes),
            Some(Conn::Tcp(s)) => s.write_all(bytes),
            Some(Conn::Udp {
                sock,
                peer: Some(p),
            }) => sock.send_to(bytes, *p).map(|_| ()),
            Some(Conn::Udp { peer: None, .. }) => return false,
        };
        match r {
            Ok(()) => true,
            Err(e) => {
                tracing::debug!(link = %self.ep, "MAVLink write failed: {e}");
                false
            }
        }
    }
}

/// Board clock → sensor clock, with reboot re-anchoring and a host-time fit.
#[derive(Debug, Default, Clone)]
pub struct BoardClock {
    /// sensor = board + offset, µs.
    offset_us: i64,
    /// Newest board time seen, µs.
    newest_board_us: Option<u64>,
    /// Host time of the newest board time.
    newest_host_us: u64,
    /// Reboots seen.
    pub reboots: u32,
    /// Offset minima (host − board) per second: (host s, offset µs).
    minima: VecDeque<(f64, f64)>,
    window: Option<(u64, f64)>,
}

/// Result of the host-time fit.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct ClockFit {
    /// Board clock rate error against the host clock, ppm (positive: the board is slow).
    pub drift_ppm: f64,
    /// Host − board offset at the newest sample, µs (transport latency + epoch difference).
    pub offset_us: f64,
}

impl BoardClock {
    /// Map a board boot-clock time (µs) that arrived at host time `host_us`.
    pub fn map(&mut self, board_us: u64, host_us: u64) -> u64 {
        match self.newest_board_us {
            Some(n) if board_us + 2_000_000 < n => {
                // The board clock went back: a reboot. Continue from where it ended.
                let end = (n as i64 + self.offset_us) as u64
                    + host_us.saturating_sub(self.newest_host_us);
                self.offset_us = end as i64 - board_us as i64 + 1;
                self.reboots += 1;
                self.newest_board_us = Some(board_us);
                self.newest_host_us = host_us;
                self.minima.clear();
                self.window = None;
                tracing::warn!(
                    reboots = self.reboots,
                    "MAVLink board rebooted (clock went back): clock re-anchored"
                );
            }
            Some(n) if board_us <= n => {}
            _ => {
                self.newest_board_us = Some(board_us);
                self.newest_host_us = host_us;
            }
        }
        self.fit_sample(board_us, host_us);
        (board_us as i64 + self.offset_us).max(0) as u64
    }

    fn fit_sample(&mut self, board_us: u64, host_us: u64) {
        let d = host_us as f64 - board_us as f64;
        let sec = host_us / 1_000_000;
        match &mut self.window {
            Some((s, m)) if *s == sec => *m = m.min(d),
            w => {
                if let Some((s, m)) = *w {
                    self.minima.push_back((s as f64, m));
                    if self.minima.len() > 60 {
                        self.minima.pop_front();
                    }
                }
                *w = Some((sec, d));
            }
        }
    }

    /// Linear fit of the per-second minimum offsets (least squares), if 3 s are known.
    pub fn fit(&self) -> Option<ClockFit> {
        let n = self.minima.len();
        if n < 3 {
            return None;
        }
        let (sx, sy) = self
            .minima
            .iter()
            .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
        let (mx, my) = (sx / n as f64, sy / n as f64);
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for (x, y) in &self.minima {
            sxx += (x - mx) * (x - mx);
            sxy += (x - mx) * (y - my);
        }
        let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        let last_x = self.minima.back().map_or(mx, |p| p.0);
        Some(ClockFit {
            drift_ppm: slope,
            offset_us: my + slope * (last_x - mx),
        })
    }

    /// Board time of a host time, from the fit or the latest offset.
    pub fn board_of_host(&self, host_us: u64) -> Option<u64> {
        let off = match self.fit() {
            Some(f) => f.offset_us,
            None => self.window.map(|w| w.1)?,
        };
        Some((host_us as f64 - off).max(0.0) as u64)
    }

    /// The sensor time of a board time without updating anything.
    pub fn sensor_of(&self, board_us: u64) -> u64 {
        (board_us as i64 + self.offset_us).max(0) as u64
    }
}

/// The flight controller's own estimate, published on `ref/<node>` (JSON). Field names
/// follow `sim/truth`; fields a message does not carry are `null`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct ReferenceJson {
    /// Sensor clock (board clock), µs.
    pub t_us: u64,
    /// The message this came from (`ATTITUDE`, `GLOBAL_POSITION_INT`, `LOCAL_POSITION_NED`).
    pub message: &'static str,
    /// Board system id.
    pub system_id: u8,
    /// Latitude, degrees.
    pub lat_deg: Option<f64>,
    /// Longitude, degrees.
    pub lon_deg: Option<f64>,
    /// Ellipsoidal height, m (only when the GNSS gave the geoid separation).
    pub h_m: Option<f64>,
    /// Height above mean sea level, m.
    pub alt_msl_m: Option<f64>,
    /// Height above home, m.
    pub rel_alt_m: Option<f64>,
    /// Velocity NED, m/s.
    pub vel_ned_mps: Option<[f64; 3]>,
    /// Local position NED (board's origin), m.
    pub pos_local_ned_m: Option<[f64; 3]>,
    /// Roll, degrees.
    pub roll_deg: Option<f64>,
    /// Pitch, degrees.
    pub pitch_deg: Option<f64>,
    /// Yaw (true heading), degrees, [0, 360).
    pub yaw_deg: Option<f64>,
    /// Body rates (roll, pitch, yaw speed), rad/s.
    pub rate_rad_s: Option<[f64; 3]>,
}

/// Counters of the message conversion.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ConvertStats {
    /// Samples dropped because they were not newer than the last of their stream.
    pub stale_dropped: u64,
    /// Samples dropped because they failed validation (NaN, out of range).
    pub invalid: u64,
    /// Messages of a lower-priority instance ignored while a better one is seen.
    pub shadowed: u64,
    /// Messages from other systems than the board.
    pub other_system: u64,
    /// Fixes without `alt_ellipsoid` (MSL height used).
    pub gnss_height_msl_only: u64,
    /// Samples published per stream.
    pub imu: u64,
    /// Magnetometer samples.
    pub mag: u64,
    /// Barometer samples.
    pub baro: u64,
    /// GNSS fixes.
    pub gnss: u64,
    /// Reference messages.
    pub reference: u64,
}

#[derive(Debug, Default, Clone, Copy)]
struct Prio {
    prio: u8,
    host_us: u64,
}

/// Take a message of priority `p` (lower is better) at host time `h`?
fn take(slot: &mut Option<Prio>, p: u8, h: u64) -> bool {
    match slot {
        Some(s) if p > s.prio && h.saturating_sub(s.host_us) < PRIORITY_HOLD_US => false,
        _ => {
            *slot = Some(Prio {
                prio: p,
                host_us: h,
            });
            true
        }
    }
}

/// Converts MAVLink messages of one board into sensor events (shared by the live source
/// and the `.tlog` converter).
#[derive(Debug, Default)]
pub struct Converter {
    /// The board's system id (learned).
    pub target: Option<(u8, u8)>,
    /// Clock.
    pub clock: BoardClock,
    /// Unix − boot, µs, from `SYSTEM_TIME`.
    pub unix_minus_boot_us: Option<i64>,
    /// Geoid separation (ellipsoid − MSL), m, from the latest fix that had both.
    pub geoid_sep_m: Option<f64>,
    /// Counters.
    pub stats: ConvertStats,
    imu_slot: Option<Prio>,
    baro_slot: Option<Prio>,
    gnss_slot: Option<Prio>,
    last: [u64; 4],
    warned_msl: bool,
}

const S_IMU: usize = 0;
const S_MAG: usize = 1;
const S_BARO: usize = 2;
const S_GNSS: usize = 3;

fn opt_acc(v: u32, scale: f64) -> Option<f64> {
    (v > 0).then(|| f64::from(v) * scale)
}

impl Converter {
    /// A converter that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    fn emit(&mut self, stream: usize, t_us: u64, ev: Event, out: &mut Vec<Timed>) {
        let ok = match &ev {
            Event::Imu(s) => s.validate().is_ok(),
            Event::Mag(s) => s.validate().is_ok(),
            Event::Baro(s) => s.validate().is_ok(),
            Event::Gnss(s) => s.validate().is_ok(),
            _ => true,
        };
        if !ok {
            self.stats.invalid += 1;
            return;
        }
        if t_us <= self.last[stream] && self.last[stream] != 0 {
            self.stats.stale_dropped += 1;
            return;
        }
        self.last[stream] = t_us;
        match stream {
            S_IMU => self.stats.imu += 1,
            S_MAG => self.stats.mag += 1,
            S_BARO => self.stats.baro += 1,
            _ => self.stats.gnss += 1,
        }
        out.push(Timed { t_us, ev });
    }

    /// Whether frames of `sys` are the board's (learning it from the first heartbeat of an
    /// autopilot, or the first sensor message).
    fn is_target(&mut self, f: &Frame) -> bool {
        if let Some((s, _)) = self.target {
            return s == f.system_id;
        }
        let learn = match &f.msg {
            MavMessage::HEARTBEAT(h) => {
                h.autopilot != apm::MavAutopilot::MAV_AUTOPILOT_INVALID
                    && f.component_id != OUR_COMPONENT
            }
            MavMessage::HIGHRES_IMU(_)
            | MavMessage::SCALED_IMU(_)
            | MavMessage::RAW_IMU(_)
            | MavMessage::GPS_RAW_INT(_)
            | MavMessage::SCALED_PRESSURE(_)
            | MavMessage::ATTITUDE(_) => true,
            _ => false,
        };
        if learn {
            self.target = Some((f.system_id, f.component_id));
            tracing::info!(
                system = f.system_id,
                component = f.component_id,
                "MAVLink board found"
            );
        }
        learn
    }

    #[allow(clippy::too_many_arguments)]
    fn imu(
        &mut self,
        prio: u8,
        board_us: u64,
        host_us: u64,
        gyro: [f64; 3],
        accel: [f64; 3],
        temp_c: Option<f64>,
        out: &mut Vec<Timed>,
    ) {
        if !take(&mut self.imu_slot, prio, host_us) {
            self.stats.shadowed += 1;
            return;
        }
        let t_us = self.clock.map(board_us, host_us);
        let s = ImuSample {
            t_us,
            data: ImuData::Rate {
                gyro_rad_s: gyro,
                accel_mps2: accel,
            },
            temp_c,
            clip: ClipFlags::default(),
        };
        self.emit(S_IMU, t_us, Event::Imu(s), out);
    }

    fn mag(&mut self, board_us: u64, host_us: u64, field_ut: [f64; 3], out: &mut Vec<Timed>) {
        if field_ut == [0.0; 3] {
            return; // no compass on this instance
        }
        let t_us = self.clock.map(board_us, host_us);
        self.emit(S_MAG, t_us, Event::Mag(MagSample { t_us, field_ut }), out);
    }

    fn baro(
        &mut self,
        prio: u8,
        board_us: u64,
        host_us: u64,
        hpa: f64,
        temp_c: Option<f64>,
        out: &mut Vec<Timed>,
    ) {
        if hpa <= 0.0 {
            return;
        }
        if !take(&mut self.baro_slot, prio, host_us) {
            self.stats.shadowed += 1;
            return;
        }
        let t_us = self.clock.map(board_us, host_us);
        let b = BaroSample {
            t_us,
            pressure_pa: hpa * 100.0,
            temp_c,
        };
        self.emit(S_BARO, t_us, Event::Baro(b), out);
    }

    /// Board time and UTC of a GNSS `time_usec` (Unix or boot time, 0 = unknown).
    fn gnss_time(&mut self, time_usec: u64, host_us: u64) -> (Option<u64>, Option<UtcTime>) {
        if time_usec >= UNIX_THRESHOLD_US {
            let utc = Some(UtcTime::from_unix_us(time_usec as i64));
            let board = match self.unix_minus_boot_us {
                Some(d) => Some((time_usec as i64 - d).max(0) as u64),
                None => self.clock.board_of_host(host_us),
            };
            (board, utc)
        } else if time_usec > 0 {
            let utc = self
                .unix_minus_boot_us
                .map(|d| UtcTime::from_unix_us(time_usec as i64 + d));
            (Some(time_usec), utc)
        } else {
            (self.clock.board_of_host(host_us), None)
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn gnss(
        &mut self,
        prio: u8,
        host_us: u64,
        time_usec: u64,
        fix_type: apm::GpsFixType,
        lat: i32,
        lon: i32,
        alt_mm: i32,
        alt_ellipsoid_mm: i32,
        eph: u16,
        epv: u16,
        vel: u16,
        cog: u16,
        sats: u8,
        h_acc: u32,
        v_acc: u32,
        vel_acc: u32,
        out: &mut Vec<Timed>,
    ) {
        use apm::GpsFixType as G;
        let fix = match fix_type {
            G::GPS_FIX_TYPE_2D_FIX => FixType::Fix2D,
            G::GPS_FIX_TYPE_3D_FIX | G::GPS_FIX_TYPE_STATIC | G::GPS_FIX_TYPE_PPP => FixType::Fix3D,
            G::GPS_FIX_TYPE_DGPS => FixType::Dgnss,
            G::GPS_FIX_TYPE_RTK_FLOAT => FixType::RtkFloat,
            G::GPS_FIX_TYPE_RTK_FIXED => FixType::RtkFixed,
            _ => FixType::NoFix,
        };
        let usable = fix >= FixType::Fix2D;
        // A receiver without a fix does not hold the priority.
        if usable && !take(&mut self.gnss_slot, prio, host_us) {
            self.stats.shadowed += 1;
            return;
        }
        if !usable && self.gnss_slot.is_some_and(|s| s.prio < prio) {
            self.stats.shadowed += 1;
            return;
        }
        let (board, utc) = self.gnss_time(time_usec, host_us);
        let Some(board) = board else {
            return; // no time base yet
        };
        let t_us = self.clock.sensor_of(board);
        let msl = f64::from(alt_mm) * 1e-3;
        let height = if alt_ellipsoid_mm != 0 {
            let h = f64::from(alt_ellipsoid_mm) * 1e-3;
            if usable {
                self.geoid_sep_m = Some(h - msl);
            }
            h
        } else {
            self.stats.gnss_height_msl_only += 1;
            if !self.warned_msl && usable {
                self.warned_msl = true;
                tracing::warn!("GPS_RAW_INT without alt_ellipsoid: the MSL height is published as the ellipsoidal one (no geoid separation from the board)");
            }
            msl
        };
        let known = |v: u16| (v != u16::MAX).then_some(v);
        let speed = known(vel).map(|v| f64::from(v) * 0.01);
        let course = known(cog).map(|c| f64::from(c) * 0.01);
        let (vn, ve) = match (speed, course) {
            (Some(s), Some(c)) => {
                let r = c.to_radians();
                (Some(s * r.cos()), Some(s * r.sin()))
            }
            _ => (None, None),
        };
        let g = GnssFix {
            t_us,
            utc,
            fix,
            num_sv: if sats == u8::MAX { 0 } else { sats },
            lat_deg: f64::from(lat) * 1e-7,
            lon_deg: f64::from(lon) * 1e-7,
            height_ellipsoid_m: height,
            height_msl_m: Some(msl),
            vel_n_mps: vn,
            vel_e_mps: ve,
            vel_d_mps: None,
            ground_speed_mps: speed,
            course_deg: course,
            hacc_m: opt_acc(h_acc, 1e-3),
            vacc_m: opt_acc(v_acc, 1e-3),
            sacc_mps: opt_acc(vel_acc, 1e-3),
            hdop: known(eph).map(|v| f64::from(v) * 0.01),
            vdop: known(epv).map(|v| f64::from(v) * 0.01),
            pdop: None,
        };
        self.emit(S_GNSS, t_us, Event::Gnss(g), out);
    }

    fn reference(
        &mut self,
        mut r: ReferenceJson,
        board_us: u64,
        host_us: u64,
        out: &mut Vec<Timed>,
    ) {
        r.t_us = self.clock.map(board_us, host_us);
        self.stats.reference += 1;
        out.push(Timed {
            t_us: r.t_us,
            ev: Event::Reference(r),
        });
    }

    /// Convert one frame received at host time `host_us` (µs, monotonic) into events.
    pub fn on_frame(&mut self, f: &Frame, host_us: u64, out: &mut Vec<Timed>) {
        if !self.is_target(f) {
            if !matches!(f.msg, MavMessage::HEARTBEAT(_)) {
                self.stats.other_system += 1;
            }
            return;
        }
        let sys = f.system_id;
        let ms = |t: u32| u64::from(t) * 1000;
        match &f.msg {
            MavMessage::HIGHRES_IMU(m) => {
                let u = m.fields_updated.bits();
                let all = |mask: u16| u == 0 || u & mask == mask;
                if all(0x3F) {
                    self.imu(
                        m.id,
                        m.time_usec,
                        host_us,
                        [m.xgyro.into(), m.ygyro.into(), m.zgyro.into()],
                        [m.xacc.into(), m.yacc.into(), m.zacc.into()],
                        (u == 0 || u & 0x1000 != 0).then_some(f64::from(m.temperature)),
                        out,
                    );
                }
                if u & 0x1C0 == 0x1C0 && m.id == 0 {
                    let f = [m.xmag, m.ymag, m.zmag].map(|g| f64::from(g) * 100.0);
                    self.mag(m.time_usec, host_us, f, out);
                }
                if u & 0x200 != 0 && m.id == 0 {
                    let t = (u & 0x1000 != 0).then_some(f64::from(m.temperature));
                    self.baro(10, m.time_usec, host_us, m.abs_pressure.into(), t, out);
                }
            }
            MavMessage::SCALED_IMU(m) => self.scaled_imu(
                20,
                ms(m.time_boot_ms),
                host_us,
                [m.xgyro, m.ygyro, m.zgyro],
                [m.xacc, m.yacc, m.zacc],
                [m.xmag, m.ymag, m.zmag],
                m.temperature,
                out,
            ),
            MavMessage::SCALED_IMU2(m) => self.scaled_imu(
                21,
                ms(m.time_boot_ms),
                host_us,
                [m.xgyro, m.ygyro, m.zgyro],
                [m.xacc, m.yacc, m.zacc],
                [m.xmag, m.ymag, m.zmag],
                m.temperature,
                out,
            ),
            MavMessage::SCALED_IMU3(m) => self.scaled_imu(
                22,
                ms(m.time_boot_ms),
                host_us,
                [m.xgyro, m.ygyro, m.zgyro],
                [m.xacc, m.yacc, m.zacc],
                [m.xmag, m.ymag, m.zmag],
                m.temperature,
                out,
            ),
            MavMessage::RAW_IMU(m) => self.scaled_imu(
                30u8.saturating_add(m.id),
                m.time_usec,
                host_us,
                [m.xgyro, m.ygyro, m.zgyro],
                [m.xacc, m.yacc, m.zacc],
                [m.xmag, m.ymag, m.zmag],
                m.temperature,
                out,
            ),
            MavMessage::SCALED_PRESSURE(m) => self.baro(
                0,
                ms(m.time_boot_ms),
                host_us,
                m.press_abs.into(),
                Some(f64::from(m.temperature) * 0.01),
                out,
            ),
            MavMessage::SCALED_PRESSURE2(m) => self.baro(
                1,
                ms(m.time_boot_ms),
                host_us,
                m.press_abs.into(),
                Some(f64::from(m.temperature) * 0.01),
                out,
            ),
            MavMessage::SCALED_PRESSURE3(m) => self.baro(
                2,
                ms(m.time_boot_ms),
                host_us,
                m.press_abs.into(),
                Some(f64::from(m.temperature) * 0.01),
                out,
            ),
            MavMessage::GPS_RAW_INT(m) => self.gnss(
                0,
                host_us,
                m.time_usec,
                m.fix_type,
                m.lat,
                m.lon,
                m.alt,
                m.alt_ellipsoid,
                m.eph,
                m.epv,
                m.vel,
                m.cog,
                m.satellites_visible,
                m.h_acc,
                m.v_acc,
                m.vel_acc,
                out,
            ),
            MavMessage::GPS2_RAW(m) => self.gnss(
                1,
                host_us,
                m.time_usec,
                m.fix_type,
                m.lat,
                m.lon,
                m.alt,
                m.alt_ellipsoid,
                m.eph,
                m.epv,
                m.vel,
                m.cog,
                m.satellites_visible,
                m.h_acc,
                m.v_acc,
                m.vel_acc,
                out,
            ),
            MavMessage::SYSTEM_TIME(m) if m.time_unix_usec >= UNIX_THRESHOLD_US => {
                self.unix_minus_boot_us =
                    Some(m.time_unix_usec as i64 - i64::from(m.time_boot_ms) * 1000);
            }
            MavMessage::ATTITUDE(m) => {
                let r = ReferenceJson {
                    message: "ATTITUDE",
                    system_id: sys,
                    roll_deg: Some(f64::from(m.roll).to_degrees()),
                    pitch_deg: Some(f64::from(m.pitch).to_degrees()),
                    yaw_deg: Some(common::geo::wrap_360(f64::from(m.yaw).to_degrees())),
                    rate_rad_s: Some([m.rollspeed.into(), m.pitchspeed.into(), m.yawspeed.into()]),
                    ..Default::default()
                };
                self.reference(r, ms(m.time_boot_ms), host_us, out);
            }
            MavMessage::GLOBAL_POSITION_INT(m) => {
                let msl = f64::from(m.alt) * 1e-3;
                let r = ReferenceJson {
                    message: "GLOBAL_POSITION_INT",
                    system_id: sys,
                    lat_deg: Some(f64::from(m.lat) * 1e-7),
                    lon_deg: Some(f64::from(m.lon) * 1e-7),
                    alt_msl_m: Some(msl),
                    h_m: self.geoid_sep_m.map(|n| msl + n),
                    rel_alt_m: Some(f64::from(m.relative_alt) * 1e-3),
                    vel_ned_mps: Some([
                        f64::from(m.vx) * 0.01,
                        f64::from(m.vy) * 0.01,
                        f64::from(m.vz) * 0.01,
                    ]),
                    yaw_deg: (m.hdg != u16::MAX).then(|| f64::from(m.hdg) * 0.01),
                    ..Default::default()
                };
                self.reference(r, ms(m.time_boot_ms), host_us, out);
            }
            MavMessage::LOCAL_POSITION_NED(m) => {
                let r = ReferenceJson {
                    message: "LOCAL_POSITION_NED",
                    system_id: sys,
                    pos_local_ned_m: Some([m.x.into(), m.y.into(), m.z.into()]),
                    vel_ned_mps: Some([m.vx.into(), m.vy.into(), m.vz.into()]),
                    ..Default::default()
                };
                self.reference(r, ms(m.time_boot_ms), host_us, out);
            }
            _ => {}
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn scaled_imu(
        &mut self,
        prio: u8,
        board_us: u64,
        host_us: u64,
        gyro_mrad: [i16; 3],
        acc_mg: [i16; 3],
        mag_mgauss: [i16; 3],
        temp_cdeg: i16,
        out: &mut Vec<Timed>,
    ) {
        let before = self.stats.shadowed;
        self.imu(
            prio,
            board_us,
            host_us,
            gyro_mrad.map(|v| f64::from(v) * 1e-3),
            acc_mg.map(|v| f64::from(v) * 1e-3 * G0),
            (temp_cdeg != 0).then_some(f64::from(temp_cdeg) * 0.01),
            out,
        );
        if self.stats.shadowed == before {
            self.mag(
                board_us,
                host_us,
                mag_mgauss.map(|v| f64::from(v) * 0.1),
                out,
            );
        }
    }
}

/// A stream the source asks the board for.
#[derive(Debug, Clone, Serialize)]
pub struct StreamRequest {
    /// Message name.
    pub message: &'static str,
    /// Message id.
    pub id: u32,
    /// Requested rate, Hz.
    pub rate_hz: f64,
    /// Requests sent.
    pub sent: u32,
    /// Result of the latest `COMMAND_ACK` (`MAV_RESULT` name), if any.
    pub result: Option<String>,
    /// Messages received in the last full second.
    pub received_hz: f64,
    #[serde(skip)]
    count: u64,
}

/// The streams requested by default: IMU at `imu_hz`, the rest at fixed rates.
pub fn default_requests(imu_hz: f64) -> Vec<StreamRequest> {
    let r = |message: &'static str, id: u32, rate_hz: f64| StreamRequest {
        message,
        id,
        rate_hz,
        sent: 0,
        result: None,
        received_hz: 0.0,
        count: 0,
    };
    vec![
        r("HIGHRES_IMU", 105, imu_hz),
        r("SCALED_PRESSURE", 29, 20.0),
        r("GPS_RAW_INT", 24, 10.0),
        r("SYSTEM_TIME", 2, 1.0),
        r("ATTITUDE", 30, 10.0),
        r("GLOBAL_POSITION_INT", 33, 5.0),
        r("LOCAL_POSITION_NED", 32, 5.0),
    ]
}

/// The status detail of a MAVLink source.
#[derive(Debug, Clone, Serialize)]
pub struct MavlinkDetail<'a> {
    /// The board `[system, component]`, once seen.
    pub board: Option<(u8, u8)>,
    /// Frame counters.
    pub frames: FrameStats,
    /// Conversion counters.
    pub samples: &'a ConvertStats,
    /// Silences over 1 s that ended.
    pub gaps: u32,
    /// Their total duration, s.
    pub gap_total_s: f64,
    /// Board reboots seen.
    pub reboots: u32,
    /// Host-clock fit of the board clock.
    pub clock: Option<ClockFit>,
    /// UTC known (`SYSTEM_TIME` seen).
    pub utc_known: bool,
    /// Geoid separation from the GNSS, m.
    pub geoid_sep_m: Option<f64>,
    /// Streams requested.
    pub requests: &'a [StreamRequest],
}

/// The live MAVLink source.
pub struct MavlinkSource {
    link: Transport,
    dec: FrameDecoder,
    conv: Converter,
    queue: VecDeque<Timed>,
    buf: Vec<u8>,
    t0: Instant,
    seq: u8,
    next_heartbeat: Instant,
    next_request: Option<Instant>,
    requests: Vec<StreamRequest>,
    rate_window: Instant,
    last_rx_us: Option<u64>,
    gaps: u32,
    gap_total_us: u64,
    udp_resumes: u32,
}

impl MavlinkSource {
    /// A source on `ep`, asking for the IMU at `imu_hz`.
    pub fn new(ep: MavEndpoint, imu_hz: f64) -> Self {
        let now = Instant::now();
        Self {
            link: Transport::new(ep),
            dec: FrameDecoder::new(),
            conv: Converter::new(),
            queue: VecDeque::new(),
            buf: vec![0; 4096],
            t0: now,
            seq: 0,
            next_heartbeat: now,
            next_request: None,
            requests: default_requests(imu_hz),
            rate_window: now,
            last_rx_us: None,
            gaps: 0,
            gap_total_us: 0,
            udp_resumes: 0,
        }
    }

    fn send(&mut self, msg: &MavMessage) {
        let bytes = encode_v2(OUR_SYSTEM, OUR_COMPONENT, self.seq, msg);
        self.seq = self.seq.wrapping_add(1);
        self.link.write(&bytes);
    }

    fn housekeeping(&mut self) {
        let now = Instant::now();
        if now >= self.next_heartbeat {
            self.next_heartbeat = now + Duration::from_secs(1);
            self.send(&MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: apm::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: apm::MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: apm::MavModeFlag::empty(),
                system_status: apm::MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        if now.duration_since(self.rate_window) >= Duration::from_secs(1) {
            let dt = now.duration_since(self.rate_window).as_secs_f64();
            self.rate_window = now;
            for r in &mut self.requests {
                r.received_hz = r.count as f64 / dt;
                r.count = 0;
            }
        }
        let Some((sys, comp)) = self.conv.target else {
            return;
        };
        if self.next_request.is_none_or(|t| now >= t) {
            self.next_request = Some(now + Duration::from_secs(5));
            let pending: Vec<(u32, f64)> = self
                .requests
                .iter()
                .filter(|r| r.sent == 0 || r.received_hz < 0.5 * r.rate_hz)
                .filter(|r| r.sent < 10)
                .map(|r| (r.id, r.rate_hz))
                .collect();
            for (id, hz) in pending {
                self.send(&MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
                    param1: id as f32,
                    param2: (1e6 / hz) as f32,
                    param3: 0.0,
                    param4: 0.0,
                    param5: 0.0,
                    param6: 0.0,
                    param7: 0.0,
                    command: apm::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    target_system: sys,
                    target_component: comp,
                    confirmation: 0,
                }));
                if let Some(r) = self.requests.iter_mut().find(|r| r.id == id) {
                    r.sent += 1;
                }
            }
        }
    }

    fn on_frames(&mut self, frames: Vec<Frame>, host_us: u64) {
        let mut out = Vec::new();
        for f in &frames {
            let id = ::mavlink::Message::message_id(&f.msg);
            if self.conv.target.is_none_or(|t| t.0 == f.system_id) {
                if let Some(r) = self.requests.iter_mut().find(|r| r.id == id) {
                    r.count += 1;
                }
            }
            if let MavMessage::COMMAND_ACK(a) = &f.msg {
                if a.command == apm::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                    // The ACK does not name the message: it answers the oldest request
                    // still without a result.
                    let res = format!("{:?}", a.result);
                    if let Some(r) = self
                        .requests
                        .iter_mut()
                        .find(|r| r.sent > 0 && r.result.is_none())
                    {
                        r.result = Some(res);
                    }
                }
            }
            self.conv.on_frame(f, host_us, &mut out);
        }
        self.queue.extend(out);
    }

    /// The converter (for tests and status).
    pub fn converter(&self) -> &Converter {
        &self.conv
    }
    /// Frame counters.
    pub fn frame_stats(&self) -> &FrameStats {
        self.dec.stats()
    }
}

impl Source for MavlinkSource {
    fn next_event(&mut self) -> Next {
        if let Some(t) = self.queue.pop_front() {
            return Next::Event(t);
        }
        self.housekeeping();
        let (n, reopened) = self.link.read_chunk(&mut self.buf);
        if reopened {
            self.dec.reset_link();
        }
        let host_us = self.t0.elapsed().as_micros() as u64;
        if n > 0 {
            if let Some(last) = self.last_rx_us {
                let silence = host_us.saturating_sub(last);
                if silence > GAP_US {
                    self.gaps += 1;
                    self.gap_total_us += silence;
                    if matches!(
                        self.link.ep,
                        MavEndpoint::UdpIn { .. } | MavEndpoint::UdpOut { .. }
                    ) {
                        self.udp_resumes += 1;
                    }
                    tracing::warn!(
                        silence_ms = silence / 1000,
                        "MAVLink link resumed after a gap"
                    );
                }
            }
            self.last_rx_us = Some(host_us);
            let mut frames = Vec::new();
            let Self { dec, buf, .. } = self;
            dec.push(&buf[..n], |f| frames.push(f));
            self.on_frames(frames, host_us);
        }
        match self.queue.pop_front() {
            Some(t) => Next::Event(t),
            None => Next::Idle,
        }
    }
    fn live(&self) -> bool {
        true
    }
    fn link_stats(&self) -> Option<LinkStats> {
        let s = self.dec.stats();
        Some(LinkStats {
            bytes: s.bytes,
            frames_ok: s.frames_ok,
            checksum_errors: s.crc_errors,
            lost_frames: s.seq_lost,
            resyncs: s.resyncs,
            reconnects: self.link.opened.saturating_sub(1) + self.udp_resumes,
        })
    }
    fn detail(&self) -> Option<serde_json::Value> {
        let d = MavlinkDetail {
            board: self.conv.target,
            frames: *self.dec.stats(),
            samples: &self.conv.stats,
            gaps: self.gaps,
            gap_total_s: self.gap_total_us as f64 * 1e-6,
            reboots: self.conv.clock.reboots,
            clock: self.conv.clock.fit(),
            utc_known: self.conv.unix_minus_boot_us.is_some(),
            geoid_sep_m: self.conv.geoid_sep_m,
            requests: &self.requests,
        };
        serde_json::to_value(d).ok()
    }
    fn describe(&self) -> String {
        format!("MAVLink flight controller on {}", self.link.ep)
    }
}

/// Requests in a map by name (status readers).
pub fn requests_by_name(r: &[StreamRequest]) -> BTreeMap<&'static str, f64> {
    r.iter().map(|r| (r.message, r.received_hz)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse() {
        let p = |s: &str| MavEndpoint::parse(s, s);
        assert_eq!(
            p("/dev/ttyACM0:115200").unwrap(),
            MavEndpoint::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 115_200
            }
        );
        assert_eq!(
            p("/dev/ttyUSB0@57600").unwrap(),
            MavEndpoint::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 57_600
            }
        );
        assert_eq!(
            p("/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange").unwrap(),
            MavEndpoint::Serial {
                path: "/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange".into(),
                baud: 115_200
            }
        );
        assert_eq!(
            p("udp:0.0.0.0:14550").unwrap(),
            MavEndpoint::UdpIn {
                bind: "0.0.0.0:14550".into()
            }
        );
        assert_eq!(
            p("udpout:192.168.1.2:14555").unwrap(),
            MavEndpoint::UdpOut {
                addr: "192.168.1.2:14555".into()
            }
        );
        assert_eq!(
            p("tcp:localhost:5760").unwrap(),
            MavEndpoint::Tcp {
                addr: "localhost:5760".into()
            }
        );
        for bad in ["udp:0.0.0.0", "tcp::5760", "udpout:h:x", "", "@9600"] {
            assert!(p(bad).is_err(), "{bad}");
        }
    }

    fn frame(msg: MavMessage) -> Frame {
        Frame {
            version: mavlink::MavlinkVersion::V2,
            system_id: 1,
            component_id: 1,
            seq: 0,
            signed: false,
            msg,
        }
    }

    fn highres(t_us: u64) -> MavMessage {
        MavMessage::HIGHRES_IMU(apm::HIGHRES_IMU_DATA {
            time_usec: t_us,
            xacc: 0.1,
            yacc: 0.2,
            zacc: -9.8,
            xgyro: 0.01,
            ygyro: 0.02,
            zgyro: 0.03,
            fields_updated: apm::HighresImuUpdatedFlags::from_bits_truncate(0x3F),
            ..Default::default()
        })
    }

    #[test]
    fn reboot_reanchors_and_duplicates_are_dropped() {
        let mut c = Converter::new();
        let mut out = Vec::new();
        for k in 1..=5u64 {
            c.on_frame(
                &frame(highres(10_000_000 + k * 10_000)),
                k * 10_000,
                &mut out,
            );
        }
        // A duplicate of the last sample (an old datagram): dropped.
        c.on_frame(&frame(highres(10_050_000)), 60_000, &mut out);
        assert_eq!(out.len(), 5);
        assert_eq!(c.stats.stale_dropped, 1);
        // Reboot: board time restarts near 0, 1 s of host time later.
        c.on_frame(&frame(highres(5_000)), 1_060_000, &mut out);
        c.on_frame(&frame(highres(15_000)), 1_070_000, &mut out);
        assert_eq!(out.len(), 7);
        assert_eq!(c.clock.reboots, 1);
        let t: Vec<u64> = out.iter().map(|e| e.t_us).collect();
        assert!(t.windows(2).all(|w| w[1] > w[0]), "{t:?}");
        // The new boot continues where the old one ended plus the 1.01 s of host time in
        // between, its samples 10 ms apart.
        assert!((t[5] as i64 - 11_060_000).abs() < 2_000, "{t:?}");
        assert_eq!(t[6] - t[5], 10_000);
    }

    #[test]
    fn scaled_imu_units_and_priority() {
        let mut c = Converter::new();
        let mut out = Vec::new();
        let scaled = MavMessage::SCALED_IMU(apm::SCALED_IMU_DATA {
            time_boot_ms: 1000,
            xacc: 0,
            yacc: 0,
            zacc: -1000,
            xgyro: 100,
            ygyro: 0,
            zgyro: 0,
            xmag: 200,
            ymag: 0,
            zmag: 400,
            temperature: 2550,
        });
        c.on_frame(&frame(scaled.clone()), 0, &mut out);
        assert_eq!(out.len(), 2);
        let Event::Imu(s) = &out[0].ev else { panic!() };
        let (w, a) = s.rate_and_force();
        assert!((w[0] - 0.1).abs() < 1e-12 && (a[2] + G0).abs() < 1e-9);
        assert_eq!(s.temp_c, Some(25.5));
        let Event::Mag(m) = &out[1].ev else { panic!() };
        assert_eq!(m.field_ut, [20.0, 0.0, 40.0]);
        // HIGHRES_IMU takes over; SCALED_IMU is then shadowed for a second.
        c.on_frame(&frame(highres(1_100_000)), 100_000, &mut out);
        c.on_frame(&frame(scaled), 200_000, &mut out);
        assert_eq!(out.len(), 3);
        assert_eq!(c.stats.shadowed, 1);
    }

    #[test]
    fn gps_raw_int_accuracies_or_hdop() {
        let mut c = Converter::new();
        let mut out = Vec::new();
        let gps = |h_acc: u32, alt_ellipsoid: i32| {
            MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
                time_usec: 2_000_000,
                lat: 481_234_567,
                lon: 115_000_000,
                alt: 500_000,
                eph: 120,
                epv: 180,
                vel: 1000,
                cog: 9000,
                fix_type: apm::GpsFixType::GPS_FIX_TYPE_3D_FIX,
                satellites_visible: 12,
                alt_ellipsoid,
                h_acc,
                v_acc: 2500,
                vel_acc: 300,
                hdg_acc: 0,
                yaw: 0,
            })
        };
        c.on_frame(&frame(gps(1500, 547_000)), 0, &mut out);
        let Event::Gnss(g) = &out[0].ev else { panic!() };
        assert_eq!(g.fix, FixType::Fix3D);
        assert!((g.lat_deg - 48.1234567).abs() < 1e-9);
        assert_eq!(g.height_ellipsoid_m, 547.0);
        assert_eq!(g.height_msl_m, Some(500.0));
        assert_eq!(
            (g.hacc_m, g.vacc_m, g.sacc_mps),
            (Some(1.5), Some(2.5), Some(0.3))
        );
        assert!((g.vel_e_mps.unwrap() - 10.0).abs() < 1e-9 && g.vel_n_mps.unwrap().abs() < 1e-9);
        assert_eq!(g.hdop, Some(1.2));
        assert_eq!(c.geoid_sep_m, Some(47.0));
        // No accuracies (MAVLink 1 or old firmware): None, HDOP stays.
        let mut m = gps(0, 0);
        if let MavMessage::GPS_RAW_INT(d) = &mut m {
            d.time_usec = 2_200_000;
            d.v_acc = 0;
            d.vel_acc = 0;
        }
        c.on_frame(&frame(m), 200_000, &mut out);
        let Event::Gnss(g) = &out[1].ev else { panic!() };
        assert_eq!((g.hacc_m, g.vacc_m, g.sacc_mps), (None, None, None));
        assert_eq!(g.hdop, Some(1.2));
        assert_eq!(g.height_ellipsoid_m, 500.0);
        assert_eq!(c.stats.gnss_height_msl_only, 1);
    }
}
