//! Barometer aiding: ISA pressure altitude against ellipsoidal height plus an estimated
//! offset (PX4 EKF2 `baro_height_control.cpp`, with the offset as a filter state).

use common::msg::BaroSample;

use super::fuse::{self, ErrVec, HRow, BH, POS};
use super::{BaroMeas, Eskf, Ratio};
use crate::estimator::InputError;

impl Eskf {
    pub(super) fn accept_baro(&mut self, b: &BaroSample) -> Result<(), InputError> {
        let h = common::atmosphere::isa_altitude(b.pressure_pa);
        self.last_baro_h = Some(h);
        if !self.params.use_baro || !self.aligned {
            return Ok(());
        }
        if self.baro_buf.push(BaroMeas {
            t_us: b.t_us,
            h_m: h,
        }) {
            self.counters.buffer_overflow += 1;
        }
        Ok(())
    }

    /// `h_baro = h₀ − p_D + b_h`; `H = [∂/∂p_D = −1, ∂/∂b_h = 1]`.
    pub(super) fn fuse_baro(&mut self, m: &BaroMeas) {
        let pred = self.origin.h0_m() - self.x.p.z + self.x.bh;
        let nu = m.h_m - pred;
        let mut h = HRow::new();
        h.push(POS + 2, -1.0).push(BH, 1.0);
        let r = self.params.baro_noise.powi(2);
        let s = fuse::innovation_variance(&self.p, &h, r);
        let ratio = fuse::test_ratio(nu, s, self.params.baro_gate);
        self.set_ratio(Ratio::Height, ratio, m.t_us);
        if ratio < 1.0 {
            let mut dx = ErrVec::zeros();
            if fuse::fuse_scalar(&mut self.p, &mut dx, &h, nu, r) {
                self.inject(&dx);
                self.t_baro_fused = Some(m.t_us);
            }
            self.baro_reject_since = None;
        } else {
            self.counters.baro_rejected += 1;
            let since = *self.baro_reject_since.get_or_insert(m.t_us);
            if (m.t_us - since) as f64 * 1e-6 > self.params.gnss_reset_timeout_s {
                // The barometer disagrees persistently: re-reference it.
                self.x.bh += nu;
                let v = r + self.p[(POS + 2, POS + 2)];
                fuse::reset_block(&mut self.p, BH, 1, v);
                self.baro_reject_since = None;
                self.dirty = true;
            }
        }
    }
}
