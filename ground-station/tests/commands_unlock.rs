//! Commands from the web monitor are refused until unlocked, then reach a real
//! `ekf-worker select` process; and the keys they use are the ones the deployment's
//! access control lets the ground query.
//!
//! Needs `ekf-worker` built into the same target directory (`cargo build -p ekf-worker`).
#![cfg(feature = "zenoh")]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::bus::{Bus, BusArgs, Mode, NodeCounters, Qos};
use common::msg::{name, HealthState, NavState, NodeRole, SolutionStatus};
use ground_station::command::{self, Command, CommandGate};
use ground_station::monitor::{serve_with_commands, MonitorState};
use serde_json::{json, Value};
use testkit::{free_port, zenoh_bin, Procs};

fn http(addr: std::net::SocketAddr, method: &str, path: &str, body: &Value) -> (u16, Value) {
    let b = body.to_string();
    let mut c = TcpStream::connect(addr).unwrap();
    write!(
        c,
        "{method} {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{b}",
        b.len()
    )
    .unwrap();
    let mut s = String::new();
    c.read_to_string(&mut s).unwrap();
    let code: u16 = s[9..12].parse().unwrap();
    let body = s.split("\r\n\r\n").nth(1).unwrap_or("");
    (code, serde_json::from_str(body).unwrap_or(Value::Null))
}

fn nav(id: &str, t_us: u64) -> NavState {
    NavState {
        t_us,
        estimator_id: name(id).unwrap(),
        variant: name("eskf").unwrap(),
        status: SolutionStatus::Valid,
        quat_nb: [1.0, 0.0, 0.0, 0.0],
        lat_deg: 49.0,
        lon_deg: 16.0,
        height_m: 300.0,
        ..Default::default()
    }
}

#[test]
fn web_commands_are_refused_until_unlocked_then_reach_the_selector() {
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
    let dir = tempfile::tempdir().unwrap();
    let mut procs = Procs::new();
    let selector = zenoh_bin("ekf-worker").unwrap_or_else(|e| panic!("{e}"));
    procs.spawn(
        "selector",
        &selector,
        &["select", "--mode", "client", "--connect", &ep],
        dir.path(),
    );
    // Two candidates publishing solutions (the selector learns them from nav/<id>), with
    // the liveliness tokens and heartbeats a worker has.
    let mut alive = Vec::new();
    for id in ["eskf-a", "thesis-a"] {
        let c = Arc::new(NodeCounters::default());
        c.set_state(HealthState::Ok);
        alive.push((
            rt.block_on(hub.declare_alive(id)).unwrap(),
            rt.block_on(hub.spawn_heartbeat(id, NodeRole::EkfWorker, Duration::from_millis(20), c))
                .unwrap(),
        ));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let feeder = {
        let k = hub.keys().clone();
        let pa = rt
            .block_on(hub.publisher::<NavState>(&k.nav("eskf-a"), Qos::NAV))
            .unwrap();
        let pb = rt
            .block_on(hub.publisher::<NavState>(&k.nav("thesis-a"), Qos::NAV))
            .unwrap();
        let st = stop.clone();
        std::thread::spawn(move || {
            let t0 = Instant::now();
            while !st.load(Ordering::Relaxed) {
                let t = t0.elapsed().as_micros() as u64;
                let _ = pa.put(&nav("eskf-a", t));
                let _ = pb.put(&nav("thesis-a", t));
                std::thread::sleep(Duration::from_millis(10));
            }
        })
    };
    // The ground: a client session, the monitor's state, the gate, the web server.
    let ground = Arc::new(
        rt.block_on(Bus::open(&BusArgs {
            mode: Mode::Client,
            connect: vec![ep.clone()],
            ..Default::default()
        }))
        .unwrap(),
    );
    let status = |g: &Bus| -> Option<Value> {
        rt.block_on(g.query_json(
            &g.keys().cmd("selector", "status"),
            None,
            Duration::from_secs(2),
        ))
        .ok()?
        .into_iter()
        .find_map(|(_, v)| v.ok())
    };
    let t0 = Instant::now();
    loop {
        if let Some(s) = status(&ground) {
            if s.to_string().contains("thesis-a") && s.to_string().contains("eskf-a") {
                break;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "selector did not see both candidates: {:?}\n{}",
            status(&ground),
            std::fs::read_to_string(dir.path().join("selector.log")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let state = Arc::new(Mutex::new(MonitorState::default()));
    let _watch = rt
        .block_on(ground_station::live::watch(&ground, state.clone()))
        .unwrap();
    let gate = Arc::new(Mutex::new(CommandGate::new(Some("7319".into()))));
    let dispatched = Arc::new(AtomicUsize::new(0));
    let (g2, gate2, d2, handle) = (
        ground.clone(),
        gate.clone(),
        dispatched.clone(),
        rt.handle().clone(),
    );
    let dispatch: Arc<command::Dispatch> = Arc::new(move |c: &Command| {
        d2.fetch_add(1, Ordering::Relaxed);
        handle.block_on(command::send(&g2, &gate2, c, Duration::from_secs(2)))
    });
    let srv = serve_with_commands(
        "127.0.0.1:0",
        || json!({}),
        command::routes(gate.clone(), dispatch),
    )
    .unwrap();
    let select = json!({"cmd": "select", "id": "thesis-a"});

    // Locked: refused locally, nothing sent, the selector unchanged.
    let (code, v) = http(srv.addr, "POST", "/api/cmd", &select);
    assert_eq!(code, 403, "{v}");
    assert!(v["error"].as_str().unwrap().contains("read-only"), "{v}");
    assert_eq!(dispatched.load(Ordering::Relaxed), 0);
    // The TUI path is refused the same way.
    let r = rt.block_on(command::send(
        &ground,
        &gate,
        &Command::Reset {
            id: "eskf-a".into(),
        },
        Duration::from_secs(1),
    ));
    assert!(r.unwrap_err().contains("read-only"));
    assert_eq!(status(&ground).unwrap()["manual"], Value::Null);
    // A wrong code does not unlock.
    let (code, v) = http(srv.addr, "POST", "/api/unlock", &json!({"code": "0000"}));
    assert_eq!(code, 403, "{v}");
    assert_eq!(http(srv.addr, "POST", "/api/cmd", &select).0, 403);

    // Unlocked: the command reaches the selector, which now forces thesis-a.
    let (code, v) = http(srv.addr, "POST", "/api/unlock", &json!({"code": "7319"}));
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["commands"]["unlocked"], true);
    let (code, v) = http(srv.addr, "POST", "/api/cmd", &select);
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["reply"]["ok"], true, "{v}");
    assert_eq!(v["reply"]["manual"], "thesis-a", "{v}");
    assert_eq!(status(&ground).unwrap()["manual"], "thesis-a");
    // nav/selected follows (seen by the monitor's read-only subscriptions).
    let t0 = Instant::now();
    loop {
        let s = state.lock().unwrap().snapshot(Instant::now());
        if s["selected"]["id"] == "thesis-a" && s["selected"]["manual"] == true {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(5), "{}", s["selected"]);
        std::thread::sleep(Duration::from_millis(20));
    }
    // The selector's own refusal comes back as an error (502), not as success.
    let (code, v) = http(
        srv.addr,
        "POST",
        "/api/cmd",
        &json!({"cmd": "select", "id": "nobody"}),
    );
    assert_eq!(code, 502, "{v}");
    // Back to automatic, then locked again: refused.
    let (code, v) = http(
        srv.addr,
        "POST",
        "/api/cmd",
        &json!({"cmd": "select", "id": null}),
    );
    assert_eq!(
        (code, v["reply"]["manual"].clone()),
        (200, Value::Null),
        "{v}"
    );
    assert_eq!(http(srv.addr, "POST", "/api/lock", &json!({})).0, 200);
    let n = dispatched.load(Ordering::Relaxed);
    assert_eq!(http(srv.addr, "POST", "/api/cmd", &select).0, 403);
    assert_eq!(dispatched.load(Ordering::Relaxed), n);
    assert_eq!(status(&ground).unwrap()["manual"], Value::Null);
    // GET stays served; other methods are refused.
    assert_eq!(http(srv.addr, "PUT", "/api/cmd", &select).0, 405);
    stop.store(true, Ordering::Relaxed);
    feeder.join().unwrap();
}

/// The rule `ground-commands` of the aircraft router's access control allows the ground
/// exactly `query` on `uavnav/*/cmd/**` (and `nav/*`); the command keys the monitors use
/// are inside it, and the ground gets no `put` at all.
#[test]
fn command_keys_are_within_the_deployed_access_control() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh/aircraft-router.json5");
    let text = std::fs::read_to_string(&path).unwrap();
    let start = text
        .find("id: \"ground-commands\"")
        .expect("rule ground-commands");
    let rule = &text[start..start + text[start..].find('}').unwrap()];
    assert!(rule.contains("messages: [\"query\"]"), "{rule}");
    assert!(rule.contains("flows: [\"ingress\"]"), "{rule}");
    let allowed: Vec<zenoh::key_expr::KeyExpr<'static>> = rule
        .split("key_exprs:")
        .nth(1)
        .unwrap()
        .split('"')
        .skip(1)
        .step_by(2)
        .map(|k| zenoh::key_expr::KeyExpr::new(k.to_string()).unwrap())
        .collect();
    assert!(!allowed.is_empty());
    let keys = common::keys::Keys::new("ul-01").unwrap();
    for c in [
        Command::Select {
            id: Some("eskf-a".into()),
        },
        Command::Select { id: None },
        Command::Reset {
            id: "thesis-a".into(),
        },
    ] {
        let (k, _) = c.query(&keys);
        let k = zenoh::key_expr::KeyExpr::new(k).unwrap();
        assert!(allowed.iter().any(|a| a.includes(&k)), "{k} not allowed");
    }
    // No ingress rule of the ground's policy allows it to put anything on the aircraft
    // (the only put rule, `ground-receives`, is egress: what the ground may receive).
    for id in [
        "ground-subscribe",
        "ground-commands",
        "ground-sees-liveliness-and-queryables",
    ] {
        let s = text.find(&format!("id: \"{id}\"")).unwrap();
        let r = &text[s..s + text[s..].find('}').unwrap()];
        assert!(!r.contains("\"put\""), "{id} allows put: {r}");
    }
    let s = text.find("id: \"ground-receives\"").unwrap();
    let r = &text[s..s + text[s..].find('}').unwrap()];
    assert!(r.contains("flows: [\"egress\"]"), "ground-receives: {r}");
}
