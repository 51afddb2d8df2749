//! Running the `eskf` on the project's simulator (`sensor_publisher::sim`) with error
//! statistics against its truth (shared by `eskf_sim.rs` and `eskf_seeds.rs`).
#![allow(dead_code)]

use common::msg::{ImuData, SolutionStatus};
use ekf_worker::eskf::{Eskf, EskfParams};
use ekf_worker::estimator::Estimator;
use nalgebra::{Matrix3, Vector3};
use sensor_publisher::sim::{self, ScenarioConfig, SimEvent};

/// The run's true calibration (gyro, accelerometer, magnetometer) and the site's
/// declination.
pub struct Cal {
    g_inv: Matrix3<f64>,
    bg: Vector3<f64>,
    a_ts: Matrix3<f64>,
    ba: Vector3<f64>,
    w_inv: Matrix3<f64>,
    hard: Vector3<f64>,
    /// Declination of the site's field, degrees.
    pub decl_deg: f64,
}

fn m3(a: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| a[i][j])
}

impl Cal {
    /// Calibration of a simulation run.
    pub fn of(s: &sim::Simulation) -> Self {
        let c = s.true_calibration();
        let e = c.mag_earth_ned_ut;
        Self {
            g_inv: m3(&c.gyro_stm).try_inverse().unwrap(),
            bg: Vector3::from(c.gyro_bias_rad_s),
            a_ts: m3(&c.accel_ts),
            ba: Vector3::from(c.accel_bias_mps2),
            w_inv: m3(&c.mag_soft_iron).try_inverse().unwrap(),
            hard: Vector3::from(c.mag_hard_iron_ut),
            decl_deg: e[1].atan2(e[0]).to_degrees(),
        }
    }
    /// Apply it to an IMU or magnetometer event, as the sensor board does.
    pub fn apply(&self, ev: &mut SimEvent) {
        match ev {
            SimEvent::Imu(s) => {
                if let ImuData::Rate {
                    gyro_rad_s,
                    accel_mps2,
                } = &mut s.data
                {
                    let g = self.g_inv * (Vector3::from(*gyro_rad_s) - self.bg);
                    let a = self.a_ts * (Vector3::from(*accel_mps2) - self.ba);
                    *gyro_rad_s = g.into();
                    *accel_mps2 = a.into();
                }
            }
            SimEvent::Mag(m) => {
                m.field_ut = (self.w_inv * (Vector3::from(m.field_ut) - self.hard)).into();
            }
            _ => {}
        }
    }
}

/// Error statistics against the simulator's truth.
#[derive(Debug, Default)]
pub struct Stats {
    pub n: usize,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
    pub pos_h: f64,
    pub pos_v: f64,
    pub vel: f64,
    pub inside: [usize; 9],
    pub outage_end_h: Vec<f64>,
    pub valid_at_end: bool,
    pub roll_sum: f64,
    pub roll_turn: (f64, usize),
    pub bins: Vec<(f64, f64, usize)>,
    /// True roll (deg) once per second of the run (to place outages in turns).
    pub true_roll_1hz: Vec<f64>,
}

impl Stats {
    pub fn rms(&self, s: f64) -> f64 {
        (s / self.n.max(1) as f64).sqrt()
    }
    /// RMS roll, pitch, yaw (°), horizontal and vertical position (m), velocity (m/s).
    pub fn rms_figures(&self) -> [f64; 6] {
        [
            self.roll, self.pitch, self.yaw, self.pos_h, self.pos_v, self.vel,
        ]
        .map(|s| self.rms(s))
    }
    /// Share of epochs inside 3σ per axis, to three decimals.
    pub fn inside_share(&self) -> [f64; 9] {
        self.inside
            .map(|c| (c as f64 / self.n.max(1) as f64 * 1000.0).round() / 1000.0)
    }
    pub fn within(&self) -> f64 {
        self.inside.iter().sum::<usize>() as f64 / (9.0 * self.n.max(1) as f64)
    }
    pub fn report(&self, name: &str) -> String {
        let r = self.rms_figures();
        format!(
            "{name}: roll mean {:.3}° turn-rms {:.3}° ({} epochs) epochs {} roll {:.3}° pitch {:.3}° yaw {:.3}° pos_h {:.2} m pos_v {:.2} m \
             vel {:.3} m/s 3σ {:.3} (each {:?}) outage ends {:?}",
            self.roll_sum / self.n.max(1) as f64,
            (self.roll_turn.0 / self.roll_turn.1.max(1) as f64).sqrt(),
            self.roll_turn.1,
            self.n,
            r[0],
            r[1],
            r[2],
            r[3],
            r[4],
            r[5],
            self.within(),
            self.inside_share(),
            self.outage_end_h
        )
    }
}

pub fn wrap_deg(a: f64) -> f64 {
    (a + 540.0).rem_euclid(360.0) - 180.0
}

/// Run the eskf on a simulated flight with the true calibration applied.
pub fn run(cfg: ScenarioConfig, params: EskfParams, outages: &[(f64, f64)], from_s: f64) -> Stats {
    run_with(cfg, params, outages, from_s, true)
}

/// Run the eskf on a simulated flight; `calibrate = false` feeds the raw (uncalibrated)
/// sensors. The declination is the site's in both cases (a WMM lookup).
pub fn run_with(
    cfg: ScenarioConfig,
    params: EskfParams,
    outages: &[(f64, f64)],
    from_s: f64,
    calibrate: bool,
) -> Stats {
    run_estimator(
        cfg,
        |cal| {
            Box::new(Eskf::with_params(
                "eskf-sim",
                EskfParams {
                    mag_declination_deg: cal.decl_deg,
                    ..params
                },
            ))
        },
        outages,
        from_s,
        calibrate,
    )
}

/// Run any estimator, made by `make` from the run's calibration (for its declination),
/// on a simulated flight, with the statistics of [`run_with`].
pub fn run_estimator(
    cfg: ScenarioConfig,
    make: impl FnOnce(&Cal) -> Box<dyn Estimator>,
    outages: &[(f64, f64)],
    from_s: f64,
    calibrate: bool,
) -> Stats {
    let s = sim::Simulation::new(cfg).unwrap();
    let cal = Cal::of(&s);
    let mut f = make(&cal);
    let mut st = Stats {
        outage_end_h: vec![f64::NAN; outages.len()],
        ..Default::default()
    };
    for mut ev in s {
        if calibrate {
            cal.apply(&mut ev);
        }
        match &ev {
            SimEvent::Imu(x) => {
                let _ = f.feed_imu(x);
            }
            SimEvent::Mag(x) => {
                let _ = f.feed_mag(x);
            }
            SimEvent::Baro(x) => {
                let _ = f.feed_baro(x);
            }
            SimEvent::Gnss { fix, .. } => {
                let t = fix.t_us as f64 * 1e-6;
                if !outages.iter().any(|(a, d)| t >= *a && t < a + d) {
                    let _ = f.feed_gnss(fix);
                }
            }
            SimEvent::Truth(tr) => {
                let t = tr.t_us as f64 * 1e-6;
                if tr.t_us % 1_000_000 == 0 {
                    st.true_roll_1hz.push(tr.roll_deg);
                }
                let s = f.state();
                if s.status == SolutionStatus::Invalid {
                    continue;
                }
                let lat = tr.lat_deg.to_radians();
                let e_n = (s.lat_deg - tr.lat_deg).to_radians()
                    * (common::geo::meridian_radius(lat) + tr.h_m);
                let e_e = (s.lon_deg - tr.lon_deg).to_radians()
                    * (common::geo::prime_vertical_radius(lat) + tr.h_m)
                    * lat.cos();
                let e_d = -(s.height_m - tr.h_m);
                let e_h = e_n.hypot(e_e);
                for (i, (a, d)) in outages.iter().enumerate() {
                    if t < a + d && t + 0.1 + 1e-6 >= a + d {
                        st.outage_end_h[i] = e_h;
                    }
                }
                if std::env::var("ESKF_SIM_TRACE").is_ok() && tr.t_us % 5_000_000 == 0 && t < 300.0
                {
                    eprintln!(
                        "t {t:5.0} {:?} roll {:7.3} (true {:7.3}) pitch {:6.3} (true {:6.3}) yaw err {:6.2} v {:5.1} sd_tilt {:.3}° flags {:b} bg {:?} ba {:?}",
                        s.status, s.roll_deg, tr.roll_deg, s.pitch_deg, tr.pitch_deg,
                        wrap_deg(s.yaw_deg - tr.yaw_deg),
                        tr.vel_ned_mps[0].hypot(tr.vel_ned_mps[1]),
                        s.sigma.att_rad[0].to_degrees(), s.flags.0, s.gyro_bias_rad_s, s.accel_bias_mps2
                    );
                }
                if t < from_s {
                    continue;
                }
                let ev = [
                    s.vel_ned_mps[0] - tr.vel_ned_mps[0],
                    s.vel_ned_mps[1] - tr.vel_ned_mps[1],
                    s.vel_ned_mps[2] - tr.vel_ned_mps[2],
                ];
                let er = wrap_deg(s.roll_deg - tr.roll_deg);
                let ep = wrap_deg(s.pitch_deg - tr.pitch_deg);
                let ey = wrap_deg(s.yaw_deg - tr.yaw_deg);
                st.roll += er * er;
                st.roll_sum += er;
                let b = (t / 60.0) as usize;
                if st.bins.len() <= b {
                    st.bins.resize(b + 1, (0.0, 0.0, 0));
                }
                st.bins[b].0 += er * er;
                st.bins[b].1 += ey * ey;
                st.bins[b].2 += 1;
                if tr.roll_deg.abs() > 10.0 {
                    st.roll_turn.0 += er * er;
                    st.roll_turn.1 += 1;
                }
                st.pitch += ep * ep;
                st.yaw += ey * ey;
                st.pos_h += e_h * e_h;
                st.pos_v += e_d * e_d;
                st.vel += ev.iter().map(|x| x * x).sum::<f64>();
                let errs = [
                    e_n,
                    e_e,
                    e_d,
                    ev[0],
                    ev[1],
                    ev[2],
                    er.to_radians(),
                    ep.to_radians(),
                    ey.to_radians(),
                ];
                let sg = &s.sigma;
                let sig = [
                    sg.pos_ned_m[0],
                    sg.pos_ned_m[1],
                    sg.pos_ned_m[2],
                    sg.vel_ned_mps[0],
                    sg.vel_ned_mps[1],
                    sg.vel_ned_mps[2],
                    sg.att_rad[0],
                    sg.att_rad[1],
                    sg.att_rad[2],
                ];
                for i in 0..9 {
                    if errs[i].abs() <= 3.0 * sig[i] {
                        st.inside[i] += 1;
                    }
                }
                st.n += 1;
            }
            SimEvent::Raw(_) => {}
        }
    }
    st.valid_at_end = f.state().status == SolutionStatus::Valid;
    if std::env::var("ESKF_SIM_BINS").is_ok() {
        for (i, (r, y, n)) in st.bins.iter().enumerate() {
            let n = (*n).max(1) as f64;
            eprintln!(
                "bin {:4} s: roll {:.3}° yaw {:.3}°",
                i * 60,
                (r / n).sqrt(),
                (y / n).sqrt()
            );
        }
    }
    st
}

/// A level outage (30 s of |roll| < 2° after 450 s, starting 5 s into it) and one
/// starting 5 s before the first turn after 250 s, from the truth of a run.
pub fn place_outages(st: &Stats) -> [(f64, f64); 2] {
    let r = &st.true_roll_1hz;
    let turn = (250..r.len())
        .find(|&i| r[i].abs() > 20.0)
        .expect("a turn after 250 s") as f64;
    let level = (450..r.len().saturating_sub(40))
        .find(|&i| r[i..i + 40].iter().all(|x| x.abs() < 2.0))
        .expect("a straight leg after 450 s") as f64;
    [(level + 5.0, 30.0), (turn - 5.0, 30.0)]
}
