//! `uavnav-ground`: the ground station's command-line tool.

use std::io::BufReader;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand};
use ground_station::report;

#[derive(Parser)]
#[command(name = "uavnav-ground", about = "uavnav ground station", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Write an HTML flight report from an `ekf-worker replay` output.
    Report {
        /// Navigation CSV written by `ekf-worker replay --output`.
        #[arg(long)]
        input: PathBuf,
        /// The replay CSV the navigation was computed from (reference rows, GNSS fixes).
        #[arg(long)]
        replay: Option<PathBuf>,
        /// Summary JSON written by `ekf-worker replay --summary-json`.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// MCAP recording of the flight (`record`): its `raw/vibration` metrics are plotted.
        #[arg(long)]
        recording: Option<PathBuf>,
        /// Output HTML file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Record Zenoh samples to an MCAP file (Ctrl-C stops and finishes the file).
    #[cfg(feature = "zenoh")]
    Record {
        /// Key expression to record.
        #[arg(long, default_value = "uavnav/ul-01/**")]
        keys: String,
        /// Output MCAP file.
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many seconds.
        #[arg(long)]
        duration: Option<f64>,
        #[command(flatten)]
        bus: BusOpts,
    },
    /// Publish an MCAP recording onto Zenoh with its original timing.
    #[cfg(feature = "zenoh")]
    Play {
        /// Input MCAP file.
        #[arg(long)]
        input: PathBuf,
        /// Speed factor (2 = twice as fast; 0 = as fast as possible).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        #[command(flatten)]
        bus: BusOpts,
    },
    /// Serve the live monitor web page from the bus's state (read-only unless unlocked
    /// with the command code). Connect it as a client of the ground router:
    /// `--mode client --connect tcp/127.0.0.1:7447` (deploy/zenoh/ground-client.json5).
    #[cfg(feature = "zenoh")]
    Monitor {
        /// HTTP address to serve the page on.
        #[arg(long, default_value = "127.0.0.1:8080")]
        http: String,
        #[command(flatten)]
        limits: HttpLimits,
        #[command(flatten)]
        commands: CommandOpts,
        #[command(flatten)]
        bus: BusOpts,
    },
    /// Terminal monitor: nodes, estimators, attitude, GNSS, links, live over Zenoh
    /// (read-only unless unlocked with the command code: key `u`).
    #[cfg(feature = "zenoh")]
    Tui {
        #[command(flatten)]
        commands: CommandOpts,
        #[command(flatten)]
        bus: BusOpts,
    },
    /// Serve the bus live to Foxglove over its WebSocket protocol (`foxglove.websocket.v1`):
    /// every key as JSON with its JSON Schema, plus LocationFix, PoseInFrame,
    /// FrameTransform and Log channels. In Foxglove: Open connection → Foxglove WebSocket →
    /// `ws://HOST:8765`.
    #[cfg(feature = "zenoh")]
    Foxglove {
        /// Address to serve the WebSocket on (`--listen` is the bus's own endpoint).
        #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8765")]
        ws: String,
        /// Key expression to serve (default: every key of the vehicle, `uavnav/<vehicle>/**`).
        #[arg(long)]
        keys: Option<String>,
        /// Most simultaneous clients.
        #[arg(long, default_value_t = 16)]
        max_clients: usize,
        #[command(flatten)]
        bus: BusOpts,
    },
    /// Convert a PX4 ULog file into replay CSV v1.
    UlogToReplay {
        /// Input `.ulg` file.
        #[arg(long)]
        input: PathBuf,
        /// Output replay CSV.
        #[arg(long)]
        out: PathBuf,
        /// What the `truth` rows are: `groundtruth` (the simulator's
        /// `vehicle_*_groundtruth` topics; an error if the log has none), `estimate`
        /// (PX4's onboard estimate) or `auto` (ground truth when the log has it).
        #[arg(long, default_value = "auto", value_parser = ["auto", "groundtruth", "estimate"])]
        truth: String,
    },
    /// Convert the raw sensor topics of an MCAP recording into replay CSV v1.
    McapToReplay {
        /// Input MCAP file.
        #[arg(long)]
        input: PathBuf,
        /// Output replay CSV.
        #[arg(long)]
        out: PathBuf,
        /// Key whose NavState / SelectedNav samples become `truth` rows (described as
        /// a recorded estimate, not ground truth), e.g. `uavnav/ul-01/nav/selected`.
        #[arg(long)]
        reference_key: Option<String>,
    },
}

fn read_mcap(input: &PathBuf) -> anyhow::Result<Vec<ground_station::mcap_io::Recorded>> {
    let bytes = std::fs::read(input).with_context(|| format!("cannot read {}", input.display()))?;
    let (msgs, err) = ground_station::mcap_io::read_recording(&bytes);
    if let Some(e) = err {
        eprintln!(
            "warning: {}: {e} after {} messages; using the messages before the damage",
            input.display(),
            msgs.len()
        );
    }
    if msgs.is_empty() {
        anyhow::bail!("{}: no messages", input.display());
    }
    Ok(msgs)
}

fn cmd_ulog(input: PathBuf, out: PathBuf, truth: &str) -> anyhow::Result<()> {
    use ground_station::ulog::{ImportOptions, TruthSource, TruthUsed};
    let bytes =
        std::fs::read(&input).with_context(|| format!("cannot read {}", input.display()))?;
    let truth = TruthSource::from_name(truth)
        .with_context(|| format!("--truth `{truth}`: expected auto, groundtruth or estimate"))?;
    let (imp, err) = ground_station::ulog::import_with(&bytes, &ImportOptions { truth });
    if truth == TruthSource::Groundtruth && imp.truth_used != TruthUsed::Groundtruth {
        anyhow::bail!(
            "{}: --truth groundtruth, but the log has no vehicle_*_groundtruth topic (use --truth estimate for PX4's onboard estimate)",
            input.display()
        );
    }
    if let Some(e) = &err {
        eprintln!(
            "warning: {}: {e}; using the {} records before it",
            input.display(),
            imp.records.len()
        );
    }
    if imp.records.is_empty() {
        anyhow::bail!("{}: no usable records", input.display());
    }
    let f = std::io::BufWriter::new(
        std::fs::File::create(&out).with_context(|| format!("cannot create {}", out.display()))?,
    );
    let mut w = common::replay::ReplayWriter::with_meta(f, &imp.meta)?;
    let mut refused = 0usize;
    for r in &imp.records {
        if w.write(r).is_err() {
            refused += 1;
        }
    }
    w.finish()?;
    let mut topics: Vec<_> = imp.counts.iter().collect();
    topics.sort();
    eprintln!(
        "wrote {}: {} records ({refused} refused); truth rows: {}; topics read: {:?}{}",
        out.display(),
        imp.records.len() - refused,
        match imp.truth_used {
            TruthUsed::Groundtruth => "simulator ground truth",
            TruthUsed::Estimate => "PX4 onboard estimate (not ground truth)",
            TruthUsed::None => "none",
        },
        topics,
        if imp.superseded.is_empty() {
            String::new()
        } else {
            format!(
                "; not used (a preferred topic is present): {:?}",
                imp.superseded
            )
        }
    );
    Ok(())
}

fn cmd_mcap_to_replay(
    input: PathBuf,
    out: PathBuf,
    reference_key: Option<String>,
) -> anyhow::Result<()> {
    let msgs = read_mcap(&input)?;
    let f = std::io::BufWriter::new(
        std::fs::File::create(&out).with_context(|| format!("cannot create {}", out.display()))?,
    );
    let st = ground_station::mcap_io::write_replay(
        &msgs,
        reference_key.as_deref(),
        &input.display().to_string(),
        f,
    )?;
    eprintln!(
        "wrote {}: {} records ({} samples on other keys skipped, {} undecodable)",
        out.display(),
        st.written,
        st.other_topics,
        st.undecodable
    );
    Ok(())
}

#[cfg(feature = "zenoh")]
fn stop_on_ctrl_c(rt: &tokio::runtime::Runtime) -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s = stop.clone();
    rt.spawn(async move {
        let _ = tokio::signal::ctrl_c().await;
        s.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    stop
}

#[cfg(feature = "zenoh")]
fn cmd_record(
    keys: String,
    out: PathBuf,
    duration: Option<f64>,
    bus: BusOpts,
) -> anyhow::Result<()> {
    let rt = tokio::runtime::Runtime::new()?;
    let stop = stop_on_ctrl_c(&rt);
    rt.block_on(async move {
        let b = common::bus::Bus::open(&bus.bus).await?;
        let f = std::io::BufWriter::new(
            std::fs::File::create(&out)
                .with_context(|| format!("cannot create {}", out.display()))?,
        );
        eprintln!("recording {keys} to {} (Ctrl-C to stop)", out.display());
        let (_, st) = ground_station::live::record(
            b.session(),
            &keys,
            f,
            duration.map(std::time::Duration::from_secs_f64),
            stop,
        )
        .await?;
        eprintln!("recorded {} samples ({} failed)", st.messages, st.failed);
        anyhow::Ok(())
    })
}

#[cfg(feature = "zenoh")]
fn cmd_monitor(
    http: String,
    limits: HttpLimits,
    commands: CommandOpts,
    bus: BusOpts,
) -> anyhow::Result<()> {
    use ground_station::command::{self, CommandGate};
    use ground_station::monitor::{serve_with, Limits, MonitorState};
    use std::sync::{Arc, Mutex};
    let rt = tokio::runtime::Runtime::new()?;
    let stop = stop_on_ctrl_c(&rt);
    let handle = rt.handle().clone();
    rt.block_on(async move {
        let b = Arc::new(common::bus::Bus::open(&bus.bus).await?);
        let state = Arc::new(Mutex::new(MonitorState::default()));
        let watch = Arc::new(ground_station::live::watch(&b, state.clone()).await?);
        let gate = Arc::new(Mutex::new(CommandGate::new(commands.command_code)));
        let enabled = gate.lock().map(|g| g.enabled()).unwrap_or(false);
        let timeout = std::time::Duration::from_millis(commands.command_timeout_ms);
        let (b2, g2) = (b.clone(), gate.clone());
        let dispatch: Arc<command::Dispatch> = Arc::new(move |c: &command::Command| {
            handle.block_on(command::send(&b2, &g2, c, timeout))
        });
        let (s, g3, w) = (state.clone(), gate.clone(), watch.clone());
        let limits = Limits {
            max_connections: limits.max_connections,
            max_per_ip: limits.max_per_ip,
            max_streams: limits.max_streams,
            ..Limits::default()
        };
        let srv = serve_with(
            &http,
            limits,
            move || {
                let now = std::time::Instant::now();
                let mut v = match s.lock() {
                    Ok(mut g) => {
                        g.rejected = w.rejected();
                        g.snapshot(now)
                    }
                    Err(_) => serde_json::json!({"error": "state unavailable"}),
                };
                if let Ok(g) = g3.lock() {
                    v["commands"] = g.to_json(now);
                }
                v
            },
            Some(command::routes(gate.clone(), dispatch)),
        )
        .with_context(|| format!("cannot listen on {http}"))?;
        eprintln!(
            "monitor on http://{}/ ({}; Ctrl-C to stop)",
            srv.addr,
            if enabled {
                "read-only until unlocked with the command code"
            } else {
                "read-only: no command code"
            }
        );
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
        drop(srv);
        anyhow::Ok(())
    })
}

#[cfg(feature = "zenoh")]
fn cmd_tui(commands: CommandOpts, bus: BusOpts) -> anyhow::Result<()> {
    use ground_station::command::{self, CommandGate};
    use ground_station::monitor::MonitorState;
    use ground_station::tui::{self, Action, Key, View};
    use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind};
    use std::sync::{Arc, Mutex};
    use std::time::{Duration, Instant};
    let rt = tokio::runtime::Runtime::new()?;
    let vehicle = bus.bus.vehicle.clone();
    let b = Arc::new(rt.block_on(common::bus::Bus::open(&bus.bus))?);
    let state = Arc::new(Mutex::new(MonitorState::default()));
    let watch = rt.block_on(ground_station::live::watch(&b, state.clone()))?;
    let gate = Arc::new(Mutex::new(CommandGate::new(commands.command_code)));
    let timeout = Duration::from_millis(commands.command_timeout_ms);
    let message = Arc::new(Mutex::new(String::new()));
    let mut view = View {
        vehicle,
        ..Default::default()
    };
    let mut term = ratatui::try_init().context("cannot open the terminal")?;
    let result = (|| -> anyhow::Result<()> {
        loop {
            let now = Instant::now();
            let snap = {
                let mut g = state
                    .lock()
                    .map_err(|_| anyhow::anyhow!("state poisoned"))?;
                g.rejected = watch.rejected();
                g.snapshot(now)
            };
            let gj = gate
                .lock()
                .map_err(|_| anyhow::anyhow!("gate poisoned"))?
                .to_json(now);
            if let Ok(m) = message.lock() {
                view.message = m.clone();
            }
            term.draw(|f| tui::draw(f, &snap, &gj, &view))?;
            if !event::poll(Duration::from_millis(250))? {
                continue;
            }
            let Event::Key(k) = event::read()? else {
                continue;
            };
            if k.kind != KeyEventKind::Press {
                continue;
            }
            let key = match k.code {
                KeyCode::Char(c) => Key::Char(c),
                KeyCode::Enter => Key::Enter,
                KeyCode::Esc => Key::Esc,
                KeyCode::Backspace => Key::Backspace,
                KeyCode::Up => Key::Up,
                KeyCode::Down => Key::Down,
                _ => continue,
            };
            let set = |m: String| {
                if let Ok(mut g) = message.lock() {
                    *g = m;
                }
            };
            match view.on_key(key, &tui::estimator_ids(&snap)) {
                Action::None => {}
                Action::Quit => return Ok(()),
                Action::Lock => {
                    if let Ok(mut g) = gate.lock() {
                        g.lock();
                    }
                    set("commands locked".into());
                }
                Action::Unlock(code) => {
                    let r = gate
                        .lock()
                        .map_err(|_| anyhow::anyhow!("gate poisoned"))?
                        .unlock(&code, Instant::now());
                    set(match r {
                        Ok(()) => "commands unlocked".into(),
                        Err(e) => e.to_string(),
                    });
                }
                Action::Send(cmd) => {
                    set(format!("{} …", cmd.describe()));
                    let (b, g, m) = (b.clone(), gate.clone(), message.clone());
                    rt.spawn(async move {
                        let r = command::send(&b, &g, &cmd, timeout).await;
                        if let Ok(mut mm) = m.lock() {
                            *mm = match r {
                                Ok(v) => format!("{}: {v}", cmd.describe()),
                                Err(e) => format!("{}: {e}", cmd.describe()),
                            };
                        }
                    });
                }
            }
        }
    })();
    ratatui::restore();
    result
}

#[cfg(feature = "zenoh")]
fn cmd_play(input: PathBuf, speed: f64, bus: BusOpts) -> anyhow::Result<()> {
    let mut msgs = read_mcap(&input)?;
    msgs.sort_by_key(|m| m.log_time_ns);
    let rt = tokio::runtime::Runtime::new()?;
    let stop = stop_on_ctrl_c(&rt);
    rt.block_on(async move {
        let b = common::bus::Bus::open(&bus.bus).await?;
        let span = (msgs.last().map_or(0, |m| m.log_time_ns) - msgs[0].log_time_ns) as f64 / 1e9;
        eprintln!(
            "playing {} samples over {span:.1} s at speed {speed}",
            msgs.len()
        );
        let n = ground_station::live::play(b.session(), &msgs, speed, stop).await?;
        eprintln!("published {n} samples");
        anyhow::Ok(())
    })
}

#[derive(clap::Args)]
#[cfg(feature = "zenoh")]
struct HttpLimits {
    /// Open HTTP connections in all (more are closed at once).
    #[arg(long, default_value_t = 512)]
    max_connections: usize,
    /// Open HTTP connections from one client address.
    #[arg(long, default_value_t = 128)]
    max_per_ip: usize,
    /// Live event streams (pages beyond fall back to polling).
    #[arg(long, default_value_t = 64)]
    max_streams: usize,
}

#[derive(clap::Args)]
#[cfg(feature = "zenoh")]
struct CommandOpts {
    /// Code that unlocks the commands (estimator selection, worker reset); without it the
    /// monitor stays read-only. Prefer the environment variable (not shown by `ps`).
    #[arg(long, env = "UAVNAV_COMMAND_CODE", hide_env_values = true)]
    command_code: Option<String>,
    /// Reply timeout of a command, ms.
    #[arg(long, default_value_t = 2000)]
    command_timeout_ms: u64,
}

#[cfg(feature = "zenoh")]
fn cmd_foxglove(
    listen: String,
    keys: Option<String>,
    max_clients: usize,
    bus: BusOpts,
) -> anyhow::Result<()> {
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let b = common::bus::Bus::open(&bus.bus).await?;
        let keys = keys.unwrap_or_else(|| format!("uavnav/{}/**", b.keys().vehicle()));
        let opts = ground_station::foxglove::Options {
            max_clients,
            ..Default::default()
        };
        let srv = ground_station::foxglove::serve(b.session(), &keys, &listen, opts).await?;
        eprintln!(
            "foxglove websocket on ws://{} serving {keys} (Ctrl-C to stop)",
            srv.addr
        );
        common::bus::shutdown_signal().await;
        let st = &srv.stats;
        let n = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
        eprintln!(
            "served {} samples as {} messages ({} untranslatable, {} lost by slow clients, {} connections refused)",
            n(&st.samples),
            n(&st.sent),
            n(&st.untranslatable),
            n(&st.lagged),
            n(&st.refused)
        );
        drop(srv);
        let _ = b.session().close().await;
        anyhow::Ok(())
    })
}

#[derive(clap::Args)]
#[cfg(feature = "zenoh")]
struct BusOpts {
    #[command(flatten)]
    bus: common::bus::BusArgs,
}

fn open(p: &PathBuf) -> anyhow::Result<BufReader<std::fs::File>> {
    Ok(BufReader::new(
        std::fs::File::open(p).with_context(|| format!("cannot open {}", p.display()))?,
    ))
}

fn cmd_report(
    input: PathBuf,
    replay: Option<PathBuf>,
    summary: Option<PathBuf>,
    recording: Option<PathBuf>,
    out: PathBuf,
) -> anyhow::Result<()> {
    let t = Instant::now();
    let mut problems = Vec::new();
    let vibration = match &recording {
        Some(p) => {
            let bytes = std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?;
            let (msgs, err) = ground_station::mcap_io::read_recording(&bytes);
            if let Some(e) = err {
                let m = format!(
                    "{}: {e} after {} messages; using the messages before the damage",
                    p.display(),
                    msgs.len()
                );
                eprintln!("warning: {m}");
                problems.push(m);
            }
            let (v, bad) = ground_station::mcap_io::vibration(&msgs);
            if bad > 0 {
                problems.push(format!(
                    "{}: {bad} raw/vibration samples did not decode",
                    p.display()
                ));
            }
            if v.is_empty() {
                eprintln!("note: {} has no raw/vibration samples", p.display());
            }
            v
        }
        None => Vec::new(),
    };
    let name = input.display().to_string();
    let (nav, e) = report::NavTable::read(open(&input)?, &name);
    if let Some(e) = e {
        eprintln!("warning: {e}; using the {} rows before it", nav.rows.len());
        problems.push(e.to_string());
    }
    if nav.rows.is_empty() {
        anyhow::bail!("{name}: no navigation rows to report");
    }
    let reference = match &replay {
        Some(p) => {
            let (r, e) = report::Reference::read(open(p)?, &p.display().to_string());
            if let Some(e) = e {
                eprintln!(
                    "warning: {e}; using the {} reference rows before it",
                    r.rows.len()
                );
                problems.push(e.to_string());
            }
            Some(r)
        }
        None => None,
    };
    let summary = match &summary {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            match report::read_summary(&text, &p.display().to_string()) {
                Ok(v) => Some(v),
                Err(e) => {
                    eprintln!("warning: {e}; summary not used");
                    problems.push(e.to_string());
                    None
                }
            }
        }
        None => None,
    };
    let html = report::render(&report::ReportInput {
        nav,
        nav_file: input
            .file_name()
            .map_or(name.clone(), |f| f.to_string_lossy().into_owned()),
        reference,
        summary,
        problems,
        vibration,
    });
    std::fs::write(&out, &html).with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!(
        "wrote {} ({} kB) in {:.2} s",
        out.display(),
        html.len() / 1024,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    // Zenoh's runtime layout before any thread exists (`common::bus::init_process`).
    #[cfg(feature = "zenoh")]
    common::bus::init_process();
    let cli = Cli::parse();
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    #[cfg(feature = "zenoh")]
    let on_screen = !matches!(cli.cmd, Cmd::Tui { .. });
    #[cfg(not(feature = "zenoh"))]
    let on_screen = true;
    if on_screen {
        tracing_subscriber::fmt()
            .with_writer(std::io::stderr)
            .with_env_filter(filter)
            .init();
    }
    // The terminal monitor owns the screen: no log lines on it.
    match cli.cmd {
        Cmd::Report {
            input,
            replay,
            summary,
            recording,
            out,
        } => cmd_report(input, replay, summary, recording, out),
        #[cfg(feature = "zenoh")]
        Cmd::Record {
            keys,
            out,
            duration,
            bus,
        } => cmd_record(keys, out, duration, bus),
        #[cfg(feature = "zenoh")]
        Cmd::Play { input, speed, bus } => cmd_play(input, speed, bus),
        #[cfg(feature = "zenoh")]
        Cmd::Monitor {
            http,
            limits,
            commands,
            bus,
        } => cmd_monitor(http, limits, commands, bus),
        #[cfg(feature = "zenoh")]
        Cmd::Tui { commands, bus } => cmd_tui(commands, bus),
        #[cfg(feature = "zenoh")]
        Cmd::Foxglove {
            ws: listen,
            keys,
            max_clients,
            bus,
        } => cmd_foxglove(listen, keys, max_clients, bus),
        Cmd::UlogToReplay { input, out, truth } => cmd_ulog(input, out, &truth),
        Cmd::McapToReplay {
            input,
            out,
            reference_key,
        } => cmd_mcap_to_replay(input, out, reference_key),
    }
}

#[cfg(test)]
mod cli_tests {
    /// clap's own consistency checks (unique names, valid defaults) over every
    /// subcommand: a clash such as the bus's `--listen` inside a subcommand that had its
    /// own `--listen` panics only when that subcommand is parsed.
    #[test]
    fn command_line_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
