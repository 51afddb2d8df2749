//! `rs232-console`: the RS-232 service port of uavnav.
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use rs232_console::port::{run, PortConfig};
use rs232_console::session::{Session, SessionConfig};

/// The RS-232 service console: status, configuration, calibration capture, NMEA output.
#[derive(Parser, Debug)]
#[command(name = "rs232-console", version)]
struct Args {
    /// Serial device, e.g. /dev/ttyUSB0 (reopened automatically when it comes back).
    #[arg(long)]
    port: String,
    /// Baud rate (8N1).
    #[arg(long, default_value_t = 115_200)]
    baud: u32,
    /// Code that unlocks service mode (`unlock CODE`). Use the environment variable to
    /// keep it out of process listings.
    #[arg(long, env = "UAVNAV_SERVICE_CODE", default_value = "uavnav")]
    service_code: String,
    /// Service mode ends after this many seconds without input.
    #[arg(long, default_value_t = 300)]
    service_idle_s: u64,
    /// Start in NMEA output mode at this rate, Hz (for a device that only listens). The
    /// enabled sentences must fit the baud rate at this rate, or the console refuses to
    /// start (it says the highest rate that fits).
    #[arg(long)]
    nmea: Option<f64>,
    /// NMEA sentences to send, comma-separated, from PSRFEPE RMC VTG GSA ZDA PASHR HDT GST
    /// GGA XDR PUAVATT (GGA required; sent in that order whatever the order here).
    #[arg(
        long,
        value_name = "LIST",
        default_value = "PSRFEPE,RMC,VTG,GSA,ZDA,PASHR,HDT,GST,GGA,XDR,PUAVATT"
    )]
    nmea_sentences: String,
    /// Talker of the position and time sentences (GGA RMC VTG GSA GST ZDA): GN, or GP for
    /// consumers that know only GPS.
    #[arg(long, value_name = "XX", default_value = "GN")]
    talker_position: String,
    /// Talker of HDT (gpsd takes GP, GN or HC; it drops HE).
    #[arg(long, value_name = "XX", default_value = "GN")]
    talker_heading: String,
    /// Talker of XDR.
    #[arg(long, value_name = "XX", default_value = "II")]
    talker_transducer: String,
    /// Node name of this console (`alive/<NODE>`, `health/<NODE>`); give each console
    /// instance its own.
    #[arg(long, default_value = "rs232-console")]
    node: String,
    /// Node name of the selector process (target of `select`).
    #[arg(long, default_value = "selector")]
    selector: String,
    /// Query timeout, ms.
    #[arg(long, default_value_t = 500)]
    timeout_ms: u64,
    #[command(flatten)]
    bus: common::bus::BusArgs,
}

fn main() -> anyhow::Result<()> {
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
    let nmea_cfg = rs232_console::nmea_out::NmeaConfig {
        talkers: rs232_console::nmea_out::Talkers::new(
            &a.talker_position,
            &a.talker_heading,
            &a.talker_transducer,
        )?,
        sentences: rs232_console::nmea_out::NmeaConfig::parse_sentences(&a.nmea_sentences)
            .context("--nmea-sentences")?,
    };
    if let Some(r) = a.nmea {
        anyhow::ensure!(
            r.is_finite() && r > 0.0 && r <= rs232_console::command::MAX_RATE_HZ,
            "--nmea rate must be in (0, {}] Hz",
            rs232_console::command::MAX_RATE_HZ
        );
        nmea_cfg
            .check_rate(r, a.baud)
            .map_err(|e| anyhow::anyhow!("--nmea {r} at --baud {}: {e}", a.baud))?;
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let bus = Arc::new(
        rt.block_on(common::bus::Bus::open(&a.bus))
            .context("joining the Zenoh bus")?,
    );
    let _alive = rt.block_on(bus.declare_alive(&a.node))?;
    let counters = Arc::new(common::bus::NodeCounters::default());
    counters.set_state(common::msg::HealthState::Ok);
    let _hb = rt.block_on(bus.spawn_heartbeat(
        &a.node,
        common::msg::NodeRole::Rs232Console,
        Duration::from_millis(200),
        counters.clone(),
    ))?;
    let mut unit = {
        let _g = rt.enter();
        rt.block_on(rs232_console::live::LiveUnit::start(
            bus.clone(),
            &a.selector,
            Duration::from_millis(a.timeout_ms),
        ))?
    };
    let port = PortConfig {
        baud: a.baud,
        ..PortConfig::new(&a.port)
    };
    {
        // The heartbeat's counters: bus messages taken in (and refused) by the
        // subscriptions, lines written to the port.
        let (rejects, lines_out, c) = (unit.reject_stats(), port.lines_out.clone(), counters);
        rt.spawn(async move {
            loop {
                let inn: u64 = rejects.iter().map(|r| r.accepted()).sum();
                let bad: u64 = rejects.iter().map(|r| r.rejected()).sum();
                c.msgs_in.store(inn, Ordering::Relaxed);
                c.msgs_rejected.store(bad, Ordering::Relaxed);
                c.msgs_out
                    .store(lines_out.load(Ordering::Relaxed), Ordering::Relaxed);
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        });
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        rt.spawn(async move {
            common::bus::shutdown_signal().await;
            s.store(true, Ordering::Relaxed);
        });
    }
    let cfg = SessionConfig {
        service_code: a.service_code,
        service_idle: Duration::from_secs(a.service_idle_s),
        nmea: nmea_cfg,
        baud: a.baud,
        ..Default::default()
    };
    let mut session = Session::new(cfg, Instant::now());
    if let Some(r) = a.nmea {
        session.input(
            format!("nmea on {r}\r").as_bytes(),
            &mut unit,
            Instant::now(),
        );
    }
    let _g = rt.enter();
    let stats = run(&port, &mut session, &mut unit, &stop);
    tracing::info!(?stats, "console stopped");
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
