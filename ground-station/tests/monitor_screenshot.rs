//! The monitor page rendered by headless Chromium:
//!
//! - from a fed state: the screenshot exists and is not blank;
//! - live (`uavnav-ground monitor` as its own process, fed over Zenoh by a publisher
//!   process at known rates): the rates on the page are within 5 % of the true rates,
//!   the alarms show the disagreement and the test ratio; 10 s after the publisher was
//!   killed the page shows STALE and nowhere "Valid".
//!
//! Skipped when `/usr/bin/chromium` (or `$CHROMIUM`) is absent, unless
//! `UAVNAV_REQUIRE_CHROMIUM` is set. `UAVNAV_SCREENSHOT_DIR` keeps the pictures.

use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::msg::{
    name, FixType, GnssFix, HealthState, Heartbeat, NavState, NodeRole, SelectedNav,
    SolutionStatus, TestRatios,
};
use ground_station::monitor::{serve, MonitorState};

/// Chromium's path, or `None` (test skipped) unless `UAVNAV_REQUIRE_CHROMIUM` is set.
fn chromium() -> Option<String> {
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    if !Path::new(&chromium).exists() {
        if std::env::var_os("UAVNAV_REQUIRE_CHROMIUM").is_some() {
            panic!("UAVNAV_REQUIRE_CHROMIUM is set but {chromium} does not exist");
        }
        eprintln!("skipped: {chromium} not found (apt-get install chromium)");
        return None;
    }
    Some(chromium)
}

fn headless(chromium: &str, profile: &Path) -> Command {
    let mut c = Command::new(chromium);
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        // Not `--virtual-time-budget`: virtual time waits for pending network, and the
        // page's event stream never ends, so Chromium would wait forever. `--timeout`
        // stops loading after 6 s of real time and then takes the DOM or screenshot.
        "--timeout=6000",
        "--hide-scrollbars",
    ])
    .arg(format!("--user-data-dir={}", profile.display()));
    c
}

/// Run Chromium with a wall-clock bound (60 s): a hung browser fails the test with its
/// stderr instead of hanging the run.
fn run_bounded(mut cmd: Command) -> std::process::Output {
    use std::process::Stdio;
    let child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run chromium");
    let pid = child.id().to_string();
    let (done, wait) = std::sync::mpsc::channel::<()>();
    let watchdog = std::thread::spawn(move || {
        if wait
            .recv_timeout(std::time::Duration::from_secs(60))
            .is_err()
        {
            let _ = Command::new("kill").args(["-9", &pid]).status();
            true
        } else {
            false
        }
    });
    let out = child.wait_with_output().expect("chromium output");
    let _ = done.send(());
    let killed = watchdog.join().unwrap_or(true);
    assert!(
        !killed,
        "chromium still running after 60 s, killed; stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A 1280×800 screenshot of `url` into `png`.
fn screenshot(chromium: &str, url: &str, png: &Path, dir: &Path) {
    let mut cmd = headless(chromium, &dir.join("profile"));
    cmd.arg("--window-size=1280,800")
        .arg(format!("--screenshot={}", png.display()))
        .arg(url);
    let out = run_bounded(cmd);
    assert!(
        png.exists(),
        "no screenshot; chromium stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The DOM of `url` after its scripts ran, without the script and the style sheet.
fn dom(chromium: &str, url: &str, dir: &Path) -> String {
    let mut cmd = headless(chromium, &dir.join("profile"));
    cmd.arg("--window-size=1280,1400")
        .arg("--dump-dom")
        .arg(url);
    let out = run_bounded(cmd);
    let d = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        d.contains("uavnav monitor"),
        "no DOM; chromium stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Without the script and the style sheet (whose class names, such as `.STALE`, are
    // not what the page shows).
    let mut d = d;
    for (open, close) in [("<script", "</script>"), ("<style", "</style>")] {
        if let (Some(a), Some(b)) = (d.find(open), d.rfind(close)) {
            if b > a {
                d = format!("{}{}", &d[..a], &d[b..]);
            }
        }
    }
    d
}

/// The DOM of the monitor page once it drew a pushed state. On a loaded machine Chromium
/// may take the DOM before the first state arrived over the event stream (the page then
/// has its frame but no streams table, so neither "STALE" nor "Valid"): take it again, at
/// most four times, until the streams table is there.
fn drawn_dom(chromium: &str, url: &str, dir: &Path) -> String {
    let mut d = dom(chromium, url, dir);
    for _ in 0..3 {
        if d.contains("data-key=\"raw/imu\"") {
            break;
        }
        d = dom(chromium, url, dir);
    }
    assert!(
        d.contains("data-key=\"raw/imu\""),
        "the page never drew a state: {d}"
    );
    d
}

fn nav(id: &str, variant: &str, i: u32) -> NavState {
    let a = f64::from(i) * 0.05;
    NavState {
        estimator_id: name(id).unwrap(),
        variant: name(variant).unwrap(),
        status: SolutionStatus::Valid,
        quat_nb: [1.0, 0.0, 0.0, 0.0],
        roll_deg: 18.0,
        pitch_deg: 6.0,
        yaw_deg: 123.0,
        vel_ned_mps: [12.0, 9.0, -1.5],
        lat_deg: 49.2 + 0.0015 * a.sin(),
        lon_deg: 16.6 + 0.002 * (1.0 - a.cos()),
        height_m: 412.3,
        test_ratios: TestRatios {
            gnss_pos: Some(0.31),
            gnss_vel: Some(0.12),
            height: Some(0.55),
            mag: Some(0.2),
            ..Default::default()
        },
        ..Default::default()
    }
}

#[test]
fn monitor_page_screenshot_is_not_blank() {
    let Some(chromium) = chromium() else { return };
    let mut st = MonitorState::default();
    let t0 = Instant::now();
    for i in 0..120u32 {
        let now = t0 + Duration::from_millis(u64::from(i) * 10);
        st.on_nav("thesis-a", i, nav("thesis-a", "thesis", i), now);
        st.on_nav("eskf-b", i, nav("eskf-b", "eskf", i), now);
        st.on_selected(
            i,
            SelectedNav {
                nav: nav("eskf-b", "eskf", i),
                switches: 1,
                ..Default::default()
            },
            now,
        );
    }
    for (node, role) in [
        ("sensor-publisher", NodeRole::SensorPublisher),
        ("thesis-a", NodeRole::EkfWorker),
        ("eskf-b", NodeRole::EkfWorker),
    ] {
        st.on_alive(node, true);
        st.on_heartbeat(
            0,
            Heartbeat {
                node: name(node).unwrap(),
                role,
                state: HealthState::Ok,
                uptime_ms: 5000,
                msgs_in: 2500,
                msgs_out: 2500,
                ..Default::default()
            },
            Instant::now(),
        );
    }
    st.on_gnss(
        0,
        GnssFix {
            fix: FixType::Fix3D,
            num_sv: 14,
            hdop: Some(0.8),
            vdop: Some(1.2),
            pdop: Some(1.4),
            hacc_m: Some(1.1),
            ..Default::default()
        },
        Instant::now(),
    );
    let state = Arc::new(Mutex::new(st));
    let s2 = state.clone();
    let srv = serve("127.0.0.1:0", move || {
        s2.lock().unwrap().snapshot(Instant::now())
    })
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let png_path = std::env::var("UAVNAV_SCREENSHOT")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| dir.path().join("monitor.png"));
    screenshot(
        &chromium,
        &format!("http://{}/", srv.addr),
        &png_path,
        dir.path(),
    );
    let file = std::fs::File::open(&png_path).unwrap();
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (1280, 800));
    let px = info.color_type.samples();
    let data = &buf[..info.buffer_size()];
    let mut colours = std::collections::HashSet::new();
    let mut blue_sky = 0usize;
    for p in data.chunks(px) {
        colours.insert((p[0] / 16, p[1] / 16, p[2] / 16));
        // The horizon's sky colour #3a7bd5: the JS ran and drew the canvas.
        if px >= 3 && p[0] == 0x3a && p[1] == 0x7b && p[2] == 0xd5 {
            blue_sky += 1;
        }
    }
    assert!(colours.len() > 20, "only {} colours", colours.len());
    assert!(blue_sky > 5000, "horizon not drawn ({blue_sky} sky pixels)");
}

/// Nominal rates of the publisher process, Hz.
const IMU_HZ: f64 = 200.0;
const ESKF_HZ: f64 = 200.0;
const THESIS_HZ: f64 = 100.0;
const GNSS_HZ: f64 = 5.0;

/// The publisher "process": run only as a child of `monitor_live_rates_then_stale`
/// (`UAVNAV_FEEDER_CONNECT` set). Publishes raw/imu, nav/eskf-a and nav/selected at
/// 200 Hz, nav/thesis-a at 100 Hz (its yaw 57° off and a GNSS test ratio of 1.6),
/// raw/gnss at 5 Hz, heartbeats and liveliness tokens of four nodes, on absolute
/// deadlines, until killed. Writes `published <seconds> <imu count>` lines to
/// `UAVNAV_FEEDER_STATUS`.
#[test]
#[ignore = "a child process of monitor_live_rates_then_stale"]
fn feeder_process() {
    use common::bus::{Bus, BusArgs, Mode, NodeCounters, Qos};
    use common::keys::RawTopic;
    use common::msg::{ImuData, ImuSample, UtcTime};
    let Ok(ep) = std::env::var("UAVNAV_FEEDER_CONNECT") else {
        return;
    };
    let status = std::env::var("UAVNAV_FEEDER_STATUS").unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let bus = rt
        .block_on(Bus::open(&BusArgs {
            mode: Mode::Client,
            connect: vec![ep],
            ..Default::default()
        }))
        .unwrap();
    let mut keep = Vec::new();
    for (node, role, period_ms) in [
        ("sensors", NodeRole::SensorPublisher, 50),
        ("eskf-a", NodeRole::EkfWorker, 100),
        ("thesis-a", NodeRole::EkfWorker, 100),
        ("selector", NodeRole::Selector, 100),
    ] {
        let c = Arc::new(NodeCounters::default());
        c.set_state(HealthState::Ok);
        keep.push((
            rt.block_on(bus.declare_alive(node)).unwrap(),
            rt.block_on(bus.spawn_heartbeat(node, role, Duration::from_millis(period_ms), c))
                .unwrap(),
        ));
    }
    let k = bus.keys().clone();
    let imu = rt
        .block_on(bus.publisher::<ImuSample>(&k.raw(RawTopic::Imu), Qos::SENSOR))
        .unwrap();
    let gnss = rt
        .block_on(bus.publisher::<GnssFix>(&k.raw(RawTopic::Gnss), Qos::SENSOR))
        .unwrap();
    let eskf = rt
        .block_on(bus.publisher::<NavState>(&k.nav("eskf-a"), Qos::NAV))
        .unwrap();
    let thesis = rt
        .block_on(bus.publisher::<NavState>(&k.nav("thesis-a"), Qos::NAV))
        .unwrap();
    let sel = rt
        .block_on(bus.publisher::<SelectedNav>(&k.nav_selected(), Qos::NAV))
        .unwrap();
    let utc0 = UtcTime {
        year: 2026,
        month: 6,
        day: 1,
        hour: 9,
        minute: 30,
        second: 0,
        nanos: 0,
    };
    let t0 = Instant::now();
    let mut last_status = t0;
    for i in 0u64.. {
        let due = t0 + Duration::from_micros(i * 5000);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        let t_us = i * 5000;
        imu.put(&ImuSample {
            t_us,
            data: ImuData::Rate {
                gyro_rad_s: [0.0; 3],
                accel_mps2: [0.0, 0.0, -9.81],
            },
            temp_c: None,
            clip: Default::default(),
        })
        .unwrap();
        let mut a = nav("eskf-a", "eskf", i as u32 / 4);
        a.t_us = t_us;
        a.yaw_deg = 359.5;
        a.sigma.att_rad = [0.01, 0.01, 0.02];
        a.sigma.pos_ned_m = [1.5, 1.5, 3.0];
        eskf.put(&a).unwrap();
        sel.put(&SelectedNav {
            nav: a.clone(),
            switches: 1,
            ..Default::default()
        })
        .unwrap();
        if i % 2 == 0 {
            let mut b = nav("thesis-a", "thesis", i as u32 / 4);
            b.t_us = t_us;
            b.yaw_deg = 56.8;
            b.sigma = a.sigma;
            b.test_ratios.gnss_pos = Some(1.6);
            thesis.put(&b).unwrap();
        }
        if i % 40 == 0 {
            gnss.put(&GnssFix {
                t_us,
                utc: Some(utc0.advanced_by_us(t_us as i64)),
                fix: FixType::Fix3D,
                num_sv: 14,
                lat_deg: a.lat_deg,
                lon_deg: a.lon_deg,
                height_ellipsoid_m: 412.3,
                height_msl_m: Some(368.1),
                hdop: Some(0.8),
                hacc_m: Some(1.2),
                ..Default::default()
            })
            .unwrap();
        }
        if last_status.elapsed() > Duration::from_millis(250) {
            last_status = Instant::now();
            let _ = std::fs::write(
                &status,
                format!("published {} {}\n", t0.elapsed().as_secs_f64(), i + 1),
            );
        }
    }
}

fn get_state(addr: &str) -> Option<serde_json::Value> {
    use std::io::{Read, Write};
    let mut c = std::net::TcpStream::connect(addr).ok()?;
    c.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    c.write_all(b"GET /api/state HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .ok()?;
    let mut s = String::new();
    c.read_to_string(&mut s).ok()?;
    serde_json::from_str(s.split("\r\n\r\n").nth(1)?).ok()
}

/// The rate shown on the page for stream `key` (the Streams table).
fn page_rate(dom: &str, key: &str) -> f64 {
    let at = dom
        .find(&format!("data-key=\"{key}\""))
        .unwrap_or_else(|| panic!("no row {key} in the page"));
    let rest = &dom[at..];
    let v = rest.find("class=\"rate\">").unwrap() + "class=\"rate\">".len();
    rest[v..v + rest[v..].find('<').unwrap()]
        .parse()
        .unwrap_or_else(|e| panic!("{key}: {e}"))
}

#[test]
fn monitor_live_rates_then_stale_after_kill() {
    use common::bus::{Bus, BusArgs, Mode};
    let Some(chromium) = chromium() else { return };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let ep = format!("tcp/127.0.0.1:{}", testkit::free_port());
    let _router = rt
        .block_on(Bus::open(&BusArgs {
            mode: Mode::Router,
            listen: vec![ep.clone()],
            ..Default::default()
        }))
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let keep = std::env::var_os("UAVNAV_SCREENSHOT_DIR").map(std::path::PathBuf::from);
    let shots = keep.clone().unwrap_or_else(|| dir.path().to_path_buf());
    std::fs::create_dir_all(&shots).unwrap();
    let http = format!("127.0.0.1:{}", testkit::free_port());
    let mut procs = testkit::Procs::new();
    procs.spawn(
        "monitor",
        Path::new(env!("CARGO_BIN_EXE_uavnav-ground")),
        &[
            "monitor",
            "--http",
            &http,
            "--mode",
            "client",
            "--connect",
            &ep,
        ],
        dir.path(),
    );
    let status = dir.path().join("feeder.status");
    let mut feeder = Command::new(std::env::current_exe().unwrap())
        .args(["feeder_process", "--exact", "--ignored", "--nocapture"])
        .env("UAVNAV_FEEDER_CONNECT", &ep)
        .env("UAVNAV_FEEDER_STATUS", &status)
        .stdout(std::fs::File::create(dir.path().join("feeder.log")).unwrap())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait for a full rate window of data.
    let t0 = Instant::now();
    let mut first = None;
    loop {
        let v = get_state(&http);
        let imu = v.as_ref().and_then(|v| {
            v["streams"]
                .as_array()?
                .iter()
                .find(|s| s["key"] == "raw/imu")
                .cloned()
        });
        if imu.is_some() {
            let f = *first.get_or_insert_with(Instant::now);
            if f.elapsed() > Duration::from_millis(3500) {
                break;
            }
        }
        if t0.elapsed() > Duration::from_secs(60) {
            testkit::dump_logs(dir.path());
            panic!("no raw/imu on the monitor: {v:?}");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let url = format!("http://{http}/");
    let live = drawn_dom(&chromium, &url, dir.path());
    let snap = get_state(&http).unwrap();
    screenshot(&chromium, &url, &shots.join("monitor-live.png"), dir.path());
    // The publisher kept its schedule (else the "true" rate is not the nominal one).
    let st = std::fs::read_to_string(&status).unwrap();
    let p: Vec<f64> = st
        .split_whitespace()
        .skip(1)
        .map(|x| x.parse().unwrap())
        .collect();
    let achieved = p[1] / p[0];
    assert!(
        (achieved - IMU_HZ).abs() < IMU_HZ * 0.01,
        "publisher at {achieved} Hz"
    );
    for (key, hz) in [
        ("raw/imu", IMU_HZ),
        ("nav/eskf-a", ESKF_HZ),
        ("nav/selected", ESKF_HZ),
        ("nav/thesis-a", THESIS_HZ),
        ("health/sensors", 20.0),
    ] {
        let shown = page_rate(&live, key);
        let json = snap["streams"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["key"] == key)
            .unwrap()["rate_hz"]
            .as_f64()
            .unwrap();
        eprintln!("{key}: true {hz} Hz, page {shown} Hz, /api/state {json:.2} Hz");
        for r in [shown, json] {
            assert!((r - hz).abs() <= hz * 0.05, "{key}: {r} Hz for {hz} Hz");
        }
    }
    let gnss = page_rate(&live, "raw/gnss");
    assert!((gnss - GNSS_HZ).abs() <= 0.5, "raw/gnss {gnss} Hz");
    assert!(
        live.contains(">Valid<"),
        "live page shows no Valid solution"
    );
    if let Some(i) = live.find("STALE") {
        let a = live[..i]
            .char_indices()
            .rev()
            .nth(300)
            .map_or(0, |(j, _)| j);
        let b = (i + 200).min(live.len());
        panic!(
            "STALE on the live page: …{}…",
            &live[a..live.ceil_char_boundary(b)]
        );
    }
    assert!(
        live.contains("disagree on yaw: 359.5° vs 56.8°"),
        "no yaw alarm"
    );
    assert!(
        live.contains("thesis-a: gnss_pos test ratio 1.60 &gt; 1"),
        "no test-ratio alarm"
    );
    assert!(live.contains("368.1 m"), "no MSL height");
    assert!(live.contains("2026-06-01 09:30:"), "no GNSS UTC");

    // Kill the publisher process; 10 s later nothing may say Valid.
    feeder.kill().unwrap();
    let _ = feeder.wait();
    std::thread::sleep(Duration::from_secs(10));
    let dead = drawn_dom(&chromium, &url, dir.path());
    screenshot(
        &chromium,
        &url,
        &shots.join("monitor-killed.png"),
        dir.path(),
    );
    assert!(procs.exited().is_none(), "the monitor died");
    assert!(
        !dead.contains("Valid"),
        "\"Valid\" after every publisher was killed"
    );
    assert!(
        dead.contains("STALE"),
        "no STALE after every publisher was killed: {dead}"
    );
    assert!(dead.contains("GONE"), "nodes not gone");
    for key in ["raw/imu", "nav/eskf-a", "nav/selected"] {
        assert_eq!(page_rate(&dead, key), 0.0, "{key}");
    }
    assert!(dead.contains("estimator eskf-a STALE"), "no stale alarm");
    assert!(dead.contains("GNSS lost"), "no GNSS-lost alarm");
}
