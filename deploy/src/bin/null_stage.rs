//! `uavnav-null-stage`: the pipeline's stages without their work — the floor
//! `uavnav-latency-bench --compare null` measures the real pipeline against.
//!
//! Each stage joins the bus exactly as its real counterpart does (`common::bus`: the same
//! [`init_process`] runtime layout, the same session options, keys, QoS classes,
//! subscriptions, liveliness token, heartbeat rate and queryables) and passes every
//! message through: decode (the bus's checked decoding), build the outgoing message of the
//! same type and size, encode, publish. No estimation, no selection policy, no schedule.
//!
//! | stage | real counterpart | subscribes | publishes / writes |
//! |---|---|---|---|
//! | `worker --id ID` | `ekf-worker run` | `raw/imu` `raw/imu_batch` `raw/gnss` `raw/baro` `raw/mag` | `nav/ID` per IMU sample or batch (the newest sample's rates and specific force as the solution's), `health/ID` 50 Hz, `alive/ID` |
//! | `select --prefer ID` | `ekf-worker select` | `nav/*`, `health/*`, `alive/*` | `nav/selected` per `nav/ID` sample, `health/selector` 20 Hz, `alive/selector` |
//! | `gateway` | `can-gateway --candump -` | `nav/selected` `raw/gnss` `raw/baro` | one CANaerospace frame (304, body roll rate) per `nav/selected` sample as a candump line on stdout, `health/can-gateway` 20 Hz |
//! | `console --port TTY` | `rs232-console --nmea 10` | what `LiveUnit` subscribes to (`nav/selected`, `nav/*`, `health/*`, `alive/*`, `raw/*`) | six NMEA-sized lines every 100 ms on TTY, `health/rs232-console` 5 Hz |
//!
//! A separate binary (not a hidden mode of the real ones) so that a null stage links
//! none of the estimators, the selection policy or the gateway's schedule, and the
//! production command lines carry no benchmark switches; it shares the crates that do
//! the moving (`common::bus`, `zenoh`) with them.
//!
//! Every stage counts its heap allocations ([`uavnav_deploy::bench::CountingAlloc`])
//! and answers `cmd/<node>/allocs` with them, so the bench reports allocations per
//! message of the floor itself.
//!
//! [`init_process`]: common::bus::init_process

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use common::bus::{Bus, BusArgs, NodeCounters, Qos};
use common::canaerospace::{ids, CanasId, Message, Value};
use common::keys::RawTopic;
use common::msg::{
    name, BaroSample, GnssFix, HealthState, Heartbeat, ImuBatch, ImuData, ImuSample, MagSample,
    NavFlags, NavState, NodeRole, SelectedNav, SolutionStatus, VibrationMetrics,
};
use uavnav_deploy::bench::{allocations, CountingAlloc};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[derive(Parser)]
#[command(
    name = "uavnav-null-stage",
    about = "pipeline stages that only move messages (the floor of uavnav-latency-bench)"
)]
struct Cli {
    #[command(subcommand)]
    stage: Stage,
}

#[derive(Subcommand)]
enum Stage {
    /// `ekf-worker run` without an estimator: one `nav/<ID>` per IMU sample.
    Worker {
        /// Instance id (`nav/<ID>`).
        #[arg(long)]
        id: String,
        /// Variant name written in the solutions.
        #[arg(long, default_value = "null")]
        variant: String,
        #[command(flatten)]
        bus: BusArgs,
    },
    /// `ekf-worker select` without a policy: forwards `nav/<PREFER>` to `nav/selected`.
    Select {
        /// The estimator whose solutions are forwarded.
        #[arg(long, default_value = "eskf")]
        prefer: String,
        #[command(flatten)]
        bus: BusArgs,
    },
    /// `can-gateway --candump -` without a schedule: one frame per `nav/selected`.
    Gateway {
        #[command(flatten)]
        bus: BusArgs,
    },
    /// `rs232-console --nmea 10` without the console: the same subscriptions, six lines
    /// every 100 ms on the port.
    Console {
        /// Serial device or pty to write to.
        #[arg(long)]
        port: std::path::PathBuf,
        #[command(flatten)]
        bus: BusArgs,
    },
}

/// The solution a null worker publishes for `imu`: the same type, field presence and
/// size as a real worker's, the IMU's rates and specific force passed through.
pub fn null_nav(imu: &ImuSample, id: &common::msg::Name, variant: &common::msg::Name) -> NavState {
    let (rate, accel) = match imu.data {
        ImuData::Rate {
            gyro_rad_s,
            accel_mps2,
        } => (gyro_rad_s, accel_mps2),
        ImuData::Delta {
            dtheta_rad,
            dvel_mps,
            dt_s,
        } => {
            let k = if dt_s > 0.0 { 1.0 / dt_s } else { 0.0 };
            (dtheta_rad.map(|x| x * k), dvel_mps.map(|x| x * k))
        }
    };
    NavState {
        t_us: imu.t_us,
        estimator_id: id.clone(),
        variant: variant.clone(),
        status: SolutionStatus::Valid,
        flags: NavFlags(0x1F),
        quat_nb: [1.0, 0.0, 0.0, 0.0],
        lat_deg: 50.1,
        lon_deg: 14.3,
        height_m: 350.0,
        rate_body_rad_s: rate,
        accel_body_mps2: accel,
        mag_earth_ut: Some([20.0, 0.5, 44.0]),
        mag_bias_ut: Some([0.0; 3]),
        wind_ne_mps: Some([0.0; 2]),
        ..Default::default()
    }
}

/// Answer `cmd/<node>/allocs` (and reply an error to any other verb, as the real nodes
/// do for unknown commands).
async fn serve_allocs(bus: &Bus, node: &str) -> anyhow::Result<Box<dyn Send>> {
    let allocs_key = bus.keys().cmd(node, "allocs");
    let allocs_ke = zenoh::key_expr::KeyExpr::try_from(allocs_key.clone())
        .map_err(|e| anyhow::anyhow!("key {allocs_key}: {e}"))?;
    let q = bus
        .session()
        .declare_queryable(bus.keys().cmd_all(node))
        .callback(move |q| {
            if q.key_expr().intersects(&allocs_ke) {
                let _ = common::bus::reply_json(&q, &allocs_key, &allocations());
            } else {
                let _ = common::bus::reply_error(&q, "null stage: only `allocs`");
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("queryable: {e}"))?;
    Ok(Box::new(q))
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

async fn worker(bus: Bus, id: String, variant: String) -> anyhow::Result<Vec<Box<dyn Send>>> {
    let k = bus.keys().clone();
    let mut keep: Vec<Box<dyn Send>> = Vec::new();
    let out = Arc::new(bus.publisher::<NavState>(&k.nav(&id), Qos::NAV).await?);
    let (idn, vn) = (
        name(&id).context("--id")?,
        name(&variant).context("--variant")?,
    );
    let counters = Arc::new(NodeCounters::default());
    let c = counters.clone();
    let (o, i, v) = (out.clone(), idn.clone(), vn.clone());
    let (s, _) = bus
        .subscribe::<ImuSample, _>(&k.raw(RawTopic::Imu), move |r| {
            c.msgs_in.fetch_add(1, Ordering::Relaxed);
            if o.put(&null_nav(&r.msg, &i, &v)).is_ok() {
                c.msgs_out.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await?;
    keep.push(Box::new(s));
    // A batch gives one solution, its newest sample's, as `ekf-worker run` does.
    let c = counters.clone();
    let (s, _) = bus
        .subscribe::<ImuBatch, _>(&k.raw(RawTopic::ImuBatch), move |r| {
            c.msgs_in.fetch_add(1, Ordering::Relaxed);
            if let Some(last) = r.msg.last() {
                if out.put(&null_nav(last, &idn, &vn)).is_ok() {
                    c.msgs_out.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .await?;
    keep.push(Box::new(s));
    macro_rules! drain {
        ($t:ty, $topic:expr) => {{
            let c = counters.clone();
            let (s, _) = bus
                .subscribe::<$t, _>(&k.raw($topic), move |_r| {
                    c.msgs_in.fetch_add(1, Ordering::Relaxed);
                })
                .await?;
            keep.push(Box::new(s));
        }};
    }
    drain!(GnssFix, RawTopic::Gnss);
    drain!(BaroSample, RawTopic::Baro);
    drain!(MagSample, RawTopic::Mag);
    keep.push(serve_allocs(&bus, &id).await?);
    keep.push(Box::new(bus.declare_alive(&id).await?));
    counters.set_state(HealthState::Ok);
    keep.push(Box::new(
        bus.spawn_heartbeat(
            &id,
            NodeRole::EkfWorker,
            Duration::from_millis(20),
            counters,
        )
        .await?,
    ));
    Ok(keep)
}

async fn select(bus: Bus, prefer: String) -> anyhow::Result<Vec<Box<dyn Send>>> {
    let k = bus.keys().clone();
    let mut keep: Vec<Box<dyn Send>> = Vec::new();
    let out = bus
        .publisher::<SelectedNav>(&k.nav_selected(), Qos::NAV)
        .await?;
    let counters = Arc::new(NodeCounters::default());
    let c = counters.clone();
    let k2 = k.clone();
    let (s, _) = bus
        .subscribe_filtered::<NavState, _, _>(
            &k.nav_all(),
            move |key| k2.estimator_of(key).is_some(),
            move |r| {
                c.msgs_in.fetch_add(1, Ordering::Relaxed);
                if r.msg.estimator_id.as_str() == prefer {
                    let sel = SelectedNav {
                        nav: r.msg,
                        ..Default::default()
                    };
                    if out.put(&sel).is_ok() {
                        c.msgs_out.fetch_add(1, Ordering::Relaxed);
                    }
                }
            },
        )
        .await?;
    keep.push(Box::new(s));
    let (s, _) = bus
        .subscribe::<Heartbeat, _>(&k.health_all(), |_r| {})
        .await?;
    keep.push(Box::new(s));
    keep.push(Box::new(bus.watch_alive(|_, _| {}).await?));
    keep.push(serve_allocs(&bus, "selector").await?);
    keep.push(Box::new(bus.declare_alive("selector").await?));
    counters.set_state(HealthState::Ok);
    keep.push(Box::new(
        bus.spawn_heartbeat(
            "selector",
            NodeRole::Selector,
            Duration::from_millis(50),
            counters,
        )
        .await?,
    ));
    Ok(keep)
}

/// Candump line of one CANaerospace frame 304 (body roll rate, °/s) from `nav`, into
/// `line` (cleared first); false if the value cannot be encoded.
fn gateway_line(nav: &NavState, line: &mut String, node_id: u8, code: u8) -> bool {
    let m = Message {
        id: CanasId::std(ids::BODY_ROLL_RATE),
        node_id,
        service_code: 0,
        message_code: code,
        value: Value::Float(nav.rate_body_rad_s[0].to_degrees() as f32),
    };
    let Ok(f) = m.encode() else {
        return false;
    };
    let now_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    line.clear();
    let ts = common::candump::Timestamp::from_micros(now_us);
    let _ = common::candump::write_line(line, ts, "can0", &f);
    line.push('\n');
    true
}

async fn gateway(bus: Bus) -> anyhow::Result<Vec<Box<dyn Send>>> {
    let k = bus.keys().clone();
    let mut keep: Vec<Box<dyn Send>> = Vec::new();
    let counters = Arc::new(NodeCounters::default());
    let c = counters.clone();
    let state = Mutex::new((String::with_capacity(64), 0u8));
    let (s, _) = bus
        .subscribe::<SelectedNav, _>(&k.nav_selected(), move |r| {
            c.msgs_in.fetch_add(1, Ordering::Relaxed);
            let mut g = lock(&state);
            let (line, code) = &mut *g;
            *code = code.wrapping_add(1);
            if gateway_line(&r.msg.nav, line, 1, *code) {
                let mut o = std::io::stdout().lock();
                if o.write_all(line.as_bytes()).and_then(|_| o.flush()).is_ok() {
                    c.msgs_out.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .await?;
    keep.push(Box::new(s));
    for t in [RawTopic::Gnss, RawTopic::Baro] {
        let c = counters.clone();
        let s = if t == RawTopic::Gnss {
            bus.subscribe::<GnssFix, _>(&k.raw(t), move |_| {
                c.msgs_in.fetch_add(1, Ordering::Relaxed);
            })
            .await?
            .0
        } else {
            bus.subscribe::<BaroSample, _>(&k.raw(t), move |_| {
                c.msgs_in.fetch_add(1, Ordering::Relaxed);
            })
            .await?
            .0
        };
        keep.push(Box::new(s));
    }
    keep.push(serve_allocs(&bus, "can-gateway").await?);
    keep.push(Box::new(bus.declare_alive("can-gateway").await?));
    counters.set_state(HealthState::Ok);
    keep.push(Box::new(
        bus.spawn_heartbeat(
            "can-gateway",
            NodeRole::CanGateway,
            Duration::from_millis(50),
            counters,
        )
        .await?,
    ));
    Ok(keep)
}

#[derive(Default)]
struct Latest {
    selected: Option<SelectedNav>,
    navs: [Option<NavState>; 4],
    imu: Option<ImuSample>,
    mag: Option<MagSample>,
    baro: Option<BaroSample>,
    gnss: Option<GnssFix>,
    vib: Option<VibrationMetrics>,
    beats: u64,
    alive_events: u64,
}

async fn console(
    bus: Bus,
    port: std::path::PathBuf,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<Vec<Box<dyn Send>>> {
    let k = bus.keys().clone();
    let mut keep: Vec<Box<dyn Send>> = Vec::new();
    let st = Arc::new(Mutex::new(Latest::default()));
    macro_rules! keep_latest {
        ($t:ty, $key:expr, $field:ident) => {{
            let s2 = st.clone();
            let (s, _) = bus
                .subscribe::<$t, _>(&$key, move |r| lock(&s2).$field = Some(r.msg))
                .await?;
            keep.push(Box::new(s));
        }};
    }
    keep_latest!(SelectedNav, k.nav_selected(), selected);
    keep_latest!(ImuSample, k.raw(RawTopic::Imu), imu);
    let s2 = st.clone();
    let (s, _) = bus
        .subscribe::<ImuBatch, _>(&k.raw(RawTopic::ImuBatch), move |r| {
            lock(&s2).imu = r.msg.last().copied();
        })
        .await?;
    keep.push(Box::new(s));
    keep_latest!(MagSample, k.raw(RawTopic::Mag), mag);
    keep_latest!(BaroSample, k.raw(RawTopic::Baro), baro);
    keep_latest!(GnssFix, k.raw(RawTopic::Gnss), gnss);
    keep_latest!(VibrationMetrics, k.raw(RawTopic::Vibration), vib);
    let s2 = st.clone();
    let sel = k.nav_selected();
    let (s, _) = bus
        .subscribe_filtered::<NavState, _, _>(
            &k.nav_all(),
            move |key| key != sel,
            move |r| {
                let mut g = lock(&s2);
                // A few estimators: a slot per id by its first byte (no allocation).
                let i = r.msg.estimator_id.as_bytes().first().copied().unwrap_or(0) as usize % 4;
                g.navs[i] = Some(r.msg);
            },
        )
        .await?;
    keep.push(Box::new(s));
    let s2 = st.clone();
    let (s, _) = bus
        .subscribe::<Heartbeat, _>(&k.health_all(), move |_| lock(&s2).beats += 1)
        .await?;
    keep.push(Box::new(s));
    let s2 = st.clone();
    keep.push(Box::new(
        bus.watch_alive(move |_, _| lock(&s2).alive_events += 1)
            .await?,
    ));
    keep.push(serve_allocs(&bus, "rs232-console").await?);
    keep.push(Box::new(bus.declare_alive("rs232-console").await?));
    let counters = Arc::new(NodeCounters::default());
    counters.set_state(HealthState::Ok);
    keep.push(Box::new(
        bus.spawn_heartbeat(
            "rs232-console",
            NodeRole::Rs232Console,
            Duration::from_millis(200),
            counters,
        )
        .await?,
    ));
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open(&port)
        .with_context(|| format!("opening {}", port.display()))?;
    let t = std::thread::Builder::new()
        .name("null-console".into())
        .spawn(move || {
            let mut line = String::with_capacity(512);
            let mut next = std::time::Instant::now();
            while !stop.load(Ordering::Relaxed) {
                next += Duration::from_millis(100);
                if let Some(d) = next.checked_duration_since(std::time::Instant::now()) {
                    std::thread::sleep(d);
                }
                let n = lock(&st).selected.as_ref().map(|s| s.nav.clone());
                let Some(n) = n else { continue };
                line.clear();
                use std::fmt::Write as _;
                // Six sentences of the lengths `nmea on` writes (GGA, RMC, VTG, HDT, XDR,
                // PUAVATT), from the selected solution.
                for tag in ["GNGGA", "GNRMC", "GNVTG", "HEHDT", "IIXDR", "PUAVATT"] {
                    let _ = write!(
                        line,
                        "${tag},{:.3},{:.7},{:.7},{:.2},{:.2},{:.2},{:.2}*00\r\n",
                        n.t_us as f64 / 1e6,
                        n.lat_deg,
                        n.lon_deg,
                        n.height_m,
                        n.roll_deg,
                        n.pitch_deg,
                        n.yaw_deg
                    );
                }
                let _ = f.write_all(line.as_bytes());
            }
        })?;
    struct Join(Option<std::thread::JoinHandle<()>>);
    impl Drop for Join {
        fn drop(&mut self) {
            if let Some(t) = self.0.take() {
                let _ = t.join();
            }
        }
    }
    keep.push(Box::new(Join(Some(t))));
    Ok(keep)
}

fn main() -> anyhow::Result<()> {
    common::bus::init_process();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    // The real stages' runtime: a 2-thread tokio runtime around the Zenoh session.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let stop = Arc::new(AtomicBool::new(false));
    rt.block_on(async {
        let args = match &cli.stage {
            Stage::Worker { bus, .. }
            | Stage::Select { bus, .. }
            | Stage::Gateway { bus }
            | Stage::Console { bus, .. } => bus.clone(),
        };
        let bus = Bus::open(&args)
            .await
            .context("cannot open the Zenoh session")?;
        let keep = match cli.stage {
            Stage::Worker { id, variant, .. } => worker(bus.clone(), id, variant).await?,
            Stage::Select { prefer, .. } => select(bus.clone(), prefer).await?,
            Stage::Gateway { .. } => gateway(bus.clone()).await?,
            Stage::Console { port, .. } => console(bus.clone(), port, stop.clone()).await?,
        };
        common::bus::shutdown_signal().await;
        stop.store(true, Ordering::Relaxed);
        drop(keep);
        let _ = bus.session().close().await;
        anyhow::Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn null_nav_passes_the_imu_through_and_validates() {
        use common::msg::Validate;
        let imu = ImuSample {
            t_us: 1234,
            data: ImuData::Rate {
                gyro_rad_s: [0.01, 0.0, 0.0],
                accel_mps2: [0.0, 0.0, -9.8],
            },
            temp_c: None,
            clip: Default::default(),
        };
        let n = null_nav(&imu, &name("eskf").unwrap(), &name("null").unwrap());
        assert_eq!(n.t_us, 1234);
        assert_eq!(n.rate_body_rad_s[0], 0.01);
        n.validate().unwrap();
        let mut line = String::new();
        assert!(gateway_line(&n, &mut line, 1, 7));
        let e = common::candump::parse_line(&line).unwrap();
        assert_eq!(e.frame.id, 304);
        let m = Message::decode(&e.frame).unwrap();
        let v = m.value.as_f64().unwrap();
        assert!((v - 0.01f64.to_degrees()).abs() < 1e-4, "{v}");
    }
}
