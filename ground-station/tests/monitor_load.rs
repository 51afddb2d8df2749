//! The web monitor under load on loopback: 200 idle connections held open (re-opened
//! when the server closes them at its idle timeout), 25 clients streaming
//! `/api/events` and 25 polling `/api/state` at once, plus a hostile client address that
//! opens more connections than its share and a stream it never reads. Meanwhile the page
//! answers in under 100 ms and commands (unlock, select) still work.
//!
//! `UAVNAV_LOAD_SECS` sets the duration (default 5 s for CI; the 30 s run is
//! `UAVNAV_LOAD_SECS=30 cargo test -p ground-station --test monitor_load -- --nocapture`).
//! The commands go through the real gate and routes to a recording dispatcher:
//! `commands_unlock.rs` covers the path on to a real selector over Zenoh.

use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::msg::{
    name, FixType, GnssFix, HealthState, Heartbeat, NavState, NodeRole, SelectedNav, SolutionStatus,
};
use ground_station::command::{self, Command, CommandGate};
use ground_station::monitor::{serve_with, Limits, MonitorState};
use serde_json::{json, Value};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

fn nav(id: &str, i: u32) -> NavState {
    let a = f64::from(i) * 0.002;
    NavState {
        t_us: u64::from(i) * 5000,
        estimator_id: name(id).unwrap(),
        variant: name("eskf").unwrap(),
        status: SolutionStatus::Valid,
        quat_nb: [1.0, 0.0, 0.0, 0.0],
        yaw_deg: 90.0,
        vel_ned_mps: [20.0, 0.0, 0.0],
        lat_deg: 49.2 + 0.01 * a.sin(),
        lon_deg: 16.6 + 0.015 * (1.0 - a.cos()),
        height_m: 400.0,
        ..Default::default()
    }
}

/// A blocking request from 127.0.0.1 on a fresh connection: (status, body, time to the
/// last byte).
fn request(addr: SocketAddr, method: &str, path: &str, body: &str) -> (u16, String, Duration) {
    let t = Instant::now();
    let mut c = TcpStream::connect(addr).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        c,
        "{method} {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut s = String::new();
    c.read_to_string(&mut s).unwrap();
    let code = s.get(9..12).and_then(|c| c.parse().ok()).unwrap_or(0);
    let b = s.split("\r\n\r\n").nth(1).unwrap_or("").to_string();
    (code, b, t.elapsed())
}

async fn connect_from(ip: Ipv4Addr, to: SocketAddr) -> std::io::Result<tokio::net::TcpStream> {
    let s = tokio::net::TcpSocket::new_v4()?;
    s.bind(SocketAddr::new(IpAddr::V4(ip), 0))?;
    s.connect(to).await
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

#[test]
fn monitor_holds_up_under_idle_and_busy_clients() {
    let secs: u64 = std::env::var("UAVNAV_LOAD_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    // A realistic state: a long track, three estimators, nodes, GNSS.
    let mut st = MonitorState::default();
    let t0 = Instant::now();
    for i in 0..40_000u32 {
        let at = t0 + Duration::from_micros(u64::from(i) * 25);
        for id in ["eskf-a", "thesis-a", "px4-a"] {
            if i % 20 == 0 {
                st.on_nav(id, i / 20, nav(id, i), at);
            }
        }
        st.on_selected(
            i,
            SelectedNav {
                nav: nav("eskf-a", i),
                ..Default::default()
            },
            at,
        );
    }
    for node in ["sensors", "eskf-a", "thesis-a", "px4-a", "selector"] {
        st.on_alive(node, true);
        st.on_heartbeat(
            0,
            Heartbeat {
                node: name(node).unwrap(),
                role: NodeRole::EkfWorker,
                state: HealthState::Ok,
                ..Default::default()
            },
            t0,
        );
    }
    st.on_gnss(
        0,
        GnssFix {
            fix: FixType::Fix3D,
            num_sv: 12,
            ..Default::default()
        },
        t0,
    );
    let state = Arc::new(Mutex::new(st));
    let gate = Arc::new(Mutex::new(CommandGate::new(Some("2468".into()))));
    let dispatched = Arc::new(AtomicUsize::new(0));
    let d2 = dispatched.clone();
    let dispatch: Arc<command::Dispatch> = Arc::new(move |c: &Command| {
        d2.fetch_add(1, Ordering::Relaxed);
        Ok(json!({"ok": true, "did": c.describe()}))
    });
    let (s2, g2) = (state.clone(), gate.clone());
    let srv = serve_with(
        "127.0.0.1:0",
        Limits::default(),
        move || {
            let mut v = s2.lock().unwrap().snapshot(Instant::now());
            v["commands"] = g2.lock().unwrap().to_json(Instant::now());
            v
        },
        Some(command::routes(gate.clone(), dispatch)),
    )
    .unwrap();
    let addr = srv.addr;
    let track_len = {
        let (c, b, _) = request(addr, "GET", "/api/state", "");
        assert_eq!(c, 200);
        let v: Value = serde_json::from_str(&b).unwrap();
        v["track"].as_array().unwrap().len()
    };
    assert!(track_len > 1000, "{track_len}");

    let stop = Arc::new(AtomicBool::new(false));
    let idle_opened = Arc::new(AtomicU64::new(0));
    let events = Arc::new(AtomicU64::new(0));
    let polls_ok = Arc::new(AtomicU64::new(0));
    let polls_bad = Arc::new(AtomicU64::new(0));
    let hostile_held = Arc::new(AtomicU64::new(0));
    // The clients, on one thread.
    let clients = {
        let (stop, idle_opened, events, polls_ok, polls_bad, hostile_held) = (
            stop.clone(),
            idle_opened.clone(),
            events.clone(),
            polls_ok.clone(),
            polls_bad.clone(),
            hostile_held.clone(),
        );
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let mut tasks = Vec::new();
                // 200 idle connections from four addresses: hold, re-open when closed.
                for i in 0..200u32 {
                    let ip = Ipv4Addr::new(127, 0, 0, 2 + (i % 4) as u8);
                    let (stop, n) = (stop.clone(), idle_opened.clone());
                    tasks.push(tokio::spawn(async move {
                        // Spread over 2 s, so they do not all reach the idle timeout at once.
                        tokio::time::sleep(Duration::from_millis(10 * u64::from(i))).await;
                        let mut buf = [0u8; 64];
                        while !stop.load(Ordering::Relaxed) {
                            let Ok(mut c) = connect_from(ip, addr).await else {
                                tokio::time::sleep(Duration::from_millis(100)).await;
                                continue;
                            };
                            n.fetch_add(1, Ordering::Relaxed);
                            // Hold it until the server closes it.
                            loop {
                                if stop.load(Ordering::Relaxed) {
                                    return;
                                }
                                match tokio::time::timeout(
                                    Duration::from_millis(200),
                                    c.read(&mut buf),
                                )
                                .await
                                {
                                    Ok(Ok(0)) | Ok(Err(_)) => break,
                                    _ => {}
                                }
                            }
                        }
                    }));
                }
                // 25 streaming clients.
                for i in 0..25u32 {
                    let ip = Ipv4Addr::new(127, 0, 0, 10 + (i % 5) as u8);
                    let (stop, n) = (stop.clone(), events.clone());
                    tasks.push(tokio::spawn(async move {
                        let Ok(mut c) = connect_from(ip, addr).await else {
                            return;
                        };
                        if c
                            .write_all(b"GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n")
                            .await
                            .is_err()
                        {
                            return;
                        }
                        let mut buf = vec![0u8; 65536];
                        let mut tail = String::new();
                        while !stop.load(Ordering::Relaxed) {
                            match tokio::time::timeout(Duration::from_millis(300), c.read(&mut buf))
                                .await
                            {
                                Ok(Ok(0)) | Ok(Err(_)) => return,
                                Ok(Ok(k)) => {
                                    tail.push_str(&String::from_utf8_lossy(&buf[..k]));
                                    let m = tail.matches("event: state").count() as u64;
                                    n.fetch_add(m, Ordering::Relaxed);
                                    if let Some(p) = tail.rfind("event: state") {
                                        tail.drain(..p + "event: state".len());
                                    }
                                }
                                Err(_) => {}
                            }
                        }
                    }));
                }
                // 25 polling clients, 2 Hz each.
                for i in 0..25u32 {
                    let ip = Ipv4Addr::new(127, 0, 0, 20 + (i % 5) as u8);
                    let (stop, ok, bad) = (stop.clone(), polls_ok.clone(), polls_bad.clone());
                    tasks.push(tokio::spawn(async move {
                        tokio::time::sleep(Duration::from_millis(20 * u64::from(i))).await;
                        while !stop.load(Ordering::Relaxed) {
                            let r = async {
                                let mut c = connect_from(ip, addr).await?;
                                c.write_all(
                                    b"GET /api/state HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
                                )
                                .await?;
                                let mut v = Vec::new();
                                c.read_to_end(&mut v).await?;
                                std::io::Result::Ok(v)
                            };
                            match tokio::time::timeout(Duration::from_secs(5), r).await {
                                Ok(Ok(v)) if v.starts_with(b"HTTP/1.1 200") && v.ends_with(b"]}") => {
                                    ok.fetch_add(1, Ordering::Relaxed)
                                }
                                _ => bad.fetch_add(1, Ordering::Relaxed),
                            };
                            tokio::time::sleep(Duration::from_millis(500)).await;
                        }
                    }));
                }
                // A hostile address: 200 connections (more than its share) and a stream
                // it never reads.
                let ip = Ipv4Addr::new(127, 0, 0, 9);
                let mut hostile = Vec::new();
                if let Ok(mut c) = connect_from(ip, addr).await {
                    let _ = c.write_all(b"GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n").await;
                    hostile.push(c);
                }
                for _ in 0..200 {
                    if let Ok(c) = connect_from(ip, addr).await {
                        hostile.push(c);
                    }
                }
                hostile_held.store(hostile.len() as u64, Ordering::Relaxed);
                while !stop.load(Ordering::Relaxed) {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
                drop(hostile);
                for t in tasks {
                    let _ = t.await;
                }
            });
        })
    };
    // Let the load build up, then probe the page and send commands until the end.
    std::thread::sleep(Duration::from_millis(1500));
    let mut page_ms = Vec::new();
    let mut state_ms = Vec::new();
    let mut conns = Vec::new();
    let mut commands = 0u32;
    let (c, v, _) = request(
        addr,
        "POST",
        "/api/cmd",
        r#"{"cmd":"select","id":"thesis-a"}"#,
    );
    assert_eq!(c, 403, "locked: {v}");
    let end = Instant::now() + Duration::from_secs(secs);
    let mut next_cmd = Instant::now();
    while Instant::now() < end {
        let (c, b, dt) = request(addr, "GET", "/", "");
        assert!(c == 200 && b.contains("uavnav monitor"), "page: {c}");
        page_ms.push(dt.as_secs_f64() * 1e3);
        let (c, _, dt) = request(addr, "GET", "/api/state", "");
        assert_eq!(c, 200);
        state_ms.push(dt.as_secs_f64() * 1e3);
        conns.push(srv.stats.connections.load(Ordering::Relaxed));
        if Instant::now() >= next_cmd {
            next_cmd = Instant::now() + Duration::from_secs(1);
            let (c, v, _) = request(addr, "POST", "/api/unlock", r#"{"code":"2468"}"#);
            assert_eq!(c, 200, "unlock: {v}");
            let (c, v, _) = request(
                addr,
                "POST",
                "/api/cmd",
                r#"{"cmd":"select","id":"thesis-a"}"#,
            );
            assert_eq!(c, 200, "select: {v}");
            assert!(v.contains("select thesis-a"), "{v}");
            let (c, _, _) = request(addr, "POST", "/api/lock", "{}");
            assert_eq!(c, 200);
            commands += 1;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    stop.store(true, Ordering::Relaxed);
    clients.join().unwrap();
    let probes = page_ms.len();
    let (p50, p95, pmax) = (
        pct(&mut page_ms, 0.5),
        pct(&mut page_ms, 0.95),
        pct(&mut page_ms, 1.0),
    );
    let (s50, s95, smax) = (
        pct(&mut state_ms, 0.5),
        pct(&mut state_ms, 0.95),
        pct(&mut state_ms, 1.0),
    );
    let ev = events.load(Ordering::Relaxed);
    let (pok, pbad) = (
        polls_ok.load(Ordering::Relaxed),
        polls_bad.load(Ordering::Relaxed),
    );
    let refused = srv.stats.refused_connections.load(Ordering::Relaxed);
    let min_conns = conns.iter().copied().min().unwrap_or(0);
    eprintln!(
        "{secs} s: {probes} probes; page ms median {p50:.1} p95 {p95:.1} max {pmax:.1}; \
         /api/state ({track_len}-point track) ms median {s50:.1} p95 {s95:.1} max {smax:.1}; \
         {commands} command rounds ({} dispatched); {ev} events on 25 streams; polls {pok} ok {pbad} failed; \
         idle (re)connections {}; connections open min {min_conns}; hostile opened {}, refused {refused}",
        dispatched.load(Ordering::Relaxed),
        idle_opened.load(Ordering::Relaxed),
        hostile_held.load(Ordering::Relaxed),
    );
    assert!(
        p95 < 100.0 && s95 < 100.0,
        "page p95 {p95} ms, state p95 {s95} ms"
    );
    assert!(pmax < 250.0, "page max {pmax} ms");
    assert_eq!(dispatched.load(Ordering::Relaxed), commands as usize);
    assert!(commands as u64 >= secs - 1);
    // Every stream got about 4 states a second; every poll answered.
    assert!(ev as f64 >= 25.0 * 4.0 * secs as f64 * 0.8, "{ev} events");
    assert_eq!(pbad, 0);
    assert!(pok as f64 >= 25.0 * 2.0 * secs as f64 * 0.7, "{pok} polls");
    // The 200 idle connections and the 25 streams were open throughout; the hostile
    // address got at most its share.
    assert!(min_conns >= 210, "{min_conns} connections open at a probe");
    assert!(refused >= 201 - 128, "{refused} refused");
}
