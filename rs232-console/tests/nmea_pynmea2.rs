//! NMEA output checked by an independent parser (pynmea2). Skipped with a message when
//! pynmea2 is missing, unless `UAVNAV_REQUIRE_PY` is set (CI sets it).

use std::process::Command;

use common::msg::*;
use rs232_console::nmea_out::{epoch, Epoch, NmeaConfig};

fn have_pynmea2() -> bool {
    Command::new("python3")
        .args(["-c", "import pynmea2"])
        .status()
        .is_ok_and(|s| s.success())
}

#[test]
fn pynmea2_parses_and_matches() {
    if !have_pynmea2() {
        assert!(
            std::env::var_os("UAVNAV_REQUIRE_PY").is_none(),
            "pynmea2 is required (pip install pynmea2)"
        );
        eprintln!("skipping: python3 with pynmea2 not available");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut text = String::new();
    let mut states = Vec::new();
    let base = UtcTime {
        year: 2026,
        month: 12,
        day: 31,
        hour: 23,
        minute: 59,
        second: 58,
        nanos: 0,
    };
    let cfg = NmeaConfig::default();
    for k in 0..40u64 {
        let valid = k % 13 != 5;
        let lat = -60.0 + k as f64 * 3.1234567;
        let lon = -179.5 + k as f64 * 9.0123456;
        let vn = 30.0 * (k as f64 * 0.3).cos();
        let ve = 30.0 * (k as f64 * 0.3).sin();
        let nav = NavState {
            t_us: 1_000_000 + k * 100_000,
            status: if valid {
                SolutionStatus::Valid
            } else {
                SolutionStatus::Invalid
            },
            flags: NavFlags(if valid {
                NavFlags::POSITION_VALID
                    | NavFlags::ATTITUDE_VALID
                    | NavFlags::HEADING_VALID
                    | NavFlags::VELOCITY_VALID
                    | NavFlags::HEIGHT_VALID
                    | NavFlags::GNSS_FUSED
            } else {
                0
            }),
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            lat_deg: lat,
            lon_deg: lon,
            height_m: 300.0 + k as f64,
            vel_ned_mps: [vn, ve, 0.0],
            roll_deg: -20.0 + k as f64,
            pitch_deg: 5.0 - k as f64 * 0.25,
            yaw_deg: (k as f64 * 17.3) % 360.0,
            sigma: NavSigma {
                pos_ned_m: [1.5 + 0.01 * k as f64, 1.2, 2.5],
                att_rad: [0.002, 0.003, 0.01],
                ..Default::default()
            },
            ..Default::default()
        };
        let gnss = GnssFix {
            t_us: 1_000_000,
            utc: Some(base),
            fix: FixType::Fix3D,
            num_sv: 9,
            height_ellipsoid_m: 300.0,
            height_msl_m: Some(255.0),
            hdop: Some(1.1),
            pdop: Some(1.9),
            vdop: Some(1.5),
            lat_deg: lat,
            lon_deg: lon,
            ..Default::default()
        };
        let utc = base.advanced_by_us((nav.t_us - gnss.t_us) as i64);
        let e = Epoch {
            utc: Some(utc),
            nav: Some(&nav),
            gnss: Some(&gnss),
            first: false,
        };
        for s in epoch(&e, &cfg) {
            text += &s;
        }
        let speed = (vn * vn + ve * ve).sqrt();
        let date = if nav.t_us - 1_000_000 >= 2_000_000 {
            "2027-01-01"
        } else {
            "2026-12-31"
        };
        states.push(serde_json::json!({
            "valid": valid, "speed_mps": speed, "lat_deg": lat, "lon_deg": lon, "h_m": nav.height_m,
            "speed_kn": (speed * 3600.0 / 1852.0 * 100.0).round() / 100.0,
            "track_deg": (common::geo::wrap_360(ve.atan2(vn).to_degrees()) * 10.0).round() / 10.0,
            "yaw_deg": nav.yaw_deg, "pitch_deg": nav.pitch_deg, "roll_deg": nav.roll_deg,
            "sigma_pos_ned_m": nav.sigma.pos_ned_m,
            "date": date,
        }));
    }
    let sp = dir.path().join("out.nmea");
    let jp = dir.path().join("states.json");
    std::fs::write(&sp, text).unwrap();
    std::fs::write(&jp, serde_json::to_string(&states).unwrap()).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/py/check_nmea.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(&sp)
        .arg(&jp)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "pynmea2 check failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("ok: "));
}
