//! The ULog importer on the three PX4 samples in `../shared/data` (see its README for
//! provenance and licence): the SITL log with the simulator's ground truth
//! (`--truth groundtruth|estimate`), the SITL mission log (estimate only) and the real
//! 2016 AUAV-X21 log in the old `sensor_combined` layout, whose magnetometer rides in
//! `sensor_combined`. Expected counts are from an independent reading of the files
//! (Python `struct` over the ULog definitions, as pyulog decodes them).

use common::replay::ReplayRecord;
use ground_station::ulog::{self, ImportOptions, TruthSource, TruthUsed};
use std::path::{Path, PathBuf};

fn shared(name: &str) -> Vec<u8> {
    let m = Path::new(env!("CARGO_MANIFEST_DIR"));
    let p = [
        m.join("../../shared/data"),
        m.join("../shared/data"),
        PathBuf::from("/work/shared/data"),
    ]
    .into_iter()
    .map(|d| d.join(name))
    .find(|p| p.exists())
    .unwrap_or_else(|| panic!("{name} not found in ../shared/data"));
    std::fs::read(p).unwrap()
}

fn truths(recs: &[ReplayRecord]) -> Vec<common::replay::Truth> {
    recs.iter()
        .filter_map(|r| match r {
            ReplayRecord::Truth(t) => Some(*t),
            _ => None,
        })
        .collect()
}

#[test]
fn sitl_log_with_ground_truth_uses_it_unless_asked_for_the_estimate() {
    let b = shared("px4-sitl-groundtruth.ulg");
    let (imp, err) = ulog::import(&b);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(imp.truth_used, TruthUsed::Groundtruth);
    assert!(imp.meta.truth[0].starts_with("simulator ground truth"));
    assert!(imp.superseded.contains(&"vehicle_attitude".to_string()));
    let t = truths(&imp.records);
    let att = t.iter().filter(|x| x.roll_deg.is_some()).count();
    let pos = t.iter().filter(|x| x.lat_deg.is_some()).count();
    let vel = t.iter().filter(|x| x.vn.is_some()).count();
    // vehicle_attitude_groundtruth 1078, vehicle_global_position_groundtruth 109,
    // vehicle_local_position_groundtruth 540 messages.
    assert_eq!((att, pos, vel), (1078, 109, 540));
    assert_eq!(t.len(), 1078 + 109 + 540);
    // The ground-truth position is PX4 SITL's default home (Zürich, 47.397° N 8.546° E);
    // the simulator logs `alt_ellipsoid` as 0, so the height is unknown, not 0 m.
    let p = t.iter().find(|x| x.lat_deg.is_some()).unwrap();
    assert!((p.lat_deg.unwrap() - 47.397).abs() < 0.01, "{p:?}");
    assert!((p.lon_deg.unwrap() - 8.546).abs() < 0.01, "{p:?}");
    assert!(p.h_m.is_none(), "{p:?}");
    // The replay file says so, and the offline replay calls it truth.
    let mut csv = Vec::new();
    let mut w = common::replay::ReplayWriter::with_meta(&mut csv, &imp.meta).unwrap();
    for r in &imp.records {
        w.write(r).unwrap();
    }
    w.finish().unwrap();
    let (_, meta, _) = common::replay::read_all(&csv[..]).unwrap();
    assert_eq!(ekf_worker::offline::reference_label(&meta), "truth");

    // `--truth estimate`: EKF2's vehicle_attitude (1730 messages), not ground truth.
    let (est, _) = ulog::import_with(
        &b,
        &ImportOptions {
            truth: TruthSource::Estimate,
        },
    );
    assert_eq!(est.truth_used, TruthUsed::Estimate);
    let t = truths(&est.records);
    assert_eq!(t.iter().filter(|x| x.roll_deg.is_some()).count(), 1730);
    assert!(est.meta.truth[0].contains("not ground truth"));
    // The two references agree to a few degrees (EKF2 tracks the simulator).
    let gt = truths(&imp.records);
    let (mut n, mut worst) = (0, 0.0f64);
    for e in t.iter().filter(|x| x.roll_deg.is_some()) {
        if let Some(g) = gt
            .iter()
            .rfind(|g| g.roll_deg.is_some() && g.t_us <= e.t_us)
        {
            if e.t_us - g.t_us < 20_000 {
                worst = worst.max((e.roll_deg.unwrap() - g.roll_deg.unwrap()).abs());
                n += 1;
            }
        }
    }
    assert!(n > 500 && worst < 5.0, "{n} {worst}");
}

#[test]
fn logs_without_ground_truth_keep_the_estimate_or_refuse_groundtruth() {
    let b = shared("px4-sitl-mission-events.ulg");
    let (imp, err) = ulog::import(&b);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(imp.truth_used, TruthUsed::Estimate);
    let (gt, _) = ulog::import_with(
        &b,
        &ImportOptions {
            truth: TruthSource::Groundtruth,
        },
    );
    assert_eq!(gt.truth_used, TruthUsed::None);
    assert!(truths(&gt.records).is_empty());
}

#[test]
fn old_sensor_combined_layout_gives_the_magnetometer() {
    let (imp, err) = ulog::import(&shared("px4-auav-x21-2016.ulg"));
    assert!(err.is_none(), "{err:?}");
    let mut imu = 0;
    let mut mag = Vec::new();
    let mut baro = 0;
    for r in &imp.records {
        match r {
            ReplayRecord::Imu(_) => imu += 1,
            ReplayRecord::Mag(m) => mag.push(*m),
            ReplayRecord::Baro(_) | ReplayRecord::BaroAlt(_) => baro += 1,
            _ => {}
        }
    }
    assert_eq!(imu, 17070);
    // 6759 distinct magnetometer samples (timestamp + magnetometer_timestamp_relative);
    // this log's barometer field is never valid (relative stamp 0x7fffffff).
    assert_eq!(mag.len(), 6759);
    assert_eq!(baro, 0);
    let b = mag
        .iter()
        .map(|m| m.field_ut.iter().map(|x| x * x).sum::<f64>().sqrt())
        .sum::<f64>()
        / mag.len() as f64;
    assert!((b - 48.18).abs() < 0.05, "{b}");
    assert!(mag.windows(2).all(|w| w[0].t_us < w[1].t_us));
}
