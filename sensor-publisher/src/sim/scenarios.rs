//! The named scenarios.

use super::math::V3;
use super::sensors::{SensorConfig, VibrationConfig};
use super::trajectory::{
    AttitudeBuilder, FixedWingBuilder, GroundBuilder, MultirotorBuilder, Profile, Trajectory,
};
use super::{ScenarioKind, Site};

/// A known rotation of a calibration scenario (body axes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotation {
    /// Start, s.
    pub start_s: f64,
    /// End, s.
    pub end_s: f64,
    /// Unit rotation axis, body FRD.
    pub axis_body: V3,
    /// Rotation angle, rad.
    pub angle_rad: f64,
}

/// A static interval of a calibration scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaticInterval {
    /// Start, s.
    pub start_s: f64,
    /// End, s.
    pub end_s: f64,
}

/// What a scenario built: trajectory, schedule of rotations and static intervals (for
/// the attitude-only scenarios) and the sensor defaults for its vehicle.
pub(crate) struct Built {
    pub traj: Trajectory,
    pub rotations: Vec<Rotation>,
    pub statics: Vec<StaticInterval>,
}

const D2R: f64 = std::f64::consts::PI / 180.0;

/// Default site of each scenario.
pub(crate) fn default_site(kind: ScenarioKind) -> Site {
    match kind {
        // Příbram airfield (LKPM), runway 06/24, 460 m MSL.
        ScenarioKind::Circuit => Site {
            lat_deg: 49.7197,
            lon_deg: 14.1006,
            h_msl_m: 460.0,
            heading_deg: 64.0,
        },
        // Roads west of Prague (R6 / Hostivice).
        ScenarioKind::Car => Site {
            lat_deg: 50.0850,
            lon_deg: 14.2420,
            h_msl_m: 340.0,
            heading_deg: 100.0,
        },
        // A model airfield east of Prague.
        ScenarioKind::FixedWing => Site {
            lat_deg: 50.0480,
            lon_deg: 14.6100,
            h_msl_m: 290.0,
            heading_deg: 250.0,
        },
        ScenarioKind::UavSurvey | ScenarioKind::Multirotor => Site {
            lat_deg: 50.1005,
            lon_deg: 14.2630,
            h_msl_m: 350.0,
            heading_deg: 0.0,
        },
        // A laboratory in Prague.
        _ => Site {
            lat_deg: 50.0764,
            lon_deg: 14.4180,
            h_msl_m: 240.0,
            heading_deg: 30.0,
        },
    }
}

/// Natural duration used when none is given, s.
pub(crate) fn default_duration(kind: ScenarioKind) -> f64 {
    match kind {
        ScenarioKind::Circuit => 900.0,
        ScenarioKind::UavSurvey => 600.0,
        ScenarioKind::Multirotor => 300.0,
        ScenarioKind::Car => 180.0,
        ScenarioKind::FixedWing => 130.0,
        ScenarioKind::Static => 3600.0,
        _ => 0.0,
    }
}

fn circuit(b: &mut FixedWingBuilder, legs: [f64; 4]) {
    let bank = 30.0 * D2R;
    for leg in legs {
        b.turn(-90.0 * D2R, bank, 3.0);
        b.advance(leg);
    }
}

fn build_circuit(target_s: f64) -> (FixedWingBuilder, f64) {
    let mut b = FixedWingBuilder::new(0.0, 900.0);
    b.advance(20.0);
    b.engine(2700.0, 4.0);
    b.advance(4.0);
    b.speed(30.0, 16.0);
    b.advance(16.0);
    b.climb_to(15.0, 4.0 * D2R, 3.0);
    b.speed(45.0, 10.0);
    b.advance(10.0);
    b.climb_to(250.0, 6.0 * D2R, 4.0);
    b.speed(55.0, 10.0);
    b.engine(2400.0, 6.0);
    b.advance(30.0);
    let fixed = b.t + 330.0;
    let per = 4.0 * 18.0 + 35.0 + 80.0 + 35.0 + 45.0;
    let n = (((target_s - fixed) / per).ceil()).max(1.0) as usize;
    for _ in 0..n {
        circuit(&mut b, [35.0, 80.0, 35.0, 45.0]);
    }
    // Last circuit: crosswind, downwind (slowing), base, final with descent and landing.
    b.turn(-90.0 * D2R, 30.0 * D2R, 3.0);
    b.advance(35.0);
    b.turn(-90.0 * D2R, 30.0 * D2R, 3.0);
    b.speed(45.0, 12.0);
    b.engine(1700.0, 8.0);
    b.advance(70.0);
    b.turn(-90.0 * D2R, 30.0 * D2R, 3.0);
    b.advance(20.0);
    b.turn(-90.0 * D2R, 30.0 * D2R, 3.0);
    b.engine(1300.0, 5.0);
    b.land(4.0 * D2R, 3.0, 8.0, 28.0);
    b.engine(900.0, 5.0);
    b.speed(0.0, 14.0);
    b.advance(14.0);
    b.advance(20.0);
    let t_one = fixed;
    (b, t_one)
}

fn build_survey(target_s: f64) -> FixedWingBuilder {
    let mut b = FixedWingBuilder::new(0.0, 1500.0);
    b.advance(10.0);
    b.engine(8000.0, 1.0);
    b.speed(18.0, 4.0);
    b.advance(4.0);
    b.climb_to(100.0, 8.0 * D2R, 2.0);
    b.speed(20.0, 3.0);
    b.engine(6000.0, 3.0);
    b.advance(10.0);
    let mut right = true;
    let mut k = 0;
    while b.t < target_s - 90.0 || k < 4 {
        b.advance(8.0);
        if k % 3 == 2 {
            let h = if (k / 3) % 2 == 0 { 150.0 } else { 100.0 };
            b.climb_to(h, 6.0 * D2R, 2.0);
        } else {
            b.advance(12.0);
        }
        b.turn(if right { 180.0 } else { -180.0 } * D2R, 45.0 * D2R, 1.5);
        right = !right;
        k += 1;
    }
    b.advance(10.0);
    b.engine(3000.0, 3.0);
    b.land(6.0 * D2R, 2.0, 4.0, 12.0);
    b.engine(0.0, 2.0);
    b.speed(0.0, 4.0);
    b.advance(15.0);
    b
}

fn build_multirotor(target_s: f64, yaw0: f64) -> MultirotorBuilder {
    let mut b = MultirotorBuilder::new(yaw0, 0.0);
    b.hold(15.0);
    b.rpm.set(b.t, 3.0, 6000.0);
    b.hold(3.0);
    let mut yaw = yaw0;
    loop {
        b.move_by([0.0, 0.0, -12.0], 2.0, 2.0);
        b.hold(10.0);
        b.move_by([30.0, 0.0, 0.0], 5.0, 3.0);
        b.hold(5.0);
        yaw += 90.0 * D2R;
        b.yaw_to(yaw, 6.0);
        b.move_by([0.0, 25.0, 0.0], 4.0, 3.0);
        b.hold(3.0);
        yaw += 360.0 * D2R;
        b.yaw_to(yaw, 20.0);
        b.move_by([-30.0, -25.0, -5.0], 3.0, 3.0);
        b.hold(5.0);
        b.move_by([0.0, 0.0, 17.0], 1.5, 2.0);
        b.hold(5.0);
        if b.t >= target_s - 10.0 {
            break;
        }
    }
    b.rpm.set(b.t, 3.0, 0.0);
    b.hold(10.0);
    b
}

/// One loop of the car scenario: town streets with right-angle corners, a highway
/// stretch with a long curve, stops.
fn car_loop(b: &mut GroundBuilder) {
    // Town: pull away, a right-hand corner, a straight, a stop at a junction.
    b.speed(14.0, 7.0);
    b.advance(12.0);
    b.speed(7.0, 4.0);
    b.turn(90.0 * D2R, 15.0, 1.5);
    b.speed(14.0, 5.0);
    b.advance(10.0);
    b.speed(0.0, 5.0);
    b.advance(4.0);
    // On to the highway: accelerate to 30 m/s, a long left curve, a lane change-like
    // S-bend, slow down for the exit ramp (a tight right-hand loop) and stop.
    b.speed(30.0, 14.0);
    b.advance(10.0);
    b.turn(-35.0 * D2R, 700.0, 4.0);
    b.advance(8.0);
    b.turn(3.0 * D2R, 400.0, 1.5);
    b.turn(-3.0 * D2R, 400.0, 1.5);
    b.advance(5.0);
    b.speed(12.0, 10.0);
    b.turn(180.0 * D2R, 40.0, 2.0);
    b.speed(0.0, 6.0);
    b.advance(5.0);
    // Back into town with a left-hand corner.
    b.speed(12.0, 6.0);
    b.advance(6.0);
    b.speed(6.0, 3.0);
    b.turn(-90.0 * D2R, 12.0, 1.5);
    b.speed(13.0, 5.0);
    b.advance(8.0);
}

fn build_car(target_s: f64) -> GroundBuilder {
    let mut b = GroundBuilder::new(800.0);
    b.advance(10.0);
    loop {
        car_loop(&mut b);
        if b.t >= target_s - 8.0 {
            break;
        }
    }
    b.speed(0.0, 6.0);
    b.advance(2.0);
    b
}

pub(crate) fn build(
    kind: ScenarioKind,
    site: &Site,
    duration_s: Option<f64>,
    h0_ellipsoid_m: f64,
) -> (Built, f64) {
    let lat = site.lat_deg * D2R;
    let lon = site.lon_deg * D2R;
    let psi0 = site.heading_deg * D2R;
    let target = duration_s.unwrap_or_else(|| default_duration(kind));
    let mut rotations = Vec::new();
    let mut statics = Vec::new();
    let h0 = h0_ellipsoid_m;
    let (traj, min_len) = match kind {
        ScenarioKind::Circuit => {
            let (mut b, _) = build_circuit(target);
            let t_one = build_circuit(0.0).0.t;
            b.psi0 = psi0;
            let (m, rpm, t, psi) = b.build(2.0 * D2R);
            (Trajectory::new(m, rpm, lat, lon, h0, psi, t), t_one)
        }
        ScenarioKind::UavSurvey | ScenarioKind::FixedWing => {
            let mut b = build_survey(target);
            b.psi0 = psi0;
            let (m, rpm, t, psi) = b.build(3.0 * D2R);
            (
                Trajectory::new(m, rpm, lat, lon, h0, psi, t),
                build_survey(0.0).t,
            )
        }
        ScenarioKind::Multirotor => {
            let b = build_multirotor(target, psi0);
            let (m, rpm, t) = b.build();
            (
                Trajectory::new(m, rpm, lat, lon, h0, 0.0, t),
                build_multirotor(0.0, psi0).t,
            )
        }
        ScenarioKind::Car => {
            let b = build_car(target);
            // Suspension: 0.5° roll per m/s² lateral, 0.3° pitch per m/s² longitudinal.
            let (m, rpm, t) = b.build(0.5 * D2R, 0.3 * D2R);
            (
                Trajectory::new(m, rpm, lat, lon, h0, psi0, t),
                build_car(0.0).t,
            )
        }
        ScenarioKind::Static => {
            let mut b = AttitudeBuilder::new(0.0, 0.0, psi0);
            b.hold(target);
            statics.push(StaticInterval {
                start_s: 0.0,
                end_s: target,
            });
            let (m, t) = b.build();
            (
                Trajectory::new(m, Profile::new(0.0), lat, lon, h0, 0.0, t),
                0.0,
            )
        }
        ScenarioKind::AccelCalibration
        | ScenarioKind::GyroCalibration
        | ScenarioKind::MagCalibration => {
            let mut b = AttitudeBuilder::new(0.0, 0.0, psi0);
            let mut rot = |b: &mut AttitudeBuilder, axis: V3, ang: f64, dur: f64| {
                rotations.push(Rotation {
                    start_s: b.t,
                    end_s: b.t + dur,
                    axis_body: axis,
                    angle_rad: ang,
                });
                b.rotate(axis, ang, dur);
            };
            let hold = |b: &mut AttitudeBuilder, dur: f64, st: &mut Vec<StaticInterval>| {
                st.push(StaticInterval {
                    start_s: b.t,
                    end_s: b.t + dur,
                });
                b.hold(dur);
            };
            const X: V3 = [1.0, 0.0, 0.0];
            const Y: V3 = [0.0, 1.0, 0.0];
            const Z: V3 = [0.0, 0.0, 1.0];
            match kind {
                ScenarioKind::AccelCalibration => {
                    hold(&mut b, 10.0, &mut statics);
                    for axis in [X, Y] {
                        for _ in 0..12 {
                            rot(&mut b, axis, 30.0 * D2R, 2.0);
                            hold(&mut b, 5.0, &mut statics);
                        }
                    }
                    rot(&mut b, X, 90.0 * D2R, 3.0);
                    for _ in 0..12 {
                        hold(&mut b, 5.0, &mut statics);
                        rot(&mut b, Z, 30.0 * D2R, 2.0);
                    }
                    rot(&mut b, X, -90.0 * D2R, 3.0);
                    hold(&mut b, 10.0, &mut statics);
                }
                ScenarioKind::GyroCalibration => {
                    hold(&mut b, 30.0, &mut statics);
                    for axis in [X, Y, Z] {
                        rot(&mut b, axis, 360.0 * D2R, 8.0);
                        hold(&mut b, 5.0, &mut statics);
                        rot(&mut b, axis, -360.0 * D2R, 8.0);
                        hold(&mut b, 5.0, &mut statics);
                        rot(&mut b, axis, 90.0 * D2R, 3.0);
                        hold(&mut b, 5.0, &mut statics);
                        rot(&mut b, axis, -90.0 * D2R, 3.0);
                        hold(&mut b, 5.0, &mut statics);
                    }
                }
                _ => {
                    hold(&mut b, 10.0, &mut statics);
                    for k in 0..7 {
                        if k > 0 {
                            rot(&mut b, X, 30.0 * D2R, 3.0);
                        }
                        rot(&mut b, Z, 360.0 * D2R, 20.0);
                    }
                    rot(&mut b, Y, 90.0 * D2R, 4.0);
                    rot(&mut b, Z, 360.0 * D2R, 20.0);
                    rot(&mut b, X, 360.0 * D2R, 20.0);
                    hold(&mut b, 10.0, &mut statics);
                }
            }
            let (m, t) = b.build();
            (
                Trajectory::new(m, Profile::new(0.0), lat, lon, h0, 0.0, t),
                0.0,
            )
        }
    };
    let natural = traj.duration_s();
    // Flight scenarios shorter than one complete flight are truncated; otherwise the run
    // lasts the whole (landed) flight. Attitude scenarios honour an explicit duration
    // (holding still after their schedule).
    let flight = matches!(
        kind,
        ScenarioKind::Circuit
            | ScenarioKind::UavSurvey
            | ScenarioKind::Multirotor
            | ScenarioKind::Car
            | ScenarioKind::FixedWing
    );
    let len = match duration_s {
        _ if kind == ScenarioKind::Static => target,
        // A telemetry excerpt: by default the first 130 s of the flight, still airborne.
        None if kind == ScenarioKind::FixedWing => target.min(natural),
        Some(d) if !flight => d,
        Some(d) if d < min_len => d,
        _ => natural,
    };
    (
        Built {
            traj,
            rotations,
            statics,
        },
        len,
    )
}

/// The low-pass filter of the autopilot whose telemetry a scenario's IMU stream is, Hz
/// (`None`: the sensor's own bandwidth only). The fixed-wing's autopilot filters its
/// sensors before the 10 Hz telemetry samples them.
pub(crate) fn autopilot_lowpass_hz(kind: ScenarioKind) -> Option<f64> {
    (kind == ScenarioKind::FixedWing).then_some(5.0)
}

/// Limit the inertial sensors' bandwidth to the scenario's autopilot filter (kept when the
/// sensor grade changes: the filter sits after the part).
pub(crate) fn apply_autopilot_filter(kind: ScenarioKind, s: &mut SensorConfig) {
    if let Some(f) = autopilot_lowpass_hz(kind) {
        s.gyro.bandwidth_hz = s.gyro.bandwidth_hz.min(f);
        s.accel.bandwidth_hz = s.accel.bandwidth_hz.min(f);
    }
}

/// Sensor defaults of a scenario's vehicle.
pub(crate) fn sensors_for(kind: ScenarioKind) -> SensorConfig {
    let mut s = SensorConfig::default();
    if matches!(
        kind,
        ScenarioKind::Static
            | ScenarioKind::AccelCalibration
            | ScenarioKind::GyroCalibration
            | ScenarioKind::MagCalibration
    ) {
        s.vibration = VibrationConfig::none();
        s.mag.engine_interference_ut = [0.0; 3];
    }
    if matches!(kind, ScenarioKind::UavSurvey | ScenarioKind::Multirotor) {
        s.vibration = VibrationConfig::electric();
    }
    if kind == ScenarioKind::Car {
        s.vibration = VibrationConfig::car();
        // A 100 Hz stream from a part that decimates (as MEMS parts at a set output rate
        // do). Point samples of the part's 200 Hz accelerometer bandwidth turned the
        // engine's second order — 100 Hz at 3000 rpm, 30 m/s — into a constant vertical
        // specific force of −0.44 m/s² on the highway (test
        // `the_car_imu_does_not_alias_the_engine_to_a_constant`): the estimators'
        // vertical velocity ran 1 m/s off, their GNSS velocities were refused (164 of 900
        // in 90 s) and they reset twice.
        s.imu_output_average = true;
    }
    if kind == ScenarioKind::FixedWing {
        s.vibration = VibrationConfig::electric();
    }
    apply_autopilot_filter(kind, &mut s);
    if kind == ScenarioKind::FixedWing {
        s.gnss_report = super::GnssReport {
            accuracies: false,
            vel_d: false,
            num_sv: true,
        };
    }
    s
}
