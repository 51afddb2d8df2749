//! PX4 ULog import on real PX4 logs (see `tests/data/README.md` for their origin and
//! licence). Expected counts come from an independent parser (pyulog 1.3).

use common::msg::FixType;
use common::replay::ReplayRecord;
use ground_station::ulog;

fn data(name: &str) -> Vec<u8> {
    std::fs::read(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data")
            .join(name),
    )
    .unwrap()
}

struct Split {
    imu: Vec<common::msg::ImuSample>,
    gnss: Vec<common::msg::GnssFix>,
    mag: Vec<common::msg::MagSample>,
    baro: Vec<common::msg::BaroSample>,
    truth: Vec<common::replay::Truth>,
}

fn split(recs: &[ReplayRecord]) -> Split {
    let mut s = Split {
        imu: vec![],
        gnss: vec![],
        mag: vec![],
        baro: vec![],
        truth: vec![],
    };
    for r in recs {
        match r {
            ReplayRecord::Imu(x) => s.imu.push(*x),
            ReplayRecord::Gnss(x) => s.gnss.push(*x),
            ReplayRecord::Mag(x) => s.mag.push(*x),
            ReplayRecord::Baro(x) => s.baro.push(*x),
            ReplayRecord::Truth(x) => s.truth.push(*x),
            other => panic!("unexpected record from a ULog: {other:?}"),
        }
    }
    s
}

fn accel_gyro(s: &common::msg::ImuSample) -> ([f64; 3], [f64; 3]) {
    match s.data {
        common::msg::ImuData::Rate {
            gyro_rad_s,
            accel_mps2,
        } => (accel_mps2, gyro_rad_s),
        common::msg::ImuData::Delta { .. } => panic!("ULog import gives rates"),
    }
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n as f64
}

#[test]
fn fmu_v5_flight_log_imports_every_sensor_once_with_plausible_values() {
    let (imp, err) = ulog::import(&data("px4-fmu-v5-sample-small.ulg"));
    assert!(err.is_none(), "{err:?}");
    // Topics read (instance 0) as pyulog counts them.
    for (topic, n) in [
        ("sensor_combined", 3627),
        ("vehicle_gps_position", 36),
        ("sensor_gps", 18),
        ("vehicle_magnetometer", 36),
        ("sensor_mag", 18),
        ("vehicle_air_data", 93),
        ("sensor_baro", 18),
        ("vehicle_attitude", 368),
        ("vehicle_global_position", 93),
    ] {
        assert_eq!(imp.counts.get(topic), Some(&n), "{topic}: {:?}", imp.counts);
    }
    assert_eq!(imp.superseded, ["sensor_baro", "sensor_gps", "sensor_mag"]);
    assert!(imp
        .info
        .iter()
        .any(|(k, v)| k.contains("ver_hw") && v == "PX4_FMU_V5"));
    let s = split(&imp.records);
    assert_eq!(s.imu.len(), 3627);
    assert_eq!(s.gnss.len(), 36);
    assert_eq!(s.mag.len(), 36);
    assert_eq!(s.baro.len(), 93);
    assert_eq!(s.truth.len(), 368 + 93);
    // Sorted by the PX4 boot clock; the IMU spans 18.4 s.
    assert!(imp.records.windows(2).all(|w| w[0].t_us() <= w[1].t_us()));
    let span = (s.imu.last().unwrap().t_us - s.imu[0].t_us) as f64 / 1e6;
    assert!((span - 18.4).abs() < 0.1, "{span}");
    // Specific force: mean z ≈ −g (FRD), a moving vehicle (rates up to 4 rad/s).
    let az = mean(s.imu.iter().map(|x| accel_gyro(x).0[2]));
    assert!((az + 9.768).abs() < 0.01, "{az}");
    let wmax = s
        .imu
        .iter()
        .map(|x| accel_gyro(x).1[2].abs())
        .fold(0.0, f64::max);
    assert!((wmax - 4.08).abs() < 0.01, "{wmax}");
    // GNSS: DGNSS fix near 20.04° N 110.31° E, 30–31 satellites, heights in metres.
    let g = &s.gnss[0];
    assert_eq!(g.fix, FixType::Dgnss);
    assert!((g.lat_deg - 20.038_111_5).abs() < 1e-6, "{}", g.lat_deg);
    assert!((g.lon_deg - 110.314_455_2).abs() < 1e-6, "{}", g.lon_deg);
    assert!((g.height_ellipsoid_m + 3.734).abs() < 1e-3);
    assert_eq!(g.height_msl_m, Some(8.239));
    assert!(s.gnss.iter().all(|g| (30..=31).contains(&g.num_sv)));
    assert!(g.hacc_m.is_some_and(|h| (h - 0.389).abs() < 1e-3));
    // Magnetometer gauss ×100 → µT: about 50 µT (0.497 G).
    let b = mean(
        s.mag
            .iter()
            .map(|m| m.field_ut.iter().map(|x| x * x).sum::<f64>().sqrt()),
    );
    assert!((b - 49.74).abs() < 0.05, "{b}");
    // Barometer: near sea level.
    assert!(s
        .baro
        .iter()
        .all(|b| (101_470.0..=101_544.0).contains(&b.pressure_pa)));
    // Reference: attitude rows and positions of the PX4 estimate.
    assert!(s.truth.iter().any(|t| t.roll_deg.is_some()));
    let p = s.truth.iter().find(|t| t.lat_deg.is_some()).unwrap();
    assert!((p.lat_deg.unwrap() - 20.038_111).abs() < 1e-5);
    assert!(imp.meta.truth[0].contains("not ground truth"));
}

#[test]
fn cubeorange_log_at_rest_imports_and_converts_with_the_command_line_tool() {
    let (imp, err) = ulog::import(&data("px4-cubeorange-sample-log-small.ulg"));
    assert!(err.is_none(), "{err:?}");
    for (topic, n) in [
        ("sensor_combined", 1298),
        ("vehicle_gps_position", 32),
        ("vehicle_magnetometer", 319),
        ("sensor_mag", 6),
        ("vehicle_air_data", 120),
        ("sensor_baro", 6),
        ("vehicle_attitude", 1298),
    ] {
        assert_eq!(imp.counts.get(topic), Some(&n), "{topic}: {:?}", imp.counts);
    }
    assert!(!imp.counts.contains_key("vehicle_global_position"));
    let s = split(&imp.records);
    assert_eq!(
        (
            s.imu.len(),
            s.gnss.len(),
            s.mag.len(),
            s.baro.len(),
            s.truth.len()
        ),
        (1298, 32, 319, 120, 1298)
    );
    // At rest: no rotation, specific force ≈ −g.
    assert!(s
        .imu
        .iter()
        .all(|x| accel_gyro(x).1.iter().all(|w| w.abs() < 0.02)));
    let az = mean(s.imu.iter().map(|x| accel_gyro(x).0[2]));
    assert!((az + 9.621).abs() < 0.01, "{az}");
    let g = &s.gnss[0];
    assert_eq!(g.fix, FixType::Fix3D);
    assert!((g.lat_deg - 63.417_062_2).abs() < 1e-6 && (g.lon_deg - 10.408_215_1).abs() < 1e-6);
    assert!((g.height_ellipsoid_m - 106.766).abs() < 1e-3);
    assert!(s.gnss.iter().all(|g| (14..=15).contains(&g.num_sv)));
    assert!(g.hdop.is_some());
    let b = mean(
        s.mag
            .iter()
            .map(|m| m.field_ut.iter().map(|x| x * x).sum::<f64>().sqrt()),
    );
    assert!((b - 45.0).abs() < 0.05, "{b}");

    // The command line writes replay CSV v1 that reads back with the same records.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("px4.csv");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_uavnav-ground"))
        .args(["ulog-to-replay", "--input"])
        .arg(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("tests/data/px4-cubeorange-sample-log-small.ulg"),
        )
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let stderr = String::from_utf8_lossy(&st.stderr);
    assert!(
        stderr.contains("not used (a preferred topic is present)"),
        "{stderr}"
    );
    let f = std::io::BufReader::new(std::fs::File::open(&out).unwrap());
    let (back, meta, warnings) = common::replay::read_all(f).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(back.len(), imp.records.len());
    assert!(meta
        .source
        .iter()
        .any(|l| l.contains("CUBEPILOT_CUBEORANGE")));
    let bs = split(&back);
    assert_eq!(bs.imu, s.imu);
    assert_eq!(bs.mag, s.mag);
}
