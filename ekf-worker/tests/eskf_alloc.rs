//! The `eskf` is allocation-free per step: a counting global allocator shows that feeding
//! IMU, GNSS, barometer and magnetometer samples (with fusion on the delayed horizon,
//! output corrections and periodic re-propagation) and reading the state allocate nothing
//! once the filter runs.

mod eskf_support;

use common::msg::SolutionStatus;
use ekf_worker::estimator::Estimator;
use eskf_support::*;

#[global_allocator]
static GLOBAL: testkit::CountingAlloc = testkit::CountingAlloc;

#[test]
fn steps_and_fusions_do_not_allocate() {
    let sc = circuit(150.0, 7);
    let mut f = filter_for(&sc);
    // Alignment, GNSS settling and the first resets happen before counting.
    let i = feed_until(&mut f, &sc, 0, 60.0);
    assert_eq!(f.state().status, SolutionStatus::Valid);
    let steps0 = f.counters().filter_steps;
    let fused0 = f.counters().mag_3d;
    testkit::count_allocations_here();
    let a0 = testkit::allocations();
    let mut fed = 0usize;
    let mut last = None;
    // 90 s: every aiding source, a straight leg and turns.
    for e in &sc.events[i..] {
        feed(&mut f, e);
        fed += 1;
        if fed % 10 == 0 {
            last = Some(f.state());
        }
    }
    let n = testkit::allocations() - a0;
    let steps = f.counters().filter_steps - steps0;
    let fused = f.counters().mag_3d - fused0;
    println!("{fed} events, {steps} filter steps, {fused} mag fusions: {n} allocations");
    assert!(steps > 8_000 && fused > 4_000, "{steps} {fused}");
    assert_eq!(last.unwrap().status, SolutionStatus::Valid);
    assert_eq!(n, 0, "allocations while running");
}
