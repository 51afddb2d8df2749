//! The `thesis` filter is allocation-free per step: a counting global allocator shows that
//! feeding IMU samples (state step every sample, covariance step every 10 ms), GNSS fixes
//! (position, velocity and heading groups) and barometer samples, and reading the state,
//! allocate nothing once the filter runs.

mod thesis_support;

use common::msg::SolutionStatus;
use ekf_worker::estimator::Estimator;
use ekf_worker::thesis::ThesisEkf;
use thesis_support::{Event, Plan};

#[global_allocator]
static GLOBAL: testkit::CountingAlloc = testkit::CountingAlloc;

fn feed(f: &mut ThesisEkf, e: &Event) {
    match e {
        Event::Imu(s) => f.feed_imu(s).unwrap(),
        Event::Gnss(g) => f.feed_gnss(g).unwrap(),
        Event::Baro(b) => f.feed_baro(b).unwrap(),
    }
}

#[test]
fn steps_and_fusions_do_not_allocate() {
    let flight = Plan::circuit(150.0, 7).fly(200.0, 5.0);
    let mut f = ThesisEkf::new("thesis-alloc");
    // Levelling, initialisation and the heading alignment happen before counting.
    let start = flight
        .events
        .iter()
        .position(|e| matches!(e, Event::Imu(s) if s.t_us >= 60_000_000))
        .unwrap();
    for e in &flight.events[..start] {
        feed(&mut f, e);
    }
    assert!(f.heading_aligned());
    assert_eq!(f.state().status, SolutionStatus::Valid);
    testkit::count_allocations_here();
    let a0 = testkit::allocations();
    let (mut imu, mut gnss, mut baro) = (0usize, 0usize, 0usize);
    let mut last = None;
    // 90 s: every aiding source, straight legs and turns.
    for e in &flight.events[start..] {
        feed(&mut f, e);
        match e {
            Event::Imu(_) => imu += 1,
            Event::Gnss(_) => gnss += 1,
            Event::Baro(_) => baro += 1,
        }
        if imu % 10 == 0 {
            last = Some(f.state());
        }
    }
    let n = testkit::allocations() - a0;
    println!("{imu} IMU samples, {gnss} GNSS fixes, {baro} barometer samples: {n} allocations");
    assert!(
        imu > 17_000 && gnss > 400 && baro > 1_000,
        "{imu} {gnss} {baro}"
    );
    assert_eq!(last.unwrap().status, SolutionStatus::Valid);
    assert_eq!(f.state().resets.reinit, 0);
    assert_eq!(n, 0, "allocations while running");
}
