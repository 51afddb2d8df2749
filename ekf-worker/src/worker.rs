//! The pipeline worker: one estimator on the Zenoh bus (feature `zenoh`).
//!
//! [`run_worker`] subscribes to `raw/imu`, `raw/imu_batch`, `raw/gnss`, `raw/baro` and
//! `raw/mag`, feeds an [`Estimator`] in arrival order, and publishes its [`NavState`] on
//! `nav/<id>` after every IMU sample, or after every batch of samples (one solution per
//! batch: its newest sample's), or at `rate_hz` of sensor time. It declares the liveliness token
//! `alive/<id>` and publishes a [`common::msg::Heartbeat`] on `health/<id>` (50 Hz by
//! default) so the selector notices a dead (token gone, ~ms) or frozen (heartbeat
//! missing, ≤ 100 ms) worker.
//!
//! Queries (bodies and replies are plain JSON unless noted):
//!
//! | key                    | body                                   | reply |
//! |------------------------|----------------------------------------|-------|
//! | `cmd/<id>/status`      | —                                      | [`WorkerStatus`] |
//! | `cmd/<id>/params`      | —                                      | `{"name": value, …}` |
//! | `cmd/<id>/param_set`   | `{"name": "…", "value": 1.5 \| true}`   | `{"ok": true}` or an error |
//! | `cmd/<id>/reset`       | —                                      | `{"ok": true}`: [`Estimator::reset`] (parameters kept) |
//! | `cmd/<id>/reinit`      | —                                      | `{"ok": true}`: a new instance from the registry with the start-up parameters |
//! | `cmd/<id>/latest`, `nav/<id>` | —                               | the latest `NavState` as a wire envelope (late subscribers) |
//!
//! Samples are processed in the Zenoh callback that delivers them (the estimator sits behind
//! one mutex, so samples from several links are still handled one at a time, in arrival
//! order): a sample costs no thread hand-over, which is what dominates the CPU use and the
//! latency of a worker at IMU rates (a hand-over to an estimator thread cost one futex
//! wake-up per sample). Queries are queued (a full queue drops and counts) and answered by
//! the worker's housekeeping thread, which also refreshes the health every 50 ms.

pub mod select;

use std::sync::atomic::Ordering;
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use common::bus::{self, Bus, BusError, NodeCounters, Qos, Received};
use common::keys::{validate_name, RawTopic};
use common::msg::{
    BaroSample, GnssFix, HealthState, ImuBatch, ImuSample, MagSample, NavState, NodeRole,
};
use common::wire::{SeqEvent, SeqTracker};
use serde::Serialize;
use zenoh::query::Query;

use crate::estimator::{Estimator, ParamValue};
use crate::registry;

/// Errors of a worker.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// Bus failure.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// Unknown variant.
    #[error(transparent)]
    Variant(#[from] registry::UnknownVariant),
    /// Bad option.
    #[error("{0}")]
    Config(String),
}

/// Configuration of a worker.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// Estimator variant (see [`registry::variants`]).
    pub variant: String,
    /// Instance id (key segment of `nav/<id>`, `alive/<id>`, …).
    pub id: String,
    /// Output rate in Hz of sensor time; `None` = every IMU sample.
    pub rate_hz: Option<f64>,
    /// Heartbeat rate, Hz.
    pub heartbeat_hz: f64,
    /// Parameters applied at start and after `reinit`.
    pub params: Vec<(String, ParamValue)>,
    /// Length of the queue of queries waiting for the housekeeping thread.
    pub queue: usize,
}

impl WorkerConfig {
    /// Defaults for `variant` with id `id`.
    pub fn new(variant: &str, id: &str) -> Self {
        Self {
            variant: variant.into(),
            id: id.into(),
            rate_hz: None,
            heartbeat_hz: 50.0,
            params: Vec::new(),
            queue: 256,
        }
    }
}

/// Counters of one raw input stream.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct StreamStats {
    /// Samples accepted by the bus (schema, validation).
    pub received: u64,
    /// Samples lost according to sequence numbers (of IMU batches: the batches lost times
    /// the length of the batch that showed the gap).
    pub lost: u64,
    /// Duplicates and out-of-order samples (ignored).
    pub ignored: u64,
    /// Samples the estimator refused.
    pub refused: u64,
    /// Payloads refused by the bus (bad schema, corrupt, NaN).
    pub bad_payloads: u64,
}

/// Reply of `cmd/<id>/status`.
#[derive(Debug, Clone, Serialize)]
pub struct WorkerStatus {
    /// Instance id.
    pub id: String,
    /// Variant.
    pub variant: String,
    /// Seconds since start.
    pub uptime_s: f64,
    /// Heartbeat state.
    pub health: HealthState,
    /// Solutions published.
    pub nav_published: u64,
    /// Queries dropped because the query queue was full.
    pub queue_overflows: u64,
    /// IMU stream.
    pub imu: StreamStats,
    /// GNSS stream.
    pub gnss: StreamStats,
    /// Barometer stream.
    pub baro: StreamStats,
    /// Magnetometer stream.
    pub mag: StreamStats,
    /// Latest solution (none before the first IMU sample).
    pub nav: Option<NavSummary>,
    /// How the estimator used the GNSS fixes: fused, refused by reason, unknown
    /// fields and the accuracies assumed for them.
    pub gnss_use: crate::estimator::GnssReport,
    /// How the estimator used the magnetometer: declination and its source, the
    /// field-strength check.
    pub mag_use: crate::estimator::MagReport,
}

/// The headline values of a solution.
#[derive(Debug, Clone, Serialize)]
pub struct NavSummary {
    /// Sensor time, µs.
    pub t_us: u64,
    /// Status.
    pub status: common::msg::SolutionStatus,
    /// Flags.
    pub flags: u32,
    /// Roll, pitch, yaw, degrees.
    pub rpy_deg: [f64; 3],
    /// Latitude, longitude (degrees), ellipsoidal height (m).
    pub lat_lon_h: [f64; 3],
    /// Velocity NED, m/s.
    pub vel_ned_mps: [f64; 3],
    /// Test ratios.
    pub test_ratios: common::msg::TestRatios,
    /// Reset counters.
    pub resets: common::msg::ResetCounters,
}

impl From<&NavState> for NavSummary {
    fn from(n: &NavState) -> Self {
        Self {
            t_us: n.t_us,
            status: n.status,
            flags: n.flags.0,
            rpy_deg: [n.roll_deg, n.pitch_deg, n.yaw_deg],
            lat_lon_h: [n.lat_deg, n.lon_deg, n.height_m],
            vel_ned_mps: n.vel_ned_mps,
            test_ratios: n.test_ratios,
            resets: n.resets,
        }
    }
}

enum Input {
    Imu(u32, ImuSample),
    Gnss(u32, GnssFix),
    Baro(u32, BaroSample),
    Mag(u32, MagSample),
}

/// Parse a JSON parameter value: a number → `F64`, a boolean → `Bool`, or the tagged
/// forms `{"F64": x}` / `{"Bool": b}`.
pub fn param_from_json(v: &serde_json::Value) -> Result<ParamValue, String> {
    match v {
        serde_json::Value::Bool(b) => Ok(ParamValue::Bool(*b)),
        serde_json::Value::Number(n) => n
            .as_f64()
            .map(ParamValue::F64)
            .ok_or_else(|| "number out of range".to_string()),
        other => serde_json::from_value::<ParamValue>(other.clone())
            .map_err(|_| format!("`{other}` is not a number or a boolean")),
    }
}

fn param_to_json(v: ParamValue) -> serde_json::Value {
    match v {
        ParamValue::F64(x) => serde_json::json!(x),
        ParamValue::Bool(b) => serde_json::json!(b),
    }
}

/// A running worker; [`WorkerHandle::stop`] (or drop) ends it and withdraws its token.
pub struct WorkerHandle {
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    _keep: Vec<Box<dyn Send>>,
}

impl WorkerHandle {
    /// Stop the worker and wait for its thread.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for WorkerHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn enqueue(
    tx: &SyncSender<Query>,
    counters: &NodeCounters,
    overflow: &std::sync::atomic::AtomicU64,
    q: Query,
) {
    if !common::bus::offer(tx, overflow, q) {
        counters.msgs_rejected.fetch_add(1, Ordering::Relaxed);
    }
}

/// The core, locked; a panic elsewhere while it was held does not stop the worker (the
/// core's invariants are re-established by every sample).
fn lock(core: &Mutex<Core>) -> MutexGuard<'_, Core> {
    core.lock().unwrap_or_else(|p| p.into_inner())
}

/// Start a worker on `bus`. Returns once every subscription, queryable, the token and
/// the heartbeat are declared; samples are processed in the Zenoh callbacks, queries on the
/// worker's housekeeping thread.
pub async fn run_worker(bus: &Bus, cfg: WorkerConfig) -> Result<WorkerHandle, WorkerError> {
    validate_name(&cfg.id).map_err(|e| WorkerError::Config(format!("--id: {e}")))?;
    if let Some(r) = cfg.rate_hz {
        if !(r.is_finite() && r > 0.0) {
            return Err(WorkerError::Config(format!("--rate {r}: must be positive")));
        }
    }
    if !(cfg.heartbeat_hz.is_finite() && cfg.heartbeat_hz >= 10.0) {
        return Err(WorkerError::Config(
            "heartbeat rate must be at least 10 Hz (selector timeout is 100 ms)".into(),
        ));
    }
    let mut est = registry::create(&cfg.variant, &cfg.id)?;
    for (n, v) in &cfg.params {
        est.set_param(n, *v)
            .map_err(|e| WorkerError::Config(format!("--param {n}: {e}")))?;
    }
    let keys = bus.keys().clone();
    let (tx, rx) = sync_channel::<Query>(cfg.queue.max(16));
    let counters = Arc::new(NodeCounters::default());
    let overflow = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut keep: Vec<Box<dyn Send>> = Vec::new();

    let nav_pub = bus
        .publisher::<NavState>(&keys.nav(&cfg.id), Qos::NAV)
        .await?;
    let core = Arc::new(Mutex::new(Core {
        cfg: cfg.clone(),
        est,
        nav_pub,
        keys: keys.clone(),
        counters: counters.clone(),
        overflow: overflow.clone(),
        started: Instant::now(),
        last_imu: None,
        next_out_us: None,
        latest: None,
        trackers: [SeqTracker::default(); 5],
        stats: [StreamStats::default(); 4],
        bad: Default::default(),
        nav_published: 0,
        last_refusal_log: None,
        id_name: common::msg::name(&cfg.id),
    }));

    macro_rules! sub {
        ($ty:ty, $topic:expr, $variant:ident, $k:expr) => {{
            let cc = core.clone();
            let c = counters.clone();
            let (s, stats) = bus
                .subscribe::<$ty, _>(&keys.raw($topic), move |r: Received<$ty>| {
                    c.msgs_in.fetch_add(1, Ordering::Relaxed);
                    lock(&cc).handle(Input::$variant(r.header.seq, r.msg));
                })
                .await?;
            keep.push(Box::new(s));
            lock(&core).bad[$k] = stats;
        }};
    }
    sub!(ImuSample, RawTopic::Imu, Imu, IMU);
    {
        // Not through `Input`: a batch is handled in place (it is 3 KB).
        let cc = core.clone();
        let c = counters.clone();
        let (s, stats) = bus
            .subscribe::<ImuBatch, _>(
                &keys.raw(RawTopic::ImuBatch),
                move |r: Received<ImuBatch>| {
                    c.msgs_in.fetch_add(1, Ordering::Relaxed);
                    lock(&cc).handle_imu_batch(r.header.seq, &r.msg);
                },
            )
            .await?;
        keep.push(Box::new(s));
        lock(&core).bad[IMU_BATCH] = stats;
    }
    sub!(GnssFix, RawTopic::Gnss, Gnss, GNSS);
    sub!(BaroSample, RawTopic::Baro, Baro, BARO);
    sub!(MagSample, RawTopic::Mag, Mag, MAG);

    for ke in [keys.cmd_all(&cfg.id), keys.nav(&cfg.id)] {
        let tx = tx.clone();
        let c = counters.clone();
        let o = overflow.clone();
        let q = bus
            .session()
            .declare_queryable(ke)
            .callback(move |q| enqueue(&tx, &c, &o, q))
            .await
            .map_err(|e| BusError::Zenoh(e.to_string()))?;
        keep.push(Box::new(q));
    }
    drop(tx);

    let token = bus.declare_alive(&cfg.id).await?;
    let period = Duration::from_secs_f64(1.0 / cfg.heartbeat_hz);
    let hb = bus
        .spawn_heartbeat(&cfg.id, NodeRole::EkfWorker, period, counters.clone())
        .await?;
    keep.push(Box::new(hb));
    keep.push(Box::new(token));

    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let st = stop.clone();
    let thread = std::thread::Builder::new()
        .name(format!("ekf-{}", cfg.id))
        .spawn(move || housekeeping(&core, rx, &st))
        .map_err(|e| WorkerError::Config(format!("cannot start the worker thread: {e}")))?;
    tracing::info!(id = %cfg.id, variant = %cfg.variant, "worker running");
    Ok(WorkerHandle {
        stop,
        thread: Some(thread),
        _keep: keep,
    })
}

const IMU: usize = 0;
const GNSS: usize = 1;
const BARO: usize = 2;
const MAG: usize = 3;
/// The sequence tracker and bad-payload counter of `raw/imu_batch` (its samples are
/// counted in `IMU`'s stream statistics).
const IMU_BATCH: usize = 4;

struct Core {
    cfg: WorkerConfig,
    est: Box<dyn Estimator>,
    nav_pub: bus::TypedPublisher<NavState>,
    keys: common::keys::Keys,
    counters: Arc<NodeCounters>,
    overflow: Arc<std::sync::atomic::AtomicU64>,
    started: Instant,
    last_imu: Option<Instant>,
    next_out_us: Option<u64>,
    latest: Option<NavState>,
    trackers: [SeqTracker; 5],
    stats: [StreamStats; 4],
    bad: [Arc<bus::RejectStats>; 5],
    nav_published: u64,
    last_refusal_log: Option<Instant>,
    /// `cfg.id` as the solution's `estimator_id` (built once, not per sample).
    id_name: Option<common::msg::Name>,
}

/// Answer queued queries and refresh the health until `stop`.
fn housekeeping(core: &Mutex<Core>, rx: Receiver<Query>, stop: &std::sync::atomic::AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(q) => lock(core).query(q),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        lock(core).update_health();
    }
}

impl Core {
    fn update_health(&self) {
        let rejected: u64 = self.bad.iter().map(|b| b.rejected()).sum::<u64>()
            + self.stats.iter().map(|s| s.refused).sum::<u64>()
            + self.overflow.load(Ordering::Relaxed);
        self.counters
            .msgs_rejected
            .store(rejected, Ordering::Relaxed);
        let state = match self.last_imu {
            None => HealthState::Starting,
            Some(t) if t.elapsed() > Duration::from_millis(500) => HealthState::Degraded,
            Some(_) => HealthState::Ok,
        };
        self.counters.set_state(state);
    }

    fn track(&mut self, k: usize, seq: u32) -> bool {
        self.track_samples(k, k, seq, 1)
    }

    /// Observe message `seq` on sequence tracker `tracker`, a message of `n` samples of
    /// stream `stream` (a batch: lost messages count as `n` samples each); false if it is
    /// a duplicate or out of order.
    fn track_samples(&mut self, tracker: usize, stream: usize, seq: u32, n: u64) -> bool {
        let ev = self.trackers[tracker].observe(seq);
        let s = &mut self.stats[stream];
        s.received += n;
        if let SeqEvent::Lost(k) = ev {
            s.lost += u64::from(k) * n;
        }
        if SeqTracker::accept(ev) {
            true
        } else {
            s.ignored += n;
            false
        }
    }

    fn refused(&mut self, k: usize, e: crate::estimator::InputError) {
        self.stats[k].refused += 1;
        let now = Instant::now();
        if self
            .last_refusal_log
            .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1))
        {
            self.last_refusal_log = Some(now);
            tracing::warn!(id = %self.cfg.id, "estimator refused a sample: {e} (counted; logged at most once per second)");
        }
    }

    fn handle(&mut self, i: Input) {
        match i {
            Input::Imu(seq, s) => {
                if !self.track(IMU, seq) {
                    return;
                }
                self.last_imu = Some(Instant::now());
                if let Err(e) = self.est.feed_imu(&s) {
                    self.refused(IMU, e);
                    return;
                }
                self.maybe_publish(s.t_us);
            }
            Input::Gnss(seq, g) => {
                if self.track(GNSS, seq) {
                    if let Err(e) = self.est.feed_gnss(&g) {
                        self.refused(GNSS, e);
                    }
                }
            }
            Input::Baro(seq, b) => {
                if self.track(BARO, seq) {
                    if let Err(e) = self.est.feed_baro(&b) {
                        self.refused(BARO, e);
                    }
                }
            }
            Input::Mag(seq, m) => {
                if self.track(MAG, seq) {
                    if let Err(e) = self.est.feed_mag(&m) {
                        self.refused(MAG, e);
                    }
                }
            }
        }
    }

    /// Feed a batch's samples in order; one solution after the batch (its newest
    /// sample's), so the stages downstream wake once per batch.
    fn handle_imu_batch(&mut self, seq: u32, b: &ImuBatch) {
        if !self.track_samples(IMU_BATCH, IMU, seq, b.samples.len() as u64) {
            return;
        }
        self.last_imu = Some(Instant::now());
        let mut newest = None;
        for s in &b.samples {
            match self.est.feed_imu(s) {
                Ok(()) => newest = Some(s.t_us),
                Err(e) => self.refused(IMU, e),
            }
        }
        if let Some(t) = newest {
            self.maybe_publish(t);
        }
    }

    fn maybe_publish(&mut self, t_us: u64) {
        if let Some(r) = self.cfg.rate_hz {
            let p = (1e6 / r).max(1.0) as u64;
            match self.next_out_us {
                Some(n) if t_us < n && n - t_us <= 10 * p => return,
                _ => {}
            }
            let base = self.next_out_us.filter(|n| *n <= t_us).unwrap_or(t_us);
            let mut next = base + p;
            if next <= t_us {
                next = t_us + p;
            }
            self.next_out_us = Some(next);
        }
        let mut st = self.est.state();
        if let Some(n) = &self.id_name {
            st.estimator_id.clone_from(n);
        }
        match self.nav_pub.put(&st) {
            Ok(_) => {
                self.nav_published += 1;
                self.counters.msgs_out.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => tracing::debug!("nav not published: {e}"),
        }
        self.latest = Some(st);
    }

    fn status(&self) -> WorkerStatus {
        let mut s = self.stats;
        for (k, b) in self.bad.iter().take(s.len()).enumerate() {
            s[k].bad_payloads = b.rejected();
        }
        s[IMU].bad_payloads += self.bad[IMU_BATCH].rejected();
        WorkerStatus {
            id: self.cfg.id.clone(),
            variant: self.cfg.variant.clone(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            health: self.counters.state(),
            nav_published: self.nav_published,
            queue_overflows: self.overflow.load(Ordering::Relaxed),
            imu: s[IMU],
            gnss: s[GNSS],
            baro: s[BARO],
            mag: s[MAG],
            nav: self.latest.as_ref().map(NavSummary::from),
            gnss_use: self.est.gnss_report(),
            mag_use: self.est.mag_report(),
        }
    }

    fn query(&mut self, q: Query) {
        let key = q.key_expr().as_str().to_string();
        let res = self.answer(&q, &key);
        if let Err(msg) = res {
            if let Err(e) = bus::reply_error(&q, &msg) {
                tracing::debug!("reply failed: {e}");
            }
        }
    }

    fn answer(&mut self, q: &Query, key: &str) -> Result<(), String> {
        let nav_key = self.keys.nav(&self.cfg.id);
        let verb = if key == nav_key {
            "latest"
        } else {
            key.rsplit('/').next().unwrap_or("")
        };
        // Replies go on the concrete key, so a wildcard query (`cmd/*/status`) gets one
        // reply per worker.
        let reply_key = if key == nav_key {
            nav_key.clone()
        } else {
            self.keys.cmd(&self.cfg.id, verb)
        };
        let ok = serde_json::json!({"ok": true});
        let r = match verb {
            "status" => bus::reply_json(q, &reply_key, &self.status()),
            "params" => {
                let m: serde_json::Map<String, serde_json::Value> = self
                    .est
                    .params()
                    .into_iter()
                    .map(|(n, v)| (n, param_to_json(v)))
                    .collect();
                bus::reply_json(q, &reply_key, &m)
            }
            "param_set" => {
                let body = bus::query_body(q)?
                    .ok_or("param_set needs a body {\"name\": …, \"value\": …}")?;
                let name = body
                    .get("name")
                    .and_then(|v| v.as_str())
                    .ok_or("missing \"name\"")?;
                let value = param_from_json(body.get("value").ok_or("missing \"value\"")?)?;
                self.est.set_param(name, value).map_err(|e| e.to_string())?;
                tracing::info!(id = %self.cfg.id, name, ?value, "parameter set");
                bus::reply_json(q, &reply_key, &ok)
            }
            "reset" => {
                self.est.reset();
                self.next_out_us = None;
                tracing::info!(id = %self.cfg.id, "estimator reset");
                bus::reply_json(q, &reply_key, &ok)
            }
            "reinit" => {
                let mut e =
                    registry::create(&self.cfg.variant, &self.cfg.id).map_err(|e| e.to_string())?;
                for (n, v) in &self.cfg.params {
                    e.set_param(n, *v).map_err(|e| e.to_string())?;
                }
                self.est = e;
                self.next_out_us = None;
                tracing::info!(id = %self.cfg.id, "estimator re-initialised");
                bus::reply_json(q, &reply_key, &ok)
            }
            "latest" => {
                let st = self.latest.as_ref().ok_or("no solution yet")?;
                bus::reply_msg(q, &reply_key, st, self.nav_pub.next_seq())
            }
            other => {
                return Err(format!(
                    "unknown command `{other}` (status, params, param_set, reset, reinit, latest)"
                ))
            }
        };
        r.map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_from_json() {
        assert_eq!(
            param_from_json(&serde_json::json!(1.5)),
            Ok(ParamValue::F64(1.5))
        );
        assert_eq!(
            param_from_json(&serde_json::json!(true)),
            Ok(ParamValue::Bool(true))
        );
        assert_eq!(
            param_from_json(&serde_json::json!({"F64": 2.0})),
            Ok(ParamValue::F64(2.0))
        );
        assert!(param_from_json(&serde_json::json!("x")).is_err());
    }
}
