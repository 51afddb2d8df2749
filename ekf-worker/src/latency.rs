//! The GNSS latency that fits the inertial data best, estimated on line.
//!
//! A receiver (or the logger behind it) often stamps a fix when it *arrives*, some
//! 0.05–0.3 s after its time of validity. Fusing such a fix at its stamp puts every
//! position `v·L` behind the vehicle — 6 m at 30 m/s and 0.2 s — and no gate or
//! accuracy refinement can tell. The latency is observable from the data alone: the
//! receiver's velocities `v_k` must follow the horizontal NED velocity of the strapdown
//! specific force, `c(t) = ∫ (R f̂)_{NE} dt`, shifted by the right `L`:
//! `v_k = v₀ + c(T_k − L)` over a window of fixes (the fit does not depend on how the
//! filter fused the fixes; a tilt error δθ of the attitude used puts `g·δθ` of gravity
//! into the horizontal — 0.17 m/s² per degree — which the windows of two seconds and the
//! significance test below keep from passing for latency: on the simulated circuit a
//! test at 9 instead of 25 residual variances took such errors for 50–80 ms). [`LatencyFit`] keeps `c` for the last seconds and, for every
//! window of fixes (up to [`WINDOW_S`] long), the squared misfit of
//! `v_k − c(T_k − L)` about its window mean on a grid of `L`: a wrong `L` leaves
//! `(L − L₀)(a(T_k) − ā)`, so any change of the horizontal acceleration within a window
//! (a turn, braking) makes it observable — much more than the change between two
//! consecutive fixes would. The best `L` is reported once every latency a tenth of a
//! second or more away fits worse by 25 residual variances (a significance test: with
//! constant acceleration every `L` fits alike, and a second minimum means too little
//! motion to tell) and it is not at an end of the grid;
//! [`LatencyFit::estimate`] also wants the last five windows to agree within 10 ms.
//! An IMU slower than 50 Hz is not fitted. Fixed-size buffers: no allocation per sample.
//!
//! Estimators without a latency state of their own (the `thesis` filter, the `px4`
//! variant) act on [`LatencyFit::estimate_nonzero`] instead: a minimum at 50 ms or more
//! with every latency ≤ 0 rejected by the same test, precise or not (smooth turns tell a
//! latency to about ±40 ms only, but applying nothing keeps all of it).
//!
//! Used on line by the `eskf` (`gnss_delay_auto`), the `thesis` filter and the `px4`
//! variant (on EKF2's attitude), and by
//! `replay` for the whole file's figure (`Summary::gnss_latency_fit_s`).

/// Largest fitted latency an estimator applies on line, s (`gnss_delay_auto`).
pub const MAX_APPLIED_S: f64 = 0.4;

/// Specific-force history entries (at ≥ [`MIN_SPACING_US`] → ≥ 4 s of history).
const HIST: usize = 1024;
/// Minimum spacing of the stored history, µs (finer IMU rates are interpolated).
const MIN_SPACING_US: u64 = 4_000;
/// Largest grid.
const MAX_CANDIDATES: usize = 256;
/// Windows waiting for the IMU history to pass their latest shifted time.
const PENDING: usize = 4;
/// Fixes per window at most.
const WINDOW_FIXES: usize = 32;
/// Longest window, s.
pub const WINDOW_S: f64 = 2.0;
/// A longer interval between fixes closes the window, µs.
const MAX_FIX_GAP_US: u64 = 1_500_000;
/// An IMU gap longer than this restarts the history, µs.
const MAX_IMU_GAP_US: u64 = 500_000;
/// Longest mean IMU interval in the history for a window to be fitted, µs.
const MAX_IMU_PERIOD_US: f64 = 20_000.0;
/// Degrees of freedom (fixes beyond the first of each window) needed before a
/// latency is reported.
const MIN_DOF: u32 = 60;
/// Consecutive windows whose best latency agrees for [`LatencyFit::estimate`].
const STABLE_WINDOWS: u32 = 5;
/// Half-width of the curvature test, s.
const SIDE_S: f64 = 0.1;
/// Largest residual (1σ per component) at the best latency for a fit to count, m/s.
const MAX_RESIDUAL_MPS: f64 = 0.3;
/// Misfit increase, in residual variances, of the significance test.
const SIGNIFICANCE: f64 = 25.0;
/// Smallest latency [`LatencyFit::nonzero`] reports, s.
const MIN_NONZERO_S: f64 = 0.05;

type Fix = (u64, [f64; 2]);

/// A window of consecutive fixes.
#[derive(Debug, Clone, Copy)]
struct Window {
    fixes: [Fix; WINDOW_FIXES],
    len: usize,
}

impl Window {
    const EMPTY: Window = Window {
        fixes: [(0, [0.0; 2]); WINDOW_FIXES],
        len: 0,
    };
    fn first(&self) -> u64 {
        self.fixes[0].0
    }
    fn last(&self) -> u64 {
        self.fixes[self.len.saturating_sub(1)].0
    }
}

/// Online least-squares fit of the GNSS latency (module docs).
#[derive(Debug, Clone)]
pub struct LatencyFit {
    min_s: f64,
    step_s: f64,
    n: usize,
    /// Ring of `(t_us, cumulative NE velocity increment)`, oldest at `head`.
    hist: [(u64, [f64; 2]); HIST],
    head: usize,
    len: usize,
    cum: [f64; 2],
    last_imu_us: Option<u64>,
    open: Window,
    pending: [Window; PENDING],
    pend_head: usize,
    pend_len: usize,
    sse: [f64; MAX_CANDIDATES],
    dof: u32,
    last_best: Option<f64>,
    streak: u32,
    last_nonzero: Option<f64>,
    streak_nonzero: u32,
}

impl LatencyFit {
    /// A fit over the latencies `min_s..=max_s` in steps of `step_s` (at most 256
    /// candidates; the range is cut at the 256th).
    pub fn new(min_s: f64, max_s: f64, step_s: f64) -> Self {
        let step_s = step_s.max(1e-3);
        let n = (((max_s - min_s) / step_s).round().max(0.0) as usize + 1).min(MAX_CANDIDATES);
        Self {
            min_s,
            step_s,
            n,
            hist: [(0, [0.0; 2]); HIST],
            head: 0,
            len: 0,
            cum: [0.0; 2],
            last_imu_us: None,
            open: Window::EMPTY,
            pending: [Window::EMPTY; PENDING],
            pend_head: 0,
            pend_len: 0,
            sse: [0.0; MAX_CANDIDATES],
            dof: 0,
            last_best: None,
            streak: 0,
            last_nonzero: None,
            streak_nonzero: 0,
        }
    }

    /// The on-line grid of the estimators: −0.1…0.5 s in 5 ms steps (slightly negative
    /// latencies keep the significance test two-sided around 0).
    pub fn online() -> Self {
        Self::new(-0.1, 0.5, 0.005)
    }

    /// The latency on grid point `k`, s.
    fn latency(&self, k: usize) -> f64 {
        self.min_s + k as f64 * self.step_s
    }

    /// Forget the history (IMU gap, reset); the accumulated misfits are kept.
    pub fn restart(&mut self) {
        self.len = 0;
        self.head = 0;
        self.pend_len = 0;
        self.open.len = 0;
        self.last_imu_us = None;
    }

    /// One IMU interval ending at `t_us`: the horizontal NED velocity increment of the
    /// specific force over it, `(R f̂ Δt)_{N,E}`, m/s.
    pub fn imu(&mut self, t_us: u64, dv_ne: [f64; 2]) {
        if !(dv_ne[0].is_finite() && dv_ne[1].is_finite()) {
            self.restart();
            return;
        }
        match self.last_imu_us {
            Some(t0) if t_us <= t0 => return,
            Some(t0) if t_us - t0 > MAX_IMU_GAP_US => {
                self.restart();
            }
            Some(_) => {
                self.cum[0] += dv_ne[0];
                self.cum[1] += dv_ne[1];
            }
            None => {}
        }
        self.last_imu_us = Some(t_us);
        let newest = self.newest_t();
        if newest.is_none_or(|t| t_us - t >= MIN_SPACING_US) {
            let i = (self.head + self.len) % HIST;
            self.hist[i] = (t_us, self.cum);
            if self.len == HIST {
                self.head = (self.head + 1) % HIST;
            } else {
                self.len += 1;
            }
        }
        self.evaluate_pending();
    }

    /// One fix: its time stamp (as received) and horizontal NED velocity, m/s.
    pub fn gnss(&mut self, t_us: u64, vel_ne: [f64; 2]) {
        if !(vel_ne[0].is_finite() && vel_ne[1].is_finite()) {
            return;
        }
        let w = &self.open;
        let close = w.len > 0
            && (t_us <= w.last()
                || t_us - w.last() > MAX_FIX_GAP_US
                || (t_us - w.first()) as f64 * 1e-6 > WINDOW_S
                || w.len == WINDOW_FIXES);
        if close {
            self.close_window();
        }
        let w = &mut self.open;
        w.fixes[w.len] = (t_us, vel_ne);
        w.len += 1;
        self.evaluate_pending();
    }

    /// Queue the open window for evaluation (if it has two fixes or more).
    fn close_window(&mut self) {
        if self.open.len >= 2 {
            if self.pend_len == PENDING {
                self.pend_head = (self.pend_head + 1) % PENDING;
                self.pend_len -= 1;
            }
            let i = (self.pend_head + self.pend_len) % PENDING;
            self.pending[i] = self.open;
            self.pend_len += 1;
        }
        self.open.len = 0;
    }

    fn newest_t(&self) -> Option<u64> {
        (self.len > 0).then(|| self.hist[(self.head + self.len - 1) % HIST].0)
    }

    fn entry(&self, i: usize) -> (u64, [f64; 2]) {
        self.hist[(self.head + i) % HIST]
    }

    /// Cumulative increment at `t_us`, interpolated; `None` outside the history.
    fn at(&self, t_us: f64) -> Option<[f64; 2]> {
        if self.len < 2 {
            return None;
        }
        let (mut lo, mut hi) = (0, self.len);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if (self.entry(mid).0 as f64) < t_us {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        if lo == 0 {
            return (self.entry(0).0 as f64 == t_us).then(|| self.entry(0).1);
        }
        if lo >= self.len {
            return None;
        }
        let (ta, va) = self.entry(lo - 1);
        let (tb, vb) = self.entry(lo);
        let k = (t_us - ta as f64) / ((tb - ta) as f64).max(1.0);
        Some([va[0] + (vb[0] - va[0]) * k, va[1] + (vb[1] - va[1]) * k])
    }

    fn evaluate_pending(&mut self) {
        let max_s = self.latency(self.n - 1);
        while self.pend_len > 0 {
            let w = self.pending[self.pend_head];
            let (Some(newest), true) = (self.newest_t(), self.len >= 2) else {
                return;
            };
            // Not before the history has passed the latest shifted time.
            if (w.last() as f64 - self.min_s * 1e6) > newest as f64 {
                return;
            }
            self.pend_head = (self.pend_head + 1) % PENDING;
            self.pend_len -= 1;
            let oldest = self.entry(0).0 as f64;
            if (w.first() as f64 - max_s * 1e6) < oldest {
                continue;
            }
            // Point samples slower than 50 Hz cannot be integrated to the precision
            // a latency on a 5 ms grid needs: no fit on such data.
            if (newest as f64 - oldest) / (self.len - 1) as f64 > MAX_IMU_PERIOD_US {
                continue;
            }
            let mut ok = true;
            let mut d = [0.0; MAX_CANDIDATES];
            let m = w.len as f64;
            'grid: for (k, dk) in d.iter_mut().enumerate().take(self.n) {
                let sh = self.latency(k) * 1e6;
                let mut r = [[0.0; 2]; WINDOW_FIXES];
                let mut mean = [0.0; 2];
                for (j, (t, v)) in w.fixes[..w.len].iter().enumerate() {
                    let Some(c) = self.at(*t as f64 - sh) else {
                        ok = false;
                        break 'grid;
                    };
                    r[j] = [v[0] - c[0], v[1] - c[1]];
                    mean[0] += r[j][0] / m;
                    mean[1] += r[j][1] / m;
                }
                *dk = r[..w.len]
                    .iter()
                    .map(|e| (e[0] - mean[0]).powi(2) + (e[1] - mean[1]).powi(2))
                    .sum();
            }
            if ok {
                for (s, dk) in self.sse.iter_mut().zip(&d).take(self.n) {
                    *s += dk;
                }
                self.dof = self.dof.saturating_add(w.len as u32 - 1);
                let b = self.best();
                track_agreement(&mut self.streak, &mut self.last_best, b);
                let nz = self.nonzero();
                track_agreement(&mut self.streak_nonzero, &mut self.last_nonzero, nz);
            }
        }
    }

    /// The best-fitting latency once the last five windows (`STABLE_WINDOWS`) agreed on it
    /// within 10 ms — the figure to act on, on line.
    pub fn estimate(&self) -> Option<f64> {
        (self.streak + 1 >= STABLE_WINDOWS).then_some(self.last_best?)
    }

    /// [`LatencyFit::nonzero`] once the last five windows agreed on it within 10 ms — the
    /// figure for a filter with no latency state of its own (the `thesis` and `px4`
    /// variants), which otherwise applies none.
    pub fn estimate_nonzero(&self) -> Option<f64> {
        (self.streak_nonzero + 1 >= STABLE_WINDOWS).then_some(self.last_nonzero?)
    }

    /// Close the open window and evaluate what the history allows (end of a file).
    pub fn finish(&mut self) {
        self.close_window();
        self.evaluate_pending();
    }

    /// The accumulated misfit on the grid, `(latency s, squared misfit m²/s²)` (a
    /// diagnostic: the curve [`LatencyFit::best`] judges).
    pub fn misfit_curve(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        (0..self.n).map(|k| (self.latency(k), self.sse[k]))
    }

    /// Degrees of freedom in the fit (fixes beyond the first of each window).
    pub fn dof(&self) -> u32 {
        self.dof
    }

    /// The best-fitting latency when [`LatencyFit::best`] has one, or when no latency of
    /// zero or less fits: the minimum is at [`MIN_NONZERO_S`] or more, inside the grid,
    /// and every latency ≤ 0 fits worse by `SIGNIFICANCE` residual variances (zero
    /// rejected at 5σ, where `best` wants every latency 0.1 s or more away rejected so).
    /// On the simulated circuit 0.2 s late, whose smooth turns tell the latency to about
    /// ±40 ms in 80 s (zero fits 22–27 variances worse, ±0.1 s only 5–7), `best` never
    /// decides; the minimum was at 0.195 s, and on time-stamped fixes at −0.03…−0.05 s
    /// (zero 3 variances worse: nothing applied). Imprecise, but 40 ms of error leave a
    /// fifth of the 0.2 s an estimator without a latency state would otherwise keep.
    pub fn nonzero(&self) -> Option<f64> {
        if let Some(b) = self.best() {
            return Some(b);
        }
        let (kb, sb, var) = self.minimum()?;
        let lb = self.latency(kb);
        if lb < MIN_NONZERO_S {
            return None;
        }
        let zero_rejected = (0..self.n)
            .filter(|&k| self.latency(k) <= 1e-9)
            .all(|k| (self.sse[k] - sb) >= SIGNIFICANCE * var);
        zero_rejected.then_some(lb)
    }

    /// The grid index of the least misfit, that misfit and the residual variance per
    /// component `s² = SSE_min / (2 · dof)`, when enough data are in, the minimum is
    /// inside the grid (one at an end lies outside it) and the residual is plausible (a
    /// misfit above any receiver's velocity noise means the model does not hold: IMU too
    /// slow to integrate, wrong specific force).
    fn minimum(&self) -> Option<(usize, f64, f64)> {
        if self.dof < MIN_DOF || self.n < 3 {
            return None;
        }
        let (kb, sb) = (0..self.n)
            .map(|k| (k, self.sse[k]))
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        if kb == 0 || kb + 1 == self.n {
            return None;
        }
        let var = sb / (2.0 * f64::from(self.dof));
        if var <= 0.0 || !var.is_finite() || var > MAX_RESIDUAL_MPS * MAX_RESIDUAL_MPS {
            return None;
        }
        Some((kb, sb, var))
    }

    /// 1σ of the error of the latency `applied_s` that an estimator without a latency
    /// state applies, s: the latency is taken as `N(prior_s, prior_sd_s²)` (the
    /// receiver's latency as given, `gnss_delay_s`, and the `eskf`'s latency prior
    /// `gnss_delay_sd_s`) combined with the fit's `N(L̂, σ̂²)` once it has a minimum
    /// (`σ̂² = s² / κ`, `κ` the misfit's curvature over ±[`SIDE_S`], `s²` the residual
    /// variance: the least-squares variance of one parameter), and the error is
    /// `√((L̄ − applied)² + σ²)` of that combination. An estimator that fuses fixes
    /// `δL` late holds its position about `v δL` behind (`EQUATIONS-thesis.md` I-23).
    /// On the simulated circuit 0.2 s late before anything was applied: about 0.2 s; on
    /// its time-stamped fixes (the thesis filter, 120 s) the prior's 0.1 s for the first
    /// 55 s, then 0.06–0.08 s.
    pub fn error_sd(&self, applied_s: f64, prior_s: f64, prior_sd_s: f64) -> f64 {
        let prior_var = prior_sd_s.max(1e-3).powi(2);
        let (mean, var) = match self.fit_normal() {
            Some((l, v)) => {
                let w = 1.0 / prior_var + 1.0 / v;
                ((prior_s / prior_var + l / v) / w, 1.0 / w)
            }
            None => (prior_s, prior_var),
        };
        ((mean - applied_s).powi(2) + var).sqrt()
    }

    /// The fit as a normal distribution of the latency, `(L̂ s, σ̂² s²)`, from the
    /// misfit's minimum and its curvature ([`LatencyFit::error_sd`]).
    fn fit_normal(&self) -> Option<(f64, f64)> {
        let (kb, sb, var) = self.minimum()?;
        let side = ((SIDE_S / self.step_s).round() as usize).max(1);
        let lb = self.latency(kb);
        let (mut kappa, mut m) = (0.0, 0.0);
        for k in [kb.saturating_sub(side), (kb + side).min(self.n - 1)] {
            let dl = self.latency(k) - lb;
            if dl.abs() > 1e-9 {
                kappa += (self.sse[k] - sb) / (dl * dl);
                m += 1.0;
            }
        }
        let kappa = kappa / m;
        (kappa.is_finite() && kappa > 0.0).then(|| (lb, var / kappa))
    }

    /// The best-fitting latency, s, once it is observable (module docs); `None` before.
    pub fn best(&self) -> Option<f64> {
        // Significance: every latency at least a tenth of a second away fits worse by
        // `SIGNIFICANCE` times the residual variance per component, `s² = SSE_min /
        // (2 · dof)` (an F test of one parameter, strict: windows are correlated). A
        // second minimum elsewhere (too little motion to tell) fails it.
        let (kb, sb, var) = self.minimum()?;
        let side = ((SIDE_S / self.step_s).round() as usize).max(1);
        let curved = (0..self.n)
            .filter(|k| k.abs_diff(kb) >= side)
            .all(|k| (self.sse[k] - sb) >= SIGNIFICANCE * var);
        curved.then(|| self.latency(kb))
    }
}

/// Count the windows in a row whose figure agrees with the last one's within 10 ms (the
/// streak [`LatencyFit::estimate`] and [`LatencyFit::estimate_nonzero`] want).
fn track_agreement(streak: &mut u32, last: &mut Option<f64>, new: Option<f64>) {
    *streak = match (new, *last) {
        (Some(x), Some(y)) if (x - y).abs() <= 0.0101 => streak.saturating_add(1),
        _ => 0,
    };
    *last = new;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vehicle accelerating sinusoidally in N and E; fixes at `hz`, stamped `lat_s`
    /// after their time of validity.
    fn run(fit: &mut LatencyFit, imu_hz: f64, gnss_hz: f64, lat_s: f64, amp: f64, secs: f64) {
        let a = |t: f64| [amp * (0.7 * t).sin(), amp * (0.45 * t + 1.0).cos()];
        let v = |t: f64| {
            [
                -amp / 0.7 * (0.7 * t).cos(),
                amp / 0.45 * (0.45 * t + 1.0).sin(),
            ]
        };
        let dt = 1.0 / imu_hz;
        let gdt = 1.0 / gnss_hz;
        let mut next_fix = gdt;
        let mut pending: Vec<(f64, [f64; 2])> = Vec::new();
        // Receiver velocity noise, ±0.1 m/s uniform (a fixed LCG).
        let mut seed = 12345u64;
        let mut noise = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.2
        };
        let n = (secs * imu_hz) as usize;
        for i in 1..=n {
            let t = i as f64 * dt;
            let am = a(t - 0.5 * dt);
            fit.imu((t * 1e6) as u64, [am[0] * dt, am[1] * dt]);
            while next_fix <= t {
                let vf = v(next_fix);
                pending.push((next_fix + lat_s, [vf[0] + noise(), vf[1] + noise()]));
                next_fix += gdt;
            }
            while pending.first().is_some_and(|p| p.0 <= t) {
                let (ts, vel) = pending.remove(0);
                fit.gnss((ts * 1e6) as u64, vel);
            }
        }
    }

    #[test]
    fn finds_the_latency_at_any_rate() {
        // (IMU rate, GNSS rate, latency, tolerance, s): 1 Hz fixes carry less information.
        for (imu_hz, gnss_hz, lat, tol, secs) in [
            (100.0, 10.0, 0.2, 0.011, 60.0),
            (1000.0, 5.0, 0.12, 0.011, 60.0),
            (50.0, 5.0, 0.3, 0.011, 60.0),
            (200.0, 1.0, 0.0, 0.021, 200.0),
        ] {
            let mut f = LatencyFit::online();
            run(&mut f, imu_hz, gnss_hz, lat, 2.0, secs);
            let l = f.best().unwrap_or(f64::NAN);
            assert_eq!(f.estimate().map(|e| (e - l).abs() <= 0.0101), Some(true));
            assert!(
                (l - lat).abs() <= tol,
                "imu {imu_hz} Hz gnss {gnss_hz} Hz: {l} s for {lat} s"
            );
        }
    }

    /// Weak excitation (0.3 m/s², 70 s): the minimum is near the latency but ±0.1 s are
    /// not rejected, so `best` has nothing; `nonzero` has it, zero being rejected, and
    /// nothing nonzero on time-stamped fixes.
    #[test]
    fn a_clear_latency_on_weak_motion_is_nonzero_though_not_precise() {
        let mut f = LatencyFit::online();
        run(&mut f, 100.0, 10.0, 0.2, 0.3, 70.0);
        assert_eq!(f.best(), None);
        let l = f.nonzero().expect("zero rejected");
        assert!((l - 0.2).abs() <= 0.03, "{l} s");
        assert_eq!(f.estimate_nonzero(), Some(l));
        let mut z = LatencyFit::online();
        run(&mut z, 100.0, 10.0, 0.0, 0.3, 70.0);
        // Time-stamped: nothing, or (once `best` decides) a latency of about zero.
        assert!(
            z.nonzero().is_none_or(|l| l.abs() <= 0.02),
            "{:?}",
            z.nonzero()
        );
        // No motion at all: nothing either way.
        let mut s = LatencyFit::online();
        run(&mut s, 100.0, 10.0, 0.2, 0.0, 60.0);
        assert_eq!(s.nonzero(), None);
    }

    /// The latency error σ an estimator reports: the prior's before the fit has data, the
    /// distance to the fit's minimum when a late receiver's latency is not applied, and
    /// the fit's precision (much less than the prior's) once it is.
    #[test]
    fn the_latency_error_sigma_follows_the_fit() {
        let mut f = LatencyFit::online();
        assert!((f.error_sd(0.0, 0.0, 0.1) - 0.1).abs() < 1e-12);
        assert!((f.error_sd(0.2, 0.0, 0.1) - 0.2f64.hypot(0.1)).abs() < 1e-12);
        run(&mut f, 100.0, 10.0, 0.2, 1.0, 60.0);
        let l = f.nonzero().expect("latency found");
        let late = f.error_sd(0.0, 0.0, 0.1);
        assert!(late >= 0.15, "0.2 s late, none applied: σ {late} s");
        let applied = f.error_sd(l, 0.0, 0.1);
        assert!(applied <= 0.03, "the fit applied: σ {applied} s");
        let mut z = LatencyFit::online();
        run(&mut z, 100.0, 10.0, 0.0, 1.0, 60.0);
        let on_time = z.error_sd(0.0, 0.0, 0.1);
        assert!(on_time <= 0.03, "time-stamped fixes: σ {on_time} s");
    }

    #[test]
    fn nothing_to_report_from_a_telemetry_rate_imu() {
        let mut f = LatencyFit::online();
        run(&mut f, 10.0, 5.0, 0.2, 2.0, 60.0);
        assert_eq!((f.dof(), f.best()), (0, None));
    }

    #[test]
    fn nothing_to_report_without_acceleration() {
        let mut f = LatencyFit::online();
        run(&mut f, 100.0, 10.0, 0.2, 0.0, 60.0);
        assert!(f.dof() > 100);
        assert_eq!(f.best(), None);
    }

    #[test]
    fn gaps_and_bad_values_restart_the_history() {
        let mut f = LatencyFit::online();
        f.imu(1_000, [0.0, 0.0]);
        f.imu(2_000_000, [f64::NAN, 0.0]);
        f.gnss(2_000_000, [f64::INFINITY, 0.0]);
        assert_eq!(f.dof(), 0);
        assert_eq!(f.best(), None);
        // Time going backwards is ignored.
        f.imu(1_000, [1.0, 1.0]);
        assert_eq!(f.cum, [0.0, 0.0]);
    }
}
