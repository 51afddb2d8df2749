//! `uavnav`: start, watch and stop a set of uavnav processes (`launch`), or run the whole
//! pipeline on this machine (`demo`).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Parser, Subcommand};
use common::bus::{Bus, BusArgs};
use common::msg::SelectedNav;
use nix::sys::signal::Signal;
use uavnav_deploy::demo::{demo_launch, DemoOptions, Monitor, Truth};
use uavnav_deploy::launch::{LaunchFile, Supervisor};

#[derive(Parser)]
#[command(name = "uavnav", version, about = "uavnav launcher and demo")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start the processes described in a TOML file, restart those that die, stop all on
    /// Ctrl-C / SIGTERM.
    Launch {
        /// Launch file (see deploy/README.md).
        file: PathBuf,
        /// Directory for process logs (overrides the file's `log_dir`).
        #[arg(long)]
        log_dir: Option<PathBuf>,
    },
    /// Run the whole system on this machine: simulated flight → sensor-publisher → two
    /// estimators → selector → CAN gateway and RS-232 console; a status line per second.
    Demo(DemoArgs),
    /// Parse Zenoh configuration files (JSON5) and report errors.
    CheckConfig {
        /// Files.
        files: Vec<PathBuf>,
    },
}

#[derive(clap::Args)]
struct DemoArgs {
    /// Length of the run, s.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Replay this file (replay CSV v1) instead of the simulator.
    #[arg(long, value_name = "FILE")]
    replay: Option<PathBuf>,
    /// Read the sensor board's IBL stream instead of the simulator: `HOST:PORT` of a running
    /// (emulated) board, or `qemu` to start the firmware in QEMU fed with the simulated
    /// flight's raw device words (needs qemu-system-arm and the HIL image, see
    /// firmware/README.md).
    #[arg(long, value_name = "HOST:PORT|qemu")]
    firmware: Option<String>,
    /// Simulator scenario.
    #[arg(long, default_value = "circuit")]
    scenario: String,
    /// Simulator IMU rate, Hz.
    #[arg(long, default_value_t = 200.0)]
    imu_rate: f64,
    /// Speed factor of the simulator or replay.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// SIGKILL the selected estimator at this time (s) to show the failover; the launcher
    /// restarts it.
    #[arg(long, value_name = "S")]
    failover_at: Option<f64>,
    /// Directory for logs and the candump file (default: a new directory under /tmp).
    #[arg(long)]
    log_dir: Option<PathBuf>,
    /// Feed the simulated unit's sensors as they come, without its shipped calibration
    /// (deploy/calibration/sim-unit.toml), to see what calibrating is worth.
    #[arg(long)]
    no_calibration: bool,
}

fn logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

fn stop_flag(rt: &tokio::runtime::Runtime) -> Arc<AtomicBool> {
    let f = Arc::new(AtomicBool::new(false));
    let g = f.clone();
    rt.spawn(async move {
        use tokio::signal::unix::{signal, SignalKind};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        } else {
            let _ = tokio::signal::ctrl_c().await;
        }
        g.store(true, Ordering::Relaxed);
    });
    f
}

fn default_log_dir(kind: &str) -> PathBuf {
    std::env::temp_dir().join(format!("uavnav-{kind}-{}", std::process::id()))
}

fn launch(file: PathBuf, log_dir: Option<PathBuf>) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let stop = stop_flag(&rt);
    let mut f = LaunchFile::load(&file)?;
    if log_dir.is_some() {
        f.log_dir = log_dir;
    }
    let mut sup = Supervisor::new(&f, &default_log_dir("launch"))?;
    eprintln!("uavnav: logs in {}", sup.log_dir().display());
    sup.start_all()?;
    while !stop.load(Ordering::Relaxed) {
        sup.poll();
        if sup.all_done() {
            eprintln!("uavnav: every process has ended");
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    sup.stop(Duration::from_secs(5));
    for p in sup.procs() {
        eprintln!(
            "{:<16} restarts {:>2}  last exit {}",
            p.spec.name,
            p.restarts,
            p.last_exit.as_deref().unwrap_or("-")
        );
    }
    Ok(())
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn demo(a: DemoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.duration > 0.0, "--duration must be positive");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let stop = stop_flag(&rt);
    let log_dir = a.log_dir.clone().unwrap_or_else(|| default_log_dir("demo"));
    std::fs::create_dir_all(&log_dir)?;
    let opts = DemoOptions {
        duration_s: a.duration,
        replay: a.replay.clone(),
        firmware: a.firmware.clone(),
        scenario: a.scenario.clone(),
        imu_rate_hz: a.imu_rate,
        speed: a.speed,
        ..Default::default()
    };
    uavnav_deploy::demo::preflight(&opts).map_err(anyhow::Error::msg)?;
    let calibration = if a.no_calibration {
        uavnav_deploy::demo::DemoCalibration::NotApplied("--no-calibration".into())
    } else {
        uavnav_deploy::demo::prepare_calibration(&opts, &log_dir)
    };
    let mut opts = opts;
    if let uavnav_deploy::demo::DemoCalibration::Shipped(p) = &calibration {
        opts.calibration = Some(p.clone());
    }
    opts.mag_declination_deg = uavnav_deploy::demo::site_declination_deg(&opts);
    if let Some(d) = opts.mag_declination_deg {
        println!(
            "uavnav demo: magnetic declination {d:.2}° (the simulated field at the site) given \
             to the eskf workers"
        );
    }
    // The demo's own processes reach the launcher's session over a Unix socket (the
    // lighter transport of the latency bench's comparison, README "Benchmark"); tools
    // from outside (monitor, Python, Foxglove bridge) over TCP loopback.
    let tools = format!("tcp/127.0.0.1:{}", free_port()?);
    let sock = std::env::temp_dir().join(format!("uavnav-demo-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&sock);
    let hub = format!("unixsock-stream/{}", sock.display());
    let bus_args = BusArgs {
        vehicle: opts.vehicle.clone(),
        listen: vec![hub.clone(), tools.clone()],
        ..Default::default()
    };
    let bus = rt
        .block_on(Bus::open(&bus_args))
        .context("cannot open the Zenoh session")?;

    // Pseudo-terminal for the RS-232 console; count the NMEA sentences it sends.
    let nmea = Arc::new(AtomicU64::new(0));
    let pty = nix::pty::openpty(None, None).ok();
    let tty_path = pty
        .as_ref()
        .and_then(|p| nix::unistd::ttyname(&p.slave).ok());
    if let Some(p) = &pty {
        if let Ok(m) = p.master.try_clone() {
            let n = nmea.clone();
            std::thread::spawn(move || {
                let r = BufReader::new(std::fs::File::from(m));
                for line in r.split(b'\n').map_while(Result::ok) {
                    if line.first() == Some(&b'$') {
                        n.fetch_add(1, Ordering::Relaxed);
                    }
                }
            });
        }
    }

    let start = Instant::now();
    let mon = Arc::new(Mutex::new(Monitor::new(start)));
    let m1 = mon.clone();
    let (_sel, sel_rej) = rt.block_on(bus.subscribe::<SelectedNav, _>(
        &bus.keys().nav_selected(),
        move |r| {
            if let Ok(mut m) = m1.lock() {
                m.on_selected(r.at, r.msg);
            }
        },
    ))?;
    let m2 = mon.clone();
    let truth_key = bus.keys().sim_truth();
    let _truth = rt
        .block_on(async {
            bus.session()
                .declare_subscriber(truth_key)
                .callback(move |s| {
                    if let Ok(t) = serde_json::from_slice::<Truth>(&s.payload().to_bytes()) {
                        if let Ok(mut m) = m2.lock() {
                            m.on_truth(t);
                        }
                    }
                })
                .await
        })
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let file = demo_launch(&opts, &hub, tty_path.as_deref(), &log_dir);
    let mut sup = Supervisor::new(&file, &log_dir)?;
    println!(
        "uavnav demo: {} processes on {hub}; other tools connect to {tools}; logs in {}",
        file.processes.len(),
        log_dir.display()
    );
    for p in sup.procs() {
        println!(
            "  {:<14} {} {}",
            p.spec.name,
            p.program.display(),
            p.spec.args.join(" ")
        );
    }
    println!("uavnav demo: {}", calibration.describe());
    sup.start_all()?;
    let mut next_line = Instant::now() + Duration::from_secs(1);
    let mut failover_done = false;
    let deadline = Instant::now() + Duration::from_secs_f64(a.duration + 4.0);
    while !stop.load(Ordering::Relaxed) && Instant::now() < deadline {
        let exited = sup.poll();
        if exited.iter().any(|n| n == "sensors") {
            println!("uavnav demo: the source has ended");
            break;
        }
        let now = Instant::now();
        if let (Some(t), false) = (a.failover_at, failover_done) {
            if now.duration_since(start).as_secs_f64() >= t {
                failover_done = true;
                let sel = mon.lock().ok().and_then(|m| m.selected_id());
                if let Some(id) = sel {
                    let name = format!("worker-{id}");
                    if sup.signal(&name, Signal::SIGKILL) {
                        println!("uavnav demo: SIGKILL {name} (the selected estimator)");
                    }
                }
            }
        }
        if now >= next_line {
            next_line += Duration::from_secs(1);
            if let Ok(m) = mon.lock() {
                println!("{}", m.status_line(now));
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // The summary covers the run, not the shutdown: once the processes are told to stop,
    // `nav/selected` ends and its last gaps and switches say nothing about the system.
    let now = Instant::now();
    let summary = mon.lock().map(|m| m.summary(now)).unwrap_or_default();
    sup.stop(Duration::from_secs(5));
    println!("\n==== summary ====");
    println!("{}", calibration.describe());
    print!("{summary}");
    println!("payloads refused on nav/selected: {}", sel_rej.rejected());
    for p in sup.procs() {
        println!(
            "  {:<14} restarts {:>2}  exit {}",
            p.spec.name,
            p.restarts,
            p.last_exit.as_deref().unwrap_or("-")
        );
    }
    let can = log_dir.join("can.log");
    if let Ok(t) = std::fs::read_to_string(&can) {
        println!("CAN frames in {}: {}", can.display(), t.lines().count());
    }
    if tty_path.is_some() && sup.procs().iter().any(|p| p.spec.name == "rs232-console") {
        println!(
            "NMEA sentences from the RS-232 console: {}",
            nmea.load(Ordering::Relaxed)
        );
    }
    println!("logs: {}", log_dir.display());
    drop(pty);
    rt.block_on(async {
        let _ = bus.session().close().await;
    });
    let _ = std::fs::remove_file(&sock);
    Ok(())
}

fn check_config(files: Vec<PathBuf>) -> anyhow::Result<()> {
    let mut bad = 0;
    for f in &files {
        match zenoh::Config::from_file(f) {
            Ok(_) => println!("{}: ok", f.display()),
            Err(e) => {
                bad += 1;
                println!("{}: {e}", f.display());
            }
        }
    }
    anyhow::ensure!(bad == 0, "{bad} configuration file(s) failed");
    Ok(())
}

fn main() -> anyhow::Result<()> {
    // Also inherited by every process the demo and the launcher start.
    common::bus::init_process();
    logging();
    match Cli::parse().cmd {
        Cmd::Launch { file, log_dir } => launch(file, log_dir),
        Cmd::Demo(a) => demo(a),
        Cmd::CheckConfig { files } => check_config(files),
    }
}

#[cfg(test)]
mod cli_tests {
    /// clap's own consistency checks (unique argument names, valid defaults) over every
    /// subcommand, which otherwise panic only when that subcommand is parsed.
    #[test]
    fn command_line_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
