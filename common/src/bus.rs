//! Zenoh helpers shared by every uavnav process (feature `zenoh`).
//!
//! - [`BusArgs`]: the common command-line options (`--vehicle`, `--mode peer|client`,
//!   `--connect`, `--listen`, `--zenoh-config`, `--multicast-scouting`, `--zenoh-login`),
//!   flattened into each binary's `clap` arguments; [`Bus::open`] turns them into a session
//!   (`--zenoh-login FILE` / `UAVNAV_ZENOH_LOGIN`: the `user:password` sent to a router that
//!   asks for logins, kept out of the configuration file). Multicast scouting
//!   is **off** unless asked for; a peer without `--listen` listens on
//!   `tcp/127.0.0.1:0` (loopback, any port) so that peers find each other by gossip.
//! - [`Bus::publisher`] → [`TypedPublisher`]: puts [`crate::wire`] envelopes with a
//!   per-publisher sequence number and the QoS of [`Qos`] ([`Qos::SENSOR`], [`Qos::NAV`],
//!   [`Qos::HEALTH`], [`Qos::STATUS`]).
//! - [`Bus::subscribe`]: decodes envelopes of one type and calls back with a
//!   [`Received`]; payloads of another schema version, another kind, corrupt bodies or
//!   values failing [`crate::msg::Validate`] are **counted** in [`RejectStats`] and logged
//!   (at most one line per second per subscriber, with the running count) — never passed
//!   on, never a panic.
//! - Liveliness: [`Bus::declare_alive`] (token `alive/<node>`), [`Bus::watch_alive`]
//!   (appear/disappear callbacks, with history so tokens that already exist are reported).
//! - Heartbeat: [`Bus::spawn_heartbeat`] publishes a [`Heartbeat`] on `health/<node>` at a
//!   fixed period from shared [`NodeCounters`] until the returned [`HeartbeatTask`] is
//!   dropped.
//! - JSON commands on `cmd/<node>/<verb>`: [`Bus::query_json`] (client side) and
//!   [`query_body`], [`reply_json`], [`reply_error`] for queryables. Command payloads and
//!   replies are plain UTF-8 JSON (no envelope) so any Zenoh tool can issue them;
//!   `status/<node>` values are plain JSON too ([`Bus::put_json`]). A queryable replies
//!   on its **concrete** key (`cmd/eskf-a/status`, never the query's `cmd/*/status`), so
//!   a wildcard query gathers one reply per node instead of Zenoh consolidating them
//!   into one.
//!
//! Metadata: every sample says what it is. Envelopes are put with the encoding
//! [`crate::wire::postcard_encoding`] (`application/x-uavnav-postcard;kind=NavState;v=1`:
//! message kind and schema version, the type named as in `schema/uavnav-v<N>.json`), JSON
//! values and replies with `application/json`, error replies with `text/plain`.
//! [`BusArgs::to_config`] turns Zenoh's timestamping on, so every put carries the
//! session's HLC timestamp (NTP64 time of publication plus the session id), which
//! subscribers, recorders and other Zenoh tools see as the sample's timestamp.
//!
//! Process set-up: every uavnav binary calls [`init_process`] first thing in `main` (before
//! any thread exists): unless the user set `ZENOH_RUNTIME`, it puts all of Zenoh's internal
//! tasks (link reception, transmission, acceptor, application) on **one** thread
//! ([`ZENOH_RUNTIME_DEFAULT`]). Zenoh's default spreads them over five runtimes, so each
//! message crossed two or three threads (a futex or eventfd wake-up each); at IMU rates
//! those wake-ups, not the estimators, were the CPU use of a process. Measured with
//! `uavnav-latency-bench --rate 500` (release build, same run): CPU per worker 6.9–7.9 % →
//! 2.6–4.0 % of a core, median latency 376–417 µs → 188–225 µs.
//!
//! Zenoh needs a multi-thread tokio runtime (`#[tokio::main]` default flavour). Sync
//! calls ([`TypedPublisher::put`]) may be made from any thread, including plain
//! `std::thread`s and Zenoh callbacks.
//!
//! ```no_run
//! # async fn f() -> Result<(), common::bus::BusError> {
//! use common::bus::{Bus, BusArgs, Qos};
//! use common::msg::ImuSample;
//! use common::keys::RawTopic;
//! let bus = Bus::open(&BusArgs::default()).await?;
//! let imu = bus.publisher::<ImuSample>(&bus.keys().raw(RawTopic::Imu), Qos::SENSOR).await?;
//! let _sub = bus
//!     .subscribe::<ImuSample, _>(&bus.keys().raw(RawTopic::Imu), |r| println!("{}", r.msg.t_us))
//!     .await?;
//! # Ok(()) }
//! ```

use std::marker::PhantomData;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Query;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::keys::{Keys, NameError};

/// The Zenoh runtime layout [`init_process`] installs when `ZENOH_RUNTIME` is not set:
/// reception, transmission, acceptor and application tasks handed over to the network
/// runtime, which has one worker thread (syntax of the `zenoh-runtime` crate).
pub const ZENOH_RUNTIME_DEFAULT: &str = "(rx: (handover: net), tx: (handover: net), \
acc: (handover: net), app: (handover: net), net: (worker_threads: 1))";

/// How long (µs) a droppable sample may wait for a free transmission batch before it is
/// dropped, in the configuration [`BusArgs::to_config`] builds when no file is given.
pub const DROP_WAIT_US: u64 = 5_000;

/// Prepare a uavnav process for Zenoh; call it first in `main`, before any thread is
/// started (it may set an environment variable). Sets `ZENOH_RUNTIME` to
/// [`ZENOH_RUNTIME_DEFAULT`] unless the user set it; an empty value (or `()`) selects
/// Zenoh's own default layout. Returns the layout in use (`None`: Zenoh's default).
pub fn init_process() -> Option<String> {
    // Single-threaded at this point by the contract above, so setting the variable is sound.
    match std::env::var("ZENOH_RUNTIME") {
        Ok(v) if v.trim().is_empty() || v.trim() == "()" => {
            // Zenoh refuses an empty value; `()` is its default.
            std::env::set_var("ZENOH_RUNTIME", "()");
            None
        }
        Ok(v) => Some(v),
        Err(_) => {
            std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIME_DEFAULT);
            Some(ZENOH_RUNTIME_DEFAULT.to_string())
        }
    }
}
use crate::msg::{
    BaroSample, GnssFix, HealthState, Heartbeat, ImuBatch, ImuSample, InvalidField, LinkStats,
    MagSample, NavState, NodeRole, SelectedNav, Validate, VibrationMetrics,
};
use crate::wire::{self, Header, Message, WireError};

/// Errors of the bus helpers.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// Zenoh refused the configuration or an operation.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A name for a key is not acceptable.
    #[error("bad name: {0}")]
    Name(#[from] NameError),
    /// A JSON payload could not be encoded or decoded.
    #[error("json: {0}")]
    Json(String),
    /// A query got no reply in time.
    #[error("no reply from `{0}` within the timeout")]
    NoReply(String),
}

fn zerr(e: impl std::fmt::Display) -> BusError {
    BusError::Zenoh(e.to_string())
}

/// Zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Mode {
    /// Peer: talks to other peers directly (loopback demo, tests).
    #[default]
    Peer,
    /// Client: talks through a router (aircraft `zenohd`).
    Client,
    /// Router (for tests and tools that must relay for clients).
    Router,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// Command-line options shared by every process that joins the bus.
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// Vehicle name: every key starts with `uavnav/<vehicle>/`.
    #[arg(long, default_value = "ul-01", env = "UAVNAV_VEHICLE")]
    pub vehicle: String,
    /// Zenoh mode.
    #[arg(long, value_enum, default_value_t = Mode::Peer)]
    pub mode: Mode,
    /// Endpoint to connect to (repeatable), e.g. `tcp/127.0.0.1:7447`.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable), e.g. `tcp/127.0.0.1:7448`. A peer without any
    /// listens on `tcp/127.0.0.1:0`.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 configuration file; the options above override it.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Enable multicast scouting (off by default).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// Log in to the router with the `user:password` on the first line of this file
    /// (Zenoh user/password authentication; the secret stays out of the configuration).
    #[arg(long = "zenoh-login", value_name = "FILE", env = "UAVNAV_ZENOH_LOGIN")]
    pub zenoh_login: Option<PathBuf>,
    /// Every sample through Zenoh shared memory to the processes of this machine that
    /// also ask for it (needs a build with the `shm` feature; a floor option of the
    /// latency bench).
    #[arg(long, env = "UAVNAV_SHM")]
    pub shm: bool,
}

impl Default for BusArgs {
    fn default() -> Self {
        Self {
            vehicle: "ul-01".into(),
            mode: Mode::Peer,
            connect: Vec::new(),
            listen: Vec::new(),
            zenoh_config: None,
            multicast_scouting: false,
            zenoh_login: None,
            shm: false,
        }
    }
}

impl BusArgs {
    /// The Zenoh configuration these options describe.
    pub fn to_config(&self) -> Result<zenoh::Config, BusError> {
        let mut c = match &self.zenoh_config {
            Some(p) => zenoh::Config::from_file(p).map_err(zerr)?,
            None => zenoh::Config::default(),
        };
        fn j<S: serde::Serialize + ?Sized>(v: &S) -> String {
            serde_json::to_string(v).unwrap_or_default()
        }
        c.insert_json5("mode", &j(self.mode.as_str()))
            .map_err(zerr)?;
        if !self.connect.is_empty() {
            c.insert_json5("connect/endpoints", &j(&self.connect))
                .map_err(zerr)?;
        }
        if !self.listen.is_empty() {
            c.insert_json5("listen/endpoints", &j(&self.listen))
                .map_err(zerr)?;
        } else if self.zenoh_config.is_none() && self.mode == Mode::Peer {
            c.insert_json5("listen/endpoints", r#"["tcp/127.0.0.1:0"]"#)
                .map_err(zerr)?;
        }
        if self.zenoh_config.is_none() {
            // Transmission queues: Zenoh's default of 2 batches per priority with 1 ms of
            // waiting before a droppable sample is dropped lost sensor and nav samples on a
            // loaded 2-core machine (a few per 30 s at 1 kHz) with no network congestion at
            // all, only a busy CPU. 16 batches (the maximum) and 5 ms ride out scheduling
            // delays while still dropping, not blocking, under real congestion.
            for prio in [
                "real_time",
                "interactive_high",
                "interactive_low",
                "data_high",
            ] {
                c.insert_json5(&format!("transport/link/tx/queue/size/{prio}"), "16")
                    .map_err(zerr)?;
            }
            c.insert_json5(
                "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                &j(&DROP_WAIT_US),
            )
            .map_err(zerr)?;
        }
        // `--shm`: every sample through Zenoh shared memory between processes of
        // this machine (the transport optimisation with no size threshold: our messages
        // are 60–450 bytes, below its default of 3072). A floor option of the latency
        // bench (`-shm`), built only with the `shm` feature.
        if self.shm {
            if !cfg!(feature = "shm") {
                return Err(BusError::Zenoh(
                    "--shm (UAVNAV_SHM): this program was built without the `shm` feature (cargo build --release --features uavnav-deploy/shm …)".into(),
                ));
            }
            for (k, v) in [
                ("transport/shared_memory/enabled", "true"),
                ("transport/shared_memory/mode", r#""init""#),
                (
                    "transport/shared_memory/transport_optimization/enabled",
                    "true",
                ),
                (
                    "transport/shared_memory/transport_optimization/message_size_threshold",
                    "1",
                ),
            ] {
                c.insert_json5(k, v).map_err(zerr)?;
            }
        }
        // Every sample carries its publication time (the session's HLC), whatever the
        // file says: recorders, monitors and other Zenoh tools rely on it.
        c.insert_json5("timestamping/enabled", "true")
            .map_err(zerr)?;
        if self.multicast_scouting || self.zenoh_config.is_none() {
            c.insert_json5(
                "scouting/multicast/enabled",
                if self.multicast_scouting {
                    "true"
                } else {
                    "false"
                },
            )
            .map_err(zerr)?;
        }
        if let Some(p) = &self.zenoh_login {
            let (user, password) = read_login(p)?;
            c.insert_json5("transport/auth/usrpwd/user", &j(&user))
                .map_err(zerr)?;
            c.insert_json5("transport/auth/usrpwd/password", &j(&password))
                .map_err(zerr)?;
        }
        Ok(c)
    }

    /// Arguments that reproduce these options on another process's command line.
    pub fn to_cli(&self) -> Vec<String> {
        let mut v = vec![
            "--vehicle".into(),
            self.vehicle.clone(),
            "--mode".into(),
            self.mode.as_str().into(),
        ];
        for e in &self.connect {
            v.push("--connect".into());
            v.push(e.clone());
        }
        for e in &self.listen {
            v.push("--listen".into());
            v.push(e.clone());
        }
        if let Some(p) = &self.zenoh_config {
            v.push("--zenoh-config".into());
            v.push(p.display().to_string());
        }
        if self.multicast_scouting {
            v.push("--multicast-scouting".into());
        }
        if let Some(p) = &self.zenoh_login {
            v.push("--zenoh-login".into());
            v.push(p.display().to_string());
        }
        if self.shm {
            v.push("--shm".into());
        }
        v
    }
}

/// The `user:password` on the first line of a login file (`--zenoh-login`).
pub fn read_login(p: &std::path::Path) -> Result<(String, String), BusError> {
    let t = std::fs::read_to_string(p)
        .map_err(|e| BusError::Zenoh(format!("login file {}: {e}", p.display())))?;
    let line = t.lines().next().unwrap_or("").trim();
    match line.split_once(':') {
        Some((u, pw)) if !u.is_empty() && !pw.is_empty() => Ok((u.to_string(), pw.to_string())),
        _ => Err(BusError::Zenoh(format!(
            "login file {}: the first line must be user:password",
            p.display()
        ))),
    }
}

/// Quality of service of a publisher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Zenoh priority.
    pub priority: Priority,
    /// Drop or block when the link is congested.
    pub congestion: CongestionControl,
    /// Send without batching.
    pub express: bool,
}

impl Qos {
    /// Raw sensor streams: real-time priority, express, dropped on congestion (a late
    /// sample is worthless; blocking would delay the next one).
    pub const SENSOR: Qos = Qos {
        priority: Priority::RealTime,
        congestion: CongestionControl::Drop,
        express: true,
    };
    /// Raw sensor streams of an unpaced replay (`sensor-publisher --fast`): like
    /// [`Qos::SENSOR`] but blocking on congestion. Such a replay has no deadline; it goes as
    /// fast as the slowest subscriber takes it, and dropping would lose recorded samples
    /// silently (a 2 s, 1 kHz replay on a loaded 2-core machine lost 22 % of them).
    pub const SENSOR_UNPACED: Qos = Qos {
        priority: Priority::RealTime,
        congestion: CongestionControl::Block,
        express: true,
    };
    /// Navigation solutions (`nav/<id>`, `nav/selected`): like sensors, one level lower
    /// so raw data is never queued behind solutions.
    pub const NAV: Qos = Qos {
        priority: Priority::InteractiveHigh,
        congestion: CongestionControl::Drop,
        express: true,
    };
    /// Heartbeats: high priority (their absence means failure), express, dropped on
    /// congestion.
    pub const HEALTH: Qos = Qos {
        priority: Priority::InteractiveHigh,
        congestion: CongestionControl::Drop,
        express: true,
    };
    /// Status and statistics: ordinary data, batched, blocking on congestion.
    pub const STATUS: Qos = Qos {
        priority: Priority::Data,
        congestion: CongestionControl::Block,
        express: false,
    };
}

/// A message type the bus can carry and check.
pub trait BusMessage: Message + Send + 'static {
    /// Check the decoded value (finite, in range).
    fn check(&self) -> Result<(), InvalidField>;
}

macro_rules! bus_msg_validate {
    ($($t:ty),*) => {$(
        impl BusMessage for $t {
            fn check(&self) -> Result<(), InvalidField> { self.validate() }
        }
    )*};
}
bus_msg_validate!(ImuSample, ImuBatch, MagSample, BaroSample, GnssFix, NavState);

impl BusMessage for SelectedNav {
    fn check(&self) -> Result<(), InvalidField> {
        self.nav.validate()
    }
}
impl BusMessage for Heartbeat {
    fn check(&self) -> Result<(), InvalidField> {
        Ok(())
    }
}
impl BusMessage for VibrationMetrics {
    fn check(&self) -> Result<(), InvalidField> {
        let ok = self
            .accel_rms_mps2
            .iter()
            .chain(self.gyro_rms_rad_s.iter())
            .chain(core::iter::once(&self.accel_peak_mps2))
            .all(|v| v.is_finite() && *v >= 0.0);
        if ok {
            Ok(())
        } else {
            Err(InvalidField { field: "vibration" })
        }
    }
}

/// Counts of payloads a subscriber refused, by cause.
#[derive(Debug, Default)]
pub struct RejectStats {
    /// Accepted messages.
    pub accepted: AtomicU64,
    /// Shorter than a header or without the magic bytes.
    pub not_uavnav: AtomicU64,
    /// Another schema version.
    pub wrong_version: AtomicU64,
    /// Another message kind than the key carries.
    pub wrong_kind: AtomicU64,
    /// Body does not decode, or trailing bytes.
    pub corrupt: AtomicU64,
    /// Decoded but failing validation (NaN, out of range).
    pub invalid: AtomicU64,
    last_log: Mutex<Option<Instant>>,
}

impl RejectStats {
    /// Total refused payloads.
    pub fn rejected(&self) -> u64 {
        self.not_uavnav.load(Ordering::Relaxed)
            + self.wrong_version.load(Ordering::Relaxed)
            + self.wrong_kind.load(Ordering::Relaxed)
            + self.corrupt.load(Ordering::Relaxed)
            + self.invalid.load(Ordering::Relaxed)
    }

    /// Accepted messages.
    pub fn accepted(&self) -> u64 {
        self.accepted.load(Ordering::Relaxed)
    }

    fn count(&self, e: &Rejection) {
        let c = match e {
            Rejection::Wire(WireError::Short(_) | WireError::Magic) => &self.not_uavnav,
            Rejection::Wire(WireError::Version { .. }) => &self.wrong_version,
            Rejection::Wire(WireError::Kind { .. }) => &self.wrong_kind,
            Rejection::Wire(_) => &self.corrupt,
            Rejection::Invalid(_) => &self.invalid,
        };
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// Log `e` unless a line was logged less than a second ago.
    fn log(&self, key: &str, e: &Rejection) {
        let now = Instant::now();
        let Ok(mut last) = self.last_log.lock() else {
            return;
        };
        if last.is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1)) {
            *last = Some(now);
            tracing::warn!(
                key,
                rejected_total = self.rejected(),
                "ignored payload: {e} (further rejections on this key are counted, logged at most once per second)"
            );
        }
    }
}

/// Why a payload was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    /// Envelope error.
    #[error("{0}")]
    Wire(WireError),
    /// Decoded value failed validation.
    #[error("{0}")]
    Invalid(InvalidField),
}

/// Decode and check one payload (what [`Bus::subscribe`] does per sample).
pub fn decode_checked<T: BusMessage>(bytes: &[u8]) -> Result<(Header, T), Rejection> {
    let (h, m) = wire::decode::<T>(bytes).map_err(Rejection::Wire)?;
    m.check().map_err(Rejection::Invalid)?;
    Ok((h, m))
}

/// A message received by [`Bus::subscribe`].
#[derive(Debug, Clone)]
pub struct Received<T> {
    /// Key it arrived on.
    pub key: KeyExpr<'static>,
    /// Envelope header (sequence number).
    pub header: Header,
    /// The message.
    pub msg: T,
    /// Local arrival time.
    pub at: Instant,
}

/// Publisher of one message type on one key, numbering its messages.
pub struct TypedPublisher<T> {
    publisher: Publisher<'static>,
    seq: AtomicU32,
    _t: PhantomData<fn(&T)>,
}

impl<T: BusMessage> TypedPublisher<T> {
    /// Publish `msg` with the next sequence number (returned). Does not block on
    /// congestion for the `Drop` QoS classes.
    pub fn put(&self, msg: &T) -> Result<u32, BusError> {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed);
        self.publisher
            .put(wire::encode(msg, seq))
            .wait()
            .map_err(zerr)?;
        Ok(seq)
    }

    /// Publish an already encoded payload as is (tests of bad input, relays).
    pub fn put_raw(&self, bytes: Vec<u8>) -> Result<(), BusError> {
        self.publisher.put(bytes).wait().map_err(zerr)
    }

    /// Number of messages published (the next sequence number).
    pub fn next_seq(&self) -> u32 {
        self.seq.load(Ordering::Relaxed)
    }

    /// The key.
    pub fn key(&self) -> &str {
        self.publisher.key_expr().as_str()
    }
}

/// Shared counters of a node, read by its heartbeat.
#[derive(Debug)]
pub struct NodeCounters {
    /// Messages received / processed.
    pub msgs_in: AtomicU64,
    /// Messages published.
    pub msgs_out: AtomicU64,
    /// Messages refused.
    pub msgs_rejected: AtomicU64,
    state: AtomicU8,
    link: Mutex<Option<LinkStats>>,
    started: Instant,
}

impl Default for NodeCounters {
    fn default() -> Self {
        Self {
            msgs_in: AtomicU64::new(0),
            msgs_out: AtomicU64::new(0),
            msgs_rejected: AtomicU64::new(0),
            state: AtomicU8::new(0),
            link: Mutex::new(None),
            started: Instant::now(),
        }
    }
}

impl NodeCounters {
    /// Set the health state reported by the heartbeat.
    pub fn set_state(&self, s: HealthState) {
        self.state.store(s as u8, Ordering::Relaxed);
    }
    /// The health state.
    pub fn state(&self) -> HealthState {
        match self.state.load(Ordering::Relaxed) {
            1 => HealthState::Ok,
            2 => HealthState::Degraded,
            3 => HealthState::Failed,
            _ => HealthState::Starting,
        }
    }
    /// Set the link statistics reported by the heartbeat.
    pub fn set_link(&self, l: Option<LinkStats>) {
        if let Ok(mut g) = self.link.lock() {
            *g = l;
        }
    }
    /// Time since the counters were created.
    pub fn uptime(&self) -> Duration {
        self.started.elapsed()
    }
    /// The heartbeat these counters describe.
    pub fn heartbeat(&self, node: &str, role: NodeRole) -> Heartbeat {
        Heartbeat {
            node: crate::msg::name(node).unwrap_or_default(),
            role,
            state: self.state(),
            uptime_ms: self.started.elapsed().as_millis() as u64,
            msgs_in: self.msgs_in.load(Ordering::Relaxed),
            msgs_out: self.msgs_out.load(Ordering::Relaxed),
            msgs_rejected: self.msgs_rejected.load(Ordering::Relaxed),
            link: self.link.lock().ok().and_then(|g| *g),
        }
    }
}

/// A running heartbeat; stops when dropped.
pub struct HeartbeatTask {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for HeartbeatTask {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// An open bus: the Zenoh session and the key space of one vehicle.
#[derive(Clone)]
pub struct Bus {
    session: Session,
    keys: Keys,
}

impl Bus {
    /// Open a session as `args` describe.
    pub async fn open(args: &BusArgs) -> Result<Self, BusError> {
        let keys = Keys::new(&args.vehicle)?;
        let session = zenoh::open(args.to_config()?).await.map_err(zerr)?;
        Ok(Self { session, keys })
    }

    /// Wrap an existing session.
    pub fn from_session(session: Session, vehicle: &str) -> Result<Self, BusError> {
        Ok(Self {
            session,
            keys: Keys::new(vehicle)?,
        })
    }

    /// The Zenoh session.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The key space.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// Declare a typed publisher on `key`.
    pub async fn publisher<T: BusMessage>(
        &self,
        key: &str,
        qos: Qos,
    ) -> Result<TypedPublisher<T>, BusError> {
        let publisher = self
            .session
            .declare_publisher(key.to_string())
            .priority(qos.priority)
            .congestion_control(qos.congestion)
            .express(qos.express)
            .encoding(encoding_of(T::KIND))
            .await
            .map_err(zerr)?;
        Ok(TypedPublisher {
            publisher,
            seq: AtomicU32::new(0),
            _t: PhantomData,
        })
    }

    /// Subscribe to `key_expr` (wildcards allowed) for messages of type `T`; `f` is called
    /// from a Zenoh thread for each accepted one. Refusals are counted in the returned
    /// [`RejectStats`] (and logged). Dropping the subscriber ends the subscription.
    pub async fn subscribe<T, F>(
        &self,
        key_expr: &str,
        f: F,
    ) -> Result<(Subscriber<()>, Arc<RejectStats>), BusError>
    where
        T: BusMessage,
        F: Fn(Received<T>) + Send + Sync + 'static,
    {
        self.subscribe_filtered(key_expr, |_| true, f).await
    }

    /// Like [`Bus::subscribe`], but samples whose key fails `accept_key` are skipped
    /// before decoding (e.g. `nav/*` without `nav/selected`, which carries another type).
    pub async fn subscribe_filtered<T, P, F>(
        &self,
        key_expr: &str,
        accept_key: P,
        f: F,
    ) -> Result<(Subscriber<()>, Arc<RejectStats>), BusError>
    where
        T: BusMessage,
        P: Fn(&str) -> bool + Send + Sync + 'static,
        F: Fn(Received<T>) + Send + Sync + 'static,
    {
        let stats = Arc::new(RejectStats::default());
        let st = stats.clone();
        let sub = self
            .session
            .declare_subscriber(key_expr.to_string())
            .callback(move |sample| {
                if sample.kind() != SampleKind::Put || !accept_key(sample.key_expr().as_str()) {
                    return;
                }
                let at = Instant::now();
                let bytes = sample.payload().to_bytes();
                match decode_checked::<T>(&bytes) {
                    Ok((header, msg)) => {
                        st.accepted.fetch_add(1, Ordering::Relaxed);
                        f(Received {
                            key: sample.key_expr().clone(),
                            header,
                            msg,
                            at,
                        })
                    }
                    Err(e) => {
                        st.count(&e);
                        st.log(sample.key_expr().as_str(), &e);
                    }
                }
            })
            .await
            .map_err(zerr)?;
        Ok((sub, stats))
    }

    /// Declare the liveliness token `alive/<node>`; it disappears when dropped or when
    /// the process dies.
    pub async fn declare_alive(&self, node: &str) -> Result<LivelinessToken, BusError> {
        crate::keys::validate_name(node)?;
        self.session
            .liveliness()
            .declare_token(self.keys.alive(node))
            .await
            .map_err(zerr)
    }

    /// Watch `alive/*`: `f(node, alive)` for each token that exists now or appears later
    /// (`true`) and each that disappears (`false`).
    pub async fn watch_alive<F>(&self, f: F) -> Result<Subscriber<()>, BusError>
    where
        F: Fn(&str, bool) + Send + Sync + 'static,
    {
        let keys = self.keys.clone();
        self.session
            .liveliness()
            .declare_subscriber(self.keys.alive_all())
            .history(true)
            .callback(move |s| {
                if let Some(node) = keys.node_of(s.key_expr().as_str()) {
                    f(node, s.kind() == SampleKind::Put);
                }
            })
            .await
            .map_err(zerr)
    }

    /// Publish `counters.heartbeat(node, role)` on `health/<node>` every `period` from a
    /// background thread until the returned task is dropped.
    pub async fn spawn_heartbeat(
        &self,
        node: &str,
        role: NodeRole,
        period: Duration,
        counters: Arc<NodeCounters>,
    ) -> Result<HeartbeatTask, BusError> {
        crate::keys::validate_name(node)?;
        let publisher = self
            .publisher::<Heartbeat>(&self.keys.health(node), Qos::HEALTH)
            .await?;
        let stop = Arc::new(AtomicBool::new(false));
        let st = stop.clone();
        let node = node.to_string();
        let thread = std::thread::Builder::new()
            .name(format!("heartbeat-{node}"))
            .spawn(move || {
                let mut next = Instant::now();
                while !st.load(Ordering::Relaxed) {
                    if let Err(e) = publisher.put(&counters.heartbeat(&node, role)) {
                        tracing::debug!("heartbeat not sent: {e}");
                    }
                    next += period;
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    } else {
                        next = now;
                    }
                }
            })
            .map_err(|e| BusError::Zenoh(format!("cannot start heartbeat thread: {e}")))?;
        Ok(HeartbeatTask {
            stop,
            thread: Some(thread),
        })
    }

    /// Put a JSON value (no envelope) on `key`, e.g. `status/<node>`.
    pub async fn put_json<S: serde::Serialize>(&self, key: &str, v: &S) -> Result<(), BusError> {
        let body = serde_json::to_vec(v).map_err(|e| BusError::Json(e.to_string()))?;
        self.session
            .put(key.to_string(), body)
            .encoding(Encoding::APPLICATION_JSON)
            .priority(Qos::STATUS.priority)
            .await
            .map_err(zerr)
    }

    /// Send a query with an optional JSON body to `key` and collect the JSON replies
    /// (each `Ok(value)` or `Err(error text)`), waiting at most `timeout`.
    pub async fn query_json(
        &self,
        key: &str,
        body: Option<&serde_json::Value>,
        timeout: Duration,
    ) -> Result<Vec<(String, Result<serde_json::Value, String>)>, BusError> {
        let mut get = self.session.get(key.to_string()).timeout(timeout);
        if let Some(b) = body {
            get = get
                .payload(serde_json::to_vec(b).map_err(|e| BusError::Json(e.to_string()))?)
                .encoding(Encoding::APPLICATION_JSON);
        }
        let replies = get.await.map_err(zerr)?;
        let mut out = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            match r.result() {
                Ok(s) => {
                    let v = serde_json::from_slice(&s.payload().to_bytes())
                        .map_err(|e| format!("reply is not JSON: {e}"));
                    out.push((s.key_expr().as_str().to_string(), v));
                }
                Err(e) => {
                    let text = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                    out.push((key.to_string(), Err(text)));
                }
            }
        }
        if out.is_empty() {
            return Err(BusError::NoReply(key.to_string()));
        }
        Ok(out)
    }
}

/// The JSON body of a query, if it has one. A body that is not JSON is an error (reply
/// with [`reply_error`]).
pub fn query_body(q: &Query) -> Result<Option<serde_json::Value>, String> {
    match q.payload() {
        None => Ok(None),
        Some(p) if p.is_empty() => Ok(None),
        Some(p) => serde_json::from_slice(&p.to_bytes())
            .map(Some)
            .map_err(|e| format!("query body is not JSON: {e}")),
    }
}

/// The Zenoh encoding of envelopes of `kind` ([`crate::wire::postcard_encoding`]).
pub fn encoding_of(kind: wire::MsgKind) -> Encoding {
    Encoding::from(wire::postcard_encoding(kind))
}

/// The encoding a payload should be put with: [`encoding_of`] its kind for an envelope
/// of this schema version, `application/json` for JSON, `zenoh/bytes` otherwise (for
/// relays of recorded payloads).
pub fn encoding_for_payload(bytes: &[u8]) -> Encoding {
    match wire::read_header(bytes)
        .ok()
        .and_then(|h| wire::MsgKind::from_u8(h.kind))
    {
        Some(k) if k != wire::MsgKind::Json => encoding_of(k),
        _ => match bytes.iter().find(|b| !b.is_ascii_whitespace()) {
            Some(b'{' | b'[') if serde_json::from_slice::<serde_json::Value>(bytes).is_ok() => {
                Encoding::APPLICATION_JSON
            }
            _ => Encoding::ZENOH_BYTES,
        },
    }
}

/// Check that `key` is concrete (no wildcard) and intersects the query's key: the key a
/// queryable must reply on.
fn reply_key(q: &Query, key: &str) -> Result<KeyExpr<'static>, BusError> {
    let k = KeyExpr::try_from(key.to_string()).map_err(zerr)?;
    if key.contains('*') || key.contains('$') {
        return Err(BusError::Zenoh(format!(
            "reply key `{key}` is not concrete (a wildcard query would lose replies)"
        )));
    }
    if !q.key_expr().intersects(&k) {
        return Err(BusError::Zenoh(format!(
            "reply key `{key}` does not match the query `{}`",
            q.key_expr()
        )));
    }
    Ok(k)
}

/// Reply to `q` with a JSON value (`application/json`) on `key`, the queryable's
/// concrete key (e.g. `cmd/eskf-a/status` for a query on `cmd/*/status`): replies on
/// distinct keys are all delivered to a wildcard query.
pub fn reply_json<S: serde::Serialize>(q: &Query, key: &str, v: &S) -> Result<(), BusError> {
    let body = serde_json::to_vec(v).map_err(|e| BusError::Json(e.to_string()))?;
    q.reply(reply_key(q, key)?, body)
        .encoding(Encoding::APPLICATION_JSON)
        .wait()
        .map_err(zerr)
}

/// Hand `item` to a bounded channel without blocking the thread that has it (a Zenoh
/// callback): a full channel drops it and counts it in `dropped`, and this returns false.
/// A closed channel (the consumer is shutting down) drops it silently.
pub fn offer<T>(tx: &std::sync::mpsc::SyncSender<T>, dropped: &AtomicU64, item: T) -> bool {
    match tx.try_send(item) {
        Err(std::sync::mpsc::TrySendError::Full(_)) => {
            dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
        _ => true,
    }
}

/// Reply to `q` with an error text (`text/plain`).
pub fn reply_error(q: &Query, msg: &str) -> Result<(), BusError> {
    q.reply_err(msg.to_string())
        .encoding(Encoding::TEXT_PLAIN)
        .wait()
        .map_err(zerr)
}

/// Reply to `q` on the concrete `key` with a postcard envelope (e.g. the latest
/// `NavState` for a late subscriber), with its [`encoding_of`].
pub fn reply_msg<T: Message>(q: &Query, key: &str, msg: &T, seq: u32) -> Result<(), BusError> {
    q.reply(reply_key(q, key)?, wire::encode(msg, seq))
        .encoding(encoding_of(T::KIND))
        .wait()
        .map_err(zerr)
}

/// Resolve when the process is asked to stop: SIGINT (Ctrl-C) or, on Unix, SIGTERM (what
/// the launcher and systemd send). Every uavnav process waits on this to shut down cleanly.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{name, ImuData};

    /// `--shm` sets Zenoh's shared memory for every sample, travels on the command line,
    /// and is refused with a clear error by a build without the `shm` feature.
    #[test]
    fn shared_memory_option() {
        let a = BusArgs {
            shm: true,
            ..Default::default()
        };
        assert!(a.to_cli().iter().any(|x| x == "--shm"));
        #[cfg(feature = "shm")]
        {
            let c = a.to_config().unwrap();
            assert_eq!(
                c.get_json("transport/shared_memory/transport_optimization/message_size_threshold")
                    .unwrap(),
                "1"
            );
        }
        #[cfg(not(feature = "shm"))]
        {
            let e = a.to_config().unwrap_err();
            assert!(e.to_string().contains("`shm` feature"), "{e}");
        }
        assert!(!BusArgs::default().to_cli().iter().any(|x| x == "--shm"));
    }

    fn imu(t: u64) -> ImuSample {
        ImuSample {
            t_us: t,
            data: ImuData::Rate {
                gyro_rad_s: [0.0; 3],
                accel_mps2: [0.0, 0.0, -9.81],
            },
            temp_c: None,
            clip: Default::default(),
        }
    }

    #[test]
    fn decode_checked_classifies() {
        let good = wire::encode(&imu(5), 1);
        assert!(decode_checked::<ImuSample>(&good).is_ok());
        let mut v = good.clone();
        v[2] = 9;
        let e = decode_checked::<ImuSample>(&v).unwrap_err();
        let s = RejectStats::default();
        s.count(&e);
        assert_eq!(s.wrong_version.load(Ordering::Relaxed), 1);
        let mut nan = imu(5);
        nan.data = ImuData::Rate {
            gyro_rad_s: [f64::NAN, 0.0, 0.0],
            accel_mps2: [0.0; 3],
        };
        let e = decode_checked::<ImuSample>(&wire::encode(&nan, 2)).unwrap_err();
        assert!(matches!(e, Rejection::Invalid(_)));
        s.count(&e);
        s.count(&decode_checked::<ImuSample>(&good[..good.len() - 2]).unwrap_err());
        s.count(&decode_checked::<MagSample>(&good).unwrap_err());
        s.count(&decode_checked::<ImuSample>(b"xx").unwrap_err());
        assert_eq!(s.rejected(), 5);
        assert_eq!(s.corrupt.load(Ordering::Relaxed), 1);
        assert_eq!(s.wrong_kind.load(Ordering::Relaxed), 1);
        assert_eq!(s.not_uavnav.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn config_from_args() {
        let a = BusArgs {
            connect: vec!["tcp/127.0.0.1:17447".into()],
            ..Default::default()
        };
        let c = a.to_config().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
        assert!(c.get_json("connect/endpoints").unwrap().contains("17447"));
        assert!(c
            .get_json("listen/endpoints")
            .unwrap()
            .contains("127.0.0.1:0"));
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("timestamping/enabled").unwrap(), "true");
        assert_eq!(
            a.to_cli(),
            [
                "--vehicle",
                "ul-01",
                "--mode",
                "peer",
                "--connect",
                "tcp/127.0.0.1:17447"
            ]
        );
        let bad = BusArgs {
            vehicle: "a/b".into(),
            ..Default::default()
        };
        assert!(matches!(
            Keys::new(&bad.vehicle).map_err(BusError::from),
            Err(BusError::Name(_))
        ));
    }

    fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    }

    /// Two sessions on loopback: `a` listens, `b` connects to it.
    async fn connected_pair() -> (Bus, Bus) {
        let ep = format!("tcp/127.0.0.1:{}", free_port());
        let a = Bus::open(&BusArgs {
            listen: vec![ep.clone()],
            ..Default::default()
        })
        .await
        .unwrap();
        let b = Bus::open(&BusArgs {
            connect: vec![ep],
            ..Default::default()
        })
        .await
        .unwrap();
        (a, b)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn pubsub_liveliness_heartbeat_and_rejections() {
        let (a, b) = connected_pair().await;
        let (tx, rx) = std::sync::mpsc::channel();
        let (_sub, stats) = b
            .subscribe::<ImuSample, _>(&b.keys().raw_all(), move |r| {
                let _ = tx.send((r.header.seq, r.msg.t_us));
            })
            .await
            .unwrap();
        let (ltx, lrx) = std::sync::mpsc::channel();
        let _watch = b
            .watch_alive(move |n, alive| {
                let _ = ltx.send((n.to_string(), alive));
            })
            .await
            .unwrap();
        let (htx, hrx) = std::sync::mpsc::channel();
        let (_hsub, _) = b
            .subscribe::<Heartbeat, _>(&b.keys().health_all(), move |r| {
                let _ = htx.send(r.msg);
            })
            .await
            .unwrap();
        let p = a
            .publisher::<ImuSample>(&a.keys().raw(crate::keys::RawTopic::Imu), Qos::SENSOR)
            .await
            .unwrap();
        let token = a.declare_alive("w1").await.unwrap();
        let counters = Arc::new(NodeCounters::default());
        counters.set_state(HealthState::Ok);
        let hb = a
            .spawn_heartbeat(
                "w1",
                NodeRole::EkfWorker,
                Duration::from_millis(10),
                counters,
            )
            .await
            .unwrap();
        // Wait for the link: publish until something arrives.
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut got = None;
        while got.is_none() && Instant::now() < deadline {
            p.put(&imu(1)).unwrap();
            got = rx.recv_timeout(Duration::from_millis(50)).ok();
        }
        assert!(got.is_some(), "no sample within 20 s");
        // Bad payloads are counted, not delivered.
        let mut bad = wire::encode(&imu(2), 99);
        bad[2] = 2;
        p.put_raw(bad).unwrap();
        p.put_raw(vec![1, 2, 3]).unwrap();
        p.put(&imu(3)).unwrap();
        let (_, t) = rx.recv_timeout(Duration::from_secs(5)).unwrap();
        let t = if t == 1 {
            rx.recv_timeout(Duration::from_secs(5)).unwrap().1
        } else {
            t
        };
        while rx.try_recv().is_ok() {}
        assert_eq!(t, 3);
        assert_eq!(stats.rejected(), 2);
        assert_eq!(stats.wrong_version.load(Ordering::Relaxed), 1);
        // Liveliness and heartbeat.
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut seen_alive = false;
        while !seen_alive && Instant::now() < deadline {
            if let Ok((n, al)) = lrx.recv_timeout(Duration::from_millis(100)) {
                seen_alive = n == "w1" && al;
            }
        }
        assert!(seen_alive);
        let h = hrx.recv_timeout(Duration::from_secs(5)).unwrap();
        assert_eq!(h.node, name("w1").unwrap());
        assert_eq!(h.state, HealthState::Ok);
        drop(token);
        let (n, al) = lrx.recv_timeout(Duration::from_secs(5)).unwrap();
        assert_eq!((n.as_str(), al), ("w1", false));
        drop(hb);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn wildcard_query_gathers_every_node_and_samples_carry_encoding_and_time() {
        let (a, b) = connected_pair().await;
        // Two nodes answering `cmd/<node>/status`, like two workers.
        let mut qs = Vec::new();
        for node in ["n1", "n2"] {
            let key = a.keys().cmd(node, "status");
            let q = a
                .session()
                .declare_queryable(a.keys().cmd_all(node))
                .callback(move |q| {
                    let _ = reply_json(&q, &key, &serde_json::json!({ "node": node }));
                })
                .await
                .unwrap();
            qs.push(q);
        }
        let (tx, rx) = std::sync::mpsc::channel();
        let _sub = b
            .session()
            .declare_subscriber("uavnav/ul-01/**")
            .callback(move |s| {
                let _ = tx.send((
                    s.key_expr().as_str().to_string(),
                    s.encoding().to_string(),
                    s.timestamp().is_some(),
                ));
            })
            .await
            .unwrap();
        let p = a
            .publisher::<ImuSample>(&a.keys().raw(crate::keys::RawTopic::Imu), Qos::SENSOR)
            .await
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut got = Vec::new();
        while got.len() < 2 && Instant::now() < deadline {
            p.put(&imu(1)).unwrap();
            a.put_json(&a.keys().status("n1"), &serde_json::json!({"x": 1}))
                .await
                .unwrap();
            while let Ok(x) = rx.recv_timeout(Duration::from_millis(50)) {
                if !got.iter().any(|g: &(String, String, bool)| g.0 == x.0) {
                    got.push(x);
                }
            }
        }
        got.sort();
        assert_eq!(
            got,
            [
                (
                    "uavnav/ul-01/raw/imu".to_string(),
                    "application/x-uavnav-postcard;kind=ImuSample;v=1".to_string(),
                    true
                ),
                (
                    "uavnav/ul-01/status/n1".to_string(),
                    "application/json".to_string(),
                    true
                ),
            ]
        );
        let mut replies = b
            .query_json("uavnav/ul-01/cmd/*/status", None, Duration::from_secs(5))
            .await
            .unwrap();
        replies.sort_by(|x, y| x.0.cmp(&y.0));
        let keys: Vec<_> = replies.iter().map(|r| r.0.as_str()).collect();
        assert_eq!(
            keys,
            ["uavnav/ul-01/cmd/n1/status", "uavnav/ul-01/cmd/n2/status"]
        );
        assert_eq!(replies[1].1.as_ref().unwrap()["node"], "n2");
    }
}
