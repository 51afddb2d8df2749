//! Bad input on the bus (wrong schema version, corrupt bodies, wrong kinds, NaN values)
//! is counted and ignored by the worker and the selector, which keep running.
#![cfg(feature = "zenoh")]

mod worker_rig;

use std::time::{Duration, Instant};

use common::bus::Qos;
use common::keys::RawTopic;
use common::msg::{ImuData, ImuSample, NavState};
use common::wire;
use worker_rig::Rig;

#[test]
fn corrupt_and_wrong_version_payloads_are_counted_and_ignored() {
    let mut rig = Rig::new("badinput", 100.0);
    rig.spawn_worker("w1");
    rig.spawn("selector", &["select"]);
    rig.wait_for("worker usable", Duration::from_secs(90), || {
        rig.usable().len() == 1
    });
    let k = rig.bus.keys().clone();
    let imu = rig
        .rt
        .block_on(
            rig.bus
                .publisher::<ImuSample>(&k.raw(RawTopic::Imu), Qos::SENSOR),
        )
        .unwrap();
    let fake = rig
        .rt
        .block_on(rig.bus.publisher::<NavState>(&k.nav("w9"), Qos::NAV))
        .unwrap();
    let good = ImuSample {
        t_us: 1,
        data: ImuData::Rate {
            gyro_rad_s: [0.0; 3],
            accel_mps2: [0.0, 0.0, -9.8],
        },
        temp_c: None,
        clip: Default::default(),
    };
    let mut v2 = wire::encode(&good, 5);
    v2[2] = 2; // schema version 2
    let mut truncated = wire::encode(&good, 6);
    truncated.truncate(truncated.len() - 4);
    let mut nan = good;
    nan.data = ImuData::Rate {
        gyro_rad_s: [f64::NAN, 0.0, 0.0],
        accel_mps2: [0.0; 3],
    };
    for _ in 0..5 {
        imu.put_raw(v2.clone()).unwrap();
        imu.put_raw(truncated.clone()).unwrap();
        imu.put_raw(b"\x00garbage".to_vec()).unwrap();
        imu.put_raw(wire::encode(&NavState::default(), 1)).unwrap(); // wrong kind
        imu.put_raw(wire::encode(&nan, 7)).unwrap();
        fake.put_raw(vec![0xff; 40]).unwrap();
        fake.put_raw(v2.clone()).unwrap();
    }
    let status_key = k.cmd("w1", "status");
    rig.wait_for("rejections counted", Duration::from_secs(20), || {
        rig.query(&status_key, None)
            .and_then(|s| s["imu"]["bad_payloads"].as_u64())
            .is_some_and(|n| n >= 25)
    });
    let s = rig.query(&status_key, None).unwrap();
    eprintln!("worker status after bad input: {s}");
    assert_eq!(s["imu"]["bad_payloads"].as_u64(), Some(25));
    rig.wait_for(
        "selector counted the bad nav payloads",
        Duration::from_secs(20),
        || {
            rig.selector_status()
                .and_then(|s| s["rejected"].as_u64())
                .is_some_and(|n| n >= 10)
        },
    );
    let sel = rig.selector_status().unwrap();
    eprintln!("selector status after bad input: {sel}");
    // Unknown id w9 never became a candidate: its payloads were all refused.
    assert!(sel["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .all(|c| c["id"] != "w9"));
    // Both processes still run and the stream continues.
    let t = Instant::now();
    rig.wait_for(
        "nav/selected still flowing",
        Duration::from_secs(10),
        || rig.seen_since(t).len() > 50,
    );
    let log = std::fs::read_to_string(rig.dir.path().join("w1.log")).unwrap();
    assert!(
        log.contains("ignored payload"),
        "no log line about the bad payloads:\n{log}"
    );
}

#[test]
fn imu_batches_are_fed_sample_by_sample_and_answered_once_each() {
    // 200 Hz in batches of 10: 20 batches a second.
    let mut rig = Rig::batched("batched", 200.0, 10);
    rig.spawn_worker("w1");
    rig.spawn("selector", &["select"]);
    rig.wait_for("worker usable", Duration::from_secs(90), || {
        rig.usable().len() == 1
    });
    let status_key = rig.bus.keys().cmd("w1", "status");
    let s0 = rig.query(&status_key, None).unwrap();
    let t = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    let s1 = rig.query(&status_key, None).unwrap();
    let seen = rig.seen_since(t);
    let dt = t.elapsed().as_secs_f64();
    let n = |s: &serde_json::Value, k: &str| s["imu"][k].as_u64().unwrap();
    let samples = n(&s1, "received") - n(&s0, "received");
    let navs = s1["nav_published"].as_u64().unwrap() - s0["nav_published"].as_u64().unwrap();
    eprintln!(
        "{dt:.2} s: {samples} samples, {navs} solutions, {} selected",
        seen.len()
    );
    // Every sample reaches the estimator (the status counts samples, not messages) …
    assert!(
        samples as f64 > 150.0 * dt,
        "{samples} samples in {dt:.2} s"
    );
    assert_eq!(n(&s1, "refused"), 0, "{s1}");
    // … and each batch gives one solution, not ten.
    let per_batch = samples as f64 / navs as f64;
    assert!(
        (9.0..=11.0).contains(&per_batch),
        "{per_batch} samples per solution"
    );
    assert!(seen.len() as f64 <= 25.0 * dt, "{} selected", seen.len());
    assert!(seen.windows(2).all(|w| w[1].t_us > w[0].t_us));

    // A batch out of time order is refused and counted as a bad payload.
    let k = rig.bus.keys().clone();
    let p = rig
        .rt
        .block_on(
            rig.bus
                .publisher::<common::msg::ImuBatch>(&k.raw(RawTopic::ImuBatch), Qos::SENSOR),
        )
        .unwrap();
    let mut bad = common::msg::ImuBatch::default();
    for t_us in [10, 10] {
        bad.samples
            .push(ImuSample {
                t_us,
                data: ImuData::Rate {
                    gyro_rad_s: [0.0; 3],
                    accel_mps2: [0.0, 0.0, -9.8],
                },
                temp_c: None,
                clip: Default::default(),
            })
            .unwrap();
    }
    for seq in 0..3 {
        p.put_raw(wire::encode(&bad, seq)).unwrap();
    }
    p.put_raw(wire::encode(&common::msg::ImuBatch::default(), 3))
        .unwrap();
    rig.wait_for("bad batches counted", Duration::from_secs(20), || {
        rig.query(&status_key, None)
            .is_some_and(|s| n(&s, "bad_payloads") >= 4)
    });
    assert_eq!(n(&rig.query(&status_key, None).unwrap(), "bad_payloads"), 4);
}
