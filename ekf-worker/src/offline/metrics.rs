//! Error statistics of a replay against its reference (`truth`) rows.

use common::geo::{wrap_180, LocalNed};
use common::msg::{NavFlags, NavState, SolutionStatus};
use common::replay::Truth;

use super::{Counts, Outage, Series};

/// Largest time difference between a reference row and the solution compared with it, µs.
const MAX_SKEW_US: u64 = 50_000;

/// RMS and maximum of one error quantity.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ErrorStat {
    /// Epochs compared.
    pub n: u64,
    /// Root mean square.
    pub rms: f64,
    /// Largest absolute value.
    pub max: f64,
}

/// Errors of every quantity (`None`: the reference does not have it).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct ErrorStats {
    /// Horizontal position, m.
    pub horizontal_position_m: Option<ErrorStat>,
    /// Vertical position, m.
    pub vertical_position_m: Option<ErrorStat>,
    /// Velocity (norm of the NED error vector), m/s.
    pub velocity_mps: Option<ErrorStat>,
    /// Roll, degrees.
    pub roll_deg: Option<ErrorStat>,
    /// Pitch, degrees.
    pub pitch_deg: Option<ErrorStat>,
    /// Yaw, degrees, wrapped to ±180 (only once the heading is aligned).
    pub yaw_deg: Option<ErrorStat>,
}

/// Fraction of compared epochs whose error lies inside the filter's own ±3σ.
/// Horizontal position and velocity count an epoch only if every axis is inside.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Containment {
    /// Horizontal position (N and E).
    pub horizontal_position: Option<f64>,
    /// Vertical position.
    pub vertical_position: Option<f64>,
    /// Velocity (every known axis).
    pub velocity: Option<f64>,
    /// Roll.
    pub roll: Option<f64>,
    /// Pitch.
    pub pitch: Option<f64>,
    /// Yaw.
    pub yaw: Option<f64>,
}

/// Error at the end of one simulated outage.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct OutageResult {
    /// Start, s from the first record.
    pub start_s: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// Horizontal error at the last reference epoch inside the outage, m.
    pub horizontal_error_end_m: Option<f64>,
    /// Vertical error at the same epoch, m.
    pub vertical_error_end_m: Option<f64>,
    /// Largest horizontal error during the outage, m.
    pub max_horizontal_m: Option<f64>,
    /// Reference epochs inside the outage at which the estimator did not flag its
    /// position valid (not scored).
    pub epochs_position_not_valid: u64,
}

/// The summary of a replay (`--summary-json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Estimator variant.
    pub variant: String,
    /// `"truth"` or `"reference"`: what the compared rows are called.
    pub reference_label: String,
    /// The file's `# truth:` description.
    pub reference_description: Option<String>,
    /// Counters of the run.
    pub counts: Counts,
    /// Reference epochs compared (solution not invalid, times within 50 ms).
    pub epochs_compared: u64,
    /// First reference epoch at which the estimator reported its heading aligned, s.
    pub time_to_aligned_s: Option<f64>,
    /// Error statistics.
    pub errors: ErrorStats,
    /// 3σ containment.
    pub containment_3sigma: Containment,
    /// Per-outage results.
    pub outages: Vec<OutageResult>,
    /// Status of the last solution (0 invalid … 3 valid).
    pub final_status: Option<u8>,
    /// How the estimator used the GNSS input: fused, refused by reason, accuracies
    /// assumed.
    pub gnss: Option<crate::estimator::GnssReport>,
    /// GNSS latency (time stamp minus time of validity) that best fits the file:
    /// the shift of the GNSS velocity increments against the estimator's IMU velocity
    /// increments with the smallest misfit, s (`None`: not enough acceleration).
    pub gnss_latency_fit_s: Option<f64>,
    /// How the estimator used the magnetometer (declination, field-strength check).
    pub mag: Option<crate::estimator::MagReport>,
}

#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    n: u64,
    sum2: f64,
    max: f64,
    inside: u64,
}

impl Acc {
    fn add(&mut self, e: f64, inside: bool) {
        self.n += 1;
        self.sum2 += e * e;
        self.max = self.max.max(e.abs());
        self.inside += u64::from(inside);
    }
    fn stat(&self) -> Option<ErrorStat> {
        (self.n > 0).then(|| ErrorStat {
            n: self.n,
            rms: (self.sum2 / self.n as f64).sqrt(),
            max: self.max,
        })
    }
    fn frac(&self) -> Option<f64> {
        (self.n > 0).then(|| self.inside as f64 / self.n as f64)
    }
}

#[derive(Debug, Clone, Copy)]
struct OutageAcc {
    o: Outage,
    end_h: Option<f64>,
    end_v: Option<f64>,
    max_h: Option<f64>,
    unscored: u64,
}

/// Accumulates the errors of one run.
pub(super) struct Accumulator {
    frame: Option<LocalNed>,
    q: [Acc; 6],
    outages: Vec<OutageAcc>,
    compared: u64,
    aligned_at: Option<f64>,
    keep: bool,
}

impl Accumulator {
    pub(super) fn new(outages: &[Outage], keep: bool) -> Self {
        Self {
            frame: None,
            q: [Acc::default(); 6],
            outages: outages
                .iter()
                .map(|o| OutageAcc {
                    o: *o,
                    end_h: None,
                    end_v: None,
                    max_h: None,
                    unscored: 0,
                })
                .collect(),
            compared: 0,
            aligned_at: None,
            keep,
        }
    }

    pub(super) fn add(&mut self, rel_s: f64, tr: &Truth, st: &NavState, series: &mut Series) {
        if st.status == SolutionStatus::Invalid || tr.t_us.abs_diff(st.t_us) > MAX_SKEW_US {
            return;
        }
        self.compared += 1;
        let aligned = st.flags.has(NavFlags::ALIGNED) || st.flags.has(NavFlags::HEADING_VALID);
        if aligned && self.aligned_at.is_none() {
            self.aligned_at = Some(rel_s);
        }
        let mut err = [f64::NAN; 9];
        let sg = &st.sigma;
        let sigma = [
            sg.pos_ned_m[0],
            sg.pos_ned_m[1],
            sg.pos_ned_m[2],
            sg.vel_ned_mps[0],
            sg.vel_ned_mps[1],
            sg.vel_ned_mps[2],
            sg.att_rad[0].to_degrees(),
            sg.att_rad[1].to_degrees(),
            sg.att_rad[2].to_degrees(),
        ];
        let mut ref_llh = [f64::NAN; 3];
        let mut h_err = None;
        let mut v_err = None;
        // Each quantity is scored only while the estimator vouches for it (its flag).
        let pos_ok = st.flags.has(NavFlags::POSITION_VALID);
        let hgt_ok = st.flags.has(NavFlags::HEIGHT_VALID);
        let vel_ok = st.flags.has(NavFlags::VELOCITY_VALID);
        let att_ok = st.flags.has(NavFlags::ATTITUDE_VALID);
        let in_outage =
            |o: &OutageAcc| rel_s >= o.o.start_s && rel_s <= o.o.start_s + o.o.duration_s;
        if !pos_ok {
            for o in self.outages.iter_mut().filter(|o| in_outage(o)) {
                o.unscored += 1;
            }
        }
        if let (Some(lat), Some(lon), true) = (tr.lat_deg, tr.lon_deg, pos_ok) {
            let h_ref = tr.h_m.unwrap_or(st.height_m);
            let f = *self
                .frame
                .get_or_insert_with(|| LocalNed::new(lat, lon, h_ref));
            let r = f.to_ned(lat, lon, h_ref);
            // Horizontal error at the reference height (so a missing reference height
            // does not leak into it).
            let e = f.to_ned(st.lat_deg, st.lon_deg, h_ref);
            let (en, ee) = (e[0] - r[0], e[1] - r[1]);
            ref_llh = [lat, lon, tr.h_m.unwrap_or(f64::NAN)];
            let eh = en.hypot(ee);
            self.q[0].add(eh, en.abs() <= 3.0 * sigma[0] && ee.abs() <= 3.0 * sigma[1]);
            err[0] = en;
            err[1] = ee;
            h_err = Some(eh);
            if let (Some(h), true) = (tr.h_m, hgt_ok) {
                let ed = -(st.height_m - h);
                self.q[1].add(ed, ed.abs() <= 3.0 * sigma[2]);
                err[2] = ed;
                v_err = Some(ed.abs());
            }
        }
        let vref = [tr.vn, tr.ve, tr.vd];
        if vref.iter().any(Option::is_some) && vel_ok {
            let mut e2 = 0.0;
            let mut inside = true;
            for i in 0..3 {
                if let Some(v) = vref[i] {
                    let e = st.vel_ned_mps[i] - v;
                    e2 += e * e;
                    inside &= e.abs() <= 3.0 * sigma[3 + i];
                    err[3 + i] = e;
                }
            }
            self.q[2].add(e2.sqrt(), inside);
        }
        if let (Some(r), true) = (tr.roll_deg, att_ok) {
            let e = wrap_180(st.roll_deg - r);
            self.q[3].add(e, e.abs() <= 3.0 * sigma[6]);
            err[6] = e;
        }
        if let (Some(p), true) = (tr.pitch_deg, att_ok) {
            let e = st.pitch_deg - p;
            self.q[4].add(e, e.abs() <= 3.0 * sigma[7]);
            err[7] = e;
        }
        if let (Some(y), true) = (tr.yaw_deg, aligned) {
            let e = wrap_180(st.yaw_deg - y);
            self.q[5].add(e, e.abs() <= 3.0 * sigma[8]);
            err[8] = e;
        }
        for o in &mut self.outages {
            if in_outage(o) {
                if let Some(h) = h_err {
                    o.end_h = Some(h);
                    o.max_h = Some(o.max_h.unwrap_or(0.0).max(h));
                }
                if v_err.is_some() {
                    o.end_v = v_err;
                }
            }
        }
        if self.keep {
            series.ref_t_s.push(rel_s);
            series.ref_llh.push(ref_llh);
            series.err.push(err);
            series.sigma.push(sigma);
        }
    }

    pub(super) fn finish(
        &self,
        variant: &str,
        label: &str,
        description: Option<String>,
        counts: Counts,
        last: Option<&NavState>,
    ) -> Summary {
        let q = &self.q;
        Summary {
            variant: variant.to_string(),
            reference_label: label.to_string(),
            reference_description: description,
            counts,
            epochs_compared: self.compared,
            time_to_aligned_s: self.aligned_at,
            errors: ErrorStats {
                horizontal_position_m: q[0].stat(),
                vertical_position_m: q[1].stat(),
                velocity_mps: q[2].stat(),
                roll_deg: q[3].stat(),
                pitch_deg: q[4].stat(),
                yaw_deg: q[5].stat(),
            },
            containment_3sigma: Containment {
                horizontal_position: q[0].frac(),
                vertical_position: q[1].frac(),
                velocity: q[2].frac(),
                roll: q[3].frac(),
                pitch: q[4].frac(),
                yaw: q[5].frac(),
            },
            outages: self
                .outages
                .iter()
                .map(|o| OutageResult {
                    start_s: o.o.start_s,
                    duration_s: o.o.duration_s,
                    horizontal_error_end_m: o.end_h,
                    vertical_error_end_m: o.end_v,
                    max_horizontal_m: o.max_h,
                    epochs_position_not_valid: o.unscored,
                })
                .collect(),
            final_status: last.map(|s| s.status as u8),
            gnss: None,
            gnss_latency_fit_s: None,
            mag: None,
        }
    }
}

impl Summary {
    /// A plain-text table of the summary.
    pub fn table(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "variant {}: {} epochs compared with the {}{}",
            self.variant,
            self.epochs_compared,
            self.reference_label,
            self.reference_description
                .as_deref()
                .map(|d| format!(" ({d})"))
                .unwrap_or_default()
        );
        let _ = writeln!(
            s,
            "{:<22} {:>10} {:>10} {:>10} {:>9}",
            "quantity", "RMS", "max", "in 3σ", "epochs"
        );
        let c = &self.containment_3sigma;
        let e = &self.errors;
        let rows: [(&str, Option<ErrorStat>, Option<f64>); 6] = [
            (
                "horizontal pos (m)",
                e.horizontal_position_m,
                c.horizontal_position,
            ),
            (
                "vertical pos (m)",
                e.vertical_position_m,
                c.vertical_position,
            ),
            ("velocity (m/s)", e.velocity_mps, c.velocity),
            ("roll (deg)", e.roll_deg, c.roll),
            ("pitch (deg)", e.pitch_deg, c.pitch),
            ("yaw (deg)", e.yaw_deg, c.yaw),
        ];
        for (name, st, frac) in rows {
            match st {
                Some(st) => {
                    let _ = writeln!(
                        s,
                        "{:<22} {:>10.3} {:>10.3} {:>9.1}% {:>9}",
                        name,
                        st.rms,
                        st.max,
                        frac.unwrap_or(0.0) * 100.0,
                        st.n
                    );
                }
                None => {
                    let _ = writeln!(s, "{name:<22} {:>10}", "n/a");
                }
            }
        }
        for o in &self.outages {
            let f = |v: Option<f64>| v.map_or("n/a".to_string(), |x| format!("{x:.2} m"));
            let _ = writeln!(
                s,
                "outage {:.1} s + {:.1} s: horizontal error at end {}, vertical {}, max horizontal {}",
                o.start_s,
                o.duration_s,
                f(o.horizontal_error_end_m),
                f(o.vertical_error_end_m),
                f(o.max_horizontal_m)
            );
        }
        if let Some(t) = self.time_to_aligned_s {
            let _ = writeln!(s, "heading aligned at {t:.1} s");
        } else {
            let _ = writeln!(s, "heading never aligned");
        }
        if let Some(g) = &self.gnss {
            let _ = write!(s, "GNSS: {} fixes fed, {} used", g.fed, g.used);
            if let Some(t) = g.first_use_after_s {
                let _ = write!(s, " (first {t:.1} s after the first good fix)");
            }
            let _ = writeln!(s, ", {} timeout resets", g.timeout_resets);
            let refused: Vec<String> = g
                .refused
                .list()
                .iter()
                .filter(|(_, n)| *n > 0)
                .map(|(k, n)| format!("{k} {n}"))
                .collect();
            if refused.is_empty() {
                let _ = writeln!(s, "GNSS refused: none");
            } else {
                let _ = writeln!(s, "GNSS refused: {}", refused.join(", "));
            }
            let unknown: Vec<String> = [
                ("accuracy", g.hacc_unknown),
                ("vd", g.vd_unknown),
                ("nsv", g.nsv_unknown),
                ("velocity (derived from the positions)", g.vel_derived),
            ]
            .iter()
            .filter(|(_, n)| *n > 0)
            .map(|(k, n)| format!("{k} {n}"))
            .collect();
            if !unknown.is_empty() {
                let _ = write!(s, "GNSS fields unknown: {}", unknown.join(", "));
                if let (Some(h), Some(v)) = (g.hacc_assumed_m, g.sacc_assumed_mps) {
                    let _ = write!(s, " (assumed 1σ {h:.2} m, {v:.2} m/s from the innovations)");
                }
                let _ = writeln!(s);
            }
        }
        match self.gnss_latency_fit_s {
            Some(l) => {
                let _ = writeln!(s, "GNSS latency fitting the IMU best: {:.0} ms", l * 1e3);
            }
            None => {
                let _ = writeln!(s, "GNSS latency: not observable (too little acceleration)");
            }
        }
        if let Some(l) = self.gnss.as_ref().and_then(|g| g.latency_s) {
            let _ = writeln!(
                s,
                "GNSS latency the estimator used at the end: {:.0} ms",
                l * 1e3
            );
        }
        if let Some(m) = &self.mag {
            if let Some(d) = m.declination_deg {
                let src = match (m.declination_source, m.declination_sd_deg) {
                    (Some(crate::estimator::DeclinationSource::Model), Some(sd)) => {
                        format!("World Magnetic Model, 1σ {sd:.2}°")
                    }
                    _ => "parameter mag_declination_deg".to_string(),
                };
                let _ = write!(s, "magnetometer: declination {d:.2}° ({src})");
                if let Some(dev) = m.strength_deviation {
                    let _ = write!(
                        s,
                        "; field strength {:.0} % off the model's{}",
                        dev * 100.0,
                        if m.strength_failed {
                            " (uncorrected iron: heading σ raised)"
                        } else {
                            ""
                        }
                    );
                }
                let _ = writeln!(s);
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(t_us: u64, yaw_deg: f64, flags: u32) -> NavState {
        let mut s = NavState {
            t_us,
            status: SolutionStatus::Valid,
            flags: NavFlags(flags),
            lat_deg: 50.0,
            lon_deg: 14.0,
            height_m: 300.0,
            yaw_deg,
            ..Default::default()
        };
        s.sigma.att_rad = [0.01, 0.01, 0.01];
        s.sigma.pos_ned_m = [1.0, 1.0, 1.0];
        s
    }

    #[test]
    fn yaw_error_is_wrapped_and_flags_gate_scoring() {
        let all = NavFlags::ALIGNED
            | NavFlags::POSITION_VALID
            | NavFlags::HEIGHT_VALID
            | NavFlags::ATTITUDE_VALID
            | NavFlags::VELOCITY_VALID;
        let mut acc = Accumulator::new(&[], false);
        let mut series = Series::default();
        let tr = Truth {
            t_us: 1_000,
            lat_deg: Some(50.0),
            lon_deg: Some(14.0),
            h_m: Some(302.0),
            yaw_deg: Some(359.0),
            roll_deg: Some(0.0),
            ..Default::default()
        };
        acc.add(0.0, &tr, &state(1_000, 1.0, all), &mut series);
        // Not vouched for: not scored.
        acc.add(0.1, &tr, &state(1_000, 90.0, 0), &mut series);
        // Too far apart in time: not compared.
        acc.add(0.2, &tr, &state(900_000, 90.0, all), &mut series);
        let s = acc.finish("x", "truth", None, Counts::default(), None);
        let yaw = s.errors.yaw_deg.unwrap();
        assert_eq!(yaw.n, 1);
        assert!((yaw.rms - 2.0).abs() < 1e-9, "{yaw:?}");
        let v = s.errors.vertical_position_m.unwrap();
        assert!((v.rms - 2.0).abs() < 1e-6 && v.n == 1);
        // 2 m vertical error with σ 1 m is inside 3σ; 2° yaw with σ 0.57° is not.
        assert_eq!(s.containment_3sigma.vertical_position, Some(1.0));
        assert_eq!(s.containment_3sigma.yaw, Some(0.0));
        assert_eq!(s.epochs_compared, 2);
        assert!(s.errors.velocity_mps.is_none());
    }
}
