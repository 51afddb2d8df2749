//! `sensor-publisher --source mavlink:udp:…` fed by pymavlink (an independent encoder)
//! with a flight controller's stream made from a simulator run (`tests/py/fc_stream.py`):
//! every raw sample published equals its replay row within MAVLink's quantisation, the
//! board's own estimate goes to `ref/<node>` only, the link statistics count the corrupted
//! frame, the lost sequence numbers and the silence, stale re-sent samples are dropped,
//! the stream requests decode in pymavlink, `mavlink-to-replay` turns the `.tlog` of
//! the same stream into exactly the samples the live source published, and the `eskf`
//! fed the live samples computes the solution it computes from the simulator's rows fed
//! as replay (the same rows: without the ones lost in the link gap, without what
//! `GPS_RAW_INT` does not carry).
//!
//! The source is opened from its spec as the publisher does (`sources::open`), so the
//! test needs no Zenoh; `publish.rs` only forwards its events to their keys.
//!
//! Skipped without python3 + pymavlink unless `UAVNAV_REQUIRE_PY` is set (CI sets it).

use std::collections::HashMap;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::msg::{BaroSample, GnssFix, ImuSample, MagSample};
use common::replay::{read_all, ReplayRecord};
use sensor_publisher::sources::{self, Event, Next, SimOptions, SourceSpec};

const BOOT_OFFSET_US: u64 = 1_000_000;

/// Feeds an estimator, collecting `(IMU time, state)` after every IMU sample.
type Feed<'a> = dyn FnMut(&mut dyn ekf_worker::estimator::Estimator, &mut Vec<(u64, common::msg::NavState)>)
    + 'a;

fn pymavlink_available() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import pymavlink.dialects.v20.ardupilotmega"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("UAVNAV_REQUIRE_PY").is_none(),
            "python3 with pymavlink is required (UAVNAV_REQUIRE_PY is set): pip install pymavlink"
        );
        eprintln!("SKIPPED: python3 with pymavlink not available (pip install pymavlink); set UAVNAV_REQUIRE_PY=1 to make this an error");
    }
    ok
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// f32 round trip tolerance of `x`.
fn f32_tol(x: f64) -> f64 {
    x.abs() * 2.4e-7 + 1e-9
}

#[test]
fn pymavlink_flight_controller_stream_is_published_as_raw_samples() {
    if !pymavlink_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("sim.csv");
    let st = Command::new(env!("CARGO_BIN_EXE_sensor-publisher"))
        .args([
            "simulate",
            "--scenario",
            "circuit",
            "--seed",
            "3",
            "--duration",
            "8",
        ])
        .args(["--imu-rate", "100", "--out"])
        .arg(&csv)
        .status()
        .unwrap();
    assert!(st.success());
    let (rows, _, _) =
        read_all(std::io::BufReader::new(std::fs::File::open(&csv).unwrap())).unwrap();

    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    // The source as `sensor-publisher --source mavlink:udp:…` opens it, read on its own
    // thread until the board has been quiet for a second after the script ended.
    let spec: SourceSpec = format!("mavlink:udp:127.0.0.1:{port}").parse().unwrap();
    let mut src = sources::open(
        &spec,
        &SimOptions {
            imu_hz: Some(100.0),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(src.live());
    let done = Arc::new(AtomicBool::new(false));
    let d2 = done.clone();
    let reader = std::thread::spawn(move || {
        let mut events = Vec::new();
        let mut quiet_since: Option<Instant> = None;
        loop {
            match src.next_event() {
                Next::Event(t) => {
                    quiet_since = None;
                    events.push(t.ev);
                }
                Next::Idle => {
                    if d2.load(Ordering::Relaxed) {
                        let q = *quiet_since.get_or_insert_with(Instant::now);
                        if q.elapsed() > Duration::from_secs(1) {
                            break;
                        }
                    }
                }
                Next::End | Next::Error(_) => break,
            }
        }
        (events, src.link_stats().unwrap(), src.detail().unwrap())
    });
    // Let the socket bind before the board starts.
    std::thread::sleep(Duration::from_millis(300));

    let tlog = dir.path().join("fc.tlog");
    let py = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/py/fc_stream.py"
        ))
        .args(["--csv"])
        .arg(&csv)
        .args(["--port", &port.to_string(), "--tlog"])
        .arg(&tlog)
        .args([
            "--speed",
            "4",
            "--boot-offset-us",
            &BOOT_OFFSET_US.to_string(),
        ])
        .output()
        .unwrap();
    done.store(true, Ordering::Relaxed);
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let sum: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    let (events, link, detail) = reader.join().unwrap();
    eprintln!("pymavlink: {sum}\nlink: {link:?}\ndetail: {detail}");
    let pick = |f: fn(&Event) -> bool| events.iter().filter(|e| f(e)).cloned().collect::<Vec<_>>();
    let got: Vec<ImuSample> = events
        .iter()
        .filter_map(|e| match e {
            Event::Imu(s) => Some(*s),
            _ => None,
        })
        .collect();
    // --- IMU: every sample sent arrived once, equal to its row, in order.
    let gap: Vec<u64> = sum["gap_rows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r[0] == "imu")
        .map(|r| r[1].as_u64().unwrap())
        .collect();
    let corrupted = sum["corrupted_t_us"].as_u64().unwrap();
    let mut want_imu: HashMap<u64, ([f64; 3], [f64; 3])> = HashMap::new();
    for r in &rows {
        if let ReplayRecord::Imu(s) = r {
            if !gap.contains(&s.t_us) && s.t_us != corrupted {
                want_imu.insert(s.t_us, s.rate_and_force());
            }
        }
    }
    assert_eq!(
        got.len() as u64,
        sum["imu_sent"].as_u64().unwrap(),
        "{detail}"
    );
    assert_eq!(got.len(), want_imu.len());
    for w in got.windows(2) {
        assert!(w[1].t_us > w[0].t_us, "IMU time not increasing");
    }
    for s in &got {
        let t = s.t_us - BOOT_OFFSET_US;
        let (w, f) = want_imu
            .get(&t)
            .unwrap_or_else(|| panic!("IMU at {t} not sent"));
        let (gw, gf) = s.rate_and_force();
        for i in 0..3 {
            assert!(
                close(gw[i], w[i], f32_tol(w[i])),
                "gyro {t}: {gw:?} vs {w:?}"
            );
            assert!(
                close(gf[i], f[i], f32_tol(f[i])),
                "accel {t}: {gf:?} vs {f:?}"
            );
        }
    }
    // --- Magnetometer (gauss in float): µT within float precision.
    let want_mag: HashMap<u64, [f64; 3]> = rows
        .iter()
        .filter_map(|r| match r {
            ReplayRecord::Mag(m) => Some((m.t_us, m.field_ut)),
            _ => None,
        })
        .collect();
    let got_mag: Vec<MagSample> = events
        .iter()
        .filter_map(|e| match e {
            Event::Mag(s) => Some(*s),
            _ => None,
        })
        .collect();
    assert_eq!(got_mag.len() as u64, sum["mag_sent"].as_u64().unwrap());
    for m in &got_mag {
        let w = want_mag[&(m.t_us - BOOT_OFFSET_US)];
        for i in 0..3 {
            assert!(
                close(m.field_ut[i], w[i], f32_tol(w[i]) * 2.0),
                "{m:?} vs {w:?}"
            );
        }
    }
    // --- Barometer: SCALED_PRESSURE's time is in whole ms, pressure a float in hPa.
    let want_baro: Vec<&BaroSample> = rows
        .iter()
        .filter_map(|r| match r {
            ReplayRecord::Baro(b) => Some(b),
            _ => None,
        })
        .collect();
    let got_baro: Vec<BaroSample> = events
        .iter()
        .filter_map(|e| match e {
            Event::Baro(s) => Some(*s),
            _ => None,
        })
        .collect();
    assert_eq!(got_baro.len() as u64, sum["baro_sent"].as_u64().unwrap());
    assert!(!got_baro.is_empty());
    for b in &got_baro {
        let t = b.t_us - BOOT_OFFSET_US;
        let w = want_baro
            .iter()
            .find(|w| w.t_us / 1000 * 1000 == t)
            .unwrap_or_else(|| panic!("baro at {t}"));
        assert!(close(b.pressure_pa, w.pressure_pa, 0.01), "{b:?} vs {w:?}");
        if let Some(tc) = w.temp_c {
            assert!(close(b.temp_c.unwrap(), tc, 0.0051));
        }
    }
    // --- GNSS: degE7, mm, cm/s + cdeg; accuracies in mm.
    let want_gnss: HashMap<u64, &GnssFix> = rows
        .iter()
        .filter_map(|r| match r {
            ReplayRecord::Gnss(g) => Some((g.t_us, g)),
            _ => None,
        })
        .collect();
    let got_gnss: Vec<GnssFix> = events
        .iter()
        .filter_map(|e| match e {
            Event::Gnss(s) => Some(*s),
            _ => None,
        })
        .collect();
    assert_eq!(got_gnss.len() as u64, sum["gnss_sent"].as_u64().unwrap());
    assert!(got_gnss.len() >= 5);
    for g in &got_gnss {
        let w = want_gnss[&(g.t_us - BOOT_OFFSET_US)];
        assert_eq!((g.fix, g.num_sv), (w.fix, w.num_sv));
        assert!(close(g.lat_deg, w.lat_deg, 0.51e-7) && close(g.lon_deg, w.lon_deg, 0.51e-7));
        assert!(
            close(g.height_ellipsoid_m, w.height_ellipsoid_m, 0.0006),
            "{g:?} vs {w:?}"
        );
        assert!(close(
            g.height_msl_m.unwrap(),
            w.height_ellipsoid_m - 30.0,
            0.0006
        ));
        if let (Some(vn), Some(ve)) = (w.vel_n_mps, w.vel_e_mps) {
            assert!(
                close(g.vel_n_mps.unwrap(), vn, 0.01) && close(g.vel_e_mps.unwrap(), ve, 0.01),
                "{g:?} vs {w:?}"
            );
        }
        assert_eq!(g.vel_d_mps, None, "GPS_RAW_INT has no vertical velocity");
        for (a, b) in [
            (g.hacc_m, w.hacc_m),
            (g.vacc_m, w.vacc_m),
            (g.sacc_mps, w.sacc_mps),
        ] {
            if let Some(b) = b {
                assert!(close(a.unwrap(), b, 0.0006), "{g:?} vs {w:?}");
            }
        }
        // SYSTEM_TIME gives the UTC: 2026-12-12T00:00:00Z + CSV time.
        let utc = g.utc.expect("UTC from SYSTEM_TIME");
        let want_us = 1_797_033_600_000_000i64 + (g.t_us - BOOT_OFFSET_US) as i64;
        assert!((utc.unix_us() - want_us).abs() <= 1000, "{utc:?}");
    }
    // --- The board's estimate is a reference (`ref/<node>`), never truth or a raw sample.
    let refs: Vec<serde_json::Value> = pick(|e| matches!(e, Event::Reference(_)))
        .iter()
        .map(|e| match e {
            Event::Reference(r) => serde_json::to_value(r).unwrap(),
            _ => unreachable!(),
        })
        .collect();
    let att = refs.iter().filter(|r| r["message"] == "ATTITUDE").count() as u64;
    assert_eq!(att, sum["att_sent"].as_u64().unwrap());
    assert!(pick(|e| matches!(e, Event::Truth(_))).is_empty());
    let want_truth: HashMap<u64, f64> = rows
        .iter()
        .filter_map(|r| match r {
            ReplayRecord::Truth(t) => Some((t.t_us / 1000 * 1000, t.roll_deg?)),
            _ => None,
        })
        .collect();
    for r in refs.iter().filter(|r| r["message"] == "ATTITUDE") {
        let t = r["t_us"].as_u64().unwrap() - BOOT_OFFSET_US;
        let roll = r["roll_deg"].as_f64().unwrap();
        assert!(close(roll, want_truth[&t], 1e-4), "{r}");
    }
    // --- Link quality: one bad checksum, the frames lost in the gap plus the corrupted
    // one's number, the silence, the stale re-sent samples.
    assert_eq!(link.checksum_errors, 1, "{link:?}");
    assert_eq!(
        link.lost_frames,
        sum["seq_skipped"].as_u64().unwrap() + 1,
        "{link:?}"
    );
    assert!(link.reconnects >= 1, "{link:?}");
    let (d, st) = (&detail, &detail);
    assert!(d["gaps"].as_u64().unwrap() >= 1 && d["gap_total_s"].as_f64().unwrap() >= 1.0);
    assert_eq!(
        d["samples"]["stale_dropped"],
        sum["dup_t_us"].as_array().unwrap().len(),
        "{st}"
    );
    assert_eq!(d["frames"]["frames_v1"], sum["v1_frames"], "{st}");
    assert!(d["frames"]["signed"].as_u64().unwrap() >= sum["signed_frames"].as_u64().unwrap());
    assert_eq!(d["board"], serde_json::json!([1, 1]));
    // --- Our requests and heartbeats, decoded by pymavlink without a checksum error.
    assert_eq!(sum["source_bad"], 0);
    assert!(sum["source_heartbeats"].as_u64().unwrap() >= 1);
    let req = &sum["requests"];
    for (id, us) in [
        ("105", 10_000.0),
        ("29", 50_000.0),
        ("24", 100_000.0),
        ("2", 1e6),
        ("30", 100_000.0),
        ("33", 200_000.0),
        ("32", 200_000.0),
    ] {
        assert_eq!(req[id].as_f64(), Some(us), "request of message {id}: {req}");
    }

    // --- The .tlog of the same stream converts to exactly the published samples.
    let conv = dir.path().join("tlog.csv");
    let c = Command::new(env!("CARGO_BIN_EXE_sensor-publisher"))
        .arg("mavlink-to-replay")
        .arg(&tlog)
        .arg("--out")
        .arg(&conv)
        .output()
        .unwrap();
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let (crows, meta, _) =
        read_all(std::io::BufReader::new(std::fs::File::open(&conv).unwrap())).unwrap();
    assert!(meta
        .truth_description()
        .unwrap()
        .contains("not ground truth"));
    let conv_imu: Vec<ImuSample> = crows
        .iter()
        .filter_map(|r| match r {
            ReplayRecord::Imu(s) => Some(*s),
            _ => None,
        })
        .collect();
    assert_eq!(conv_imu.len(), got.len());
    for (a, b) in conv_imu.iter().zip(&got) {
        assert_eq!(a.t_us, b.t_us);
        let (wa, fa) = a.rate_and_force();
        let (wb, fb) = b.rate_and_force();
        for i in 0..3 {
            // The CSV writer keeps enough digits for a float32's value.
            assert!(close(wa[i], wb[i], f32_tol(wb[i])) && close(fa[i], fb[i], f32_tol(fb[i])));
        }
    }
    let conv_gnss = crows
        .iter()
        .filter(|r| matches!(r, ReplayRecord::Gnss(_)))
        .count();
    assert_eq!(conv_gnss, got_gnss.len());

    // --- The solution: live samples → eskf equals the rows → eskf (replay), where the
    // link carried the same data.
    let lost: std::collections::HashSet<(String, u64)> = sum["gap_rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r[0].as_str().unwrap().to_string(), r[1].as_u64().unwrap()))
        .collect();
    let gone =
        |k: &str, t: u64| lost.contains(&(k.to_string(), t)) || (k == "imu" && t == corrupted);
    // What GPS_RAW_INT carries of a fix (no vertical velocity, UTC from SYSTEM_TIME on
    // another date than the file's): compared without UTC and vertical velocity.
    let as_sent = |g: &GnssFix| GnssFix {
        utc: None,
        vel_d_mps: None,
        hdop: None,
        vdop: None,
        pdop: None,
        height_msl_m: None,
        ground_speed_mps: None,
        course_deg: None,
        ..*g
    };
    let solve = |feed: &mut Feed| {
        let mut e = ekf_worker::registry::create("eskf", "x").unwrap();
        let mut out = Vec::new();
        feed(e.as_mut(), &mut out);
        out
    };
    let live = solve(&mut |e, out| {
        for ev in &events {
            match ev {
                Event::Imu(s) => {
                    let s = ImuSample {
                        t_us: s.t_us - BOOT_OFFSET_US,
                        ..*s
                    };
                    let _ = e.feed_imu(&s);
                    out.push((s.t_us, e.state()));
                }
                Event::Gnss(g) => {
                    let _ = e.feed_gnss(&as_sent(&GnssFix {
                        t_us: g.t_us - BOOT_OFFSET_US,
                        ..*g
                    }));
                }
                Event::Baro(b) => {
                    let _ = e.feed_baro(&BaroSample {
                        t_us: b.t_us - BOOT_OFFSET_US,
                        ..*b
                    });
                }
                Event::Mag(m) => {
                    let _ = e.feed_mag(&MagSample {
                        t_us: m.t_us - BOOT_OFFSET_US,
                        ..*m
                    });
                }
                _ => {}
            }
        }
    });
    let replay = solve(&mut |e, out| {
        for r in &rows {
            match r {
                ReplayRecord::Imu(s) if !gone("imu", s.t_us) => {
                    // HIGHRES_IMU carries rates: the row's increments over their interval.
                    let (w, f) = s.rate_and_force();
                    let s = ImuSample {
                        data: common::msg::ImuData::Rate {
                            gyro_rad_s: w,
                            accel_mps2: f,
                        },
                        ..*s
                    };
                    let _ = e.feed_imu(&s);
                    out.push((s.t_us, e.state()));
                }
                ReplayRecord::Gnss(g) if !gone("gnss", g.t_us) => {
                    let _ = e.feed_gnss(&as_sent(g));
                }
                ReplayRecord::Baro(b) if !gone("baro", b.t_us) => {
                    let _ = e.feed_baro(&BaroSample {
                        t_us: b.t_us / 1000 * 1000,
                        ..*b
                    });
                }
                ReplayRecord::Mag(m) if !gone("mag", m.t_us) => {
                    let _ = e.feed_mag(m);
                }
                _ => {}
            }
        }
    });
    assert_eq!(live.len(), replay.len());
    let (mut att_max, mut att_s2, mut pos_max, mut n) = (0.0f64, 0.0f64, 0.0f64, 0);
    for ((ta, a), (tb, b)) in live.iter().zip(&replay) {
        assert_eq!(ta, tb);
        assert_eq!(a.status, b.status, "status at {ta}");
        if a.status == common::msg::SolutionStatus::Invalid {
            continue;
        }
        let d: f64 = a.quat_nb.iter().zip(&b.quat_nb).map(|(x, y)| x * y).sum();
        let da = (2.0 * d.abs().min(1.0).acos()).to_degrees();
        att_max = att_max.max(da);
        att_s2 += da * da;
        let (dn, de) = (
            (a.lat_deg - b.lat_deg) * 111_320.0,
            (a.lon_deg - b.lon_deg) * 111_320.0 * a.lat_deg.to_radians().cos(),
        );
        pos_max = pos_max.max(dn.hypot(de));
        n += 1;
    }
    let att_rms = (att_s2 / f64::from(n.max(1))).sqrt();
    eprintln!(
        "eskf, live MAVLink vs replay: {n} solutions, attitude max {att_max:.4}° rms \
         {att_rms:.4}°, horizontal max {pos_max:.4} m"
    );
    assert!(n > 500, "{n} solutions compared");
    // What the link rounds (GNSS velocity as speed and course in cm/s and 0.01°, position
    // in 1e-7°, floats) moves the aligning filter by a few hundredths of a degree
    // (measured: attitude max 0.145°, RMS 0.062°, horizontal 6 mm).
    assert!(
        att_max <= 0.25 && att_rms <= 0.1,
        "attitude differs by {att_max}° (rms {att_rms}°)"
    );
    assert!(pos_max <= 0.05, "position differs by {pos_max} m");
}
