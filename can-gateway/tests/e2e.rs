//! End-to-end tests over pseudo-terminals: the gateway's slcan back end talks to an
//! emulated adapter (acknowledges commands, forwards frames to a second pseudo-terminal
//! where python-can listens, can inject garbage and be unplugged), and writes a candump
//! log; an independent Python decoder (python-can + cantools + the DBC) checks both.

mod support;

use can_gateway::backend::{Backend, CandumpBackend, SlcanBackend, SlcanOptions};
use can_gateway::run::{Input, Runner};
use can_gateway::{Config, Gateway};
use common::canaerospace::{Message, NodeService};
use common::msg::{
    name, BaroSample, FixType, GnssFix, NavFlags, NavSigma, NavState, SolutionStatus, UtcTime,
};
use common::slcan::{self, Bitrate, Command};
use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command as Proc, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};
use support::{pty, relink, Adapter};

const FLAGS: u32 = NavFlags::ATTITUDE_VALID
    | NavFlags::HEADING_VALID
    | NavFlags::VELOCITY_VALID
    | NavFlags::POSITION_VALID
    | NavFlags::HEIGHT_VALID
    | NavFlags::ALIGNED
    | NavFlags::MAG_FUSED;

fn nav(k: u32) -> NavState {
    let x = k as f64 * 0.02;
    NavState {
        t_us: k as u64 * 20_000,
        estimator_id: name("eskf-a").unwrap(),
        variant: name("eskf").unwrap(),
        status: SolutionStatus::Valid,
        flags: NavFlags(FLAGS),
        quat_nb: [1.0, 0.0, 0.0, 0.0],
        roll_deg: 20.0 * x.sin(),
        pitch_deg: 5.0 * x.cos(),
        yaw_deg: (350.0 + 7.0 * k as f64) % 360.0,
        vel_ned_mps: [20.0 * x.cos(), 20.0 * x.sin(), -1.5 + 0.01 * k as f64],
        vel_body_mps: [25.0 + 0.1 * x, 0.5 * x.sin(), 0.25 * x.cos()],
        lat_deg: 48.137_154_321 + 1e-6 * k as f64,
        lon_deg: 11.575_490_123 - 1e-6 * k as f64,
        height_m: 520.25 + 0.1 * k as f64,
        rate_body_rad_s: [0.1 * x.sin(), -0.05 * x.cos(), 0.02 * x],
        accel_body_mps2: [0.5 * x.sin(), -0.2, -9.80665 + 0.3 * x.cos()],
        mag_earth_ut: Some([21.0, 1.5, 43.0]),
        sigma: NavSigma {
            pos_ned_m: [1.5, 1.25, 2.5 + 0.01 * k as f64],
            vel_ned_mps: [0.1; 3],
            att_rad: [0.01; 3],
            ..Default::default()
        },
        ..Default::default()
    }
}

fn gnss(k: u32) -> GnssFix {
    GnssFix {
        t_us: k as u64 * 200_000,
        utc: Some(UtcTime {
            year: 2026,
            month: 12,
            day: 12,
            hour: 1,
            minute: 30,
            second: (k / 5 % 60) as u8,
            nanos: 0,
        }),
        fix: FixType::Fix3D,
        num_sv: 12,
        lat_deg: 48.137_154_987_654 + 1e-6 * k as f64,
        lon_deg: 11.575_490_555_5,
        height_ellipsoid_m: 521.5 + 0.2 * k as f64,
        height_msl_m: Some(474.0),
        vel_n_mps: Some(19.0),
        vel_e_mps: Some(3.0),
        vel_d_mps: Some(0.5),
        ground_speed_mps: Some(19.235 + 0.01 * k as f64),
        course_deg: Some(8.97 + k as f64),
        hacc_m: Some(1.8),
        vacc_m: Some(2.9),
        sacc_mps: Some(0.2),
        hdop: Some(0.9),
        vdop: Some(1.2),
        pdop: Some(1.5),
    }
}

fn baro(k: u32) -> BaroSample {
    BaroSample {
        t_us: k as u64 * 40_000,
        pressure_pa: 95_000.0 + 3.0 * k as f64,
        temp_c: Some(15.0),
    }
}

fn python_available() -> bool {
    Proc::new("python3")
        .args(["-c", "import can, cantools, serial"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn py_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/check_can.py")
}

/// Feed states for `dur` in real time; writes them (with gateway arrival times) to
/// `states` and returns when done (the sender is dropped so the runner stops).
fn feeder(
    tx: mpsc::Sender<(Input, Instant)>,
    epoch: Instant,
    dur: Duration,
    states: PathBuf,
    meta: String,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut out = std::io::BufWriter::new(File::create(states).unwrap());
        writeln!(out, "{meta}").unwrap();
        let mut k = 0u32;
        let mut next = epoch + Duration::from_millis(5);
        while next < epoch + dur {
            if let Some(d) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
            let at = Instant::now();
            let at_us = at.duration_since(epoch).as_micros() as u64;
            let n = nav(k);
            writeln!(out, "{}", serde_json::json!({"at_us": at_us, "nav": n})).unwrap();
            tx.send((Input::Nav(n), at)).unwrap();
            if k % 10 == 0 {
                let g = gnss(k / 10);
                writeln!(out, "{}", serde_json::json!({"at_us": at_us, "gnss": g})).unwrap();
                tx.send((Input::Gnss(g), at)).unwrap();
            }
            if k % 2 == 0 {
                let b = baro(k / 2);
                writeln!(out, "{}", serde_json::json!({"at_us": at_us, "baro": b})).unwrap();
                tx.send((Input::Baro(b), at)).unwrap();
            }
            k += 1;
            next += Duration::from_millis(20);
        }
        out.flush().unwrap();
    })
}

/// The two tests are timing-sensitive (real-time gateway, 12.5 ms slots, 100 ms stale
/// time): run them one at a time rather than competing for the cores.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn python_decodes_slcan_and_candump() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    if !python_available() {
        if std::env::var_os("UAVNAV_REQUIRE_PY").is_some() {
            panic!("python-can/cantools/pyserial not importable but UAVNAV_REQUIRE_PY is set");
        }
        eprintln!("SKIPPED: python3 with python-can and cantools not available (pip install python-can cantools pyserial); set UAVNAV_REQUIRE_PY=1 to make this an error");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let gw_pty = pty();
    let bus_pty = pty();
    let link = dir.path().join("ttyGW");
    relink(&link, &gw_pty.path);
    let bus_path = bus_pty.path.clone();
    let adapter = Adapter::start(gw_pty, Some(bus_pty));
    let rx_path = dir.path().join("rx.jsonl");
    let run_s = 3.0;
    let mut listener = Proc::new("python3")
        .arg(py_script())
        .args(["listen", "--slcan"])
        .arg(&bus_path)
        .arg("--out")
        .arg(&rx_path)
        .args(["--duration", &format!("{}", run_s + 2.0)])
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3");
    // Wait for "ready".
    let mut ready = String::new();
    {
        let so = listener.stdout.as_mut().unwrap();
        let mut b = [0u8; 1];
        while !ready.contains("ready") {
            if so.read(&mut b).unwrap() == 0 {
                panic!("listener exited early");
            }
            ready.push(b[0] as char);
        }
    }
    let cfg = Config {
        node_id: 7,
        qnh_hpa: Some(1020.0),
        ..Default::default()
    };
    let epoch = Instant::now();
    let log = dir.path().join("out.log");
    let cd = CandumpBackend::create(&log, "can0", 0).unwrap();
    let meta = serde_json::json!({"meta": {"channel": 0, "node_id": 7, "qnh_hpa": 1020.0,
        "candump_epoch_us": cd.epoch_us()}})
    .to_string();
    let sl = SlcanBackend::new(SlcanOptions::new(&link, Bitrate::M1));
    let backends: Vec<Box<dyn Backend>> = vec![Box::new(sl), Box::new(cd)];
    let mut runner = Runner::new(Gateway::new(cfg, 0).unwrap(), backends, epoch);
    let (tx, rx) = mpsc::channel();
    let states = dir.path().join("states.jsonl");
    let f = feeder(
        tx,
        epoch,
        Duration::from_secs_f64(run_s),
        states.clone(),
        meta,
    );
    runner.run(rx, Arc::new(AtomicBool::new(false)));
    f.join().unwrap();
    let st: Vec<_> = runner.backends.iter().map(|b| b.stats()).collect();
    drop(runner);
    assert!(listener.wait().unwrap().success(), "listener failed");
    let cmds = adapter.log.lock().unwrap().commands.clone();
    assert!(cmds.contains(&Command::Bitrate(Bitrate::M1)) && cmds.contains(&Command::Open));
    drop(adapter);
    eprintln!("backend stats: {st:?}");
    let out = Proc::new("python3")
        .arg(py_script())
        .arg("check")
        .arg("--states")
        .arg(&states)
        .arg("--dbc")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("uavnav.dbc"))
        .arg("--candump")
        .arg(&log)
        .arg("--slcan-rx")
        .arg(&rx_path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success(),
        "independent decoder found differences"
    );
    assert!(text.contains("candump:") && text.contains("slcan:"));
}

#[test]
fn slcan_garbage_unplug_replug_and_node_service() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let p = pty();
    let link = dir.path().join("ttyGW");
    relink(&link, &p.path);
    let adapter = Adapter::start(p, None);
    let epoch = Instant::now();
    let cfg = Config {
        node_id: 5,
        ..Default::default()
    };
    let sl = SlcanBackend::new(SlcanOptions::new(&link, Bitrate::K500));
    let mut runner = Runner::new(Gateway::new(cfg, 0).unwrap(), vec![Box::new(sl)], epoch);
    let mut k = 0;
    let mut drive = |runner: &mut Runner, dur: Duration| {
        let end = Instant::now() + dur;
        let mut next_nav = Instant::now();
        while Instant::now() < end {
            let now = Instant::now();
            if now >= next_nav {
                runner.input(Input::Nav(nav(k)), now);
                k += 1;
                next_nav += Duration::from_millis(20);
            }
            runner.step(now);
            std::thread::sleep(runner.idle(Instant::now()).min(Duration::from_millis(1)));
        }
    };
    drive(&mut runner, Duration::from_millis(500));
    let n0 = adapter.log.lock().unwrap().frames.len();
    assert!(n0 > 30, "frames before faults: {n0}");
    // Garbage and error bells from the adapter, then an IDS request from the bus.
    let mut ids = [0u8; slcan::MAX_LINE];
    let req = NodeService::IdsRequest { node_id: 5 }
        .to_message(0)
        .unwrap()
        .encode()
        .unwrap();
    let n = slcan::encode_frame(&req, &mut ids);
    {
        let mut inj = adapter.inject.lock().unwrap();
        inj.extend_from_slice(b"\x07\x07xyz\rt12\rT1\r\xff\xfe\x00zzzz\r");
        inj.extend_from_slice(&[b'7'; 100]);
        inj.extend_from_slice(b"\r");
        inj.extend_from_slice(&ids[..n]);
    }
    drive(&mut runner, Duration::from_millis(300));
    let resp = adapter
        .log
        .lock()
        .unwrap()
        .frames
        .iter()
        .find(|(_, f)| f.id == 129)
        .map(|(_, f)| *f)
        .expect("IDS response on 129");
    let m = Message::decode(&resp).unwrap();
    assert!(matches!(
        NodeService::from_message(&m).unwrap().1,
        NodeService::IdsResponse { node_id: 5, .. }
    ));
    let before_unplug = adapter.log.lock().unwrap().frames.len();
    // Unplug: the pty disappears for 800 ms.
    let old = adapter.gw.lock().unwrap().take();
    drop(old);
    let _ = std::fs::remove_file(&link);
    drive(&mut runner, Duration::from_millis(800));
    assert_eq!(adapter.log.lock().unwrap().frames.len(), before_unplug);
    let unplugged = runner.backends[0].stats();
    eprintln!("while unplugged: {unplugged:?}");
    // The gateway's health says so: the only back end is down.
    let h = runner.health(Instant::now());
    assert!(!h.backends[0].up && h.frames_dropped > 0, "{h:?}");
    assert_eq!(h.state, common::msg::HealthState::Failed);
    // Re-plug: a new pty behind the same path.
    let p2 = pty();
    relink(&link, &p2.path);
    *adapter.gw.lock().unwrap() = Some(p2);
    let t_replug = Instant::now();
    drive(&mut runner, Duration::from_millis(1500));
    let log = adapter.log.lock().unwrap();
    let after: Vec<_> = log.frames.iter().filter(|(t, _)| *t > t_replug).collect();
    assert!(after.len() > 50, "frames after re-plug: {}", after.len());
    let first_after = after[0].0.duration_since(t_replug);
    assert!(
        first_after < Duration::from_millis(700),
        "re-open took {first_after:?}"
    );
    let opens = log.commands.iter().filter(|c| **c == Command::Open).count();
    assert!(opens >= 2, "re-open sends O again: {:?}", log.commands);
    // Message codes per id keep counting (frames lost while unplugged are skipped codes).
    let codes: Vec<u8> = after
        .iter()
        .filter(|(_, f)| f.id == 311)
        .map(|(_, f)| f.data[3])
        .collect();
    assert!(codes.windows(2).all(|w| w[1] == w[0].wrapping_add(1)));
    let h = runner.health(Instant::now());
    assert!(h.backends[0].up, "re-plugged adapter reported up");
    assert!(h.bus_errors >= 5, "garbage and error bells counted: {h:?}");
    let st = runner.backends[0].stats();
    eprintln!("slcan stats {st:?}, gateway {:?}", runner.gw.stats);
    assert!(st.opens >= 2);
    assert!(st.garbage >= 3, "garbage lines counted: {st:?}");
    assert!(st.adapter_errors >= 2);
    assert!(st.dropped > 0);
}
