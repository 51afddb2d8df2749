//! Speed of the estimators: one predict step and one GNSS fusion for each variant, and
//! whole-flight replay throughput (IMU samples/s) on a 15-minute synthetic circuit with
//! the thesis unit's sensors, with the `fusion-nav` ESKF (crates.io 0.1.0) run on the same
//! input in the same binary, and, with the feature `px4`, PX4 EKF2 (the `px4` variant).
//! After the criterion runs, a direct timing pass prints the throughputs and their ratios.
//!
//! `cargo bench -p ekf-worker --no-default-features --bench estimators -- --warm-up-time 1 --measurement-time 3`
//! (add `--features px4` for EKF2).
//!
//! EKF2 cannot be cloned (a C++ object), so its step benchmarks drive one warmed-up
//! filter forward through the scenario instead of re-running a clone on the same
//! samples ([`px4_bench::Driver`]): a predict block is 20 IMU samples with no aiding
//! pending (aiding is withheld for 0.3 s before and during the timed blocks, then fed
//! again untimed so the filter stays aided); a GNSS fusion is one fix plus the 30 IMU
//! samples over which EKF2's delayed horizon (110 ms) reaches and fuses it, next to the
//! same 30 samples without the fix — the difference is the fusion.

use std::hint::black_box;
use std::time::Instant;

use common::msg::{GnssFix, ImuData, ImuSample};
use criterion::{BatchSize, Criterion, Throughput};
use ekf_worker::eskf::synth::{self, Scenario, SynthConfig, SynthEvent};
use ekf_worker::eskf::{Eskf, EskfParams};
use ekf_worker::estimator::Estimator;

fn scenario(seconds: f64) -> Scenario {
    synth::generate(&SynthConfig {
        duration_s: seconds,
        seed: 42,
        antenna_frd_m: [0.0; 3],
        ..Default::default()
    })
}

fn n_imu(sc: &Scenario) -> usize {
    sc.events
        .iter()
        .filter(|e| matches!(e, SynthEvent::Imu(..)))
        .count()
}

fn feed<E: Estimator + ?Sized>(est: &mut E, e: &SynthEvent) {
    let _ = match e {
        SynthEvent::Imu(s, _) => est.feed_imu(s),
        SynthEvent::Gnss(g) => est.feed_gnss(g),
        SynthEvent::Baro(b) => est.feed_baro(b),
        SynthEvent::Mag(m) => est.feed_mag(m),
    };
}

fn new_eskf() -> Box<dyn Estimator> {
    Box::new(Eskf::with_params("eskf-bench", EskfParams::default()))
}

fn new_thesis() -> Box<dyn Estimator> {
    ekf_worker::registry::create("thesis", "thesis-bench").expect("thesis variant")
}

/// The `px4` variant with the synthetic scenario's magnetic declination (instead of the
/// world magnetic model, which does not describe the synthetic field).
#[cfg(feature = "px4")]
fn new_px4_for(sc: &Scenario) -> ekf_worker::px4::Px4Ekf {
    use ekf_worker::estimator::ParamValue;
    let mut f = ekf_worker::px4::Px4Ekf::new("px4-bench");
    let mn = sc.config.mag_field_ned_ut;
    let _ = f.set_param("mag_decl_wmm", ParamValue::Bool(false));
    let _ = f.set_param(
        "mag_declination_deg",
        ParamValue::F64(mn[1].atan2(mn[0]).to_degrees()),
    );
    f
}

#[cfg(feature = "px4")]
mod px4_bench {
    use super::{black_box, feed, new_px4_for, Scenario, SynthEvent};
    use ekf_worker::estimator::Estimator;
    use ekf_worker::px4::Px4Ekf;
    use std::time::{Duration, Instant};

    fn t_of(e: &SynthEvent) -> u64 {
        match e {
            SynthEvent::Imu(s, _) => s.t_us,
            SynthEvent::Gnss(x) => x.t_us,
            SynthEvent::Baro(b) => b.t_us,
            SynthEvent::Mag(m) => m.t_us,
        }
    }

    /// One EKF2 filter moving forward through the scenario.
    pub struct Driver<'a> {
        sc: &'a Scenario,
        f: Px4Ekf,
        i: usize,
        blocks: u32,
    }

    impl<'a> Driver<'a> {
        /// A filter fed the first 120 s of the scenario.
        pub fn new(sc: &'a Scenario) -> Self {
            let mut d = Self {
                sc,
                f: new_px4_for(sc),
                i: 0,
                blocks: u32::MAX,
            };
            d.run(120_000_000, true);
            d
        }
        fn now(&self) -> u64 {
            self.sc.events.get(self.i).map_or(u64::MAX, t_of)
        }
        /// Start again when fewer than 30 s of the scenario are left.
        fn wrap(&mut self) {
            let end = self.sc.events.last().map_or(0, t_of);
            if self.now().saturating_add(30_000_000) > end {
                *self = Self::new(self.sc);
            }
        }
        /// Feed the events of the next `span_us` (all of them, or only the IMU).
        fn run(&mut self, span_us: u64, all: bool) {
            let until = self.now().saturating_add(span_us);
            while self.i < self.sc.events.len() && self.now() < until {
                let e = &self.sc.events[self.i];
                if all || matches!(e, SynthEvent::Imu(..)) {
                    feed(&mut self.f, e);
                }
                self.i += 1;
            }
        }
        /// Time the next `n` IMU samples (other events skipped).
        fn time_imu(&mut self, n: usize) -> Duration {
            let mut k = 0;
            let t0 = Instant::now();
            while k < n && self.i < self.sc.events.len() {
                if let SynthEvent::Imu(s, _) = &self.sc.events[self.i] {
                    let _ = black_box(self.f.feed_imu(s));
                    k += 1;
                }
                self.i += 1;
            }
            t0.elapsed()
        }
        /// One predict block of 20 IMU samples; every 40 blocks (4 s) the filter is fed
        /// 0.7 s of all sensors and 0.3 s of IMU only, untimed.
        pub fn predict_block(&mut self) -> Duration {
            if self.blocks >= 40 {
                self.wrap();
                self.run(700_000, true);
                self.run(300_000, false);
                self.blocks = 0;
            }
            self.blocks += 1;
            self.time_imu(20)
        }
        /// 0.5 s of all sensors and 0.3 s of IMU only (untimed), IMU only up to the next
        /// GNSS fix, then timed: the fix (if `with_fix`) and the next 30 IMU samples.
        pub fn gnss_cycle(&mut self, with_fix: bool) -> Duration {
            self.wrap();
            self.run(500_000, true);
            self.run(300_000, false);
            let fix = loop {
                match self.sc.events.get(self.i) {
                    Some(SynthEvent::Gnss(g)) => break *g,
                    Some(SynthEvent::Imu(s, _)) => {
                        let _ = self.f.feed_imu(s);
                    }
                    Some(_) => {}
                    None => return Duration::ZERO,
                }
                self.i += 1;
            };
            self.i += 1;
            let t0 = Instant::now();
            if with_fix {
                let _ = black_box(self.f.feed_gnss(&fix));
            }
            t0.elapsed() + self.time_imu(30)
        }
    }
}

// ---------------------------------------------------------------------------------------
// fusion-nav adapter
// ---------------------------------------------------------------------------------------

mod peer {
    use super::{black_box, horiz, GnssFix, ImuData, ImuSample, Scenario, SynthEvent};
    use fusion_nav::prelude::{
        Acceleration, Altitude, AltitudeNoise, AngularRate, Eskf, Geodetic, HeadingNoise, MagField,
        Position, PositionNoise, Radians, Seconds, StaticSample, StaticWindow, Timestamp, Velocity,
        VelocityNoise,
    };

    #[derive(Clone)]
    pub struct Peer {
        pub f: Eskf,
        dt: f32,
    }

    fn imu(s: &ImuSample, dt: f32) -> fusion_nav::prelude::ImuSample {
        let (w, a) = s.rate_and_force();
        let dt = match s.data {
            ImuData::Delta { dt_s, .. } => dt_s as f32,
            ImuData::Rate { .. } => dt,
        };
        fusion_nav::prelude::ImuSample::from_rates(
            Timestamp::from_micros(s.t_us),
            AngularRate::body(w[0] as f32, w[1] as f32, w[2] as f32),
            Acceleration::body(a[0] as f32, a[1] as f32, a[2] as f32),
            Seconds::from_secs(dt),
        )
    }

    /// Initialise from the stationary start of the scenario; returns the next event index.
    pub fn start(sc: &Scenario) -> (Peer, usize) {
        let dt = (1.0 / sc.config.imu_rate_hz) as f32;
        let mut f = Eskf::default();
        let mn = sc.config.mag_field_ned_ut;
        let _ = f.set_magnetic_declination(Radians::from_radians(mn[1].atan2(mn[0]) as f32));
        let mut w = StaticWindow::new();
        let mut last_mag = None;
        let mut last_baro = None;
        let mut i = 0;
        while i < sc.events.len() && !w.is_long_enough(f.config()) {
            match &sc.events[i] {
                SynthEvent::Imu(s, _) => {
                    let _ = w.push(StaticSample {
                        imu: imu(s, dt),
                        mag: last_mag,
                        baro: last_baro,
                        ..StaticSample::default()
                    });
                }
                SynthEvent::Mag(m) => {
                    let b = m.field_ut;
                    last_mag = Some(MagField::body(b[0] as f32, b[1] as f32, b[2] as f32));
                }
                SynthEvent::Baro(b) => {
                    last_baro = Some(Altitude::from_meters(isa_alt(b.pressure_pa) as f32));
                }
                SynthEvent::Gnss(_) => {}
            }
            i += 1;
        }
        let alignment = f.initialize(&w).expect("fusion-nav initialisation");
        let _ = black_box(alignment);
        (Peer { f, dt }, i)
    }

    fn isa_alt(p: f64) -> f64 {
        44_330.769_23 * (1.0 - (p / 101_325.0).powf(0.190_263_1))
    }

    impl Peer {
        pub fn predict(&mut self, s: &ImuSample) {
            let _ = black_box(self.f.predict(imu(s, self.dt)));
        }
        pub fn gnss(&mut self, g: &GnssFix) {
            let t = Timestamp::from_micros(g.t_us);
            let _ = black_box(self.f.fuse_gnss_geodetic(
                t,
                Geodetic::from_degrees(g.lat_deg, g.lon_deg, g.height_ellipsoid_m),
                PositionNoise::horizontal_vertical(
                    g.hacc_m.unwrap_or(2.0) as f32,
                    g.vacc_m.unwrap_or(4.0) as f32,
                ),
                Position::zero(),
            ));
            if let Some(v) = g.vel_ned_mps() {
                let _ = black_box(self.f.fuse_gnss_velocity(
                    t,
                    Velocity::ned(v[0] as f32, v[1] as f32, v[2] as f32),
                    VelocityNoise::from_speed_accuracy(g.sacc_mps.unwrap_or(0.3) as f32),
                    Position::zero(),
                ));
            }
        }
        pub fn feed(&mut self, e: &SynthEvent) {
            match e {
                SynthEvent::Imu(s, _) => self.predict(s),
                SynthEvent::Gnss(g) => self.gnss(g),
                SynthEvent::Baro(b) => {
                    let _ = black_box(self.f.fuse_baro_altitude(
                        Timestamp::from_micros(b.t_us),
                        Altitude::from_meters(isa_alt(b.pressure_pa) as f32),
                        AltitudeNoise::from_sigma(0.5),
                    ));
                }
                SynthEvent::Mag(m) => {
                    let b = m.field_ut;
                    let _ = black_box(self.f.fuse_mag_heading(
                        Timestamp::from_micros(m.t_us),
                        MagField::body(b[0] as f32, b[1] as f32, b[2] as f32),
                        HeadingNoise::from_sigma(0.1),
                    ));
                }
            }
        }
        /// Horizontal distance (m) of the filter's position from a point.
        pub fn horiz_error(&self, lat: f64, lon: f64) -> f64 {
            match self.f.geodetic_position() {
                Some(p) => horiz(p.latitude_deg(), p.longitude_deg(), lat, lon),
                None => f64::NAN,
            }
        }
    }
}

fn horiz(lat: f64, lon: f64, lat_t: f64, lon_t: f64) -> f64 {
    let n = (lat - lat_t).to_radians() * 6_371_000.0;
    let e = (lon - lon_t).to_radians() * 6_371_000.0 * lat_t.to_radians().cos();
    n.hypot(e)
}

/// IMU samples following index `i` (cyclic), with times shifted to keep increasing.
fn imu_stream(sc: &Scenario, from: usize) -> Vec<ImuSample> {
    sc.events[from..]
        .iter()
        .filter_map(|e| match e {
            SynthEvent::Imu(s, _) => Some(*s),
            _ => None,
        })
        .take(20_000)
        .collect()
}

fn next_gnss(sc: &Scenario, from: usize) -> (usize, GnssFix) {
    sc.events[from..]
        .iter()
        .enumerate()
        .find_map(|(k, e)| match e {
            SynthEvent::Gnss(g) => Some((from + k, *g)),
            _ => None,
        })
        .expect("a GNSS fix")
}

fn bench_steps(c: &mut Criterion, sc: &Scenario) {
    // One predict step: a block of 20 IMU samples (0.1 s, no measurement due) fed to a
    // fresh clone of a filter warmed up on 120 s of flight; the time per block / 20.
    const BLOCK: usize = 20;
    let mut g = c.benchmark_group("predict_step_x20");
    g.throughput(Throughput::Elements(BLOCK as u64));
    fn predict_block<E: Estimator + Clone>(
        g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
        name: &str,
        est: E,
        sc: &Scenario,
    ) {
        let mut est = est;
        let mut i = 0;
        while i < sc.events.len() {
            let ev = &sc.events[i];
            let t = match ev {
                SynthEvent::Imu(s, _) => s.t_us,
                SynthEvent::Gnss(x) => x.t_us,
                SynthEvent::Baro(b) => b.t_us,
                SynthEvent::Mag(m) => m.t_us,
            };
            if t >= 120_000_000 {
                break;
            }
            feed(&mut est, ev);
            i += 1;
        }
        let block: Vec<ImuSample> = imu_stream(sc, i).into_iter().take(BLOCK).collect();
        g.bench_function(name, |b| {
            b.iter_batched_ref(
                || est.clone(),
                |e| {
                    for s in &block {
                        let _ = black_box(e.feed_imu(s));
                    }
                },
                BatchSize::SmallInput,
            )
        });
    }
    predict_block(
        &mut g,
        "eskf",
        Eskf::with_params("eskf-bench", EskfParams::default()),
        sc,
    );
    predict_block(
        &mut g,
        "thesis",
        ekf_worker::thesis::ThesisEkf::new("thesis-bench"),
        sc,
    );
    #[cfg(feature = "px4")]
    {
        let mut d = px4_bench::Driver::new(sc);
        g.bench_function("px4", |b| {
            b.iter_custom(|iters| (0..iters).map(|_| d.predict_block()).sum())
        });
    }
    {
        let (mut p, _) = peer::start(sc);
        let mut next = 0;
        for (k, e) in sc.events.iter().enumerate() {
            if let SynthEvent::Imu(s, _) = e {
                if s.t_us >= 120_000_000 {
                    next = k;
                    break;
                }
            }
            p.feed(e);
        }
        let block: Vec<ImuSample> = imu_stream(sc, next).into_iter().take(BLOCK).collect();
        g.bench_function("fusion-nav", |b| {
            b.iter_batched_ref(
                || p.clone(),
                |p| {
                    for s in &block {
                        p.predict(s);
                    }
                },
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();

    let mut g = c.benchmark_group("gnss_fusion");
    fn gnss_pair<E: Estimator + Clone>(
        g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
        name: &str,
        mut est: E,
        sc: &Scenario,
    ) {
        let mut i = 0;
        while i < sc.events.len() {
            let ev = &sc.events[i];
            let t = match ev {
                SynthEvent::Imu(s, _) => s.t_us,
                SynthEvent::Gnss(x) => x.t_us,
                SynthEvent::Baro(b) => b.t_us,
                SynthEvent::Mag(m) => m.t_us,
            };
            if t >= 120_000_000 {
                break;
            }
            feed(&mut est, ev);
            i += 1;
        }
        let (_, fix) = next_gnss(sc, i);
        let stream = imu_stream(sc, i);
        for s in stream.iter().filter(|s| s.t_us < fix.t_us) {
            let _ = est.feed_imu(s);
        }
        let after: Vec<ImuSample> = stream
            .iter()
            .filter(|s| s.t_us >= fix.t_us)
            .take(2)
            .copied()
            .collect();
        g.bench_function(format!("{name}/fix+2imu"), |b| {
            b.iter_batched_ref(
                || est.clone(),
                |e| {
                    let _ = black_box(e.feed_gnss(&fix));
                    for s in &after {
                        let _ = black_box(e.feed_imu(s));
                    }
                },
                BatchSize::SmallInput,
            )
        });
        g.bench_function(format!("{name}/2imu"), |b| {
            b.iter_batched_ref(
                || est.clone(),
                |e| {
                    for s in &after {
                        let _ = black_box(e.feed_imu(s));
                    }
                },
                BatchSize::SmallInput,
            )
        });
    }
    let mut e = Eskf::with_params("eskf-bench", EskfParams::default());
    let _ = e.set_param(
        "fusion_delay_s",
        ekf_worker::estimator::ParamValue::F64(0.0),
    );
    gnss_pair(&mut g, "eskf", e, sc);
    gnss_pair(
        &mut g,
        "thesis",
        ekf_worker::thesis::ThesisEkf::new("thesis-bench"),
        sc,
    );
    #[cfg(feature = "px4")]
    {
        let mut d = px4_bench::Driver::new(sc);
        g.bench_function("px4/fix+30imu", |b| {
            b.iter_custom(|iters| (0..iters).map(|_| d.gnss_cycle(true)).sum())
        });
        g.bench_function("px4/30imu", |b| {
            b.iter_custom(|iters| (0..iters).map(|_| d.gnss_cycle(false)).sum())
        });
    }
    {
        let (mut p, _) = peer::start(sc);
        let mut last_fix = None;
        for e in &sc.events {
            if let SynthEvent::Imu(s, _) = e {
                if s.t_us > 120_000_000 {
                    break;
                }
            }
            if let SynthEvent::Gnss(g) = e {
                last_fix = Some(*g);
            }
            p.feed(e);
        }
        let fix = last_fix.unwrap();
        let mut k = 0u64;
        g.bench_function("fusion-nav/fix", |b| {
            b.iter(|| {
                // The same fix again (it is accepted: the vehicle's state barely moved).
                let mut f = fix;
                f.t_us += k; // stays inside the peer's horizon
                k = (k + 1) % 1000;
                p.gnss(&f);
            })
        });
    }
    g.finish();
}

fn bench_replay(c: &mut Criterion, sc: &Scenario) {
    let n = n_imu(sc) as u64;
    let mut g = c.benchmark_group("replay_15min_circuit");
    g.sample_size(10);
    g.throughput(Throughput::Elements(n));
    g.bench_function("eskf", |b| {
        b.iter(|| {
            let mut e = new_eskf();
            for ev in &sc.events {
                feed(e.as_mut(), ev);
            }
            black_box(e.state())
        })
    });
    g.bench_function("thesis", |b| {
        b.iter(|| {
            let mut e = new_thesis();
            for ev in &sc.events {
                feed(e.as_mut(), ev);
            }
            black_box(e.state())
        })
    });
    g.bench_function("fusion-nav", |b| {
        b.iter(|| {
            let (mut p, i) = peer::start(sc);
            for ev in &sc.events[i..] {
                p.feed(ev);
            }
            black_box(p.f.state())
        })
    });
    #[cfg(feature = "px4")]
    g.bench_function("px4", |b| {
        b.iter(|| {
            let mut e = new_px4_for(sc);
            for ev in &sc.events {
                feed(&mut e, ev);
            }
            black_box(e.state())
        })
    });
    g.finish();
}

/// Direct timing (best of 3) of the whole-flight replays, with the final horizontal
/// error against the truth as a sanity check, and the throughput ratios.
fn summary(sc: &Scenario) {
    let n = n_imu(sc) as f64;
    let last = sc.truth.last().unwrap();
    let (la0, lo0, _) = sc.config.origin;
    let rn = 6_371_000.0;
    let lat_t = la0 + (last.p_ned_m[0] / rn).to_degrees();
    let lon_t = lo0 + (last.p_ned_m[1] / (rn * la0.to_radians().cos())).to_degrees();
    let time = |f: &mut dyn FnMut() -> f64| {
        let mut best = f64::INFINITY;
        let mut err = f64::NAN;
        for _ in 0..3 {
            let t0 = Instant::now();
            err = f();
            best = best.min(t0.elapsed().as_secs_f64());
        }
        (n / best, err)
    };
    let run_est = |make: fn() -> Box<dyn Estimator>| {
        time(&mut || {
            let mut e = make();
            for ev in &sc.events {
                feed(e.as_mut(), ev);
            }
            let s = e.state();
            horiz(s.lat_deg, s.lon_deg, lat_t, lon_t)
        })
    };
    let (eskf, e1) = run_est(new_eskf);
    let (thesis, e2) = run_est(new_thesis);
    let (peer, e3) = time(&mut || {
        let (mut p, i) = peer::start(sc);
        for ev in &sc.events[i..] {
            p.feed(ev);
        }
        p.horiz_error(lat_t, lon_t)
    });
    println!("\n=== whole-flight replay, 15-min circuit, {n} IMU samples at 200 Hz ===");
    println!(
        "eskf       {:>12.0} IMU samples/s   final horizontal error {e1:.2} m",
        eskf
    );
    println!(
        "thesis     {:>12.0} IMU samples/s   final horizontal error {e2:.2} m",
        thesis
    );
    println!(
        "fusion-nav {:>12.0} IMU samples/s   final horizontal error {e3:.2} m",
        peer
    );
    println!("ratio eskf / fusion-nav = {:.2}", eskf / peer);
    println!("ratio thesis / eskf     = {:.2}", thesis / eskf);
    #[cfg(feature = "px4")]
    {
        let (px4, e4) = time(&mut || {
            let mut e = new_px4_for(sc);
            for ev in &sc.events {
                feed(&mut e, ev);
            }
            let s = e.state();
            horiz(s.lat_deg, s.lon_deg, lat_t, lon_t)
        });
        println!(
            "px4 (EKF2) {:>12.0} IMU samples/s   final horizontal error {e4:.2} m",
            px4
        );
        println!("ratio eskf / px4        = {:.2}", eskf / px4);
        println!("ratio thesis / px4      = {:.2}", thesis / px4);
        println!("ratio fusion-nav / px4  = {:.2}", peer / px4);
    }
}

fn main() {
    let sc = scenario(900.0);
    let mut c = Criterion::default().configure_from_args();
    bench_steps(&mut c, &sc);
    bench_replay(&mut c, &sc);
    c.final_summary();
    summary(&sc);
}
