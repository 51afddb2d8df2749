//! The real `mavlink-gateway` binary, fed a selected solution (with a selector switch) and
//! a GNSS fix from JSON lines, sends to a ground-station and an autopilot UDP port;
//! pymavlink (`tests/py/gcs_check.py`) decodes every frame and checks framing, CRC-extra,
//! message sets, rates within 5 %, values against the input, and the staleness policy
//! after the input stops.
//!
//! Skipped without python3 + pymavlink unless `UAVNAV_REQUIRE_PY` is set (CI sets it).

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};

use common::msg::{
    name, FixType, GnssFix, NavFlags, NavSigma, NavState, SelectReason, SelectedNav,
    SolutionStatus, TestRatios, UtcTime,
};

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

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn nav(k: u32, id: &str) -> NavState {
    let yaw: f64 = 45.0;
    let q = common::geo::euler_to_quat(
        (2.0 + 0.1 * k as f64).to_radians(),
        (-1.0f64).to_radians(),
        f64::to_radians(yaw),
    );
    NavState {
        t_us: 1_000_000 + u64::from(k) * 20_000,
        estimator_id: name(id).unwrap(),
        variant: name("eskf").unwrap(),
        status: SolutionStatus::Valid,
        flags: NavFlags(
            NavFlags::ATTITUDE_VALID
                | NavFlags::HEADING_VALID
                | NavFlags::VELOCITY_VALID
                | NavFlags::POSITION_VALID
                | NavFlags::HEIGHT_VALID
                | NavFlags::ALIGNED,
        ),
        quat_nb: q,
        roll_deg: 2.0 + 0.1 * k as f64,
        pitch_deg: -1.0,
        yaw_deg: yaw,
        vel_ned_mps: [10.0, 10.0, -0.5],
        vel_body_mps: [14.1, 0.0, -0.5],
        lat_deg: 48.1 + 1e-6 * k as f64,
        lon_deg: 11.5 + 1e-6 * k as f64,
        height_m: 600.0 + 0.01 * k as f64,
        rate_body_rad_s: [0.01, -0.02, 0.03],
        sigma: NavSigma {
            pos_ned_m: [1.2, 0.9, 2.5],
            vel_ned_mps: [0.1, 0.12, 0.2],
            att_rad: [0.01, 0.01, 0.03],
            gyro_bias_rad_s: [1e-4; 3],
            ..Default::default()
        },
        test_ratios: TestRatios {
            gnss_pos: Some(0.36),
            gnss_vel: Some(0.2),
            height: Some(0.1),
            mag: None,
            heading: Some(0.05),
        },
        ..Default::default()
    }
}

#[test]
fn pymavlink_decodes_everything_the_gateway_sends() {
    if !pymavlink_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("in.jsonl");
    let mut f = std::fs::File::create(&jsonl).unwrap();
    let fix = GnssFix {
        t_us: 1_000_000,
        utc: Some(UtcTime {
            year: 2026,
            month: 12,
            day: 12,
            ..Default::default()
        }),
        fix: FixType::Fix3D,
        num_sv: 13,
        lat_deg: 48.1,
        lon_deg: 11.5,
        height_ellipsoid_m: 600.0,
        height_msl_m: Some(552.5),
        hacc_m: Some(1.1),
        vacc_m: Some(1.9),
        sacc_mps: Some(0.15),
        hdop: Some(0.7),
        vdop: Some(1.0),
        ..Default::default()
    };
    // 3 s at 50 Hz; at 1.5 s the selector switches to another estimator.
    for k in 0..150u32 {
        let at_ms = f64::from(k) * 20.0;
        if k % 10 == 0 {
            writeln!(f, "{}", serde_json::json!({"at_ms": at_ms, "gnss": fix})).unwrap();
        }
        let s = if k < 75 {
            SelectedNav {
                nav: nav(k, "eskf-a"),
                ..Default::default()
            }
        } else {
            SelectedNav {
                nav: nav(k, "eskf-b"),
                switches: 1,
                reason: SelectReason::Better,
                manual: false,
            }
        };
        writeln!(f, "{}", serde_json::json!({"at_ms": at_ms, "selected": s})).unwrap();
    }
    drop(f);
    let (gcs, ap) = (free_udp_port(), free_udp_port());
    let rates = serde_json::json!({
        "HEARTBEAT": 1.0, "ATTITUDE": 20.0, "ATTITUDE_QUATERNION": 10.0,
        "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0, "EKF_STATUS_REPORT": 2.0,
        "NAMED_VALUE_FLOAT": 2.0, "GPS_INPUT": 5.0, "ODOMETRY": 20.0,
    });
    let mut py = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/py/gcs_check.py"
        ))
        .args(["--gcs-port", &gcs.to_string(), "--ap-port", &ap.to_string()])
        .arg("--jsonl")
        .arg(&jsonl)
        .args(["--seconds", "5.5", "--rates", &rates.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(py.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "READY");
    let gw = Command::new(env!("CARGO_BIN_EXE_mavlink-gateway"))
        .arg("--jsonl")
        .arg(&jsonl)
        .args(["--gcs", &format!("udpout:127.0.0.1:{gcs}")])
        .args(["--autopilot", &format!("udpout:127.0.0.1:{ap}")])
        .args(["--odometry-hz", "20", "--linger-ms", "2200", "--report"])
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&gw.stderr);
    assert!(gw.status.success(), "{log}");
    let report: serde_json::Value = serde_json::from_slice(&gw.stdout).unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut out, &mut rest).unwrap();
    let st = py.wait().unwrap();
    eprintln!("gateway report: {report}\npymavlink: {rest}");
    assert!(
        st.success(),
        "pymavlink checks failed: {rest}\ngateway log:\n{log}"
    );
    assert_eq!(report["nav"], "lost");
    assert_eq!(report["gateway"]["switches"], 1);
    assert_eq!(report["gateway"]["rejected_inputs"], 0);
}
