//! Flight report: one self-contained HTML file (inline SVG, no scripts, no network) from
//! an `ekf-worker replay` output CSV, optionally with the replay input (reference rows,
//! GNSS fixes) and the summary JSON.
//!
//! Plots: track (east/north), altitude, attitude, speeds, errors against the reference
//! with the filter's ±3σ bands, innovation test ratios; GNSS outages (gaps of more than
//! [`GNSS_GAP_S`] between 3-D fixes in the input, and the outages of the summary) are
//! shaded; changes of a `source` column (selection switches) and of `reinit` are marked.
//! The reference is called "truth" only if the input's `# truth:` meta says it is ground
//! truth, otherwise "reference".
//!
//! Bad or truncated input never discards what was read: [`NavTable::read`] and
//! [`Reference::read`] return the rows before the first bad line together with the
//! error (naming the line), and the report shows that error at the top.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::BufRead;

use common::replay::{ReplayReader, ReplayRecord, Truth};

use crate::svg::{esc, Band, Chart, Marker, Series, Shade};

/// A gap between 3-D GNSS fixes longer than this (s) is shown as an outage.
pub const GNSS_GAP_S: f64 = 1.5;

/// Errors of reading report inputs.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// I/O error.
    #[error("{file}: I/O error: {source}")]
    Io {
        /// File name.
        file: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// A line of the navigation CSV is malformed.
    #[error("{file}: line {line}: {reason}")]
    Line {
        /// File name.
        file: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The replay input is malformed.
    #[error("{file}: {source}")]
    Replay {
        /// File name.
        file: String,
        /// Cause (names the line).
        #[source]
        source: common::replay::ReplayError,
    },
    /// The summary JSON is malformed.
    #[error("{file}: {reason}")]
    Summary {
        /// File name.
        file: String,
        /// Cause.
        reason: String,
    },
}

/// The navigation output of `ekf-worker replay` (columns by name; see `ekf-worker/REPLAY.md`).
#[derive(Debug, Clone, Default)]
pub struct NavTable {
    cols: HashMap<String, usize>,
    /// Numeric cells (`None` = empty).
    pub rows: Vec<Vec<Option<f64>>>,
    /// The `source` (selected estimator id) column, if the file has one.
    pub source: Vec<String>,
}

impl NavTable {
    /// Read a table. Returns the rows before the first bad line and that line's error.
    pub fn read<R: BufRead>(r: R, file: &str) -> (Self, Option<ReportError>) {
        let mut t = NavTable::default();
        let mut lines = r.lines();
        let header = match lines.next() {
            Some(Ok(h)) => h,
            Some(Err(e)) => {
                return (
                    t,
                    Some(ReportError::Io {
                        file: file.into(),
                        source: e,
                    }),
                )
            }
            None => {
                return (
                    t,
                    Some(ReportError::Line {
                        file: file.into(),
                        line: 1,
                        reason: "empty file: no header line".into(),
                    }),
                )
            }
        };
        let names: Vec<String> = header.trim().split(',').map(|s| s.to_string()).collect();
        if names.first().map(String::as_str) != Some("t_us") {
            return (
                t,
                Some(ReportError::Line {
                    file: file.into(),
                    line: 1,
                    reason: format!(
                        "not a navigation CSV: the header must start with `t_us`, found `{}`",
                        header.chars().take(60).collect::<String>()
                    ),
                }),
            );
        }
        let src_col = names.iter().position(|n| n == "source");
        for (i, n) in names.iter().enumerate() {
            t.cols.insert(n.clone(), i);
        }
        let mut prev_t = None;
        for (i, line) in lines.enumerate() {
            let ln = i + 2;
            let line = match line {
                Ok(l) => l,
                Err(e) => {
                    return (
                        t,
                        Some(ReportError::Line {
                            file: file.into(),
                            line: ln,
                            reason: format!("I/O error: {e}"),
                        }),
                    )
                }
            };
            if line.trim().is_empty() {
                continue;
            }
            let cells: Vec<&str> = line.trim_end().split(',').collect();
            let bad = |reason: String| ReportError::Line {
                file: file.into(),
                line: ln,
                reason,
            };
            if cells.len() != names.len() {
                return (
                    t,
                    Some(bad(format!(
                        "{} fields where the header has {} (truncated line?)",
                        cells.len(),
                        names.len()
                    ))),
                );
            }
            let mut row = Vec::with_capacity(cells.len());
            for (j, c) in cells.iter().enumerate() {
                if Some(j) == src_col {
                    row.push(None);
                    continue;
                }
                if c.is_empty() {
                    row.push(None);
                    continue;
                }
                match c.parse::<f64>() {
                    Ok(v) if v.is_finite() => row.push(Some(v)),
                    _ => {
                        return (
                            t,
                            Some(bad(format!(
                                "column `{}`: `{c}` is not a finite number",
                                names[j]
                            ))),
                        )
                    }
                }
            }
            let Some(tu) = row[0] else {
                return (t, Some(bad("column `t_us` is empty".into())));
            };
            if prev_t.is_some_and(|p| tu < p) {
                return (t, Some(bad("`t_us` goes backwards".into())));
            }
            prev_t = Some(tu);
            if let Some(sc) = src_col {
                t.source.push(cells[sc].to_string());
            }
            t.rows.push(row);
        }
        (t, None)
    }

    /// Column `name` as (row index, value) pairs, or an empty vector if absent.
    pub fn col(&self, name: &str) -> Vec<Option<f64>> {
        match self.cols.get(name) {
            Some(&i) => self.rows.iter().map(|r| r[i]).collect(),
            None => vec![None; self.rows.len()],
        }
    }

    /// True if the file has this column.
    pub fn has(&self, name: &str) -> bool {
        self.cols.contains_key(name)
    }

    /// Times, µs.
    pub fn t_us(&self) -> Vec<f64> {
        self.rows.iter().map(|r| r[0].unwrap_or(0.0)).collect()
    }
}

/// What the replay input contributes: reference rows, GNSS fix times, meta data.
#[derive(Debug, Clone, Default)]
pub struct Reference {
    /// `truth` rows.
    pub rows: Vec<Truth>,
    /// (t_us, 3-D fix, satellites) of each GNSS record.
    pub gnss: Vec<(u64, bool, u8)>,
    /// Time of the first record, µs.
    pub t0_us: Option<u64>,
    /// Time of the last record, µs.
    pub t_end_us: Option<u64>,
    /// The `# truth:` description.
    pub description: Option<String>,
}

impl Reference {
    /// Read a replay CSV; the records before an error are kept.
    pub fn read<R: BufRead>(r: R, file: &str) -> (Self, Option<ReportError>) {
        let mut out = Reference::default();
        let mut rd = match ReplayReader::new(r) {
            Ok(r) => r,
            Err(e) => {
                return (
                    out,
                    Some(ReportError::Replay {
                        file: file.into(),
                        source: e,
                    }),
                )
            }
        };
        out.description = rd.meta().truth_description();
        let mut err = None;
        for rec in rd.by_ref() {
            match rec {
                Ok(rec) => {
                    let t = rec.t_us();
                    out.t0_us.get_or_insert(t);
                    out.t_end_us = Some(t);
                    match rec {
                        ReplayRecord::Truth(tr) => out.rows.push(tr),
                        ReplayRecord::Gnss(g) => out.gnss.push((t, g.fix.is_3d(), g.num_sv)),
                        _ => {}
                    }
                }
                Err(e) => {
                    err = Some(ReportError::Replay {
                        file: file.into(),
                        source: e,
                    });
                }
            }
        }
        if out.description.is_none() {
            out.description = rd.meta().truth_description();
        }
        (out, err)
    }

    /// "truth" if the meta data say the rows are ground truth, else "reference".
    pub fn label(&self) -> &'static str {
        reference_label(self.description.as_deref())
    }

    /// GNSS outages as (start_us, end_us): gaps between 3-D fixes longer than
    /// [`GNSS_GAP_S`], and the time before the first / after the last fix.
    pub fn gnss_outages(&self) -> Vec<(u64, u64)> {
        let fixes: Vec<u64> = self.gnss.iter().filter(|g| g.1).map(|g| g.0).collect();
        let (Some(t0), Some(t1)) = (self.t0_us, self.t_end_us) else {
            return Vec::new();
        };
        let gap = (GNSS_GAP_S * 1e6) as u64;
        let mut out = Vec::new();
        if self.gnss.is_empty() {
            return out;
        }
        let mut prev = t0;
        for &f in &fixes {
            if f.saturating_sub(prev) > gap {
                out.push((prev, f));
            }
            prev = f;
        }
        if t1.saturating_sub(prev) > gap {
            out.push((prev, t1));
        }
        out
    }
}

/// "truth" when `description` says ground truth (and does not deny it), else "reference".
pub fn reference_label(description: Option<&str>) -> &'static str {
    match description {
        Some(d) => {
            let d = d.to_ascii_lowercase();
            let says = d.contains("ground truth") || d.contains("ground-truth");
            let denies = d.contains("not ground truth")
                || d.contains("not ground-truth")
                || d.contains("not the ground truth");
            if says && !denies {
                "truth"
            } else {
                "reference"
            }
        }
        None => "reference",
    }
}

/// Error statistics computed by the report itself.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrStat {
    /// Epochs.
    pub n: usize,
    /// RMS.
    pub rms: f64,
    /// Largest absolute value.
    pub max: f64,
    /// Fraction of epochs inside ±3σ (if σ known).
    pub in_3sigma: Option<f64>,
}

#[derive(Default)]
struct Acc {
    n: usize,
    ss: f64,
    max: f64,
    n_sig: usize,
    in_sig: usize,
}
impl Acc {
    fn add(&mut self, e: f64, sd: Option<f64>) {
        self.n += 1;
        self.ss += e * e;
        self.max = self.max.max(e.abs());
        if let Some(s) = sd {
            self.n_sig += 1;
            if e.abs() <= 3.0 * s {
                self.in_sig += 1;
            }
        }
    }
    fn stat(&self) -> Option<ErrStat> {
        (self.n > 0).then(|| ErrStat {
            n: self.n,
            rms: (self.ss / self.n as f64).sqrt(),
            max: self.max,
            in_3sigma: (self.n_sig > 0).then(|| self.in_sig as f64 / self.n_sig as f64),
        })
    }
}

/// One error time series: (t_s, error, σ).
type ErrSeries = Vec<(f64, f64, Option<f64>)>;

/// Errors of the estimate against the reference, at each reference row.
#[derive(Debug, Clone, Default)]
pub struct Errors {
    /// North, east, down position error, m.
    pub pos: [ErrSeries; 3],
    /// North, east, down velocity error, m/s.
    pub vel: [ErrSeries; 3],
    /// Roll, pitch, yaw error, degrees (yaw wrapped to ±180).
    pub att: [ErrSeries; 3],
}

const EARTH_R_M: f64 = 6_378_137.0;

fn wrap180(mut d: f64) -> f64 {
    while d > 180.0 {
        d -= 360.0;
    }
    while d < -180.0 {
        d += 360.0;
    }
    d
}

/// Compare `nav` with the reference rows: each row against the latest estimate at most
/// 50 ms older (flat-Earth NED at the first reference position; exact enough for the
/// metre-level errors plotted). Rows with status 0 (invalid) are skipped.
pub fn compute_errors(nav: &NavTable, reference: &Reference, t0_us: f64) -> Errors {
    let mut e = Errors::default();
    let t = nav.t_us();
    if t.is_empty() {
        return e;
    }
    let g = |n: &str| nav.col(n);
    let (lat, lon, h) = (g("lat_deg"), g("lon_deg"), g("h_m"));
    let v = [g("vn"), g("ve"), g("vd")];
    let att = [g("roll_deg"), g("pitch_deg"), g("yaw_deg")];
    let sdp = [g("sd_pn"), g("sd_pe"), g("sd_pd")];
    let sdv = [g("sd_vn"), g("sd_ve"), g("sd_vd")];
    let sda = [g("sd_roll_deg"), g("sd_pitch_deg"), g("sd_yaw_deg")];
    let status = g("status");
    let flags = g("flags");
    // Each quantity is scored only while the estimator flags it valid (as `ekf-worker
    // replay` does); without a flags column everything is scored.
    let ok = |j: usize, mask: u32| flags[j].is_none_or(|f| (f as u32) & mask != 0);
    const ATT: u32 = 1 << 0;
    const HDG: u32 = (1 << 1) | (1 << 5);
    const VEL: u32 = 1 << 2;
    const POS: u32 = 1 << 3;
    const HGT: u32 = 1 << 4;
    let lat0 = reference
        .rows
        .iter()
        .find_map(|r| r.lat_deg)
        .unwrap_or(0.0)
        .to_radians();
    let mut j = 0usize;
    for r in &reference.rows {
        let tr = r.t_us as f64;
        while j + 1 < t.len() && t[j + 1] <= tr {
            j += 1;
        }
        if t[j] > tr || tr - t[j] > 50_000.0 {
            continue;
        }
        if status[j].is_none_or(|s| s < 1.0) {
            continue;
        }
        let ts = (tr - t0_us) / 1e6;
        if let (Some(a), Some(b), Some(ra), Some(rb), true) =
            (lat[j], lon[j], r.lat_deg, r.lon_deg, ok(j, POS))
        {
            e.pos[0].push((ts, (a - ra).to_radians() * EARTH_R_M, sdp[0][j]));
            e.pos[1].push((
                ts,
                wrap180(b - rb).to_radians() * EARTH_R_M * lat0.cos(),
                sdp[1][j],
            ));
        }
        if let (Some(a), Some(ra), true) = (h[j], r.h_m, ok(j, HGT)) {
            e.pos[2].push((ts, -(a - ra), sdp[2][j]));
        }
        for (k, rv) in [r.vn, r.ve, r.vd].into_iter().enumerate() {
            if let (Some(a), Some(b), true) = (v[k][j], rv, ok(j, VEL)) {
                e.vel[k].push((ts, a - b, sdv[k][j]));
            }
        }
        for (k, ra) in [r.roll_deg, r.pitch_deg, r.yaw_deg].into_iter().enumerate() {
            if let (Some(a), Some(b), true) = (att[k][j], ra, ok(j, if k == 2 { HDG } else { ATT }))
            {
                e.att[k].push((ts, wrap180(a - b), sda[k][j]));
            }
        }
    }
    e
}

impl Errors {
    fn stat(s: &ErrSeries) -> Option<ErrStat> {
        let mut a = Acc::default();
        for &(_, x, sd) in s {
            a.add(x, sd);
        }
        a.stat()
    }
    fn stat_norm(a: &ErrSeries, b: &ErrSeries) -> Option<ErrStat> {
        let mut acc = Acc::default();
        let mut n_sig = 0usize;
        let mut in_sig = 0usize;
        for (p, q) in a.iter().zip(b) {
            if p.0 == q.0 {
                acc.add(p.1.hypot(q.1), None);
                if let (Some(sa), Some(sb)) = (p.2, q.2) {
                    n_sig += 1;
                    if p.1.abs() <= 3.0 * sa && q.1.abs() <= 3.0 * sb {
                        in_sig += 1;
                    }
                }
            }
        }
        // Horizontal: inside when both axes are inside their ±3σ.
        acc.stat().map(|mut s| {
            s.in_3sigma = (n_sig > 0).then(|| in_sig as f64 / n_sig as f64);
            s
        })
    }
}

/// Inputs of a report.
#[derive(Debug, Default)]
pub struct ReportInput {
    /// Navigation table.
    pub nav: NavTable,
    /// Name of the navigation file.
    pub nav_file: String,
    /// Replay input, if given.
    pub reference: Option<Reference>,
    /// Summary JSON, if given.
    pub summary: Option<serde_json::Value>,
    /// Problems found while reading (shown at the top of the report).
    pub problems: Vec<String>,
    /// Vibration metrics (`raw/vibration` of a recording), sensor clock.
    pub vibration: Vec<common::msg::VibrationMetrics>,
}

/// Read the summary JSON.
pub fn read_summary(text: &str, file: &str) -> Result<serde_json::Value, ReportError> {
    serde_json::from_str(text).map_err(|e| ReportError::Summary {
        file: file.into(),
        reason: format!("not valid JSON ({e}); line {}", e.line()),
    })
}

const C_EST: &str = "#1f77b4";
const C_REF: &str = "#d62728";
const C_GNSS_OUT: &str = "#ffbf66";
const C3: [&str; 3] = ["#1f77b4", "#2ca02c", "#9467bd"];

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        _ => "—".into(),
    }
}

/// Build the HTML report.
pub fn render(input: &ReportInput) -> String {
    let nav = &input.nav;
    let tus = nav.t_us();
    let refr = input.reference.as_ref();
    let t0 = refr
        .and_then(|r| r.t0_us)
        .map(|t| t as f64)
        .or_else(|| tus.first().copied())
        .unwrap_or(0.0);
    let ts: Vec<f64> = tus.iter().map(|t| (t - t0) / 1e6).collect();
    let label = refr.map_or("reference", |r| r.label());
    let label_cap = if label == "truth" {
        "Truth"
    } else {
        "Reference"
    };

    // Shading: GNSS gaps in the input and outages from the summary.
    let mut shades: Vec<Shade> = Vec::new();
    let mut outage_list: Vec<(f64, f64, &str)> = Vec::new();
    if let Some(r) = refr {
        for (a, b) in r.gnss_outages() {
            outage_list.push((
                (a as f64 - t0) / 1e6,
                (b as f64 - t0) / 1e6,
                "no GNSS fix in input",
            ));
        }
    }
    if let Some(outs) = input
        .summary
        .as_ref()
        .and_then(|s| s.get("outages"))
        .and_then(|o| o.as_array())
    {
        for o in outs {
            if let (Some(s), Some(d)) = (
                o.get("start_s").and_then(|v| v.as_f64()),
                o.get("duration_s").and_then(|v| v.as_f64()),
            ) {
                outage_list.push((s, s + d, "GNSS withheld (simulated outage)"));
            }
        }
    }
    for (a, b, _) in &outage_list {
        shades.push(Shade {
            x0: *a,
            x1: *b,
            color: C_GNSS_OUT.into(),
        });
    }
    // Markers: selection switches and re-initialisations.
    let mut markers = Vec::new();
    for (i, w) in nav.source.windows(2).enumerate() {
        if w[1] != w[0] {
            markers.push(Marker {
                x: ts[i + 1],
                label: format!("→ {}", w[1]),
            });
        }
    }
    let reinit = nav.col("reinit");
    for i in 1..reinit.len() {
        if let (Some(a), Some(b)) = (reinit[i - 1], reinit[i]) {
            if b > a {
                markers.push(Marker {
                    x: ts[i],
                    label: "reinit".into(),
                });
            }
        }
    }
    let status = nav.col("status");
    let decorate = |mut c: Chart| {
        c.shades = shades.clone();
        c.markers = markers.clone();
        c
    };
    let series = |name: &str, col: &str, color: &str| {
        let v = nav.col(col);
        Series::new(
            name,
            color,
            ts.iter()
                .zip(&v)
                .zip(&status)
                .map(|((t, x), st)| match (x, st) {
                    // Rows the estimator marks invalid are not drawn.
                    (Some(x), Some(s)) if *s >= 1.0 => (*t, *x),
                    (Some(x), None) => (*t, *x),
                    _ => (*t, f64::NAN),
                })
                .collect(),
        )
    };
    let mut charts: Vec<(String, Chart)> = Vec::new();

    // Track.
    let lat = nav.col("lat_deg");
    let lon = nav.col("lon_deg");
    let origin = refr
        .and_then(|r| r.rows.iter().find_map(|x| Some((x.lat_deg?, x.lon_deg?))))
        .or_else(|| {
            lat.iter().zip(&lon).find_map(|(a, b)| match (a, b) {
                (Some(a), Some(b)) if *a != 0.0 || *b != 0.0 => Some((*a, *b)),
                _ => None,
            })
        });
    if let Some((la0, lo0)) = origin {
        let k = la0.to_radians().cos();
        let to_ne = |la: f64, lo: f64| {
            (
                wrap180(lo - lo0).to_radians() * EARTH_R_M * k,
                (la - la0).to_radians() * EARTH_R_M,
            )
        };
        let mut est = Vec::new();
        for i in 0..nav.rows.len() {
            match (lat[i], lon[i], status[i]) {
                (Some(a), Some(b), Some(s)) if s >= 1.0 && (a != 0.0 || b != 0.0) => {
                    est.push(to_ne(a, b))
                }
                _ => est.push((f64::NAN, f64::NAN)),
            }
        }
        let mut c = Chart::new("Track", "east (m)", "north (m)");
        c.height = 520.0;
        c.width = 900.0;
        c.equal_aspect = true;
        if let Some(r) = refr {
            let pts: Vec<(f64, f64)> = r
                .rows
                .iter()
                .map(|x| match (x.lat_deg, x.lon_deg) {
                    (Some(a), Some(b)) => to_ne(a, b),
                    _ => (f64::NAN, f64::NAN),
                })
                .collect();
            c.series.push(Series::new(label, C_REF, pts).dashed());
        }
        c.series.push(Series::new("estimate", C_EST, est));
        charts.push(("Track".into(), c));
    }

    // Altitude.
    let mut c = decorate(Chart::new(
        "Height",
        "time (s)",
        "height above ellipsoid (m)",
    ));
    c.series.push(series("estimate", "h_m", C_EST));
    if let Some(r) = refr {
        c.series.push(
            Series::new(
                label,
                C_REF,
                r.rows
                    .iter()
                    .map(|x| ((x.t_us as f64 - t0) / 1e6, x.h_m.unwrap_or(f64::NAN)))
                    .collect(),
            )
            .dashed(),
        );
    }
    charts.push(("Height".into(), c));

    // Attitude.
    for (col, name) in [
        ("roll_deg", "Roll"),
        ("pitch_deg", "Pitch"),
        ("yaw_deg", "Yaw (true heading)"),
    ] {
        let mut c = decorate(Chart::new(name, "time (s)", "degrees"));
        c.height = 200.0;
        c.series.push(series("estimate", col, C_EST));
        if let Some(r) = refr {
            let f = |x: &Truth| match col {
                "roll_deg" => x.roll_deg,
                "pitch_deg" => x.pitch_deg,
                _ => x.yaw_deg.map(|y| y.rem_euclid(360.0)),
            };
            c.series.push(
                Series::new(
                    label,
                    C_REF,
                    r.rows
                        .iter()
                        .map(|x| ((x.t_us as f64 - t0) / 1e6, f(x).unwrap_or(f64::NAN)))
                        .collect(),
                )
                .dashed(),
            );
        }
        charts.push((name.into(), c));
    }

    // Speeds.
    let (vn, ve, vd) = (nav.col("vn"), nav.col("ve"), nav.col("vd"));
    let mut c = decorate(Chart::new("Speeds", "time (s)", "m/s"));
    c.series.push(Series::new(
        "ground speed",
        C3[0],
        ts.iter()
            .enumerate()
            .map(|(i, t)| match (vn[i], ve[i], status[i]) {
                (Some(a), Some(b), Some(s)) if s >= 1.0 => (*t, a.hypot(b)),
                _ => (*t, f64::NAN),
            })
            .collect(),
    ));
    c.series.push(Series::new(
        "climb rate (−vd)",
        C3[1],
        ts.iter()
            .zip(vd.iter().zip(&status))
            .map(|(t, (v, s))| match (v, s) {
                (Some(x), Some(s)) if *s >= 1.0 => (*t, -x),
                _ => (*t, f64::NAN),
            })
            .collect(),
    ));
    charts.push(("Speeds".into(), c));

    // Errors with ±3σ.
    let errors = refr.map(|r| compute_errors(nav, r, t0));
    if let Some(e) = &errors {
        let groups: [(&str, &str, &[ErrSeries; 3], [&str; 3]); 3] = [
            ("Position error", "m", &e.pos, ["north", "east", "down"]),
            ("Velocity error", "m/s", &e.vel, ["north", "east", "down"]),
            (
                "Attitude error",
                "degrees",
                &e.att,
                ["roll", "pitch", "yaw"],
            ),
        ];
        for (title, unit, ser, names) in groups {
            for k in 0..3 {
                if ser[k].is_empty() {
                    continue;
                }
                let mut c = decorate(Chart::new(
                    &format!("{title}, {} (estimate − {label})", names[k]),
                    "time (s)",
                    unit,
                ));
                c.height = 200.0;
                c.bands.push(Band {
                    name: "±3σ (filter)".into(),
                    color: C3[k].into(),
                    pts: ser[k]
                        .iter()
                        .map(|&(t, _, s)| match s {
                            Some(s) => (t, -3.0 * s, 3.0 * s),
                            None => (t, f64::NAN, f64::NAN),
                        })
                        .collect(),
                });
                c.series.push(Series::new(
                    "error",
                    C3[k],
                    ser[k].iter().map(|&(t, x, _)| (t, x)).collect(),
                ));
                charts.push((format!("{title} {}", names[k]), c));
            }
        }
    }

    // Test ratios: one chart per aiding source (drawn together they hide each other),
    // only for the sources the estimator reported.
    let colors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd"];
    for (i, (col, n)) in [
        ("tr_gnss_pos", "GNSS position"),
        ("tr_gnss_vel", "GNSS velocity"),
        ("tr_height", "height (baro)"),
        ("tr_heading", "heading"),
        ("tr_mag", "magnetometer"),
    ]
    .into_iter()
    .enumerate()
    {
        if !nav.col(col).iter().any(Option::is_some) {
            continue;
        }
        let mut c = decorate(Chart::new(
            &format!("Innovation test ratio, {n} (above 1 = rejected by the gate)"),
            "time (s)",
            "ratio",
        ));
        c.height = 170.0;
        c.series.push(series(n, col, colors[i]));
        c.hlines.push(1.0);
        charts.push((format!("Test ratio {n}"), c));
    }

    // Vibration (from a recording's raw/vibration).
    let vib = &input.vibration;
    if !vib.is_empty() {
        let tv: Vec<f64> = vib.iter().map(|v| (v.t_us as f64 - t0) / 1e6).collect();
        let per_axis =
            |title: &str, unit: &str, f: &dyn Fn(&common::msg::VibrationMetrics) -> [f64; 3]| {
                let mut c = decorate(Chart::new(title, "time (s)", unit));
                c.height = 220.0;
                for (k, axis) in ["x (forward)", "y (right)", "z (down)"].iter().enumerate() {
                    c.series.push(Series::new(
                        axis,
                        C3[k],
                        tv.iter().zip(vib).map(|(t, v)| (*t, f(v)[k])).collect(),
                    ));
                }
                c
            };
        charts.push((
            "Vibration accel".into(),
            per_axis(
                "Vibration: accelerometer RMS (high-passed), body axes",
                "m/s²",
                &|v| v.accel_rms_mps2,
            ),
        ));
        charts.push((
            "Vibration gyro".into(),
            per_axis(
                "Vibration: gyro RMS (high-passed), body axes",
                "rad/s",
                &|v| v.gyro_rms_rad_s,
            ),
        ));
        let mut c = decorate(Chart::new(
            "Vibration: peak |specific force| per window, and clipping events",
            "time (s)",
            "m/s² · count",
        ));
        c.height = 220.0;
        c.series.push(Series::new(
            "peak |f| (m/s²)",
            C3[0],
            tv.iter()
                .zip(vib)
                .map(|(t, v)| (*t, v.accel_peak_mps2))
                .collect(),
        ));
        c.series.push(Series::new(
            "accel clips (count)",
            C3[1],
            tv.iter()
                .zip(vib)
                .map(|(t, v)| (*t, f64::from(v.accel_clip_count)))
                .collect(),
        ));
        c.series.push(Series::new(
            "gyro clips (count)",
            C3[2],
            tv.iter()
                .zip(vib)
                .map(|(t, v)| (*t, f64::from(v.gyro_clip_count)))
                .collect(),
        ));
        charts.push(("Vibration peak".into(), c));
    }

    // --- HTML ---
    let mut h = String::new();
    let title = format!("Flight report — {}", input.nav_file);
    let _ = write!(
        h,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>\
body{{font-family:sans-serif;margin:20px auto;max-width:960px;color:#222}}\
table{{border-collapse:collapse;margin:8px 0 16px}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}\
th{{background:#f0f0f0}}td:first-child,th:first-child{{text-align:left}}\
table.kv td{{text-align:left}}.warn{{background:#fff3cd;border:1px solid #e0b000;padding:8px;margin:8px 0}}\
.note{{color:#555;font-size:90%}}figure{{margin:10px 0}}\
.sw{{display:inline-block;width:14px;height:10px;background:{C_GNSS_OUT};opacity:.6}}\
</style></head><body><h1>{}</h1>",
        esc(&title),
        esc(&title)
    );
    for p in &input.problems {
        let _ = write!(
            h,
            "<div class=\"warn\"><b>Input problem:</b> {} — the report uses everything read before it.</div>",
            esc(p)
        );
    }
    // Summary table.
    let dur = match (ts.first(), ts.last()) {
        (Some(a), Some(b)) => b - a,
        _ => 0.0,
    };
    let _ = write!(h, "<h2>Summary</h2><table class=\"kv\">");
    let mut kv = |k: &str, v: String| {
        let _ = write!(h, "<tr><td>{}</td><td>{}</td></tr>", esc(k), esc(&v));
    };
    if let Some(v) = input
        .summary
        .as_ref()
        .and_then(|s| s.get("variant"))
        .and_then(|v| v.as_str())
    {
        kv("estimator variant", v.into());
    }
    kv("navigation rows", nav.rows.len().to_string());
    kv("duration of the solution", format!("{dur:.1} s"));
    let n_status = |s: f64| status.iter().filter(|x| **x == Some(s)).count();
    if !nav.rows.is_empty() {
        let pct = |n: usize| 100.0 * n as f64 / nav.rows.len() as f64;
        kv(
            "status valid / degraded / aligning / invalid",
            format!(
                "{:.1} % / {:.1} % / {:.1} % / {:.1} %",
                pct(n_status(3.0)),
                pct(n_status(2.0)),
                pct(n_status(1.0)),
                pct(n_status(0.0))
            ),
        );
    }
    match refr {
        Some(r) => kv(
            &format!("{label} rows"),
            format!(
                "{} — {}",
                r.rows.len(),
                r.description
                    .clone()
                    .unwrap_or_else(|| "no description".into())
            ),
        ),
        None => kv("reference", "none (no --replay input given)".into()),
    }
    kv(
        "GNSS outages shaded",
        if outage_list.is_empty() {
            "none".into()
        } else {
            outage_list
                .iter()
                .map(|(a, b, w)| format!("{a:.1}–{b:.1} s ({w})"))
                .collect::<Vec<_>>()
                .join("; ")
        },
    );
    let switches = markers.iter().filter(|m| m.label.starts_with('→')).count();
    if !nav.source.is_empty() {
        kv("selection switches", switches.to_string());
    }
    if let Some(t) = input
        .summary
        .as_ref()
        .and_then(|s| s.get("time_to_aligned_s"))
        .and_then(|v| v.as_f64())
    {
        kv("heading aligned after", format!("{t:.1} s"));
    }
    // Test ratios: how often each aiding source was at or beyond its gate.
    for (col, n) in [
        ("tr_gnss_pos", "GNSS position"),
        ("tr_gnss_vel", "GNSS velocity"),
        ("tr_height", "height"),
        ("tr_heading", "heading"),
        ("tr_mag", "magnetometer"),
    ] {
        let v: Vec<f64> = nav.col(col).into_iter().flatten().collect();
        if !v.is_empty() {
            let over = v.iter().filter(|x| **x > 1.0).count();
            let max = v.iter().copied().fold(0.0, f64::max);
            kv(
                &format!("test ratio {n}"),
                format!(
                    "max {max:.2}, above 1 (rejected) in {:.1} % of {} epochs",
                    100.0 * over as f64 / v.len() as f64,
                    v.len()
                ),
            );
        }
    }
    if !input.vibration.is_empty() {
        let vib = &input.vibration;
        let max_rms = vib
            .iter()
            .map(|v| v.accel_rms_mps2.iter().copied().fold(0.0, f64::max))
            .fold(0.0, f64::max);
        let peak = vib.iter().map(|v| v.accel_peak_mps2).fold(0.0, f64::max);
        let last = vib[vib.len() - 1];
        kv(
            "vibration (recording)",
            format!(
                "{} windows; accel RMS max {max_rms:.2} m/s², peak |f| {peak:.1} m/s²; clipping events accel {} / gyro {}",
                vib.len(),
                last.accel_clip_count,
                last.gyro_clip_count
            ),
        );
    }
    h.push_str("</table>");
    if let Some(e) = &errors {
        let _ = write!(
            h,
            "<h2>Errors against the {label}</h2><p class=\"note\">Computed by this report at every {label} row (estimate at most 50 ms older, invalid status skipped). ±3σ: fraction of epochs where the error is inside the filter's own 3σ.</p>\
<table><tr><th>quantity</th><th>epochs</th><th>RMS</th><th>max</th><th>inside ±3σ</th></tr>"
        );
        let rows: Vec<(&str, Option<ErrStat>)> = vec![
            (
                "horizontal position (m)",
                Errors::stat_norm(&e.pos[0], &e.pos[1]),
            ),
            ("down position (m)", Errors::stat(&e.pos[2])),
            ("velocity north (m/s)", Errors::stat(&e.vel[0])),
            ("velocity east (m/s)", Errors::stat(&e.vel[1])),
            ("velocity down (m/s)", Errors::stat(&e.vel[2])),
            ("roll (°)", Errors::stat(&e.att[0])),
            ("pitch (°)", Errors::stat(&e.att[1])),
            ("yaw (°)", Errors::stat(&e.att[2])),
        ];
        for (n, s) in rows {
            match s {
                Some(s) => {
                    let _ = write!(
                        h,
                        "<tr><td>{n}</td><td>{}</td><td>{:.3}</td><td>{:.3}</td><td>{}</td></tr>",
                        s.n,
                        s.rms,
                        s.max,
                        s.in_3sigma
                            .map_or("—".into(), |f| format!("{:.1} %", 100.0 * f))
                    );
                }
                None => {
                    let _ = write!(
                        h,
                        "<tr><td>{n}</td><td>0</td><td>—</td><td>—</td><td>—</td></tr>"
                    );
                }
            }
        }
        h.push_str("</table>");
    }
    if let Some(s) = &input.summary {
        if let Some(errs) = s.get("errors").and_then(|e| e.as_object()) {
            let lab = s
                .get("reference_label")
                .and_then(|v| v.as_str())
                .unwrap_or(label);
            let _ = write!(
                h,
                "<h2>Replay summary (ekf-worker) against the {}</h2><table><tr><th>quantity</th><th>epochs</th><th>RMS</th><th>max</th><th>inside ±3σ</th></tr>",
                esc(lab)
            );
            let cont = s.get("containment_3sigma");
            let ckeys = [
                ("horizontal_position_m", "horizontal_position"),
                ("vertical_position_m", "vertical_position"),
                ("velocity_mps", "velocity"),
                ("roll_deg", "roll"),
                ("pitch_deg", "pitch"),
                ("yaw_deg", "yaw"),
            ];
            for (k, v) in errs {
                let ck = ckeys.iter().find(|c| c.0 == k).map(|c| c.1);
                let c = ck.and_then(|ck| cont.and_then(|c| c.get(ck)).and_then(|x| x.as_f64()));
                let g = |f: &str| v.get(f).and_then(|x| x.as_f64());
                let _ = write!(
                    h,
                    "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                    esc(k),
                    fmt_opt(g("n"), 0),
                    fmt_opt(g("rms"), 3),
                    fmt_opt(g("max"), 3),
                    c.map_or("—".into(), |f| format!("{:.1} %", 100.0 * f))
                );
            }
            h.push_str("</table>");
        }
        if let Some(outs) = s.get("outages").and_then(|o| o.as_array()) {
            if !outs.is_empty() {
                h.push_str("<h3>GNSS outages (summary)</h3><table><tr><th>start (s)</th><th>duration (s)</th><th>horizontal error at end (m)</th><th>vertical error at end (m)</th><th>max horizontal (m)</th></tr>");
                for o in outs {
                    let g = |f: &str| o.get(f).and_then(|x| x.as_f64());
                    let _ = write!(
                        h,
                        "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                        fmt_opt(g("start_s"), 1),
                        fmt_opt(g("duration_s"), 1),
                        fmt_opt(g("horizontal_error_end_m"), 2),
                        fmt_opt(g("vertical_error_end_m"), 2),
                        fmt_opt(g("max_horizontal_m"), 2)
                    );
                }
                h.push_str("</table>");
            }
        }
    }
    let _ = write!(
        h,
        "<p class=\"note\"><span class=\"sw\"></span> shaded: GNSS outage. Purple lines: selection switches / re-initialisations. Dashed red: {label}. Time is seconds from the first record of the {}.</p>",
        if refr.is_some() { "replay input" } else { "navigation file" }
    );
    let _ = write!(h, "<h2>Plots</h2>");
    for (_, c) in &charts {
        h.push_str("<figure>");
        h.push_str(&c.render());
        h.push_str("</figure>");
    }
    let _ = write!(
        h,
        "<p class=\"note\">{label_cap} rows: {}.</p></body></html>",
        esc(&refr
            .and_then(|r| r.description.clone())
            .unwrap_or_else(|| "none".into()))
    );
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    const HDR: &str = "t_us,lat_deg,lon_deg,h_m,vn,ve,vd,roll_deg,pitch_deg,yaw_deg,sd_pn,sd_pe,sd_pd,sd_vn,sd_ve,sd_vd,sd_roll_deg,sd_pitch_deg,sd_yaw_deg,tr_gnss_pos,status,reinit";

    fn nav_line(t: u64, lat: f64) -> String {
        format!("{t},{lat},14,300,1,0,0,1,2,90,1,1,2,0.1,0.1,0.1,0.5,0.5,2,0.3,3,0")
    }

    #[test]
    fn truncated_nav_keeps_rows_before_the_break() {
        let mut s = format!("{HDR}\n");
        for i in 0..5 {
            s.push_str(&nav_line(i * 100_000, 50.0));
            s.push('\n');
        }
        s.push_str("600000,50.0,14,30"); // truncated line 7
        let (t, e) = NavTable::read(s.as_bytes(), "nav.csv");
        assert_eq!(t.rows.len(), 5);
        let e = e.expect("error");
        let msg = e.to_string();
        assert!(msg.contains("nav.csv: line 7"), "{msg}");
        assert!(matches!(e, ReportError::Line { line: 7, .. }));
        let (_, e) = NavTable::read("x,y\n".as_bytes(), "n");
        assert!(e.unwrap().to_string().contains("line 1"));
        let bad = format!("{HDR}\n{}\n{}\n", nav_line(0, 50.0), nav_line(1, f64::NAN));
        let (t, e) = NavTable::read(bad.as_bytes(), "n");
        assert_eq!(t.rows.len(), 1);
        assert!(e.unwrap().to_string().contains("line 3: column `lat_deg`"));
    }

    fn replay_text(truth_meta: &str, n: u64, truncate: bool) -> String {
        let mut s = format!("# uavnav-replay v1\n# truth: {truth_meta}\n");
        for i in 0..n {
            let t = i * 100_000;
            // GNSS every 0.2 s except between 2 s and 5 s.
            if i % 2 == 0 && !(20..50).contains(&i) {
                s.push_str(&format!("{t},gnss,3,9,50.0,14.0,300,1,0,0,1,2,0.2\n"));
            }
            s.push_str(&format!("{t},truth,50.00001,14.0,301,1.5,0,0,1.2,2.1,91\n"));
        }
        if truncate {
            s.push_str("9999999999,gnss,3,9,50.0");
        }
        s
    }

    #[test]
    fn reference_label_outages_and_truncation() {
        let (r, e) = Reference::read(
            replay_text("simulator ground truth", 80, false).as_bytes(),
            "in.csv",
        );
        assert!(e.is_none());
        assert_eq!(r.label(), "truth");
        assert_eq!(r.rows.len(), 80);
        let o = r.gnss_outages();
        assert_eq!(o, vec![(1_800_000, 5_000_000)]);
        let (r, e) = Reference::read(
            replay_text("PX4 onboard estimate (not ground truth)", 30, true).as_bytes(),
            "in.csv",
        );
        assert_eq!(r.label(), "reference");
        assert_eq!(r.rows.len(), 30);
        let msg = e.unwrap().to_string();
        assert!(msg.starts_with("in.csv: line "), "{msg}");
        assert_eq!(reference_label(None), "reference");
    }

    #[test]
    fn errors_against_reference() {
        let mut s = format!("{HDR}\n");
        for i in 0..80u64 {
            s.push_str(&nav_line(i * 100_000, 50.0));
            s.push('\n');
        }
        let (nav, _) = NavTable::read(s.as_bytes(), "n");
        let (r, _) = Reference::read(
            replay_text("simulator ground truth", 80, false).as_bytes(),
            "r",
        );
        let e = compute_errors(&nav, &r, 0.0);
        assert_eq!(e.pos[0].len(), 80);
        // 1e-5 degree of latitude south of the reference: about −1.11 m north error.
        assert!((e.pos[0][0].1 + 1.113).abs() < 0.01, "{}", e.pos[0][0].1);
        // down error: estimate 300 m, reference 301 m → estimate is 1 m lower → +1 m down.
        assert!((e.pos[2][0].1 - 1.0).abs() < 1e-9);
        assert!((e.vel[0][0].1 + 0.5).abs() < 1e-9);
        assert!((e.att[2][0].1 + 1.0).abs() < 1e-9);
        let st = Errors::stat(&e.pos[2]).unwrap();
        assert_eq!(st.in_3sigma, Some(1.0));
        assert!((st.rms - 1.0).abs() < 1e-9);
        assert!((wrap180(359.0 - 1.0) + 2.0).abs() < 1e-12);
        let hz = Errors::stat_norm(&e.pos[0], &e.pos[1]).unwrap();
        assert_eq!(hz.in_3sigma, Some(1.0));
        // With a flags column, yaw is scored only once heading/alignment is flagged.
        let mut s = format!("{HDR},flags\n");
        for i in 0..80u64 {
            let f = if i < 30 { 1 | 4 | 8 | 16 } else { 63 };
            s.push_str(&format!("{},{f}\n", nav_line(i * 100_000, 50.0)));
        }
        let (nav, _) = NavTable::read(s.as_bytes(), "n");
        let e = compute_errors(&nav, &r, 0.0);
        assert_eq!((e.att[0].len(), e.att[2].len()), (80, 50));
    }

    #[test]
    fn html_is_self_contained_and_names_the_reference() {
        let mut s = format!("{HDR},source\n");
        for i in 0..80u64 {
            let src = if i < 40 { "thesis" } else { "eskf" };
            s.push_str(&format!("{},{src}\n", nav_line(i * 100_000, 50.0)));
        }
        let (nav, e) = NavTable::read(s.as_bytes(), "nav.csv");
        assert!(e.is_none());
        let (r, _) = Reference::read(
            replay_text("PX4 onboard estimate (not ground truth)", 80, false).as_bytes(),
            "r",
        );
        let html = render(&ReportInput {
            nav,
            nav_file: "nav.csv".into(),
            reference: Some(r),
            summary: None,
            problems: vec!["r: line 99: broken".into()],
            vibration: (0..5u64)
                .map(|i| common::msg::VibrationMetrics {
                    t_us: i * 100_000,
                    accel_rms_mps2: [0.5, 0.25 * i as f64, 1.75],
                    gyro_rms_rad_s: [0.01, 0.02, 0.03],
                    accel_peak_mps2: 14.5,
                    accel_clip_count: 2,
                    gyro_clip_count: 0,
                })
                .collect(),
        });
        assert!(html.contains("Vibration: accelerometer RMS (high-passed), body axes"));
        assert!(html.contains("Vibration: gyro RMS"));
        assert!(html.contains(
            "5 windows; accel RMS max 1.75 m/s², peak |f| 14.5 m/s²; clipping events accel 2 / gyro 0"
        ));
        assert!(html.contains("test ratio GNSS position"));
        assert!(html.contains("estimate − reference"));
        assert!(!html.contains("estimate − truth"));
        assert!(html.contains("→ eskf"));
        assert!(html.contains("line 99"));
        assert!(html.contains("selection switches</td><td>1<"));
        assert!(!html.contains("<script"));
        assert!(
            !html.contains("http://")
                || !html
                    .replace("http://www.w3.org/2000/svg", "")
                    .contains("http://")
        );
        assert!(!html.contains("https://"));
        assert!(!html.contains("NaN"));
    }
}
