//! `sensor-publisher --source SPEC …`: publish raw sensor streams on Zenoh.
//!
//! Keys (`uavnav/<vehicle>/…`): `raw/imu` (or `raw/imu_batch` with `--imu-batch N`),
//! `raw/mag`, `raw/baro`, `raw/gnss`,
//! `raw/vibration` (wire envelopes, QoS real-time / express / drop), `sim/truth` (JSON
//! ground truth of simulator and replay runs), `status/<node>` (JSON link and stream
//! statistics, 1 Hz), `health/<node>` (heartbeat), `alive/<node>` (liveliness).
//!
//! With `--calibration FILE` every IMU and magnetometer sample is corrected in software
//! ([`Corrector`]) before it is published. The queryable `cmd/<node>/calibration` describes
//! the calibration in use (query without body) or loads another file (`{"load": "PATH"}`),
//! which replaces the old one for the following samples only if it is valid.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use common::bus::{
    reply_error, reply_json, Bus, BusArgs, BusError, NodeCounters, Qos, TypedPublisher,
};
use common::keys::RawTopic;
use common::msg::{
    BaroSample, GnssFix, HealthState, ImuBatch, ImuSample, MagSample, NodeRole, VibrationMetrics,
    IMU_BATCH_MAX,
};
use sensor_publisher::calib::file::{CalibrationFile, Corrector};
use sensor_publisher::sources::{self, Event, Next, Pacer, SimOptions, SourceSpec};
use serde::Serialize;
use zenoh::Wait;

/// Command-line arguments.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Source: `sim:SCENARIO`, `replay:FILE`, `ibl:PORT[@BAUD]`, `ibl:tcp:HOST:PORT`,
    /// `ubx:PORT[@BAUD]`, `nmea:PORT[@BAUD]` (also `ubx:tcp:…`, `nmea:tcp:…`),
    /// `mavlink:PORT[:BAUD]`, `mavlink:udp:BIND:PORT`, `mavlink:udpout:HOST:PORT`,
    /// `mavlink:tcp:HOST:PORT`.
    #[arg(long, short, value_name = "SPEC")]
    source: Option<String>,
    /// Pace recorded sources at this multiple of real time.
    #[arg(long, value_name = "X", default_value_t = 1.0)]
    speed: f64,
    /// Publish recorded sources as fast as possible (no pacing); the raw streams then
    /// block for a slow subscriber instead of dropping samples.
    #[arg(long)]
    fast: bool,
    /// Simulator seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Simulator duration, s (scenario default otherwise).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Simulator IMU rate, Hz (`mavlink:`: the IMU rate requested from the board).
    #[arg(long, value_name = "HZ")]
    imu_rate: Option<f64>,
    /// UTC at the start of a `sim:` run: `now` (the current UTC, whole second) or
    /// `YYYY-MM-DDTHH:MM:SS` (UTC).
    #[arg(long, value_name = "UTC", default_value = "now")]
    utc_start: String,
    /// Node name (`status/<NODE>`, `health/<NODE>`, `alive/<NODE>`).
    #[arg(long, default_value = "sensors")]
    node: String,
    /// Do not publish ground truth.
    #[arg(long)]
    no_truth: bool,
    /// Wait this long after opening the session before publishing (lets subscribers
    /// connect), ms.
    #[arg(long, value_name = "MS", default_value_t = 0)]
    start_delay_ms: u64,
    /// Calibration file (TOML, see CALIBRATION.md) applied to every IMU and magnetometer
    /// sample before publishing; replaceable at run time via `cmd/<NODE>/calibration`.
    #[arg(long, value_name = "FILE")]
    calibration: Option<PathBuf>,
    /// Publish the IMU N samples at a time on `raw/imu_batch` instead of one by one on
    /// `raw/imu` (2–32; 1: unbatched). Fewer messages and wake-ups downstream; the oldest
    /// sample of a batch waits N − 1 sample periods. A batch is sent early before a GNSS
    /// fix (so the estimators have the IMU up to the fix's time when it arrives) and when
    /// the source idles or ends.
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u8).range(1..=IMU_BATCH_MAX as i64))]
    imu_batch: u8,
    #[command(flatten)]
    bus: BusArgs,
}

/// Where IMU samples go: one message each on `raw/imu`, or gathered into `raw/imu_batch`.
enum ImuOut {
    Single(TypedPublisher<ImuSample>),
    Batch {
        publisher: TypedPublisher<ImuBatch>,
        n: usize,
        pending: Box<ImuBatch>,
    },
}

impl ImuOut {
    /// Publish `s`, or keep it for the batch. Returns the samples published (a batch's
    /// worth when it filled).
    fn put(&mut self, s: &ImuSample) -> Result<u64, BusError> {
        match self {
            Self::Single(p) => p.put(s).map(|_| 1),
            Self::Batch {
                publisher,
                n,
                pending,
            } => {
                let mut sent = 0;
                // Time must increase within a batch: an older or repeated sample (a
                // replay's glitch) starts a new batch rather than making this one invalid.
                if pending.last().is_some_and(|l| s.t_us <= l.t_us) {
                    sent += send_batch(publisher, pending)?;
                }
                // Cannot fail: a batch goes out as soon as it holds n ≤ capacity samples.
                let _ = pending.samples.push(*s);
                if pending.samples.len() >= *n {
                    sent += send_batch(publisher, pending)?;
                }
                Ok(sent)
            }
        }
    }

    /// Publish the samples kept so far (none: nothing sent). Returns how many.
    fn flush(&mut self) -> Result<u64, BusError> {
        match self {
            Self::Single(_) => Ok(0),
            Self::Batch {
                publisher, pending, ..
            } => send_batch(publisher, pending),
        }
    }
}

/// Publish `pending` (if not empty) and empty it; the samples sent.
fn send_batch(p: &TypedPublisher<ImuBatch>, pending: &mut ImuBatch) -> Result<u64, BusError> {
    if pending.samples.is_empty() {
        return Ok(0);
    }
    let k = pending.samples.len() as u64;
    let r = p.put(pending);
    pending.samples.clear();
    r.map(|_| k)
}

#[derive(Debug, Default, Clone, Copy, Serialize)]
struct Published {
    imu: u64,
    mag: u64,
    baro: u64,
    gnss: u64,
    vibration: u64,
    truth: u64,
    reference: u64,
    errors: u64,
}

/// Samples corrected by the calibration in use, and successful run-time loads.
#[derive(Debug, Default, Clone, Copy, Serialize)]
struct Corrected {
    imu: u64,
    mag: u64,
    loads: u64,
}

/// The calibration in use: the file it came from and its corrector.
struct ActiveCalibration {
    file: PathBuf,
    cal: CalibrationFile,
    corrector: Corrector,
}

impl ActiveCalibration {
    fn load(path: &Path) -> anyhow::Result<Self> {
        let cal = CalibrationFile::load(path)?;
        let corrector = Corrector::new(&cal)?;
        Ok(Self {
            file: path.to_path_buf(),
            cal,
            corrector,
        })
    }
}

/// Shared between the publishing thread and the queryable; a load replaces the whole
/// `Arc` at once, so a sample is corrected either entirely by the old or by the new file.
type SharedCalibration = Arc<Mutex<Option<Arc<ActiveCalibration>>>>;

fn current(c: &SharedCalibration) -> Option<Arc<ActiveCalibration>> {
    c.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

/// The JSON description of the calibration in use (`file` null if none).
fn describe(c: Option<&ActiveCalibration>) -> serde_json::Value {
    match c {
        None => serde_json::json!({ "file": null, "version": null, "sections": [] }),
        Some(a) => {
            let mut v = serde_json::to_value(&a.cal).unwrap_or_else(|_| serde_json::json!({}));
            let sections: Vec<&str> = [
                ("accel", a.cal.accel.is_some()),
                ("gyro", a.cal.gyro.is_some()),
                ("mag", a.cal.mag.is_some()),
                ("noise", a.cal.noise.is_some()),
            ]
            .into_iter()
            .filter_map(|(n, present)| present.then_some(n))
            .collect();
            if let Some(o) = v.as_object_mut() {
                o.insert("file".into(), a.file.display().to_string().into());
                o.insert("sections".into(), serde_json::json!(sections));
            }
            v
        }
    }
}

/// Answer one `cmd/<node>/calibration` query.
fn answer_calibration(
    q: &zenoh::query::Query,
    key: &str,
    shared: &SharedCalibration,
    loads: &AtomicU64,
) {
    let r = match common::bus::query_body(q) {
        Err(e) => reply_error(q, &e),
        Ok(None) => reply_json(q, key, &describe(current(shared).as_deref())),
        Ok(Some(body)) => match body.get("load").and_then(|p| p.as_str()) {
            None => reply_error(q, "expected no body or {\"load\": \"PATH\"}"),
            Some(path) => match ActiveCalibration::load(Path::new(path)) {
                Ok(a) => {
                    let file = a.file.display().to_string();
                    *shared.lock().unwrap_or_else(|e| e.into_inner()) = Some(Arc::new(a));
                    loads.fetch_add(1, Ordering::Relaxed);
                    tracing::info!(file, "calibration loaded");
                    reply_json(q, key, &serde_json::json!({ "ok": true, "file": file }))
                }
                Err(e) => {
                    tracing::warn!("calibration {path} refused: {e:#}");
                    reply_error(q, &format!("{e:#}"))
                }
            },
        },
    };
    if let Err(e) = r {
        tracing::debug!("calibration reply failed: {e}");
    }
}

#[derive(Serialize)]
struct Status<'a> {
    node: &'a str,
    source: &'a str,
    uptime_s: f64,
    last_t_us: u64,
    published: Published,
    corrected: Corrected,
    calibration: Option<String>,
    link: Option<common::msg::LinkStats>,
    detail: Option<serde_json::Value>,
    finished: bool,
}

use common::bus::shutdown_signal as shutdown;

/// `now` or `YYYY-MM-DDTHH:MM:SS[Z]` as `[year, month, day, hour, minute, second]`.
fn parse_utc_start(s: &str) -> anyhow::Result<[u16; 6]> {
    if s == "now" {
        let unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .context("the system clock is before 1970")?
            .as_secs();
        let u = common::msg::UtcTime::from_unix_us(unix_s as i64 * 1_000_000);
        return Ok([
            u.year,
            u.month.into(),
            u.day.into(),
            u.hour.into(),
            u.minute.into(),
            u.second.into(),
        ]);
    }
    let bad = || anyhow::anyhow!("--utc-start `{s}`: expected `now` or YYYY-MM-DDTHH:MM:SS");
    let t = s.strip_suffix('Z').unwrap_or(s);
    let (d, h) = t.split_once('T').ok_or_else(bad)?;
    let f: Vec<u16> = d
        .split('-')
        .chain(h.split(':'))
        .map(|x| x.parse::<u16>().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    let [y, mo, da, hh, mi, ss] = <[u16; 6]>::try_from(f).map_err(|_| bad())?;
    let u = common::msg::UtcTime {
        year: y,
        month: mo.try_into().map_err(|_| bad())?,
        day: da.try_into().map_err(|_| bad())?,
        hour: hh.try_into().map_err(|_| bad())?,
        minute: mi.try_into().map_err(|_| bad())?,
        second: ss.try_into().map_err(|_| bad())?,
        nanos: 0,
    };
    anyhow::ensure!(
        u.is_valid() && u.second < 60,
        "--utc-start `{s}`: not a valid UTC time"
    );
    Ok([y, mo, da, hh, mi, ss])
}

pub fn main(a: Args) -> anyhow::Result<()> {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
    let spec_text = a
        .source
        .clone()
        .context("--source SPEC is required (e.g. --source sim:circuit)")?;
    let spec: SourceSpec = spec_text.parse()?;
    anyhow::ensure!(
        a.fast || (a.speed.is_finite() && a.speed > 0.0),
        "--speed must be positive"
    );
    common::keys::validate_name(&a.node).context("--node")?;
    let calibration: SharedCalibration = Arc::new(Mutex::new(match &a.calibration {
        Some(p) => Some(Arc::new(
            ActiveCalibration::load(p).context("invalid --calibration")?,
        )),
        None => None,
    }));
    let mut src = sources::open(
        &spec,
        &SimOptions {
            seed: a.seed,
            duration_s: a.duration,
            imu_hz: a.imu_rate,
            utc_start: Some(parse_utc_start(&a.utc_start)?),
        },
    )?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async move {
        let bus = Bus::open(&a.bus).await.context("cannot open the Zenoh session")?;
        let k = bus.keys().clone();
        // An unpaced replay has no deadline: it blocks for a slow subscriber instead of
        // dropping what it was asked to publish.
        let sensor_qos = if a.fast { Qos::SENSOR_UNPACED } else { Qos::SENSOR };
        let mut imu = if a.imu_batch > 1 {
            ImuOut::Batch {
                publisher: bus.publisher::<ImuBatch>(&k.raw(RawTopic::ImuBatch), sensor_qos).await?,
                n: usize::from(a.imu_batch),
                pending: Box::default(),
            }
        } else {
            ImuOut::Single(bus.publisher::<ImuSample>(&k.raw(RawTopic::Imu), sensor_qos).await?)
        };
        let mag = bus.publisher::<MagSample>(&k.raw(RawTopic::Mag), sensor_qos).await?;
        let baro = bus.publisher::<BaroSample>(&k.raw(RawTopic::Baro), sensor_qos).await?;
        let gnss = bus.publisher::<GnssFix>(&k.raw(RawTopic::Gnss), sensor_qos).await?;
        let vib = bus
            .publisher::<VibrationMetrics>(&k.raw(RawTopic::Vibration), sensor_qos)
            .await?;
        let truth = bus
            .session()
            .declare_publisher(k.sim_truth())
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let reference = bus
            .session()
            .declare_publisher(k.reference(&a.node))
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let status_key = k.status(&a.node);
        let loads = Arc::new(AtomicU64::new(0));
        let (qc, ql) = (calibration.clone(), loads.clone());
        let cal_key = k.cmd(&a.node, "calibration");
        let _cal_q = bus
            .session()
            .declare_queryable(cal_key.clone())
            .callback(move |q| answer_calibration(&q, &cal_key, &qc, &ql))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let _token = bus.declare_alive(&a.node).await?;
        let counters = Arc::new(NodeCounters::default());
        counters.set_state(HealthState::Ok);
        let _hb = bus
            .spawn_heartbeat(&a.node, NodeRole::SensorPublisher, Duration::from_millis(50), counters.clone())
            .await?;
        if a.start_delay_ms > 0 {
            tokio::time::sleep(Duration::from_millis(a.start_delay_ms)).await;
        }
        tracing::info!(source = %src.describe(), "publishing");
        let stop = Arc::new(AtomicBool::new(false));
        let st = stop.clone();
        let session = bus.session().clone();
        let node = a.node.clone();
        let (fast, speed, no_truth) = (a.fast, a.speed, a.no_truth);
        let mut work = tokio::task::spawn_blocking(move || -> anyhow::Result<Published> {
            let mut pacer = Pacer::new(if fast { 0.0 } else { speed });
            let mut n = Published::default();
            let mut corrected = Corrected::default();
            let started = Instant::now();
            let mut next_status = Instant::now();
            let mut last_t = 0u64;
            let mut finished = false;
            let live = src.live();
            while !st.load(Ordering::Relaxed) {
                let ev = match src.next_event() {
                    Next::Event(t) => Some(t),
                    Next::Idle => None,
                    Next::End => {
                        finished = true;
                        None
                    }
                    Next::Error(e) => {
                        tracing::error!("source failed: {e}");
                        finished = true;
                        None
                    }
                };
                // A batch never waits for an idle or ended source, and goes out before a
                // GNSS fix: the workers then have the IMU up to the fix's time when it
                // arrives. Magnetometer and barometer samples may lead the batch by < N
                // IMU periods: the estimators fuse them on a delayed horizon at their own
                // time (`eskf`, `px4`) or at the newest IMU time (`thesis`).
                let fix_due = ev.as_ref().is_some_and(|t| matches!(t.ev, Event::Gnss(_)));
                if ev.is_none() || fix_due {
                    match imu.flush() {
                        Ok(k) => n.imu += k,
                        Err(e) => {
                            n.errors += 1;
                            tracing::debug!("publish failed: {e}");
                        }
                    }
                }
                if let Some(t) = ev {
                    if !live {
                        pacer.wait(t.t_us);
                    }
                    last_t = t.t_us;
                    let cal = match &t.ev {
                        Event::Imu(_) | Event::Mag(_) => current(&calibration),
                        _ => None,
                    };
                    let r = match &t.ev {
                        Event::Imu(s) => match &cal {
                            Some(c) => {
                                corrected.imu += 1;
                                imu.put(&c.corrector.imu(s))
                            }
                            None => imu.put(s),
                        }
                        .map(|k| n.imu += k),
                        Event::Mag(s) => match &cal {
                            Some(c) => {
                                corrected.mag += 1;
                                mag.put(&c.corrector.mag(s))
                            }
                            None => mag.put(s),
                        }
                        .map(|_| n.mag += 1),
                        Event::Baro(s) => baro.put(s).map(|_| n.baro += 1),
                        Event::Gnss(s) => gnss.put(s).map(|_| n.gnss += 1),
                        Event::Vibration(s) => vib.put(s).map(|_| n.vibration += 1),
                        Event::Truth(tr) => {
                            if !no_truth {
                                if let Ok(body) = serde_json::to_vec(tr) {
                                    if truth.put(body).wait().is_ok() {
                                        n.truth += 1;
                                    }
                                }
                            }
                            Ok(())
                        }
                        Event::Reference(r) => {
                            if let Ok(body) = serde_json::to_vec(r) {
                                if reference.put(body).wait().is_ok() {
                                    n.reference += 1;
                                }
                            }
                            Ok(())
                        }
                    };
                    match r {
                        Ok(()) => {
                            counters.msgs_out.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => {
                            n.errors += 1;
                            tracing::debug!("publish failed: {e}");
                        }
                    }
                }
                let now = Instant::now();
                if now >= next_status || finished {
                    next_status = now + Duration::from_secs(1);
                    let link = src.link_stats();
                    counters.set_link(link);
                    if live {
                        let open = link.is_some_and(|l| l.frames_ok > 0);
                        counters.set_state(if open { HealthState::Ok } else { HealthState::Degraded });
                    }
                    let s = Status {
                        node: &node,
                        source: &spec_text,
                        uptime_s: started.elapsed().as_secs_f64(),
                        last_t_us: last_t,
                        published: n,
                        corrected: Corrected {
                            loads: loads.load(Ordering::Relaxed),
                            ..corrected
                        },
                        calibration: current(&calibration).map(|c| c.file.display().to_string()),
                        link,
                        detail: src.detail(),
                        finished,
                    };
                    if let Ok(body) = serde_json::to_vec(&s) {
                        let _ = session
                            .put(status_key.clone(), body)
                            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                            .wait();
                    }
                }
                if finished {
                    break;
                }
            }
            Ok(n)
        });
        tokio::select! {
            _ = shutdown() => {
                stop.store(true, Ordering::Relaxed);
                let _ = (&mut work).await;
                tracing::info!("stopped");
            }
            r = &mut work => {
                let n = r.context("publisher thread failed")??;
                tracing::info!(imu = n.imu, gnss = n.gnss, baro = n.baro, mag = n.mag, "source finished");
            }
        }
        let _ = bus.session().close().await;
        Ok(())
    })
}
