//! The gateway's steady state costs no heap allocation per solution: inputs go to the
//! gateway thread unboxed, and the candump log's background writer reuses the buffers its
//! thread hands back. Counted on the gateway's thread (`testkit::CountingAlloc`) over a
//! second of a 500 Hz solution stream through [`Runner`] (frames on their CANaerospace
//! schedule) into a candump log written by a [`BackgroundWriter`]: a writer thread that
//! did not hand its buffers back would show here, as new buffers for the next flush.

use std::time::{Duration, Instant};

use can_gateway::backend::{BackgroundWriter, CandumpBackend};
use can_gateway::run::{Input, Runner};
use can_gateway::{Config, Gateway};
use common::msg::{NavFlags, NavState, SolutionStatus};

#[global_allocator]
static GLOBAL: testkit::CountingAlloc = testkit::CountingAlloc;

fn nav(k: u32) -> NavState {
    NavState {
        estimator_id: common::msg::name("eskf-a").unwrap(),
        status: SolutionStatus::Valid,
        flags: NavFlags(0x1F),
        quat_nb: [1.0, 0.0, 0.0, 0.0],
        pitch_deg: f64::from(k) * 0.01,
        roll_deg: 1.0,
        yaw_deg: 10.0,
        lat_deg: 48.0,
        lon_deg: 11.0,
        accel_body_mps2: [0.0, 0.0, -9.80665],
        ..Default::default()
    }
}

#[test]
fn a_solution_costs_no_allocation_in_the_steady_state() {
    let epoch = Instant::now();
    let writer = BackgroundWriter::new(Box::new(std::io::sink())).unwrap();
    let log = CandumpBackend::new(Box::new(writer), "can0", 0, "candump:sink");
    let mut runner = Runner::new(
        Gateway::new(Config::default(), 0).unwrap(),
        vec![Box::new(log)],
        epoch,
    );
    // The same bounded channel as the binary: slots allocated once.
    let (tx, rx) = std::sync::mpsc::sync_channel::<(Input, Instant)>(256);
    let k = std::cell::Cell::new(0u32);
    let mut run_for = |d: Duration, frames: &mut usize| {
        let end = Instant::now() + d;
        while Instant::now() < end {
            let now = Instant::now();
            tx.try_send((Input::Nav(nav(k.get())), now)).unwrap();
            k.set(k.get() + 1);
            while let Ok((i, at)) = rx.try_recv() {
                runner.input(i, at);
            }
            *frames += runner.step(now);
            std::thread::sleep(Duration::from_millis(2));
        }
    };
    // Warm up: every identifier's slot, the writer thread's first buffers.
    let mut warm = 0;
    run_for(Duration::from_millis(500), &mut warm);
    std::thread::sleep(Duration::from_millis(50));
    testkit::count_allocations_here();
    let (a0, n0) = (testkit::allocations(), k.get());
    let mut frames = 0;
    run_for(Duration::from_secs(1), &mut frames);
    let (allocs, solutions) = (testkit::allocations() - a0, k.get() - n0);
    eprintln!("{solutions} solutions, {frames} frames: {allocs} heap allocations");
    assert!(warm > 0 && frames > 500, "{frames} frames in 1 s");
    assert_eq!(
        allocs, 0,
        "{allocs} allocations for {solutions} solutions and {frames} frames"
    );
}
