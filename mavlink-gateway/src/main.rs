//! `mavlink-gateway`: the selected navigation solution as MAVLink.
//!
//! Inputs: Zenoh (`uavnav/<vehicle>/nav/selected`, `raw/gnss`; feature `zenoh`) or a
//! JSON-lines file (`--jsonl`). Outputs: any number of `--gcs` and `--autopilot` links.

use anyhow::{bail, Context, Result};
use clap::Parser;
use common::msg::{GnssFix, NavState, SelectedNav};
use mavlink_gateway::link::{Endpoint, Link};
use mavlink_gateway::run::{HealthReport, Input, Runner};
use mavlink_gateway::{gateway::Role, Config, Gateway};
use std::io::BufRead;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

type SharedHealth = Arc<Mutex<Option<HealthReport>>>;

#[derive(Debug, Parser, Clone)]
#[command(
    name = "mavlink-gateway",
    version,
    about = "uavnav navigation solution as MAVLink (autopilot external navigation, ground-station telemetry)"
)]
struct Args {
    /// TOML configuration (see README); command-line options override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Ground-station link (repeatable): `udpout:HOST:14550`, `udp:0.0.0.0:14550`,
    /// `tcp:HOST:PORT`, `/dev/ttyUSB0:57600`.
    #[arg(long, value_name = "LINK")]
    gcs: Vec<String>,
    /// Autopilot link (repeatable), e.g. `/dev/ttyAMA0:921600` (a TELEM port).
    #[arg(long, value_name = "LINK")]
    autopilot: Vec<String>,
    /// Our MAVLink system id.
    #[arg(long)]
    system_id: Option<u8>,
    /// Our MAVLink component id.
    #[arg(long)]
    component_id: Option<u8>,
    /// GPS_INPUT rate, Hz (0 = off).
    #[arg(long, value_name = "HZ")]
    gps_input_hz: Option<f64>,
    /// ODOMETRY rate, Hz (0 = off).
    #[arg(long, value_name = "HZ")]
    odometry_hz: Option<f64>,
    /// Read inputs from JSON lines instead of Zenoh (`-` = stdin): one object per line,
    /// `{"at_ms": 12.5, "selected": SelectedNav}` (or "nav": NavState, "gnss": GnssFix),
    /// replayed at `at_ms` after start.
    #[arg(long, value_name = "FILE")]
    jsonl: Option<String>,
    /// With `--jsonl`: keep running this long after the last line (staleness shows), ms.
    #[arg(long, default_value_t = 50, value_name = "MS")]
    linger_ms: u64,
    /// Print the final health report (JSON) on standard output when stopping.
    #[arg(long)]
    report: bool,
    /// Node name on the bus (`alive/<NODE>`, `health/<NODE>`, `status/<NODE>`).
    #[arg(long, default_value = "mavlink-gateway")]
    node: String,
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
    if let Some(v) = a.system_id {
        c.system_id = v;
    }
    if let Some(v) = a.component_id {
        c.component_id = v;
    }
    if let Some(v) = a.gps_input_hz {
        c.rates_hz.gps_input = v;
    }
    if let Some(v) = a.odometry_hz {
        c.rates_hz.odometry = v;
    }
    c.check()?;
    Ok(c)
}

#[derive(serde::Deserialize)]
struct Line {
    at_ms: f64,
    selected: Option<SelectedNav>,
    nav: Option<NavState>,
    gnss: Option<GnssFix>,
}

fn jsonl_reader(path: String, tx: mpsc::Sender<(Input, Instant)>, epoch: Instant) -> Result<()> {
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
        let input = if let Some(s) = line.selected {
            Input::Selected(Box::new(s))
        } else if let Some(nav) = line.nav {
            Input::Selected(Box::new(SelectedNav {
                nav,
                ..Default::default()
            }))
        } else if let Some(g) = line.gnss {
            Input::Gnss(g)
        } else {
            continue;
        };
        if tx.send((input, now)).is_err() {
            break;
        }
    }
    Ok(())
}

#[cfg(feature = "zenoh")]
fn zenoh_input(
    a: &Args,
    tx: mpsc::Sender<(Input, Instant)>,
    stop: Arc<AtomicBool>,
    health: SharedHealth,
) -> Result<()> {
    use common::bus::{Bus, NodeCounters};
    use common::keys::RawTopic;
    use common::msg::NodeRole;
    let rt = tokio::runtime::Runtime::new()?;
    let bus_args = a.bus.clone();
    let node = a.node.clone();
    rt.block_on(async move {
        let bus = Bus::open(&bus_args).await?;
        let k = bus.keys().clone();
        let t1 = tx.clone();
        let (_s1, r1) = bus
            .subscribe::<SelectedNav, _>(&k.nav_selected(), move |r| {
                let _ = t1.send((Input::Selected(Box::new(r.msg)), r.at));
            })
            .await?;
        let t2 = tx;
        let (_s2, r2) = bus
            .subscribe::<GnssFix, _>(&k.raw(RawTopic::Gnss), move |r| {
                let _ = t2.send((Input::Gnss(r.msg), r.at));
            })
            .await?;
        let _alive = bus.declare_alive(&node).await?;
        let counters = Arc::new(NodeCounters::default());
        let _hb = bus
            .spawn_heartbeat(
                &node,
                NodeRole::MavlinkGateway,
                Duration::from_millis(50),
                counters.clone(),
            )
            .await?;
        tracing::info!("subscribed to {}", k.nav_selected());
        let status_key = k.status(&node);
        let mut next_status = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            let report = health.lock().ok().and_then(|h| h.clone());
            if let Some(h) = report {
                counters.set_state(h.state);
                let g = &h.gateway;
                counters
                    .msgs_in
                    .store(g.nav_in + g.gnss_in, Ordering::Relaxed);
                counters.msgs_out.store(g.messages, Ordering::Relaxed);
                counters.msgs_rejected.store(
                    g.rejected_inputs + r1.rejected() + r2.rejected(),
                    Ordering::Relaxed,
                );
                if Instant::now() >= next_status {
                    next_status = Instant::now() + Duration::from_millis(500);
                    if let Err(e) = bus.put_json(&status_key, &h).await {
                        tracing::debug!("status not sent: {e}");
                    }
                }
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        anyhow::Ok(())
    })
}

fn main() -> Result<()> {
    #[cfg(feature = "zenoh")]
    common::bus::init_process();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let a = Args::parse();
    common::keys::validate_name(&a.node).context("--node")?;
    let cfg = config(&a)?;
    let mut links = Vec::new();
    for (role, specs) in [(Role::Gcs, &a.gcs), (Role::Autopilot, &a.autopilot)] {
        for s in specs {
            links.push(Link::new(role, s.parse::<Endpoint>()?));
        }
    }
    if links.is_empty() {
        bail!("no link: give --gcs and/or --autopilot");
    }
    let epoch = Instant::now();
    let mut runner = Runner::new(Gateway::new(cfg, 0)?, links, epoch);
    let health: SharedHealth = Arc::new(Mutex::new(None));
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = mpsc::channel();
    let (input, linger) = if let Some(p) = a.jsonl.clone() {
        (
            std::thread::spawn(move || jsonl_reader(p, tx, epoch)),
            Duration::from_millis(a.linger_ms),
        )
    } else {
        #[cfg(feature = "zenoh")]
        {
            let (st, h, args) = (stop.clone(), health.clone(), a.clone());
            (
                std::thread::spawn(move || zenoh_input(&args, tx, st, h)),
                Duration::ZERO,
            )
        }
        #[cfg(not(feature = "zenoh"))]
        {
            drop(tx);
            bail!("built without the `zenoh` feature: use --jsonl");
        }
    };
    #[cfg(feature = "zenoh")]
    {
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
    let h2 = health.clone();
    let mut last_log = Instant::now();
    runner.run(rx, stop.clone(), linger, Duration::from_millis(50), move |h| {
        if let Ok(mut g) = h2.lock() {
            *g = Some(h.clone());
        }
        if last_log.elapsed() > Duration::from_secs(10) {
            last_log = Instant::now();
            tracing::info!(state = ?h.state, nav = ?h.nav, messages = h.gateway.messages, "gateway");
        }
    });
    stop.store(true, Ordering::Relaxed);
    if a.report {
        if let Some(h) = health.lock().ok().and_then(|h| h.clone()) {
            println!("{}", serde_json::to_string(&h)?);
        }
    }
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
