//! The real `sensor-publisher` binary publishes a simulated run on Zenoh: every raw stream
//! arrives decodable and in order, the status key reports the counts, and the process
//! ends by itself when the source ends.
#![cfg(feature = "zenoh")]

mod support;

use std::process::{Command, Stdio};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::keys::RawTopic;
use common::msg::{GnssFix, ImuSample};

/// `sensor-publisher --source sim:static` for `duration` s at `imu_rate` Hz, connected to
/// `hub` as `vehicle`, publishing after `delay_ms`.
fn static_sim(hub: &str, vehicle: &str, duration: &str, imu_rate: &str, delay_ms: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sensor-publisher"));
    c.args(["--source", "sim:static", "--duration", duration])
        .args(["--imu-rate", imu_rate, "--start-delay-ms", delay_ms])
        .args(["--vehicle", vehicle, "--connect", hub])
        .stdin(Stdio::null());
    c
}

#[test]
fn publishes_a_simulated_run_and_its_status() {
    let h = support::hub("pubtest");
    let (rt, bus, hub) = (&h.rt, &h.bus, h.endpoint.clone());
    let k = bus.keys().clone();
    let imu_t = Arc::new(Mutex::new(Vec::new()));
    let t2 = imu_t.clone();
    let (_s1, imu_rej) = rt
        .block_on(
            bus.subscribe::<ImuSample, _>(&k.raw(RawTopic::Imu), move |r| {
                t2.lock().unwrap().push((r.header.seq, r.msg.t_us));
            }),
        )
        .unwrap();
    let (gnss_n, _s2) = h.count::<GnssFix>(&k.raw(RawTopic::Gnss));
    let status = Arc::new(Mutex::new(None::<serde_json::Value>));
    let s2 = status.clone();
    let _s3 = rt
        .block_on(async {
            bus.session()
                .declare_subscriber(k.status("sensors"))
                .callback(move |s| {
                    if let Ok(v) = serde_json::from_slice(&s.payload().to_bytes()) {
                        *s2.lock().unwrap() = Some(v);
                    }
                })
                .await
        })
        .unwrap();

    let t0 = Instant::now();
    support::run_to_end(static_sim(&hub, "pubtest", "4", "200", "1500").arg("--fast"));
    assert!(t0.elapsed() < Duration::from_secs(60));

    let v = imu_t.lock().unwrap().clone();
    // 4 s at 200 Hz, published as fast as possible; the subscriber was connected before
    // the start delay ended, so nothing may be missing.
    assert!(v.len() >= 800, "only {} IMU samples", v.len());
    for w in v.windows(2) {
        assert_eq!(w[1].0, w[0].0 + 1, "sequence gap");
        assert!(w[1].1 > w[0].1, "time not increasing");
    }
    assert_eq!(imu_rej.rejected(), 0);
    assert!(gnss_n.load(Ordering::Relaxed) >= 15);
    let st = status.lock().unwrap().clone().expect("no status/sensors");
    assert_eq!(st["finished"], true, "{st}");
    assert_eq!(
        st["published"]["imu"].as_u64().unwrap(),
        v.len() as u64,
        "{st}"
    );
    assert_eq!(st["source"], "sim:static");
}

#[test]
fn imu_batches_keep_every_sample_in_time_order() {
    let h = support::hub("pubbatch");
    let (rt, bus, hub) = (&h.rt, &h.bus, h.endpoint.clone());
    let k = bus.keys().clone();
    let batches = Arc::new(Mutex::new(Vec::<Vec<u64>>::new()));
    let b2 = batches.clone();
    let (_s1, rej) = rt
        .block_on(
            bus.subscribe::<common::msg::ImuBatch, _>(&k.raw(RawTopic::ImuBatch), move |r| {
                b2.lock()
                    .unwrap()
                    .push(r.msg.samples.iter().map(|s| s.t_us).collect());
            }),
        )
        .unwrap();
    let (single, _s2) = h.count::<ImuSample>(&k.raw(RawTopic::Imu));
    // GNSS fixes: each may end a batch early.
    let fixes = Arc::new(Mutex::new(Vec::<u64>::new()));
    let mut subs = Vec::new();
    macro_rules! times {
        ($t:ty, $topic:expr) => {{
            let o = fixes.clone();
            subs.push(
                rt.block_on(bus.subscribe::<$t, _>(&k.raw($topic), move |r| {
                    o.lock().unwrap().push(r.msg.t_us);
                }))
                .unwrap()
                .0,
            );
        }};
    }
    times!(GnssFix, RawTopic::Gnss);
    // An outside reader too: Python's eclipse-zenoh and the published schema file alone
    // (`examples/python/decode_nav.py`), no uavnav code.
    let py_ok = Command::new("python3")
        .args(["-c", "import zenoh"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        py_ok || std::env::var_os("UAVNAV_REQUIRE_PY").is_none(),
        "python3 with eclipse-zenoh not importable but UAVNAV_REQUIRE_PY is set"
    );
    let py = py_ok.then(|| {
        let script = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../examples/python/decode_nav.py"
        );
        Command::new("python3")
            .args([script, "--mode", "peer", "--connect", &hub])
            .args(["--key", "uavnav/pubbatch/raw/imu_batch", "--count", "3"])
            .args(["--timeout", "30"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    });
    if py.is_none() {
        eprintln!("SKIPPED the Python reader: python3 with eclipse-zenoh not available");
    }
    std::thread::sleep(Duration::from_millis(1000));
    support::run_to_end(static_sim(&hub, "pubbatch", "2", "1000", "2500").args([
        "--fast",
        "--imu-batch",
        "8",
        "--no-truth",
    ]));
    let b = batches.lock().unwrap().clone();
    let all: Vec<u64> = b.iter().flatten().copied().collect();
    let fixes = fixes.lock().unwrap().clone();
    eprintln!(
        "{} samples in {} batches, {} fixes",
        all.len(),
        b.len(),
        fixes.len()
    );
    assert_eq!(single.load(Ordering::Relaxed), 0, "samples also on raw/imu");
    assert_eq!(rej.rejected(), 0);
    assert!(all.len() >= 2000, "{} samples", all.len());
    assert!(all.windows(2).all(|w| w[1] > w[0]), "time not increasing");
    assert!(b.iter().all(|x| (1..=8).contains(&x.len())));
    // A batch is full, or sent early because a GNSS fix was due (or is the source's
    // last): at most one short batch per fix.
    let short = b[..b.len() - 1].iter().filter(|x| x.len() < 8).count();
    assert!(
        short <= fixes.len(),
        "{short} short batches, {} fixes",
        fixes.len()
    );
    if let Some(py) = py {
        let o = py.wait_with_output().unwrap();
        let (out, err) = (
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr),
        );
        assert!(o.status.success(), "decode_nav.py failed:\n{out}\n{err}");
        let lines: Vec<serde_json::Value> = out
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 3, "{out}");
        for l in &lines {
            assert_eq!(l["type"], "ImuBatch", "{l}");
            assert_eq!(
                l["encoding"],
                "application/x-uavnav-postcard;kind=ImuBatch;v=1"
            );
            // The batch Python decoded is one the Rust subscriber saw, sample for sample.
            let t: Vec<u64> = l["msg"]["samples"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| s["t_us"].as_u64().unwrap())
                .collect();
            assert!(b.contains(&t), "{t:?} not among the batches received");
            let f = &l["msg"]["samples"][0]["data"]["Rate"]["accel_mps2"];
            assert!(f[2].as_f64().unwrap() < -9.0, "{l}");
        }
    }
}
