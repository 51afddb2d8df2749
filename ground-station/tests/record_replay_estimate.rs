//! Record → replay → estimate reproduces the live estimate exactly.
//!
//! A live pipeline of real processes on a Zenoh router (this test's session, multicast
//! scouting off, every process a client of `tcp/127.0.0.1:PORT`):
//! `sensor-publisher --source sim:circuit`, `ekf-worker run --variant eskf` and
//! `ekf-worker run --variant thesis`, and `uavnav-ground record` writing every key to
//! MCAP. The raw topics of the recording are then fed, in the recorded order, to fresh
//! estimators from `ekf_worker::registry`, and after every IMU sample the offline state
//! must equal the `nav/<id>` sample the live worker published for that IMU sample —
//! compared as the postcard body of the wire envelope, i.e. bit for bit (the wire
//! carries the `f64`/`f32` fields of `NavState` unrounded, so equal bodies mean equal
//! values). The same holds for the `mcap-to-replay` path: the recording converted to
//! replay CSV v1 and read back.
//!
//! Why the order is reproducible: the worker feeds its estimator in arrival order over
//! one Zenoh link; the publisher publishes every sensor in sensor-time order from one
//! thread with one priority (real-time), so arrival order is publication order as long
//! as nothing is dropped, and the recorder (another client of the same router) sees the
//! same order. The test checks that precondition instead of assuming it: no sequence gap
//! on any raw key in the recording, the worker's own counters show no loss and no queue
//! overflow, and the recorded order is sensor-time order.
//!
//! The binaries `sensor-publisher` and `ekf-worker` must have been built into the same
//! target directory (`cargo build -p sensor-publisher -p ekf-worker`).
#![cfg(feature = "zenoh")]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::bus::{Bus, BusArgs, Mode};
use common::msg::{BaroSample, GnssFix, ImuSample, MagSample, NavState};
use common::replay::ReplayRecord;
use common::wire::{self, HEADER_LEN};
use ground_station::mcap_io::{self, Recorded};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A binary of another package in this target directory (`target/debug/deps/<test>` →
/// `target/debug/<name>`).
fn sibling_bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap();
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} is missing: build it first with `cargo build -p sensor-publisher -p ekf-worker`",
        p.display()
    );
    p
}

/// Child processes, killed (by their own pid) when the test ends.
struct Procs(Vec<(String, Child)>);

impl Procs {
    fn spawn(&mut self, name: &str, exe: &Path, args: &[&str], log_dir: &Path) {
        let log = std::fs::File::create(log_dir.join(format!("{name}.log"))).unwrap();
        let c = Command::new(exe)
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", exe.display()));
        self.0.push((name.into(), c));
    }
    fn child(&mut self, name: &str) -> &mut Child {
        &mut self.0.iter_mut().find(|(n, _)| n == name).unwrap().1
    }
    fn wait_exit(&mut self, name: &str, timeout: Duration) -> std::process::ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child(name).try_wait().unwrap() {
                return s;
            }
            assert!(t0.elapsed() < timeout, "{name} did not exit in {timeout:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    fn interrupt(&mut self, name: &str) {
        let pid = self.child(name).id().to_string();
        let ok = Command::new("kill")
            .args(["-INT", &pid])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -INT {pid} failed");
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn log_of(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(format!("{name}.log"))).unwrap_or_default()
}

/// Wait until `name`'s log contains `needle`.
fn wait_log(dir: &Path, name: &str, needle: &str, timeout: Duration) {
    let t0 = Instant::now();
    while !log_of(dir, name).contains(needle) {
        assert!(
            t0.elapsed() < timeout,
            "{name} did not log `{needle}`:\n{}",
            log_of(dir, name)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Feed `inputs` in order to a fresh `variant` estimator with id `id`; the postcard
/// body of its state after every accepted IMU sample, as the worker publishes it.
fn offline_bodies(variant: &str, id: &str, inputs: &[ReplayRecord]) -> Vec<Vec<u8>> {
    let mut est = ekf_worker::registry::create(variant, id).unwrap();
    let mut out = Vec::new();
    for r in inputs {
        match r {
            ReplayRecord::Imu(s) if est.feed_imu(s).is_ok() => {
                let mut st = est.state();
                st.estimator_id = common::msg::name(id).unwrap();
                out.push(wire::encode(&st, 0)[HEADER_LEN..].to_vec());
            }
            ReplayRecord::Gnss(g) => {
                let _ = est.feed_gnss(g);
            }
            ReplayRecord::Baro(b) => {
                let _ = est.feed_baro(b);
            }
            ReplayRecord::Mag(m) => {
                let _ = est.feed_mag(m);
            }
            // The live worker subscribes to these four raw topics only.
            _ => {}
        }
    }
    out
}

/// The raw samples of a recording in file (= reception) order, and per-key sequence
/// gaps.
fn raw_inputs(msgs: &[Recorded]) -> (Vec<ReplayRecord>, BTreeMap<String, u64>) {
    let mut recs = Vec::new();
    let mut last_seq: BTreeMap<String, u32> = BTreeMap::new();
    let mut gaps: BTreeMap<String, u64> = BTreeMap::new();
    for m in msgs {
        let Some(kind) = m.topic.strip_prefix("uavnav/ul-01/raw/") else {
            continue;
        };
        let r = match kind {
            "imu" => ReplayRecord::Imu(wire::decode::<ImuSample>(&m.data).unwrap().1),
            "gnss" => ReplayRecord::Gnss(wire::decode::<GnssFix>(&m.data).unwrap().1),
            "baro" => ReplayRecord::Baro(wire::decode::<BaroSample>(&m.data).unwrap().1),
            "mag" => ReplayRecord::Mag(wire::decode::<MagSample>(&m.data).unwrap().1),
            _ => continue,
        };
        if let Some(prev) = last_seq.insert(m.topic.clone(), m.sequence) {
            *gaps.entry(m.topic.clone()).or_default() +=
                u64::from(m.sequence.wrapping_sub(prev).wrapping_sub(1));
        }
        recs.push(r);
    }
    (recs, gaps)
}

#[test]
fn recorded_raw_topics_reproduce_the_live_estimates_bit_for_bit() {
    let t_test = Instant::now();
    let publisher = sibling_bin("sensor-publisher");
    let worker = sibling_bin("ekf-worker");
    let ground = PathBuf::from(env!("CARGO_BIN_EXE_uavnav-ground"));
    let dir = tempfile::tempdir().unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let hub = rt
        .block_on(Bus::open(&BusArgs {
            mode: Mode::Router,
            listen: vec![ep.clone()],
            ..Default::default()
        }))
        .unwrap();
    let alive = Arc::new(Mutex::new(BTreeMap::<String, bool>::new()));
    let a2 = alive.clone();
    let _watch = rt
        .block_on(hub.watch_alive(move |n, up| {
            a2.lock().unwrap().insert(n.to_string(), up);
        }))
        .unwrap();
    let client = ["--mode", "client", "--connect", ep.as_str()];
    let mut procs = Procs(Vec::new());
    let workers = [("eskf", "eskf-a"), ("thesis", "thesis-a")];
    for (variant, id) in workers {
        let mut args = vec!["run", "--variant", variant, "--id", id];
        args.extend(client);
        procs.spawn(id, &worker, &args, dir.path());
    }
    let mcap = dir.path().join("flight.mcap");
    let mcap_s = mcap.display().to_string();
    let mut args = vec!["record", "--keys", "uavnav/ul-01/**", "--out", &mcap_s];
    args.extend(client);
    procs.spawn("recorder", &ground, &args, dir.path());
    let t0 = Instant::now();
    while !workers
        .iter()
        .all(|(_, id)| alive.lock().unwrap().get(*id) == Some(&true))
    {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "workers not alive: {:?}\n{}",
            alive.lock().unwrap(),
            log_of(dir.path(), "eskf-a")
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    wait_log(
        dir.path(),
        "recorder",
        "subscribed",
        Duration::from_secs(30),
    );
    let setup_s = t_test.elapsed().as_secs_f64();

    // 40 s of the circuit flight at 5× real time; the publisher waits 1 s after opening its
    // session so that the router has routed its publications to every subscriber.
    let t_pub = Instant::now();
    let mut args = vec![
        "--source",
        "sim:circuit",
        "--duration",
        "40",
        "--speed",
        "5",
        "--no-truth",
        "--start-delay-ms",
        "1000",
    ];
    args.extend(client);
    procs.spawn("publisher", &publisher, &args, dir.path());
    let st = procs.wait_exit("publisher", Duration::from_secs(120));
    assert!(st.success(), "{}", log_of(dir.path(), "publisher"));
    let publish_s = t_pub.elapsed().as_secs_f64();
    // Let the last solutions reach the recorder, then read the workers' own counters.
    std::thread::sleep(Duration::from_millis(1500));
    let mut status = BTreeMap::new();
    for (_, id) in workers {
        let r = rt
            .block_on(hub.query_json(&hub.keys().cmd(id, "status"), None, Duration::from_secs(3)))
            .unwrap();
        let v = r.into_iter().find_map(|(_, v)| v.ok()).expect("status");
        status.insert(id, v);
    }
    procs.interrupt("recorder");
    let st = procs.wait_exit("recorder", Duration::from_secs(20));
    assert!(st.success(), "{}", log_of(dir.path(), "recorder"));

    // The recording.
    let bytes = std::fs::read(&mcap).unwrap();
    let (msgs, err) = mcap_io::read_recording(&bytes);
    assert!(err.is_none(), "{err:?}");
    let (inputs, gaps) = raw_inputs(&msgs);
    let n_imu = inputs
        .iter()
        .filter(|r| matches!(r, ReplayRecord::Imu(_)))
        .count();
    let n_gnss = inputs
        .iter()
        .filter(|r| matches!(r, ReplayRecord::Gnss(_)))
        .count();
    assert!(n_imu > 5000 && n_gnss > 100, "imu {n_imu}, gnss {n_gnss}");
    assert!(
        gaps.values().all(|g| *g == 0),
        "samples lost on the way to the recorder: {gaps:?}"
    );
    // Recorded order is sensor-time order (the precondition of the CSV path below).
    assert!(inputs.windows(2).all(|w| w[0].t_us() <= w[1].t_us()));
    // The workers saw the same stream: every IMU sample, nothing lost, nothing dropped.
    for (id, v) in &status {
        assert_eq!(v["imu"]["received"], n_imu as u64, "{id}: {v}");
        assert_eq!(v["gnss"]["received"], n_gnss as u64, "{id}: {v}");
        for k in ["imu", "gnss", "baro", "mag"] {
            assert_eq!(v[k]["lost"], 0, "{id} {k}: {v}");
        }
        assert_eq!(v["queue_overflows"], 0, "{id}: {v}");
    }

    // Replay via replay CSV v1 (`mcap-to-replay`): sorted by sensor time and read back.
    let mut csv = Vec::new();
    mcap_io::write_replay(&msgs, None, "flight.mcap", &mut csv).unwrap();
    let (from_csv, _, warnings) = common::replay::read_all(&csv[..]).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(from_csv.len(), inputs.len());

    for (variant, id) in workers {
        let live: Vec<&[u8]> = msgs
            .iter()
            .filter(|m| m.topic == format!("uavnav/ul-01/nav/{id}"))
            .map(|m| &m.data[HEADER_LEN..])
            .collect();
        // Every published solution was recorded (nav sequence numbers without gaps).
        let seqs: Vec<u32> = msgs
            .iter()
            .filter(|m| m.topic == format!("uavnav/ul-01/nav/{id}"))
            .map(|m| m.sequence)
            .collect();
        assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "{id}: nav gap");
        assert_eq!(
            status[id]["nav_published"],
            live.len() as u64,
            "{id}: published vs recorded"
        );
        let t = Instant::now();
        let offline = offline_bodies(variant, id, &inputs);
        let est_s = t.elapsed().as_secs_f64();
        assert_eq!(offline.len(), live.len(), "{id}: number of solutions");
        let first_diff = offline.iter().zip(&live).position(|(a, b)| a != b);
        if let Some(i) = first_diff {
            let a = postcard_nav(&offline[i]);
            panic!(
                "{id}: solution {i} of {} differs:\noffline {a:?}\nlive    {:?}",
                live.len(),
                postcard_nav(live[i])
            );
        }
        let via_csv = offline_bodies(variant, id, &from_csv);
        assert!(
            via_csv.len() == live.len() && via_csv.iter().zip(&live).all(|(a, b)| a == b),
            "{id}: the replay CSV path differs"
        );
        let last = postcard_nav(live[live.len() - 1]);
        assert!(
            last.status >= common::msg::SolutionStatus::Degraded,
            "{last:?}"
        );
        eprintln!(
            "{id}: {} solutions identical (offline estimate {est_s:.2} s); last {:.6} {:.6} {:.1} m",
            live.len(),
            last.lat_deg,
            last.lon_deg,
            last.height_m
        );
    }
    eprintln!(
        "set-up {setup_s:.1} s, publish {publish_s:.1} s, whole test {:.1} s; {} samples recorded ({n_imu} IMU)",
        t_test.elapsed().as_secs_f64(),
        msgs.len()
    );
}

fn postcard_nav(body: &[u8]) -> NavState {
    let mut env = wire::encode(&NavState::default(), 0)[..HEADER_LEN].to_vec();
    env.extend_from_slice(body);
    wire::decode::<NavState>(&env).unwrap().1
}
