//! Gateway benchmarks.
//!
//! 1. Criterion: the encode-and-schedule path (inputs → `Gateway::poll` → slcan line
//!    bytes) in frames/s on one core, with a schedule that loads a 1 Mbit/s bus to ≈80 %
//!    (every identifier at 7.5 ms).
//! 2. Real time (printed after Criterion): the same schedule driven by `Runner` for 3 s
//!    (`GATEWAY_BENCH_SECONDS`), navigation at 100 Hz from another thread; latency from a
//!    navigation sample's arrival to the first 311 frame carrying it being written (p50,
//!    p99), achieved frames/s against the schedule, late skips (slots missed because the
//!    gateway fell behind) and the thread stalls (pauses between writes longer than the
//!    7.5 ms interval: the thread was not scheduled) that caused them. Only this part:
//!    `cargo bench -p can-gateway --no-default-features --bench gateway -- realtime-only`
//!    (a Criterion filter that matches nothing).

use can_gateway::backend::{Backend, BackendError, BackendStats};
use can_gateway::run::{Input, Runner};
use can_gateway::{Config, Gateway};
use common::canaerospace::{CanFrame, Message, Value};
use common::msg::{name, BaroSample, FixType, GnssFix, NavFlags, NavState, SolutionStatus};
use common::slcan;
use criterion::{criterion_group, Criterion, Throughput};
use std::sync::atomic::AtomicBool;
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

fn heavy_config() -> Config {
    let mut c = Config {
        qnh_hpa: Some(1013.0),
        ..Default::default()
    };
    for (p, _) in Config::default().schedule() {
        c.intervals_ms.insert(p.id().to_string(), 7.5);
    }
    c.intervals_ms.insert("319".into(), 7.5);
    c.intervals_ms.insert("320".into(), 7.5);
    c
}

fn nav(k: u32) -> NavState {
    NavState {
        estimator_id: name("eskf-a").unwrap(),
        status: SolutionStatus::Valid,
        flags: NavFlags(0x1F | NavFlags::MAG_FUSED),
        quat_nb: [1.0, 0.0, 0.0, 0.0],
        pitch_deg: k as f64 * 1e-3,
        roll_deg: 3.0,
        yaw_deg: 100.0,
        vel_ned_mps: [20.0, 1.0, -0.5],
        vel_body_mps: [20.0, 0.1, 0.2],
        lat_deg: 48.1,
        lon_deg: 11.5,
        height_m: 500.0,
        accel_body_mps2: [0.1, 0.0, -9.8],
        mag_earth_ut: Some([21.0, 1.0, 43.0]),
        ..Default::default()
    }
}

fn gnss() -> GnssFix {
    GnssFix {
        fix: FixType::Fix3D,
        lat_deg: 48.1,
        lon_deg: 11.5,
        height_ellipsoid_m: 500.0,
        ground_speed_mps: Some(20.0),
        course_deg: Some(3.0),
        hacc_m: Some(1.0),
        vacc_m: Some(2.0),
        utc: Some(common::msg::UtcTime {
            year: 2026,
            month: 1,
            day: 2,
            hour: 3,
            minute: 4,
            second: 5,
            nanos: 0,
        }),
        ..Default::default()
    }
}

fn baro() -> BaroSample {
    BaroSample {
        t_us: 0,
        pressure_pa: 95_000.0,
        temp_c: None,
    }
}

fn bench(c: &mut Criterion) {
    let cfg = heavy_config();
    let load = Gateway::new(cfg.clone(), 0).unwrap().bus_load();
    eprintln!(
        "schedule: {:.0} frames/s, bus load {:.1} % at 1 Mbit/s",
        load.frames_per_s,
        load.load * 100.0
    );
    // One iteration = 1 s of simulated time: nav at 100 Hz, GNSS 10 Hz, baro 50 Hz,
    // polls every 0.5 ms, every frame encoded as an slcan line.
    let mut probe = Gateway::new(cfg.clone(), 0).unwrap();
    let frames_per_iter = simulate(&mut probe, &mut Vec::new(), &mut Vec::new());
    let mut g = c.benchmark_group("gateway");
    g.throughput(Throughput::Elements(frames_per_iter));
    g.bench_function("encode_and_schedule_1s", |b| {
        let mut out = Vec::with_capacity(256);
        let mut bytes = Vec::with_capacity(64 * 1024);
        b.iter(|| {
            let mut gw = Gateway::new(cfg.clone(), 0).unwrap();
            simulate(&mut gw, &mut out, &mut bytes)
        })
    });
    g.finish();
}

fn simulate(gw: &mut Gateway, out: &mut Vec<CanFrame>, bytes: &mut Vec<u8>) -> u64 {
    let mut n = 0u64;
    let mut line = [0u8; slcan::MAX_LINE];
    let (nv, gn, br) = (nav(1), gnss(), baro());
    for step in 0..2000u64 {
        let t = step * 500;
        if t % 10_000 == 0 {
            gw.on_nav(&nv, t);
        }
        if t % 100_000 == 0 {
            gw.on_gnss(&gn, t);
        }
        if t % 20_000 == 0 {
            gw.on_baro(&br, t);
        }
        gw.poll(t, out);
        bytes.clear();
        for f in out.iter() {
            let k = slcan::encode_frame(f, &mut line);
            bytes.extend_from_slice(&line[..k]);
        }
        n += out.len() as u64;
        out.clear();
    }
    n
}

struct Recorder {
    log: Arc<Mutex<Vec<(Instant, CanFrame)>>>,
    writes: Arc<Mutex<Vec<Instant>>>,
    stats: BackendStats,
}

impl Backend for Recorder {
    fn name(&self) -> String {
        "recorder".into()
    }
    fn send(&mut self, f: &CanFrame, _now_us: u64) -> Result<(), BackendError> {
        let mut line = [0u8; slcan::MAX_LINE];
        std::hint::black_box(slcan::encode_frame(f, &mut line));
        self.writes.lock().unwrap().push(Instant::now());
        if f.id == 311 {
            self.log.lock().unwrap().push((Instant::now(), *f));
        }
        self.stats.sent += 1;
        Ok(())
    }
    fn recv(&mut self, _out: &mut Vec<CanFrame>) -> Result<(), BackendError> {
        Ok(())
    }
    fn stats(&self) -> BackendStats {
        self.stats
    }
}

fn realtime() {
    let cfg = heavy_config();
    let epoch = Instant::now();
    let log = Arc::new(Mutex::new(Vec::new()));
    let writes = Arc::new(Mutex::new(Vec::new()));
    let rec = Recorder {
        log: log.clone(),
        writes: writes.clone(),
        stats: BackendStats::default(),
    };
    let gw = Gateway::new(cfg, 0).unwrap();
    let scheduled = gw.bus_load().frames_per_s;
    let mut runner = Runner::new(gw, vec![Box::new(rec)], epoch);
    let (tx, rx) = mpsc::channel();
    let dur = Duration::from_secs(
        std::env::var("GATEWAY_BENCH_SECONDS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(3),
    );
    let arrivals = Arc::new(Mutex::new(Vec::new()));
    let arr = arrivals.clone();
    let feeder = std::thread::spawn(move || {
        let mut next = Instant::now();
        let mut k = 1u32;
        while next < epoch + dur {
            if let Some(d) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
            let at = Instant::now();
            arr.lock().unwrap().push((k, at));
            let _ = tx.send((Input::Nav(nav(k)), at));
            if k % 10 == 0 {
                let _ = tx.send((Input::Gnss(gnss()), at));
            }
            if k % 2 == 0 {
                let _ = tx.send((Input::Baro(baro()), at));
            }
            k += 1;
            next += Duration::from_millis(10);
        }
    });
    runner.run(rx, Arc::new(AtomicBool::new(false)));
    feeder.join().unwrap();
    let elapsed = epoch.elapsed().as_secs_f64();
    let sent = runner.backends[0].stats().sent as f64;
    let late = runner.gw.stats.late_skips;
    let arrivals = arrivals.lock().unwrap();
    let log = log.lock().unwrap();
    let mut lat = Vec::new();
    let mut li = 0;
    for (k, at) in arrivals.iter() {
        let want = (*k as f64 * 1e-3) as f32;
        while li < log.len() && log[li].0 < *at {
            li += 1;
        }
        if let Some((t, _)) = log[li..].iter().find(|(_, f)| {
            matches!(Message::decode(f).map(|m| m.value), Ok(Value::Float(x)) if x == want)
        }) {
            lat.push(t.duration_since(*at).as_secs_f64() * 1e3);
        }
    }
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| lat[((lat.len() as f64 - 1.0) * p).round() as usize];
    // Stalls: the schedule has a frame due every 7.5 ms or less, so a longer pause between
    // two writes means the gateway's thread was not running (the OS gave the core to
    // another process), not that the encoding fell behind.
    let writes = writes.lock().unwrap();
    let gaps: Vec<f64> = writes
        .windows(2)
        .map(|w| w[1].duration_since(w[0]).as_secs_f64() * 1e3)
        .collect();
    let stalls: Vec<f64> = gaps.iter().copied().filter(|g| *g > 7.5).collect();
    let longest = gaps.iter().copied().fold(0.0, f64::max);
    println!(
        "realtime {:.0} s: {:.0} frames/s sent (schedule {:.0}/s, ≈80 % of 1 Mbit/s), late skips {late} \
         ({} thread stalls longer than the 7.5 ms interval, longest {longest:.1} ms), \
         nav→311 latency over {} samples: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        dur.as_secs_f64(),
        sent / elapsed,
        scheduled,
        stalls.len(),
        lat.len(),
        q(0.5),
        q(0.99),
        lat.last().copied().unwrap_or(0.0)
    );
}

criterion_group!(benches, bench);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    if std::env::args().any(|a| a == "--bench") {
        realtime();
    }
}
