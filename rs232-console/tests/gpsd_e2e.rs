//! The NMEA output read by the real gpsd, end to end: `sensor-publisher --source
//! sim:circuit` (real time, UTC = now) → `ekf-worker run --variant eskf` → `ekf-worker
//! select` → `rs232-console --nmea 5` on one side of a socat pseudo-terminal pair →
//! `gpsd -N -n -b` on the other → `gpspipe -w` JSON, each line time-stamped as it arrives.
//!
//! This test is the hub of the Zenoh session and records every `nav/selected` and
//! `raw/gnss` sample itself, so the reference for gpsd's reports comes from another
//! process than the console. Asserted from gpsd's JSON and log: driver NMEA0183, no bad
//! checksum, no week-rollover correction (the date is today's), exactly one TPV per
//! epoch, no fix at 0°N 0°E, TPV lat/lon/altHAE/speed/track equal to the fused solution
//! at the epoch within the sentences' rounding, ATT with heading, pitch and roll equal to
//! it, `eph` within 2× the filter's horizontal σ, and mode 1 within 3 s of the sensor
//! source being killed (and the console still sending at its rate after that).
//!
//! Needs gpsd, gpspipe (gpsd-clients) and socat, and the `sensor-publisher` and
//! `ekf-worker` binaries beside this test (`cargo build -p sensor-publisher -p
//! ekf-worker`) or in `UAVNAV_BIN_DIR`. Skipped with a message when any is missing,
//! unless `UAVNAV_REQUIRE_GPSD` is set (CI).
#![cfg(feature = "zenoh")]

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use common::bus::{Bus, BusArgs};
use common::keys::RawTopic;
use common::msg::{GnssFix, NavFlags, NavState, SelectedNav, UtcTime};
use rs232_console::nmea_stream::interpolate;
use serde_json::Value;
use testkit::{dump_logs, free_port, zenoh_bin, Procs, Signal};

fn skip(why: &str) {
    if std::env::var_os("UAVNAV_REQUIRE_GPSD").is_some() {
        panic!("{why}, but UAVNAV_REQUIRE_GPSD is set");
    }
    eprintln!("SKIPPED: {why} (set UAVNAV_REQUIRE_GPSD=1 to make this an error)");
}

fn tool(name: &str, arg: &str) -> Option<PathBuf> {
    for dir in ["/usr/sbin", "/usr/bin", "/usr/local/sbin", "/usr/local/bin"] {
        let p = Path::new(dir).join(name);
        if p.exists()
            && Command::new(&p)
                .arg(arg)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok()
        {
            return Some(p);
        }
    }
    None
}

#[derive(Default)]
struct Seen {
    navs: Vec<NavState>,
    fixes: Vec<GnssFix>,
}

/// A gpsd JSON line with the test's arrival time, s since start.
struct Report {
    at: f64,
    v: Value,
}

fn unix_us_of_iso(s: &str) -> i64 {
    // 2026-12-21T19:43:57.600Z
    let n = |a: usize, b: usize| s[a..b].parse::<u32>().unwrap();
    let frac: f64 = s[19..s.len() - 1].parse::<f64>().unwrap_or(0.0);
    let u = UtcTime {
        year: n(0, 4) as u16,
        month: n(5, 7) as u8,
        day: n(8, 10) as u8,
        hour: n(11, 13) as u8,
        minute: n(14, 16) as u8,
        second: n(17, 19) as u8,
        nanos: 0,
    };
    u.unix_us() + (frac * 1e6).round() as i64
}

#[test]
fn gpsd_reads_the_console() {
    let t_test = Instant::now();
    let console = PathBuf::from(env!("CARGO_BIN_EXE_rs232-console"));
    let (sp, ekf) = match (zenoh_bin("sensor-publisher"), zenoh_bin("ekf-worker")) {
        (Ok(sp), Ok(ekf)) => (sp, ekf),
        (Err(e), _) | (_, Err(e)) => return skip(&e),
    };
    let (Some(gpsd), Some(gpspipe), Some(socat)) = (
        tool("gpsd", "-V"),
        tool("gpspipe", "-V"),
        tool("socat", "-V"),
    ) else {
        return skip("gpsd, gpspipe or socat not installed (apt install gpsd gpsd-clients socat)");
    };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let calibration = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/calibration/sim-unit.toml");
    let wall0 = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();

    // The serial line: console side and gpsd side of a pseudo-terminal pair.
    let (tty_console, tty_gps) = (d.join("ttyConsole"), d.join("ttyGps"));
    let mut procs = Procs::new();
    procs.spawn(
        "socat",
        &socat,
        &[
            format!("pty,link={},raw,echo=0,mode=666", tty_console.display()),
            format!("pty,link={},raw,echo=0,mode=666", tty_gps.display()),
        ],
        d,
    );
    testkit::wait_for(
        d,
        "socat's pseudo-terminals",
        Duration::from_secs(10),
        || tty_console.exists() && tty_gps.exists(),
    );
    let gpsd_port = free_port();
    let gpsd_log = d.join("gpsd.log");
    let mut gpsd_child = Command::new(&gpsd)
        .args(["-N", "-n", "-b", "-D", "1", "-S", &gpsd_port.to_string()])
        .arg("-F")
        .arg(d.join("gpsd.sock"))
        .arg(&tty_gps)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&gpsd_log).unwrap())
        .spawn()
        .expect("start gpsd");
    // gpspipe's lines, time-stamped on arrival.
    let reports: Arc<Mutex<Vec<Report>>> = Arc::default();
    let mut pipe_child = None;
    let t_start = Instant::now();
    for _ in 0..50 {
        std::thread::sleep(Duration::from_millis(100));
        let mut c = Command::new(&gpspipe)
            .args(["-w", &format!("127.0.0.1:{gpsd_port}")])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start gpspipe");
        std::thread::sleep(Duration::from_millis(200));
        if c.try_wait().unwrap().is_none() {
            let out = c.stdout.take().unwrap();
            let r = reports.clone();
            std::thread::spawn(move || {
                for l in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                    let at = t_start.elapsed().as_secs_f64();
                    if let Ok(v) = serde_json::from_str::<Value>(&l) {
                        r.lock().unwrap().push(Report { at, v });
                    } else {
                        r.lock().unwrap().push(Report {
                            at,
                            v: Value::String(l),
                        });
                    }
                }
            });
            pipe_child = Some(c);
            break;
        }
    }
    let mut pipe_child = pipe_child.expect("gpspipe could not connect to gpsd");

    // The pipeline, with this test as its hub and recorder.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let vehicle = format!("gpsd{}", std::process::id());
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let bus = rt
        .block_on(Bus::open(&BusArgs {
            vehicle: vehicle.clone(),
            listen: vec![hub.clone()],
            ..Default::default()
        }))
        .unwrap();
    let k = bus.keys().clone();
    let seen: Arc<Mutex<Seen>> = Arc::default();
    let (s1, s2) = (seen.clone(), seen.clone());
    let _subs = (
        rt.block_on(
            bus.subscribe::<SelectedNav, _>(&k.nav_selected(), move |m| {
                s1.lock().unwrap().navs.push(m.msg.nav);
            }),
        )
        .unwrap(),
        rt.block_on(
            bus.subscribe::<GnssFix, _>(&k.raw(RawTopic::Gnss), move |m| {
                s2.lock().unwrap().fixes.push(m.msg);
            }),
        )
        .unwrap(),
    );
    let bus_args = |mut v: Vec<String>| {
        v.extend([
            "--vehicle".into(),
            vehicle.clone(),
            "--connect".into(),
            hub.clone(),
        ]);
        v
    };
    let strs = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    procs.spawn(
        "console",
        &console,
        &bus_args(strs(&[
            "--port",
            tty_console.to_str().unwrap(),
            "--nmea",
            "5",
            "--node",
            "console-gpsd",
        ])),
        d,
    );
    procs.spawn(
        "eskf",
        &ekf,
        &bus_args(strs(&["run", "--variant", "eskf", "--id", "eskf"])),
        d,
    );
    procs.spawn("selector", &ekf, &bus_args(strs(&["select"])), d);
    procs.spawn(
        "sensors",
        &sp,
        &bus_args(strs(&[
            "--source",
            "sim:circuit",
            "--no-truth",
            "--seed",
            "3",
            // The simulated unit's shipped calibration, as the demo and a fielded board
            // apply theirs: uncalibrated, the eskf rightly does not vouch for a heading
            // at rest (field strength off the World Magnetic Model's by 29 %).
            "--calibration",
            calibration.to_str().unwrap(),
        ])),
        d,
    );

    // Run until gpsd has reported 12 s of 3-D fixes, then stop the source.
    let mode3 = |r: &[Report]| {
        r.iter()
            .filter(|x| x.v["class"] == "TPV" && x.v["mode"] == 3)
            .count()
    };
    let t_wait = Instant::now();
    while mode3(&reports.lock().unwrap()[..]) < 60 {
        if let Some((n, st)) = procs.exited() {
            dump_logs(d);
            panic!("{n} exited ({st})");
        }
        if t_wait.elapsed() > Duration::from_secs(60) {
            dump_logs(d);
            panic!(
                "gpsd reported {} 3-D fixes in 60 s; gpsd log:\n{}",
                mode3(&reports.lock().unwrap()[..]),
                std::fs::read_to_string(&gpsd_log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let t_kill = t_start.elapsed().as_secs_f64();
    procs.kill("sensors");
    std::thread::sleep(Duration::from_secs(4));
    procs.signal("console", Signal::SIGINT);
    std::thread::sleep(Duration::from_millis(300));
    let _ = pipe_child.kill();
    let _ = pipe_child.wait();
    let _ = gpsd_child.kill();
    let _ = gpsd_child.wait();
    drop(procs);

    let log = std::fs::read_to_string(&gpsd_log).unwrap();
    let reports = reports.lock().unwrap();
    let seen = seen.lock().unwrap();
    eprintln!(
        "{} gpsd reports, {} solutions, {} fixes recorded, run {:.1} s",
        reports.len(),
        seen.navs.len(),
        seen.fixes.len(),
        t_test.elapsed().as_secs_f64()
    );
    for bad in ["bad checksum", "WKRO", "rollover", "year in the future"] {
        assert!(!log.contains(bad), "gpsd log says {bad:?}:\n{log}");
    }
    assert!(
        reports
            .iter()
            .any(|r| r.v["class"] == "DEVICE" && r.v["driver"] == "NMEA0183"),
        "gpsd did not pick the NMEA0183 driver"
    );
    assert!(
        reports.iter().all(|r| !r.v.is_string()),
        "gpspipe wrote a line that is not JSON"
    );

    // The UTC ↔ sensor-clock mapping of the simulator (linear: any fix gives it).
    let fix = seen
        .fixes
        .iter()
        .find(|f| f.utc.is_some())
        .expect("a fix with UTC");
    let (fix_u, fix_t) = (fix.utc.unwrap().unix_us(), fix.t_us as i64);
    let navs = &seen.navs;

    let tpv: Vec<&Report> = reports
        .iter()
        .filter(|r| r.v["class"] == "TPV" && r.v["time"].is_string())
        .collect();
    let mut per_time: BTreeMap<i64, usize> = BTreeMap::new();
    for r in &tpv {
        *per_time
            .entry(unix_us_of_iso(r.v["time"].as_str().unwrap()))
            .or_default() += 1;
    }
    let dup: Vec<_> = per_time.iter().filter(|(_, n)| **n != 1).collect();
    assert!(dup.is_empty(), "epochs with more than one TPV: {dup:?}");
    // Consecutive epochs 0.2 s apart on the grid (no gap, also after the source stopped).
    let times: Vec<i64> = per_time.keys().copied().collect();
    assert!(
        times.iter().all(|t| t % 200_000 == 0),
        "epochs off the 5 Hz UTC grid"
    );
    let gaps = times.windows(2).filter(|w| w[1] - w[0] != 200_000).count();
    assert!(gaps == 0, "{gaps} gaps between epochs: {times:?}");
    // Today's date (gpsd made no rollover "correction").
    assert!(
        (times[0] as f64 * 1e-6 - wall0).abs() < 120.0,
        "TPV time {} s from the wall clock",
        times[0] as f64 * 1e-6 - wall0
    );

    let mut checked = 0;
    let mut over_rounding = 0;
    let mut worst = [0.0f64; 6];
    let mut prev_att: Option<&Value> = None;
    let mut att_checked = 0;
    for r in reports.iter() {
        let v = &r.v;
        if v["class"] == "ATT" {
            prev_att = Some(v);
            continue;
        }
        if v["class"] != "TPV" || !v["time"].is_string() {
            continue;
        }
        let mode = v["mode"].as_i64().unwrap_or(0);
        if mode >= 2 {
            let (lat, lon) = (v["lat"].as_f64().unwrap(), v["lon"].as_f64().unwrap());
            assert!(lat.abs() > 1e-3 || lon.abs() > 1e-3, "fix at 0,0: {v}");
        }
        let att = prev_att.take();
        if mode != 3 {
            continue;
        }
        let e_us = unix_us_of_iso(v["time"].as_str().unwrap());
        let t_e = fix_t + (e_us - fix_u);
        let i = navs.partition_point(|n| (n.t_us as i64) <= t_e);
        if i == 0 || i >= navs.len() {
            continue;
        }
        let n = interpolate(&navs[i - 1], &navs[i], t_e);
        assert!(
            n.flags.has(NavFlags::POSITION_VALID),
            "gpsd mode 3 for an invalid solution"
        );
        let [vn, ve, _] = n.vel_ned_mps;
        let speed = vn.hypot(ve);
        let track = common::geo::wrap_360(ve.atan2(vn).to_degrees());
        let err = [
            (v["lat"].as_f64().unwrap() - n.lat_deg).abs(),
            (v["lon"].as_f64().unwrap() - n.lon_deg).abs(),
            (v["altHAE"].as_f64().unwrap() - n.height_m).abs(),
            (v["speed"].as_f64().unwrap() - speed).abs(),
            common::geo::wrap_180(v["track"].as_f64().unwrap() - track).abs(),
            0.0,
        ];
        // Rounding of the sentences: 0.00001' (1.7e-7°), 0.1 m MSL + 0.1 m separation,
        // 0.01 kn (0.0051 m/s), 0.1°.
        let tol = [2e-7, 2e-7, 0.11, 0.006, 0.06];
        for ((w, e), t) in worst.iter_mut().zip(err).zip(tol) {
            *w = w.max(e / t);
        }
        if err.iter().zip(tol).any(|(e, t)| *e > t) {
            over_rounding += 1;
        }
        let sh = n.sigma.pos_ned_m[0].hypot(n.sigma.pos_ned_m[1]);
        let eph = v["eph"].as_f64().expect("eph");
        assert!(
            eph <= 2.0 * sh && eph >= 0.5 * sh,
            "eph {eph} m vs the filter's horizontal σ {sh:.2} m"
        );
        worst[5] = worst[5].max(eph / sh);
        checked += 1;
        if !n.flags.has(NavFlags::HEADING_VALID) {
            continue;
        }
        let att = att.unwrap_or_else(|| panic!("no ATT before the TPV of {}", v["time"]));
        let (h, p, ro) = (
            att["heading"].as_f64().expect("ATT heading"),
            att["pitch"].as_f64().expect("ATT pitch"),
            att["roll"].as_f64().expect("ATT roll"),
        );
        assert!(
            common::geo::wrap_180(h - n.yaw_deg).abs() <= 0.06,
            "ATT heading {h} vs {}",
            n.yaw_deg
        );
        assert!(
            (p - n.pitch_deg).abs() <= 0.006,
            "ATT pitch {p} vs {}",
            n.pitch_deg
        );
        assert!(
            common::geo::wrap_180(ro - n.roll_deg).abs() <= 0.006,
            "ATT roll {ro} vs {}",
            n.roll_deg
        );
        att_checked += 1;
    }
    eprintln!(
        "{checked} TPVs compared ({att_checked} with ATT), {over_rounding} beyond the rounding; worst error / rounding: lat {:.2} lon {:.2} alt {:.2} speed {:.2} track {:.2}; eph/σh up to {:.2}",
        worst[0], worst[1], worst[2], worst[3], worst[4], worst[5]
    );
    assert!(
        checked >= 50 && att_checked * 2 >= checked,
        "{checked} TPVs compared, {att_checked} with ATT"
    );
    // An epoch whose solution came late is predicted (by velocity) instead of
    // interpolated: a few may differ by more than the rounding, none by much.
    assert!(
        over_rounding * 50 <= checked,
        "{over_rounding} of {checked} TPVs differ from the solution by more than the rounding"
    );
    assert!(
        worst[..5].iter().all(|w| *w <= 5.0),
        "TPV differs from the solution: {worst:?}"
    );

    // Source stopped: mode 1 within 3 s, and epochs keep coming at the rate.
    let after: Vec<&&Report> = tpv.iter().filter(|r| r.at > t_kill).collect();
    let first_nofix = after
        .iter()
        .find(|r| r.v["mode"].as_i64().unwrap_or(0) <= 1)
        .expect("no mode-1 TPV after the source stopped");
    let delay = first_nofix.at - t_kill;
    eprintln!("mode 1 {delay:.2} s after the source was killed");
    assert!(
        delay <= 3.0,
        "mode 1 only {delay:.2} s after the source stopped"
    );
    let late = after.iter().filter(|r| r.at > first_nofix.at).count();
    assert!(
        late >= 5,
        "only {late} TPVs after mode 1: the console stopped sending"
    );
}
