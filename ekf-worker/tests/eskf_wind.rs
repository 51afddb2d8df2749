//! Optional wind estimation (`wind = true`, fixed-wing): on a synthetic circuit flown in a
//! constant wind with zero sideslip, the wind states converge and the navigation stays as
//! accurate as without them; off by default (no wind in the output).

mod eskf_support;

use ekf_worker::eskf::synth::{self, RunOptions, SynthConfig};
use ekf_worker::eskf::Eskf;
use ekf_worker::estimator::{Estimator, ParamValue};
use eskf_support::*;

#[test]
fn wind_states_converge_in_a_circuit() {
    let wind = [6.0, -4.0];
    let sc = synth::generate(&SynthConfig {
        duration_s: 400.0,
        seed: 21,
        wind_ne_mps: wind,
        ..Default::default()
    });
    let opts = RunOptions {
        outages: vec![],
        eval_from_s: 60.0,
        eval_every: 4,
    };
    let mut off = filter_for(&sc);
    let r_off = synth::run(&mut off, &sc, &opts);
    assert_eq!(off.state().wind_ne_mps, None);

    let mut on = Eskf::with_params("eskf-wind", params_for(&sc));
    on.set_param("wind", ParamValue::Bool(true)).unwrap();
    let r_on = synth::run(&mut on, &sc, &opts);
    let s = on.state();
    let w = s.wind_ne_mps.expect("wind estimated");
    let err = (w[0] - wind[0]).hypot(w[1] - wind[1]);
    let sd = on.error_sigmas();
    println!(
        "wind estimate {w:?} (true {wind:?}), error {err:.2} m/s, σ {:.2}/{:.2} m/s, \
         sideslip fused {} rejected {}; with wind states: {r_on:?}; without: {r_off:?}",
        sd[25],
        sd[26],
        on.counters().sideslip_fused,
        on.counters().sideslip_rejected
    );
    assert!(on.counters().sideslip_fused > 1000);
    assert!(err < 1.0, "wind error {err} m/s");
    assert!(sd[25] < 1.0 && sd[26] < 1.0);
    assert!(err < 3.0 * sd[25].hypot(sd[26]) + 0.2, "inside its σ");
    // Navigation no worse with the wind states than without, but for the heading: the
    // magnetometer vouches for heading changes, not for the absolute heading (its
    // misalignment state, EQUATIONS.md §5), so through the zero-sideslip constraint a
    // wind error δw across the track turns the heading by δw / V (0.65 m/s at 50 m/s:
    // 0.7°). Measured: 0.47° RMS with the wind states, 0.17° without (before the
    // misalignment state 0.23° / 0.15°). Bound: within the simulator's heading target
    // with a third of it to spare, and honest.
    assert!(r_on.yaw_rms_deg <= 0.7, "{r_on:?}");
    assert!(r_on.within_3sigma_min >= 0.95, "{r_on:?}");
    assert!(
        r_on.vel_rms_mps <= r_off.vel_rms_mps * 1.2 + 0.01,
        "{r_on:?}"
    );
    assert!(
        r_on.pos_h_rms_m <= r_off.pos_h_rms_m * 1.2 + 0.1,
        "{r_on:?}"
    );
}
