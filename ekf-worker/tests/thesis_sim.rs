//! The thesis EKF on the project's simulator (`sensor_publisher::sim`): a short seeded
//! `circuit` (take-off, climb, 30° bank turns) with the thesis' sensors, written to a
//! replay file and run through the offline replay, so that the same code path as
//! `ekf-worker replay` is tested. Bounds are generous (2–3× the figures measured when
//! they were set) so that noise does not make the test flaky while a broken filter fails.

use std::io::Cursor;

use ekf_worker::offline::{self, Outage, ReplayOptions};
use sensor_publisher::sim;

fn circuit_replay(seed: u64, duration_s: f64) -> Vec<u8> {
    let cfg = sim::scenario("circuit", seed)
        .unwrap()
        .with_duration(duration_s)
        .with_imu_rate(100.0)
        .with_truth_rate(10.0);
    let s = sim::Simulation::new(cfg).unwrap();
    let mut v = Vec::new();
    sim::write_replay(s, &mut v).unwrap();
    v
}

#[test]
fn thesis_on_the_simulated_circuit() {
    let data = circuit_replay(2016, 240.0);
    let run = |outages: Vec<Outage>| {
        let opts = ReplayOptions {
            outages,
            rate_hz: Some(10.0),
            ..Default::default()
        };
        offline::run(Cursor::new(&data), &opts, &mut std::io::sink(), &mut |_| {}).unwrap()
    };
    let rep = run(Vec::new());
    let s = &rep.summary;
    eprintln!("{}", s.table());
    assert_eq!(s.reference_label, "truth");
    assert!(s.time_to_aligned_s.is_some(), "heading never aligned");
    let e = &s.errors;
    let (roll, pitch, yaw) = (
        e.roll_deg.unwrap().rms,
        e.pitch_deg.unwrap().rms,
        e.yaw_deg.unwrap().rms,
    );
    let (h, v, vel) = (
        e.horizontal_position_m.unwrap().rms,
        e.vertical_position_m.unwrap().rms,
        e.velocity_mps.unwrap().rms,
    );
    assert!(roll < 1.0 && pitch < 1.0, "roll {roll} pitch {pitch}");
    assert!(yaw < 2.0, "yaw {yaw}");
    assert!(h < 5.0 && v < 8.0, "h {h} v {v}");
    assert!(vel < 0.6, "vel {vel}");
    let c = &s.containment_3sigma;
    assert!(c.roll.unwrap() > 0.9 && c.pitch.unwrap() > 0.9, "{c:?}");
    assert_eq!(rep.last_state.as_ref().unwrap().resets.reinit, 0);

    // A 30 s outage in flight is bridged (the thesis: "relatively accurate" position).
    let rep = run(vec![Outage {
        start_s: 150.0,
        duration_s: 30.0,
    }]);
    let o = rep.summary.outages[0];
    eprintln!("{}", rep.summary.table());
    let end = o.horizontal_error_end_m.unwrap();
    assert!(end < 200.0, "{o:?}");
    assert!(o.vertical_error_end_m.unwrap() < 20.0, "{o:?}");
}

/// Live order: the simulator delivers each GNSS fix 0.1 s after its time of validity.
/// Fused on arrival (the thesis) the along-track error grows; `gnss_delay_comp` removes
/// most of it.
#[test]
fn gnss_latency_on_arrival_and_compensated() {
    use common::geo::LocalNed;
    use ekf_worker::estimator::{Estimator, ParamValue};
    use ekf_worker::thesis::ThesisEkf;
    let cfg = || {
        sim::scenario("circuit", 7)
            .unwrap()
            .with_duration(240.0)
            .with_imu_rate(100.0)
            .with_truth_rate(10.0)
    };
    let mut rms = Vec::new();
    for comp in [false, true] {
        let mut ekf = ThesisEkf::new("t");
        ekf.set_param("gnss_delay_comp", ParamValue::Bool(comp))
            .unwrap();
        let mut frame: Option<LocalNed> = None;
        let (mut s2, mut n) = (0.0, 0u32);
        for ev in sim::Simulation::new(cfg()).unwrap() {
            match ev {
                sim::SimEvent::Imu(s) => ekf.feed_imu(&s).unwrap(),
                sim::SimEvent::Gnss { fix, .. } => ekf.feed_gnss(&fix).unwrap(),
                sim::SimEvent::Baro(b) => ekf.feed_baro(&b).unwrap(),
                sim::SimEvent::Truth(t) if t.t_us > 60_000_000 => {
                    let st = ekf.state();
                    let f = *frame.get_or_insert_with(|| LocalNed::new(t.lat_deg, t.lon_deg, 0.0));
                    let a = f.to_ned(st.lat_deg, st.lon_deg, 0.0);
                    let b = f.to_ned(t.lat_deg, t.lon_deg, 0.0);
                    s2 += (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
                    n += 1;
                }
                _ => {}
            }
        }
        rms.push((s2 / f64::from(n.max(1))).sqrt());
    }
    eprintln!(
        "horizontal RMS on arrival {:.2} m, compensated {:.2} m",
        rms[0], rms[1]
    );
    assert!(rms[1] < rms[0], "{rms:?}");
    // Compensated with one IMU sample's acceleration (its engine vibration at the fixes'
    // phase): 2.4 m; with its mean over about a latency (`LATENCY_ACCEL_TAU_S`): 0.76 m.
    assert!(rms[0] < 15.0 && rms[1] < 1.2, "{rms:?}");
}
