//! The selector process: applies [`common::select::Selector`] to every worker on the bus
//! and publishes the one continuous stream `nav/selected`.
//!
//! Inputs: `nav/*` (every [`NavState`] except `nav/selected` itself), `health/*`
//! ([`Heartbeat`]s) and the liveliness tokens `alive/*`. The policy is evaluated on every
//! input and at the instant a timeout or a comparison falls due
//! ([`Selector::next_deadline`]), so a worker that stops is replaced when the policy's
//! timeout ends, and a worker that dies (token withdrawn) at once. Without anything due the
//! selector's thread sleeps up to `tick` (50 ms by default) — not a fixed 5 ms poll, whose
//! 200 wake-ups a second were a tenth of the selector's CPU use.
//!
//! Queries (plain JSON):
//!
//! | key                        | body                      | reply |
//! |----------------------------|---------------------------|-------|
//! | `cmd/<name>/status`        | —                         | [`SelectorStatus`] |
//! | `cmd/<name>/select`        | `{"id": "eskf"}` or `{"id": null}` (automatic) | `{"ok": true, "selected": …}` or an error |
//! | `nav/selected`             | —                         | the latest [`SelectedNav`] as a wire envelope |
//!
//! The selector announces itself like any node (`alive/<name>`, `health/<name>` with role
//! `Selector`).
//!
//! Inputs are handled in the Zenoh callback that delivers them (the selector state sits
//! behind one mutex), so a solution is forwarded to `nav/selected` without a thread
//! hand-over; the selector's own thread runs the evaluations that fall due without input
//! and answers queries. An input that brings a deadline earlier than the thread's wake-up
//! time (rare: a new candidate, a switch) wakes it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use common::bus::{self, Bus, BusError, NodeCounters, Qos, TypedPublisher};
use common::keys::{validate_name, Keys};
use common::msg::{HealthState, Heartbeat, NavState, NodeRole, SelectedNav};
use common::select::{CandidateStatus, SelectConfig, Selector, Switch};
use serde::Serialize;
use zenoh::query::Query;

use super::WorkerError;

/// Configuration of the selector process.
#[derive(Debug, Clone)]
pub struct SelectorConfig {
    /// Node name (`cmd/<name>/…`, `alive/<name>`).
    pub name: String,
    /// Policy tuning.
    pub policy: SelectConfig,
    /// Longest time between two evaluations when no input arrives and nothing falls due
    /// (the refusal counters of the heartbeat are refreshed at least this often).
    pub tick: Duration,
    /// Heartbeat rate, Hz.
    pub heartbeat_hz: f64,
    /// Manual override at start (kept pending until that worker appears).
    pub prefer: Option<String>,
}

impl Default for SelectorConfig {
    fn default() -> Self {
        Self {
            name: "selector".into(),
            policy: SelectConfig::default(),
            tick: Duration::from_millis(50),
            heartbeat_hz: 20.0,
            prefer: None,
        }
    }
}

/// Reply of `cmd/<name>/status`.
#[derive(Debug, Clone, Serialize)]
pub struct SelectorStatus {
    /// Selected estimator id.
    pub selected: Option<String>,
    /// Manual override.
    pub manual: Option<String>,
    /// Switches so far.
    pub switches: u32,
    /// Samples published on `nav/selected`.
    pub published: u64,
    /// Every candidate.
    pub candidates: Vec<CandidateStatus>,
    /// Recent switches (oldest first; `at_us` on the selector's clock since its start).
    pub history: Vec<Switch>,
    /// Payloads refused (bad schema, corrupt, NaN).
    pub rejected: u64,
}

enum Event<'a> {
    Nav(&'a NavState),
    Hb(&'a Heartbeat),
    Alive(&'a str, bool),
}

/// A running selector; stops when dropped.
pub struct SelectorHandle {
    stop: Arc<AtomicBool>,
    wake: SyncSender<Job>,
    thread: Option<std::thread::JoinHandle<()>>,
    _keep: Vec<Box<dyn Send>>,
}

impl Drop for SelectorHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.wake.try_send(Job::Wake);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Work for the selector's thread.
enum Job {
    /// A query to answer.
    Query(Query),
    /// Re-read the wake-up time (an input brought it forward, or the selector stops).
    Wake,
}

/// The core, locked (a panic elsewhere while it was held does not stop the selector).
fn lock(core: &Mutex<Core>) -> MutexGuard<'_, Core> {
    core.lock().unwrap_or_else(|p| p.into_inner())
}

/// Start the selector on `bus`.
pub async fn run_selector(bus: &Bus, cfg: SelectorConfig) -> Result<SelectorHandle, WorkerError> {
    validate_name(&cfg.name).map_err(|e| WorkerError::Config(format!("--name: {e}")))?;
    if cfg.policy.heartbeat_timeout_us > 100_000 {
        return Err(WorkerError::Config(
            "heartbeat timeout must be at most 100 ms".into(),
        ));
    }
    let keys = bus.keys().clone();
    let (tx, rx) = sync_channel::<Job>(256);
    let over = Arc::new(AtomicU64::new(0));
    let counters = Arc::new(NodeCounters::default());
    let mut keep: Vec<Box<dyn Send>> = Vec::new();
    let out = bus
        .publisher::<SelectedNav>(&keys.nav_selected(), Qos::NAV)
        .await?;
    let core = Arc::new(Mutex::new(Core {
        sel: Selector::new(cfg.policy.clone()),
        pending_manual: cfg.prefer.clone(),
        out,
        keys: keys.clone(),
        name: cfg.name.clone(),
        counters: counters.clone(),
        over: over.clone(),
        rejected: Default::default(),
        t0: Instant::now(),
        published: 0,
        latest: None,
        last_logged: None,
        wake: tx.clone(),
        wake_at_us: 0,
        max_idle_us: u64::try_from(cfg.tick.as_micros())
            .unwrap_or(u64::MAX)
            .max(1),
    }));

    let k2 = keys.clone();
    let (cc, c) = (core.clone(), counters.clone());
    let (s, nav_stats) = bus
        .subscribe_filtered::<NavState, _, _>(
            &keys.nav_all(),
            move |key| k2.estimator_of(key).is_some(),
            move |r| {
                c.msgs_in.fetch_add(1, Ordering::Relaxed);
                lock(&cc).handle(Event::Nav(&r.msg));
            },
        )
        .await?;
    keep.push(Box::new(s));
    let cc = core.clone();
    let (s, hb_stats) = bus
        .subscribe::<Heartbeat, _>(&keys.health_all(), move |r| {
            lock(&cc).handle(Event::Hb(&r.msg))
        })
        .await?;
    keep.push(Box::new(s));
    lock(&core).rejected = [nav_stats, hb_stats];
    let cc = core.clone();
    let s = bus
        .watch_alive(move |n, a| lock(&cc).handle(Event::Alive(n, a)))
        .await?;
    keep.push(Box::new(s));
    for ke in [keys.cmd_all(&cfg.name), keys.nav_selected()] {
        let (t, o) = (tx.clone(), over.clone());
        let q = bus
            .session()
            .declare_queryable(ke)
            .callback(move |q| {
                bus::offer(&t, &o, Job::Query(q));
            })
            .await
            .map_err(|e| BusError::Zenoh(e.to_string()))?;
        keep.push(Box::new(q));
    }
    let wake = tx;
    keep.push(Box::new(bus.declare_alive(&cfg.name).await?));
    counters.set_state(HealthState::Ok);
    keep.push(Box::new(
        bus.spawn_heartbeat(
            &cfg.name,
            NodeRole::Selector,
            Duration::from_secs_f64(1.0 / cfg.heartbeat_hz.max(1.0)),
            counters.clone(),
        )
        .await?,
    ));

    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let thread = std::thread::Builder::new()
        .name("selector".into())
        .spawn(move || run(&core, rx, &st))
        .map_err(|e| WorkerError::Config(format!("cannot start the selector thread: {e}")))?;
    tracing::info!(name = %cfg.name, "selector running");
    Ok(SelectorHandle {
        stop,
        wake,
        thread: Some(thread),
        _keep: keep,
    })
}

/// The selector's thread: queries as they come, the evaluations that fall due without
/// input (at [`Core::wake_at_us`]), until `stop`.
fn run(core: &Mutex<Core>, rx: Receiver<Job>, stop: &AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        let wait = {
            let c = lock(core);
            Duration::from_micros(c.wake_at_us.saturating_sub(c.now_us()))
        };
        match rx.recv_timeout(wait) {
            Ok(Job::Query(q)) => lock(core).answer(&q),
            Ok(Job::Wake) | Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        let mut c = lock(core);
        if c.now_us() >= c.wake_at_us {
            c.tick();
        }
    }
}

struct Core {
    sel: Selector,
    pending_manual: Option<String>,
    out: TypedPublisher<SelectedNav>,
    keys: Keys,
    /// Node name (the concrete `cmd/<name>/<verb>` keys replies go on).
    name: String,
    counters: Arc<NodeCounters>,
    over: Arc<AtomicU64>,
    rejected: [Arc<bus::RejectStats>; 2],
    t0: Instant,
    published: u64,
    latest: Option<SelectedNav>,
    last_logged: Option<Switch>,
    /// Wakes the selector's thread.
    wake: SyncSender<Job>,
    /// When the thread evaluates next without input (selector clock, µs).
    wake_at_us: u64,
    /// Longest wait of the thread (`SelectorConfig::tick`), µs.
    max_idle_us: u64,
}

impl Core {
    fn now_us(&self) -> u64 {
        self.t0.elapsed().as_micros() as u64
    }

    /// The evaluation without input, the next wake-up time, and the refusal counters
    /// for the heartbeat.
    fn tick(&mut self) {
        let now = self.now_us();
        let o = self.sel.tick(now);
        self.emit(o);
        let idle = now.saturating_add(self.max_idle_us);
        self.wake_at_us = self.sel.next_deadline(now).map_or(idle, |d| d.min(idle));
        let rej = self.rejected.iter().map(|r| r.rejected()).sum::<u64>()
            + self.over.load(Ordering::Relaxed);
        self.counters.msgs_rejected.store(rej, Ordering::Relaxed);
    }

    fn answer(&mut self, q: &Query) {
        let o = match self.query(q) {
            Ok(o) => o,
            Err(msg) => {
                let _ = bus::reply_error(q, &msg);
                None
            }
        };
        self.emit(o);
        self.reschedule(self.now_us());
    }

    /// Bring the thread's wake-up forward if the state at `now` has an earlier deadline;
    /// true if it did.
    fn reschedule(&mut self, now: u64) -> bool {
        match self.sel.next_deadline(now) {
            Some(d) if d < self.wake_at_us => {
                self.wake_at_us = d;
                true
            }
            _ => false,
        }
    }

    fn emit(&mut self, o: Option<SelectedNav>) {
        let last = self.sel.history().last();
        if last != self.last_logged.as_ref() {
            if let Some(s) = last {
                tracing::info!(from = ?s.from, to = %s.to, reason = ?s.reason, "selected estimator changed");
            }
            self.last_logged = last.cloned();
        }
        if let Some(o) = o {
            match self.out.put(&o) {
                Ok(_) => {
                    self.published += 1;
                    self.counters.msgs_out.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => tracing::debug!("nav/selected not published: {e}"),
            }
            self.latest = Some(o);
        }
    }

    fn handle(&mut self, e: Event<'_>) {
        let now = self.now_us();
        let o = match e {
            Event::Nav(n) => {
                let o = self.sel.on_nav(now, n);
                if let Some(m) = self.pending_manual.clone() {
                    if n.estimator_id.as_str() == m && self.sel.set_manual(now, Some(&m)).is_ok() {
                        self.pending_manual = None;
                    }
                }
                o
            }
            Event::Hb(h) => self.sel.on_heartbeat(now, h),
            Event::Alive(n, a) => self.sel.on_liveliness(now, n, a),
        };
        self.emit(o);
        if self.reschedule(now) {
            let _ = self.wake.try_send(Job::Wake);
        }
    }

    fn query(&mut self, q: &Query) -> Result<Option<SelectedNav>, String> {
        let key = q.key_expr().as_str();
        if key == self.keys.nav_selected() {
            let l = self.latest.as_ref().ok_or("nothing selected yet")?;
            bus::reply_msg(q, key, l, self.out.next_seq()).map_err(|e| e.to_string())?;
            return Ok(None);
        }
        let now = self.now_us();
        match key.rsplit('/').next().unwrap_or("") {
            "status" => {
                let s = SelectorStatus {
                    selected: self.sel.selected().map(str::to_string),
                    manual: self
                        .sel
                        .manual()
                        .map(str::to_string)
                        .or(self.pending_manual.clone()),
                    switches: self.sel.switches(),
                    published: self.published,
                    candidates: self.sel.candidates(now),
                    history: self.sel.history().to_vec(),
                    rejected: self.rejected.iter().map(|r| r.rejected()).sum::<u64>()
                        + self.over.load(Ordering::Relaxed),
                };
                bus::reply_json(q, &self.keys.cmd(&self.name, "status"), &s)
                    .map_err(|e| e.to_string())?;
                Ok(None)
            }
            "select" => {
                let body =
                    bus::query_body(q)?.ok_or("select needs a body {\"id\": \"…\" | null}")?;
                let id = match body.get("id") {
                    Some(serde_json::Value::String(s)) if s != "auto" => Some(s.clone()),
                    Some(serde_json::Value::String(_)) | Some(serde_json::Value::Null) => None,
                    _ => {
                        return Err(
                            "body must be {\"id\": \"<estimator>\"} or {\"id\": null}".into()
                        )
                    }
                };
                self.pending_manual = None;
                let o = self
                    .sel
                    .set_manual(now, id.as_deref())
                    .map_err(|e| e.to_string())?;
                tracing::info!(manual = ?id, "selection override changed");
                let reply = serde_json::json!({"ok": true, "selected": self.sel.selected(), "manual": self.sel.manual()});
                bus::reply_json(q, &self.keys.cmd(&self.name, "select"), &reply)
                    .map_err(|e| e.to_string())?;
                Ok(o)
            }
            other => Err(format!("unknown command `{other}` (status, select)")),
        }
    }
}
