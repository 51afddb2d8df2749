//! `can-gateway`: the selected navigation solution on CANaerospace.
//!
//! Inputs: Zenoh (`uavnav/<vehicle>/nav/selected`, `raw/gnss`, `raw/baro`; feature
//! `zenoh`) or a JSON-lines file (`--jsonl`). Outputs: any number of `--socketcan`,
//! `--slcan` and `--candump` back ends at once.

use anyhow::{bail, Context, Result};
use can_gateway::backend::{
    Backend, BackgroundWriter, CandumpBackend, SlcanBackend, SlcanOptions, SocketCanBackend,
};
use can_gateway::run::{HealthReport, Input, Runner};
use can_gateway::{Config, Gateway};
use clap::Parser;
use common::msg::{BaroSample, GnssFix, NavState, SelectedNav};
use common::slcan::Bitrate;
use std::io::BufRead;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The latest health report of the runner, read by the heartbeat and status publisher.
type SharedHealth = Arc<Mutex<Option<HealthReport>>>;

#[derive(Debug, Parser)]
#[command(
    name = "can-gateway",
    version,
    about = "uavnav navigation solution on CANaerospace"
)]
struct Args {
    /// TOML configuration (see README); command-line options override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// CANaerospace node id (1–255).
    #[arg(long)]
    node_id: Option<u8>,
    /// Redundancy channel n: 29-bit identifiers + 65536·n (0 = 11-bit).
    #[arg(long, value_name = "N")]
    redundancy_channel: Option<u16>,
    /// CAN bit rate, bit/s (bus-load estimate and slcan S command).
    #[arg(long, value_name = "BPS")]
    bitrate: Option<u32>,
    /// Altimeter setting, hPa: enables 319 and 320.
    #[arg(long, value_name = "HPA")]
    qnh_hpa: Option<f64>,
    /// SocketCAN interface (repeatable), e.g. can0, vcan0.
    #[arg(long, value_name = "IFACE")]
    socketcan: Vec<String>,
    /// slcan serial adapter (repeatable), e.g. /dev/ttyACM0.
    #[arg(long, value_name = "TTY")]
    slcan: Vec<PathBuf>,
    /// candump log file, `-` for stdout (repeatable).
    #[arg(long, value_name = "FILE")]
    candump: Vec<String>,
    /// Interface name written in candump logs.
    #[arg(long, default_value = "can0")]
    candump_iface: String,
    /// Read inputs from JSON lines instead of Zenoh (`-` = stdin): one object per line,
    /// `{"at_ms": 12.5, "nav": NavState}` (or "selected", "gnss", "baro"); replayed at
    /// `at_ms` after start; the gateway stops 50 ms after the last line.
    #[arg(long, value_name = "FILE")]
    jsonl: Option<String>,
    /// Print the schedule and bus-load estimate and exit.
    #[arg(long)]
    bus_load: bool,
    /// Print the DBC description of the emitted frames and exit.
    #[arg(long)]
    dbc: bool,
    /// Node name on the bus (`alive/<NODE>`, `health/<NODE>`, `status/<NODE>`); give two
    /// units on one vehicle different names.
    #[arg(long, default_value = "can-gateway")]
    node: String,
    /// Heartbeat rate on `health/<NODE>`, Hz (the status JSON follows every 500 ms).
    #[arg(long, default_value_t = 20.0, value_name = "HZ")]
    heartbeat_hz: f64,
    #[cfg(feature = "zenoh")]
    #[command(flatten)]
    bus: common::bus::BusArgs,
}

fn config(a: &Args) -> Result<Config> {
    let mut c = match &a.config {
        Some(p) => Config::from_toml(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        )?,
        None => Config::default(),
    };
    if let Some(v) = a.node_id {
        c.node_id = v;
    }
    if let Some(v) = a.redundancy_channel {
        c.redundancy_channel = v;
    }
    if let Some(v) = a.bitrate {
        c.bitrate = v;
    }
    if a.qnh_hpa.is_some() {
        c.qnh_hpa = a.qnh_hpa;
    }
    c.check()?;
    Ok(c)
}

/// The back ends; `epoch` is gateway time 0 (candump stamps are Unix time of the write).
fn backends(a: &Args, cfg: &Config, epoch: Instant) -> Result<Vec<Box<dyn Backend>>> {
    let mut v: Vec<Box<dyn Backend>> = Vec::new();
    for i in &a.socketcan {
        v.push(Box::new(SocketCanBackend::new(i)));
    }
    if !a.slcan.is_empty() {
        let Some(b) = Bitrate::from_bps(cfg.bitrate) else {
            bail!(
                "slcan adapters support 10k 20k 50k 100k 125k 250k 500k 800k 1M, not {}",
                cfg.bitrate
            )
        };
        for p in &a.slcan {
            v.push(Box::new(SlcanBackend::new(SlcanOptions::new(p, b))));
        }
    }
    for f in &a.candump {
        if f == "-" {
            v.push(Box::new(CandumpBackend::new(
                Box::new(BackgroundWriter::new(Box::new(std::io::stdout()))?),
                &a.candump_iface,
                epoch.elapsed().as_micros() as u64,
                "candump:stdout",
            )));
        } else {
            v.push(Box::new(CandumpBackend::create(
                f.as_ref(),
                &a.candump_iface,
                epoch.elapsed().as_micros() as u64,
            )?));
        }
    }
    if v.is_empty() {
        bail!("no back end: give --socketcan, --slcan or --candump");
    }
    Ok(v)
}

#[derive(serde::Deserialize)]
struct Line {
    at_ms: f64,
    nav: Option<NavState>,
    selected: Option<SelectedNav>,
    gnss: Option<GnssFix>,
    baro: Option<BaroSample>,
}

fn jsonl_reader(
    path: String,
    tx: mpsc::SyncSender<(Input, Instant)>,
    epoch: Instant,
) -> Result<()> {
    let r: Box<dyn BufRead> = if path == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        Box::new(std::io::BufReader::new(
            std::fs::File::open(&path).with_context(|| format!("opening {path}"))?,
        ))
    };
    for (n, l) in r.lines().enumerate() {
        let l = l?;
        if l.trim().is_empty() {
            continue;
        }
        let line: Line = match serde_json::from_str(&l) {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!("{path}:{}: {e}", n + 1);
                continue;
            }
        };
        if line.at_ms.is_finite() && line.at_ms > 0.0 {
            let due = epoch + Duration::from_secs_f64(line.at_ms / 1000.0);
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
        let now = Instant::now();
        let input = if let Some(n) = line.nav {
            Input::Nav(n)
        } else if let Some(s) = line.selected {
            Input::Nav(s.nav)
        } else if let Some(g) = line.gnss {
            Input::Gnss(g)
        } else if let Some(b) = line.baro {
            Input::Baro(b)
        } else {
            continue;
        };
        if tx.send((input, now)).is_err() {
            break;
        }
    }
    // Let the last state reach its slots (every 12.5 ms identifier at least 3 times) before
    // the channel closes and the gateway stops.
    std::thread::sleep(Duration::from_millis(50));
    Ok(())
}

/// Inputs waiting for the gateway thread at most (~0.5 s of solutions at 500 Hz).
const INPUT_QUEUE: usize = 256;

#[cfg(feature = "zenoh")]
fn zenoh_input(
    a: &Args,
    tx: mpsc::SyncSender<(Input, Instant)>,
    stop: Arc<AtomicBool>,
    health: SharedHealth,
) -> Result<()> {
    use common::bus::{Bus, NodeCounters};
    use common::keys::RawTopic;
    use common::msg::NodeRole;
    let rt = tokio::runtime::Runtime::new()?;
    let bus_args = a.bus.clone();
    let node = a.node.clone();
    let hb_period = Duration::from_secs_f64(1.0 / a.heartbeat_hz);
    rt.block_on(async move {
        let bus = Bus::open(&bus_args).await?;
        let k = bus.keys().clone();
        // The callbacks never block Zenoh: a sample the gateway thread is too far behind to
        // take (a full channel, INPUT_QUEUE samples) is dropped and counted as rejected.
        let overflow = Arc::new(AtomicU64::new(0));
        let (t1, o1) = (tx.clone(), overflow.clone());
        let (_s1, r1) = bus
            .subscribe::<SelectedNav, _>(&k.nav_selected(), move |r| {
                common::bus::offer(&t1, &o1, (Input::Nav(r.msg.nav), r.at));
            })
            .await?;
        let (t2, o2) = (tx.clone(), overflow.clone());
        let (_s2, r2) = bus
            .subscribe::<GnssFix, _>(&k.raw(RawTopic::Gnss), move |r| {
                common::bus::offer(&t2, &o2, (Input::Gnss(r.msg), r.at));
            })
            .await?;
        let (t3, o3) = (tx, overflow.clone());
        let (_s3, r3) = bus
            .subscribe::<BaroSample, _>(&k.raw(RawTopic::Baro), move |r| {
                common::bus::offer(&t3, &o3, (Input::Baro(r.msg), r.at));
            })
            .await?;
        let mut overflow_logged = 0;
        let _alive = bus.declare_alive(&node).await?;
        let counters = Arc::new(NodeCounters::default());
        let _hb = bus
            .spawn_heartbeat(&node, NodeRole::CanGateway, hb_period, counters.clone())
            .await?;
        tracing::info!("subscribed to {}", k.nav_selected());
        let status_key = k.status(&node);
        let mut next_status = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            let report = health.lock().ok().and_then(|h| h.clone());
            if let Some(h) = report {
                let dropped = overflow.load(Ordering::Relaxed);
                if dropped > overflow_logged {
                    tracing::warn!(
                        "{} inputs dropped: the gateway thread fell {INPUT_QUEUE} samples behind",
                        dropped - overflow_logged
                    );
                    overflow_logged = dropped;
                }
                let sub_rejected = r1.rejected() + r2.rejected() + r3.rejected() + dropped;
                counters.set_state(h.state);
                let g = &h.gateway;
                counters
                    .msgs_in
                    .store(g.nav_in + g.gnss_in + g.baro_in, Ordering::Relaxed);
                counters.msgs_out.store(h.frames_sent, Ordering::Relaxed);
                counters
                    .msgs_rejected
                    .store(g.rejected_inputs + sub_rejected, Ordering::Relaxed);
                counters.set_link(Some(h.link_stats()));
                if Instant::now() >= next_status {
                    next_status = Instant::now() + Duration::from_millis(500);
                    if let Err(e) = bus.put_json(&status_key, &h).await {
                        tracing::debug!("status not sent: {e}");
                    }
                }
            }
            tokio::time::sleep(hb_period.min(Duration::from_millis(50))).await;
        }
        anyhow::Ok(())
    })
}

fn main() -> Result<()> {
    // Zenoh's runtime layout before any thread exists (`common::bus::init_process`).
    #[cfg(feature = "zenoh")]
    common::bus::init_process();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let a = Args::parse();
    if !(a.heartbeat_hz.is_finite() && (1.0..=1000.0).contains(&a.heartbeat_hz)) {
        bail!("--heartbeat-hz must be 1–1000");
    }
    common::keys::validate_name(&a.node).context("--node")?;
    let cfg = config(&a)?;
    let epoch = Instant::now();
    let gw = Gateway::new(cfg.clone(), 0)?;
    if a.dbc {
        print!(
            "{}",
            can_gateway::dbc::dbc(cfg.redundancy_channel, "uavnav")
        );
        return Ok(());
    }
    if a.bus_load {
        for (id, iv) in gw.schedule() {
            println!("{id:5} {:>9.1} ms", iv as f64 / 1000.0);
        }
        let l = gw.bus_load();
        println!(
            "bus load {:.1} % at {} bit/s: {:.0} frames/s{}",
            l.load * 100.0,
            cfg.bitrate,
            l.frames_per_s,
            if l.load > 0.8 {
                "  WARNING: above 80 %"
            } else {
                ""
            }
        );
        return Ok(());
    }
    let health: SharedHealth = Arc::new(Mutex::new(None));
    let h2 = health.clone();
    let mut runner = Runner::new(gw, backends(&a, &cfg, epoch)?, epoch).with_health(
        Duration::from_secs_f64(1.0 / a.heartbeat_hz).min(Duration::from_millis(50)),
        Box::new(move |h| {
            if let Ok(mut g) = h2.lock() {
                *g = Some(h.clone());
            }
        }),
    );
    let stop = Arc::new(AtomicBool::new(false));
    // Bounded: its slots are allocated once, so a sample costs no allocation on its way to
    // the gateway thread.
    let (tx, rx) = mpsc::sync_channel(INPUT_QUEUE);
    let input = if let Some(p) = a.jsonl.clone() {
        std::thread::spawn(move || jsonl_reader(p, tx, epoch))
    } else {
        #[cfg(feature = "zenoh")]
        {
            let st = stop.clone();
            let args = Args::parse();
            std::thread::spawn(move || zenoh_input(&args, tx, st, health))
        }
        #[cfg(not(feature = "zenoh"))]
        {
            drop(tx);
            bail!("built without the `zenoh` feature: use --jsonl");
        }
    };
    #[cfg(feature = "zenoh")]
    {
        // SIGINT or SIGTERM: stop, flush the logs, close the adapters.
        let st = stop.clone();
        std::thread::spawn(move || {
            if let Ok(rt) = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
            {
                rt.block_on(common::bus::shutdown_signal());
                st.store(true, Ordering::Relaxed);
            }
        });
    }
    runner.run(rx, stop.clone());
    stop.store(true, Ordering::Relaxed);
    match input.join() {
        Ok(r) => r?,
        Err(_) => bail!("input thread panicked"),
    }
    Ok(())
}

#[cfg(test)]
mod cli_tests {
    /// clap's own consistency checks (unique argument names, valid defaults) over every
    /// subcommand, which otherwise panic only when that subcommand is parsed.
    #[test]
    fn command_line_is_consistent() {
        use clap::CommandFactory;
        super::Args::command().debug_assert();
    }
}
