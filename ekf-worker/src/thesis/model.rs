//! The system model of the thesis EKF (thesis chapter 5.1, equations (22)–(27), (30)–(33)),
//! as pure, allocation-free functions on `nalgebra` static matrices.
//!
//! State index layout (thesis equation (22)):
//! `x = [p_N, p_E, p_D, v_x, v_y, v_z, φ, θ, ψ, b_gx, b_gy, b_gz, p_0]`.
//! Input (thesis equation (24)): `u = [f_x, f_y, f_z, ω_x, ω_y, ω_z]`, body FRD, specific
//! force in m/s² (a level unit at rest reads `f_z ≈ −g`), rate in rad/s.
//!
//! Every deviation from the printed equations is listed in `EQUATIONS-thesis.md`.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Number of states (thesis (22)).
pub const NX: usize = 13;
/// Number of process-noise channels: 3 accelerometer, 3 gyro, 3 gyro-bias random walk,
/// 1 reference-pressure random walk (the diagonal of the thesis' `Q`, chapter 5.1).
pub const NW: usize = 10;

/// Index of `p_N` (position block, NED, m).
pub const I_POS: usize = 0;
/// Index of `v_x` (velocity block, body FRD, m/s).
pub const I_VEL: usize = 3;
/// Index of `φ` (roll); `θ` and `ψ` follow (rad).
pub const I_ATT: usize = 6;
/// Index of `ψ` (yaw, rad).
pub const I_YAW: usize = 8;
/// Index of `b_gx` (gyro bias block, rad/s).
pub const I_BIAS: usize = 9;
/// Index of `p_0` (reference pressure, Pa).
pub const I_P0: usize = 12;

/// Constant `k₁` of the barometric formula, thesis equation (35).
pub const K1: f64 = common::atmosphere::THESIS_K1;
/// Constant `k₂` of the barometric formula, thesis equation (35).
pub const K2: f64 = common::atmosphere::THESIS_K2;

/// State vector.
pub type StateVec = SVector<f64, NX>;
/// State covariance / transition matrix.
pub type StateMat = SMatrix<f64, NX, NX>;
/// Noise input matrix `G` extended to the bias and `p_0` random walks.
pub type NoiseMat = SMatrix<f64, NX, NW>;

/// Sines and cosines of the three Euler angles, evaluated once per step and shared by
/// `f`, `A`, `G` and the measurement Jacobians (the same values the angle-based functions
/// below compute).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EulerTrig {
    /// sin φ, cos φ.
    pub sf: f64,
    /// cos φ.
    pub cf: f64,
    /// sin θ.
    pub st: f64,
    /// cos θ.
    pub ct: f64,
    /// sin ψ.
    pub sp: f64,
    /// cos ψ.
    pub cp: f64,
}

impl EulerTrig {
    /// The sines and cosines of roll `phi`, pitch `theta` and yaw `psi` (rad).
    pub fn new(phi: f64, theta: f64, psi: f64) -> Self {
        let (sf, cf) = phi.sin_cos();
        let (st, ct) = theta.sin_cos();
        let (sp, cp) = psi.sin_cos();
        Self {
            sf,
            cf,
            st,
            ct,
            sp,
            cp,
        }
    }

    /// Of the attitude states of `x`.
    pub fn of_state(x: &StateVec) -> Self {
        Self::new(x[I_ATT], x[I_ATT + 1], x[I_ATT + 2])
    }

    /// `C_bⁿ` (thesis (25), (26)); see [`dcm_bn`].
    pub fn dcm_bn(&self) -> Matrix3<f64> {
        let Self {
            sf,
            cf,
            st,
            ct,
            sp,
            cp,
        } = *self;
        Matrix3::new(
            ct * cp,
            sf * st * cp - cf * sp,
            cf * st * cp + sf * sp,
            ct * sp,
            sf * st * sp + cf * cp,
            cf * st * sp - sf * cp,
            -st,
            sf * ct,
            cf * ct,
        )
    }

    /// `∂C_bⁿ/∂φ`, `∂C_bⁿ/∂θ`, `∂C_bⁿ/∂ψ`; see [`dcm_bn_partials`].
    pub fn dcm_bn_partials(&self) -> [Matrix3<f64>; 3] {
        let Self {
            sf,
            cf,
            st,
            ct,
            sp,
            cp,
        } = *self;
        let d_phi = Matrix3::new(
            0.0,
            cf * st * cp + sf * sp,
            -sf * st * cp + cf * sp,
            0.0,
            cf * st * sp - sf * cp,
            -sf * st * sp - cf * cp,
            0.0,
            cf * ct,
            -sf * ct,
        );
        let d_theta = Matrix3::new(
            -st * cp,
            sf * ct * cp,
            cf * ct * cp,
            -st * sp,
            sf * ct * sp,
            cf * ct * sp,
            -ct,
            -sf * st,
            -cf * st,
        );
        let d_psi = Matrix3::new(
            -ct * sp,
            -sf * st * sp - cf * cp,
            -cf * st * sp + sf * cp,
            ct * cp,
            sf * st * cp - cf * sp,
            cf * st * cp + sf * sp,
            0.0,
            0.0,
            0.0,
        );
        [d_phi, d_theta, d_psi]
    }

    /// `E(φ, θ)`; see [`euler_rate_matrix`].
    pub fn euler_rate_matrix(&self) -> Matrix3<f64> {
        let Self { sf, cf, st, ct, .. } = *self;
        let tt = st / ct;
        let sec = 1.0 / ct;
        Matrix3::new(1.0, sf * tt, cf * tt, 0.0, cf, -sf, 0.0, sf * sec, cf * sec)
    }

    /// `C_nᵇ [0, 0, g]ᵀ`; see [`gravity_body`].
    pub fn gravity_body(&self, g: f64) -> Vector3<f64> {
        let Self { sf, cf, st, ct, .. } = *self;
        Vector3::new(-st * g, sf * ct * g, cf * ct * g)
    }
}

/// Direction cosine matrix `C_bⁿ` (body FRD → NED) of the Z-Y-X Euler angles
/// (yaw ψ, pitch θ, roll φ); `C_nᵇ` is its transpose (thesis (25), (26)).
pub fn dcm_bn(phi: f64, theta: f64, psi: f64) -> Matrix3<f64> {
    EulerTrig::new(phi, theta, psi).dcm_bn()
}

/// Partial derivatives `∂C_bⁿ/∂φ`, `∂C_bⁿ/∂θ`, `∂C_bⁿ/∂ψ` (used for the analytic
/// Jacobians (30) and (33)).
pub fn dcm_bn_partials(phi: f64, theta: f64, psi: f64) -> [Matrix3<f64>; 3] {
    EulerTrig::new(phi, theta, psi).dcm_bn_partials()
}

/// Euler-angle kinematic matrix `E(φ, θ)` of thesis (25), third block row:
/// `[φ̇, θ̇, ψ̇]ᵀ = E (ω − b_g)`.
///
/// The printed matrix has `cos(θ) tan(θ)` and `cos(θ) sec(θ)` in its last column; the
/// kinematics require `cos(φ) tan(θ)` and `cos(φ) sec(θ)` (see `EQUATIONS-thesis.md`, I-2).
pub fn euler_rate_matrix(phi: f64, theta: f64) -> Matrix3<f64> {
    EulerTrig::new(phi, theta, 0.0).euler_rate_matrix()
}

/// Skew-symmetric matrix `[a]×` with `[a]× b = a × b` (thesis (27)).
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Gravity expressed in the body frame, `C_nᵇ [0, 0, g]ᵀ` (thesis (25)).
pub fn gravity_body(phi: f64, theta: f64, g: f64) -> Vector3<f64> {
    EulerTrig::new(phi, theta, 0.0).gravity_body(g)
}

fn vel(x: &StateVec) -> Vector3<f64> {
    Vector3::new(x[I_VEL], x[I_VEL + 1], x[I_VEL + 2])
}
fn bias(x: &StateVec) -> Vector3<f64> {
    Vector3::new(x[I_BIAS], x[I_BIAS + 1], x[I_BIAS + 2])
}

/// Number of rows of `A` (and of `F_k − I`) that are not zero: position, velocity,
/// attitude (the bias and `p₀` rows of `f` are zero, I-3).
pub const NA: usize = 9;
/// First column of the non-zero block of `A`: `f` depends on velocity, attitude and gyro
/// bias (columns 3–11), not on position or `p₀`.
pub const A_COL0: usize = I_VEL;
/// Columns `k` of row `i` of [`Linearisation::a`] (state column `A_COL0 + k`) that can be
/// non-zero; the other entries of the block are zero for every state and input:
///
/// - position rows: `C_bⁿ` (velocity columns) and `(∂C_bⁿ/∂·) v` (attitude columns), whose
///   ψ entry is zero in the down row (`∂C_bⁿ/∂ψ` has a zero last row);
/// - velocity rows: `−[w]×` (zero diagonal), the gravity term (no φ entry in the `x` row,
///   none for ψ), `−[v]×` on the bias columns (zero diagonal);
/// - attitude rows: `∂(E w)/∂φ`, `∂(E w)/∂θ` (zero in the θ row) and `−E` (zeros below
///   its first entry in the first column).
///
/// The filter's sparse products run over exactly these entries; the tests check the
/// pattern against the full matrix.
pub const A_ROW_COLS: [&[usize]; NA] = [
    &[0, 1, 2, 3, 4, 5],
    &[0, 1, 2, 3, 4, 5],
    &[0, 1, 2, 3, 4],
    &[1, 2, 4, 7, 8],
    &[0, 2, 3, 4, 6, 8],
    &[0, 1, 3, 4, 6, 7],
    &[3, 4, 6, 7, 8],
    &[3, 7, 8],
    &[3, 4, 7, 8],
];

/// The system function, its Jacobians and the noise input of thesis (25), (30), (31) at
/// one state and input, computed together from one evaluation of the trigonometric
/// functions and stored by their non-zero blocks only.
///
/// - `A = ∂f/∂x` is zero outside rows 0–8 × columns 3–11; [`Linearisation::a`] is that
///   9 × 9 block (`A[i, A_COL0 + j] = a[(i, j)]`).
/// - `G` of (31) (extended, I-4) is `∂v̇/∂f = I`, `∂v̇/∂ω = [v]×`,
///   `∂(φ̇, θ̇, ψ̇)/∂ω = E`, plus unit columns on the bias and `p₀` rows:
///   [`Linearisation::skew_v`] and [`Linearisation::e`] are its only non-constant blocks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearisation {
    /// `f(x, u)` for the position, velocity and attitude rows (the other rows are zero).
    pub xdot: SVector<f64, NA>,
    /// `A[0..9, 3..12]`.
    pub a: SMatrix<f64, NA, NA>,
    /// `[v_b]×` (`∂v̇/∂ω`).
    pub skew_v: Matrix3<f64>,
    /// `E(φ, θ)` (`∂(φ̇, θ̇, ψ̇)/∂ω`).
    pub e: Matrix3<f64>,
}

/// The attitude-dependent terms of `f`, `A` and `G` (25), (30), (31) at one state: the
/// sines and cosines of the Euler angles, `C_bⁿ` and `E(φ, θ)`. Computed once per IMU
/// sample for the state step (28) and kept for the linearisation of a covariance interval
/// that starts at that state (I-19), which then needs no trigonometric function of its own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeTerms {
    /// Sines and cosines of φ, θ, ψ.
    pub tr: EulerTrig,
    /// `C_bⁿ`.
    pub c: Matrix3<f64>,
    /// `E(φ, θ)`.
    pub e: Matrix3<f64>,
}

impl AttitudeTerms {
    /// Of the attitude states of `x`.
    pub fn of_state(x: &StateVec) -> Self {
        let tr = EulerTrig::of_state(x);
        Self {
            tr,
            c: tr.dcm_bn(),
            e: tr.euler_rate_matrix(),
        }
    }
}

/// `f(x, u)` (25) for the position, velocity and attitude rows (the other rows are zero),
/// without the Jacobians: the state part of a time step (28). Equal to
/// [`Linearisation::xdot`].
pub fn state_rate(
    x: &StateVec,
    f_b: &Vector3<f64>,
    w_b: &Vector3<f64>,
    g: f64,
) -> SVector<f64, NA> {
    state_rate_at(&AttitudeTerms::of_state(x), x, f_b, w_b, g)
}

/// [`state_rate`] with the attitude terms of `x` already evaluated.
pub fn state_rate_at(
    at: &AttitudeTerms,
    x: &StateVec,
    f_b: &Vector3<f64>,
    w_b: &Vector3<f64>,
    g: f64,
) -> SVector<f64, NA> {
    let w = w_b - bias(x);
    rates(at, &vel(x), &w, f_b, g)
}

/// The non-zero rows of `f` (25) from the attitude terms `at`, the body velocity `v`, the
/// bias-corrected rate `w` and the specific force `f_b`: shared by [`state_rate`] and
/// [`Linearisation::new`].
fn rates(
    at: &AttitudeTerms,
    v: &Vector3<f64>,
    w: &Vector3<f64>,
    f_b: &Vector3<f64>,
    g: f64,
) -> SVector<f64, NA> {
    let mut xdot = SVector::<f64, NA>::zeros();
    xdot.fixed_rows_mut::<3>(I_POS).copy_from(&(at.c * v));
    xdot.fixed_rows_mut::<3>(I_VEL)
        .copy_from(&(f_b + v.cross(w) + at.tr.gravity_body(g)));
    xdot.fixed_rows_mut::<3>(I_ATT).copy_from(&(at.e * w));
    xdot
}

impl Linearisation {
    /// `f` (25), `A` (30) and `G` (31) at state `x` with specific force `f_b` (m/s²) and
    /// rate `w_b` (rad/s), local gravity `g` (m/s²).
    ///
    /// - `ṗ = C_bⁿ v_b`
    /// - `v̇_b = f_b + v_b × (ω − b_g) + C_nᵇ [0, 0, g]ᵀ` — the `v_b × (ω − b_g)` term is the
    ///   centrifugal compensation of thesis (27); the sign of the gravity term follows the
    ///   specific-force convention of this project (interpretation I-1);
    /// - `[φ̇, θ̇, ψ̇] = E(φ, θ)(ω − b_g)`;
    /// - `ḃ_g = 0`, `ṗ₀ = 0` (interpretation I-3).
    ///
    /// Jacobian blocks (`w = ω − b_g`): `∂ṗ/∂v = C_bⁿ`, `∂ṗ/∂(φ,θ,ψ) = (∂C_bⁿ/∂·) v`;
    /// `∂v̇/∂v = −[w]×`, `∂v̇/∂b = −[v]×`, `∂v̇/∂(φ, θ)` from the gravity term; the Euler
    /// rows `∂(E w)/∂(φ, θ)` and `∂(E w)/∂b = −E`.
    pub fn new(x: &StateVec, f_b: &Vector3<f64>, w_b: &Vector3<f64>, g: f64) -> Self {
        Self::at(&AttitudeTerms::of_state(x), x, f_b, w_b, g)
    }

    /// [`Linearisation::new`] with the attitude terms of `x` already evaluated.
    pub fn at(
        at: &AttitudeTerms,
        x: &StateVec,
        f_b: &Vector3<f64>,
        w_b: &Vector3<f64>,
        g: f64,
    ) -> Self {
        let AttitudeTerms { tr, c, e } = *at;
        let v = vel(x);
        let w = w_b - bias(x);
        let skew_v = skew(&v);
        let xdot = rates(at, &v, &w, f_b, g);

        // Block columns of `a`: velocity 0–2, attitude 3–5, bias 6–8 (state index − 3).
        const V: usize = I_VEL - A_COL0;
        const T: usize = I_ATT - A_COL0;
        const B: usize = I_BIAS - A_COL0;
        let [c_phi, c_theta, c_psi] = tr.dcm_bn_partials();
        let mut a = SMatrix::<f64, NA, NA>::zeros();

        // ṗ = C v: ∂/∂v = C; ∂/∂(φ, θ, ψ) = (∂C/∂·) v.
        a.fixed_view_mut::<3, 3>(I_POS, V).copy_from(&c);
        a.fixed_view_mut::<3, 1>(I_POS, T).copy_from(&(c_phi * v));
        a.fixed_view_mut::<3, 1>(I_POS, T + 1)
            .copy_from(&(c_theta * v));
        a.fixed_view_mut::<3, 1>(I_POS, T + 2)
            .copy_from(&(c_psi * v));

        // v̇ = f + v × (ω − b) + C_nᵇ g:
        // ∂(v × w)/∂v = −[w]×, ∂(v × w)/∂b = −[v]×.
        a.fixed_view_mut::<3, 3>(I_VEL, V).copy_from(&(-skew(&w)));
        a.fixed_view_mut::<3, 3>(I_VEL, B).copy_from(&(-skew_v));
        let EulerTrig { sf, cf, st, ct, .. } = tr;
        a.fixed_view_mut::<3, 1>(I_VEL, T)
            .copy_from(&Vector3::new(0.0, cf * ct * g, -sf * ct * g));
        a.fixed_view_mut::<3, 1>(I_VEL, T + 1)
            .copy_from(&Vector3::new(-ct * g, -sf * st * g, -cf * st * g));

        // Euler kinematics: ∂(E w)/∂(φ, θ), ∂(E w)/∂b = −E.
        let tt = st / ct;
        let sec = 1.0 / ct;
        let a1 = cf * w.y - sf * w.z; // ∂(sφ w_y + cφ w_z)/∂φ
        let a2 = sf * w.y + cf * w.z;
        a[(I_ATT, T)] = a1 * tt;
        a[(I_ATT, T + 1)] = a2 * sec * sec;
        a[(I_ATT + 1, T)] = -a2;
        a[(I_ATT + 2, T)] = a1 * sec;
        a[(I_ATT + 2, T + 1)] = a2 * st * sec * sec;
        a.fixed_view_mut::<3, 3>(I_ATT, B).copy_from(&(-e));
        Self { xdot, a, skew_v, e }
    }

    /// `G Q Gᵀ` for the diagonal `Q = diag(q_a I₃, q_ω I₃, q_b I₃, q_p0)` (ch. 5.1, I-4),
    /// from the blocks of `G`: `[q_a I + q_ω [v]×[v]×ᵀ, q_ω [v]× Eᵀ; q_ω E [v]×ᵀ,
    /// q_ω E Eᵀ]` on the velocity/attitude rows, `q_b I` on the bias rows, `q_p0` on `p₀`
    /// (rows and columns 0–2, position, are zero).
    pub fn gqgt(&self, q_a: f64, q_w: f64, q_b: f64, q_p0: f64) -> NoiseCov {
        // [v]× = [0 −v_z v_y; v_z 0 −v_x; −v_y v_x 0] and the zeros of E = [1 sφtθ cφtθ;
        // 0 cφ −sφ; 0 sφ/cθ cφ/cθ] leave few terms in the products; the symmetric blocks
        // are formed once per pair of entries.
        let sv = &self.skew_v;
        let (vx, vy, vz) = (sv[(2, 1)], sv[(0, 2)], sv[(1, 0)]);
        let e = &self.e;
        let (e01, e02, e11, e12, e21, e22) = (
            e[(0, 1)],
            e[(0, 2)],
            e[(1, 1)],
            e[(1, 2)],
            e[(2, 1)],
            e[(2, 2)],
        );
        // q_a I + q_ω [v]×[v]×ᵀ.
        let (v01, v02, v12) = (-(vx * vy) * q_w, -(vx * vz) * q_w, -(vy * vz) * q_w);
        let vv = Matrix3::new(
            (vz * vz + vy * vy) * q_w + q_a,
            v01,
            v02,
            v01,
            (vz * vz + vx * vx) * q_w + q_a,
            v12,
            v02,
            v12,
            (vy * vy + vx * vx) * q_w + q_a,
        );
        // q_ω [v]× Eᵀ: row r of [v]× against row c of E.
        let va = Matrix3::new(
            (-vz * e01 + vy * e02) * q_w,
            (-vz * e11 + vy * e12) * q_w,
            (-vz * e21 + vy * e22) * q_w,
            (vz - vx * e02) * q_w,
            (-vx * e12) * q_w,
            (-vx * e22) * q_w,
            (-vy + vx * e01) * q_w,
            (vx * e11) * q_w,
            (vx * e21) * q_w,
        );
        // q_ω E Eᵀ.
        let a01 = (e01 * e11 + e02 * e12) * q_w;
        let a02 = (e01 * e21 + e02 * e22) * q_w;
        let a12 = (e11 * e21 + e12 * e22) * q_w;
        let aa = Matrix3::new(
            (1.0 + e01 * e01 + e02 * e02) * q_w,
            a01,
            a02,
            a01,
            (e11 * e11 + e12 * e12) * q_w,
            a12,
            a02,
            a12,
            (e21 * e21 + e22 * e22) * q_w,
        );
        NoiseCov {
            vv,
            va,
            aa,
            q_b,
            q_p0,
        }
    }
}

/// `W = G Q Gᵀ` by its non-zero blocks ([`Linearisation::gqgt`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseCov {
    /// Velocity × velocity block.
    pub vv: Matrix3<f64>,
    /// Velocity × attitude block (the attitude × velocity block is its transpose).
    pub va: Matrix3<f64>,
    /// Attitude × attitude block.
    pub aa: Matrix3<f64>,
    /// Each gyro-bias diagonal element.
    pub q_b: f64,
    /// The `p₀` diagonal element.
    pub q_p0: f64,
}

impl NoiseCov {
    /// The full 13 × 13 matrix.
    pub fn to_matrix(&self) -> StateMat {
        let mut w = StateMat::zeros();
        w.fixed_view_mut::<3, 3>(I_VEL, I_VEL).copy_from(&self.vv);
        w.fixed_view_mut::<3, 3>(I_VEL, I_ATT).copy_from(&self.va);
        w.fixed_view_mut::<3, 3>(I_ATT, I_VEL)
            .copy_from(&self.va.transpose());
        w.fixed_view_mut::<3, 3>(I_ATT, I_ATT).copy_from(&self.aa);
        for i in 0..3 {
            w[(I_BIAS + i, I_BIAS + i)] = self.q_b;
        }
        w[(I_P0, I_P0)] = self.q_p0;
        w
    }
}

/// The system function `f(x, u)` of thesis (25), i.e. the state derivative (see
/// [`Linearisation::new`] for the equations).
pub fn f_cont(x: &StateVec, f_b: &Vector3<f64>, w_b: &Vector3<f64>, g: f64) -> StateVec {
    let mut d = StateVec::zeros();
    d.fixed_rows_mut::<NA>(0)
        .copy_from(&state_rate(x, f_b, w_b, g));
    d
}

/// The continuous Jacobian `A = ∂f/∂x` (so that `F_k = I + A T_s`, thesis (30) applied
/// to (28)), as a full 13 × 13 matrix (the filter uses the non-zero block
/// [`Linearisation::a`]).
pub fn jacobian_a(x: &StateVec, w_b: &Vector3<f64>, g: f64) -> StateMat {
    let l = Linearisation::new(x, &Vector3::zeros(), w_b, g);
    let mut a = StateMat::zeros();
    a.fixed_view_mut::<NA, NA>(0, A_COL0).copy_from(&l.a);
    a
}

/// The noise input matrix: thesis (31) `G_k = ∂(x + f)/∂u` (columns 0–5: `∂v̇/∂f = I`,
/// `∂v̇/∂ω = [v]×`, `∂(φ̇,θ̇,ψ̇)/∂ω = E`) extended with identity columns 6–9 that drive the
/// gyro-bias and `p₀` random walks whose variances the thesis puts in `Q`
/// (interpretation I-4).
pub fn noise_input(x: &StateVec) -> NoiseMat {
    let (phi, theta) = (x[I_ATT], x[I_ATT + 1]);
    let v = vel(x);
    let mut gm = NoiseMat::zeros();
    gm.fixed_view_mut::<3, 3>(I_VEL, 0)
        .copy_from(&Matrix3::identity());
    gm.fixed_view_mut::<3, 3>(I_VEL, 3).copy_from(&skew(&v));
    gm.fixed_view_mut::<3, 3>(I_ATT, 3)
        .copy_from(&euler_rate_matrix(phi, theta));
    for i in 0..3 {
        gm[(I_BIAS + i, 6 + i)] = 1.0;
    }
    gm[(I_P0, 9)] = 1.0;
    gm
}

/// Static pressure predicted by the measurement function of thesis (26):
/// `p_h = p₀ (1 − k₁(−p_D + h₀))^{k₂}`; `h0_m` is the initial (MSL) height.
/// Returns `(p_h, ∂p_h/∂p_D, ∂p_h/∂p₀)`, or `None` if the base of the power is not positive
/// (height above the formula's validity).
pub fn baro_model(p_d: f64, p0: f64, h0_m: f64) -> Option<(f64, f64, f64)> {
    let base = 1.0 - K1 * (-p_d + h0_m);
    if base.is_nan() || base <= 0.0 {
        return None;
    }
    let pw = base.powf(K2);
    let ph = p0 * pw;
    // d base / d p_D = +k₁.
    let d_pd = p0 * K2 * base.powf(K2 - 1.0) * K1;
    Some((ph, d_pd, pw))
}

/// Reference pressure from a static pressure and an MSL height, thesis (35):
/// `p₀ = p_h / (1 − k₁ h_msl)^{k₂}`.
pub fn p0_from(p_h: f64, h_msl_m: f64) -> Option<f64> {
    let base = 1.0 - K1 * h_msl_m;
    if base.is_nan() || base <= 0.0 {
        return None;
    }
    let p0 = common::atmosphere::thesis_p0_from_height(p_h, h_msl_m);
    p0.is_finite().then_some(p0)
}

/// Barometric altitude `h_b = 44330 [1 − (p_h/p₀)^{0.19026}]`, thesis (34).
pub fn baro_altitude(p_h: f64, p0: f64) -> f64 {
    common::atmosphere::thesis_height(p_h, p0)
}

/// `∂(C_bⁿ v_b)/∂x` — the velocity rows of the measurement Jacobian `H_k` of thesis (33)
/// (the "transformation matrix C_bⁿ inserted into H_k" of chapter 5.2.1, plus the
/// attitude dependence).
pub fn h_vel_ned(x: &StateVec) -> SMatrix<f64, 3, NX> {
    let tr = EulerTrig::of_state(x);
    let v = vel(x);
    let [c_phi, c_theta, c_psi] = tr.dcm_bn_partials();
    let mut h = SMatrix::<f64, 3, NX>::zeros();
    h.fixed_view_mut::<3, 3>(0, I_VEL).copy_from(&tr.dcm_bn());
    h.fixed_view_mut::<3, 1>(0, I_ATT).copy_from(&(c_phi * v));
    h.fixed_view_mut::<3, 1>(0, I_ATT + 1)
        .copy_from(&(c_theta * v));
    h.fixed_view_mut::<3, 1>(0, I_ATT + 2)
        .copy_from(&(c_psi * v));
    h
}

/// NED velocity of a state, `C_bⁿ v_b` (thesis (26)).
pub fn vel_ned(x: &StateVec) -> Vector3<f64> {
    EulerTrig::of_state(x).dcm_bn() * vel(x)
}

pub use common::geo::wrap_pi;

/// [`wrap_pi`] that returns an angle already inside (−π, π] as it is: the state step (28)
/// wraps φ and ψ after every sample, and `wrap_pi`'s round trip through `fmod` would cost
/// a software remainder and add a rounding error each time to an angle that needs no
/// wrapping.
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    use core::f64::consts::PI;
    if a > -PI && a <= PI {
        a
    } else {
        wrap_pi(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_state() -> StateVec {
        let mut x = StateVec::zeros();
        x[0] = 10.0;
        x[1] = -4.0;
        x[2] = -100.0;
        x[3] = 40.0;
        x[4] = 1.5;
        x[5] = -0.7;
        x[6] = 0.4;
        x[7] = -0.2;
        x[8] = 2.0;
        x[9] = 0.01;
        x[10] = -0.02;
        x[11] = 0.005;
        x[12] = 101_000.0;
        x
    }

    #[test]
    fn dcm_is_rotation_and_partials_match_finite_differences() {
        let (a, b, c) = (0.3, -0.5, 1.2);
        let m = dcm_bn(a, b, c);
        assert!((m * m.transpose() - Matrix3::identity()).norm() < 1e-12);
        let p = dcm_bn_partials(a, b, c);
        let e = 1e-6;
        let num = [
            (dcm_bn(a + e, b, c) - dcm_bn(a - e, b, c)) / (2.0 * e),
            (dcm_bn(a, b + e, c) - dcm_bn(a, b - e, c)) / (2.0 * e),
            (dcm_bn(a, b, c + e) - dcm_bn(a, b, c - e)) / (2.0 * e),
        ];
        for i in 0..3 {
            assert!((p[i] - num[i]).norm() < 1e-8, "partial {i}");
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let x = sample_state();
        let f = Vector3::new(0.5, 1.0, -9.0);
        let w = Vector3::new(0.1, -0.2, 0.3);
        let g = 9.81;
        let a = jacobian_a(&x, &w, g);
        for j in 0..NX {
            let h = if j == I_P0 { 1.0 } else { 1e-6 };
            let mut xp = x;
            let mut xm = x;
            xp[j] += h;
            xm[j] -= h;
            let col = (f_cont(&xp, &f, &w, g) - f_cont(&xm, &f, &w, g)) / (2.0 * h);
            for i in 0..NX {
                assert!(
                    (a[(i, j)] - col[i]).abs() < 1e-6,
                    "A[{i},{j}] = {} vs {}",
                    a[(i, j)],
                    col[i]
                );
            }
        }
    }

    #[test]
    fn noise_input_matches_finite_differences() {
        let x = sample_state();
        let f = Vector3::new(0.5, 1.0, -9.0);
        let w = Vector3::new(0.1, -0.2, 0.3);
        let gm = noise_input(&x);
        let e = 1e-6;
        for j in 0..6 {
            let (mut fp, mut fm, mut wp, mut wm) = (f, f, w, w);
            if j < 3 {
                fp[j] += e;
                fm[j] -= e;
            } else {
                wp[j - 3] += e;
                wm[j - 3] -= e;
            }
            let col = (f_cont(&x, &fp, &wp, 9.81) - f_cont(&x, &fm, &wm, 9.81)) / (2.0 * e);
            for i in 0..NX {
                assert!((gm[(i, j)] - col[i]).abs() < 1e-6, "G[{i},{j}]");
            }
        }
    }

    #[test]
    fn velocity_measurement_jacobian_matches_finite_differences() {
        let x = sample_state();
        let h = h_vel_ned(&x);
        let e = 1e-6;
        for j in 0..NX {
            let mut xp = x;
            let mut xm = x;
            xp[j] += e;
            xm[j] -= e;
            let col = (vel_ned(&xp) - vel_ned(&xm)) / (2.0 * e);
            for i in 0..3 {
                assert!((h[(i, j)] - col[i]).abs() < 1e-6, "H[{i},{j}]");
            }
        }
    }

    #[test]
    fn linearisation_blocks_match_the_full_matrices() {
        let x = sample_state();
        let f = Vector3::new(0.5, 1.0, -9.0);
        let w = Vector3::new(0.1, -0.2, 0.3);
        let l = Linearisation::new(&x, &f, &w, 9.81);
        let a = jacobian_a(&x, &w, 9.81);
        // A is zero outside rows 0–8 × columns 3–11 and, inside, outside the pattern the
        // filter's sparse products rely on (`A_ROW_COLS`); inside it, at this state, every
        // entry is non-zero (the pattern is not wider than it needs to be).
        for i in 0..NX {
            for j in 0..NX {
                let inside = i < NA
                    && (A_COL0..A_COL0 + NA).contains(&j)
                    && A_ROW_COLS[i].contains(&(j - A_COL0));
                if inside {
                    assert_ne!(a[(i, j)], 0.0, "A[{i},{j}]");
                } else {
                    assert_eq!(a[(i, j)], 0.0, "A[{i},{j}]");
                }
            }
        }
        let gm = noise_input(&x);
        assert_eq!(l.skew_v, gm.fixed_view::<3, 3>(I_VEL, 3).into_owned());
        assert_eq!(l.e, gm.fixed_view::<3, 3>(I_ATT, 3).into_owned());
        let (qa, qw, qb, qp) = (0.09, 4e-6, 4e-10, 1.0);
        let q = SVector::<f64, NW>::from_column_slice(&[qa, qa, qa, qw, qw, qw, qb, qb, qb, qp]);
        let dense = gm * SMatrix::<f64, NW, NW>::from_diagonal(&q) * gm.transpose();
        let w_blk = l.gqgt(qa, qw, qb, qp).to_matrix();
        assert!((dense - w_blk).amax() < 1e-15 * dense.amax(), "G Q Gᵀ");
        assert_eq!(w_blk, w_blk.transpose());
    }

    #[test]
    fn baro_model_inverts_reference_pressure() {
        let p0 = p0_from(95_000.0, 500.0).unwrap();
        let (ph, d_pd, d_p0) = baro_model(-100.0, p0, 400.0).unwrap();
        assert!((ph - 95_000.0).abs() < 1e-6);
        // Climbing (p_D more negative) lowers the pressure: ∂p_h/∂p_D > 0, ≈ 11 Pa/m.
        assert!(d_pd > 10.0 && d_pd < 13.0, "{d_pd}");
        assert!((d_p0 - ph / p0).abs() < 1e-12);
        let (ph2, _, _) = baro_model(-100.0 + 1e-3, p0, 400.0).unwrap();
        assert!(((ph2 - ph) / 1e-3 - d_pd).abs() < 1e-3);
        // (34) and (35) agree to a few decimetres at 500 m.
        assert!((baro_altitude(95_000.0, p0) - 500.0).abs() < 1.0);
        assert!(baro_model(0.0, 1e5, 1e6).is_none());
    }

    #[test]
    fn level_rest_has_zero_velocity_derivative() {
        // A level unit at rest reads f = [0, 0, −g]: v̇ must be zero (interpretation I-1).
        let x = StateVec::zeros();
        let d = f_cont(&x, &Vector3::new(0.0, 0.0, -9.81), &Vector3::zeros(), 9.81);
        assert!(d.norm() < 1e-12);
    }

    #[test]
    fn wrap_angle_keeps_angles_in_range_and_wraps_the_others_as_wrap_pi() {
        use core::f64::consts::PI;
        for a in [0.0, 0.1, -0.1, 3.0, -3.0, PI, -PI + 1e-15, 1e-300] {
            assert_eq!(wrap_angle(a).to_bits(), a.to_bits(), "{a}");
        }
        for a in [
            -PI,
            PI + 1e-12,
            7.0,
            -7.0,
            100.0,
            3.0 * PI,
            f64::NAN,
            f64::INFINITY,
        ] {
            let (w, r) = (wrap_angle(a), wrap_pi(a));
            assert!(w.to_bits() == r.to_bits(), "{a}: {w} {r}");
        }
    }

    #[test]
    fn wrap() {
        assert!((wrap_pi(3.0 * core::f64::consts::PI) - core::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-15);
        assert!((wrap_pi(7.0) - (7.0 - core::f64::consts::TAU)).abs() < 1e-12);
    }
}
