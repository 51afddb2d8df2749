//! `uavnav-latency-bench`: what the pipeline costs, against what merely moving the same
//! messages through the same topology costs, measured in one run.
//!
//! The bench is the sensor: it publishes `raw/imu` at `--rate` Hz (GNSS 5 Hz, baro 25 Hz,
//! mag 50 Hz, so the estimators run their full update path), each sample stamped with its
//! publication instant on the bench's clock. It starts one or more **pipelines**, each the
//! whole chain as separate processes on loopback:
//!
//! ```text
//! bench (sensor) ─raw/*─► worker thesis ─┐
//!                └──────► worker eskf ───┴─nav/*─► selector ─nav/selected─► can-gateway (candump → bench)
//!                                                                        ├► rs232-console (NMEA 10 Hz → pty)
//!                                                                        └► bench (latency)
//! ```
//!
//! `real` runs `ekf-worker run` ×2, `ekf-worker select`, `can-gateway --candump -`,
//! `rs232-console --nmea 10`; `null` runs `uavnav-null-stage` in each place (same keys,
//! QoS, message types and sizes, subscriptions, heartbeats; decode → re-encode →
//! republish, nothing else). A suffix changes how a pipeline's processes meet: `-unix`
//! (every link a Zenoh Unix-socket link, `unixsock-stream/…`, instead of TCP loopback),
//! `-zrt` (Zenoh's own default runtime layout, `ZENOH_RUNTIME=()`, instead of
//! `common::bus::init_process`'s single thread), `-shm` (every sample through Zenoh shared
//! memory, `--shm`; a build with `--features uavnav-deploy/shm`), `-batchN` (the IMU
//! published N samples at a time on `raw/imu_batch`, as `sensor-publisher --imu-batch N`
//! does: a batch goes out when full or before a GNSS fix; one solution per batch). Every pipeline runs from the start (on its
//! own vehicle name and hub session, so they never see each other) but only one is fed at a
//! time: the measurement is `--windows` windows per pipeline, round robin, each after a
//! `--settle` pause, so every pipeline sees the same machine load over the run.
//!
//! Per window and pipeline: latency raw IMU publish → `nav/selected` receipt at the bench
//! (p50/p90/p99/max; of a batch: from its publication, i.e. its newest sample, and the
//! age of its oldest sample at receipt, which adds the wait for the batch to fill), raw IMU publish → the candump line of the CANaerospace frame that
//! carries that solution (304 body roll rate: the bench's gyro signal is a sawtooth, so
//! every solution's roll rate is distinct and a frame is matched to its solution by value),
//! CPU per process (`/proc/<pid>/task/*/schedstat`), context switches per IMU sample,
//! allocations per IMU sample (the bench and the null stages count theirs), machine busy
//! and steal. The summary gives medians of the windows and the ratios to the `null`
//! pipeline.
//!
//! ```text
//! uavnav-latency-bench [--rate 500] [--duration 60] [--windows 3] [--compare null[,null-unix,real-unix,null-zrt,…]] [--json FILE]
//! ```

use std::collections::VecDeque;
use std::io::{BufRead, Read};
use std::os::fd::OwnedFd;
use std::path::PathBuf;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context};
use clap::Parser;
use common::bus::{Bus, BusArgs, Qos, TypedPublisher};
use common::canaerospace::{ids, Message};
use common::keys::RawTopic;
use common::msg::{
    BaroSample, FixType, GnssFix, ImuBatch, ImuData, ImuSample, MagSample, SelectedNav,
    IMU_BATCH_MAX,
};
use uavnav_deploy::bench::{
    allocations, machine_ticks, median, proc_counters, quantile, AllocCounts, CountingAlloc,
    ProcCounters,
};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[derive(Parser)]
#[command(
    name = "uavnav-latency-bench",
    about = "raw IMU → nav/selected → CAN latency, CPU, context switches and allocations per process; real pipeline against a null pipeline in one run"
)]
struct Args {
    /// IMU rate, Hz.
    #[arg(long, default_value_t = 500.0)]
    rate: f64,
    /// Measured time per pipeline, s, split into `--windows` windows.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Windows per pipeline (round robin over the pipelines).
    #[arg(long, default_value_t = 3)]
    windows: usize,
    /// Pause after switching the feed to a pipeline before its window starts, s.
    #[arg(long, default_value_t = 3.0)]
    settle: f64,
    /// Pipelines to run beside `real`, comma-separated: `null`, `real`/`null` with the
    /// suffixes `-unix` (Unix-socket links), `-zrt` (Zenoh's default runtime layout) and
    /// `-shm` (Zenoh shared memory; built with `--features uavnav-deploy/shm`) and
    /// `-batchN` (IMU in batches of N, 2–32), e.g. `null,null-unix,real-unix,null-batch10`.
    #[arg(long, value_delimiter = ',')]
    compare: Vec<String>,
    /// Estimator variants, one worker each.
    #[arg(long = "variant", default_values_t = ["thesis".to_string(), "eskf".to_string()])]
    variants: Vec<String>,
    /// Write every window and the summary as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// A Zenoh JSON5 configuration used by the bench and every process it starts.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// After the windows, count every process's heap allocations for this many seconds
    /// per pipeline with `perf stat` on uprobes of libc's malloc, calloc, realloc and
    /// posix_memalign (needs `perf` and root; the probes the bench adds it removes). The
    /// real stages do not count their own allocations; this counts them from outside.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    alloc_window: f64,
}

/// What a pipeline is made of and how its processes meet.
#[derive(Debug, Clone, PartialEq)]
struct Spec {
    label: String,
    null: bool,
    unix: bool,
    zenoh_default_runtime: bool,
    shm: bool,
    /// IMU samples per message (1: one by one on `raw/imu`).
    batch: usize,
}

impl Spec {
    fn parse(s: &str) -> anyhow::Result<Self> {
        let mut parts = s.trim().split('-');
        let null = match parts.next() {
            Some("real") => false,
            Some("null") => true,
            _ => bail!("pipeline `{s}`: starts with `real` or `null`"),
        };
        let mut spec = Spec {
            label: s.trim().to_string(),
            null,
            unix: false,
            zenoh_default_runtime: false,
            shm: false,
            batch: 1,
        };
        for p in parts {
            match p {
                "unix" => spec.unix = true,
                "zrt" => spec.zenoh_default_runtime = true,
                "shm" => spec.shm = true,
                b if b.starts_with("batch") => {
                    spec.batch = b["batch".len()..]
                        .parse()
                        .ok()
                        .filter(|n| (2..=IMU_BATCH_MAX).contains(n))
                        .with_context(|| {
                            format!("pipeline `{s}`: `{b}`: batchN with N in 2..={IMU_BATCH_MAX}")
                        })?;
                }
                other => {
                    bail!("pipeline `{s}`: unknown option `{other}` (unix, zrt, shm, batchN)")
                }
            }
        }
        Ok(spec)
    }
}

/// Latency recorder of one pipeline, fed by the bench's `nav/selected` subscriber and the
/// gateway's candump reader.
#[derive(Default)]
struct Recorder {
    measuring: AtomicBool,
    received: AtomicU64,
    nav_us: Mutex<Vec<f64>>,
    /// Age of the oldest IMU sample in each received solution (= `nav_us` unbatched).
    age_us: Mutex<Vec<f64>>,
    /// Recent batches: (newest sample's stamp, oldest sample's stamp), µs.
    batches: Mutex<VecDeque<(u64, u64)>>,
    can_us: Mutex<Vec<f64>>,
    can_unmatched: AtomicU64,
    can_lines: AtomicU64,
    /// Recent solutions: (body roll rate °/s as the gateway encodes it, IMU stamp µs).
    recent: Mutex<VecDeque<(f32, u64)>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

struct Pubs {
    imu: TypedPublisher<ImuSample>,
    imu_batch: TypedPublisher<ImuBatch>,
    /// IMU samples per message (1: `imu`, else `imu_batch`).
    batch: usize,
    gnss: TypedPublisher<GnssFix>,
    baro: TypedPublisher<BaroSample>,
    mag: TypedPublisher<MagSample>,
}

struct Proc {
    name: String,
    /// Node name answering `cmd/<node>/allocs` (null stages only).
    alloc_node: Option<String>,
    child: Child,
}

struct Pipeline {
    spec: Spec,
    bus: Bus,
    pubs: Arc<Pubs>,
    rec: Arc<Recorder>,
    procs: Vec<Proc>,
    _subs: Vec<Box<dyn Send>>,
    _pty: Option<(OwnedFd, OwnedFd)>,
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        for p in &self.procs {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(p.child.id() as i32),
                nix::sys::signal::Signal::SIGTERM,
            );
        }
        let t = Instant::now();
        for p in &mut self.procs {
            while t.elapsed() < Duration::from_secs(2) {
                if let Ok(Some(_)) = p.child.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
    }
}

/// One window's figures for one pipeline.
#[derive(Debug, Clone, serde::Serialize)]
struct Window {
    pipeline: String,
    index: usize,
    wall_s: f64,
    /// IMU samples published.
    published: u64,
    /// IMU messages published (samples, or batches).
    published_msgs: u64,
    received: usize,
    nav_us: [f64; 4],
    /// Age of the oldest IMU sample in a solution at its receipt (p50/p90/p99/max), µs.
    age_us: [f64; 4],
    can_frames: usize,
    can_unmatched: u64,
    can_us: [f64; 4],
    busy_pct: f64,
    steal_pct: f64,
    /// Per process: (name, CPU % of one core, context switches per IMU sample,
    /// allocations per IMU sample or NaN when the process does not count them).
    procs: Vec<(String, f64, f64, f64)>,
}

fn stats4(v: &mut [f64]) -> [f64; 4] {
    v.sort_by(f64::total_cmp);
    [
        quantile(v, 0.5),
        quantile(v, 0.9),
        quantile(v, 0.99),
        v.last().copied().unwrap_or(f64::NAN),
    ]
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn unix_us(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// Step of the bench's roll-rate sawtooth between IMU samples, rad/s (0.00115 °/s).
const ROLL_STEP_RAD_S: f64 = 2e-5;
/// A CAN frame carries a solution whose roll rate is within this of its value, °/s
/// (a third of the sawtooth's step; f32 resolves 2.4e-7 °/s at 3 °/s).
const ROLL_MATCH_DEG_S: f32 = 3.8e-4;

/// Read the gateway's candump lines and match each 304 frame to the solution it carries.
fn can_reader(out: ChildStdout, rec: Arc<Recorder>, unix_t0_us: u64) {
    let r = std::io::BufReader::new(out);
    for line in r.lines() {
        let Ok(line) = line else { break };
        let Ok(e) = common::candump::parse_line(&line) else {
            continue;
        };
        if e.frame.extended || e.frame.id != u32::from(ids::BODY_ROLL_RATE) {
            continue;
        }
        let Some(v) = Message::decode(&e.frame)
            .ok()
            .and_then(|m| m.value.as_f64())
        else {
            continue;
        };
        rec.can_lines.fetch_add(1, Ordering::Relaxed);
        let v = v as f32;
        let ts = e.ts.as_micros();
        // The frame may be read before the bench's own subscriber has the solution: retry
        // briefly (the frame's time stamp, not this thread's, is what is measured).
        let mut found = None;
        for _ in 0..5 {
            // Only solutions of the last 2 s: the sawtooth repeats every 10 s.
            let oldest = ts.saturating_sub(unix_t0_us + 2_000_000);
            found = lock(&rec.recent)
                .iter()
                .rev()
                .take_while(|(_, t)| *t >= oldest)
                .find(|(r, _)| (r - v).abs() <= ROLL_MATCH_DEG_S)
                .map(|(_, t)| *t);
            if found.is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        if !rec.measuring.load(Ordering::Relaxed) {
            continue;
        }
        match found {
            Some(t_us) => {
                let d = ts as f64 - (unix_t0_us + t_us) as f64;
                lock(&rec.can_us).push(d);
            }
            None => {
                rec.can_unmatched.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// Start one pipeline's processes and the bench's session for it.
#[allow(clippy::too_many_arguments)]
fn start_pipeline(
    rt: &tokio::runtime::Runtime,
    spec: Spec,
    a: &Args,
    dir: &std::path::Path,
    t0: Instant,
    unix_t0_us: u64,
    exe: &Exes,
) -> anyhow::Result<Pipeline> {
    let vehicle = format!("bench-{}", spec.label);
    let hub = if spec.unix {
        format!(
            "unixsock-stream/{}",
            dir.join(format!("{}-hub.sock", spec.label)).display()
        )
    } else {
        format!("tcp/127.0.0.1:{}", free_port()?)
    };
    let bus = rt.block_on(Bus::open(&BusArgs {
        vehicle: vehicle.clone(),
        listen: vec![hub.clone()],
        zenoh_config: a.zenoh_config.clone(),
        shm: spec.shm,
        ..Default::default()
    }))?;
    let k = bus.keys().clone();
    let pubs = Arc::new(Pubs {
        imu: rt.block_on(bus.publisher(&k.raw(RawTopic::Imu), Qos::SENSOR))?,
        imu_batch: rt.block_on(bus.publisher(&k.raw(RawTopic::ImuBatch), Qos::SENSOR))?,
        batch: spec.batch,
        gnss: rt.block_on(bus.publisher(&k.raw(RawTopic::Gnss), Qos::SENSOR))?,
        baro: rt.block_on(bus.publisher(&k.raw(RawTopic::Baro), Qos::SENSOR))?,
        mag: rt.block_on(bus.publisher(&k.raw(RawTopic::Mag), Qos::SENSOR))?,
    });
    let rec = Arc::new(Recorder::default());
    let r2 = rec.clone();
    let (sub, _) = rt.block_on(
        bus.subscribe::<SelectedNav, _>(&k.nav_selected(), move |r| {
            r2.received.fetch_add(1, Ordering::Relaxed);
            let t_us = r.msg.nav.t_us;
            {
                let mut q = lock(&r2.recent);
                if q.len() >= 8192 {
                    q.pop_front();
                }
                q.push_back((r.msg.nav.rate_body_rad_s[0].to_degrees() as f32, t_us));
            }
            if r2.measuring.load(Ordering::Relaxed) {
                let age = |t: u64| {
                    let sent = t0 + Duration::from_micros(t);
                    r.at.saturating_duration_since(sent).as_secs_f64() * 1e6
                };
                let oldest = lock(&r2.batches)
                    .iter()
                    .rev()
                    .find(|(last, _)| *last == t_us)
                    .map_or(t_us, |(_, first)| *first);
                lock(&r2.nav_us).push(age(t_us));
                lock(&r2.age_us).push(age(oldest));
            }
        }),
    )?;

    let pty = nix::pty::openpty(None, None).context("openpty")?;
    let tty = nix::unistd::ttyname(&pty.slave).context("ttyname")?;
    {
        let m = pty.master.try_clone()?;
        std::thread::spawn(move || {
            let mut f = std::fs::File::from(m);
            let mut buf = [0u8; 4096];
            while let Ok(n) = f.read(&mut buf) {
                if n == 0 {
                    break;
                }
            }
        });
    }

    let bus_args = |node: &str| -> Vec<String> {
        let mut v = vec![
            "--vehicle".to_string(),
            vehicle.clone(),
            "--connect".into(),
            hub.clone(),
        ];
        if spec.unix {
            v.push("--listen".into());
            v.push(format!(
                "unixsock-stream/{}",
                dir.join(format!("{}-{node}.sock", spec.label)).display()
            ));
        }
        if let Some(z) = &a.zenoh_config {
            v.push("--zenoh-config".into());
            v.push(z.display().to_string());
        }
        if spec.shm {
            v.push("--shm".into());
        }
        v
    };
    let mut procs = Vec::new();
    let mut gateway_out = None;
    let mut spawn = |name: &str,
                     node: &str,
                     exe: &std::path::Path,
                     args: Vec<String>,
                     pipe_out: bool|
     -> anyhow::Result<()> {
        let mut c = Command::new(exe);
        c.args(args)
            .args(bus_args(node))
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(if pipe_out {
                Stdio::piped()
            } else {
                Stdio::null()
            })
            .stderr(Stdio::inherit());
        if spec.zenoh_default_runtime {
            c.env("ZENOH_RUNTIME", "()");
        } else {
            c.env_remove("ZENOH_RUNTIME");
        }
        let mut child = c
            .spawn()
            .with_context(|| format!("cannot start {}", exe.display()))?;
        if pipe_out {
            gateway_out = child.stdout.take();
        }
        procs.push(Proc {
            name: name.to_string(),
            alloc_node: spec.null.then(|| node.to_string()),
            child,
        });
        Ok(())
    };
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let tty_s = tty.display().to_string();
    for v in &a.variants {
        if spec.null {
            spawn(
                &format!("worker-{v}"),
                v,
                &exe.null,
                s(&["worker", "--id", v, "--variant", v]),
                false,
            )?;
        } else {
            spawn(
                &format!("worker-{v}"),
                v,
                &exe.worker,
                s(&["run", "--variant", v, "--id", v]),
                false,
            )?;
        }
    }
    let prefer = a
        .variants
        .iter()
        .find(|v| v.as_str() == "eskf")
        .or(a.variants.first())
        .cloned()
        .unwrap_or_default();
    if spec.null {
        spawn(
            "selector",
            "selector",
            &exe.null,
            s(&["select", "--prefer", &prefer]),
            false,
        )?;
        spawn(
            "can-gateway",
            "can-gateway",
            &exe.null,
            s(&["gateway"]),
            true,
        )?;
        spawn(
            "rs232-console",
            "rs232-console",
            &exe.null,
            s(&["console", "--port", &tty_s]),
            false,
        )?;
    } else {
        spawn("selector", "selector", &exe.worker, s(&["select"]), false)?;
        spawn(
            "can-gateway",
            "can-gateway",
            &exe.gateway,
            s(&["--candump", "-"]),
            true,
        )?;
        spawn(
            "rs232-console",
            "rs232-console",
            &exe.console,
            s(&["--port", &tty_s, "--nmea", "10"]),
            false,
        )?;
    }
    if let Some(out) = gateway_out {
        let r = rec.clone();
        std::thread::spawn(move || can_reader(out, r, unix_t0_us));
    }
    Ok(Pipeline {
        spec,
        bus,
        pubs,
        rec,
        procs,
        _subs: vec![Box::new(sub)],
        _pty: Some((pty.master, pty.slave)),
    })
}

struct Exes {
    worker: PathBuf,
    gateway: PathBuf,
    console: PathBuf,
    null: PathBuf,
}

fn find(cmd: &str) -> anyhow::Result<PathBuf> {
    uavnav_deploy::launch::locate(cmd).with_context(|| {
        format!("{cmd} not found next to this program or on PATH (cargo build --release -p ekf-worker -p can-gateway -p rs232-console -p uavnav-deploy --bins)")
    })
}

/// What the feeder counts per pipeline: IMU samples and IMU messages published.
#[derive(Default)]
struct Fed {
    samples: AtomicU64,
    msgs: AtomicU64,
}

/// Publish the batch kept for pipeline `p` (if any) and note its span for the recorder.
fn flush_batch(p: &Pubs, rec: &Recorder, fed: &Fed, pending: &mut ImuBatch) {
    let (Some(first), Some(last)) = (pending.samples.first(), pending.samples.last()) else {
        return;
    };
    {
        let mut q = lock(&rec.batches);
        if q.len() >= 4096 {
            q.pop_front();
        }
        q.push_back((last.t_us, first.t_us));
    }
    if p.imu_batch.put(pending).is_ok() {
        fed.samples
            .fetch_add(pending.samples.len() as u64, Ordering::Relaxed);
        fed.msgs.fetch_add(1, Ordering::Relaxed);
    }
    pending.samples.clear();
}

/// The feeder: IMU at `rate` to the pipeline `active` points at (none: `usize::MAX`).
fn feeder(
    pubs: Vec<(Arc<Pubs>, Arc<Recorder>)>,
    active: Arc<AtomicUsize>,
    fed: Arc<Vec<Fed>>,
    stop: Arc<AtomicBool>,
    rate: f64,
    t0: Instant,
) {
    let period = Duration::from_secs_f64(1.0 / rate);
    let mut next = Instant::now();
    let mut n: u64 = 0;
    let every = |n: u64, hz: f64| n % ((rate / hz).round().max(1.0) as u64) == 0;
    // The batch being filled and the pipeline it is for.
    let mut pending = ImuBatch::default();
    let mut pending_for = usize::MAX;
    let mut last_imu_us = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > Duration::from_millis(100) {
            next = now; // held up (suspended): no burst
        }
        next += period;
        n += 1;
        let i = active.load(Ordering::Relaxed);
        if pending_for != i {
            if let Some((p, r)) = pubs.get(pending_for) {
                flush_batch(p, r, &fed[pending_for], &mut pending);
            }
            pending.samples.clear();
            pending_for = i;
        }
        let Some((p, rec)) = pubs.get(i) else {
            continue;
        };
        let t_us = t0.elapsed().as_micros() as u64;
        // A batch goes out before a GNSS fix, as sensor-publisher's does.
        if every(n, 5.0) {
            flush_batch(p, rec, &fed[i], &mut pending);
        }
        if every(n, 5.0) {
            let _ = p.gnss.put(&GnssFix {
                t_us,
                fix: FixType::Fix3D,
                num_sv: 12,
                lat_deg: 50.1,
                lon_deg: 14.3,
                height_ellipsoid_m: 350.0,
                height_msl_m: Some(305.0),
                vel_n_mps: Some(0.0),
                vel_e_mps: Some(0.0),
                vel_d_mps: Some(0.0),
                ground_speed_mps: Some(0.0),
                course_deg: Some(0.0),
                hacc_m: Some(1.5),
                vacc_m: Some(3.0),
                sacc_mps: Some(0.2),
                ..Default::default()
            });
        }
        if every(n, 25.0) {
            let _ = p.baro.put(&BaroSample {
                t_us,
                pressure_pa: 97_000.0,
                temp_c: Some(15.0),
            });
        }
        if every(n, 50.0) {
            let _ = p.mag.put(&MagSample {
                t_us,
                field_ut: [20.0, 0.5, 44.0],
            });
        }
        // Strictly increasing, also when the feeder catches up after a stall (a batched
        // sample is only stored, so several can fall in one microsecond).
        let t_us = (t0.elapsed().as_micros() as u64).max(last_imu_us + 1);
        last_imu_us = t_us;
        // Roll rate: a zero-mean sawtooth of ±0.05 rad/s over 5000 samples, so that
        // successive solutions (and the CAN frames carrying them) differ.
        let roll = ROLL_STEP_RAD_S * ((n % 5000) as f64 - 2499.5);
        let sample = ImuSample {
            t_us,
            data: ImuData::Rate {
                gyro_rad_s: [roll, 0.0, 0.0],
                accel_mps2: [0.0, 0.0, -9.806],
            },
            temp_c: Some(25.0),
            clip: Default::default(),
        };
        if p.batch <= 1 {
            if p.imu.put(&sample).is_ok() {
                fed[i].samples.fetch_add(1, Ordering::Relaxed);
                fed[i].msgs.fetch_add(1, Ordering::Relaxed);
            }
        } else {
            // Cannot fail: the batch goes out as soon as it holds `batch` ≤ capacity.
            let _ = pending.samples.push(sample);
            if pending.samples.len() >= p.batch {
                flush_batch(p, rec, &fed[i], &mut pending);
            }
        }
    }
}

fn query_allocs(rt: &tokio::runtime::Runtime, bus: &Bus, node: &str) -> Option<AllocCounts> {
    let key = bus.keys().cmd(node, "allocs");
    match rt.block_on(bus.query_json(&key, None, Duration::from_secs(2))) {
        Ok(r) => r
            .into_iter()
            .find_map(|(_, v)| v.ok())
            .and_then(|v| serde_json::from_value(v).ok()),
        Err(e) => {
            eprintln!("{key}: {e}");
            None
        }
    }
}

/// libc allocation uprobes for `perf stat`; the ones this bench added are removed on drop.
struct Probes {
    added: Vec<String>,
    events: Vec<String>,
}

const ALLOC_FNS: [&str; 4] = ["malloc", "calloc", "realloc", "posix_memalign"];

impl Probes {
    fn add() -> anyhow::Result<Self> {
        let maps = std::fs::read_to_string("/proc/self/maps")?;
        let libc = maps
            .lines()
            .filter_map(|l| l.split_whitespace().nth(5))
            .find(|p| p.contains("/libc.so") || p.contains("/libc-"))
            .context("libc not found in /proc/self/maps")?
            .to_string();
        let listed = Command::new("perf")
            .args(["probe", "-l"])
            .output()
            .context("perf not found")?;
        let listed = String::from_utf8_lossy(&listed.stdout).into_owned();
        let mut p = Probes {
            added: Vec::new(),
            events: Vec::new(),
        };
        for f in ALLOC_FNS {
            let ev = format!("probe_libc:{f}");
            if !listed.contains(&format!("{ev} ")) {
                let o = Command::new("perf")
                    .args(["probe", "-q", "-x", &libc, "--add", f])
                    .output()?;
                if !o.status.success() {
                    bail!(
                        "perf probe {f}: {}",
                        String::from_utf8_lossy(&o.stderr).trim()
                    );
                }
                p.added.push(ev.clone());
            }
            p.events.push(ev);
        }
        Ok(p)
    }

    /// Allocation calls of each process over `secs` (all processes counted at once).
    fn count(&self, procs: &[Proc], secs: f64) -> Vec<(String, Option<u64>)> {
        let ev = self.events.join(",");
        let kids: Vec<_> = procs
            .iter()
            .map(|p| {
                Command::new("perf")
                    .args([
                        "stat",
                        "-x",
                        ",",
                        "-e",
                        &ev,
                        "-p",
                        &p.child.id().to_string(),
                    ])
                    .args(["--", "sleep", &format!("{secs}")])
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn()
            })
            .collect();
        procs
            .iter()
            .zip(kids)
            .map(|(p, k)| {
                let n = k.ok().and_then(|k| k.wait_with_output().ok()).map(|o| {
                    String::from_utf8_lossy(&o.stderr)
                        .lines()
                        .filter_map(|l| l.split(',').next()?.trim().parse::<u64>().ok())
                        .sum::<u64>()
                });
                (p.name.clone(), n)
            })
            .collect()
    }
}

impl Drop for Probes {
    fn drop(&mut self) {
        for e in &self.added {
            let _ = Command::new("perf")
                .args(["probe", "-q", "-d", e])
                .stderr(Stdio::null())
                .status();
        }
    }
}

struct Snapshot {
    at: Instant,
    procs: Vec<Option<ProcCounters>>,
    allocs: Vec<Option<AllocCounts>>,
    me: Option<ProcCounters>,
    me_allocs: AllocCounts,
    machine: Option<(u64, u64, u64)>,
    published: u64,
    published_msgs: u64,
}

fn snapshot(rt: &tokio::runtime::Runtime, p: &Pipeline, fed: &Fed) -> Snapshot {
    let published = fed.samples.load(Ordering::Relaxed);
    let published_msgs = fed.msgs.load(Ordering::Relaxed);
    let allocs = p
        .procs
        .iter()
        .map(|q| {
            q.alloc_node
                .as_ref()
                .and_then(|n| query_allocs(rt, &p.bus, n))
        })
        .collect();
    Snapshot {
        at: Instant::now(),
        procs: p
            .procs
            .iter()
            .map(|q| proc_counters(q.child.id()))
            .collect(),
        allocs,
        me: proc_counters(std::process::id()),
        me_allocs: allocations(),
        machine: machine_ticks(),
        published,
        published_msgs,
    }
}

fn window(p: &Pipeline, index: usize, s0: &Snapshot, s1: &Snapshot) -> Window {
    let wall = s1.at.duration_since(s0.at).as_secs_f64();
    let n = s1.published.saturating_sub(s0.published);
    let per = |x: u64| x as f64 / n.max(1) as f64;
    let mut procs = Vec::new();
    let names = p
        .procs
        .iter()
        .map(|q| q.name.clone())
        .chain(std::iter::once("bench".to_string()));
    let pairs = s0
        .procs
        .iter()
        .zip(&s1.procs)
        .chain(std::iter::once((&s0.me, &s1.me)));
    let allocs = s0
        .allocs
        .iter()
        .zip(&s1.allocs)
        .map(|(a, b)| match (a, b) {
            (Some(a), Some(b)) => per(b.allocs.saturating_sub(a.allocs)),
            _ => f64::NAN,
        })
        .chain(std::iter::once(per(s1
            .me_allocs
            .allocs
            .saturating_sub(s0.me_allocs.allocs))));
    for ((name, (a, b)), al) in names.zip(pairs).zip(allocs) {
        let (cpu, cs) = match (a, b) {
            (Some(a), Some(b)) => (
                b.cpu_ns.saturating_sub(a.cpu_ns) as f64 / 1e9 / wall * 100.0,
                per((b.voluntary + b.involuntary).saturating_sub(a.voluntary + a.involuntary)),
            ),
            _ => (f64::NAN, f64::NAN),
        };
        procs.push((name, cpu, cs, al));
    }
    let (busy, steal) = match (s0.machine, s1.machine) {
        (Some(a), Some(b)) if b.2 > a.2 => {
            let t = (b.2 - a.2) as f64;
            (
                (b.0 - a.0) as f64 / t * 100.0,
                (b.1 - a.1) as f64 / t * 100.0,
            )
        }
        _ => (f64::NAN, f64::NAN),
    };
    let mut nav = std::mem::take(&mut *lock(&p.rec.nav_us));
    let mut age = std::mem::take(&mut *lock(&p.rec.age_us));
    let mut can = std::mem::take(&mut *lock(&p.rec.can_us));
    Window {
        pipeline: p.spec.label.clone(),
        index,
        wall_s: wall,
        published: n,
        published_msgs: s1.published_msgs.saturating_sub(s0.published_msgs),
        received: nav.len(),
        nav_us: stats4(&mut nav),
        age_us: stats4(&mut age),
        can_frames: can.len(),
        can_unmatched: p.rec.can_unmatched.swap(0, Ordering::Relaxed),
        can_us: stats4(&mut can),
        busy_pct: busy,
        steal_pct: steal,
        procs,
    }
}

fn main() -> anyhow::Result<()> {
    // The bench and the processes it starts (unless a pipeline says `-zrt`) use the same
    // Zenoh runtime layout.
    let layout = common::bus::init_process();
    let a = Args::parse();
    anyhow::ensure!(
        a.rate > 0.0 && a.rate <= 5000.0,
        "--rate must be in (0, 5000]"
    );
    anyhow::ensure!(a.windows >= 1, "--windows must be at least 1");
    anyhow::ensure!(
        a.duration > 0.0 && a.settle >= 0.0,
        "--duration must be positive"
    );
    let mut specs = vec![Spec::parse("real")?];
    for c in &a.compare {
        let s = Spec::parse(c)?;
        if !specs.contains(&s) {
            specs.push(s);
        }
    }
    let exe = Exes {
        worker: find("ekf-worker")?,
        gateway: find("can-gateway")?,
        console: find("rs232-console")?,
        null: find("uavnav-null-stage")?,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let dir = std::env::temp_dir().join(format!("uavnav-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    struct RmDir(PathBuf);
    impl Drop for RmDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
    let _rm = RmDir(dir.clone());
    let t0 = Instant::now();
    let unix_t0_us = unix_us(SystemTime::now());
    let mut pipes = Vec::new();
    for s in specs {
        pipes.push(start_pipeline(&rt, s, &a, &dir, t0, unix_t0_us, &exe)?);
    }
    let active = Arc::new(AtomicUsize::new(usize::MAX));
    let fed: Arc<Vec<Fed>> = Arc::new(pipes.iter().map(|_| Fed::default()).collect());
    let stop = Arc::new(AtomicBool::new(false));
    let feed = {
        let (pubs, ac, pc, st) = (
            pipes
                .iter()
                .map(|p| (p.pubs.clone(), p.rec.clone()))
                .collect(),
            active.clone(),
            fed.clone(),
            stop.clone(),
        );
        let rate = a.rate;
        std::thread::spawn(move || feeder(pubs, ac, pc, st, rate, t0))
    };
    struct StopFeed(Arc<AtomicBool>, Option<std::thread::JoinHandle<()>>);
    impl Drop for StopFeed {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Relaxed);
            if let Some(t) = self.1.take() {
                let _ = t.join();
            }
        }
    }
    let _feed = StopFeed(stop.clone(), Some(feed));

    // Bring every pipeline up: fed alone until the bench has 100 nav/selected samples and
    // the gateway writes frames.
    for (i, p) in pipes.iter().enumerate() {
        active.store(i, Ordering::Relaxed);
        let w0 = Instant::now();
        while p.rec.received.load(Ordering::Relaxed) < 100
            || p.rec.can_lines.load(Ordering::Relaxed) == 0
        {
            if w0.elapsed() > Duration::from_secs(120) {
                bail!(
                    "pipeline {}: {} nav/selected and {} CAN frames within 120 s",
                    p.spec.label,
                    p.rec.received.load(Ordering::Relaxed),
                    p.rec.can_lines.load(Ordering::Relaxed)
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        eprintln!(
            "pipeline {} up after {:.1} s",
            p.spec.label,
            w0.elapsed().as_secs_f64()
        );
    }

    let win = a.duration / a.windows as f64;
    let mut windows: Vec<Window> = Vec::new();
    for w in 0..a.windows {
        for (i, p) in pipes.iter().enumerate() {
            active.store(i, Ordering::Relaxed);
            std::thread::sleep(Duration::from_secs_f64(a.settle));
            let s0 = snapshot(&rt, p, &fed[i]);
            lock(&p.rec.nav_us).clear();
            lock(&p.rec.age_us).clear();
            lock(&p.rec.can_us).clear();
            p.rec.can_unmatched.store(0, Ordering::Relaxed);
            p.rec.measuring.store(true, Ordering::Relaxed);
            std::thread::sleep(Duration::from_secs_f64(win));
            p.rec.measuring.store(false, Ordering::Relaxed);
            let s1 = snapshot(&rt, p, &fed[i]);
            let r = window(p, w, &s0, &s1);
            eprintln!(
                "window {}/{} {:<14} nav p50 {:>6.0} p99 {:>6.0} µs  CAN p50 {:>6.0} µs  received {:.2} %  busy {:.0} %  steal {:.1} %",
                w + 1,
                a.windows,
                r.pipeline,
                r.nav_us[0],
                r.nav_us[2],
                r.can_us[0],
                100.0 * r.received as f64 / r.published_msgs.max(1) as f64,
                r.busy_pct,
                r.steal_pct
            );
            windows.push(r);
        }
    }
    let mut perf_allocs = Vec::new();
    if a.alloc_window > 0.0 {
        match Probes::add() {
            Ok(probes) => {
                for (i, p) in pipes.iter().enumerate() {
                    active.store(i, Ordering::Relaxed);
                    std::thread::sleep(Duration::from_secs_f64(a.settle));
                    let n0 = fed[i].samples.load(Ordering::Relaxed);
                    let counts = probes.count(&p.procs, a.alloc_window);
                    let n = fed[i].samples.load(Ordering::Relaxed) - n0;
                    for (name, c) in counts {
                        perf_allocs.push((
                            p.spec.label.clone(),
                            name,
                            c.map_or(f64::NAN, |c| c as f64 / n.max(1) as f64),
                        ));
                    }
                }
            }
            Err(e) => eprintln!("--alloc-window: {e:#}"),
        }
    }
    active.store(usize::MAX, Ordering::Relaxed);
    let mut summary = report(&a, layout.as_deref(), &pipes, &windows);
    if !perf_allocs.is_empty() {
        println!(
            "heap allocations per IMU sample counted by perf (libc malloc/calloc/realloc/posix_memalign uprobes, {:.0} s per pipeline):",
            a.alloc_window
        );
        let labels: Vec<&str> = pipes.iter().map(|p| p.spec.label.as_str()).collect();
        print!("{:<16}", "process");
        for l in &labels {
            print!(" {l:>12}");
        }
        println!();
        let mut t = serde_json::Map::new();
        for p in &pipes[0].procs {
            print!("{:<16}", p.name);
            let mut row = serde_json::Map::new();
            for l in &labels {
                let v = perf_allocs
                    .iter()
                    .find(|(pl, n, _)| pl == l && *n == p.name)
                    .map_or(f64::NAN, |x| x.2);
                print!(" {v:>12.3}");
                row.insert(l.to_string(), serde_json::json!(v));
            }
            println!();
            t.insert(p.name.clone(), serde_json::Value::Object(row));
        }
        summary["perf_allocs_per_msg"] = serde_json::Value::Object(t);
    }
    if let Some(f) = &a.json {
        let j = serde_json::json!({
            "zenoh_runtime": layout, "rate_hz": a.rate, "window_s": win,
            "windows": windows, "summary": summary,
        });
        std::fs::write(f, serde_json::to_vec_pretty(&j)?)?;
    }
    drop(pipes);
    Ok(())
}

/// Print the medians of the windows per pipeline and the ratios to `null`; returns them
/// as JSON.
fn report(
    a: &Args,
    layout: Option<&str>,
    pipes: &[Pipeline],
    windows: &[Window],
) -> serde_json::Value {
    let labels: Vec<&str> = pipes.iter().map(|p| p.spec.label.as_str()).collect();
    let med = |l: &str, f: &dyn Fn(&Window) -> f64| {
        median(
            &windows
                .iter()
                .filter(|w| w.pipeline == l)
                .map(f)
                .collect::<Vec<_>>(),
        )
    };
    println!(
        "IMU {} Hz · {} windows of {:.1} s per pipeline (round robin, {:.1} s settling) · bench's Zenoh runtime: {}",
        a.rate,
        a.windows,
        a.duration / a.windows as f64,
        a.settle,
        layout.unwrap_or("Zenoh default")
    );
    println!("medians of the windows:");
    println!(
        "{:<14} {:>8} {:>7} {:>7} {:>7} {:>7} │ {:>7} {:>7} │ {:>7} {:>7} {:>7} │ {:>6} {:>6}",
        "pipeline",
        "recv %",
        "p50",
        "p90",
        "p99",
        "max",
        "age p50",
        "age p99",
        "CAN p50",
        "CAN p99",
        "CAN max",
        "busy%",
        "steal%"
    );
    let mut js = serde_json::Map::new();
    for l in &labels {
        let q = |k: usize| med(l, &|w| w.nav_us[k]);
        let c = |k: usize| med(l, &|w| w.can_us[k]);
        let g = |k: usize| med(l, &|w| w.age_us[k]);
        let recv = med(l, &|w| {
            100.0 * w.received as f64 / w.published_msgs.max(1) as f64
        });
        println!(
            "{:<14} {:>8.2} {:>7.0} {:>7.0} {:>7.0} {:>7.0} │ {:>7.0} {:>7.0} │ {:>7.0} {:>7.0} {:>7.0} │ {:>6.1} {:>6.1}",
            l,
            recv,
            q(0),
            q(1),
            q(2),
            q(3),
            g(0),
            g(2),
            c(0),
            c(2),
            c(3),
            med(l, &|w| w.busy_pct),
            med(l, &|w| w.steal_pct)
        );
        js.insert(
            l.to_string(),
            serde_json::json!({
                "received_pct": recv,
                "nav_us": {"p50": q(0), "p90": q(1), "p99": q(2), "max": q(3)},
                "oldest_sample_age_us": {"p50": g(0), "p90": g(1), "p99": g(2), "max": g(3)},
                "can_us": {"p50": c(0), "p90": c(1), "p99": c(2), "max": c(3)},
                "busy_pct": med(l, &|w| w.busy_pct),
                "steal_pct": med(l, &|w| w.steal_pct),
            }),
        );
    }
    println!("(latency µs: raw IMU publish → nav/selected at the bench; age: of the solution's oldest IMU sample then (a batch's wait to fill added; = p50/p99 unbatched); → candump line of the CAN frame carrying that solution)");
    let names: Vec<String> = windows
        .first()
        .map(|w| w.procs.iter().map(|p| p.0.clone()).collect())
        .unwrap_or_default();
    let col = |l: &str, name: &str, k: usize| {
        med(l, &|w| {
            w.procs
                .iter()
                .find(|p| p.0 == name)
                .map_or(f64::NAN, |p| match k {
                    0 => p.1,
                    1 => p.2,
                    _ => p.3,
                })
        })
    };
    for (k, title) in [
        (0, "CPU, % of one core"),
        (1, "context switches per IMU sample"),
        (
            2,
            "heap allocations per IMU sample (counted by the bench and the null stages)",
        ),
    ] {
        println!("{title}:");
        print!("{:<16}", "process");
        for l in &labels {
            print!(" {l:>12}");
        }
        println!();
        let mut t = serde_json::Map::new();
        for n in &names {
            print!("{n:<16}");
            let mut row = serde_json::Map::new();
            for l in &labels {
                let v = col(l, n, k);
                if v.is_nan() {
                    print!(" {:>12}", "–");
                } else if k == 0 {
                    print!(" {v:>12.2}");
                } else {
                    print!(" {v:>12.3}");
                }
                row.insert(l.to_string(), serde_json::json!(v));
            }
            println!();
            t.insert(n.clone(), serde_json::Value::Object(row));
        }
        js.insert(
            ["cpu_pct", "ctx_switches_per_msg", "allocs_per_msg"][k].into(),
            serde_json::Value::Object(t),
        );
    }
    // Ratios to the TCP null pipeline (medians of the windows).
    if labels.contains(&"null") {
        println!("ratios to `null` (medians of the windows; targets: latency p50, p99 ≤ 1.2; CPU per process ≤ 1.3):");
        let mut rj = serde_json::Map::new();
        for l in labels.iter().filter(|l| **l != "null") {
            let r = |f: &dyn Fn(&Window) -> f64| med(l, f) / med("null", f);
            let (p50, p99) = (r(&|w| w.nav_us[0]), r(&|w| w.nav_us[2]));
            let (a50, a99) = (r(&|w| w.age_us[0]), r(&|w| w.age_us[2]));
            let (c50, c99) = (r(&|w| w.can_us[0]), r(&|w| w.can_us[2]));
            print!(
                "{l:<14} latency p50 {p50:.2} p99 {p99:.2} · age p50 {a50:.2} p99 {a99:.2} · CAN p50 {c50:.2} p99 {c99:.2} · CPU"
            );
            let mut cpu = serde_json::Map::new();
            for n in &names {
                let x = col(l, n, 0) / col("null", n, 0);
                print!(" {n} {x:.2}");
                cpu.insert(n.clone(), serde_json::json!(x));
            }
            println!();
            rj.insert(
                l.to_string(),
                serde_json::json!({"nav_p50": p50, "nav_p99": p99, "age_p50": a50, "age_p99": a99, "can_p50": c50, "can_p99": c99, "cpu": cpu}),
            );
        }
        js.insert("ratios_to_null".into(), serde_json::Value::Object(rj));
    }
    serde_json::Value::Object(js)
}

#[cfg(test)]
mod tests {
    use super::Spec;

    #[test]
    fn pipeline_specs() {
        let s = Spec::parse("null-unix-zrt").unwrap();
        assert!(s.null && s.unix && s.zenoh_default_runtime);
        let s = Spec::parse("null-shm").unwrap();
        assert!(s.null && s.shm && !s.unix);
        assert!(!Spec::parse("real").unwrap().null);
        assert!(Spec::parse("fast").is_err());
        let s = Spec::parse("real-unix-batch10").unwrap();
        assert!(!s.null && s.unix && s.batch == 10);
        assert_eq!(Spec::parse("null").unwrap().batch, 1);
        for bad in ["null-batch1", "null-batch33", "null-batch", "null-batchx"] {
            assert!(Spec::parse(bad).is_err(), "{bad}");
        }
    }
}
