//! The estimator selection policy shared by every consumer of navigation data.
//!
//! Modelled on PX4's EKF2 selector (`src/modules/ekf2/EKF2Selector.cpp`, PX4-Autopilot
//! v1.14): each estimator instance gets a *combined test ratio* from its innovation test
//! ratios, instances are compared by a *relative test ratio* that accumulates the difference
//! to the selected instance (clamped to ±[`SelectConfig::score_limit`]) and a switch to a
//! healthy alternative happens when that sum drops below −[`SelectConfig::switch_threshold`];
//! an unhealthy selected instance is replaced immediately.
//!
//! Differences from PX4, because here estimators are separate processes on a network:
//! - health also comes from the process: its liveliness token ([`Selector::on_liveliness`]),
//!   its heartbeat ([`Selector::on_heartbeat`], timeout [`SelectConfig::heartbeat_timeout_us`],
//!   at most 100 ms) and the age of its last solution ([`SelectConfig::nav_timeout_us`]);
//! - the solution status ([`SolutionStatus`]) ranks candidates first: `Valid` beats
//!   `Degraded` beats `Aligning`; `Invalid` is never selected unless nothing else exists;
//! - the candidates need not be the same filter: PX4 compares identical EKF2 instances,
//!   whose test ratios are comparable, but here a `thesis` filter with its larger process
//!   noise shows smaller test ratios than an `eskf` that is more accurate. Within one
//!   status, a candidate of a more trusted variant ([`SelectConfig::variant_order`]) is
//!   preferred (after [`SelectConfig::better_status_hold_us`], like a better status), and
//!   a less trusted one takes over on test ratios only while the selected one fails its
//!   own gates (combined test ratio ≥ [`SelectConfig::failing_ratio`]); between
//!   candidates of the same variant PX4's comparison applies unchanged;
//! - an operator can force a candidate ([`Selector::set_manual`]); while the forced
//!   candidate is unusable the automatic choice is used and the override stays pending;
//! - the output stream keeps its own reset counters: at each switch the attitude,
//!   velocity and position counters of [`SelectedNav::nav`] step by one (like PX4's
//!   `estimator_selector` bumps the `*_reset_counter` fields of its output), and resets of
//!   the source are passed through as increments, so a consumer sees a single stream
//!   whose counters only ever grow.
//!
//! The policy is pure and deterministic: every method takes the current time `now_us`
//! (any monotonic clock, microseconds) and nothing reads a clock, so tests drive it with a
//! fake clock.
//!
//! Typical use (the `ekf-worker select` process, a CAN gateway or a console):
//! feed every `nav/<id>`, `health/<id>` and `alive/<id>` event in, call [`Selector::tick`]
//! every few milliseconds — or exactly at [`Selector::next_deadline`], which wakes a
//! process far less often and switches on the microsecond the policy allows — and publish
//! or use each [`SelectedNav`] that comes back.

use std::collections::BTreeMap;
use std::string::{String, ToString};
use std::vec::Vec;

use serde::Serialize;

use crate::msg::{
    HealthState, Heartbeat, NavState, NodeRole, ResetCounters, SelectReason, SelectedNav,
    SolutionStatus, TestRatios, Validate,
};

/// Tuning of the selection policy. All times in microseconds.
#[derive(Debug, Clone, PartialEq)]
pub struct SelectConfig {
    /// A candidate whose last solution is older than this is timed out.
    pub nav_timeout_us: u64,
    /// A candidate whose last heartbeat is older than this is timed out (≤ 100 ms).
    pub heartbeat_timeout_us: u64,
    /// If true a candidate must have sent a heartbeat to be usable.
    pub require_heartbeat: bool,
    /// Period of the relative-test-ratio accumulation (PX4 runs it at each status update,
    /// about 10 Hz here for determinism independent of message rates).
    pub eval_period_us: u64,
    /// Minimum improvement of the combined test ratio that counts (PX4 `EKF2_SEL_ERR_RED`).
    pub min_error_reduction: f32,
    /// Clamp of the accumulated relative test ratio (PX4 `_rel_err_score_lim`).
    pub score_limit: f32,
    /// Switch when the accumulated relative test ratio is below minus this (PX4
    /// `_rel_err_thresh`).
    pub switch_threshold: f32,
    /// A candidate of a better solution status must stay better this long before a switch.
    pub better_status_hold_us: u64,
    /// No switch for "better" reasons within this time of the previous switch.
    pub min_dwell_us: u64,
    /// A solution jumping back in time by more than this is a restart, not a stale message.
    pub time_restart_us: u64,
    /// Maximum number of candidates tracked (ids beyond it are ignored).
    pub max_candidates: usize,
    /// Estimator variants, most trusted first; variants not listed come after them, in
    /// equal rank. Empty: every variant ranks equally (PX4's behaviour).
    pub variant_order: Vec<String>,
    /// A selected candidate whose combined test ratio is at least this is failing its
    /// gates, and a less trusted variant may then replace it on test ratios.
    pub failing_ratio: f32,
}

/// The default trust order of the variants: the error-state filter, PX4's EKF2, the
/// thesis' 13-state EKF (its accuracy is the lowest of the three, `ekf-worker/EQUATIONS.md`
/// §12).
pub const DEFAULT_VARIANT_ORDER: [&str; 3] = ["eskf", "px4", "thesis"];

impl Default for SelectConfig {
    fn default() -> Self {
        Self {
            nav_timeout_us: 60_000,
            heartbeat_timeout_us: 100_000,
            require_heartbeat: true,
            eval_period_us: 100_000,
            min_error_reduction: 0.2,
            score_limit: 1.0,
            switch_threshold: 0.5,
            better_status_hold_us: 500_000,
            min_dwell_us: 1_000_000,
            time_restart_us: 1_000_000,
            max_candidates: 32,
            variant_order: DEFAULT_VARIANT_ORDER
                .iter()
                .map(|v| v.to_string())
                .collect(),
            failing_ratio: 1.0,
        }
    }
}

impl SelectConfig {
    /// Trust rank of a variant (0 = most trusted).
    pub fn variant_rank(&self, variant: &str) -> usize {
        self.variant_order
            .iter()
            .position(|v| v == variant)
            .unwrap_or(self.variant_order.len())
    }
}

/// Errors of the selector's operator interface.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SelectError {
    /// No candidate with that id has been seen.
    #[error("no estimator `{0}` is known to the selector")]
    Unknown(String),
}

/// What the selector knows of a candidate's process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Liveliness {
    /// No liveliness information yet (treated as alive).
    Unknown,
    /// Token present.
    Alive,
    /// Token withdrawn: the process died or left.
    Lost,
}

/// Why a candidate is not usable, or that it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Usability {
    /// Usable; ranked by status and test ratios.
    Usable,
    /// No solution received yet.
    NoData,
    /// Liveliness token withdrawn.
    Lost,
    /// Solution stream older than the timeout.
    NavTimeout,
    /// Heartbeat older than the timeout, or never received when required.
    HeartbeatTimeout,
    /// Solution status `Invalid`, a solution that fails validation, or heartbeat `Failed`.
    Invalid,
}

impl Usability {
    fn reason(self) -> SelectReason {
        match self {
            Usability::Lost => SelectReason::SourceLost,
            Usability::NavTimeout | Usability::HeartbeatTimeout | Usability::NoData => {
                SelectReason::SourceTimeout
            }
            Usability::Invalid | Usability::Usable => SelectReason::SourceInvalid,
        }
    }
}

#[derive(Debug, Clone)]
struct Candidate {
    last: Option<NavState>,
    last_nav_us: u64,
    last_hb_us: Option<u64>,
    hb_state: HealthState,
    alive: Liveliness,
    nav_valid: bool,
    /// PX4 "relative test ratio" against the selected candidate.
    score: f32,
    better_since_us: Option<u64>,
}

impl Candidate {
    fn new() -> Self {
        Self {
            last: None,
            last_nav_us: 0,
            last_hb_us: None,
            hb_state: HealthState::Starting,
            alive: Liveliness::Unknown,
            nav_valid: false,
            score: 0.0,
            better_since_us: None,
        }
    }

    fn usability(&self, now_us: u64, cfg: &SelectConfig) -> Usability {
        if self.alive == Liveliness::Lost {
            return Usability::Lost;
        }
        let Some(nav) = &self.last else {
            return Usability::NoData;
        };
        if now_us.saturating_sub(self.last_nav_us) > cfg.nav_timeout_us {
            return Usability::NavTimeout;
        }
        match self.last_hb_us {
            Some(t) if now_us.saturating_sub(t) > cfg.heartbeat_timeout_us => {
                return Usability::HeartbeatTimeout
            }
            None if cfg.require_heartbeat => return Usability::HeartbeatTimeout,
            _ => {}
        }
        if !self.nav_valid || nav.status == SolutionStatus::Invalid {
            return Usability::Invalid;
        }
        if self.hb_state == HealthState::Failed {
            return Usability::Invalid;
        }
        Usability::Usable
    }

    fn class(&self) -> u8 {
        self.last.as_ref().map_or(0, |n| n.status as u8)
    }

    fn rank(&self, cfg: &SelectConfig) -> usize {
        self.last
            .as_ref()
            .map_or(usize::MAX, |n| cfg.variant_rank(n.variant.as_str()))
    }

    /// Order of preference, best first when sorted ascending: status (better first),
    /// variant trust, combined test ratio (smaller first).
    fn preference(&self, cfg: &SelectConfig) -> (std::cmp::Reverse<u8>, usize, f32) {
        (
            std::cmp::Reverse(self.class()),
            self.rank(cfg),
            self.combined_ratio(),
        )
    }

    fn combined_ratio(&self) -> f32 {
        self.last
            .as_ref()
            .map_or(f32::INFINITY, |n| combined_test_ratio(&n.test_ratios))
    }
}

/// Compare two [`Candidate::preference`] keys (`Less`: `a` is preferred).
fn cmp_preference(
    a: &(std::cmp::Reverse<u8>, usize, f32),
    b: &(std::cmp::Reverse<u8>, usize, f32),
) -> std::cmp::Ordering {
    a.0.cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.total_cmp(&b.2))
}

/// PX4's combined test ratio: `max(0.5·(vel + pos), max(mag, height))`
/// (`EKF2Selector::updateErrorScores`). Absent ratios count as 0; the heading ratio
/// stands in for the magnetometer when the magnetometer ratio is absent.
pub fn combined_test_ratio(r: &TestRatios) -> f32 {
    let z = |x: Option<f32>| x.filter(|v| v.is_finite()).unwrap_or(0.0);
    let mag = r.mag.or(r.heading);
    f32::max(
        0.5 * (z(r.gnss_vel) + z(r.gnss_pos)),
        f32::max(z(mag), z(r.height)),
    )
}

/// A change of the selected candidate.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Switch {
    /// Previous source (none at the first selection).
    pub from: Option<String>,
    /// New source.
    pub to: String,
    /// Why.
    pub reason: SelectReason,
    /// Time of the switch, µs.
    pub at_us: u64,
}

/// A candidate as seen by the selector (for status displays and `estimators` commands).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateStatus {
    /// Estimator id.
    pub id: String,
    /// Variant, if a solution was received.
    pub variant: Option<String>,
    /// Whether it is the selected one.
    pub selected: bool,
    /// Usability now.
    pub usability: Usability,
    /// Liveliness.
    pub liveliness: Liveliness,
    /// Last solution status.
    pub status: Option<SolutionStatus>,
    /// Combined test ratio of the last solution.
    pub combined_test_ratio: Option<f32>,
    /// Accumulated relative test ratio against the selected candidate.
    pub relative_test_ratio: f32,
    /// Age of the last solution, µs (none if never received).
    pub nav_age_us: Option<u64>,
    /// Age of the last heartbeat, µs (none if never received).
    pub heartbeat_age_us: Option<u64>,
}

/// The selector state machine.
#[derive(Debug, Clone)]
pub struct Selector {
    cfg: SelectConfig,
    cands: BTreeMap<String, Candidate>,
    selected: Option<String>,
    manual: Option<String>,
    switches: u32,
    reason: SelectReason,
    last_switch_us: Option<u64>,
    last_eval_us: Option<u64>,
    last_out_t_us: Option<u64>,
    /// Output reset counters.
    out_resets: ResetCounters,
    /// Source counters seen at the last forwarded sample of the selected source.
    src_resets: Option<ResetCounters>,
    history: Vec<Switch>,
    /// Liveliness tokens seen for ids that are not candidates (yet).
    tokens: std::collections::BTreeSet<String>,
    /// Incremented by every change of the selection (so an evaluation can tell whether
    /// it changed without keeping a copy of the selected id).
    generation: u64,
}

const HISTORY_LEN: usize = 64;

impl Selector {
    /// A selector with the given tuning.
    pub fn new(cfg: SelectConfig) -> Self {
        Self {
            cfg,
            cands: BTreeMap::new(),
            selected: None,
            manual: None,
            switches: 0,
            reason: SelectReason::Initial,
            last_switch_us: None,
            last_eval_us: None,
            last_out_t_us: None,
            out_resets: ResetCounters::default(),
            src_resets: None,
            history: Vec::new(),
            tokens: Default::default(),
            generation: 0,
        }
    }

    /// The tuning in use.
    pub fn config(&self) -> &SelectConfig {
        &self.cfg
    }

    /// Id of the selected candidate.
    pub fn selected(&self) -> Option<&str> {
        self.selected.as_deref()
    }

    /// Number of switches so far (the first selection is not a switch).
    pub fn switches(&self) -> u32 {
        self.switches
    }

    /// The manual override, if any.
    pub fn manual(&self) -> Option<&str> {
        self.manual.as_deref()
    }

    /// The most recent switches, oldest first (at most 64).
    pub fn history(&self) -> &[Switch] {
        &self.history
    }

    fn slot(&mut self, id: &str, create: bool) -> Option<&mut Candidate> {
        if !self.cands.contains_key(id) {
            if !create {
                return None;
            }
            if self.cands.len() >= self.cfg.max_candidates
                || crate::keys::validate_name(id).is_err()
            {
                return None;
            }
            let mut c = Candidate::new();
            if self.tokens.remove(id) {
                c.alive = Liveliness::Alive;
            }
            self.cands.insert(id.to_string(), c);
        }
        self.cands.get_mut(id)
    }

    /// A solution arrived from `nav.estimator_id`. Returns the sample to publish on the
    /// selected stream, if any (this one if it comes from the selected source, or the new
    /// source's latest after a switch).
    pub fn on_nav(&mut self, now_us: u64, nav: &NavState) -> Option<SelectedNav> {
        let id = nav.estimator_id.as_str();
        let valid = nav.validate().is_ok();
        let c = self.slot(id, true)?;
        c.last = Some(nav.clone());
        c.last_nav_us = now_us;
        c.nav_valid = valid;
        let switched = self.evaluate(now_us);
        if self.selected.as_deref() == Some(id) {
            self.forward(nav)
        } else if switched {
            self.forward_latest()
        } else {
            None
        }
    }

    /// A heartbeat arrived (its `node` is the estimator id). Heartbeats of nodes that are
    /// not estimator workers are ignored unless that id already sent a solution.
    pub fn on_heartbeat(&mut self, now_us: u64, hb: &Heartbeat) -> Option<SelectedNav> {
        let c = self.slot(hb.node.as_str(), hb.role == NodeRole::EkfWorker)?;
        c.last_hb_us = Some(now_us);
        c.hb_state = hb.state;
        if self.evaluate(now_us) {
            self.forward_latest()
        } else {
            None
        }
    }

    /// The liveliness token of `id` appeared (`alive`) or disappeared. Tokens of ids that
    /// never sent a solution or an estimator heartbeat are ignored (other nodes share the
    /// `alive/*` space).
    pub fn on_liveliness(&mut self, now_us: u64, id: &str, alive: bool) -> Option<SelectedNav> {
        if !self.cands.contains_key(id) {
            // Remember tokens of nodes that may become candidates (bounded).
            if alive {
                if self.tokens.len() < 4 * self.cfg.max_candidates {
                    self.tokens.insert(id.to_string());
                }
            } else {
                self.tokens.remove(id);
            }
            return None;
        }
        let c = self.slot(id, false)?;
        if alive {
            // A token coming back means a new process: forget the old one's data so it
            // rejoins only with fresh solutions and heartbeats.
            if c.alive == Liveliness::Lost {
                *c = Candidate::new();
            }
            c.alive = Liveliness::Alive;
        } else {
            c.alive = Liveliness::Lost;
        }
        if self.evaluate(now_us) {
            self.forward_latest()
        } else {
            None
        }
    }

    /// Periodic evaluation (timeouts, hysteresis). Call every few milliseconds, or at
    /// [`Selector::next_deadline`].
    pub fn tick(&mut self, now_us: u64) -> Option<SelectedNav> {
        if self.evaluate(now_us) {
            self.forward_latest()
        } else {
            None
        }
    }

    /// The earliest time from `now_us` on at which [`Selector::tick`] could change
    /// anything if no input arrives before it: a candidate's solution or heartbeat timing
    /// out (always after `now_us`), or the next comparison of test ratios (hold and dwell
    /// times only act at comparisons; `now_us` itself when an input has just made one due).
    /// `None`: only an input can change the selection. Ticking exactly at these instants
    /// gives the same selections and output as ticking at every microsecond, so a caller
    /// can sleep until then instead of polling.
    pub fn next_deadline(&self, now_us: u64) -> Option<u64> {
        let cfg = &self.cfg;
        let timeouts = self
            .cands
            .values()
            .flat_map(|c| {
                let nav = c.last.as_ref().map(|_| {
                    c.last_nav_us
                        .saturating_add(cfg.nav_timeout_us)
                        .saturating_add(1)
                });
                let hb = c
                    .last_hb_us
                    .map(|t| t.saturating_add(cfg.heartbeat_timeout_us).saturating_add(1));
                [nav, hb]
            })
            .flatten();
        // A comparison already due (an input switched the selection this very
        // microsecond) is due now; after a tick it is one period away again.
        let compare = self.compare_pending(now_us).then(|| {
            self.last_eval_us
                .map_or(0, |t| t.saturating_add(cfg.eval_period_us.max(1)))
                .max(now_us)
        });
        timeouts.filter(|t| *t > now_us).chain(compare).min()
    }

    /// Whether an evaluation at `now_us` would reach the test-ratio comparison (which
    /// then runs if it is due): no usable manual choice, and the selected candidate usable.
    fn compare_pending(&self, now_us: u64) -> bool {
        let usable = |id: &String| {
            self.cands
                .get(id)
                .is_some_and(|c| c.usability(now_us, &self.cfg) == Usability::Usable)
        };
        !self.manual.as_ref().is_some_and(usable) && self.selected.as_ref().is_some_and(usable)
    }

    /// Force `id` (or return to automatic selection with `None`). The switch, if the
    /// candidate is usable, happens at once; its next solution is returned by
    /// [`Selector::on_nav`]; the latest one is returned here.
    pub fn set_manual(
        &mut self,
        now_us: u64,
        id: Option<&str>,
    ) -> Result<Option<SelectedNav>, SelectError> {
        if let Some(id) = id {
            if !self.cands.contains_key(id) {
                return Err(SelectError::Unknown(id.to_string()));
            }
        }
        self.manual = id.map(str::to_string);
        Ok(if self.evaluate(now_us) {
            self.forward_latest()
        } else {
            None
        })
    }

    /// Status of every candidate, by id.
    pub fn candidates(&self, now_us: u64) -> Vec<CandidateStatus> {
        self.cands
            .iter()
            .map(|(id, c)| CandidateStatus {
                id: id.clone(),
                variant: c.last.as_ref().map(|n| n.variant.as_str().to_string()),
                selected: self.selected.as_deref() == Some(id.as_str()),
                usability: c.usability(now_us, &self.cfg),
                liveliness: c.alive,
                status: c.last.as_ref().map(|n| n.status),
                combined_test_ratio: c.last.as_ref().map(|_| c.combined_ratio()),
                relative_test_ratio: c.score,
                nav_age_us: c
                    .last
                    .as_ref()
                    .map(|_| now_us.saturating_sub(c.last_nav_us)),
                heartbeat_age_us: c.last_hb_us.map(|t| now_us.saturating_sub(t)),
            })
            .collect()
    }

    /// Best usable candidate other than `exclude`, ranked by status, then variant trust,
    /// then combined test ratio, then id (deterministic).
    fn best(&self, now_us: u64, exclude: Option<&str>) -> Option<String> {
        self.cands
            .iter()
            .filter(|(id, c)| {
                Some(id.as_str()) != exclude && c.usability(now_us, &self.cfg) == Usability::Usable
            })
            .min_by(|(ia, a), (ib, b)| {
                cmp_preference(&a.preference(&self.cfg), &b.preference(&self.cfg)).then(ia.cmp(ib))
            })
            .map(|(id, _)| id.clone())
    }

    fn do_switch(&mut self, now_us: u64, to: String, reason: SelectReason) {
        let from = self.selected.take();
        if from.is_some() {
            self.switches = self.switches.wrapping_add(1);
            let r = &mut self.out_resets;
            r.attitude = r.attitude.wrapping_add(1);
            r.vel_ne = r.vel_ne.wrapping_add(1);
            r.vel_d = r.vel_d.wrapping_add(1);
            r.pos_ne = r.pos_ne.wrapping_add(1);
            r.pos_d = r.pos_d.wrapping_add(1);
        }
        if self.history.len() == HISTORY_LEN {
            self.history.remove(0);
        }
        self.history.push(Switch {
            from,
            to: to.clone(),
            reason,
            at_us: now_us,
        });
        self.selected = Some(to);
        self.generation = self.generation.wrapping_add(1);
        self.reason = reason;
        self.last_switch_us = Some(now_us);
        self.src_resets = None;
        for c in self.cands.values_mut() {
            c.score = 0.0;
            c.better_since_us = None;
        }
    }

    /// Apply the policy at `now_us`; true if the selection changed. No allocation unless
    /// the selection changes (it runs for every solution that arrives).
    fn evaluate(&mut self, now_us: u64) -> bool {
        let before = self.generation;
        // Manual override first.
        if let Some(m) = self.manual.as_deref() {
            let usable = self
                .cands
                .get(m)
                .is_some_and(|c| c.usability(now_us, &self.cfg) == Usability::Usable);
            if usable {
                if self.selected.as_deref() != Some(m) {
                    let m = m.to_string();
                    self.do_switch(now_us, m, SelectReason::Manual);
                }
                return self.generation != before;
            }
        }
        match self.selected.as_deref() {
            None => {
                if let Some(b) = self.best(now_us, None) {
                    self.do_switch(now_us, b, SelectReason::Initial);
                }
            }
            Some(cur) => {
                let u = self
                    .cands
                    .get(cur)
                    .map_or(Usability::Lost, |c| c.usability(now_us, &self.cfg));
                if u != Usability::Usable {
                    if let Some(b) = self.best(now_us, Some(cur)) {
                        self.do_switch(now_us, b, u.reason());
                    }
                } else {
                    self.compare(now_us);
                }
            }
        }
        self.generation != before
    }

    /// Hysteresis comparison of the usable selected candidate with the others.
    fn compare(&mut self, now_us: u64) {
        let due = self
            .last_eval_us
            .is_none_or(|t| now_us.saturating_sub(t) >= self.cfg.eval_period_us);
        if !due {
            return;
        }
        self.last_eval_us = Some(now_us);
        let Some(cur) = self.selected.as_deref() else {
            return;
        };
        let Some(cur_c) = self.cands.get(cur) else {
            return;
        };
        let (cur_class, cur_ratio) = (cur_c.class(), cur_c.combined_ratio());
        let cur_rank = cur_c.rank(&self.cfg);
        let cur_failing = cur_ratio >= self.cfg.failing_ratio;
        let dwell_ok = self
            .last_switch_us
            .is_none_or(|t| now_us.saturating_sub(t) >= self.cfg.min_dwell_us);
        let cfg = &self.cfg;
        let mut winner: Option<String> = None;
        let mut best_key: Option<(std::cmp::Reverse<u8>, usize, f32)> = None;
        for (id, c) in self.cands.iter_mut() {
            if id == cur {
                continue;
            }
            if c.usability(now_us, cfg) != Usability::Usable {
                c.score = cfg.score_limit;
                c.better_since_us = None;
                continue;
            }
            let (class, rank) = (c.class(), c.rank(cfg));
            // A more trusted variant of the same status that passes its own gates is
            // preferred like a better status; a less trusted one competes on test ratios
            // only while the selected one fails its gates.
            let preferred =
                class == cur_class && rank < cur_rank && c.combined_ratio() < cfg.failing_ratio;
            let comparable = class == cur_class && (rank == cur_rank || cur_failing);
            let better = if class > cur_class || preferred {
                let since = *c.better_since_us.get_or_insert(now_us);
                now_us.saturating_sub(since) >= cfg.better_status_hold_us
            } else if !comparable {
                c.better_since_us = None;
                c.score = cfg.score_limit;
                false
            } else {
                c.better_since_us = None;
                // EKF2Selector: accumulate only when worse, or better by a margin.
                let delta = c.combined_ratio() - cur_ratio;
                if delta.is_finite() && (delta > 0.0 || delta < -cfg.min_error_reduction) {
                    c.score = (c.score + delta).clamp(-cfg.score_limit, cfg.score_limit);
                }
                c.score < -cfg.switch_threshold
            };
            if better && dwell_ok {
                let key = c.preference(cfg);
                if best_key.is_none_or(|b| cmp_preference(&key, &b).is_lt()) {
                    best_key = Some(key);
                    winner = Some(id.clone());
                }
            }
        }
        if let Some(w) = winner {
            self.do_switch(now_us, w, SelectReason::Better);
        }
    }

    fn forward_latest(&mut self) -> Option<SelectedNav> {
        let id = self.selected.clone()?;
        let nav = self.cands.get(&id)?.last.clone()?;
        self.forward(&nav)
    }

    /// Wrap a solution of the selected source for the output stream, keeping output time
    /// monotonic and the output reset counters continuous.
    fn forward(&mut self, nav: &NavState) -> Option<SelectedNav> {
        if let Some(last) = self.last_out_t_us {
            let restart = last.saturating_sub(nav.t_us) > self.cfg.time_restart_us;
            if nav.t_us <= last && !restart {
                return None;
            }
        }
        let src = nav.resets;
        let prev = self.src_resets.unwrap_or(src);
        let d = |a: u16, b: u16| a.wrapping_sub(b);
        let r = &mut self.out_resets;
        r.attitude = r.attitude.wrapping_add(d(src.attitude, prev.attitude));
        r.vel_ne = r.vel_ne.wrapping_add(d(src.vel_ne, prev.vel_ne));
        r.vel_d = r.vel_d.wrapping_add(d(src.vel_d, prev.vel_d));
        r.pos_ne = r.pos_ne.wrapping_add(d(src.pos_ne, prev.pos_ne));
        r.pos_d = r.pos_d.wrapping_add(d(src.pos_d, prev.pos_d));
        r.reinit = r.reinit.wrapping_add(d(src.reinit, prev.reinit));
        self.src_resets = Some(src);
        self.last_out_t_us = Some(nav.t_us);
        let mut out = nav.clone();
        out.resets = self.out_resets;
        Some(SelectedNav {
            nav: out,
            switches: self.switches,
            reason: self.reason,
            manual: self.manual.is_some(),
        })
    }
}

impl Default for Selector {
    fn default() -> Self {
        Self::new(SelectConfig::default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::name;

    fn nav(id: &str, t_us: u64, status: SolutionStatus, ratio: f32) -> NavState {
        NavState {
            t_us,
            estimator_id: name(id).unwrap(),
            variant: name("eskf").unwrap(),
            status,
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            test_ratios: TestRatios {
                gnss_pos: Some(ratio),
                gnss_vel: Some(ratio),
                height: Some(ratio),
                ..Default::default()
            },
            ..Default::default()
        }
    }

    fn hb(id: &str, state: HealthState) -> Heartbeat {
        Heartbeat {
            node: name(id).unwrap(),
            role: NodeRole::EkfWorker,
            state,
            ..Default::default()
        }
    }

    /// Drive two candidates `a` and `b` with solutions every 5 ms and heartbeats every
    /// 20 ms from `t0` to `t1` (µs); `f` decides per candidate whether it speaks.
    struct Sim {
        sel: Selector,
        now: u64,
        out: Vec<SelectedNav>,
        variants: Vec<(&'static str, &'static str)>,
    }

    impl Sim {
        fn new() -> Self {
            Self {
                sel: Selector::default(),
                now: 0,
                out: Vec::new(),
                variants: Vec::new(),
            }
        }
        /// Candidates `a` and `b` of the given variants (otherwise both `eskf`).
        fn with_variants(a: &'static str, b: &'static str) -> Self {
            Self {
                variants: vec![("a", a), ("b", b)],
                ..Self::new()
            }
        }
        fn selected_at_end(&self) -> &str {
            self.out.last().unwrap().nav.estimator_id.as_str()
        }
        fn run(
            &mut self,
            until: u64,
            mut f: impl FnMut(u64, &str) -> Option<(SolutionStatus, f32)>,
        ) {
            while self.now < until {
                self.now += 5_000;
                for id in ["a", "b"] {
                    if let Some((s, r)) = f(self.now, id) {
                        let mut n = nav(id, self.now, s, r);
                        if let Some((_, v)) = self.variants.iter().find(|(i, _)| *i == id) {
                            n.variant = name(v).unwrap();
                        }
                        if let Some(o) = self.sel.on_nav(self.now, &n) {
                            self.out.push(o);
                        }
                        if self.now % 20_000 == 0 {
                            if let Some(o) =
                                self.sel.on_heartbeat(self.now, &hb(id, HealthState::Ok))
                            {
                                self.out.push(o);
                            }
                        }
                    }
                }
                if let Some(o) = self.sel.tick(self.now) {
                    self.out.push(o);
                }
            }
        }
    }

    #[test]
    fn combined_ratio_follows_px4() {
        let r = TestRatios {
            gnss_pos: Some(0.4),
            gnss_vel: Some(0.2),
            height: Some(0.25),
            mag: None,
            heading: Some(0.1),
        };
        assert!((combined_test_ratio(&r) - 0.3).abs() < 1e-6);
        let r2 = TestRatios {
            mag: Some(0.9),
            ..r
        };
        assert!((combined_test_ratio(&r2) - 0.9).abs() < 1e-6);
        assert_eq!(combined_test_ratio(&TestRatios::default()), 0.0);
    }

    #[test]
    fn needs_heartbeat_then_selects_best_and_forwards_only_selected() {
        let mut s = Selector::default();
        // Solutions without heartbeats: nothing selected.
        assert!(s
            .on_nav(1_000, &nav("a", 1_000, SolutionStatus::Valid, 0.5))
            .is_none());
        assert_eq!(s.selected(), None);
        s.on_heartbeat(2_000, &hb("a", HealthState::Ok));
        s.on_heartbeat(2_000, &hb("b", HealthState::Ok));
        s.on_nav(3_000, &nav("b", 3_000, SolutionStatus::Valid, 0.1));
        // a became usable first (heartbeat at 2 ms); b's advantage (0.4) accumulates but
        // stays below the switch threshold after one evaluation.
        assert_eq!(s.selected(), Some("a"));
        let o = s
            .on_nav(4_000, &nav("a", 4_000, SolutionStatus::Valid, 0.5))
            .unwrap();
        assert_eq!(o.nav.estimator_id.as_str(), "a");
        assert_eq!(o.switches, 0);
        assert_eq!(o.reason, SelectReason::Initial);
        assert!(s
            .on_nav(4_500, &nav("b", 4_500, SolutionStatus::Valid, 0.1))
            .is_none());
    }

    #[test]
    fn initial_choice_prefers_status_then_ratio() {
        let mut s = Selector::default();
        for id in ["a", "b", "c"] {
            s.on_liveliness(0, id, true);
        }
        // Register all three before any heartbeat makes them usable.
        s.on_nav(1_000, &nav("a", 1_000, SolutionStatus::Degraded, 0.0));
        s.on_nav(1_000, &nav("b", 1_000, SolutionStatus::Valid, 0.8));
        s.on_nav(1_000, &nav("c", 1_000, SolutionStatus::Valid, 0.2));
        s.cfg.require_heartbeat = false;
        s.tick(2_000);
        assert_eq!(s.selected(), Some("c"));
    }

    #[test]
    fn liveliness_loss_switches_immediately_and_emits_latest() {
        let mut sim = Sim::new();
        sim.run(200_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        assert_eq!(sim.sel.selected(), Some("a"));
        // b's latest has the same time as a's last output: it is not re-emitted.
        assert!(sim.sel.on_liveliness(sim.now + 1_000, "a", false).is_none());
        assert_eq!(sim.sel.selected(), Some("b"));
        // A newer latest is emitted at once on a switch.
        sim.sel.on_liveliness(sim.now + 1_000, "a", true);
        sim.run(300_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        sim.sel.on_liveliness(sim.now + 1_000, "b", false);
        assert_eq!(sim.sel.selected(), Some("a"));
        let n = sim.out.len();
        sim.run(350_000, |_, id| {
            (id == "a").then_some((SolutionStatus::Valid, 0.3))
        });
        let after: Vec<_> = sim.out[n..].iter().collect();
        assert!(after.iter().all(|o| o.nav.estimator_id.as_str() == "a"));
        assert_eq!(after.len(), 10);
        assert_eq!(after[0].reason, SelectReason::SourceLost);
        assert_eq!(after[0].switches, 2);
        let mut sel = Selector::default();
        sel.cfg.require_heartbeat = false;
        sel.on_nav(0, &nav("a", 10, SolutionStatus::Valid, 0.3));
        sel.on_nav(0, &nav("b", 20, SolutionStatus::Valid, 0.3));
        let o = sel.on_liveliness(1, "a", false).unwrap();
        assert_eq!((o.nav.estimator_id.as_str(), o.nav.t_us), ("b", 20));
        assert_eq!(o.reason, SelectReason::SourceLost);
    }

    #[test]
    fn silent_selected_times_out_within_100ms() {
        let mut sim = Sim::new();
        sim.run(200_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        assert_eq!(sim.sel.selected(), Some("a"));
        let stop = sim.now;
        // a freezes (SIGSTOP): no solutions, no heartbeat, token stays.
        sim.run(400_000, |_, id| {
            (id == "b").then_some((SolutionStatus::Valid, 0.3))
        });
        let sw = sim.sel.history().last().unwrap().clone();
        assert_eq!(sw.to, "b");
        assert_eq!(sw.reason, SelectReason::SourceTimeout);
        let latency = sw.at_us - stop;
        assert!(latency <= 100_000, "switch after {latency} µs");
        assert!(
            latency > 55_000,
            "switched before the nav timeout: {latency} µs"
        );
        // Output time is monotonic and there is no gap longer than the timeout + one period.
        for w in sim.out.windows(2) {
            assert!(w[1].nav.t_us > w[0].nav.t_us);
            assert!(w[1].nav.t_us - w[0].nav.t_us <= 70_000);
        }
    }

    #[test]
    fn invalid_status_switches_immediately() {
        let mut sim = Sim::new();
        sim.run(200_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        let t = sim.now + 5_000;
        sim.run(t, |_, id| {
            Some((
                if id == "a" {
                    SolutionStatus::Invalid
                } else {
                    SolutionStatus::Valid
                },
                0.3,
            ))
        });
        assert_eq!(sim.sel.selected(), Some("b"));
        let sw = sim.sel.history().last().unwrap();
        assert_eq!(sw.reason, SelectReason::SourceInvalid);
        assert_eq!(sw.at_us, t);
    }

    #[test]
    fn nan_solution_counts_as_invalid() {
        let mut sim = Sim::new();
        sim.run(100_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        let mut bad = nav("a", sim.now + 1, SolutionStatus::Valid, 0.3);
        bad.roll_deg = f64::NAN;
        let o = sim.sel.on_nav(sim.now + 1, &bad);
        assert_eq!(sim.sel.selected(), Some("b"));
        // The NaN sample is never forwarded.
        assert!(o.is_none_or(|o| o.nav.estimator_id.as_str() == "b"));
    }

    #[test]
    fn hysteresis_small_advantage_never_switches_clear_one_does_after_dwell() {
        let mut sim = Sim::new();
        // b slightly better (0.1 < min_error_reduction): never a switch.
        sim.run(5_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.4 } else { 0.3 }))
        });
        assert_eq!(sim.sel.selected(), Some("a"));
        assert_eq!(sim.sel.switches(), 0);
        // An advantage alternating with a disadvantage stays below the threshold too.
        sim.run(10_000_000, |t, id| {
            let flip = (t / 100_000) % 2 == 0;
            Some((
                SolutionStatus::Valid,
                if (id == "a") == flip { 0.6 } else { 0.3 },
            ))
        });
        assert_eq!(sim.sel.switches(), 0, "oscillating ratios caused a switch");
        // b clearly better: it accumulates -0.5 per evaluation, so it takes 2 evaluations.
        let t0 = sim.now;
        while sim.sel.selected() == Some("a") && sim.now < t0 + 1_000_000 {
            sim.run(sim.now + 5_000, |_, id| {
                Some((SolutionStatus::Valid, if id == "a" { 0.9 } else { 0.4 }))
            });
        }
        assert_eq!(sim.sel.selected(), Some("b"));
        let sw = sim.sel.history().last().unwrap();
        assert_eq!(sw.reason, SelectReason::Better);
        // At most three evaluations (the score may start at +0.3 from the previous phase).
        assert!(sw.at_us - t0 <= 400_000, "took {} µs", sw.at_us - t0);
        // Right after the switch a becomes better again: no switch back within the dwell.
        let t1 = sim.now;
        sim.run(t1 + 800_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.1 } else { 0.9 }))
        });
        assert_eq!(sim.sel.selected(), Some("b"));
        sim.run(t1 + 2_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.1 } else { 0.9 }))
        });
        assert_eq!(sim.sel.selected(), Some("a"));
        assert_eq!(sim.sel.switches(), 2);
    }

    #[test]
    fn better_status_switch_needs_hold_time() {
        let mut sim = Sim::new();
        sim.run(2_000_000, |_, id| {
            Some((
                if id == "a" {
                    SolutionStatus::Degraded
                } else {
                    SolutionStatus::Aligning
                },
                0.3,
            ))
        });
        assert_eq!(sim.sel.selected(), Some("a"));
        let t0 = sim.now;
        sim.run(t0 + 400_000, |_, id| {
            Some((
                if id == "a" {
                    SolutionStatus::Degraded
                } else {
                    SolutionStatus::Valid
                },
                0.3,
            ))
        });
        assert_eq!(
            sim.sel.selected(),
            Some("a"),
            "switched before the hold time"
        );
        sim.run(t0 + 800_000, |_, id| {
            Some((
                if id == "a" {
                    SolutionStatus::Degraded
                } else {
                    SolutionStatus::Valid
                },
                0.3,
            ))
        });
        assert_eq!(sim.sel.selected(), Some("b"));
    }

    #[test]
    fn manual_override_and_fallback() {
        let mut sim = Sim::new();
        sim.run(200_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        assert_eq!(
            sim.sel.set_manual(sim.now, Some("zz")).unwrap_err(),
            SelectError::Unknown("zz".into())
        );
        sim.sel.set_manual(sim.now, Some("b")).unwrap();
        assert_eq!(sim.sel.selected(), Some("b"));
        assert_eq!(
            sim.sel.history().last().unwrap().reason,
            SelectReason::Manual
        );
        // Even a much better a does not take over while the override holds.
        sim.run(3_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.0 } else { 0.9 }))
        });
        assert_eq!(sim.sel.selected(), Some("b"));
        assert!(sim.out.last().unwrap().manual);
        // The forced one dies: automatic fallback, the override stays pending.
        sim.sel.on_liveliness(sim.now, "b", false);
        assert_eq!(sim.sel.selected(), Some("a"));
        assert_eq!(sim.sel.manual(), Some("b"));
        // It comes back (new process): selected again once usable.
        sim.sel.on_liveliness(sim.now, "b", true);
        sim.run(sim.now + 100_000, |_, _| Some((SolutionStatus::Valid, 0.5)));
        assert_eq!(sim.sel.selected(), Some("b"));
        // Back to automatic.
        sim.sel.set_manual(sim.now, None).unwrap();
        assert_eq!(sim.sel.manual(), None);
    }

    #[test]
    fn restarted_worker_rejoins_as_candidate() {
        let mut sim = Sim::new();
        sim.run(200_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        sim.sel.on_liveliness(sim.now, "a", false);
        assert_eq!(sim.sel.selected(), Some("b"));
        // Stale solutions of the dead a (late in the network) do not revive it.
        sim.sel
            .on_nav(sim.now, &nav("a", sim.now, SolutionStatus::Valid, 0.0));
        let c = sim.sel.candidates(sim.now);
        assert_eq!(c[0].usability, Usability::Lost);
        sim.sel.on_liveliness(sim.now, "a", true);
        sim.run(sim.now + 100_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        let c = sim.sel.candidates(sim.now);
        assert_eq!(c[0].id, "a");
        assert_eq!(c[0].usability, Usability::Usable);
        // b dies: a takes over.
        sim.sel.on_liveliness(sim.now, "b", false);
        assert_eq!(sim.sel.selected(), Some("a"));
    }

    #[test]
    fn output_reset_counters_are_continuous() {
        let mut sim = Sim::new();
        sim.run(100_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        let r0 = sim.out.last().unwrap().nav.resets;
        // Source a resets its attitude once.
        let mut n = nav("a", sim.now + 1, SolutionStatus::Valid, 0.3);
        n.resets.attitude = 1;
        let o = sim.sel.on_nav(sim.now + 1, &n).unwrap();
        assert_eq!(o.nav.resets.attitude, r0.attitude + 1);
        // Switch to b (which has its own, unrelated counters).
        sim.sel.on_liveliness(sim.now + 2, "a", false);
        let mut m = nav("b", sim.now + 3, SolutionStatus::Valid, 0.3);
        m.resets.attitude = 7;
        m.resets.pos_ne = 3;
        let o = sim.sel.on_nav(sim.now + 3, &m).unwrap();
        assert_eq!(o.nav.resets.attitude, r0.attitude + 2);
        assert_eq!(o.nav.resets.pos_ne, r0.pos_ne + 1);
        assert_eq!(o.switches, 1);
    }

    #[test]
    fn stale_or_backwards_samples_are_not_forwarded_but_restarts_are() {
        let mut sim = Sim::new();
        sim.run(100_000, |_, _| Some((SolutionStatus::Valid, 0.3)));
        let t = sim.now;
        assert!(sim
            .sel
            .on_nav(t + 1, &nav("a", t - 10_000, SolutionStatus::Valid, 0.3))
            .is_none());
        // A source restart of its sensor clock (far back) is accepted.
        let mut sel = Selector::default();
        sel.cfg.require_heartbeat = false;
        sel.on_nav(0, &nav("a", 5_000_000, SolutionStatus::Valid, 0.3));
        assert!(sel
            .on_nav(1_000, &nav("a", 1_000, SolutionStatus::Valid, 0.3))
            .is_some());
    }

    #[test]
    fn bad_ids_and_candidate_flood_are_bounded() {
        let mut s = Selector::default();
        assert!(s
            .on_nav(0, &nav("a", 1, SolutionStatus::Valid, 0.0))
            .is_none());
        let mut bad = nav("a", 1, SolutionStatus::Valid, 0.0);
        bad.estimator_id = name("bad/id").unwrap();
        s.on_nav(0, &bad);
        assert_eq!(s.candidates(0).len(), 1);
        // A token seen before the first solution marks the candidate alive.
        s.on_liveliness(0, "b", true);
        s.on_nav(0, &nav("b", 1, SolutionStatus::Valid, 0.0));
        assert_eq!(s.candidates(0)[1].liveliness, Liveliness::Alive);
        assert_eq!(s.candidates(0)[0].liveliness, Liveliness::Unknown);
        // Tokens and heartbeats of other kinds of nodes do not create candidates.
        s.on_liveliness(0, "can-gateway", true);
        let mut h = hb("selector", HealthState::Ok);
        h.role = NodeRole::Selector;
        s.on_heartbeat(0, &h);
        assert_eq!(s.candidates(0).len(), 2);
        for i in 0..100 {
            s.on_heartbeat(0, &hb(&format!("w{i}"), HealthState::Ok));
        }
        assert_eq!(s.candidates(0).len(), s.config().max_candidates);
    }

    #[test]
    fn a_less_trusted_variant_with_smaller_test_ratios_does_not_take_over() {
        // The demo's case: `a` (eskf) selected first, `b` (thesis) shows much smaller
        // test ratios all along. PX4's comparison alone would switch to `b`.
        let mut sim = Sim::with_variants("eskf", "thesis");
        sim.run(200_000, |_, id| {
            (id == "a").then_some((SolutionStatus::Valid, 0.4))
        });
        assert_eq!(sim.sel.selected(), Some("a"));
        sim.run(20_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.4 } else { 0.05 }))
        });
        assert_eq!(sim.sel.selected(), Some("a"));
        assert_eq!(sim.sel.switches(), 0);
        // With an empty trust order it is PX4's policy again, and `b` wins.
        let mut px4 = Sim::with_variants("eskf", "thesis");
        px4.sel = Selector::new(SelectConfig {
            variant_order: Vec::new(),
            ..SelectConfig::default()
        });
        px4.run(200_000, |_, id| {
            (id == "a").then_some((SolutionStatus::Valid, 0.4))
        });
        px4.run(20_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.4 } else { 0.05 }))
        });
        assert_eq!(px4.selected_at_end(), "b");
    }

    #[test]
    fn a_more_trusted_variant_is_preferred_after_the_hold_time() {
        // `a` (thesis) is alone at first; `b` (eskf) appears with larger test ratios but
        // inside its gates: it takes over once it has been usable for the hold time and
        // the dwell since the initial selection has passed.
        let mut sim = Sim::with_variants("thesis", "eskf");
        sim.run(2_000_000, |_, id| {
            (id == "a").then_some((SolutionStatus::Valid, 0.1))
        });
        assert_eq!(sim.sel.selected(), Some("a"));
        let t_b = sim.now;
        sim.run(t_b + 400_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.1 } else { 0.6 }))
        });
        assert_eq!(
            sim.sel.selected(),
            Some("a"),
            "switched before the hold time"
        );
        sim.run(t_b + 1_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.1 } else { 0.6 }))
        });
        assert_eq!(sim.sel.selected(), Some("b"));
        assert_eq!(
            sim.sel.history().last().unwrap().reason,
            SelectReason::Better
        );
        // A more trusted variant that fails its own gates is not preferred.
        let mut sim = Sim::with_variants("thesis", "eskf");
        sim.run(2_000_000, |_, id| {
            (id == "a").then_some((SolutionStatus::Valid, 0.1))
        });
        sim.run(10_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.1 } else { 1.5 }))
        });
        assert_eq!(sim.sel.selected(), Some("a"));
        // A better status still wins over trust: a Degraded eskf does not replace a
        // Valid thesis.
        let mut sim = Sim::with_variants("thesis", "eskf");
        sim.run(2_000_000, |_, id| {
            (id == "a").then_some((SolutionStatus::Valid, 0.1))
        });
        sim.run(10_000_000, |_, id| {
            Some(if id == "a" {
                (SolutionStatus::Valid, 0.1)
            } else {
                (SolutionStatus::Degraded, 0.1)
            })
        });
        assert_eq!(sim.sel.selected(), Some("a"));
    }

    #[test]
    fn a_less_trusted_variant_takes_over_while_the_selected_one_fails_its_gates() {
        let mut sim = Sim::with_variants("eskf", "thesis");
        sim.run(2_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.3 } else { 0.1 }))
        });
        assert_eq!(sim.sel.selected(), Some("a"));
        // `a` now rejects its measurements (combined ratio 1.6 ≥ 1): `b` wins on ratios.
        let t_fail = sim.now;
        sim.run(t_fail + 3_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 1.6 } else { 0.1 }))
        });
        assert_eq!(sim.sel.selected(), Some("b"));
        let sw = sim.sel.history().last().unwrap();
        assert_eq!(sw.reason, SelectReason::Better);
        assert!(sw.at_us > t_fail && sw.at_us < t_fail + 1_000_000, "{sw:?}");
        // Once `a` is healthy again it is preferred again (after hold and dwell).
        sim.run(sim.now + 3_000_000, |_, id| {
            Some((SolutionStatus::Valid, if id == "a" { 0.3 } else { 0.1 }))
        });
        assert_eq!(sim.sel.selected(), Some("a"));
    }

    #[test]
    fn failover_choices_rank_trust_after_status() {
        let mut s = Selector::default();
        for (id, v, st, r) in [
            ("t", "thesis", SolutionStatus::Valid, 0.05),
            ("e", "eskf", SolutionStatus::Degraded, 0.5),
            ("p", "px4", SolutionStatus::Valid, 0.2),
            ("x", "unknown-variant", SolutionStatus::Valid, 0.01),
            ("e2", "eskf", SolutionStatus::Valid, 0.4),
        ] {
            let mut n = nav(id, 1_000, st, r);
            n.variant = name(v).unwrap();
            s.on_heartbeat(500, &hb(id, HealthState::Ok));
            s.on_nav(1_000, &n);
        }
        // `t` was alone when the first solution arrived; each loss picks the best of the
        // rest: status first (the Degraded `e` last), then trust, then ratio.
        assert_eq!(s.selected(), Some("t"));
        let mut order = Vec::new();
        for _ in 0..4 {
            let cur = s.selected().unwrap().to_string();
            s.on_liveliness(2_000, &cur, false);
            order.push(s.selected().unwrap().to_string());
        }
        assert_eq!(order, ["e2", "p", "x", "e"]);
        let cfg = SelectConfig::default();
        assert_eq!(cfg.variant_rank("eskf"), 0);
        assert_eq!(cfg.variant_rank("thesis"), 2);
        assert_eq!(cfg.variant_rank("other"), 3);
    }

    /// Inputs of the deadline test: (time µs, event).
    #[derive(Debug, Clone)]
    enum Ev {
        Nav(Box<NavState>),
        Hb(Heartbeat),
        Alive(&'static str, bool),
        Manual(Option<&'static str>),
    }

    /// A deterministic, eventful input sequence: three candidates of two variants whose
    /// statuses and test ratios change, that freeze (solutions, heartbeats or both stop),
    /// lose and regain their tokens, and an operator override that comes and goes.
    fn eventful_inputs(seed: u64, until_us: u64) -> Vec<(u64, Ev)> {
        let mut x = seed;
        let mut rnd = move |n: u64| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 33) % n
        };
        let ids = ["a", "b", "c"];
        let mut evs = Vec::new();
        for (k, id) in ids.iter().enumerate() {
            let variant = if k == 2 { "thesis" } else { "eskf" };
            let mut t = 1_000 + 997 * k as u64;
            let (mut frozen_until, mut hb_off_until, mut status, mut ratio) =
                (0, 0, SolutionStatus::Valid, 0.3f32);
            let mut next_hb = t;
            while t < until_us {
                match rnd(250) {
                    0 => frozen_until = t + 30_000 + rnd(60_000),
                    1 => hb_off_until = t + 20_000 + rnd(60_000),
                    2 => {
                        status = [
                            SolutionStatus::Valid,
                            SolutionStatus::Degraded,
                            SolutionStatus::Invalid,
                        ][rnd(3) as usize]
                    }
                    3 => ratio = rnd(150) as f32 / 100.0,
                    4 => {
                        evs.push((t, Ev::Alive(id, false)));
                        evs.push((t + 5_000 + rnd(20_000), Ev::Alive(id, true)));
                    }
                    _ => {}
                }
                if t >= frozen_until {
                    let mut n = nav(id, t, status, ratio);
                    n.variant = name(variant).unwrap();
                    evs.push((t, Ev::Nav(Box::new(n))));
                    if t >= next_hb && t >= hb_off_until {
                        evs.push((t, Ev::Hb(hb(id, HealthState::Ok))));
                        next_hb = t + 10_000;
                    }
                }
                t += 1_000 + rnd(2_000);
            }
        }
        for i in 0..4 {
            let at = (i + 1) * until_us / 5 + rnd(10_000);
            let m = if i % 2 == 0 {
                Some(ids[rnd(3) as usize])
            } else {
                None
            };
            evs.push((at, Ev::Manual(m)));
        }
        evs.sort_by_key(|(t, _)| *t);
        evs
    }

    fn apply(s: &mut Selector, t: u64, e: &Ev) -> Option<SelectedNav> {
        match e {
            Ev::Nav(n) => s.on_nav(t, n),
            Ev::Hb(h) => s.on_heartbeat(t, h),
            Ev::Alive(id, a) => s.on_liveliness(t, id, *a),
            Ev::Manual(m) => s.set_manual(t, *m).ok().flatten(),
        }
    }

    #[test]
    fn ticking_at_the_deadlines_equals_ticking_every_microsecond() {
        // Short timeouts and hysteresis so that many switches of every kind happen.
        let cfg = SelectConfig {
            nav_timeout_us: 20_000,
            heartbeat_timeout_us: 40_000,
            eval_period_us: 10_000,
            better_status_hold_us: 30_000,
            min_dwell_us: 50_000,
            ..Default::default()
        };
        let until = 1_500_000;
        for seed in [1, 2, 3] {
            let evs = eventful_inputs(seed, until);
            // Reference: inputs, then a tick, at every microsecond.
            let mut r = Selector::new(cfg.clone());
            let mut r_out = Vec::new();
            let mut i = 0;
            for t in 0..until {
                while i < evs.len() && evs[i].0 == t {
                    r_out.extend(apply(&mut r, t, &evs[i].1).map(|o| (t, o)));
                    i += 1;
                }
                r_out.extend(r.tick(t).map(|o| (t, o)));
            }
            // Deadlines: inputs as they come, a tick only at the next deadline.
            let mut d = Selector::new(cfg.clone());
            let mut d_out = Vec::new();
            let mut ticks = 0;
            let mut next = None;
            let mut i = 0;
            loop {
                let t_ev = evs.get(i).map(|e| e.0);
                let t = match (t_ev, next) {
                    (Some(a), Some(b)) => a.min(b),
                    (Some(a), None) => a,
                    (None, Some(b)) => b,
                    (None, None) => break,
                };
                if t >= until {
                    break;
                }
                while i < evs.len() && evs[i].0 == t {
                    d_out.extend(apply(&mut d, t, &evs[i].1).map(|o| (t, o)));
                    i += 1;
                }
                if next == Some(t) {
                    d_out.extend(d.tick(t).map(|o| (t, o)));
                    ticks += 1;
                }
                next = d.next_deadline(t);
                if next == Some(t) {
                    // A comparison the inputs made due: once, then a period away.
                    d_out.extend(d.tick(t).map(|o| (t, o)));
                    ticks += 1;
                    next = d.next_deadline(t);
                }
                assert!(next.is_none_or(|n| n > t), "seed {seed}: {next:?} at {t}");
            }
            assert!(r.switches() >= 5, "seed {seed}: {} switches", r.switches());
            assert_eq!(r.history(), d.history(), "seed {seed}");
            assert_eq!(r_out.len(), d_out.len(), "seed {seed}");
            assert!(r_out == d_out, "seed {seed}: outputs differ");
            // Far fewer wake-ups than a 5 ms tick would need.
            assert!(ticks < until / 5_000, "seed {seed}: {ticks} ticks");
        }
    }
}
