//! Recording from and playing back onto Zenoh (feature `zenoh`).
//!
//! [`record`] subscribes to a key expression and writes every sample's payload to an
//! MCAP file ([`crate::mcap_io`]) with its reception time and, when the sample carries a
//! Zenoh timestamp, its publication time. [`play`] publishes a recording's samples on
//! their original keys with their original spacing (divided by a speed factor).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;
use zenoh::Session;

use crate::mcap_io::{McapIoError, Recorded, Recorder};

/// Errors of live recording and playback.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// Zenoh refused an operation.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// Writing the recording failed.
    #[error(transparent)]
    Mcap(#[from] McapIoError),
    /// A file could not be created.
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
}

fn unix_ns(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos().min(u128::from(u64::MAX)) as u64)
}

/// Counts of a recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordStats {
    /// Samples written.
    pub messages: u64,
    /// Samples that could not be written (the error was logged once).
    pub failed: u64,
}

/// Record every `Put` sample on `key_expr` into `out` until `stop` is set (checked every
/// 50 ms) or `duration` has passed; then write the MCAP summary.
pub async fn record<W: std::io::Write + std::io::Seek + Send + 'static>(
    session: &Session,
    key_expr: &str,
    out: W,
    duration: Option<Duration>,
    stop: Arc<AtomicBool>,
) -> Result<(W, RecordStats), LiveError> {
    let (tx, rx) = std::sync::mpsc::channel::<Recorded>();
    let writer = std::thread::Builder::new()
        .name("mcap-writer".into())
        .spawn(move || -> Result<(W, RecordStats), McapIoError> {
            let mut rec = Recorder::new(out)?;
            let mut st = RecordStats::default();
            for m in rx {
                match rec.record(&m.topic, &m.data, m.log_time_ns, m.publish_time_ns) {
                    Ok(()) => st.messages += 1,
                    Err(e) => {
                        if st.failed == 0 {
                            tracing::error!("sample on {} not recorded: {e}", m.topic);
                        }
                        st.failed += 1;
                    }
                }
            }
            Ok((rec.finish()?, st))
        })?;
    let sub = session
        .declare_subscriber(key_expr.to_string())
        .callback(move |s| {
            if s.kind() != SampleKind::Put {
                return;
            }
            let log = unix_ns(SystemTime::now());
            let publish = s
                .timestamp()
                .map_or(log, |ts| unix_ns(ts.get_time().to_system_time()));
            let _ = tx.send(Recorded {
                topic: s.key_expr().as_str().to_string(),
                log_time_ns: log,
                publish_time_ns: publish,
                sequence: 0,
                data: s.payload().to_bytes().into_owned(),
            });
        })
        .await
        .map_err(|e| LiveError::Zenoh(e.to_string()))?;
    tracing::info!("subscribed to {key_expr}");
    let t0 = Instant::now();
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| t0.elapsed() < d) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Dropping the subscriber drops the callback and with it the sender.
    sub.undeclare()
        .await
        .map_err(|e| LiveError::Zenoh(e.to_string()))?;
    let r = writer
        .join()
        .map_err(|_| LiveError::Zenoh("recording thread panicked".into()))??;
    Ok(r)
}

/// QoS for a key on playback: raw sensor and nav streams real-time/drop, the rest data.
fn qos_of(key: &str) -> (Priority, CongestionControl, bool) {
    if key.contains("/raw/") {
        (Priority::RealTime, CongestionControl::Drop, true)
    } else if key.contains("/nav/") || key.contains("/health/") {
        (Priority::InteractiveHigh, CongestionControl::Drop, true)
    } else {
        (Priority::Data, CongestionControl::Block, false)
    }
}

/// Publish `msgs` (in `log_time` order) on their keys, keeping their spacing divided by
/// `speed` (`speed` ≤ 0 or infinite: as fast as possible). Returns the samples published.
pub async fn play(
    session: &Session,
    msgs: &[Recorded],
    speed: f64,
    stop: Arc<AtomicBool>,
) -> Result<u64, LiveError> {
    let mut pubs = std::collections::HashMap::new();
    let Some(first) = msgs.first() else {
        return Ok(0);
    };
    let t_rec0 = first.log_time_ns;
    let start = Instant::now();
    let mut n = 0u64;
    for m in msgs {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if speed.is_finite() && speed > 0.0 {
            let due =
                Duration::from_secs_f64(m.log_time_ns.saturating_sub(t_rec0) as f64 / 1e9 / speed);
            let now = start.elapsed();
            if due > now {
                tokio::time::sleep(due - now).await;
            }
        }
        if !pubs.contains_key(&m.topic) {
            let (p, c, e) = qos_of(&m.topic);
            let publ = session
                .declare_publisher(m.topic.clone())
                .priority(p)
                .congestion_control(c)
                .express(e)
                .await
                .map_err(|e| LiveError::Zenoh(e.to_string()))?;
            pubs.insert(m.topic.clone(), publ);
        }
        if let Some(p) = pubs.get(&m.topic) {
            p.put(m.data.clone())
                .await
                .map_err(|e| LiveError::Zenoh(e.to_string()))?;
            n += 1;
        }
    }
    Ok(n)
}

/// The subscriptions that keep a [`crate::monitor::MonitorState`] up to date; dropping
/// it ends them.
pub struct Watch {
    _keep: std::sync::Mutex<Vec<Box<dyn Send>>>,
    rejects: Vec<Arc<common::bus::RejectStats>>,
}

impl Watch {
    /// Payloads refused by the subscriptions (bad schema, corrupt, NaN).
    pub fn rejected(&self) -> u64 {
        self.rejects.iter().map(|r| r.rejected()).sum()
    }
}

/// Subscribe to heartbeats, every `nav/<id>`, `nav/selected`, `raw/gnss`, the other raw
/// streams (counted only) and the liveliness tokens, feeding `state` (the monitors' data model). Only subscribes: it
/// declares no publisher, queryable or token (read-only).
pub async fn watch(
    bus: &common::bus::Bus,
    state: Arc<std::sync::Mutex<crate::monitor::MonitorState>>,
) -> Result<Watch, common::bus::BusError> {
    use common::msg::{GnssFix, Heartbeat, NavState, SelectedNav};
    let keys = bus.keys().clone();
    let mut keep: Vec<Box<dyn Send>> = Vec::new();
    let mut rejects = Vec::new();
    let s = state.clone();
    let (h, st) = bus
        .subscribe::<Heartbeat, _>(&keys.health_all(), move |r| {
            if let Ok(mut g) = s.lock() {
                g.on_heartbeat(r.header.seq, r.msg, r.at);
            }
        })
        .await?;
    keep.push(Box::new(h));
    rejects.push(st);
    let s = state.clone();
    let k2 = keys.clone();
    let (n, st) = bus
        .subscribe_filtered::<NavState, _, _>(
            &keys.nav_all(),
            move |k| k2.estimator_of(k).is_some(),
            move |r| {
                let id = r.msg.estimator_id.as_str().to_string();
                if let Ok(mut g) = s.lock() {
                    g.on_nav(&id, r.header.seq, r.msg, r.at);
                }
            },
        )
        .await?;
    keep.push(Box::new(n));
    rejects.push(st);
    let s = state.clone();
    let (n, st) = bus
        .subscribe::<SelectedNav, _>(&keys.nav_selected(), move |r| {
            if let Ok(mut g) = s.lock() {
                g.on_selected(r.header.seq, r.msg, r.at);
            }
        })
        .await?;
    keep.push(Box::new(n));
    rejects.push(st);
    let s = state.clone();
    let (n, st) = bus
        .subscribe::<GnssFix, _>(&keys.raw(common::keys::RawTopic::Gnss), move |r| {
            if let Ok(mut g) = s.lock() {
                g.on_gnss(r.header.seq, r.msg, r.at);
            }
        })
        .await?;
    keep.push(Box::new(n));
    rejects.push(st);
    // The other raw streams: only their arrivals are counted (rates, loss, staleness).
    macro_rules! count_raw {
        ($ty:ty, $topic:expr, $name:literal) => {{
            let s = state.clone();
            let (n, st) = bus
                .subscribe::<$ty, _>(&keys.raw($topic), move |r| {
                    if let Ok(mut g) = s.lock() {
                        g.on_raw($name, r.header.seq, r.at);
                    }
                })
                .await?;
            keep.push(Box::new(n));
            rejects.push(st);
        }};
    }
    use common::keys::RawTopic;
    count_raw!(common::msg::ImuSample, RawTopic::Imu, "imu");
    count_raw!(common::msg::ImuBatch, RawTopic::ImuBatch, "imu_batch");
    count_raw!(common::msg::MagSample, RawTopic::Mag, "mag");
    count_raw!(common::msg::BaroSample, RawTopic::Baro, "baro");
    count_raw!(
        common::msg::VibrationMetrics,
        RawTopic::Vibration,
        "vibration"
    );
    let s = state.clone();
    let alive = bus
        .watch_alive(move |node, up| {
            if let Ok(mut g) = s.lock() {
                g.on_alive(node, up);
            }
        })
        .await?;
    keep.push(Box::new(alive));
    Ok(Watch {
        _keep: std::sync::Mutex::new(keep),
        rejects,
    })
}
