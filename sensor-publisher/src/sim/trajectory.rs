//! Kinematic trajectories with continuous acceleration and angular rate.
//!
//! A trajectory is built from smooth *profiles*: piecewise-constant values joined by
//! quintic "smootherstep" transitions (value, first and second derivative continuous), so
//! acceleration and angular rate never step. Three motion models exist:
//!
//! - **fixed wing**: profiles of airspeed V (no wind, so also ground speed), flight-path
//!   angle γ and commanded bank φ; heading follows the coordinated-turn relation
//!   ψ̇ = g₀ tan φ / V. NED velocity is `V [cos γ cos ψ, cos γ sin ψ, −sin γ]`. The body
//!   axes follow from the *specific force*: the wind y axis is perpendicular to the
//!   velocity and to the specific force (so the lateral specific force is exactly zero:
//!   a perfectly coordinated flight), and the body is pitched above the velocity by an
//!   angle of attack proportional to the load factor, `α = α₁g · n`.
//! - **multirotor**: profiles of the NED velocity components and of yaw; the body z axis
//!   is along the thrust, i.e. opposite to the specific force; x is the yaw direction
//!   projected onto the plane normal to z.
//! - **ground vehicle**: profiles of speed V and path curvature κ on a level road;
//!   heading follows ψ̇ = κ V. NED velocity is `V [cos ψ, sin ψ, 0]`. The body is yawed to
//!   the path (no sideslip) and rolls and pitches on its suspension in proportion to the
//!   lateral and longitudinal acceleration (`φ = −k_φ V ψ̇`, `θ = k_θ V̇`: it leans out of
//!   a turn, squats when accelerating, dives when braking).
//! - **attitude only** (static and calibration scenarios): the position is fixed and the
//!   attitude is a sequence of holds and rotations about body axes by given angles.
//!
//! Position (geodetic latitude, longitude, ellipsoidal height), heading (fixed wing) and the
//! engine phase are integrated with RK4 on a fixed 10 ms grid; a query between grid nodes
//! takes one partial RK4 step from the node, so truth is available at any time. The
//! specific force is exact for the WGS-84 Earth:
//! `f = v̇ + (2 ω_ie + ω_en) × v − g` (NED, normal gravity down), and the gyro truth is
//! `ω_ib = ω_nb + C_bn (ω_ie + ω_en)`; Earth rotation (ω_ie) can be switched off.
//! `ω_nb` is the central difference (δ = 1 ms) of the attitude for the fixed-wing and
//! multirotor models (second-order accurate), analytic for rotations.

use super::earth::{earth_rate_ned, normal_gravity, radii, transport_rate_ned, G0};
use super::math::*;

/// One smooth transition of a profile.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Trans {
    t0: f64,
    t1: f64,
    v0: f64,
    v1: f64,
}

/// A scalar function of time: constant pieces joined by quintic transitions.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Profile {
    init: f64,
    tr: Vec<Trans>,
}

impl Profile {
    pub(crate) fn new(init: f64) -> Self {
        Self {
            init,
            tr: Vec::new(),
        }
    }
    /// Value at the end of the last transition.
    pub(crate) fn end_value(&self) -> f64 {
        self.tr.last().map_or(self.init, |t| t.v1)
    }
    fn end_time(&self) -> f64 {
        self.tr.last().map_or(f64::NEG_INFINITY, |t| t.t1)
    }
    /// Move smoothly to `v1` over `dur` seconds from `t0` (or from the end of the previous
    /// transition if that is later).
    pub(crate) fn set(&mut self, t0: f64, dur: f64, v1: f64) {
        let t0 = t0.max(self.end_time());
        let v0 = self.end_value();
        if dur <= 0.0 {
            self.tr.push(Trans { t0, t1: t0, v0, v1 });
        } else {
            self.tr.push(Trans {
                t0,
                t1: t0 + dur,
                v0,
                v1,
            });
        }
    }
    /// Value, first and second time derivative at `t`.
    pub(crate) fn eval(&self, t: f64) -> (f64, f64, f64) {
        let i = self.tr.partition_point(|x| x.t0 <= t);
        if i == 0 {
            return (self.init, 0.0, 0.0);
        }
        let x = &self.tr[i - 1];
        if t >= x.t1 {
            return (x.v1, 0.0, 0.0);
        }
        let d = x.t1 - x.t0;
        let (s, ds, dds) = smootherstep((t - x.t0) / d);
        let dv = x.v1 - x.v0;
        (x.v0 + dv * s, dv * ds / d, dv * dds / (d * d))
    }
    pub(crate) fn value(&self, t: f64) -> f64 {
        self.eval(t).0
    }
}

/// A rotation of the attitude-only model about a body axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RotStep {
    t0: f64,
    t1: f64,
    axis_b: V3,
    angle: f64,
    q_start: [f64; 4],
    q_end: [f64; 4],
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Motion {
    FixedWing {
        v: Profile,
        gamma: Profile,
        bank: Profile,
        alpha_per_g: f64,
    },
    Multirotor {
        vn: Profile,
        ve: Profile,
        vd: Profile,
        yaw: Profile,
    },
    Attitude {
        q0: [f64; 4],
        steps: Vec<RotStep>,
    },
    Ground {
        v: Profile,
        curvature: Profile,
        /// Roll per lateral acceleration, rad per m/s².
        roll_per_mps2: f64,
        /// Pitch per longitudinal acceleration, rad per m/s².
        pitch_per_mps2: f64,
    },
}

/// The kinematic truth at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    /// Time since the start, s.
    pub t_s: f64,
    /// Geodetic latitude, rad.
    pub lat_rad: f64,
    /// Longitude, rad.
    pub lon_rad: f64,
    /// Height above the WGS-84 ellipsoid, m.
    pub h_m: f64,
    /// NED velocity, m/s.
    pub vel_ned_mps: V3,
    /// Time derivative of the NED velocity components, m/s².
    pub accel_ned_mps2: V3,
    /// Body FRD → NED rotation matrix.
    pub c_nb: M3,
    /// Body rate relative to NED, body axes, rad/s.
    pub rate_nb_body_rad_s: V3,
    /// Inertial body rate (what an ideal gyro measures), body axes, rad/s.
    pub rate_ib_body_rad_s: V3,
    /// Specific force (what an ideal accelerometer measures), body axes, m/s².
    pub specific_force_body_mps2: V3,
    /// Normal gravity magnitude, m/s².
    pub gravity_mps2: f64,
    /// Airspeed (no wind: ground-relative speed), m/s.
    pub airspeed_mps: f64,
    /// Engine speed, rpm.
    pub engine_rpm: f64,
    /// Engine crank phase, rad (integral of the engine speed).
    pub engine_phase_rad: f64,
}

const NODE_DT: f64 = 0.01;
const DIFF_DT: f64 = 1e-3;

/// A trajectory: motion profiles, engine speed and the integrated position.
#[derive(Debug, Clone)]
pub struct Trajectory {
    motion: Motion,
    rpm: Profile,
    earth_rotation: bool,
    duration_s: f64,
    node_t: f64,
    node_k: u64,
    // lat, lon, h, psi, engine phase
    node: [f64; 5],
    start: [f64; 5],
}

impl Trajectory {
    pub(crate) fn new(
        motion: Motion,
        rpm: Profile,
        lat0_rad: f64,
        lon0_rad: f64,
        h0_m: f64,
        psi0_rad: f64,
        duration_s: f64,
    ) -> Self {
        let start = [lat0_rad, lon0_rad, h0_m, psi0_rad, 0.0];
        Self {
            motion,
            rpm,
            earth_rotation: true,
            duration_s,
            node_t: 0.0,
            node_k: 0,
            node: start,
            start,
        }
    }

    /// Include the Earth rotation rate in gyro truth and the Coriolis term in the specific
    /// force (default `true`).
    pub fn set_earth_rotation(&mut self, on: bool) {
        self.earth_rotation = on;
    }

    /// The natural length of the trajectory, s (it holds its last state afterwards).
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Restart the position integration from the initial state.
    pub fn rewind(&mut self) {
        self.node_t = 0.0;
        self.node_k = 0;
        self.node = self.start;
    }

    /// Velocity (NED) and its derivative at `t` for heading `psi` (fixed wing), and the
    /// heading rate.
    fn vel_acc(&self, t: f64, psi: f64) -> (V3, V3, f64) {
        match &self.motion {
            Motion::FixedWing { v, gamma, bank, .. } => {
                let (vv, dv, _) = v.eval(t);
                let (g, dg, _) = gamma.eval(t);
                let phi = bank.value(t);
                let psidot = G0 * phi.tan() / vv.max(1.0);
                let (sg, cg) = g.sin_cos();
                let (sp, cp) = psi.sin_cos();
                let u = [cg * cp, cg * sp, -sg];
                let du = [
                    -dg * sg * cp - psidot * cg * sp,
                    -dg * sg * sp + psidot * cg * cp,
                    -dg * cg,
                ];
                (scale(u, vv), add(scale(u, dv), scale(du, vv)), psidot)
            }
            Motion::Multirotor { vn, ve, vd, .. } => {
                let (a, da, _) = vn.eval(t);
                let (b, db, _) = ve.eval(t);
                let (c, dc, _) = vd.eval(t);
                ([a, b, c], [da, db, dc], 0.0)
            }
            Motion::Attitude { .. } => ([0.0; 3], [0.0; 3], 0.0),
            Motion::Ground { v, curvature, .. } => {
                let (vv, dv, _) = v.eval(t);
                let psidot = curvature.value(t) * vv;
                let (sp, cp) = psi.sin_cos();
                (
                    [vv * cp, vv * sp, 0.0],
                    [dv * cp - vv * psidot * sp, dv * sp + vv * psidot * cp, 0.0],
                    psidot,
                )
            }
        }
    }

    fn deriv(&self, t: f64, y: &[f64; 5]) -> [f64; 5] {
        let (v, _, psidot) = self.vel_acc(t, y[3]);
        let (m, n) = radii(y[0]);
        let rpm = self.rpm.value(t);
        [
            v[0] / (m + y[2]),
            v[1] / ((n + y[2]) * y[0].cos()),
            -v[2],
            psidot,
            rpm * (std::f64::consts::TAU / 60.0),
        ]
    }

    fn rk4(&self, t: f64, y: &[f64; 5], h: f64) -> [f64; 5] {
        let k1 = self.deriv(t, y);
        let mut y2 = *y;
        for i in 0..5 {
            y2[i] = y[i] + 0.5 * h * k1[i];
        }
        let k2 = self.deriv(t + 0.5 * h, &y2);
        for i in 0..5 {
            y2[i] = y[i] + 0.5 * h * k2[i];
        }
        let k3 = self.deriv(t + 0.5 * h, &y2);
        for i in 0..5 {
            y2[i] = y[i] + h * k3[i];
        }
        let k4 = self.deriv(t + h, &y2);
        let mut out = *y;
        for i in 0..5 {
            out[i] = y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out
    }

    /// Integrated state at `t` (queries should be non-decreasing for speed; earlier
    /// times are integrated again from the start).
    fn state_at(&mut self, t: f64) -> [f64; 5] {
        // Grid index of the last node at or before t (a tolerance keeps t = k·Δ on node k).
        let k_target = ((t / NODE_DT) + 1e-7).floor().max(0.0) as u64;
        if k_target < self.node_k {
            self.rewind();
        }
        while self.node_k < k_target {
            self.node = self.rk4(self.node_t, &self.node, NODE_DT);
            self.node_k += 1;
            self.node_t = self.node_k as f64 * NODE_DT;
        }
        let dt = t - self.node_t;
        if dt != 0.0 {
            self.rk4(self.node_t, &self.node, dt)
        } else {
            self.node
        }
    }

    /// Specific force in NED at a state.
    fn specific_force_ned(&self, lat: f64, h: f64, v: V3, a: V3) -> (V3, f64) {
        let g = normal_gravity(lat, h);
        let mut w = transport_rate_ned(lat, h, v);
        if self.earth_rotation {
            let wie = earth_rate_ned(lat);
            w = add(w, scale(wie, 2.0));
        }
        let f = add(a, cross(w, v));
        ([f[0], f[1], f[2] - g], g)
    }

    fn attitude(&self, t: f64, psi: f64, lat: f64, h: f64) -> (M3, V3) {
        let (v, a, _) = self.vel_acc(t, psi);
        let (f, _) = self.specific_force_ned(lat, h, v, a);
        match &self.motion {
            Motion::FixedWing {
                gamma, alpha_per_g, ..
            } => {
                let g = gamma.value(t);
                let (sg, cg) = g.sin_cos();
                let (sp, cp) = psi.sin_cos();
                let xw = [cg * cp, cg * sp, -sg];
                let fp = sub(f, scale(xw, dot(f, xw)));
                let n = norm(fp);
                let zw = if n > 1e-9 {
                    scale(fp, -1.0 / n)
                } else {
                    [sg * cp, sg * sp, cg]
                };
                let yw = cross(zw, xw);
                let alpha = alpha_per_g * n / G0;
                let (sa, ca) = alpha.sin_cos();
                let xb = sub(scale(xw, ca), scale(zw, sa));
                let zb = add(scale(xw, sa), scale(zw, ca));
                (dcm_from_axes(xb, yw, zb), f)
            }
            Motion::Multirotor { yaw, .. } => {
                let zb = normalize(scale(f, -1.0));
                let y = yaw.value(t);
                let hd = [y.cos(), y.sin(), 0.0];
                let xb = normalize(sub(hd, scale(zb, dot(hd, zb))));
                let yb = cross(zb, xb);
                (dcm_from_axes(xb, yb, zb), f)
            }
            Motion::Attitude { .. } => (dcm_from_quat(self.att_quat(t).0), f),
            Motion::Ground {
                v,
                curvature,
                roll_per_mps2,
                pitch_per_mps2,
            } => {
                let (vv, dv, _) = v.eval(t);
                let a_lat = curvature.value(t) * vv * vv;
                let roll = -roll_per_mps2 * a_lat;
                let pitch = pitch_per_mps2 * dv;
                (dcm_from_euler(roll, pitch, psi), f)
            }
        }
    }

    /// Attitude-only model: quaternion and body rate relative to NED at `t`.
    fn att_quat(&self, t: f64) -> ([f64; 4], V3) {
        let Motion::Attitude { q0, steps } = &self.motion else {
            return ([1.0, 0.0, 0.0, 0.0], [0.0; 3]);
        };
        let i = steps.partition_point(|s| s.t0 <= t);
        if i == 0 {
            return (*q0, [0.0; 3]);
        }
        let s = &steps[i - 1];
        if t >= s.t1 {
            return (s.q_end, [0.0; 3]);
        }
        let d = s.t1 - s.t0;
        let (u, du, _) = smootherstep((t - s.t0) / d);
        let q = quat_mul(s.q_start, quat_from_rotvec(scale(s.axis_b, s.angle * u)));
        (q, scale(s.axis_b, s.angle * du / d))
    }

    /// Full kinematic truth at `t` seconds.
    pub fn at(&mut self, t: f64) -> Kinematics {
        let te = t.min(self.duration_s.max(0.0));
        let y = self.state_at(t);
        // Beyond the natural end the motion holds its last (stationary) state; position
        // and engine phase keep integrating (zero velocity for every shipped scenario).
        let (lat, lon, h, psi) = (y[0], y[1], y[2], y[3]);
        let (v, a, psidot) = self.vel_acc(te, psi);
        let (f_n, g) = self.specific_force_ned(lat, h, v, a);
        let (c_nb, w_nb) = match &self.motion {
            Motion::Attitude { .. } => {
                let (q, w) = self.att_quat(te);
                (dcm_from_quat(q), w)
            }
            _ => {
                let (c, _) = self.attitude(te, psi, lat, h);
                // Central difference of the attitude; heading by its Taylor expansion,
                // position linearly (its effect on the attitude is through g and ω_en).
                let psidd = self.psi_ddot(te);
                let (m, _) = radii(lat);
                let dlat = v[0] / (m + h) * DIFF_DT;
                let dh = -v[2] * DIFF_DT;
                let dpsi = psidot * DIFF_DT;
                let half = 0.5 * psidd * DIFF_DT * DIFF_DT;
                let (cm, _) = self.attitude(te - DIFF_DT, psi - dpsi + half, lat - dlat, h - dh);
                let (cp, _) = self.attitude(te + DIFF_DT, psi + dpsi + half, lat + dlat, h + dh);
                let r = mtm(&cm, &cp);
                (c, scale(rotvec_from_dcm(&r), 0.5 / DIFF_DT))
            }
        };
        let mut w_in = transport_rate_ned(lat, h, v);
        if self.earth_rotation {
            w_in = add(w_in, earth_rate_ned(lat));
        }
        let w_ib = add(w_nb, mtv(&c_nb, w_in));
        let f_b = mtv(&c_nb, f_n);
        let airspeed = norm(v);
        Kinematics {
            t_s: t,
            lat_rad: lat,
            lon_rad: lon,
            h_m: h,
            vel_ned_mps: v,
            accel_ned_mps2: a,
            c_nb,
            rate_nb_body_rad_s: w_nb,
            rate_ib_body_rad_s: w_ib,
            specific_force_body_mps2: f_b,
            gravity_mps2: g,
            airspeed_mps: airspeed,
            engine_rpm: self.rpm.value(t),
            engine_phase_rad: y[4],
        }
    }

    fn psi_ddot(&self, t: f64) -> f64 {
        match &self.motion {
            Motion::FixedWing { v, bank, .. } => {
                let (vv, dv, _) = v.eval(t);
                let (phi, dphi, _) = bank.eval(t);
                if vv < 1.0 {
                    let c = phi.cos();
                    return G0 * dphi / (c * c);
                }
                let c = phi.cos();
                G0 * (dphi / (c * c) * vv - phi.tan() * dv) / (vv * vv)
            }
            Motion::Ground { v, curvature, .. } => {
                let (vv, dv, _) = v.eval(t);
                let (k, dk, _) = curvature.eval(t);
                dk * vv + k * dv
            }
            _ => 0.0,
        }
    }
}

// -------------------------------------------------------------------------------------
// Builders
// -------------------------------------------------------------------------------------

/// Builds a fixed-wing trajectory segment by segment, tracking height above the start
/// and heading change analytically (by quadrature of the same profiles the trajectory
/// integrates) so that climbs, descents and turns end where they should.
pub(crate) struct FixedWingBuilder {
    pub t: f64,
    pub v: Profile,
    pub gamma: Profile,
    pub bank: Profile,
    pub rpm: Profile,
    /// Height above the start, m.
    pub h_rel: f64,
    /// Heading change from the start, rad.
    pub psi_rel: f64,
    /// Flat-earth horizontal displacement from the start (north, east), m — approximate,
    /// for laying out patterns.
    pub ne: [f64; 2],
    pub psi0: f64,
}

impl FixedWingBuilder {
    pub(crate) fn new(psi0: f64, rpm0: f64) -> Self {
        Self {
            t: 0.0,
            v: Profile::new(0.0),
            gamma: Profile::new(0.0),
            bank: Profile::new(0.0),
            rpm: Profile::new(rpm0),
            h_rel: 0.0,
            psi_rel: 0.0,
            ne: [0.0; 2],
            psi0,
        }
    }

    /// Advance time by `dur`, accumulating height, heading and displacement.
    pub(crate) fn advance(&mut self, dur: f64) {
        if dur <= 0.0 {
            return;
        }
        let n = ((dur / 0.02).ceil() as usize).max(2);
        let h = dur / n as f64;
        let t0 = self.t;
        for i in 0..n {
            let a = t0 + h * i as f64;
            let b = a + h;
            let m = 0.5 * (a + b);
            let psid = |t: f64| G0 * self.bank.value(t).tan() / self.v.value(t).max(1.0);
            let dpsi = (psid(a) + 4.0 * psid(m) + psid(b)) * h / 6.0;
            let hd = |t: f64| self.v.value(t) * self.gamma.value(t).sin();
            let dh = (hd(a) + 4.0 * hd(m) + hd(b)) * h / 6.0;
            let psi_mid = self.psi0 + self.psi_rel + 0.5 * dpsi;
            let gs = self.v.value(m) * self.gamma.value(m).cos();
            self.ne[0] += gs * psi_mid.cos() * h;
            self.ne[1] += gs * psi_mid.sin() * h;
            self.psi_rel += dpsi;
            self.h_rel += dh;
        }
        self.t = t0 + dur;
    }

    pub(crate) fn speed(&mut self, v1: f64, dur: f64) {
        self.v.set(self.t, dur, v1);
    }
    pub(crate) fn engine(&mut self, rpm: f64, dur: f64) {
        self.rpm.set(self.t, dur, rpm);
    }

    /// Turn by `dpsi` (rad, positive right) at bank `bank` (rad, magnitude), rolling in and
    /// out over `ramp` s each; the speed must be constant during the turn.
    pub(crate) fn turn(&mut self, dpsi: f64, bank: f64, ramp: f64) {
        let v = self.v.value(self.t).max(1.0);
        let sgn = dpsi.signum();
        let per_ramp = simpson(0.0, ramp, 200, |t| {
            G0 * (bank * smootherstep(t / ramp).0).tan() / v
        });
        let rate = G0 * bank.tan() / v;
        let hold = ((dpsi.abs() - 2.0 * per_ramp) / rate).max(0.0);
        self.bank.set(self.t, ramp, sgn * bank);
        self.advance(ramp + hold);
        self.bank.set(self.t, ramp, 0.0);
        self.advance(ramp);
    }

    /// Climb or descend to `h_target` (m above start) at flight-path angle magnitude
    /// `gamma` (rad), with `ramp` s pitch transitions; constant speed required.
    pub(crate) fn climb_to(&mut self, h_target: f64, gamma: f64, ramp: f64) {
        let v = self.v.value(self.t);
        let dh = h_target - self.h_rel;
        let g = gamma * dh.signum();
        let per_ramp = simpson(0.0, ramp, 200, |t| v * (g * smootherstep(t / ramp).0).sin());
        let hold = ((dh - 2.0 * per_ramp) / (v * g.sin())).max(0.0);
        self.gamma.set(self.t, ramp, g);
        self.advance(ramp + hold);
        self.gamma.set(self.t, ramp, 0.0);
        self.advance(ramp);
    }

    /// Final approach and landing from the current height at constant speed: descend at
    /// `gamma` (rad), flare over `flare` s to level while slowing to `v_td`, touching
    /// down at the start height.
    pub(crate) fn land(&mut self, gamma: f64, ramp: f64, flare: f64, v_td: f64) {
        let v = self.v.value(self.t);
        let g = -gamma.abs();
        let c_in = simpson(0.0, ramp, 200, |t| v * (g * smootherstep(t / ramp).0).sin());
        let c_fl = simpson(0.0, flare, 400, |t| {
            let s = smootherstep(t / flare).0;
            (v + (v_td - v) * s) * (g * (1.0 - s)).sin()
        });
        let hold = ((-self.h_rel - c_in - c_fl) / (v * g.sin())).max(0.0);
        self.gamma.set(self.t, ramp, g);
        self.advance(ramp + hold);
        self.gamma.set(self.t, flare, 0.0);
        self.v.set(self.t, flare, v_td);
        self.advance(flare);
    }

    pub(crate) fn build(self, alpha_per_g: f64) -> (Motion, Profile, f64, f64) {
        (
            Motion::FixedWing {
                v: self.v,
                gamma: self.gamma,
                bank: self.bank,
                alpha_per_g,
            },
            self.rpm,
            self.t,
            self.psi0,
        )
    }
}

/// Builds a multirotor trajectory from velocity and yaw profiles.
pub(crate) struct MultirotorBuilder {
    pub t: f64,
    pub vn: Profile,
    pub ve: Profile,
    pub vd: Profile,
    pub yaw: Profile,
    pub rpm: Profile,
}

impl MultirotorBuilder {
    pub(crate) fn new(yaw0: f64, rpm0: f64) -> Self {
        Self {
            t: 0.0,
            vn: Profile::new(0.0),
            ve: Profile::new(0.0),
            vd: Profile::new(0.0),
            yaw: Profile::new(yaw0),
            rpm: Profile::new(rpm0),
        }
    }
    /// Change velocity to `v` (NED) over `ramp` s, then hold it for `hold` s.
    pub(crate) fn go(&mut self, v: V3, ramp: f64, hold: f64) {
        self.vn.set(self.t, ramp, v[0]);
        self.ve.set(self.t, ramp, v[1]);
        self.vd.set(self.t, ramp, v[2]);
        self.t += ramp + hold;
    }
    /// Move by `d` metres (NED) with a smooth velocity pulse of peak speed `v` (m/s).
    pub(crate) fn move_by(&mut self, d: V3, v: f64, ramp: f64) {
        let len = norm(d);
        if len <= 0.0 {
            return;
        }
        let u = scale(d, 1.0 / len);
        // Each ramp covers v·ramp/2; the hold covers the rest.
        let hold = ((len - v * ramp) / v).max(0.0);
        let vv = if hold == 0.0 { len / ramp } else { v };
        self.go(scale(u, vv), ramp, hold);
        self.go([0.0; 3], ramp, 0.0);
    }
    /// Yaw to `yaw` (rad, absolute, unwrapped) over `dur` s.
    pub(crate) fn yaw_to(&mut self, yaw: f64, dur: f64) {
        self.yaw.set(self.t, dur, yaw);
        self.t += dur;
    }
    pub(crate) fn hold(&mut self, dur: f64) {
        self.t += dur;
    }
    pub(crate) fn build(self) -> (Motion, Profile, f64) {
        (
            Motion::Multirotor {
                vn: self.vn,
                ve: self.ve,
                vd: self.vd,
                yaw: self.yaw,
            },
            self.rpm,
            self.t,
        )
    }
}

/// Builds an attitude-only (fixed position) trajectory from holds and rotations.
pub(crate) struct AttitudeBuilder {
    pub t: f64,
    q0: [f64; 4],
    q: [f64; 4],
    steps: Vec<RotStep>,
}

impl AttitudeBuilder {
    pub(crate) fn new(roll: f64, pitch: f64, yaw: f64) -> Self {
        let q = quat_from_dcm(&dcm_from_euler(roll, pitch, yaw));
        Self {
            t: 0.0,
            q0: q,
            q,
            steps: Vec::new(),
        }
    }
    pub(crate) fn hold(&mut self, dur: f64) {
        self.t += dur.max(0.0);
    }
    /// Rotate by `angle` (rad) about the body axis `axis` (unit vector) in `dur` s.
    pub(crate) fn rotate(&mut self, axis: V3, angle: f64, dur: f64) {
        let axis = normalize(axis);
        let q_end = quat_mul(self.q, quat_from_rotvec(scale(axis, angle)));
        self.steps.push(RotStep {
            t0: self.t,
            t1: self.t + dur,
            axis_b: axis,
            angle,
            q_start: self.q,
            q_end,
        });
        self.q = q_end;
        self.t += dur;
    }
    pub(crate) fn build(self) -> (Motion, f64) {
        (
            Motion::Attitude {
                q0: self.q0,
                steps: self.steps,
            },
            self.t,
        )
    }
}

/// Builds a ground-vehicle trajectory (level road) from speed and curvature profiles,
/// tracking the heading change and the flat-earth displacement.
pub(crate) struct GroundBuilder {
    pub t: f64,
    pub v: Profile,
    pub curvature: Profile,
    pub rpm: Profile,
    /// Heading change from the start, rad.
    pub psi_rel: f64,
}

impl GroundBuilder {
    pub(crate) fn new(rpm0: f64) -> Self {
        Self {
            t: 0.0,
            v: Profile::new(0.0),
            curvature: Profile::new(0.0),
            rpm: Profile::new(rpm0),
            psi_rel: 0.0,
        }
    }
    /// Advance time by `dur`, accumulating the heading change.
    pub(crate) fn advance(&mut self, dur: f64) {
        if dur <= 0.0 {
            return;
        }
        let (a, b) = (self.t, self.t + dur);
        let n = ((dur / 0.02).ceil() as usize).max(2);
        self.psi_rel += simpson(a, b, n, |t| self.curvature.value(t) * self.v.value(t));
        self.t = b;
    }
    /// Change speed to `v1` (m/s) over `dur` s (and advance), with the engine speed
    /// following.
    pub(crate) fn speed(&mut self, v1: f64, dur: f64) {
        self.v.set(self.t, dur, v1);
        let rpm = if v1 > 0.5 { 1500.0 + 50.0 * v1 } else { 800.0 };
        self.rpm.set(self.t, dur.min(3.0), rpm);
        self.advance(dur);
    }
    /// Turn by `dpsi` (rad, positive right) on a curve of radius `radius_m` entered and
    /// left over `ramp` s of changing curvature each (a clothoid-like transition), at the
    /// current (constant) speed.
    pub(crate) fn turn(&mut self, dpsi: f64, radius_m: f64, ramp: f64) {
        let v = self.v.value(self.t).max(0.5);
        let k = dpsi.signum() / radius_m;
        // Heading gained in each transition: ∫ k·s(t/ramp)·v dt = k·v·ramp/2.
        let per_ramp = 0.5 * k.abs() * v * ramp;
        let hold = ((dpsi.abs() - 2.0 * per_ramp) / (k.abs() * v)).max(0.0);
        self.curvature.set(self.t, ramp, k);
        self.advance(ramp + hold);
        self.curvature.set(self.t, ramp, 0.0);
        self.advance(ramp);
    }
    pub(crate) fn build(self, roll_per_mps2: f64, pitch_per_mps2: f64) -> (Motion, Profile, f64) {
        (
            Motion::Ground {
                v: self.v,
                curvature: self.curvature,
                roll_per_mps2,
                pitch_per_mps2,
            },
            self.rpm,
            self.t,
        )
    }
}
