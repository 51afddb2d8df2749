//! Tools people already use read the bus and its recordings, checked with those tools on
//! one live pipeline (to keep CI time low): `sensor-publisher --source sim:circuit`, two
//! `ekf-worker run` (eskf, thesis), `ekf-worker select`, `uavnav-ground record` and
//! `uavnav-ground foxglove`, all clients of this test's Zenoh router.
//!
//! - `examples/python/decode_nav.py` (eclipse-zenoh) decodes `nav/selected` from the
//!   published schema file alone;
//! - `tests/py/zenoh_metadata.py` (eclipse-zenoh): a wildcard query `cmd/*/status` gets
//!   the reply of every node on its concrete key; every sample of every key carries its
//!   encoding and a timestamp;
//! - `tests/py/foxglove_client.py` (`websockets`, speaking `foxglove.websocket.v1`)
//!   subscribes to the selected solution's `foxglove.LocationFix` channel and decodes it
//!   at the rate `nav/selected` is published;
//! - `tests/py/check_mcap.py` (Python `mcap` + `jsonschema`) reads the recording: every
//!   channel is JSON with a JSON Schema its messages validate against, LocationFix
//!   channels hold the flight's positions, the metadata record is there.
//!
//! Needs python3 with eclipse-zenoh, mcap, websockets, jsonschema and
//! foxglove-schemas-protobuf (Foxglove's published schema definitions); skipped with a
//! message when they are missing, unless `UAVNAV_REQUIRE_PY` is set (CI). The binaries
//! `sensor-publisher` and `ekf-worker` must be built into the same target directory (or be
//! in `UAVNAV_BIN_DIR`).
#![cfg(feature = "zenoh")]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::bus::{Bus, BusArgs, Mode};
use common::msg::SelectedNav;
use ground_station::mcap_io;
use serde_json::Value;
use testkit::{free_port, log_of, wait_log, zenoh_bin, Procs, Signal};

fn python_ready() -> bool {
    Command::new("python3")
        .args([
            "-c",
            "import zenoh, mcap, websockets, jsonschema, foxglove_schemas_protobuf",
        ])
        .output()
        .is_ok_and(|o| o.status.success())
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Run a Python script; its last stdout line parsed as JSON (all lines for `lines`).
fn python(script: &Path, args: &[&str]) -> (bool, String, String) {
    let o = Command::new("python3")
        .arg(script)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("python3 {}: {e}", script.display()));
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn last_json(out: &str) -> Value {
    let line = out.lines().last().unwrap_or("");
    serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {out}"))
}

#[test]
fn python_zenoh_foxglove_and_mcap_clients_read_the_live_pipeline() {
    if !python_ready() {
        if std::env::var_os("UAVNAV_REQUIRE_PY").is_some() {
            panic!("python3 with eclipse-zenoh, mcap, websockets, jsonschema, foxglove-schemas-protobuf is not importable but UAVNAV_REQUIRE_PY is set");
        }
        eprintln!("SKIPPED: python3 with eclipse-zenoh==1.10.2, mcap, websockets, jsonschema, foxglove-schemas-protobuf not available (pip install them); set UAVNAV_REQUIRE_PY=1 to make this an error");
        return;
    }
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
    // The selected solution as the router sees it: arrival times, for its rate.
    let selected = Arc::new(Mutex::new(Vec::<Instant>::new()));
    let s2 = selected.clone();
    let (_sel_sub, _) = rt
        .block_on(
            hub.subscribe::<SelectedNav, _>(&hub.keys().nav_selected(), move |r| {
                s2.lock().unwrap().push(r.at);
            }),
        )
        .unwrap();

    let client = ["--mode", "client", "--connect", ep.as_str()];
    let mut procs = Procs::new();
    for (variant, id) in [("eskf", "eskf-a"), ("thesis", "thesis-a")] {
        let mut args = vec!["run", "--variant", variant, "--id", id, "--rate", "50"];
        args.extend(client);
        procs.spawn(id, &worker, &args, dir.path());
    }
    let mut args = vec!["select"];
    args.extend(client);
    procs.spawn("selector", &worker, &args, dir.path());
    let mcap = dir.path().join("flight.mcap");
    let mcap_s = mcap.display().to_string();
    let mut args = vec!["record", "--keys", "uavnav/ul-01/**", "--out", &mcap_s];
    args.extend(client);
    procs.spawn("recorder", &ground, &args, dir.path());
    let ws_port = free_port().to_string();
    let ws_listen = format!("127.0.0.1:{ws_port}");
    let mut args = vec!["foxglove", "--ws", &ws_listen];
    args.extend(client);
    procs.spawn("foxglove", &ground, &args, dir.path());
    let t0 = Instant::now();
    while !["eskf-a", "thesis-a", "selector"]
        .iter()
        .all(|id| alive.lock().unwrap().get(*id) == Some(&true))
    {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "nodes not alive: {:?}\n{}",
            alive.lock().unwrap(),
            log_of(dir.path(), "selector")
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    wait_log(
        dir.path(),
        "recorder",
        "subscribed",
        Duration::from_secs(30),
    );
    wait_log(
        dir.path(),
        "foxglove",
        "foxglove websocket on",
        Duration::from_secs(30),
    );
    let setup_s = t_test.elapsed().as_secs_f64();

    let mut args = vec![
        "--source",
        "sim:circuit",
        "--duration",
        "14",
        "--speed",
        "1",
        "--start-delay-ms",
        "1000",
    ];
    args.extend(client);
    procs.spawn("publisher", &publisher, &args, dir.path());
    // Until the selector publishes.
    let t0 = Instant::now();
    while selected.lock().unwrap().len() < 50 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no nav/selected:\n{}\n{}",
            log_of(dir.path(), "selector"),
            log_of(dir.path(), "publisher")
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    // The three live clients at once, while the flight goes on.
    let py = repo().join("ground-station/tests/py");
    let decode = repo().join("examples/python/decode_nav.py");
    let (ep1, ep2) = (ep.clone(), ep.clone());
    let url = format!("ws://{ws_listen}");
    let t_clients = Instant::now();
    let h_decode = std::thread::spawn(move || {
        python(
            &decode,
            &["--connect", &ep1, "--count", "20", "--timeout", "20"],
        )
    });
    let zm = py.join("zenoh_metadata.py");
    let h_meta = std::thread::spawn(move || python(&zm, &["--connect", &ep2, "--seconds", "2"]));
    let fc = py.join("foxglove_client.py");
    let h_fox = std::thread::spawn(move || {
        python(
            &fc,
            &[
                "--url",
                &url,
                "--topic",
                "uavnav/ul-01/nav/selected/fix",
                "--seconds",
                "3",
            ],
        )
    });

    // 1. The decode example: nav/selected from the schema file.
    let (ok, out, err) = h_decode.join().unwrap();
    assert!(ok, "decode_nav.py failed:\n{out}\n{err}");
    let lines: Vec<Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 20);
    let mut last_seq = None;
    for l in &lines {
        assert_eq!(l["type"], "SelectedNav");
        assert_eq!(
            l["encoding"],
            "application/x-uavnav-postcard;kind=SelectedNav;v=1"
        );
        assert!(l["timestamp"].is_string(), "no timestamp: {l}");
        let nav = &l["msg"]["nav"];
        assert!(
            ["eskf-a", "thesis-a"].contains(&nav["estimator_id"].as_str().unwrap()),
            "{nav}"
        );
        let q: f64 = nav["quat_nb"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap().powi(2))
            .sum();
        assert!((q - 1.0).abs() < 1e-6, "quaternion norm² {q}");
        let seq = l["header"]["seq"].as_u64().unwrap();
        if let Some(p) = last_seq {
            assert!(seq > p, "seq {seq} after {p}");
        }
        last_seq = Some(seq);
    }

    // 2. Wildcard query and metadata.
    let (ok, out, err) = h_meta.join().unwrap();
    assert!(ok, "zenoh_metadata.py failed:\n{out}\n{err}");
    let m = last_json(&out);
    let mut reply_keys: Vec<&str> = m["replies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            assert_eq!(r["encoding"], "application/json", "{r}");
            assert_eq!(r["is_object"], true);
            r["key"].as_str().unwrap()
        })
        .collect();
    reply_keys.sort();
    assert_eq!(
        reply_keys,
        [
            "uavnav/ul-01/cmd/eskf-a/status",
            "uavnav/ul-01/cmd/selector/status",
            "uavnav/ul-01/cmd/thesis-a/status"
        ],
        "{m}"
    );
    let keys = m["keys"].as_object().unwrap();
    let want = [
        (
            "raw/imu",
            "application/x-uavnav-postcard;kind=ImuSample;v=1",
        ),
        ("raw/gnss", "application/x-uavnav-postcard;kind=GnssFix;v=1"),
        (
            "nav/eskf-a",
            "application/x-uavnav-postcard;kind=NavState;v=1",
        ),
        (
            "nav/selected",
            "application/x-uavnav-postcard;kind=SelectedNav;v=1",
        ),
        (
            "health/selector",
            "application/x-uavnav-postcard;kind=Heartbeat;v=1",
        ),
    ];
    for (k, enc) in want {
        let v = &keys[&format!("uavnav/ul-01/{k}")];
        assert_eq!(v["encodings"], serde_json::json!([enc]), "{k}: {v}");
    }
    for (k, v) in keys {
        assert_eq!(v["timestamped"], v["n"], "{k}: samples without a timestamp");
        let encs = v["encodings"].as_array().unwrap();
        assert!(
            encs.iter().all(|e| e != "zenoh/bytes"),
            "{k} has no encoding: {v}"
        );
        if k.contains("/status/") {
            assert_eq!(
                v["encodings"],
                serde_json::json!(["application/json"]),
                "{k}"
            );
        }
    }

    // 3. Foxglove WebSocket client.
    let (ok, out, err) = h_fox.join().unwrap();
    let clients_s = t_clients.elapsed().as_secs_f64();
    assert!(ok, "foxglove_client.py failed:\n{out}\n{err}");
    let f = last_json(&out);
    assert_eq!(f["channel"]["schemaName"], "foxglove.LocationFix", "{f}");
    assert_eq!(f["channel"]["encoding"], "json");
    assert_eq!(f["channel"]["schemaEncoding"], "jsonschema");
    assert_eq!(f["decode_errors"], 0, "{f}");
    // Every message parses as Foxglove's own LocationFix (foxglove-schemas-protobuf).
    assert_eq!(f["official_errors"], serde_json::json!([]), "{f}");
    assert_eq!(f["official_checked"], f["messages"], "{f}");
    let first = &f["first"];
    let lat = first["latitude"].as_f64().unwrap();
    assert!((-90.0..=90.0).contains(&lat) && lat != 0.0, "{first}");
    assert_eq!(first["position_covariance"].as_array().unwrap().len(), 9);
    let client_rate = f["rate_hz"].as_f64().unwrap();
    let sel = selected.lock().unwrap().clone();
    let span = sel.last().unwrap().duration_since(sel[0]).as_secs_f64();
    let sel_rate = (sel.len() - 1) as f64 / span;
    eprintln!(
        "nav/selected {sel_rate:.1} Hz at the router; LocationFix {client_rate:.1} Hz at the \
         Foxglove client ({} messages over {:.2} s)",
        f["messages"], f["span_s"]
    );
    assert!(
        (client_rate - sel_rate).abs() / sel_rate < 0.1,
        "LocationFix at {client_rate:.1} Hz, nav/selected at {sel_rate:.1} Hz: {f}"
    );

    // 4. The recording, read by Python's mcap.
    let st = procs.wait_exit("publisher", Duration::from_secs(60));
    assert!(st.success(), "{}", log_of(dir.path(), "publisher"));
    std::thread::sleep(Duration::from_millis(800));
    procs.signal("recorder", Signal::SIGINT);
    let st = procs.wait_exit("recorder", Duration::from_secs(20));
    assert!(st.success(), "{}", log_of(dir.path(), "recorder"));
    procs.signal("foxglove", Signal::SIGINT);
    let st = procs.wait_exit("foxglove", Duration::from_secs(20));
    assert!(st.success(), "{}", log_of(dir.path(), "foxglove"));
    let (ok, out, err) = python(&py.join("check_mcap.py"), &[&mcap_s]);
    let r = last_json(&out);
    assert!(ok, "check_mcap.py: {:?}\n{err}", r["failures"]);
    let ch = r["channels"].as_object().unwrap();
    for prefix in ["nav/", "raw/", "health/"] {
        let n = ch
            .keys()
            .filter(|k| k.starts_with(&format!("uavnav/ul-01/{prefix}")))
            .count();
        assert!(n > 0, "no {prefix} channel: {:?}", ch.keys());
    }
    let mut official = Vec::new();
    for (k, v) in ch {
        assert_eq!(v["encoding"], "json", "{k}");
        assert_eq!(v["schema_encoding"], "jsonschema", "{k}");
        assert_eq!(v["invalid"], 0, "{k}: {v}");
        let schema = v["schema"].as_str().unwrap_or("");
        if schema.starts_with("foxglove.") {
            // Checked against Foxglove's own definition, not only our embedded schema.
            assert!(v["official_checked"].as_u64().unwrap() > 0, "{k}: {v}");
            official.push(format!(
                "{k} ({schema}, leaves out {})",
                v["official_missing"]
            ));
        }
    }
    eprintln!(
        "parsed as Foxglove's own definitions:\n  {}",
        official.join("\n  ")
    );
    for schema in [
        "foxglove.LocationFix",
        "foxglove.FrameTransform",
        "foxglove.Log",
    ] {
        assert!(
            official.iter().any(|o| o.contains(schema)),
            "no {schema} channel checked: {official:?}"
        );
    }
    assert_eq!(
        ch["uavnav/ul-01/nav/selected"]["schema"],
        "uavnav.SelectedNav"
    );
    assert_eq!(ch["uavnav/ul-01/events"]["schema"], "foxglove.Log");
    assert_eq!(
        ch["uavnav/ul-01/nav/selected/tf"]["schema"],
        "foxglove.FrameTransform"
    );
    let fixes = &r["fixes"]["uavnav/ul-01/nav/selected/fix"];
    assert!(fixes["n"].as_u64().unwrap() > 100, "{fixes}");
    // The solution's LocationFix positions are where the receiver's are (within
    // 0.001°, ~100 m; the 14 s run is mostly the stationary start), not 0,0 or garbage.
    let raw = &r["fixes"]["uavnav/ul-01/raw/gnss/fix"];
    for i in 0..2 {
        for c in ["lat", "lon"] {
            let a = fixes[c][i].as_f64().unwrap();
            let b = raw[c][i].as_f64().unwrap();
            assert!(
                (a - b).abs() < 1e-3,
                "{c}: solution {a}, receiver {b}: {fixes} {raw}"
            );
        }
    }
    assert!(fixes["var_e_max"].as_f64().unwrap() > 0.0, "{fixes}");
    assert!(
        r["fixes"]["uavnav/ul-01/raw/gnss/fix"]["n"]
            .as_u64()
            .unwrap()
            > 10
    );
    let meta = &r["metadata"]["uavnav"];
    assert_eq!(meta["vehicle"], "ul-01", "{meta}");
    assert_eq!(meta["schema_version"], "1");
    assert!(meta["build"].as_str().unwrap().starts_with("uavnav-ground"));
    let est: Value = serde_json::from_str(meta["estimators"].as_str().unwrap()).unwrap();
    assert_eq!(est["eskf-a"], "eskf");
    assert_eq!(est["thesis-a"], "thesis");

    // The shipped Foxglove layout shows only topics the recording has.
    let layout =
        std::fs::read_to_string(repo().join("examples/foxglove/uavnav-navigation.layout.json"))
            .unwrap();
    let mut used = std::collections::BTreeSet::new();
    for part in layout.split("uavnav/ul-01/").skip(1) {
        let t: String = part
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || "/-_".contains(*c))
            .collect();
        used.insert(format!("uavnav/ul-01/{}", t.trim_end_matches('/')));
    }
    for t in &used {
        assert!(
            ch.contains_key(t),
            "the layout uses {t}, not in the recording"
        );
    }

    // 5. And our own reader gets the envelopes back (mcap-to-replay, play).
    let bytes = std::fs::read(&mcap).unwrap();
    let (msgs, err) = mcap_io::read_recording(&bytes);
    assert!(err.is_none(), "{err:?}");
    let (recs, cs) = mcap_io::to_records(&msgs, Some("uavnav/ul-01/nav/selected"));
    assert_eq!(cs.undecodable, 0);
    assert!(recs.len() > 2000, "{} records", recs.len());
    eprintln!(
        "setup {setup_s:.1} s, clients {clients_s:.1} s, total {:.1} s",
        t_test.elapsed().as_secs_f64()
    );
}
