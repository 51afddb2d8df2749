//! The `can-gateway` binary: JSON-lines input → candump log, `--bus-load`, `--dbc`, and (with
//! the `zenoh` feature) SelectedNav over Zenoh → candump log.

use common::canaerospace::{Message, Value};
use common::candump;
use common::msg::{name, NavFlags, NavState, SolutionStatus};
use std::io::Write;
use std::process::Command;

const EXE: &str = env!("CARGO_BIN_EXE_can-gateway");

fn nav(k: u32) -> NavState {
    NavState {
        estimator_id: name("eskf-a").unwrap(),
        status: SolutionStatus::Valid,
        flags: NavFlags(0x1F),
        quat_nb: [1.0, 0.0, 0.0, 0.0],
        pitch_deg: 0.5 * k as f64,
        lat_deg: 48.0,
        lon_deg: 11.0,
        ..Default::default()
    }
}

fn pitches(log: &std::path::Path) -> Vec<f32> {
    let text = std::fs::read_to_string(log).unwrap();
    text.lines()
        .map(|l| candump::parse_line(l).unwrap().frame)
        .filter(|f| f.id == 311)
        .map(|f| match Message::decode(&f).unwrap().value {
            Value::Float(x) => x,
            v => panic!("{v:?}"),
        })
        .collect()
}

#[test]
fn jsonl_to_candump() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.jsonl");
    let mut f = std::fs::File::create(&input).unwrap();
    for k in 0..25 {
        let line = serde_json::json!({"at_ms": 20.0 * k as f64, "nav": nav(k)});
        writeln!(f, "{line}").unwrap();
    }
    writeln!(f, "not json").unwrap();
    drop(f);
    let log = dir.path().join("out.log");
    let st = Command::new(EXE)
        .arg("--jsonl")
        .arg(&input)
        .arg("--candump")
        .arg(&log)
        .args(["--node-id", "9"])
        .status()
        .unwrap();
    assert!(st.success());
    let p = pitches(&log);
    assert!(p.len() >= 30, "{} pitch frames in 0.5 s", p.len());
    assert!(p.windows(2).all(|w| w[1] >= w[0]));
    assert_eq!(*p.last().unwrap(), 12.0);
}

#[test]
fn bus_load_and_dbc() {
    let out = Command::new(EXE)
        .args(["--bus-load", "--bitrate", "125000"])
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert!(s.contains("WARNING: above 80 %"), "{s}");
    let out = Command::new(EXE).arg("--dbc").output().unwrap();
    assert_eq!(
        String::from_utf8_lossy(&out.stdout),
        include_str!("../uavnav.dbc")
    );
    let bad = Command::new(EXE)
        .args(["--node-id", "0", "--bus-load"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
}

#[cfg(feature = "zenoh")]
#[test]
fn zenoh_selected_nav_to_candump() {
    use common::bus::{Bus, BusArgs, Qos};
    use common::msg::{HealthState, Heartbeat, NodeRole, SelectedNav};
    use std::sync::{Arc, Mutex};
    use std::time::{Duration, Instant};
    let hb: Arc<Mutex<Vec<(Instant, Heartbeat)>>> = Arc::default();
    let t_first: Arc<Mutex<Option<Instant>>> = Arc::default();
    let t_last: Arc<Mutex<Option<Instant>>> = Arc::default();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("z.log");
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut child = Command::new(EXE)
        .args(["--vehicle", "cantest", "--listen", &ep, "--candump"])
        .arg(&log)
        .spawn()
        .unwrap();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let args = BusArgs {
            vehicle: "cantest".into(),
            connect: vec![ep.clone()],
            ..Default::default()
        };
        let mut bus = None;
        for _ in 0..50 {
            if let Ok(b) = Bus::open(&args).await {
                bus = Some(b);
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let bus = bus.expect("zenoh session");
        let hb2 = hb.clone();
        let _hb_sub = bus
            .subscribe::<Heartbeat, _>(&bus.keys().health("can-gateway"), move |r| {
                hb2.lock().unwrap().push((r.at, r.msg));
            })
            .await
            .unwrap();
        let key = bus.keys().nav_selected();
        let publ = bus.publisher::<SelectedNav>(&key, Qos::NAV).await.unwrap();
        tokio::time::sleep(Duration::from_millis(1000)).await;
        t_first.lock().unwrap().replace(Instant::now());
        for k in 0..60 {
            let s = SelectedNav {
                nav: nav(k),
                ..Default::default()
            };
            publ.put(&s).unwrap();
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        t_last.lock().unwrap().replace(Instant::now());
        // Long enough for the solution to time out (1 s) on the gateway.
        tokio::time::sleep(Duration::from_millis(1500)).await;
    });
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    assert!(child.wait().unwrap().success());
    let p = pitches(&log);
    assert!(p.len() > 50, "{} pitch frames", p.len());
    assert_eq!(*p.last().unwrap(), 29.5);
    // Heartbeat on health/can-gateway at 20 Hz: Starting before the first state, Ok while
    // states arrive (the states are Valid with every flag), Failed once the solution has
    // timed out; frames counted.
    let hb = hb.lock().unwrap();
    let (first, last) = (
        t_first.lock().unwrap().unwrap(),
        t_last.lock().unwrap().unwrap(),
    );
    let span = hb.last().unwrap().0 - hb[0].0;
    let rate = (hb.len() - 1) as f64 / span.as_secs_f64();
    assert!((15.0..=25.0).contains(&rate), "heartbeat {rate:.1} Hz");
    let state_in = |a: Instant, b: Instant| -> Vec<HealthState> {
        hb.iter()
            .filter(|(t, _)| *t >= a && *t <= b)
            .map(|(_, h)| h.state)
            .collect()
    };
    let ms = Duration::from_millis;
    let before = state_in(hb[0].0, first);
    assert!(
        before.iter().all(|s| *s == HealthState::Starting),
        "{before:?}"
    );
    let during = state_in(first + ms(300), last);
    assert!(
        !during.is_empty() && during.iter().all(|s| *s == HealthState::Ok),
        "{during:?}"
    );
    let after = state_in(last + ms(1300), last + ms(1500));
    assert!(
        !after.is_empty() && after.iter().all(|s| *s == HealthState::Failed),
        "{after:?}"
    );
    let h = &hb.last().unwrap().1;
    assert_eq!(h.role, NodeRole::CanGateway);
    assert!((50..=60).contains(&h.msgs_in), "{h:?}");
    assert!(h.msgs_out > 500, "{h:?}");
    assert_eq!(h.link.unwrap().frames_ok, h.msgs_out);
}
