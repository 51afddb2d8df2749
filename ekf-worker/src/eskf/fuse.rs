//! Error-state indices and the scalar Kalman update shared by every aiding source.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Dimension of the error state.
pub(crate) const N: usize = 31;
/// δθ: attitude error, rad, resolved in NED (global error, Solà 2017 §7).
pub(crate) const TH: usize = 0;
/// δv: NED velocity error, m/s.
pub(crate) const VEL: usize = 3;
/// δp: local NED position error, m.
pub(crate) const POS: usize = 6;
/// δb_g: gyro bias error, body FRD, rad/s.
pub(crate) const BG: usize = 9;
/// δb_a: accelerometer bias error, body FRD, m/s².
pub(crate) const BA: usize = 12;
/// δb_h: barometer offset error, m.
pub(crate) const BH: usize = 15;
/// δm_n: Earth magnetic field error, NED, µT.
pub(crate) const MN: usize = 16;
/// δb_m: magnetometer bias error, body FRD, µT.
pub(crate) const BM: usize = 19;
/// δe_g: correlated GNSS position error (first-order Gauss–Markov), NED, m.
pub(crate) const GP: usize = 22;
/// δw: wind, north and east, m/s (estimated only when `EskfParams::wind` is set).
pub(crate) const WD: usize = 25;
/// δL: GNSS latency beyond the one the fusion horizon uses (`Eskf::gnss_delay`), s
/// (a constant; zero variance when the latency is the user's, `gnss_delay_auto` off).
pub(crate) const LT: usize = 27;
/// δε: the magnetometer's misalignment about the body x, y and z axes (its rotation
/// relative to the IMU; soft iron's direction error at the current attitude), rad. The
/// field's attitude information is relative to it (EQUATIONS.md §5).
pub(crate) const MA: usize = 28;

/// Error-state covariance.
pub(crate) type Cov = SMatrix<f64, N, N>;
/// Error-state vector (also used for a measurement row `H`).
pub(crate) type ErrVec = SVector<f64, N>;

/// A measurement row `H` with at most [`HRow::CAP`] non-zero entries (every aiding source
/// of the filter observes ≤ 10 error states), so that `P Hᵀ` costs `nnz · N` instead of
/// `N²` multiply-adds.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HRow {
    n: usize,
    idx: [usize; HRow::CAP],
    val: [f64; HRow::CAP],
}

impl HRow {
    /// Capacity (non-zero entries).
    pub(crate) const CAP: usize = 10;

    /// Empty row.
    pub(crate) fn new() -> Self {
        Self {
            n: 0,
            idx: [0; Self::CAP],
            val: [0.0; Self::CAP],
        }
    }

    /// Row with the single entry `H[i] = v`.
    pub(crate) fn unit(i: usize, v: f64) -> Self {
        let mut h = Self::new();
        h.push(i, v);
        h
    }

    /// Add the entry `H[i] = v` (indices must be distinct; extra entries beyond the
    /// capacity are a programming error and are ignored in release builds).
    pub(crate) fn push(&mut self, i: usize, v: f64) -> &mut Self {
        debug_assert!(self.n < Self::CAP && i < N);
        debug_assert!(!self.idx[..self.n].contains(&i));
        if self.n < Self::CAP && i < N {
            self.idx[self.n] = i;
            self.val[self.n] = v;
            self.n += 1;
        }
        self
    }

    /// `H x`.
    pub(crate) fn dot(&self, x: &ErrVec) -> f64 {
        (0..self.n).map(|k| self.val[k] * x[self.idx[k]]).sum()
    }

    /// `P Hᵀ` from the columns of `P` that `H` touches (columns are contiguous).
    pub(crate) fn p_ht(&self, p: &Cov) -> ErrVec {
        let mut ph = ErrVec::zeros();
        for k in 0..self.n {
            ph.axpy(self.val[k], &p.column(self.idx[k]), 1.0);
        }
        ph
    }

    /// `H P Hᵀ` (`nnz²` multiply-adds).
    pub(crate) fn quad(&self, p: &Cov) -> f64 {
        let mut s = 0.0;
        for a in 0..self.n {
            let col = p.column(self.idx[a]);
            let mut t = 0.0;
            for b in 0..self.n {
                t += self.val[b] * col[self.idx[b]];
            }
            s += self.val[a] * t;
        }
        s
    }
}

/// Innovation variance `S = H P Hᵀ + R` of a scalar measurement (Solà 2017 §6.1).
pub(crate) fn innovation_variance(p: &Cov, h: &HRow, r: f64) -> f64 {
    h.quad(p) + r
}

/// Normalised innovation test ratio `ν² / (γ² S)` (PX4 EKF2 convention): < 1 passes a
/// `γ`-sigma gate.
pub(crate) fn test_ratio(innov: f64, s: f64, gate: f64) -> f64 {
    innov * innov / (gate * gate * s)
}

/// One scalar Kalman update of the error state `dx` and covariance `p`
/// (Solà 2017 §6.1: `K = P Hᵀ (H P Hᵀ + V)⁻¹`, `δx̂ ← δx̂ + K (y − h(x̂) − H δx̂)` for
/// sequential processing), with the covariance in **Joseph form**
/// `P ← (I − K H) P (I − K H)ᵀ + K V Kᵀ` (Bucy & Joseph 1968; Solà 2017 §6.1),
/// expanded for a scalar measurement to `P − K (PH)ᵀ − (PH) Kᵀ + K Kᵀ (HPHᵀ + V)`
/// (O(n²), no matrix product). Only the upper triangle is computed and mirrored, so the
/// result is exactly symmetric.
///
/// `innov` is `y − h(x̂)` evaluated at the nominal state (before `dx`). Returns `false`
/// and leaves everything unchanged if the innovation variance is not positive.
pub(crate) fn fuse_scalar(p: &mut Cov, dx: &mut ErrVec, h: &HRow, innov: f64, r: f64) -> bool {
    let ph: ErrVec = h.p_ht(p);
    let s = h.dot(&ph) + r;
    if !(s.is_finite() && s > 0.0) {
        return false;
    }
    let k: ErrVec = ph / s;
    let resid = innov - h.dot(dx);
    *dx += k * resid;
    // Column by column (contiguous, vectorised). The increment is written as
    // `s (k_i k_j) − (k_i ph_j + ph_i k_j)`, which IEEE arithmetic evaluates to the same
    // value for (i, j) and (j, i) (products and sums commute exactly): a symmetric P stays
    // exactly symmetric.
    let (ks, phs) = (k.as_slice(), ph.as_slice());
    for (j, col) in p.as_mut_slice().chunks_exact_mut(N).enumerate() {
        let (kj, phj) = (ks[j], phs[j]);
        for ((c, &ki), &phi) in col.iter_mut().zip(ks).zip(phs) {
            *c += s * (ki * kj) - (ki * phj + phi * kj);
        }
    }
    true
}

/// Covariance prediction `P ← F P Fᵀ` for the error-state transition `F = I + A` of the
/// filter (`EQUATIONS.md` §3), whose only non-zero blocks are `A_θ,bg = A_v,ba = m`
/// (`−R Δt`), `A_v,θ = a_vth` (`−[Δv_n]×`) and `A_p,v = Δt I`. Only the θ, v, p rows and
/// columns change: the row step `B = F P` is formed column by column (contiguous), the
/// column step `B Fᵀ` only for the 9×9 θ/v/p block, and the rest of the θ/v/p columns is
/// the mirror of the rows (P is symmetric), so the result is exactly symmetric.
/// ≈ 1.4 k multiply-adds instead of 2·25³.
pub(crate) fn predict_covariance(p: &mut Cov, m: &Matrix3<f64>, a_vth: &Matrix3<f64>, dt: f64) {
    let ps = p.as_mut_slice();
    // Row step on every column j: rows θ, v, p from the old values of that column.
    for col in ps.chunks_exact_mut(N) {
        let th = Vector3::new(col[TH], col[TH + 1], col[TH + 2]);
        let v = Vector3::new(col[VEL], col[VEL + 1], col[VEL + 2]);
        let bg = Vector3::new(col[BG], col[BG + 1], col[BG + 2]);
        let ba = Vector3::new(col[BA], col[BA + 1], col[BA + 2]);
        let d_th = m * bg;
        let d_v = a_vth * th + m * ba;
        for r in 0..3 {
            col[TH + r] += d_th[r];
            col[VEL + r] += d_v[r];
            col[POS + r] += v[r] * dt;
        }
    }
    // Column step on the 9×9 block: T[i][c] = B[i][c] + Σ_k B[i][k] A[c][k], i, c < 9.
    let b = |i: usize, j: usize| ps[j * N + i];
    let mut t = [[0.0f64; 9]; 9];
    for (i, ti) in t.iter_mut().enumerate() {
        let bbg = Vector3::new(b(i, BG), b(i, BG + 1), b(i, BG + 2));
        let bth = Vector3::new(b(i, TH), b(i, TH + 1), b(i, TH + 2));
        let bba = Vector3::new(b(i, BA), b(i, BA + 1), b(i, BA + 2));
        let d_th = m * bbg;
        let d_v = a_vth * bth + m * bba;
        for r in 0..3 {
            ti[TH + r] = b(i, TH + r) + d_th[r];
            ti[VEL + r] = b(i, VEL + r) + d_v[r];
            ti[POS + r] = b(i, POS + r) + b(i, VEL + r) * dt;
        }
    }
    for i in 0..9 {
        for c in 0..9 {
            ps[c * N + i] = 0.5 * (t[i][c] + t[c][i]);
        }
    }
    // Rows ≥ 9 of the θ/v/p columns: the mirror of the row step.
    for j in 9..N {
        for i in 0..9 {
            ps[i * N + j] = ps[j * N + i];
        }
    }
}

/// `P ← G P Gᵀ` for a 3×3 `G` acting on the states `s..s + 3` only (the attitude reset
/// Jacobian of the injection): rows by columns, the 3×3 block by both, the other columns of
/// the block mirrored — exactly symmetric.
pub(crate) fn transform_block3(p: &mut Cov, s: usize, g: &Matrix3<f64>) {
    let ps = p.as_mut_slice();
    for col in ps.chunks_exact_mut(N) {
        let x = g * Vector3::new(col[s], col[s + 1], col[s + 2]);
        col[s..s + 3].copy_from_slice(x.as_slice());
    }
    let blk = Matrix3::from_fn(|i, j| ps[(s + j) * N + s + i]) * g.transpose();
    for i in 0..3 {
        for j in 0..3 {
            ps[(s + j) * N + s + i] = 0.5 * (blk[(i, j)] + blk[(j, i)]);
        }
    }
    for j in (0..N).filter(|j| !(s..s + 3).contains(j)) {
        for i in s..s + 3 {
            ps[i * N + j] = ps[j * N + i];
        }
    }
}

/// Keep every variance inside `[min, max]` of its state group (`bounds[i] = (min, max)`);
/// a variance that fell below zero has its row and column cleared (PX4 EKF2
/// `fixCovarianceErrors`).
pub(crate) fn condition(p: &mut Cov, bounds: &[(f64, f64); N]) {
    for (i, &(lo, hi)) in bounds.iter().enumerate() {
        let v = p[(i, i)];
        if v >= lo && v <= hi {
            continue;
        }
        let (min_var, max_var) = (lo, hi);
        if v.is_nan() || v < 0.0 {
            for j in 0..N {
                p[(i, j)] = 0.0;
                p[(j, i)] = 0.0;
            }
            p[(i, i)] = min_var;
        } else if v < min_var {
            p[(i, i)] = min_var;
        } else if v > max_var {
            let k = (max_var / v).sqrt();
            for j in 0..N {
                p[(i, j)] *= k;
                p[(j, i)] *= k;
            }
            p[(i, i)] = max_var;
        }
    }
}

/// Clear the rows and columns of states `start..start + len` and set their variances.
pub(crate) fn reset_block(p: &mut Cov, start: usize, len: usize, var: f64) {
    for i in start..start + len {
        for j in 0..N {
            p[(i, j)] = 0.0;
            p[(j, i)] = 0.0;
        }
        p[(i, i)] = var;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_update_matches_textbook_and_stays_symmetric() {
        let mut p = Cov::identity() * 4.0;
        p[(0, 1)] = 1.0;
        p[(1, 0)] = 1.0;
        let mut dx = ErrVec::zeros();
        let h = HRow::unit(0, 1.0);
        assert!(fuse_scalar(&mut p, &mut dx, &h, 2.0, 1.0));
        // K = [4, 1]/5; δx = K·2; P00 = 4 − 16/5.
        assert!((dx[0] - 1.6).abs() < 1e-12 && (dx[1] - 0.4).abs() < 1e-12);
        assert!((p[(0, 0)] - 0.8).abs() < 1e-12);
        assert!((p[(1, 1)] - (4.0 - 1.0 / 5.0)).abs() < 1e-12);
        assert!((p[(0, 1)] - p[(1, 0)]).abs() < 1e-15);
        assert!((p[(0, 1)] - 0.2).abs() < 1e-12);
        // Non-positive innovation variance is refused.
        let mut z = Cov::zeros();
        assert!(!fuse_scalar(&mut z, &mut dx, &h, 1.0, 0.0));
    }

    #[test]
    fn sparse_row_matches_dense_products() {
        let mut p = Cov::zeros();
        for i in 0..N {
            for j in 0..N {
                p[(i, j)] =
                    1.0 / (1.0 + (i as f64 - j as f64).abs()) + if i == j { 2.0 } else { 0.0 };
            }
        }
        let mut h = HRow::new();
        h.push(2, 0.5).push(7, -1.5).push(19, 2.0);
        let mut hd = ErrVec::zeros();
        hd[2] = 0.5;
        hd[7] = -1.5;
        hd[19] = 2.0;
        assert!((h.p_ht(&p) - p * hd).norm() < 1e-12);
        assert!((h.quad(&p) - (p * hd).dot(&hd)).abs() < 1e-12);
        // The update equals the dense Joseph form and is exactly symmetric.
        let mut p1 = p;
        let mut dx = ErrVec::zeros();
        assert!(fuse_scalar(&mut p1, &mut dx, &h, 0.3, 0.7));
        let s = (p * hd).dot(&hd) + 0.7;
        let k = p * hd / s;
        let ikh = Cov::identity() - k * hd.transpose();
        let joseph = ikh * p * ikh.transpose() + k * k.transpose() * 0.7;
        assert!((p1 - joseph).norm() < 1e-12);
        assert_eq!(p1, p1.transpose());
        assert!((dx - k * 0.3).norm() < 1e-15);
    }

    #[test]
    fn block_prediction_and_transform_match_dense_products() {
        let mut p = Cov::zeros();
        for i in 0..N {
            for j in 0..N {
                p[(i, j)] =
                    0.3 / (1.0 + (i as f64 - j as f64).abs()) + if i == j { 1.0 } else { 0.0 };
            }
        }
        let m = Matrix3::new(0.9, -0.1, 0.2, 0.1, 0.95, -0.3, -0.2, 0.3, 0.9) * -0.01;
        let a_vth = Matrix3::new(0.0, -0.3, 0.1, 0.3, 0.0, -0.05, -0.1, 0.05, 0.0);
        let dt = 0.01;
        let mut f = Cov::identity();
        f.fixed_view_mut::<3, 3>(TH, BG).copy_from(&m);
        f.fixed_view_mut::<3, 3>(VEL, TH).copy_from(&a_vth);
        f.fixed_view_mut::<3, 3>(VEL, BA).copy_from(&m);
        f.fixed_view_mut::<3, 3>(POS, VEL)
            .copy_from(&(Matrix3::identity() * dt));
        let dense = f * p * f.transpose();
        let mut q = p;
        predict_covariance(&mut q, &m, &a_vth, dt);
        assert!(
            (q - dense).abs().max() < 1e-14,
            "{}",
            (q - dense).abs().max()
        );
        assert_eq!(q, q.transpose());
        let g = Matrix3::identity()
            + Matrix3::new(0.0, -0.02, 0.01, 0.02, 0.0, -0.03, -0.01, 0.03, 0.0);
        let mut gf = Cov::identity();
        gf.fixed_view_mut::<3, 3>(TH, TH).copy_from(&g);
        let dense = gf * p * gf.transpose();
        let mut q = p;
        transform_block3(&mut q, TH, &g);
        assert!((q - dense).abs().max() < 1e-14);
        assert_eq!(q, q.transpose());
    }

    #[test]
    fn condition_clears_negative_variance() {
        let mut p = Cov::identity();
        p[(3, 3)] = -1.0;
        p[(3, 4)] = 0.5;
        p[(4, 3)] = 0.5;
        condition(&mut p, &[(1e-9, 10.0); N]);
        assert_eq!(p[(3, 3)], 1e-9);
        assert_eq!(p[(3, 4)], 0.0);
        assert_eq!(p[(4, 4)], 1.0);
    }
}
