//! Record → replay → estimate reproduces the live estimate exactly.
//!
//! A live pipeline of real processes on a Zenoh router (this test's session, multicast
//! scouting off, every process a client of `tcp/127.0.0.1:PORT`):
//! `sensor-publisher --source sim:circuit`, `ekf-worker run --variant eskf` and
//! `ekf-worker run --variant thesis` (50 solutions per second), and
//! `uavnav-ground record` writing every key to MCAP. The raw topics of the recording are
//! then fed, in the recorded (reception) order, to fresh estimators from
//! `ekf_worker::registry`, and every live `nav/<id>` sample must equal the offline state
//! after the IMU sample of the same time — compared as the postcard body of the wire
//! envelope, i.e. bit for bit (the wire carries the `f64`/`f32` fields of `NavState`
//! unrounded, so equal bodies mean equal values).
//!
//! Why reception order: the worker feeds its estimator in arrival order; the publisher
//! publishes from one thread with one priority, so every subscriber of the router
//! receives the same order — which is *not* sensor-time order (a GNSS fix is published
//! after later-stamped IMU samples). The replay CSV path (`mcap-to-replay`, sorted by
//! sensor time) is therefore checked only up to the first sample that arrived out of
//! time order.
//!
//! Losses: real-time samples are dropped, not delayed, when a subscriber falls behind (a
//! loaded machine). A sample the recorder missed (a sequence gap in the recording) ends
//! the comparison there. A sample a worker lost (its own counters say so) makes the live
//! run differ from then on; the test then locates that sample in the recording (the
//! sample whose omission makes the agreement continue) and goes on. Without any
//! loss, every live solution must be identical.
//!
//! The binaries `sensor-publisher` and `ekf-worker` must have been built into the same
//! target directory (`cargo build -p sensor-publisher -p ekf-worker`), or be in
//! `UAVNAV_BIN_DIR`.
#![cfg(feature = "zenoh")]

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::bus::{Bus, BusArgs, Mode};
use common::msg::{BaroSample, GnssFix, ImuSample, MagSample, NavState};
use common::replay::ReplayRecord;
use common::wire::{self, HEADER_LEN};
use ground_station::mcap_io::{self, Recorded};
use testkit::{free_port, log_of, wait_log, zenoh_bin, Procs, Signal};

/// Feed `inputs` in order to a fresh `variant` estimator with id `id`; the postcard
/// body of its state after every accepted IMU sample (as the worker publishes it), by
/// the IMU sample's time.
fn offline_bodies(variant: &str, id: &str, inputs: &[ReplayRecord]) -> BTreeMap<u64, Vec<u8>> {
    let mut est = ekf_worker::registry::create(variant, id).unwrap();
    let mut out = BTreeMap::new();
    for r in inputs {
        match r {
            ReplayRecord::Imu(s) if est.feed_imu(s).is_ok() => {
                let mut st = est.state();
                st.estimator_id = common::msg::name(id).unwrap();
                out.insert(s.t_us, wire::encode(&st, 0)[HEADER_LEN..].to_vec());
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

/// The raw samples of a recording in file (= reception) order, the index of the first
/// sample that follows a sequence gap (a sample the recorder missed), and the gaps per key.
fn raw_inputs(msgs: &[Recorded]) -> (Vec<ReplayRecord>, Option<usize>, BTreeMap<String, u64>) {
    let mut recs = Vec::new();
    let mut first_gap = None;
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
            let g = u64::from(m.sequence.wrapping_sub(prev).wrapping_sub(1));
            if g > 0 && first_gap.is_none() {
                first_gap = Some(recs.len());
            }
            *gaps.entry(m.topic.clone()).or_default() += g;
        }
        recs.push(r);
    }
    (recs, first_gap, gaps)
}

/// Minimum live solutions compared per estimator for a run to count (2 s at 50 Hz).
const MIN_COMPARED: usize = 100;

#[test]
fn recorded_raw_topics_reproduce_the_live_estimates_bit_for_bit() {
    // A difference not explained by a loss fails at once (inside `attempt`); a run in
    // which losses (a loaded machine) leave too little to compare is repeated.
    let mut why = Vec::new();
    for n in 1..=3 {
        match attempt() {
            Ok(()) => return,
            Err(e) => {
                eprintln!("run {n}: too little comparable: {e}");
                why.push(e);
            }
        }
    }
    panic!("three runs lost too many samples to compare: {why:?}");
}

fn attempt() -> Result<(), String> {
    let t_test = Instant::now();
    let publisher = zenoh_bin("sensor-publisher").unwrap_or_else(|e| panic!("{e}"));
    let worker = zenoh_bin("ekf-worker").unwrap_or_else(|e| panic!("{e}"));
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
    let mut procs = Procs::new();
    let workers = [("eskf", "eskf-a"), ("thesis", "thesis-a")];
    for (variant, id) in workers {
        // 50 solutions per second of sensor time (fewer messages for the recorder).
        let mut args = vec!["run", "--variant", variant, "--id", id, "--rate", "50"];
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

    // 20 s of the circuit flight in real time; the publisher waits 1 s after opening its
    // session so that the router has routed its publications to every subscriber.
    let t_pub = Instant::now();
    let mut args = vec![
        "--source",
        "sim:circuit",
        "--duration",
        "20",
        "--speed",
        "1",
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
    procs.signal("recorder", Signal::SIGINT);
    let st = procs.wait_exit("recorder", Duration::from_secs(20));
    assert!(st.success(), "{}", log_of(dir.path(), "recorder"));

    // The recording.
    let bytes = std::fs::read(&mcap).unwrap();
    let (msgs, err) = mcap_io::read_recording(&bytes);
    assert!(err.is_none(), "{err:?}");
    let (inputs, first_gap, gaps) = raw_inputs(&msgs);
    let count =
        |recs: &[ReplayRecord], f: fn(&ReplayRecord) -> bool| recs.iter().filter(|r| f(r)).count();
    let n_imu = count(&inputs, |r| matches!(r, ReplayRecord::Imu(_)));
    let n_gnss = count(&inputs, |r| matches!(r, ReplayRecord::Gnss(_)));
    assert!(n_imu > 3000 && n_gnss > 80, "imu {n_imu}, gnss {n_gnss}");
    let behind: Vec<(usize, String)> = inputs
        .windows(2)
        .enumerate()
        .filter(|(_, w)| w[1].t_us() < w[0].t_us())
        .map(|(i, w)| {
            (
                i + 1,
                format!(
                    "{:?} {} after {}",
                    std::mem::discriminant(&w[1]),
                    w[1].t_us(),
                    w[0].t_us()
                ),
            )
        })
        .collect();
    eprintln!(
        "{} samples arrived after a later-stamped one; first: {:?}",
        behind.len(),
        behind.iter().take(5).collect::<Vec<_>>()
    );
    // What the workers lost on their side (the bus drops rather than delays a real-time
    // sample when a subscriber falls behind, e.g. on a loaded machine).
    let worker_lost: BTreeMap<&str, u64> = status
        .iter()
        .map(|(id, v)| {
            let n = ["imu", "gnss", "baro", "mag"]
                .iter()
                .map(|k| v[k]["lost"].as_u64().unwrap())
                .sum::<u64>()
                + v["queue_overflows"].as_u64().unwrap();
            (*id, n)
        })
        .collect();
    // A sample the recorder missed ends what the recording can reproduce.
    let usable = first_gap.unwrap_or(inputs.len());
    if first_gap.is_some() {
        eprintln!(
            "note: the recorder missed samples {gaps:?}; comparing up to the first gap ({usable} of {} raw samples)",
            inputs.len()
        );
    }
    let inputs = &inputs[..usable];

    // The replay CSV v1 path (`mcap-to-replay`) has the same samples, sorted by sensor
    // time; it reproduces the live order only where samples arrived in time order.
    let mut csv = Vec::new();
    mcap_io::write_replay(&msgs, None, "flight.mcap", &mut csv).unwrap();
    let (from_csv, _, warnings) = common::replay::read_all(&csv[..]).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    let (all_inputs, _, _) = raw_inputs(&msgs);
    assert_eq!(from_csv.len(), all_inputs.len());

    for (variant, id) in workers {
        // Live solutions in publication order; each is the state after the IMU sample
        // of its time stamp.
        let key = format!("uavnav/ul-01/nav/{id}");
        let live: Vec<(u64, &[u8])> = msgs
            .iter()
            .filter(|m| m.topic == key)
            .map(|m| {
                let body = &m.data[HEADER_LEN..];
                (postcard_nav(body).t_us, body)
            })
            .collect();
        let t_end = inputs.iter().map(ReplayRecord::t_us).max().unwrap_or(0);
        let t = Instant::now();
        let offline = offline_bodies(variant, id, inputs);
        let est_s = t.elapsed().as_secs_f64();
        let (mut compared, mut first_diff) = agreement(&offline, &live, t_end);
        if let Some(i) = first_diff {
            // Only a sample the worker lost may end the agreement.
            assert!(
                worker_lost[id] > 0,
                "{id}: live solution {i} differs although nothing was lost (is the ekf-worker binary built from the source this test links?):\noffline {:?}\nlive    {:?}",
                offline.get(&live[i].0).map(|b| postcard_nav(b)),
                postcard_nav(live[i].1)
            );
        }
        // Find the samples the worker lost: leave out, one at a time, the sample
        // before the first difference whose absence makes the agreement go on, until
        // everything agrees or as many samples are left out as the worker lost.
        let mut left_out: Vec<usize> = Vec::new();
        let feed = |skip: &[usize]| -> Vec<ReplayRecord> {
            inputs
                .iter()
                .enumerate()
                .filter(|(k, _)| !skip.contains(k))
                .map(|(_, r)| *r)
                .collect()
        };
        while let Some(i) = first_diff {
            // At most five: each is found by trial runs.
            if left_out.len() as u64 >= worker_lost[id].min(5) {
                break;
            }
            let t_diff = live[i].0;
            let imu_pos = inputs
                .iter()
                .position(|r| matches!(r, ReplayRecord::Imu(x) if x.t_us == t_diff))
                .unwrap_or(inputs.len());
            let found = (imu_pos.saturating_sub(200)..imu_pos)
                .rev()
                .filter(|k| !left_out.contains(k))
                .find_map(|k| {
                    let mut skip = left_out.clone();
                    skip.push(k);
                    let (c, d) =
                        agreement(&offline_bodies(variant, id, &feed(&skip)), &live, t_end);
                    (d.is_none_or(|d| d > i) && c > compared).then_some((k, c, d))
                });
            let Some((k, c, d)) = found else {
                break;
            };
            left_out.push(k);
            compared = c;
            first_diff = d;
        }
        let lost_desc: Vec<String> = left_out
            .iter()
            .map(|k| {
                format!(
                    "{:?} t_us {}",
                    std::mem::discriminant(&inputs[*k]),
                    inputs[*k].t_us()
                )
            })
            .collect();
        if let Some(i) = first_diff {
            eprintln!(
                "note: {id} lost {} input samples; {compared} solutions agree, up to live solution {i} (samples located: {lost_desc:?})",
                worker_lost[id]
            );
        } else if first_gap.is_none() && left_out.is_empty() && worker_lost[id] == 0 {
            assert_eq!(compared, live.len(), "{id}: every live solution compared");
            assert_eq!(status[id]["nav_published"], live.len() as u64, "{id}");
        }
        if compared < MIN_COMPARED {
            return Err(format!(
                "{id}: only {compared} solutions comparable (recorder gaps {gaps:?}, worker lost {}; an early difference on a quiet machine means the ekf-worker binary is older than its source)",
                worker_lost[id]
            ));
        }
        // The replay CSV v1 path (sorted by sensor time) gives the same solutions as far as
        // the samples arrived in time order.
        let via_csv = offline_bodies(variant, id, &from_csv[..usable]);
        let same = via_csv
            .iter()
            .zip(&offline)
            .take_while(|(a, b)| a == b)
            .count();
        let in_order_until = behind.first().map_or(usable, |(k, _)| *k);
        let imu_before = inputs[..in_order_until.min(usable)]
            .iter()
            .filter(|r| matches!(r, ReplayRecord::Imu(_)))
            .count();
        assert!(
            same >= imu_before,
            "{id}: the replay CSV path differs while samples were in order"
        );
        eprintln!(
            "{id}: {compared} live solutions bit-identical to the offline estimate ({} offline states, {} published, worker lost {}, located {lost_desc:?}; offline run {est_s:.2} s); replay CSV (sensor-time order) agrees for {same} states",
            offline.len(),
            status[id]["nav_published"],
            worker_lost[id],
        );
    }
    eprintln!(
        "set-up {setup_s:.1} s, publish {publish_s:.1} s, whole test {:.1} s; {} samples recorded ({n_imu} IMU)",
        t_test.elapsed().as_secs_f64(),
        msgs.len()
    );
    Ok(())
}

/// Number of live solutions (up to sensor time `t_end`) equal to the offline state of
/// the same time before the first difference, and the index of that live solution.
fn agreement(
    offline: &BTreeMap<u64, Vec<u8>>,
    live: &[(u64, &[u8])],
    t_end: u64,
) -> (usize, Option<usize>) {
    let mut compared = 0;
    for (i, (t, body)) in live.iter().enumerate() {
        if *t > t_end {
            break;
        }
        match offline.get(t) {
            Some(b) if b.as_slice() == *body => compared += 1,
            _ => return (compared, Some(i)),
        }
    }
    (compared, None)
}

fn postcard_nav(body: &[u8]) -> NavState {
    let mut env = wire::encode(&NavState::default(), 0)[..HEADER_LEN].to_vec();
    env.extend_from_slice(body);
    wire::decode::<NavState>(&env).unwrap().1
}
