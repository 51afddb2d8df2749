//! End-to-end offline replay: the recorded PX4 flight (reference = PX4's own estimate)
//! and a generated flight with ground truth, through the library and the binary.

#[path = "thesis_support/mod.rs"]
mod thesis_support;

use std::io::Cursor;
use std::path::PathBuf;

use ekf_worker::offline::{self, Outage, ReplayOptions, OUTPUT_HEADER};
use thesis_support::{write_replay, Plan};

fn px4_file() -> PathBuf {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let candidates = [
        manifest.join("../../shared/data/px4-octocopter-2015.csv"),
        manifest.join("../shared/data/px4-octocopter-2015.csv"),
        PathBuf::from("/work/shared/data/px4-octocopter-2015.csv"),
    ];
    candidates
        .iter()
        .find(|p| p.exists())
        .cloned()
        .unwrap_or_else(|| panic!("px4-octocopter-2015.csv not found in {candidates:?}"))
}

/// Every output row has the header's width and no non-finite number.
fn check_csv(text: &str) -> usize {
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(OUTPUT_HEADER));
    let width = OUTPUT_HEADER.split(',').count();
    let mut n = 0;
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), width, "{l}");
        for x in f {
            if !x.is_empty() {
                let v: f64 = x.parse().unwrap_or_else(|_| panic!("`{x}` in {l}"));
                assert!(v.is_finite(), "{l}");
            }
        }
        n += 1;
    }
    n
}

#[test]
fn px4_flight_replays_against_its_reference() {
    let data = std::fs::read(px4_file()).unwrap();
    let mut out = Vec::new();
    let opts = ReplayOptions {
        keep_series: true,
        ..Default::default()
    };
    let rep = offline::run(Cursor::new(data), &opts, &mut out, &mut |_| {}).unwrap();
    let text = String::from_utf8(out).unwrap();
    let rows = check_csv(&text);
    assert_eq!(rows as u64, rep.counts.imu);
    assert_eq!(rep.counts.imu, 5742);
    let s = &rep.summary;
    // The file's truth rows are PX4's own estimates: never called truth.
    assert_eq!(s.reference_label, "reference");
    assert!(s.table().contains("reference"));
    assert!(!s.table().contains("truth ("));
    let h = s.errors.horizontal_position_m.unwrap();
    let roll = s.errors.roll_deg.unwrap();
    let pitch = s.errors.pitch_deg.unwrap();
    eprintln!("{}", s.table());
    assert!(h.n > 5000);
    assert!(h.rms < 5.0, "{h:?}");
    assert!(roll.rms < 3.0 && pitch.rms < 3.0, "{roll:?} {pitch:?}");
    // The reference has no height: vertical error is not reported.
    assert!(s.errors.vertical_position_m.is_none());
    // A multicopter below 8 m/s never gives the thesis filter a heading.
    assert!(s.time_to_aligned_s.is_none());
    assert!(s.errors.yaw_deg.is_none());
    let json = serde_json::to_string(s).unwrap();
    assert!(json.contains("\"reference_label\":\"reference\""));
    let dir = tempfile::tempdir().unwrap();
    let files = offline::plots::write_all(&rep, dir.path()).unwrap();
    assert_eq!(files.len(), 5);
    for f in files {
        let svg = std::fs::read_to_string(f).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("<polyline"));
    }
}

fn short_flight_csv(seed: u64) -> Vec<u8> {
    let flight = Plan::circuit(150.0, seed).fly(100.0, 5.0);
    let mut v = Vec::new();
    write_replay(&flight, &mut v, 5);
    v
}

#[test]
fn generated_flight_with_truth_and_an_outage() {
    let data = short_flight_csv(21);
    let mut out = Vec::new();
    let opts = ReplayOptions {
        outages: vec![Outage {
            start_s: 100.0,
            duration_s: 30.0,
        }],
        rate_hz: Some(10.0),
        ..Default::default()
    };
    let rep = offline::run(Cursor::new(data), &opts, &mut out, &mut |_| {}).unwrap();
    let rows = check_csv(&String::from_utf8(out).unwrap());
    assert!((1495..=1505).contains(&rows), "{rows}");
    let s = &rep.summary;
    eprintln!("{}", s.table());
    assert_eq!(s.reference_label, "truth");
    assert!(rep.counts.gnss_dropped >= 149 && rep.counts.gnss_dropped <= 151);
    let o = s.outages[0];
    let end = o.horizontal_error_end_m.unwrap();
    assert!(end > 0.0 && end < 150.0, "{o:?}");
    assert!(o.max_horizontal_m.unwrap() >= end);
    let e = &s.errors;
    assert!(e.roll_deg.unwrap().rms < 1.0);
    assert!(e.yaw_deg.unwrap().rms < 5.0);
    assert!(e.vertical_position_m.unwrap().rms < 5.0);
    let c = &s.containment_3sigma;
    for (name, v) in [
        ("roll", c.roll),
        ("pitch", c.pitch),
        ("vertical", c.vertical_position),
    ] {
        let v = v.unwrap();
        assert!((0.0..=1.0).contains(&v), "{name} {v}");
    }
    // Disabling GNSS leaves the filter uninitialised: no epochs compared.
    let opts = ReplayOptions {
        no_gnss: true,
        ..Default::default()
    };
    let rep = offline::run(
        Cursor::new(short_flight_csv(21)),
        &opts,
        &mut Vec::new(),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(rep.summary.epochs_compared, 0);
    assert_eq!(rep.summary.final_status, Some(0));
}

#[test]
fn bad_variant_and_bad_file_are_typed_errors() {
    let opts = ReplayOptions {
        variant: "nope".into(),
        ..Default::default()
    };
    let r = offline::run(
        Cursor::new(short_flight_csv(1)),
        &opts,
        &mut Vec::new(),
        &mut |_| {},
    );
    assert!(matches!(r, Err(offline::OfflineError::Variant(_))));
    let r = offline::run(
        Cursor::new(b"not a replay file\n".to_vec()),
        &ReplayOptions::default(),
        &mut Vec::new(),
        &mut |_| {},
    );
    assert!(matches!(r, Err(offline::OfflineError::Input(_))));
    let r = offline::run(
        Cursor::new(b"# uavnav-replay v1\n0,baro,100000,\n".to_vec()),
        &ReplayOptions::default(),
        &mut Vec::new(),
        &mut |_| {},
    );
    assert!(matches!(r, Err(offline::OfflineError::NoImu)));
}

#[test]
fn command_line_replay() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("flight.csv");
    std::fs::write(&input, short_flight_csv(4)).unwrap();
    let output = dir.path().join("nav.csv");
    let summary = dir.path().join("summary.json");
    let plots = dir.path().join("plots");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_ekf-worker"))
        .args(["replay", "--input"])
        .arg(&input)
        .args(["--variant", "thesis", "--output"])
        .arg(&output)
        .args(["--gnss-outage", "100:30", "--rate", "5", "--no-mag"])
        .args(["--param", "gating=false", "--summary-json"])
        .arg(&summary)
        .arg("--plots")
        .arg(&plots)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let stdout = String::from_utf8_lossy(&st.stdout);
    assert!(stdout.contains("horizontal pos"), "{stdout}");
    let rows = check_csv(&std::fs::read_to_string(&output).unwrap());
    assert!((745..=755).contains(&rows), "{rows}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(j["reference_label"], "truth");
    assert!(j["outages"][0]["horizontal_error_end_m"].as_f64().unwrap() > 0.0);
    assert!(plots.join("errors.svg").exists());
    // Errors are reported, not panicked on.
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_ekf-worker"))
        .args(["replay", "--input", "/nonexistent.csv", "--output"])
        .arg(dir.path().join("x.csv"))
        .output()
        .unwrap();
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains("nonexistent"));
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_ekf-worker"))
        .args(["replay", "--input"])
        .arg(&input)
        .args(["--gnss-outage", "abc", "--output"])
        .arg(dir.path().join("x.csv"))
        .output()
        .unwrap();
    assert!(!st.status.success());
}

/// The eskf on the 2015 octocopter log (West Lafayette, IN) takes its declination from the
/// World Magnetic Model at the first fix and says so in the summary (text and JSON).
#[test]
fn eskf_replay_reports_the_declination_it_took_from_the_model() {
    let data = std::fs::read(px4_file()).unwrap();
    let opts = ReplayOptions {
        variant: "eskf".into(),
        ..Default::default()
    };
    let rep = offline::run(Cursor::new(data), &opts, &mut Vec::new(), &mut |_| {}).unwrap();
    let m = rep.summary.mag.expect("magnetometer report");
    assert_eq!(
        m.declination_source,
        Some(ekf_worker::estimator::DeclinationSource::Model)
    );
    // WMM2020 at 2020.0 for a 2015 flight (the model's span starts in 2020): ≈ −4.5°,
    // with the extra σ of five years' drift.
    let d = m.declination_deg.unwrap();
    assert!((-5.5..-3.5).contains(&d), "{d}");
    assert!(m.declination_sd_deg.unwrap() > 0.9);
    assert!(m.strength_deviation.unwrap() < 0.1 && !m.strength_failed);
    assert!(rep
        .summary
        .table()
        .contains("magnetometer: declination -4."));
    let json = serde_json::to_string(&rep.summary).unwrap();
    assert!(json.contains("\"declination_source\":\"model\""), "{json}");
}
