//! The gateway core: inputs with arrival times in, CAN frames out. No I/O, no clock of its
//! own — every call gets `now_us`, a monotonic time in µs — so it is tested with
//! simulated time and driven in real time by [`crate::run`].

use crate::config::{Config, ConfigError, MAX_INTERVAL_MS, MINOR_FRAME_US, MIN_INTERVAL_MS};
use crate::params::{compute, DataStatus, Inputs, Param, Source};
use common::canaerospace::{
    frame_wire_bits, CanFrame, CanasId, EmergencyEvent, Message, MessageClass, MessageCodes,
    NodeService, ServiceCode, ServiceError, TIS_OK, TIS_OUT_OF_RANGE,
};
use common::msg::{BaroSample, GnssFix, NavState, SolutionStatus, Validate};

/// Emergency error code: navigation solution not received for longer than the timeout.
pub const EED_NAV_LOST: i16 = 1;
/// Emergency error code: navigation solution invalid for longer than the timeout.
pub const EED_NAV_INVALID: i16 = 2;
/// Emergency location id of the navigation solution.
pub const EED_LOCATION_NAV: i8 = 1;

/// Bus load above which the gateway warns (spec §6.3).
pub const BUS_LOAD_WARN: f64 = 0.8;

#[derive(Debug, Clone)]
struct Entry {
    param: Param,
    interval_us: u64,
    next_due_us: u64,
    enabled: bool,
    sent: u64,
}

/// Counters of a gateway.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Stats {
    /// Frames produced.
    pub frames: u64,
    /// Navigation states accepted.
    pub nav_in: u64,
    /// GNSS fixes accepted.
    pub gnss_in: u64,
    /// Barometer samples accepted.
    pub baro_in: u64,
    /// Inputs refused (failed validation).
    pub rejected_inputs: u64,
    /// Selected source changes seen.
    pub source_switches: u64,
    /// Transmissions skipped because the scheduler was called later than one interval.
    pub late_skips: u64,
    /// Transmissions suppressed because the source timed out.
    pub suppressed: u64,
    /// Emergency events sent.
    pub emergencies: u64,
    /// Node-service requests answered or executed.
    pub services_handled: u64,
    /// Node-service requests for other nodes, unsupported services, or malformed.
    pub services_ignored: u64,
    /// Frames received that are not CANaerospace or not for us.
    pub frames_ignored: u64,
    /// Frames received on an identifier this gateway transmits (another unit using it).
    pub id_conflicts: u64,
}

/// Bus-load estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusLoad {
    /// Frames per second of the schedule.
    pub frames_per_s: f64,
    /// Bits per second, worst-case stuffing.
    pub bits_per_s: f64,
    /// Fraction of the bit rate (1.0 = 100 %).
    pub load: f64,
}

/// State of one input of the gateway (what its heartbeat and status report).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum InputState {
    /// Nothing received yet.
    NoData,
    /// Fresh and valid (navigation `Valid`; GNSS 3-D fix).
    Fresh,
    /// Fresh but degraded (navigation `Aligning`/`Degraded`; GNSS 2-D fix).
    Degraded,
    /// Fresh but invalid (navigation `Invalid`; GNSS without fix).
    Invalid,
    /// Older than the stale time: its identifiers are flagged STALE.
    Stale,
    /// Older than the timeout: its identifiers are stopped.
    Lost,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Health {
    Fresh,
    Lost { error: i16, last_eed_us: u64 },
}

/// The gateway.
#[derive(Debug, Clone)]
pub struct Gateway {
    cfg: Config,
    entries: Vec<Entry>,
    codes: MessageCodes,
    inputs: Inputs,
    nav_at_us: Option<u64>,
    nav_invalid_since_us: Option<u64>,
    gnss_at_us: Option<u64>,
    baro_at_us: Option<u64>,
    health: Health,
    sts_pending: bool,
    /// Origin of the minor-frame grid: every slot is at `grid0_us + k·12.5 ms`.
    grid0_us: u64,
    /// Counters.
    pub stats: Stats,
}

impl Gateway {
    /// A gateway with `cfg`, whose schedule starts at `start_us`.
    pub fn new(cfg: Config, start_us: u64) -> Result<Self, ConfigError> {
        cfg.check()?;
        let mut g = Self {
            entries: Vec::new(),
            codes: MessageCodes::new(),
            inputs: Inputs {
                qnh_hpa: cfg.qnh_hpa,
                ..Default::default()
            },
            nav_at_us: None,
            nav_invalid_since_us: None,
            gnss_at_us: None,
            baro_at_us: None,
            health: Health::Fresh,
            sts_pending: false,
            grid0_us: start_us,
            stats: Stats::default(),
            cfg,
        };
        for (p, iv) in g.cfg.schedule() {
            g.entries.push(Entry {
                param: p,
                interval_us: iv,
                next_due_us: start_us,
                enabled: true,
                sent: 0,
            });
        }
        g.assign_slots(start_us);
        Ok(g)
    }

    /// Spread the parameters of each interval group over the minor frames of the interval
    /// (the slot concept of §6.2: D0[0]…D0[7] for 100 ms), all phases from `t0_us`.
    fn assign_slots(&mut self, t0_us: u64) {
        let mut counts: Vec<(u64, u64)> = Vec::new();
        for e in &mut self.entries {
            let slots = (e.interval_us / MINOR_FRAME_US).max(1);
            let k = match counts.iter_mut().find(|(iv, _)| *iv == e.interval_us) {
                Some(c) => {
                    c.1 += 1;
                    c.1 - 1
                }
                None => {
                    counts.push((e.interval_us, 1));
                    0
                }
            };
            e.next_due_us = t0_us + (k % slots) * MINOR_FRAME_US;
        }
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Identifiers currently scheduled with their interval in µs (0 = disabled).
    pub fn schedule(&self) -> Vec<(u16, u64)> {
        self.entries
            .iter()
            .map(|e| (e.param.id(), if e.enabled { e.interval_us } else { 0 }))
            .collect()
    }

    /// Frames sent per identifier.
    pub fn sent(&self, id: u16) -> u64 {
        self.entries
            .iter()
            .find(|e| e.param.id() == id)
            .map_or(0, |e| e.sent)
    }

    /// Bus-load estimate of the schedule at the configured bit rate (8-byte frames,
    /// worst-case stuffing, plus emergency events at their repeat rate).
    pub fn bus_load(&self) -> BusLoad {
        let ext = self.cfg.redundancy_channel > 0;
        let bits = frame_wire_bits(ext, 8) as f64;
        let mut fps = 0.0;
        for e in self.entries.iter().filter(|e| e.enabled) {
            fps += e.param.frames_per_tx() as f64 * 1e6 / e.interval_us as f64;
        }
        fps += 1000.0 / self.cfg.emergency_repeat_ms as f64;
        BusLoad {
            frames_per_s: fps,
            bits_per_s: fps * bits,
            load: fps * bits / self.cfg.bitrate as f64,
        }
    }

    fn id(&self, base: u16) -> CanasId {
        CanasId {
            base,
            channel: self.cfg.redundancy_channel,
            extended: self.cfg.redundancy_channel > 0,
        }
    }

    /// A navigation sample arrived at `now_us`. Invalid (non-finite) states are refused
    /// and counted; they do not refresh the data.
    pub fn on_nav(&mut self, nav: &NavState, now_us: u64) {
        if nav.validate().is_err() {
            self.stats.rejected_inputs += 1;
            return;
        }
        if let Some(prev) = &self.inputs.nav {
            if prev.estimator_id != nav.estimator_id {
                self.stats.source_switches += 1;
            }
        }
        if nav.status == SolutionStatus::Invalid {
            self.nav_invalid_since_us.get_or_insert(now_us);
        } else {
            self.nav_invalid_since_us = None;
        }
        self.stats.nav_in += 1;
        self.inputs.nav = Some(nav.clone());
        self.nav_at_us = Some(now_us);
    }

    /// A GNSS fix arrived.
    pub fn on_gnss(&mut self, fix: &GnssFix, now_us: u64) {
        if fix.validate().is_err() {
            self.stats.rejected_inputs += 1;
            return;
        }
        self.stats.gnss_in += 1;
        self.inputs.gnss = Some(*fix);
        self.gnss_at_us = Some(now_us);
    }

    /// A barometer sample arrived.
    pub fn on_baro(&mut self, b: &BaroSample, now_us: u64) {
        if b.validate().is_err() {
            self.stats.rejected_inputs += 1;
            return;
        }
        self.stats.baro_in += 1;
        self.inputs.baro = Some(*b);
        self.baro_at_us = Some(now_us);
    }

    /// State of input `s` at `now_us`.
    pub fn input_state(&self, s: Source, now_us: u64) -> InputState {
        let received = match s {
            Source::Nav => self.nav_at_us,
            Source::Gnss => self.gnss_at_us,
            Source::Baro => self.baro_at_us,
        };
        if received.is_none() {
            return InputState::NoData;
        }
        match self.source_state(s, now_us) {
            None => InputState::Lost,
            Some(DataStatus::Stale) => InputState::Stale,
            Some(_) => match s {
                Source::Nav => match self.inputs.nav.as_ref().map(|n| n.status) {
                    Some(SolutionStatus::Valid) => InputState::Fresh,
                    Some(SolutionStatus::Invalid) | None => InputState::Invalid,
                    Some(_) => InputState::Degraded,
                },
                Source::Gnss => match self.inputs.gnss.as_ref().map(|g| g.fix) {
                    Some(f) if f.is_3d() => InputState::Fresh,
                    Some(common::msg::FixType::Fix2D) => InputState::Degraded,
                    _ => InputState::Invalid,
                },
                Source::Baro => InputState::Fresh,
            },
        }
    }

    /// True while the navigation identifiers are stopped (solution lost or invalid for
    /// longer than the timeout; emergency events are being sent).
    pub fn nav_output_stopped(&self) -> bool {
        matches!(self.health, Health::Lost { .. })
    }

    /// Estimator id of the latest navigation state.
    pub fn selected_estimator(&self) -> Option<&str> {
        self.inputs.nav.as_ref().map(|n| n.estimator_id.as_str())
    }

    fn source_state(&self, s: Source, now_us: u64) -> Option<DataStatus> {
        let (at, stale, timeout) = match s {
            Source::Nav => (
                self.nav_at_us,
                self.cfg.nav_stale_ms,
                self.cfg.nav_timeout_ms,
            ),
            Source::Gnss => (
                self.gnss_at_us,
                self.cfg.gnss_stale_ms,
                self.cfg.gnss_timeout_ms,
            ),
            Source::Baro => (
                self.baro_at_us,
                self.cfg.baro_stale_ms,
                self.cfg.baro_timeout_ms,
            ),
        };
        let age = now_us.saturating_sub(at?);
        if age > timeout as u64 * 1000 {
            None
        } else if age > stale as u64 * 1000 {
            Some(DataStatus::Stale)
        } else {
            Some(DataStatus::Valid)
        }
    }

    fn update_health(&mut self, now_us: u64, out: &mut Vec<CanFrame>) {
        let timeout = self.cfg.nav_timeout_ms as u64 * 1000;
        let error = if self.nav_at_us.is_some() && self.source_state(Source::Nav, now_us).is_none()
        {
            Some(EED_NAV_LOST)
        } else if self
            .nav_invalid_since_us
            .is_some_and(|t| now_us.saturating_sub(t) > timeout)
        {
            Some(EED_NAV_INVALID)
        } else {
            None
        };
        let repeat = self.cfg.emergency_repeat_ms as u64 * 1000;
        let send = match (self.health, error) {
            (_, None) => {
                self.health = Health::Fresh;
                None
            }
            (Health::Fresh, Some(e)) => Some(e),
            (Health::Lost { error, last_eed_us }, Some(e)) => {
                (e != error || now_us.saturating_sub(last_eed_us) >= repeat).then_some(e)
            }
        };
        if let Some(e) = send {
            self.health = Health::Lost {
                error: e,
                last_eed_us: now_us,
            };
            let ev = EmergencyEvent {
                id: self.cfg.emergency_id,
                node_id: self.cfg.node_id,
                service_code: 0,
                message_code: self.codes.next(self.cfg.emergency_id as u16),
                error_code: e,
                operation_id: 0,
                location_id: EED_LOCATION_NAV,
            };
            if let Ok(f) = ev
                .to_message(self.cfg.redundancy_channel)
                .and_then(|m| m.encode())
            {
                out.push(f);
                self.stats.emergencies += 1;
                self.stats.frames += 1;
            }
        }
    }

    /// Time of the next transmission, µs (for the driver's sleep).
    pub fn next_due_us(&self) -> Option<u64> {
        self.entries
            .iter()
            .filter(|e| e.enabled)
            .map(|e| e.next_due_us)
            .min()
    }

    /// Emit every frame due at `now_us` into `out` (appended).
    pub fn poll(&mut self, now_us: u64, out: &mut Vec<CanFrame>) {
        self.update_health(now_us, out);
        let nav_fail = matches!(self.health, Health::Lost { .. });
        let sts = std::mem::take(&mut self.sts_pending);
        let states = [
            self.source_state(Source::Nav, now_us),
            self.source_state(Source::Gnss, now_us),
            self.source_state(Source::Baro, now_us),
        ];
        let never = [
            self.nav_at_us.is_none(),
            self.gnss_at_us.is_none(),
            self.baro_at_us.is_none(),
        ];
        // Retries go to the next minor frame of the schedule's grid (not `now` + 12.5 ms,
        // which would shift the slots by the poll's lateness).
        let next_minor = after_on_grid(self.grid0_us, MINOR_FRAME_US, now_us);
        for i in 0..self.entries.len() {
            let e = &mut self.entries[i];
            if !e.enabled {
                continue;
            }
            let due = e.next_due_us <= now_us;
            if !(due || sts) {
                continue;
            }
            if due {
                e.next_due_us += e.interval_us;
                if e.next_due_us <= now_us {
                    // More than one interval late: skip rather than burst, staying on the
                    // identifier's own time grid.
                    self.stats.late_skips += 1;
                    e.next_due_us = after_on_grid(e.next_due_us, e.interval_us, now_us);
                }
            }
            let p = e.param;
            let src = p.source();
            let age_state = states[src as usize];
            let Some(age_state) = age_state else {
                if never[src as usize] {
                    // Nothing received yet: retry in the next minor frame.
                    if due {
                        e.next_due_us = next_minor.min(e.next_due_us);
                    }
                } else {
                    self.stats.suppressed += 1;
                }
                continue;
            };
            if src == Source::Nav && nav_fail {
                self.stats.suppressed += 1;
                continue;
            }
            let Some(((vals, n), st)) = compute(p, &self.inputs) else {
                // Not available yet (no input, or the input lacks the field): try again in
                // the next minor frame instead of waiting a whole interval.
                if due {
                    let e = &mut self.entries[i];
                    e.next_due_us = next_minor.min(e.next_due_us);
                }
                continue;
            };
            let status = st.max(age_state);
            let id = self.id(p.id());
            for v in &vals[..n] {
                let m = Message {
                    id,
                    node_id: self.cfg.node_id,
                    service_code: status as u8,
                    message_code: self.codes.next(p.id()),
                    value: *v,
                };
                if let Ok(f) = m.encode() {
                    out.push(f);
                    self.stats.frames += 1;
                }
            }
            self.entries[i].sent += 1;
        }
    }

    /// A frame arrived from the bus: answer node services addressed to us on channel 0,
    /// appending responses to `out`. Nothing received changes anything but transmission
    /// intervals (TIS) and a one-off transmission of everything (STS).
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64, out: &mut Vec<CanFrame>) {
        let Ok(m) = Message::decode(f) else {
            self.stats.frames_ignored += 1;
            return;
        };
        if m.id.class() == MessageClass::Normal
            && m.id.channel == self.cfg.redundancy_channel
            && self.entries.iter().any(|e| e.param.id() == m.id.base)
        {
            self.stats.id_conflicts += 1;
            return;
        }
        // Node services: channel 0 request identifier, 11-bit only.
        if m.id.extended || m.id.base != 128 {
            self.stats.frames_ignored += 1;
            return;
        }
        let me = self.cfg.node_id;
        let resp = match NodeService::from_message(&m) {
            Ok((_, NodeService::IdsRequest { node_id })) if node_id == me || node_id == 0 => {
                Some(NodeService::IdsResponse {
                    node_id: me,
                    message_code: m.message_code,
                    hardware_revision: self.cfg.hardware_revision,
                    software_revision: self.cfg.software_revision,
                    distribution: 0,
                    header_type: 0,
                })
            }
            Ok((
                _,
                NodeService::TisRequest {
                    node_id,
                    can_id,
                    interval_ms,
                },
            )) if node_id == me => Some(NodeService::TisResponse {
                node_id: me,
                result: self.set_interval(can_id, interval_ms, now_us),
            }),
            Ok((_, NodeService::StsRequest { node_id })) if node_id == me || node_id == 0 => {
                self.sts_pending = true;
                self.stats.services_handled += 1;
                None
            }
            Ok(_) | Err(ServiceError::Unsupported(_)) | Err(ServiceError::Malformed { .. }) => {
                // Other node, a response on the request id, or a service this unit does not
                // provide: no response (the requester times out after 100 ms, §4).
                self.stats.services_ignored += 1;
                if m.node_id == me
                    && matches!(
                        ServiceCode::from_u8(m.service_code),
                        ServiceCode::Reserved(_)
                    )
                {
                    tracing_reserved(m.service_code);
                }
                None
            }
            Err(_) => {
                self.stats.services_ignored += 1;
                None
            }
        };
        if let Some(r) = resp {
            if let Ok(f) = r.to_message(0).and_then(|m| m.encode()) {
                out.push(f);
                self.stats.services_handled += 1;
                self.stats.frames += 1;
            }
        }
    }

    /// TIS: set the interval of `can_id` (a base identifier this gateway sends) to
    /// `interval_ms`; 0 stops the identifier. Refused (−6) for other identifiers, intervals
    /// outside 5–32767 ms, and changes that would take the bus load above 100 %.
    pub fn set_interval(&mut self, can_id: i16, interval_ms: i16, now_us: u64) -> i8 {
        let Ok(id) = u16::try_from(can_id) else {
            return TIS_OUT_OF_RANGE;
        };
        let Some(i) = self.entries.iter().position(|e| e.param.id() == id) else {
            return TIS_OUT_OF_RANGE;
        };
        let ms = interval_ms as f64;
        if interval_ms != 0 && !(MIN_INTERVAL_MS..=MAX_INTERVAL_MS).contains(&ms) {
            return TIS_OUT_OF_RANGE;
        }
        let old = self.entries[i].clone();
        if interval_ms == 0 {
            self.entries[i].enabled = false;
        } else {
            let e = &mut self.entries[i];
            e.enabled = true;
            e.interval_us = interval_ms as u64 * 1000;
            // From the current minor frame on (the next one if `now` is past its start).
            e.next_due_us = if now_us.saturating_sub(self.grid0_us) % MINOR_FRAME_US == 0 {
                now_us.max(self.grid0_us)
            } else {
                after_on_grid(self.grid0_us, MINOR_FRAME_US, now_us)
            };
        }
        if self.bus_load().load > 1.0 {
            self.entries[i] = old;
            return TIS_OUT_OF_RANGE;
        }
        TIS_OK
    }
}

/// The first time `origin + k·step` (k ≥ 0) strictly after `t`.
fn after_on_grid(origin: u64, step: u64, t: u64) -> u64 {
    if t < origin {
        return origin;
    }
    origin + step * ((t - origin) / step + 1)
}

fn tracing_reserved(code: u8) {
    tracing::debug!(code, "node service with a reserved service code ignored");
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::canaerospace::Value;
    use common::msg::NavFlags;
    use proptest::strategy::Strategy;

    pub(crate) fn nav(k: u32) -> NavState {
        NavState {
            estimator_id: common::msg::name("eskf-a").unwrap(),
            status: SolutionStatus::Valid,
            flags: NavFlags(0x1F),
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            pitch_deg: k as f64 * 0.01,
            roll_deg: 1.0,
            yaw_deg: 10.0,
            lat_deg: 48.0,
            lon_deg: 11.0,
            accel_body_mps2: [0.0, 0.0, -9.80665],
            ..Default::default()
        }
    }

    fn run(
        g: &mut Gateway,
        from_us: u64,
        to_us: u64,
        mut feed: impl FnMut(&mut Gateway, u64),
    ) -> Vec<(u64, CanFrame)> {
        let mut out = Vec::new();
        let mut all = Vec::new();
        let mut t = from_us;
        while t < to_us {
            feed(g, t);
            g.poll(t, &mut out);
            all.extend(out.drain(..).map(|f| (t, f)));
            t += 500;
        }
        all
    }

    fn ids_of(frames: &[(u64, CanFrame)], id: u32) -> Vec<(u64, Message)> {
        frames
            .iter()
            .filter(|(_, f)| f.id == id)
            .map(|(t, f)| (*t, Message::decode(f).unwrap()))
            .collect()
    }

    #[test]
    fn rates_codes_and_slots() {
        let mut g = Gateway::new(Config::default(), 0).unwrap();
        let fr = run(&mut g, 0, 1_000_000, |g, t| {
            if t % 20_000 == 0 {
                g.on_nav(&nav((t / 20_000) as u32), t)
            }
        });
        let pitch = ids_of(&fr, 311);
        assert_eq!(pitch.len(), 80);
        for w in pitch.windows(2) {
            assert_eq!(w[1].1.message_code, w[0].1.message_code.wrapping_add(1));
            assert_eq!(w[1].0 - w[0].0, 12_500);
        }
        assert_eq!(ids_of(&fr, 1049).len(), 10);
        // 1500 sends DOUBLEH then DOUBLEL: 20 frames a second.
        let d = ids_of(&fr, 1500);
        assert_eq!(d.len(), 20);
        assert!(matches!(d[0].1.value, Value::DoubleH(_)));
        assert!(matches!(d[1].1.value, Value::DoubleL(_)));
        // 100 ms parameters are spread over the 8 minor frames.
        let t_1049 = ids_of(&fr, 1049)[0].0;
        let t_314 = ids_of(&fr, 314)[0].0;
        assert_ne!(t_1049, t_314);
        let load = g.bus_load();
        assert!(load.load < 0.2, "{load:?}");
    }

    #[test]
    fn slots_stay_on_the_grid() {
        // Polls every 1 ms, 0.3–0.9 ms late, navigation only from 137 ms on (eleven
        // retries before), a 40 ms stall at 500 ms: every 12.5 ms frame still goes out in
        // the first poll after its minor frame k·12.5 ms starts (< 2 ms), one per minor
        // frame except the frames the stall skipped.
        let mut g = Gateway::new(Config::default(), 0).unwrap();
        let mut out = Vec::new();
        let mut sent = Vec::new();
        let mut t = 0u64;
        while t < 1_000_000 {
            if t >= 137_000 {
                g.on_nav(&nav(1), t);
            }
            g.poll(t, &mut out);
            sent.extend(out.drain(..).filter(|f| f.id == 311).map(|_| t));
            let jitter = 300 + (t / 1000 % 7) * 100;
            t = if (500_000..540_000).contains(&t) {
                540_000 + jitter
            } else {
                (t / 1000 + 1) * 1000 + jitter
            };
        }
        let slot = |t: u64| t / MINOR_FRAME_US;
        let after_stall = |t: u64| (540_000..541_000).contains(&t);
        for t in sent.iter().filter(|t| !after_stall(**t)) {
            assert!(t % MINOR_FRAME_US < 2_000, "311 at {t} µs: off the grid");
        }
        for w in sent.windows(2) {
            let d = slot(w[1]) - slot(w[0]);
            let expect = if after_stall(w[1]) { 3 } else { 1 };
            assert_eq!(d, expect, "311 at {} then {} µs", w[0], w[1]);
        }
        // Each of the nine 12.5 ms identifiers skipped once (no burst after the stall).
        assert_eq!(g.stats.late_skips, 9);
        assert_eq!(
            slot(sent[0]),
            11,
            "first frame in the first minor frame after 137 ms"
        );
    }

    #[test]
    fn stale_then_stop_and_emergency() {
        let mut g = Gateway::new(Config::default(), 0).unwrap();
        let fr = run(&mut g, 0, 3_000_000, |g, t| {
            if t < 500_000 && t % 20_000 == 0 {
                g.on_nav(&nav(1), t)
            }
        });
        let pitch = ids_of(&fr, 311);
        // Last nav at 480 ms: valid up to 580 ms, stale up to 1480 ms, then stopped.
        for (t, m) in &pitch {
            let expect = if *t <= 580_000 { 0 } else { 3 };
            assert_eq!(m.service_code, expect, "t={t}");
            assert!(*t <= 1_480_000);
        }
        let eed = ids_of(&fr, 1);
        assert!(eed.len() >= 2, "repeated once a second");
        assert_eq!(
            EmergencyEvent::from_message(&eed[0].1).unwrap().error_code,
            EED_NAV_LOST
        );
        assert!(eed[0].0 > 1_480_000 && eed[0].0 <= 1_481_000);
        assert!(ids_of(&fr, 1049).iter().all(|(t, _)| *t <= 1_480_000));
    }

    #[test]
    fn invalid_solution_flagged_then_stopped() {
        let mut g = Gateway::new(Config::default(), 0).unwrap();
        let mut n = nav(1);
        n.status = SolutionStatus::Invalid;
        let fr = run(&mut g, 0, 2_000_000, |g, t| {
            if t % 20_000 == 0 {
                g.on_nav(&n, t)
            }
        });
        let pitch = ids_of(&fr, 311);
        assert!(pitch
            .iter()
            .all(|(_, m)| m.service_code == DataStatus::Invalid as u8));
        assert!(pitch.iter().all(|(t, _)| *t <= 1_000_000));
        let eed = ids_of(&fr, 1);
        assert_eq!(
            EmergencyEvent::from_message(&eed[0].1).unwrap().error_code,
            EED_NAV_INVALID
        );
    }

    #[test]
    fn nan_input_refused() {
        let mut g = Gateway::new(Config::default(), 0).unwrap();
        let mut n = nav(1);
        n.pitch_deg = f64::NAN;
        g.on_nav(&n, 0);
        let mut out = Vec::new();
        g.poll(0, &mut out);
        assert!(out.is_empty());
        assert_eq!(g.stats.rejected_inputs, 1);
    }

    #[test]
    fn node_services() {
        let cfg = Config {
            node_id: 7,
            ..Default::default()
        };
        let mut g = Gateway::new(cfg, 0).unwrap();
        let mut out = Vec::new();
        let req = |s: NodeService| s.to_message(0).unwrap().encode().unwrap();
        g.on_frame(&req(NodeService::IdsRequest { node_id: 7 }), 0, &mut out);
        let m = Message::decode(&out[0]).unwrap();
        assert_eq!(m.id.base, 129);
        assert!(matches!(
            NodeService::from_message(&m).unwrap().1,
            NodeService::IdsResponse {
                node_id: 7,
                distribution: 0,
                header_type: 0,
                ..
            }
        ));
        out.clear();
        g.on_frame(&req(NodeService::IdsRequest { node_id: 8 }), 0, &mut out);
        assert!(out.is_empty(), "not addressed to us");
        // TIS: 311 to 25 ms, accepted; 999 refused; 1 ms refused; 0 stops.
        for (id, ms, expect) in [
            (311, 25, TIS_OK),
            (999, 100, TIS_OUT_OF_RANGE),
            (311, 1, TIS_OUT_OF_RANGE),
            (312, 0, TIS_OK),
        ] {
            out.clear();
            g.on_frame(
                &req(NodeService::TisRequest {
                    node_id: 7,
                    can_id: id,
                    interval_ms: ms,
                }),
                0,
                &mut out,
            );
            let m = Message::decode(&out[0]).unwrap();
            assert_eq!(
                NodeService::from_message(&m).unwrap().1,
                NodeService::TisResponse {
                    node_id: 7,
                    result: expect
                }
            );
        }
        assert!(g.schedule().contains(&(311, 25_000)));
        assert!(g.schedule().contains(&(312, 0)));
        // TIS that would overload the bus: every 12.5 ms id to 5 ms at 125 kbit/s.
        let slow = Config {
            bitrate: 125_000,
            node_id: 7,
            ..Default::default()
        };
        let mut g2 = Gateway::new(slow, 0).unwrap();
        let mut res = Vec::new();
        for id in [300, 301, 302, 303, 304, 305] {
            res.push(g2.set_interval(id, 5, 0));
        }
        assert!(res.contains(&TIS_OUT_OF_RANGE));
        // Unsupported service (NIS) and garbage: ignored, no state change.
        out.clear();
        let nis = CanFrame::new(128, false, &[7, 0, 11, 9]).unwrap();
        g.on_frame(&nis, 0, &mut out);
        g.on_frame(&CanFrame::new(128, false, &[7, 99]).unwrap(), 0, &mut out);
        g.on_frame(&CanFrame::remote(128, false, 8).unwrap(), 0, &mut out);
        assert!(out.is_empty());
        assert_eq!(g.config().node_id, 7);
        // Someone else sending 311 is counted as a conflict.
        let other = Message {
            id: CanasId::std(311),
            node_id: 9,
            service_code: 0,
            message_code: 0,
            value: Value::Float(1.0),
        };
        g.on_frame(&other.encode().unwrap(), 0, &mut out);
        assert_eq!(g.stats.id_conflicts, 1);
    }

    #[test]
    fn sts_sends_everything_once() {
        let mut g = Gateway::new(Config::default(), 0).unwrap();
        g.on_nav(&nav(1), 0);
        let mut out = Vec::new();
        g.poll(0, &mut out);
        out.clear();
        g.poll(1000, &mut out);
        assert!(out.is_empty());
        let sts = NodeService::StsRequest { node_id: 1 }
            .to_message(0)
            .unwrap()
            .encode()
            .unwrap();
        g.on_frame(&sts, 1000, &mut out);
        g.poll(1000, &mut out);
        assert!(out.iter().any(|f| f.id == 1049));
    }

    #[test]
    fn redundancy_channel_uses_29_bit() {
        let cfg = Config {
            redundancy_channel: 1,
            ..Default::default()
        };
        let mut g = Gateway::new(cfg, 0).unwrap();
        g.on_nav(&nav(1), 0);
        let mut out = Vec::new();
        g.poll(0, &mut out);
        assert!(out.iter().any(|f| f.id == 0x10000 + 311 && f.extended));
        assert!(out.iter().all(|f| f.extended));
        // Node services stay on 11-bit channel 0.
        out.clear();
        let ids = NodeService::IdsRequest { node_id: 1 }
            .to_message(0)
            .unwrap()
            .encode()
            .unwrap();
        g.on_frame(&ids, 0, &mut out);
        assert_eq!((out[0].id, out[0].extended), (129, false));
    }

    #[test]
    fn failover_has_no_gap() {
        let mut g = Gateway::new(Config::default(), 0).unwrap();
        let fr = run(&mut g, 0, 1_000_000, |g, t| {
            if t % 20_000 == 0 {
                let mut n = nav((t / 20_000) as u32);
                if t >= 500_000 {
                    n.estimator_id = common::msg::name("eskf-b").unwrap();
                }
                // Source change with a 60 ms hole in the stream.
                if !(440_000..500_000).contains(&t) {
                    g.on_nav(&n, t)
                }
            }
        });
        let pitch = ids_of(&fr, 311);
        for w in pitch.windows(2) {
            assert!(w[1].0 - w[0].0 <= 12_500);
        }
        assert_eq!(g.stats.source_switches, 1);
    }

    proptest::proptest! {
        /// Random frames from the bus never panic, never change the node id, channel or
        /// bit rate, and change the schedule only through a well-formed TIS request to us.
        #[test]
        fn random_bus_frames_change_nothing_else(
            frames in proptest::collection::vec(
                (
                    proptest::prop_oneof![proptest::strategy::Just(128u32), 0u32..0x800],
                    proptest::bool::ANY,
                    proptest::prop_oneof![
                        proptest::collection::vec(proptest::num::u8::ANY, 0..=8),
                        // Well-formed and almost well-formed service requests to node 1.
                        proptest::array::uniform6(proptest::num::u8::ANY).prop_map(|b| {
                            vec![1, b[0] % 17, b[1] % 17, b[2], 0x01, b[3], b[4] % 2, b[5]]
                        }),
                    ],
                ),
                1..50,
            )
        ) {
            let mut g = Gateway::new(Config::default(), 0).unwrap();
            g.on_nav(&nav(1), 0);
            let mut out = Vec::new();
            for (id, ext, data) in frames {
                let id = if ext { id | 0x1_0000 } else { id };
                let f = CanFrame::new(id, ext, &data).unwrap();
                let before = g.schedule();
                g.on_frame(&f, 0, &mut out);
                g.poll(0, &mut out);
                if g.schedule() != before {
                    let m = Message::decode(&f).unwrap();
                    let tis = NodeService::from_message(&m).map(|(_, s)| s);
                    proptest::prop_assert!(
                        matches!(tis, Ok(NodeService::TisRequest { node_id: 1, .. })) && !ext && id == 128,
                        "schedule changed by {:?}", f
                    );
                }
            }
            proptest::prop_assert_eq!(g.config(), &Config::default());
            for f in &out {
                proptest::prop_assert!(Message::decode(f).is_ok());
            }
        }
    }
}
