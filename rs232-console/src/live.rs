//! The unit as seen over the Zenoh pipeline (feature `zenoh`).
//!
//! [`LiveUnit`] subscribes to every topic the console reports on and keeps the latest of
//! each; actions are Zenoh queries:
//!
//! | action | query key | body |
//! |---|---|---|
//! | `select ID` / `select auto` | `cmd/<selector>/select` | `{"id": "ID"}` / `{"id": null}` |
//! | `param get ID [NAME]` | `cmd/ID/params` | none |
//! | `param set ID NAME VALUE` | `cmd/ID/param_set` | `{"name": "NAME", "value": {"F64": 1.0}}` or `{"Bool": true}` |
//! | `reset ID` | `cmd/ID/reset` | none |
//! | `cal show` | `cmd/*/calibration` | none |
//! | `cal load FILE` | `cmd/*/calibration` | `{"load": "FILE"}` |
//!
//! `cal capture` records the raw topics into a replay CSV v1 file on the console's own
//! machine while tracking [`crate::coverage`].

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::BufWriter;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use common::bus::{Bus, RejectStats};
use common::keys::RawTopic;
use common::msg::{
    BaroSample, GnssFix, Heartbeat, ImuBatch, ImuSample, MagSample, NavState, SelectedNav,
    VibrationMetrics,
};
use common::replay::{ReplayRecord, ReplayWriter};
use serde_json::{json, Value};

use crate::command::CaptureKind;
use crate::coverage::CoverageTracker;
use crate::unit::{CaptureProgress, CaptureReport, NodeView, RawRates, Snapshot, Unit, UnitError};

/// Arrival-rate estimator over the last two seconds.
#[derive(Debug, Default)]
struct Rate(VecDeque<Instant>);

impl Rate {
    fn hit(&mut self, t: Instant) {
        self.0.push_back(t);
        while self
            .0
            .front()
            .is_some_and(|f| t.duration_since(*f) > Duration::from_secs(2))
        {
            self.0.pop_front();
        }
    }
    fn hz(&self, now: Instant) -> f64 {
        let n = self
            .0
            .iter()
            .filter(|t| now.duration_since(**t) <= Duration::from_secs(2))
            .count();
        n as f64 / 2.0
    }
}

struct Capture {
    kind: CaptureKind,
    file: String,
    until: Instant,
    started: Instant,
    seconds: f64,
    writer: Option<ReplayWriter<BufWriter<File>>>,
    samples: [u64; 4],
    tracker: CoverageTracker,
    error: Option<String>,
}

impl Capture {
    fn write(&mut self, rec: ReplayRecord, idx: usize) {
        if let Some(w) = self.writer.as_mut() {
            if let Err(e) = w.write(&rec) {
                self.error = Some(e.to_string());
                self.writer = None;
            } else {
                self.samples[idx] += 1;
            }
        }
    }
}

/// Selected solutions kept for interpolating the NMEA epochs (at least 1 s at 400 Hz).
const HISTORY: usize = 400;

#[derive(Default)]
struct State {
    selected: Option<(SelectedNav, Instant)>,
    /// Recent selected solutions, oldest first.
    history: VecDeque<NavState>,
    navs: BTreeMap<String, (NavState, Instant)>,
    beats: BTreeMap<String, (Heartbeat, Instant)>,
    alive: BTreeMap<String, bool>,
    imu: Option<ImuSample>,
    mag: Option<MagSample>,
    baro: Option<BaroSample>,
    gnss: Option<(GnssFix, Instant)>,
    vib: Option<VibrationMetrics>,
    rates: [Rate; 4],
    capture: Option<Capture>,
}

/// The unit over Zenoh.
pub struct LiveUnit {
    bus: Arc<Bus>,
    rt: tokio::runtime::Handle,
    state: Arc<Mutex<State>>,
    rejects: Vec<Arc<RejectStats>>,
    selector: String,
    timeout: Duration,
    _subs: Vec<Box<dyn std::any::Any + Send>>,
}

fn lock(s: &Mutex<State>) -> MutexGuard<'_, State> {
    // A panic while holding the lock cannot corrupt these plain values; keep serving.
    s.lock().unwrap_or_else(|p| p.into_inner())
}

/// Replace `key`'s value; the key is allocated only the first time it is seen, so the
/// samples of a known sender cost no allocation.
fn put_latest<V>(map: &mut BTreeMap<String, V>, key: &str, v: V) {
    match map.get_mut(key) {
        Some(old) => *old = v,
        None => {
            map.insert(key.to_string(), v);
        }
    }
}

impl LiveUnit {
    /// Subscribe to the pipeline. `selector` is the node name of the selector process.
    pub async fn start(
        bus: Arc<Bus>,
        selector: &str,
        timeout: Duration,
    ) -> Result<Self, common::bus::BusError> {
        let state = Arc::new(Mutex::new(State::default()));
        let k = bus.keys().clone();
        let mut subs: Vec<Box<dyn std::any::Any + Send>> = Vec::new();
        let mut rejects = Vec::new();

        let st = state.clone();
        let (s, r) = bus
            .subscribe::<SelectedNav, _>(&k.nav_selected(), move |m| {
                let mut g = lock(&st);
                // A solution older than the newest one (another estimator after a
                // switch, a reset) restarts the history so it stays in time order.
                if g.history.back().is_some_and(|b| b.t_us >= m.msg.nav.t_us) {
                    g.history.clear();
                }
                if g.history.len() >= HISTORY {
                    g.history.pop_front();
                }
                g.history.push_back(m.msg.nav.clone());
                g.selected = Some((m.msg, m.at));
            })
            .await?;
        subs.push(Box::new(s));
        rejects.push(r);

        let st = state.clone();
        let sel = k.nav_selected();
        let (s, r) = bus
            .subscribe_filtered::<NavState, _, _>(
                &k.nav_all(),
                move |key| key != sel,
                move |m| {
                    // The id is copied (a fixed-size string, no allocation).
                    let id = m.msg.estimator_id.clone();
                    put_latest(&mut lock(&st).navs, &id, (m.msg, m.at));
                },
            )
            .await?;
        subs.push(Box::new(s));
        rejects.push(r);

        let st = state.clone();
        let (s, r) = bus
            .subscribe::<Heartbeat, _>(&k.health_all(), move |m| {
                let n = m.msg.node.clone();
                put_latest(&mut lock(&st).beats, &n, (m.msg, m.at));
            })
            .await?;
        subs.push(Box::new(s));
        rejects.push(r);

        let st = state.clone();
        let s = bus
            .watch_alive(move |node, alive| {
                lock(&st).alive.insert(node.to_string(), alive);
            })
            .await?;
        subs.push(Box::new(s));

        let st = state.clone();
        let (s, r) = bus
            .subscribe::<ImuSample, _>(&k.raw(RawTopic::Imu), move |m| {
                let mut g = lock(&st);
                g.rates[0].hit(m.at);
                if let Some(c) = g.capture.as_mut() {
                    c.tracker.push_imu(&m.msg);
                    c.write(ReplayRecord::Imu(m.msg), 0);
                }
                g.imu = Some(m.msg);
            })
            .await?;
        subs.push(Box::new(s));
        rejects.push(r);

        // The same stream in batches (`sensor-publisher --imu-batch`): every sample counts
        // towards the rate and goes into a capture, as if it had come alone.
        let st = state.clone();
        let (s, r) = bus
            .subscribe::<ImuBatch, _>(&k.raw(RawTopic::ImuBatch), move |m| {
                let mut g = lock(&st);
                for s in &m.msg.samples {
                    g.rates[0].hit(m.at);
                    if let Some(c) = g.capture.as_mut() {
                        c.tracker.push_imu(s);
                        c.write(ReplayRecord::Imu(*s), 0);
                    }
                }
                if let Some(s) = m.msg.last() {
                    g.imu = Some(*s);
                }
            })
            .await?;
        subs.push(Box::new(s));
        rejects.push(r);

        let st = state.clone();
        let (s, r) = bus
            .subscribe::<MagSample, _>(&k.raw(RawTopic::Mag), move |m| {
                let mut g = lock(&st);
                g.rates[1].hit(m.at);
                if let Some(c) = g.capture.as_mut() {
                    c.tracker.push_mag(&m.msg);
                    c.write(ReplayRecord::Mag(m.msg), 1);
                }
                g.mag = Some(m.msg);
            })
            .await?;
        subs.push(Box::new(s));
        rejects.push(r);

        let st = state.clone();
        let (s, r) = bus
            .subscribe::<BaroSample, _>(&k.raw(RawTopic::Baro), move |m| {
                let mut g = lock(&st);
                g.rates[2].hit(m.at);
                if let Some(c) = g.capture.as_mut() {
                    c.write(ReplayRecord::Baro(m.msg), 2);
                }
                g.baro = Some(m.msg);
            })
            .await?;
        subs.push(Box::new(s));
        rejects.push(r);

        let st = state.clone();
        let (s, r) = bus
            .subscribe::<GnssFix, _>(&k.raw(RawTopic::Gnss), move |m| {
                let mut g = lock(&st);
                g.rates[3].hit(m.at);
                if let Some(c) = g.capture.as_mut() {
                    c.write(ReplayRecord::Gnss(m.msg), 3);
                }
                g.gnss = Some((m.msg, m.at));
            })
            .await?;
        subs.push(Box::new(s));
        rejects.push(r);

        let st = state.clone();
        let (s, r) = bus
            .subscribe::<VibrationMetrics, _>(&k.raw(RawTopic::Vibration), move |m| {
                lock(&st).vib = Some(m.msg);
            })
            .await?;
        subs.push(Box::new(s));
        rejects.push(r);

        Ok(Self {
            bus,
            rt: tokio::runtime::Handle::current(),
            state,
            rejects,
            selector: selector.to_string(),
            timeout,
            _subs: subs,
        })
    }

    fn query(&self, key: &str, body: Option<Value>) -> Result<Vec<(String, Value)>, UnitError> {
        let r = self
            .rt
            .block_on(self.bus.query_json(key, body.as_ref(), self.timeout));
        match r {
            Err(common::bus::BusError::NoReply(k)) => Err(UnitError::Timeout(k, self.timeout)),
            Err(e) => Err(UnitError::Rejected(e.to_string())),
            Ok(replies) => {
                let mut out = Vec::new();
                for (k, v) in replies {
                    match v {
                        Ok(v) => out.push((k, v)),
                        Err(e) => return Err(UnitError::Rejected(e)),
                    }
                }
                Ok(out)
            }
        }
    }

    /// The subscriptions' counters: messages accepted and refused, for the heartbeat's
    /// `msgs_in` and `msgs_rejected`.
    pub fn reject_stats(&self) -> Vec<Arc<RejectStats>> {
        self.rejects.clone()
    }

    fn check_estimator(&self, id: &str) -> Result<(), UnitError> {
        if lock(&self.state).navs.contains_key(id) {
            Ok(())
        } else {
            Err(UnitError::NoSuchEstimator(id.to_string()))
        }
    }
}

fn value_text(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, String)>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, x, out);
            }
        }
        other => out.push((prefix.to_string(), value_text(other))),
    }
}

impl Unit for LiveUnit {
    fn latest_selected(&self) -> Option<(NavState, f64)> {
        let g = lock(&self.state);
        g.selected
            .as_ref()
            .map(|(s, t)| (s.nav.clone(), t.elapsed().as_secs_f64()))
    }

    fn latest_gnss(&self) -> Option<(GnssFix, f64)> {
        lock(&self.state)
            .gnss
            .map(|(f, t)| (f, t.elapsed().as_secs_f64()))
    }

    fn selected_around(&self, t_us: u64) -> (Option<NavState>, Option<NavState>) {
        let g = lock(&self.state);
        let i = g.history.partition_point(|n| n.t_us <= t_us);
        (
            i.checked_sub(1).and_then(|j| g.history.get(j).cloned()),
            g.history.get(i).cloned(),
        )
    }

    fn snapshot(&self) -> Snapshot {
        let now = Instant::now();
        let g = lock(&self.state);
        let mut names: Vec<String> = g.alive.keys().cloned().collect();
        for n in g.beats.keys() {
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
        names.sort();
        let nodes = names
            .into_iter()
            .map(|n| {
                let hb = g.beats.get(&n);
                NodeView {
                    alive: g.alive.get(&n).copied().unwrap_or(false),
                    role: hb.map(|h| h.0.role),
                    state: hb.map(|h| h.0.state),
                    heartbeat_age_s: hb.map(|h| now.duration_since(h.1).as_secs_f64()),
                    msgs_rejected: hb.map_or(0, |h| h.0.msgs_rejected),
                    link: hb.and_then(|h| h.0.link),
                    name: n,
                }
            })
            .collect();
        Snapshot {
            nodes,
            selected: g
                .selected
                .as_ref()
                .map(|(s, t)| (s.clone(), now.duration_since(*t).as_secs_f64())),
            estimators: g
                .navs
                .values()
                .map(|(n, t)| (n.clone(), now.duration_since(*t).as_secs_f64()))
                .collect(),
            rates: RawRates {
                imu_hz: g.rates[0].hz(now),
                mag_hz: g.rates[1].hz(now),
                baro_hz: g.rates[2].hz(now),
                gnss_hz: g.rates[3].hz(now),
            },
            last_imu: g.imu,
            last_mag: g.mag,
            last_baro: g.baro,
            last_gnss: g
                .gnss
                .map(|(f, t)| (f, now.duration_since(t).as_secs_f64())),
            vibration: g.vib,
            bad_payloads: self.rejects.iter().map(|r| r.rejected()).sum(),
        }
    }

    fn select(&mut self, id: Option<&str>) -> Result<String, UnitError> {
        if let Some(i) = id {
            self.check_estimator(i)?;
        }
        let key = self.bus.keys().cmd(&self.selector, "select");
        let r = self.query(&key, Some(json!({ "id": id })))?;
        Ok(r.first()
            .map(|(_, v)| value_text(v))
            .unwrap_or_else(|| "done".into()))
    }

    fn param_get(
        &mut self,
        id: &str,
        name: Option<&str>,
    ) -> Result<Vec<(String, String)>, UnitError> {
        self.check_estimator(id)?;
        let key = self.bus.keys().cmd(id, "params");
        let r = self.query(&key, None)?;
        let mut out = Vec::new();
        if let Some((_, v)) = r.first() {
            flatten("", v, &mut out);
        }
        if let Some(n) = name {
            out.retain(|(k, _)| k == n);
            if out.is_empty() {
                return Err(UnitError::Rejected(format!(
                    "estimator `{id}` has no parameter `{n}`"
                )));
            }
        }
        Ok(out)
    }

    fn param_set(&mut self, id: &str, name: &str, value: &str) -> Result<String, UnitError> {
        self.check_estimator(id)?;
        let v: Value = match value {
            "true" | "on" => json!({ "Bool": true }),
            "false" | "off" => json!({ "Bool": false }),
            x => match x.parse::<f64>() {
                Ok(f) if f.is_finite() => json!({ "F64": f }),
                _ => {
                    return Err(UnitError::Rejected(format!(
                        "value `{value}` is not a number or true/false"
                    )))
                }
            },
        };
        let key = self.bus.keys().cmd(id, "param_set");
        self.query(&key, Some(json!({ "name": name, "value": v })))?;
        Ok(format!("{id}.{name} = {value}"))
    }

    fn reset(&mut self, id: &str) -> Result<String, UnitError> {
        self.check_estimator(id)?;
        let key = self.bus.keys().cmd(id, "reset");
        self.query(&key, None)?;
        Ok(format!("{id} reset"))
    }

    fn calibration(&self) -> Vec<(String, String)> {
        let key = format!(
            "{}/{}/cmd/*/calibration",
            common::keys::ROOT,
            self.bus.keys().vehicle()
        );
        match self.query(&key, None) {
            Ok(r) => {
                let mut out = Vec::new();
                for (k, v) in r {
                    flatten(&k, &v, &mut out);
                }
                out
            }
            Err(e) => vec![("error".into(), e.to_string())],
        }
    }

    fn cal_load(&mut self, path: &str) -> Result<String, UnitError> {
        if !std::path::Path::new(path).is_file() {
            return Err(UnitError::File(
                path.into(),
                "no such file on the unit".into(),
            ));
        }
        let key = format!(
            "{}/{}/cmd/*/calibration",
            common::keys::ROOT,
            self.bus.keys().vehicle()
        );
        let r = self.query(&key, Some(json!({ "load": path })))?;
        Ok(format!(
            "calibration {path} loaded by {}",
            r.iter()
                .map(|(k, _)| k.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ))
    }

    fn cal_capture_start(
        &mut self,
        kind: CaptureKind,
        seconds: f64,
        path: &str,
    ) -> Result<(), UnitError> {
        let mut g = lock(&self.state);
        if g.capture.is_some() {
            return Err(UnitError::Busy);
        }
        let f = File::create(path).map_err(|e| UnitError::File(path.into(), e.to_string()))?;
        let mut w = ReplayWriter::new(BufWriter::new(f))
            .map_err(|e| UnitError::File(path.into(), e.to_string()))?;
        let meta = format!(
            "rs232-console cal capture {} {seconds} s, vehicle {}",
            kind.as_str(),
            self.bus.keys().vehicle()
        );
        w.meta("source", &meta)
            .map_err(|e| UnitError::File(path.into(), e.to_string()))?;
        let now = Instant::now();
        g.capture = Some(Capture {
            kind,
            file: path.into(),
            until: now + Duration::from_secs_f64(seconds),
            started: now,
            seconds,
            writer: Some(w),
            samples: [0; 4],
            tracker: CoverageTracker::new(kind),
            error: None,
        });
        Ok(())
    }

    fn cal_capture_poll(&mut self) -> Option<Result<CaptureProgress, UnitError>> {
        let mut g = lock(&self.state);
        let c = g.capture.as_mut()?;
        if let Some(e) = c.error.take() {
            let file = c.file.clone();
            g.capture = None;
            return Some(Err(UnitError::File(file, e)));
        }
        let now = Instant::now();
        if now < c.until {
            let frac = now.duration_since(c.started).as_secs_f64() / c.seconds;
            return Some(Ok(CaptureProgress::Running(
                frac.min(1.0),
                c.tracker.coverage(),
            )));
        }
        let mut c = g.capture.take()?;
        drop(g);
        if let Some(w) = c.writer.take() {
            if let Err(e) = w.finish() {
                return Some(Err(UnitError::File(c.file, e.to_string())));
            }
        }
        Some(Ok(CaptureProgress::Done(CaptureReport {
            kind: c.kind.as_str(),
            file: c.file,
            seconds: c.seconds,
            samples: c.samples,
            coverage: c.tracker.coverage(),
        })))
    }
}
