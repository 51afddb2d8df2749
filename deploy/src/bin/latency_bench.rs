//! `uavnav-latency-bench`: end-to-end latency from raw IMU publication to `nav/selected`
//! reception, and CPU per process.
//!
//! Starts `ekf-worker run` (one per `--variant`) and `ekf-worker select` as separate
//! processes on loopback, publishes IMU samples at `--rate` Hz (with GNSS, baro and mag at
//! low rates so the estimators run their full update path) whose time stamp is the
//! publication instant on the bench's clock, and measures, for each `nav/selected` sample,
//! reception time − publication time of the IMU sample it was propagated to. CPU is read
//! from `/proc/<pid>/stat` (user + system) over the measurement window.
//!
//! ```text
//! uavnav-latency-bench [--rate 500] [--duration 60] [--variant thesis --variant eskf] [--json FILE]
//! ```

use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Parser;
use common::bus::{Bus, BusArgs, Qos};
use common::keys::RawTopic;
use common::msg::{BaroSample, FixType, GnssFix, ImuData, ImuSample, MagSample, SelectedNav};

#[derive(Parser)]
#[command(
    name = "uavnav-latency-bench",
    about = "raw IMU → nav/selected latency and CPU per process"
)]
struct Args {
    /// IMU rate, Hz.
    #[arg(long, default_value_t = 500.0)]
    rate: f64,
    /// Measurement time, s (after a 3 s warm-up).
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Estimator variants, one worker each.
    #[arg(long = "variant", default_values_t = ["thesis".to_string(), "eskf".to_string()])]
    variants: Vec<String>,
    /// Write the results as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<std::path::PathBuf>,
    /// A Zenoh JSON5 configuration used by the bench and every process it starts (e.g.
    /// to compare transport settings).
    #[arg(long = "zenoh-config", value_name = "FILE")]
    zenoh_config: Option<std::path::PathBuf>,
}

fn cpu_ticks(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which is in parentheses and may contain spaces).
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the full line: 12 and 13 after `) `.
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

/// Machine-wide CPU time from `/proc/stat`: (busy, steal, total) in ticks. Steal is
/// time the hypervisor gave this VM's CPUs to someone else; on a virtual machine it
/// shows when the host, not this pipeline, made the latency.
fn machine_ticks() -> Option<(u64, u64, u64)> {
    let s = std::fs::read_to_string("/proc/stat").ok()?;
    let v: Vec<u64> = s
        .lines()
        .next()?
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal …
    let get = |i: usize| v.get(i).copied().unwrap_or(0);
    let total: u64 = v.iter().take(8).sum();
    let busy = get(0) + get(1) + get(2) + get(5) + get(6);
    Some((busy, get(7), total))
}

/// Clock ticks per second of `/proc/<pid>/stat` (`getconf CLK_TCK`; 100 on Linux).
fn clk_tck() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(100.0)
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

struct Procs(Vec<(String, Child)>);
impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(c.id() as i32),
                nix::sys::signal::Signal::SIGTERM,
            );
        }
        std::thread::sleep(Duration::from_millis(500));
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn main() -> anyhow::Result<()> {
    // The bench and the processes it starts (which inherit it) use the same layout.
    let layout = common::bus::init_process();
    let a = Args::parse();
    anyhow::ensure!(
        a.rate > 0.0 && a.rate <= 5000.0,
        "--rate must be in (0, 5000]"
    );
    let exe = uavnav_deploy::launch::locate("ekf-worker")
        .context("ekf-worker not found next to this program or on PATH")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let hub = format!("tcp/127.0.0.1:{port}");
    let vehicle = "bench";
    let bus = rt.block_on(Bus::open(&BusArgs {
        vehicle: vehicle.into(),
        listen: vec![hub.clone()],
        zenoh_config: a.zenoh_config.clone(),
        ..Default::default()
    }))?;
    let mut common_args: Vec<String> = ["--vehicle", vehicle, "--connect", &hub]
        .iter()
        .map(|s| s.to_string())
        .collect();
    if let Some(z) = &a.zenoh_config {
        common_args.push("--zenoh-config".into());
        common_args.push(z.display().to_string());
    }
    let mut procs = Procs(Vec::new());
    let spawn = |name: &str, args: &[&str]| -> anyhow::Result<(String, Child)> {
        let c = Command::new(&exe)
            .args(args)
            .args(&common_args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start {}", exe.display()))?;
        Ok((name.to_string(), c))
    };
    for v in &a.variants {
        procs.0.push(spawn(
            &format!("worker-{v}"),
            &["run", "--variant", v, "--id", v],
        )?);
    }
    procs.0.push(spawn("selector", &["select"])?);

    // Latency recorder.
    let t0 = Instant::now();
    let measuring = Arc::new(AtomicBool::new(false));
    let lat = Arc::new(Mutex::new(Vec::<f64>::with_capacity(
        (a.rate * a.duration) as usize + 16,
    )));
    let received = Arc::new(AtomicU64::new(0));
    let (l2, m2, r2) = (lat.clone(), measuring.clone(), received.clone());
    let (_sub, _) = rt.block_on(bus.subscribe::<SelectedNav, _>(
        &bus.keys().nav_selected(),
        move |r| {
            r2.fetch_add(1, Ordering::Relaxed);
            if m2.load(Ordering::Relaxed) {
                let sent = t0 + Duration::from_micros(r.msg.nav.t_us);
                let d = r.at.saturating_duration_since(sent).as_secs_f64() * 1e6;
                if let Ok(mut v) = l2.lock() {
                    v.push(d);
                }
            }
        },
    ))?;

    // Publisher.
    let k = bus.keys().clone();
    let imu = rt.block_on(bus.publisher::<ImuSample>(&k.raw(RawTopic::Imu), Qos::SENSOR))?;
    let gnss = rt.block_on(bus.publisher::<GnssFix>(&k.raw(RawTopic::Gnss), Qos::SENSOR))?;
    let baro = rt.block_on(bus.publisher::<BaroSample>(&k.raw(RawTopic::Baro), Qos::SENSOR))?;
    let mag = rt.block_on(bus.publisher::<MagSample>(&k.raw(RawTopic::Mag), Qos::SENSOR))?;
    let stop = Arc::new(AtomicBool::new(false));
    let published = Arc::new(AtomicU64::new(0));
    let (st, pc, mm) = (stop.clone(), published.clone(), measuring.clone());
    let rate = a.rate;
    let feeder = std::thread::spawn(move || {
        let period = Duration::from_secs_f64(1.0 / rate);
        let mut next = Instant::now();
        let mut n: u64 = 0;
        let every = |n: u64, hz: f64| n % ((rate / hz).round().max(1.0) as u64) == 0;
        while !st.load(Ordering::Relaxed) {
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
            next += period;
            n += 1;
            let t_us = t0.elapsed().as_micros() as u64;
            if every(n, 5.0) {
                let _ = gnss.put(&GnssFix {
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
                let _ = baro.put(&BaroSample {
                    t_us,
                    pressure_pa: 97_000.0,
                    temp_c: Some(15.0),
                });
            }
            if every(n, 50.0) {
                let _ = mag.put(&MagSample {
                    t_us,
                    field_ut: [20.0, 0.5, 44.0],
                });
            }
            let t_us = t0.elapsed().as_micros() as u64;
            let _ = imu.put(&ImuSample {
                t_us,
                data: ImuData::Rate {
                    gyro_rad_s: [0.0; 3],
                    accel_mps2: [0.0, 0.0, -9.806],
                },
                temp_c: Some(25.0),
                clip: Default::default(),
            });
            if mm.load(Ordering::Relaxed) {
                pc.fetch_add(1, Ordering::Relaxed);
            }
        }
    });

    // Wait for the pipeline, then warm up.
    let wait0 = Instant::now();
    while received.load(Ordering::Relaxed) < 100 {
        if wait0.elapsed() > Duration::from_secs(120) {
            stop.store(true, Ordering::Relaxed);
            bail!("no nav/selected within 120 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(3));
    let tck = clk_tck();
    let c0: Vec<Option<u64>> = procs.0.iter().map(|(_, c)| cpu_ticks(c.id())).collect();
    let me0 = cpu_ticks(std::process::id());
    let m0 = machine_ticks();
    let w0 = Instant::now();
    measuring.store(true, Ordering::Relaxed);
    std::thread::sleep(Duration::from_secs_f64(a.duration));
    measuring.store(false, Ordering::Relaxed);
    let wall = w0.elapsed().as_secs_f64();
    let c1: Vec<Option<u64>> = procs.0.iter().map(|(_, c)| cpu_ticks(c.id())).collect();
    let me1 = cpu_ticks(std::process::id());
    let m1 = machine_ticks();
    stop.store(true, Ordering::Relaxed);
    let _ = feeder.join();

    let mut v = lat.lock().map(|v| v.clone()).unwrap_or_default();
    v.sort_by(f64::total_cmp);
    let n_pub = published.load(Ordering::Relaxed);
    println!(
        "Zenoh runtime layout (ZENOH_RUNTIME): {}",
        layout.as_deref().unwrap_or("Zenoh default")
    );
    println!(
        "IMU at {} Hz for {:.1} s: {} published, {} nav/selected received ({:.2} %)",
        a.rate,
        wall,
        n_pub,
        v.len(),
        100.0 * v.len() as f64 / n_pub.max(1) as f64
    );
    println!(
        "latency raw/imu → nav/selected (µs): p50 {:.0}  p90 {:.0}  p99 {:.0}  p99.9 {:.0}  max {:.0}",
        pct(&v, 0.5), pct(&v, 0.9), pct(&v, 0.99), pct(&v, 0.999), v.last().copied().unwrap_or(f64::NAN)
    );
    let machine = match (m0, m1) {
        (Some(a), Some(b)) if b.2 > a.2 => {
            let t = (b.2 - a.2) as f64;
            Some((
                (b.0 - a.0) as f64 / t * 100.0,
                (b.1 - a.1) as f64 / t * 100.0,
            ))
        }
        _ => None,
    };
    if let Some((busy, steal)) = machine {
        println!(
            "machine: {} CPUs {busy:.1} % busy, {steal:.1} % stolen by the hypervisor",
            std::thread::available_parallelism().map_or(0, |n| n.get())
        );
    }
    let mut cpu = serde_json::Map::new();
    for (((name, _), a0), a1) in procs.0.iter().zip(&c0).zip(&c1) {
        if let (Some(a0), Some(a1)) = (a0, a1) {
            let p = (a1 - a0) as f64 / tck / wall * 100.0;
            println!("CPU {name:<16} {p:5.1} % of one core");
            cpu.insert(name.clone(), serde_json::json!(p));
        }
    }
    if let (Some(a0), Some(a1)) = (me0, me1) {
        let p = (a1 - a0) as f64 / tck / wall * 100.0;
        println!(
            "CPU {:<16} {p:5.1} % of one core (publisher + subscriber + Zenoh)",
            "bench"
        );
        cpu.insert("bench".into(), serde_json::json!(p));
    }
    if let Some(f) = &a.json {
        let j = serde_json::json!({
            "zenoh_runtime": layout, "rate_hz": a.rate, "duration_s": wall, "published": n_pub, "received": v.len(),
            "latency_us": {"p50": pct(&v, 0.5), "p90": pct(&v, 0.9), "p99": pct(&v, 0.99),
                            "p999": pct(&v, 0.999), "max": v.last()},
            "cpu_percent": cpu,
            "machine_busy_percent": machine.map(|m| m.0),
            "machine_steal_percent": machine.map(|m| m.1),
        });
        std::fs::write(f, serde_json::to_vec_pretty(&j)?)?;
    }
    drop(procs);
    Ok(())
}
