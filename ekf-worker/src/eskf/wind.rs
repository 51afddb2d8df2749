//! Wind estimation for fixed-wing aircraft (optional, `EskfParams::wind`): the horizontal
//! wind is a random-walk state observed through the zero-sideslip assumption of
//! coordinated flight (PX4 EKF2 `fuseSideslip`, `EKF2_FUSE_BETA`): the air-relative
//! velocity `v_r = Rᵀ (v − w)` (body FRD, `w = [w_N, w_E, 0]`) has no lateral
//! component, `β = v_r,y / v_r,x = 0`.

use nalgebra::{Matrix3, Vector3};

use super::fuse::{self, ErrVec, HRow, TH, VEL, WD};
use super::{skew, Eskf};

/// Interval between two sideslip fusions, µs (10 Hz).
const SIDESLIP_US: u64 = 100_000;

/// `β = v_r,y / v_r,x` of the body-frame air-relative velocity and its Jacobian rows
/// `∂β/∂δθ`, `∂β/∂δv`, `∂β/∂δw` for the global attitude error: with
/// `R_t = (I + [δθ]×) R`, `v_r,t = Rᵀ v_rel + Rᵀ [v_rel]× δθ`, `∂v_r/∂δv = Rᵀ`,
/// `∂v_r/∂δw_NE = −Rᵀ[:, N..E]`; `∂β = (∂v_r,y − β ∂v_r,x) / v_r,x`.
pub(crate) fn sideslip(
    r: &Matrix3<f64>,
    v_ned: &Vector3<f64>,
    wind_ne: [f64; 2],
) -> (f64, Vector3<f64>, Vector3<f64>, [f64; 2], f64) {
    let v_rel = v_ned - Vector3::new(wind_ne[0], wind_ne[1], 0.0);
    let rt = r.transpose();
    let vb = rt * v_rel;
    let beta = vb.y / vb.x;
    let d_th = rt * skew(&v_rel);
    let row = |m: &Matrix3<f64>| -> Vector3<f64> {
        Vector3::new(
            (m[(1, 0)] - beta * m[(0, 0)]) / vb.x,
            (m[(1, 1)] - beta * m[(0, 1)]) / vb.x,
            (m[(1, 2)] - beta * m[(0, 2)]) / vb.x,
        )
    };
    let h_th = row(&d_th);
    let h_v = row(&rt);
    let h_w = [-h_v.x, -h_v.y];
    (beta, h_th, h_v, h_w, vb.x)
}

impl Eskf {
    /// Zero-sideslip pseudo-measurement at 10 Hz in flight (GNSS-aided, forward
    /// air-relative speed ≥ `wind_min_speed`, heading known), gated at `sideslip_gate` σ.
    /// While the heading is unknown the velocity is only held at the fixes, and the
    /// body-frame velocity of a yaw tens of degrees wrong is no sideslip: fusing it would
    /// tear the tilt (in-flight start without a magnetometer).
    pub(super) fn fuse_sideslip(&mut self) {
        let pr = self.params;
        if !pr.wind || !self.ever_gnss_aided || self.yaw_source == super::YawSource::None {
            return;
        }
        if self.t_filter_us.saturating_sub(self.last_sideslip_us) < SIDESLIP_US {
            return;
        }
        self.last_sideslip_us = self.t_filter_us;
        let r = self.x.q.to_rotation_matrix().into_inner();
        let (beta, h_th, h_v, h_w, vx) = sideslip(&r, &self.x.v, [self.x.wind.x, self.x.wind.y]);
        if vx.is_nan() || vx < pr.wind_min_speed || !beta.is_finite() {
            return;
        }
        let mut h = HRow::new();
        for j in 0..3 {
            h.push(TH + j, h_th[j]);
            h.push(VEL + j, h_v[j]);
        }
        h.push(WD, h_w[0]).push(WD + 1, h_w[1]);
        let rv = pr.sideslip_noise.powi(2);
        let nu = -beta;
        let s = fuse::innovation_variance(&self.p, &h, rv);
        if fuse::test_ratio(nu, s, pr.sideslip_gate) >= 1.0 {
            self.counters.sideslip_rejected += 1;
            return;
        }
        let mut dx = ErrVec::zeros();
        if fuse::fuse_scalar(&mut self.p, &mut dx, &h, nu, rv) {
            self.inject(&dx);
            self.counters.sideslip_fused += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn sideslip_jacobian_matches_finite_differences() {
        let q = UnitQuaternion::from_euler_angles(0.2, 0.05, 1.1);
        let r = q.to_rotation_matrix().into_inner();
        let v = Vector3::new(20.0, 35.0, -1.0);
        let w = [4.0, -3.0];
        let (b0, h_th, h_v, h_w, vx) = sideslip(&r, &v, w);
        assert!(vx > 30.0);
        let e = 1e-6;
        for j in 0..3 {
            let mut d = Vector3::zeros();
            d[j] = e;
            let r2 = (UnitQuaternion::from_scaled_axis(d) * q)
                .to_rotation_matrix()
                .into_inner();
            let fd = (sideslip(&r2, &v, w).0 - b0) / e;
            assert!((fd - h_th[j]).abs() < 1e-6, "θ{j}: {fd} {}", h_th[j]);
            let fd = (sideslip(&r, &(v + d), w).0 - b0) / e;
            assert!((fd - h_v[j]).abs() < 1e-6, "v{j}: {fd} {}", h_v[j]);
        }
        for j in 0..2 {
            let mut w2 = w;
            w2[j] += e;
            let fd = (sideslip(&r, &v, w2).0 - b0) / e;
            assert!((fd - h_w[j]).abs() < 1e-6, "w{j}: {fd} {}", h_w[j]);
        }
        // Nose along the air-relative velocity: no sideslip.
        let v_air = q * Vector3::new(50.0, 0.0, 0.0);
        let (b, ..) = sideslip(&r, &(v_air + Vector3::new(w[0], w[1], 0.0)), w);
        assert!(b.abs() < 1e-12);
    }
}
