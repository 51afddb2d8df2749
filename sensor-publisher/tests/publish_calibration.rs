//! The real `sensor-publisher` binary with `--calibration`: every published IMU and
//! magnetometer sample equals the calibration applied to the uncorrected sample of the
//! same (seeded) run, the status counts the corrections, an invalid file is refused at
//! start, and `cmd/<node>/calibration` describes the file in use, refuses an invalid one
//! (the old one stays in use) and swaps in a valid one.
#![cfg(feature = "zenoh")]

mod support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::keys::RawTopic;
use common::msg::{ImuSample, MagSample};
use sensor_publisher::calib::file::{CalibrationFile, Corrector};
use support::{hub, Hub};

const CAL_A: &str = r#"
schema = "uavnav-calibration"
version = 1
device = "test unit A"

[accel]
bias_mps2 = [0.5, -0.3, 2.0]
scale = [1.01, 0.99, 1.0]
misalignment = [0.0, 0.0, 0.0]

[gyro]
bias_rad_s = [0.1, -0.05, 0.2]
scale = [1.0, 1.0, 1.0]
nonorthogonality = [0.0, 0.0, 0.0]
mounting = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]

[mag]
hard_iron_ut = [10.0, -5.0, 3.0]
soft_iron = [[1.1, 0.0, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, 1.0]]
field_ut = 49.0
"#;

/// Only an accelerometer section, with a bias far from file A's.
const CAL_B: &str = r#"
schema = "uavnav-calibration"
version = 1

[accel]
bias_mps2 = [0.0, 0.0, -6.0]
scale = [1.0, 1.0, 1.0]
misalignment = [0.0, 0.0, 0.0]
"#;

/// Scale factor outside the accepted 0.5..2.
const CAL_BAD: &str = r#"
schema = "uavnav-calibration"
version = 1

[accel]
bias_mps2 = [0.0, 0.0, 0.0]
scale = [3.0, 1.0, 1.0]
misalignment = [0.0, 0.0, 0.0]
"#;

/// IMU (rate, force) by time stamp.
type ImuRun = BTreeMap<u64, ([f64; 3], [f64; 3])>;
/// Magnetometer field by time stamp.
type MagRun = BTreeMap<u64, [f64; 3]>;
type Samples = Arc<Mutex<ImuRun>>;

fn publisher(h: &Hub, vehicle: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sensor-publisher"));
    c.args(["--source", "sim:static", "--imu-rate", "200", "--seed", "7"])
        .args(["--start-delay-ms", "1500", "--vehicle", vehicle])
        .args(["--connect", &h.endpoint])
        .args(extra)
        .stdin(Stdio::null());
    c
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

/// Runs one fast 3 s simulation; returns IMU (rate, force) and magnetometer samples by
/// time stamp, and the last status.
fn run(h: &Hub, vehicle: &str, extra: &[&str]) -> (ImuRun, MagRun, serde_json::Value) {
    let k = h.bus.keys().clone();
    let imu: Samples = Arc::default();
    let i2 = imu.clone();
    let (_s1, _) =
        h.rt.block_on(
            h.bus
                .subscribe::<ImuSample, _>(&k.raw(RawTopic::Imu), move |r| {
                    i2.lock()
                        .unwrap()
                        .insert(r.msg.t_us, r.msg.rate_and_force());
                }),
        )
        .unwrap();
    let mag = Arc::new(Mutex::new(BTreeMap::new()));
    let m2 = mag.clone();
    let (_s2, _) =
        h.rt.block_on(
            h.bus
                .subscribe::<MagSample, _>(&k.raw(RawTopic::Mag), move |r| {
                    m2.lock().unwrap().insert(r.msg.t_us, r.msg.field_ut);
                }),
        )
        .unwrap();
    let status = Arc::new(Mutex::new(None::<serde_json::Value>));
    let s2 = status.clone();
    let _s3 =
        h.rt.block_on(async {
            h.bus
                .session()
                .declare_subscriber(k.status("sensors"))
                .callback(move |s| {
                    if let Ok(v) = serde_json::from_slice(&s.payload().to_bytes()) {
                        *s2.lock().unwrap() = Some(v);
                    }
                })
                .await
        })
        .unwrap();
    support::run_to_end(publisher(h, vehicle, &["--duration", "3", "--fast"]).args(extra));
    let st = status.lock().unwrap().clone().expect("no status/sensors");
    let i = imu.lock().unwrap().clone();
    let m = mag.lock().unwrap().clone();
    (i, m, st)
}

fn close(a: [f64; 3], b: [f64; 3]) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= 1e-9 * (1.0 + y.abs()))
}

#[test]
fn published_samples_are_the_corrected_ones() {
    let dir = tempfile::tempdir().unwrap();
    let cal_a = write(dir.path(), "a.toml", CAL_A);
    let h = hub("caltest1");
    let (raw_imu, raw_mag, _) = run(&h, "caltest1", &[]);
    let (cor_imu, cor_mag, st) = run(&h, "caltest1", &["--calibration", &cal_a]);
    assert!(raw_imu.len() >= 550, "only {} IMU samples", raw_imu.len());
    assert!(!raw_mag.is_empty(), "no magnetometer samples");
    assert_eq!(raw_imu.len(), cor_imu.len());
    assert_eq!(raw_mag.len(), cor_mag.len());

    let c = Corrector::new(&CalibrationFile::from_toml(CAL_A).unwrap()).unwrap();
    for (t, (w, f)) in &raw_imu {
        let s = ImuSample {
            t_us: *t,
            data: common::msg::ImuData::Rate {
                gyro_rad_s: *w,
                accel_mps2: *f,
            },
            temp_c: None,
            clip: Default::default(),
        };
        let (we, fe) = c.imu(&s).rate_and_force();
        let (wp, fp) = cor_imu
            .get(t)
            .expect("IMU sample missing in the corrected run");
        assert!(close(*wp, we), "t {t}: gyro {wp:?} != {we:?} (raw {w:?})");
        assert!(close(*fp, fe), "t {t}: accel {fp:?} != {fe:?} (raw {f:?})");
        // The bias is visible: the corrected run differs from the raw one.
        assert!(
            (fp[2] - f[2] + 2.0).abs() < 1e-6,
            "accel z bias not removed"
        );
    }
    for (t, m) in &raw_mag {
        let e = c
            .mag(&MagSample {
                t_us: *t,
                field_ut: *m,
            })
            .field_ut;
        let p = cor_mag.get(t).expect("mag sample missing");
        assert!(close(*p, e), "t {t}: mag {p:?} != {e:?}");
    }
    assert_eq!(st["finished"], true, "{st}");
    assert_eq!(st["calibration"], cal_a.as_str(), "{st}");
    assert_eq!(
        st["corrected"]["imu"].as_u64(),
        Some(cor_imu.len() as u64),
        "{st}"
    );
    assert_eq!(
        st["corrected"]["mag"].as_u64(),
        Some(cor_mag.len() as u64),
        "{st}"
    );
}

#[test]
fn invalid_calibration_is_refused_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let bad = write(dir.path(), "bad.toml", CAL_BAD);
    let out = Command::new(env!("CARGO_BIN_EXE_sensor-publisher"))
        .args(["--source", "sim:static", "--duration", "1", "--fast"])
        .args(["--calibration", &bad])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("accel.scale"), "{err}");
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn calibration_query_shows_refuses_and_swaps() {
    let dir = tempfile::tempdir().unwrap();
    let cal_a = write(dir.path(), "a.toml", CAL_A);
    let cal_b = write(dir.path(), "b.toml", CAL_B);
    let bad = write(dir.path(), "bad.toml", CAL_BAD);
    let h = hub("caltest2");
    let k = h.bus.keys().clone();
    let accel_z: Arc<Mutex<Vec<f64>>> = Arc::default();
    let a2 = accel_z.clone();
    let (_s1, _) =
        h.rt.block_on(
            h.bus
                .subscribe::<ImuSample, _>(&k.raw(RawTopic::Imu), move |r| {
                    a2.lock().unwrap().push(r.msg.rate_and_force().1[2]);
                }),
        )
        .unwrap();
    let _child = Kill(
        publisher(
            &h,
            "caltest2",
            &["--duration", "60", "--calibration", &cal_a],
        )
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap(),
    );
    let key = k.cmd("sensors", "calibration");
    let query = |body: Option<serde_json::Value>| {
        let t0 = Instant::now();
        loop {
            match h.rt.block_on(
                h.bus
                    .query_json(&key, body.as_ref(), Duration::from_secs(2)),
            ) {
                Ok(mut r) => return r.remove(0).1,
                Err(_) if t0.elapsed() < Duration::from_secs(30) => {
                    std::thread::sleep(Duration::from_millis(200));
                }
                Err(e) => panic!("no reply from {key}: {e}"),
            }
        }
    };
    let mean_z = || {
        std::thread::sleep(Duration::from_millis(300));
        accel_z.lock().unwrap().clear();
        std::thread::sleep(Duration::from_millis(500));
        let v = accel_z.lock().unwrap().clone();
        assert!(v.len() > 20, "only {} IMU samples", v.len());
        v.iter().sum::<f64>() / v.len() as f64
    };

    // The queryable exists before the start delay ends; wait for the samples.
    let t0 = Instant::now();
    while accel_z.lock().unwrap().is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(30), "no IMU samples");
        std::thread::sleep(Duration::from_millis(100));
    }
    let shown = query(None).unwrap();
    assert_eq!(shown["file"], cal_a.as_str(), "{shown}");
    assert_eq!(shown["version"], 1, "{shown}");
    assert_eq!(shown["device"], "test unit A", "{shown}");
    assert_eq!(
        shown["sections"],
        serde_json::json!(["accel", "gyro", "mag"])
    );
    assert_eq!(shown["accel"]["bias_mps2"][2], 2.0, "{shown}");
    let z_a = mean_z();

    let refused = query(Some(serde_json::json!({ "load": bad })));
    let msg = refused.expect_err("an invalid file was accepted");
    assert!(msg.contains("accel.scale"), "{msg}");
    let still = query(None).unwrap();
    assert_eq!(still["file"], cal_a.as_str(), "{still}");
    assert!(
        (mean_z() - z_a).abs() < 0.5,
        "correction changed after a refusal"
    );

    let missing = query(Some(serde_json::json!({ "load": "/nonexistent/cal.toml" })));
    assert!(missing.is_err());

    let ok = query(Some(serde_json::json!({ "load": cal_b }))).unwrap();
    assert_eq!(ok["ok"], true, "{ok}");
    assert_eq!(ok["file"], cal_b.as_str(), "{ok}");
    let now = query(None).unwrap();
    assert_eq!(now["file"], cal_b.as_str(), "{now}");
    assert_eq!(now["sections"], serde_json::json!(["accel"]));
    // A: z − 2, B: z + 6 (unit scales on z in both files).
    let z_b = mean_z();
    assert!(
        (z_b - z_a - 8.0).abs() < 0.3,
        "mean accel z {z_a} with A, {z_b} with B"
    );
}
