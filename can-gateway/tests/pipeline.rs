//! The whole chain with the real binaries: `sensor-publisher --source sim:circuit` (real
//! time) → two `ekf-worker run` (thesis, eskf) → `ekf-worker select` (`nav/selected`) →
//! `can-gateway` writing to an emulated slcan adapter on a pseudo-terminal (forwarded to a
//! second pseudo-terminal where python-can listens) and to a candump log.
//!
//! This test is the hub of the Zenoh session (`tcp/127.0.0.1:PORT`, multicast scouting
//! off) and records, as a subscriber of its own, every `nav/selected`, `raw/gnss` and
//! `raw/baro` sample with its arrival time. `tests/py/check_can.py pipeline` then decodes
//! the candump log and the slcan stream with python-can and cantools (the DBC) and compares
//! them with those recordings — the reference comes from another process than the
//! gateway, so a gateway that lost, reordered or misread its inputs is caught, which a
//! record written by the gateway itself would share.
//!
//! Faults during the run: the selected worker is SIGKILLed (the attitude identifiers keep
//! every 12.5 ms slot, the data stay valid), then the selector is SIGKILLed (the
//! navigation identifiers turn STALE after 100 ms, stop after 1 s, and the emergency event
//! "navigation solution lost" follows). The gateway's heartbeat and status are checked
//! along the way.
//!
//! Needs the `sensor-publisher` and `ekf-worker` binaries next to `can-gateway` in the
//! target directory (`cargo build -p sensor-publisher -p ekf-worker`) or in
//! `UAVNAV_BIN_DIR`, and python3 with python-can, cantools and pyserial. Skipped with a
//! message when either is missing, unless `UAVNAV_REQUIRE_PY` is set (CI).
#![cfg(feature = "zenoh")]

mod support;

use common::bus::{Bus, BusArgs};
use common::keys::RawTopic;
use common::msg::{
    BaroSample, GnssFix, HealthState, Heartbeat, NodeRole, SelectedNav, SolutionStatus,
};
use common::slcan::{Bitrate, Command as Slcan};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use support::{pty, relink, Adapter};
use testkit::{dump_logs, free_port, zenoh_bin, Procs};

const NODE_ID: u8 = 7;
const QNH_HPA: f64 = 1020.0;

fn required() -> bool {
    std::env::var_os("UAVNAV_REQUIRE_PY").is_some()
}

fn skip(why: &str) {
    if required() {
        panic!("{why}, but UAVNAV_REQUIRE_PY is set");
    }
    eprintln!("SKIPPED: {why} (set UAVNAV_REQUIRE_PY=1 to make this an error)");
}

fn python_available() -> bool {
    Command::new("python3")
        .args(["-c", "import can, cantools, serial"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn py_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/check_can.py")
}

/// Wall clock (Unix s) of a monotonic instant, through one reference pair taken at start —
/// the same mapping the gateway uses for its candump time stamps.
#[derive(Clone, Copy)]
struct Clock {
    inst: Instant,
    wall_s: f64,
}

impl Clock {
    fn new() -> Self {
        Self {
            inst: Instant::now(),
            wall_s: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .unwrap()
                .as_secs_f64(),
        }
    }
    fn wall(&self, t: Instant) -> f64 {
        if t >= self.inst {
            self.wall_s + (t - self.inst).as_secs_f64()
        } else {
            self.wall_s - (self.inst - t).as_secs_f64()
        }
    }
}

/// What the test's own subscribers saw.
#[derive(Default)]
struct Seen {
    /// JSON lines for the checker: {"t": unix s, "nav"|"gnss"|"baro": …}.
    lines: Vec<String>,
    /// (unix s, selected estimator id, its solution status).
    selected: Vec<(f64, String, SolutionStatus)>,
    /// (unix s, heartbeat of the gateway).
    heartbeats: Vec<(f64, Heartbeat)>,
    /// (unix s, status JSON of the gateway).
    status: Vec<(f64, serde_json::Value)>,
}

fn wait_for(
    what: &str,
    timeout: Duration,
    dir: &Path,
    procs: &mut Procs,
    mut f: impl FnMut() -> bool,
) {
    let t0 = Instant::now();
    while !f() {
        if let Some((name, st)) = procs.exited() {
            dump_logs(dir);
            panic!("{name} exited ({st}) while waiting for {what}");
        }
        if t0.elapsed() > timeout {
            dump_logs(dir);
            panic!("timed out after {timeout:?} waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn simulator_pipeline_gateway_python() {
    let t_test = Instant::now();
    let gw = PathBuf::from(env!("CARGO_BIN_EXE_can-gateway"));
    // Both must be Zenoh builds beside this test (or in UAVNAV_BIN_DIR).
    let (sp, ekf) = match (zenoh_bin("sensor-publisher"), zenoh_bin("ekf-worker")) {
        (Ok(sp), Ok(ekf)) => (sp, ekf),
        (Err(e), _) | (_, Err(e)) => {
            skip(&e);
            return;
        }
    };
    if !python_available() {
        skip("python3 with python-can, cantools and pyserial not available (pip install python-can cantools pyserial)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // UAVNAV_KEEP_DIR=1 keeps the logs, recordings and candump file for inspection.
    let keep = std::env::var_os("UAVNAV_KEEP_DIR").is_some();
    let (_guard, dpath) = if keep {
        let p = dir.keep();
        eprintln!("keeping {}", p.display());
        (None, p)
    } else {
        let p = dir.path().to_path_buf();
        (Some(dir), p)
    };
    let d = dpath.as_path();
    let clock = Clock::new();
    let vehicle = format!("canpipe{}", std::process::id());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let bus = rt
        .block_on(Bus::open(&BusArgs {
            vehicle: vehicle.clone(),
            listen: vec![hub.clone()],
            ..Default::default()
        }))
        .unwrap();
    let k = bus.keys().clone();
    let seen = Arc::new(Mutex::new(Seen::default()));
    let (s1, s2, s3, s4, s5) = (
        seen.clone(),
        seen.clone(),
        seen.clone(),
        seen.clone(),
        seen.clone(),
    );
    let mut subs = Vec::new();
    subs.push(
        rt.block_on(
            bus.subscribe::<SelectedNav, _>(&k.nav_selected(), move |r| {
                let t = clock.wall(r.at);
                let line = serde_json::json!({"t": t, "nav": r.msg.nav}).to_string();
                let mut s = s1.lock().unwrap();
                s.lines.push(line);
                s.selected.push((
                    t,
                    r.msg.nav.estimator_id.as_str().to_string(),
                    r.msg.nav.status,
                ));
            }),
        )
        .unwrap()
        .0,
    );
    subs.push(
        rt.block_on(
            bus.subscribe::<GnssFix, _>(&k.raw(RawTopic::Gnss), move |r| {
                let line = serde_json::json!({"t": clock.wall(r.at), "gnss": r.msg}).to_string();
                s2.lock().unwrap().lines.push(line);
            }),
        )
        .unwrap()
        .0,
    );
    subs.push(
        rt.block_on(
            bus.subscribe::<BaroSample, _>(&k.raw(RawTopic::Baro), move |r| {
                let line = serde_json::json!({"t": clock.wall(r.at), "baro": r.msg}).to_string();
                s3.lock().unwrap().lines.push(line);
            }),
        )
        .unwrap()
        .0,
    );
    subs.push(
        rt.block_on(
            bus.subscribe::<Heartbeat, _>(&k.health("can-gateway"), move |r| {
                s4.lock()
                    .unwrap()
                    .heartbeats
                    .push((clock.wall(r.at), r.msg));
            }),
        )
        .unwrap()
        .0,
    );
    let status_key = k.status("can-gateway");
    let status_sub = rt
        .block_on(async {
            bus.session()
                .declare_subscriber(status_key)
                .callback(move |sample| {
                    let at = clock.wall(Instant::now());
                    if let Ok(v) = serde_json::from_slice(&sample.payload().to_bytes()) {
                        s5.lock().unwrap().status.push((at, v));
                    }
                })
                .await
        })
        .unwrap();

    // The slcan adapter and python-can on the other side of it.
    let gw_pty = pty();
    let bus_pty = pty();
    let link = d.join("ttyCAN");
    relink(&link, &gw_pty.path);
    let bus_path = bus_pty.path.clone();
    let adapter = Adapter::start(gw_pty, Some(bus_pty));
    let rx_path = d.join("rx.jsonl");
    let mut listener = Command::new("python3")
        .arg(py_script())
        .args(["listen", "--slcan"])
        .arg(&bus_path)
        .arg("--out")
        .arg(&rx_path)
        .args(["--duration", "120"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3");
    {
        let so = listener.stdout.as_mut().unwrap();
        let mut ready = String::new();
        let mut b = [0u8; 1];
        while !ready.contains("ready") {
            assert!(so.read(&mut b).unwrap() > 0, "python listener exited early");
            ready.push(b[0] as char);
        }
    }

    let busargs = |v: &mut Vec<String>| {
        v.extend([
            "--vehicle".into(),
            vehicle.clone(),
            "--connect".into(),
            hub.clone(),
        ]);
    };
    let mut procs = Procs::new();
    let candump = d.join("out.log");
    let mut a: Vec<String> = vec!["--slcan".into(), link.display().to_string()];
    a.extend(["--candump".into(), candump.display().to_string()]);
    a.extend(["--node-id".into(), NODE_ID.to_string()]);
    a.extend(["--qnh-hpa".into(), QNH_HPA.to_string()]);
    a.extend(["--bitrate".into(), "1000000".into()]);
    busargs(&mut a);
    procs.spawn("can-gateway", &gw, &a, d);
    for (name, variant) in [("thesis", "thesis"), ("eskf", "eskf")] {
        let mut a: Vec<String> = ["run", "--variant", variant, "--id", name]
            .map(String::from)
            .to_vec();
        busargs(&mut a);
        procs.spawn(name, &ekf, &a, d);
    }
    let mut a = vec!["select".to_string()];
    busargs(&mut a);
    procs.spawn("selector", &ekf, &a, d);
    let mut a: Vec<String> = ["--source", "sim:circuit", "--no-truth", "--seed", "3"]
        .map(String::from)
        .to_vec();
    busargs(&mut a);
    procs.spawn("sensors", &sp, &a, d);

    let startup = Duration::from_secs(60);
    wait_for("nav/selected flowing", startup, d, &mut procs, || {
        seen.lock().unwrap().selected.len() > 200
    });
    wait_for("the gateway's heartbeat", startup, d, &mut procs, || {
        !seen.lock().unwrap().heartbeats.is_empty()
    });
    let t_flow = Instant::now();
    eprintln!("pipeline flowing after {:?}", t_flow - t_test);
    // Let the selector settle (it may move from its initial choice to a better estimator
    // after its minimum dwell time): the same estimator for 1.5 s, at least 4 s of flow.
    wait_for(
        "a settled selection",
        Duration::from_secs(30),
        d,
        &mut procs,
        || {
            let s = seen.lock().unwrap();
            let now = clock.wall(Instant::now());
            let last = &s.selected.last().unwrap().1;
            t_flow.elapsed() > Duration::from_secs(4)
                && s.selected
                    .iter()
                    .rev()
                    .take_while(|(t, _, _)| *t > now - 1.5)
                    .all(|(_, id, _)| id == last)
        },
    );
    let victim = seen.lock().unwrap().selected.last().unwrap().1.clone();
    let survivor = if victim == "eskf" { "thesis" } else { "eskf" };

    // Fault 1: SIGKILL the selected worker.
    let t_kill = clock.wall(Instant::now());
    procs.kill(&victim);
    std::thread::sleep(Duration::from_secs(4));

    // Fault 2: SIGKILL the selector: nav/selected stops.
    let t_stop = clock.wall(Instant::now());
    procs.kill("selector");
    std::thread::sleep(Duration::from_millis(2600));

    // Stop the gateway (SIGINT: it flushes its log), then the listener.
    procs.signal("can-gateway", nix::sys::signal::Signal::SIGINT);
    let st = procs.wait_exit("can-gateway", Duration::from_secs(10));
    assert!(st.success(), "gateway exit {st}");
    std::thread::sleep(Duration::from_millis(300));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(listener.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    assert!(listener.wait().unwrap().success(), "python listener failed");
    let cmds = adapter.log.lock().unwrap().commands.clone();
    assert!(
        cmds.contains(&Slcan::Bitrate(Bitrate::M1)) && cmds.contains(&Slcan::Open),
        "slcan set-up {cmds:?}"
    );
    drop(adapter);
    drop(procs);
    drop(subs);
    drop(status_sub);
    let t_run = t_test.elapsed();

    // The states file for the checker.
    let states = d.join("states.jsonl");
    let s = seen.lock().unwrap();
    {
        let mut f = std::io::BufWriter::new(std::fs::File::create(&states).unwrap());
        let meta = serde_json::json!({"meta": {
            "channel": 0, "node_id": NODE_ID, "qnh_hpa": QNH_HPA,
            "t_kill": t_kill, "t_stop": t_stop, "victim": victim, "survivor": survivor,
        }});
        writeln!(f, "{meta}").unwrap();
        for l in &s.lines {
            writeln!(f, "{l}").unwrap();
        }
        f.flush().unwrap();
    }

    // Failover on nav/selected itself: the survivor took over.
    let after: Vec<_> = s
        .selected
        .iter()
        .filter(|(t, _, _)| *t > t_kill + 0.2 && *t < t_stop)
        .collect();
    assert!(
        after.len() > 100 && after.iter().all(|(_, id, _)| id == survivor),
        "nav/selected not taken over by {survivor}"
    );
    let sel_gap = s
        .selected
        .windows(2)
        .filter(|w| w[1].0 > t_kill - 0.1 && w[0].0 < t_kill + 1.0)
        .map(|w| w[1].0 - w[0].0)
        .fold(0.0, f64::max);
    eprintln!(
        "SIGKILL {victim}: longest nav/selected gap {:.1} ms",
        sel_gap * 1e3
    );

    // The gateway's heartbeat: 20 Hz, its role, its state through the faults, counters.
    let hb = &s.heartbeats;
    let span = hb.last().unwrap().0 - hb[0].0;
    let rate = (hb.len() - 1) as f64 / span;
    eprintln!(
        "heartbeats: {} at {rate:.1} Hz; last {:?}",
        hb.len(),
        hb.last().unwrap().1
    );
    assert!((17.0..=23.0).contains(&rate), "heartbeat rate {rate:.1} Hz");
    assert!(hb
        .iter()
        .all(|(_, h)| h.role == NodeRole::CanGateway && h.node.as_str() == "can-gateway"));
    let state_in = |a: f64, b: f64| -> Vec<HealthState> {
        hb.iter()
            .filter(|(t, _)| *t >= a && *t <= b)
            .map(|(_, h)| h.state)
            .collect()
    };
    // Before the kill the gateway is Ok while the solution is Valid and Degraded while it
    // is aligning or degraded: each heartbeat matches the status of a state selected in
    // the 250 ms before it (the report reaches the heartbeat within 150 ms).
    let statuses_before = |t: f64| -> Vec<SolutionStatus> {
        s.selected
            .iter()
            .filter(|(ts, _, _)| *ts <= t && *ts > t - 0.25)
            .map(|(_, _, st)| *st)
            .collect()
    };
    let as_health = |st: SolutionStatus| match st {
        SolutionStatus::Valid => HealthState::Ok,
        _ => HealthState::Degraded,
    };
    let before_kill: Vec<_> = hb
        .iter()
        .filter(|(t, _)| *t > t_kill - 2.0 && *t < t_kill)
        .collect();
    assert!(before_kill.len() > 30);
    // Under CPU starvation the gateway may flag a held-up input stale for a moment
    // (Degraded): tolerated for at most a fifth of the heartbeats, never Failed.
    let mut mismatched = Vec::new();
    for (t, h) in &before_kill {
        let sts = statuses_before(*t);
        if !sts.iter().any(|st| as_health(*st) == h.state) {
            assert_eq!(
                h.state,
                HealthState::Degraded,
                "heartbeat at {:.3} s of the kill while the solution was {sts:?}",
                t - t_kill
            );
            mismatched.push(t - t_kill);
        }
    }
    assert!(
        mismatched.len() * 5 <= before_kill.len(),
        "heartbeat Degraded while the solution was Valid at {mismatched:?} s of the kill"
    );
    let valid_share = s
        .selected
        .iter()
        .filter(|(t, _, st)| *t > t_kill - 2.0 && *t < t_kill && *st == SolutionStatus::Valid)
        .count();
    eprintln!(
        "before the kill: {valid_share} Valid states of {} selected in 2 s; heartbeat states {:?}",
        s.selected
            .iter()
            .filter(|(t, _, _)| *t > t_kill - 2.0 && *t < t_kill)
            .count(),
        before_kill
            .iter()
            .map(|(_, h)| h.state)
            .collect::<std::collections::BTreeSet<_>>()
    );
    let around_kill = state_in(t_kill, t_stop);
    assert!(
        around_kill.iter().all(|x| *x != HealthState::Failed),
        "heartbeat around the worker kill: {around_kill:?}"
    );
    let stale = state_in(t_stop + 0.3, t_stop + 0.9);
    assert!(
        !stale.is_empty() && stale.iter().all(|x| *x == HealthState::Degraded),
        "heartbeat while the solution is stale: {stale:?}"
    );
    let lost = state_in(t_stop + 1.3, t_stop + 2.5);
    assert!(
        !lost.is_empty() && lost.iter().all(|x| *x == HealthState::Failed),
        "heartbeat after the solution timed out: {lost:?}"
    );
    assert!(hb.windows(2).all(|w| w[1].1.msgs_out >= w[0].1.msgs_out));
    let frames_logged = std::fs::read_to_string(&candump).unwrap().lines().count() as u64;
    let last = &hb.last().unwrap().1;
    assert!(
        last.msgs_out <= frames_logged && last.msgs_out + 200 >= frames_logged,
        "heartbeat frames {} vs {frames_logged} in the log",
        last.msgs_out
    );
    let l = last.link.expect("link statistics");
    // Two back ends (slcan and candump), nothing dropped, no adapter errors.
    assert!(l.frames_ok >= 2 * last.msgs_out - 100, "{l:?}");
    assert_eq!((l.lost_frames, l.checksum_errors, l.resyncs), (0, 0, 0));
    assert_eq!(last.msgs_rejected, 0);
    assert!(last.msgs_in > 1000, "{last:?}");

    // The status JSON: input states and back ends.
    let st_at = |a: f64, b: f64| -> Vec<&serde_json::Value> {
        s.status
            .iter()
            .filter(|(t, _)| *t >= a && *t <= b)
            .map(|(_, v)| v)
            .collect()
    };
    let nominal = st_at(t_kill - 1.5, t_kill);
    assert!(
        !nominal.is_empty()
            && nominal.iter().all(
                |v| ["fresh", "degraded"].contains(&v["nav"].as_str().unwrap())
                    && v["gnss"] == "fresh"
                    && v["baro"] == "fresh"
                    && v["selected"] == victim.as_str()
                    && v["backends"].as_array().unwrap().len() == 2
                    && v["backends"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .all(|b| b["up"] == true)
            ),
        "status before the kill: {nominal:?}"
    );
    let stale = st_at(t_stop + 0.2, t_stop + 0.95);
    assert!(
        !stale.is_empty()
            && stale
                .iter()
                .all(|v| v["nav"] == "stale" && v["gnss"] == "fresh"),
        "status while stale: {stale:?}"
    );
    let lost = st_at(t_stop + 1.2, t_stop + 2.6);
    assert!(
        !lost.is_empty()
            && lost
                .iter()
                .all(|v| v["nav"] == "lost" && v["nav_output_stopped"] == true),
        "status after the timeout: {lost:?}"
    );
    drop(s);

    // The independent decoder.
    let t_py = Instant::now();
    let out = Command::new("python3")
        .arg(py_script())
        .arg("pipeline")
        .arg("--states")
        .arg(&states)
        .arg("--dbc")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("uavnav.dbc"))
        .arg("--candump")
        .arg(&candump)
        .arg("--slcan-rx")
        .arg(&rx_path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
    if !out.status.success() {
        dump_logs(d);
    }
    assert!(
        out.status.success(),
        "independent decoder found differences"
    );
    assert!(text.contains("candump:") && text.contains("slcan:") && text.contains("failover:"));
    eprintln!(
        "wall time: run {:.1} s, checker {:.1} s",
        t_run.as_secs_f64(),
        t_py.elapsed().as_secs_f64()
    );
}
