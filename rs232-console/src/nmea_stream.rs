//! The NMEA output's timing: epochs on the UTC grid of the output rate, the solution
//! interpolated (or, briefly, predicted) to each epoch, and invalid epochs at the same
//! rate while the solution is stale.
//!
//! UTC comes from the receiver: the last `raw/gnss` fix gives the UTC of one sensor-clock
//! instant, so the sensor time of the epoch at UTC `E` is `t_fix + (E − UTC_fix)` (on the
//! leap-second-counting scale of [`crate::utc`]). The console's own monotonic clock is
//! tied to that scale at each new solution (its arrival time and sensor time), and runs
//! free from there while the solution is stale, so invalid epochs keep their grid.
//!
//! An epoch at `E` is sent once a solution at or after its sensor time has arrived
//! (linear interpolation between the two solutions around it), or, when none has after
//! [`NmeaStream::max_wait`], predicted from the latest solution by its velocity and
//! angular rate — never more than the staleness limit ahead; beyond it the epoch is
//! invalid.

use std::time::{Duration, Instant};

use common::geo::{meridian_radius, prime_vertical_radius, wrap_180, wrap_360};
use common::msg::{GnssFix, NavState, UtcTime};

use crate::nmea_out::{self, Epoch, NmeaConfig};
use crate::unit::Unit;
use crate::utc::LeapSeconds;

/// A GNSS fix older than this no longer gives satellites and DOPs, s.
const GNSS_CURRENT_S: f64 = 2.0;

/// The NMEA output stream of a session.
#[derive(Debug)]
pub struct NmeaStream {
    rate_hz: f64,
    cfg: NmeaConfig,
    stale_after_s: f64,
    leaps: LeapSeconds,
    /// Linear UTC µs of the next epoch.
    next: Option<i64>,
    /// Monotonic instant ↔ linear UTC µs.
    anchor: Option<(Instant, i64)>,
    last_nav_t: Option<u64>,
    last_fix_t: Option<u64>,
    /// Schedule while no UTC is known.
    local_next: Instant,
    first: bool,
    /// Epochs sent, epochs with an interpolated / predicted / no solution.
    pub counts: StreamCounts,
}

/// What the stream sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamCounts {
    /// Epochs sent.
    pub epochs: u64,
    /// … with the solution interpolated to the epoch.
    pub interpolated: u64,
    /// … with the solution predicted to the epoch.
    pub predicted: u64,
    /// … without a valid solution (stale, none, no UTC).
    pub invalid: u64,
}

impl NmeaStream {
    /// A stream at `rate_hz` of `cfg`'s sentences; solutions older than `stale_after_s`
    /// are not used.
    pub fn new(rate_hz: f64, cfg: NmeaConfig, stale_after_s: f64, now: Instant) -> Self {
        Self {
            rate_hz,
            cfg,
            stale_after_s,
            leaps: LeapSeconds::default(),
            next: None,
            anchor: None,
            last_nav_t: None,
            last_fix_t: None,
            local_next: now,
            first: true,
            counts: StreamCounts::default(),
        }
    }

    /// Output rate, Hz.
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    fn period_us(&self) -> i64 {
        (1e6 / self.rate_hz).round() as i64
    }

    /// How long after its UTC an epoch waits for a solution at or after it before the
    /// latest one is predicted: half a period, at most 150 ms.
    pub fn max_wait(&self) -> Duration {
        Duration::from_micros((self.period_us() / 2).min(150_000) as u64)
    }

    /// The sentences due at `now` (usually none or one epoch).
    pub fn poll(&mut self, unit: &dyn Unit, now: Instant) -> Vec<String> {
        let latest = unit.latest_selected();
        let gnss = unit.latest_gnss();
        let fresh = latest.filter(|(_, age)| *age <= self.stale_after_s);
        // UTC of the last fix on the linear scale, with its sensor time.
        let map = gnss.as_ref().and_then(|(g, age)| {
            let u = g.utc.filter(UtcTime::is_valid)?;
            Some((self.leaps.to_linear(&u), g.t_us, *age))
        });
        let ago = |age: f64| now.checked_sub(Duration::from_secs_f64(age.clamp(0.0, 3600.0)));
        if let (Some((n, age)), Some((lu, gt, _))) = (&fresh, map) {
            if self.last_nav_t != Some(n.t_us) {
                self.last_nav_t = Some(n.t_us);
                if let Some(at) = ago(*age) {
                    self.anchor = Some((at, lu + n.t_us as i64 - gt as i64));
                }
            }
        } else if let Some((lu, gt, age)) = map {
            // No current solution: each new fix of the receiver keeps the clock (until
            // then it runs on from the last anchor).
            if self.last_fix_t != Some(gt) {
                if let Some(at) = ago(age) {
                    self.anchor = Some((at, lu));
                }
            }
        }
        if let Some((_, gt, _)) = map {
            self.last_fix_t = Some(gt);
        }
        let Some((a_inst, a_u)) = self.anchor else {
            return self.poll_without_utc(gnss.as_ref().map(|g| &g.0), now);
        };
        let u_now = a_u + now.saturating_duration_since(a_inst).as_micros() as i64
            - a_inst.saturating_duration_since(now).as_micros() as i64;
        let period = self.period_us();
        let next = match self.next {
            // Time jumped (receiver time correction, clock anchored anew): resynchronise.
            Some(n) if u_now - n > 1_000_000 || n - u_now > period + 1_000_000 => {
                self.leaps.next_epoch(u_now - period, self.rate_hz)
            }
            Some(n) => n,
            None => self.leaps.next_epoch(u_now, self.rate_hz),
        };
        self.next = Some(next);
        if u_now < next {
            return Vec::new();
        }
        let waited = u_now - next;
        let mut kind = 0; // 0 invalid, 1 interpolated, 2 predicted
        let nav_at: Option<NavState> = match (&fresh, map) {
            (Some((n, _)), Some((lu, gt, _))) => {
                let t_e = gt as i64 + (next - lu);
                if n.t_us as i64 >= t_e {
                    kind = 1;
                    let (a, b) = unit.selected_around(t_e.max(0) as u64);
                    match (a, b) {
                        (Some(a), Some(b)) => Some(interpolate(&a, &b, t_e)),
                        (Some(a), None) => Some(predict(&a, t_e)),
                        (None, Some(b)) => Some(predict(&b, t_e)),
                        (None, None) => Some(predict(n, t_e)),
                    }
                } else if waited < self.max_wait().as_micros() as i64 {
                    return Vec::new();
                } else if (t_e - n.t_us as i64) as f64 * 1e-6 <= self.stale_after_s {
                    kind = 2;
                    Some(predict(n, t_e))
                } else {
                    None
                }
            }
            _ => None,
        };
        let g = gnss
            .as_ref()
            .filter(|(_, age)| *age <= GNSS_CURRENT_S)
            .map(|g| &g.0);
        let out = nmea_out::epoch(
            &Epoch {
                utc: Some(self.leaps.to_utc(next)),
                nav: nav_at.as_ref(),
                gnss: g,
                first: self.first,
            },
            &self.cfg,
        );
        self.first = false;
        self.counts.epochs += 1;
        match kind {
            1 => self.counts.interpolated += 1,
            2 => self.counts.predicted += 1,
            _ => self.counts.invalid += 1,
        }
        self.next = Some(self.leaps.next_epoch(next, self.rate_hz));
        out
    }

    /// No UTC known yet: invalid epochs with empty time fields at the rate.
    fn poll_without_utc(&mut self, gnss: Option<&GnssFix>, now: Instant) -> Vec<String> {
        if now < self.local_next {
            return Vec::new();
        }
        let period = Duration::from_micros(self.period_us() as u64);
        self.local_next += period;
        if self.local_next < now {
            self.local_next = now + period;
        }
        self.first = true;
        self.counts.epochs += 1;
        self.counts.invalid += 1;
        nmea_out::epoch(
            &Epoch {
                utc: None,
                nav: None,
                gnss,
                first: false,
            },
            &self.cfg,
        )
    }
}

fn lerp(a: f64, b: f64, w: f64) -> f64 {
    a + (b - a) * w
}

fn lerp3(a: [f64; 3], b: [f64; 3], w: f64) -> [f64; 3] {
    std::array::from_fn(|i| lerp(a[i], b[i], w))
}

/// The solution at sensor time `t_us` between `a` (before) and `b` (after), linearly
/// interpolated; angles along the shorter way. Status and flags are those of the worse
/// of the two.
pub fn interpolate(a: &NavState, b: &NavState, t_us: i64) -> NavState {
    let span = b.t_us as f64 - a.t_us as f64;
    if span <= 0.0 {
        return predict(a, t_us);
    }
    let w = ((t_us as f64 - a.t_us as f64) / span).clamp(0.0, 1.0);
    let worse = if a.status <= b.status { a } else { b };
    let mut n = a.clone();
    n.t_us = t_us.max(0) as u64;
    n.status = worse.status;
    n.flags = worse.flags;
    n.lat_deg = lerp(a.lat_deg, b.lat_deg, w);
    n.lon_deg = wrap_180(a.lon_deg + wrap_180(b.lon_deg - a.lon_deg) * w);
    n.height_m = lerp(a.height_m, b.height_m, w);
    n.vel_ned_mps = lerp3(a.vel_ned_mps, b.vel_ned_mps, w);
    n.sigma.pos_ned_m = lerp3(a.sigma.pos_ned_m, b.sigma.pos_ned_m, w);
    n.sigma.vel_ned_mps = lerp3(a.sigma.vel_ned_mps, b.sigma.vel_ned_mps, w);
    n.sigma.att_rad = lerp3(a.sigma.att_rad, b.sigma.att_rad, w);
    n.rate_body_rad_s = lerp3(a.rate_body_rad_s, b.rate_body_rad_s, w);
    n.roll_deg = wrap_180(a.roll_deg + wrap_180(b.roll_deg - a.roll_deg) * w);
    n.pitch_deg = lerp(a.pitch_deg, b.pitch_deg, w);
    n.yaw_deg = wrap_360(a.yaw_deg + wrap_180(b.yaw_deg - a.yaw_deg) * w);
    n
}

/// `n` carried to sensor time `t_us` (a fraction of a second): position by the NED
/// velocity on the WGS-84 curvilinear rates (Titterton & Weston, *Strapdown Inertial
/// Navigation Technology*, 2nd ed., eq. 3.79–3.81: φ̇ = vN/(M+h), λ̇ = vE/((N+h)cos φ),
/// ḣ = −vD), attitude by the body rates through the Euler-angle kinematics (same book,
/// eq. 3.52).
pub fn predict(n: &NavState, t_us: i64) -> NavState {
    let dt = (t_us as f64 - n.t_us as f64) * 1e-6;
    let mut p = n.clone();
    p.t_us = t_us.max(0) as u64;
    let lat = n.lat_deg.to_radians();
    let [vn, ve, vd] = n.vel_ned_mps;
    let m = meridian_radius(lat) + n.height_m;
    let nn = prime_vertical_radius(lat) + n.height_m;
    p.lat_deg = n.lat_deg + (vn * dt / m).to_degrees();
    let c = lat.cos();
    if c.abs() > 1e-6 {
        p.lon_deg = wrap_180(n.lon_deg + (ve * dt / (nn * c)).to_degrees());
    }
    p.height_m = n.height_m - vd * dt;
    let (phi, theta) = (n.roll_deg.to_radians(), n.pitch_deg.to_radians());
    let [wx, wy, wz] = n.rate_body_rad_s;
    if theta.cos().abs() > 1e-3 {
        let phi_dot = wx + (wy * phi.sin() + wz * phi.cos()) * theta.tan();
        let theta_dot = wy * phi.cos() - wz * phi.sin();
        let psi_dot = (wy * phi.sin() + wz * phi.cos()) / theta.cos();
        p.roll_deg = wrap_180(n.roll_deg + (phi_dot * dt).to_degrees());
        p.pitch_deg = (n.pitch_deg + (theta_dot * dt).to_degrees()).clamp(-90.0, 90.0);
        p.yaw_deg = wrap_360(n.yaw_deg + (psi_dot * dt).to_degrees());
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nav(t_us: u64, lat: f64, lon: f64, yaw: f64) -> NavState {
        NavState {
            t_us,
            lat_deg: lat,
            lon_deg: lon,
            yaw_deg: yaw,
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn interpolation_takes_the_short_way_round() {
        let a = nav(1_000_000, 10.0, 179.9, 359.0);
        let b = nav(1_100_000, 10.1, -179.9, 3.0);
        let m = interpolate(&a, &b, 1_050_000);
        assert!((m.lat_deg - 10.05).abs() < 1e-12);
        assert!((m.lon_deg.abs() - 180.0).abs() < 1e-9, "{}", m.lon_deg);
        assert!((m.yaw_deg - 1.0).abs() < 1e-9, "{}", m.yaw_deg);
    }

    #[test]
    fn prediction_moves_by_the_velocity() {
        let mut a = nav(0, 0.0, 0.0, 90.0);
        a.vel_ned_mps = [100.0, 0.0, -10.0];
        a.rate_body_rad_s = [0.0, 0.0, 0.1];
        let p = predict(&a, 1_000_000);
        let north_m = (p.lat_deg).to_radians() * meridian_radius(0.0);
        assert!((north_m - 100.0).abs() < 1e-6, "{north_m}");
        assert!((p.height_m - 10.0).abs() < 1e-9);
        assert!((p.yaw_deg - (90.0 + 0.1f64.to_degrees())).abs() < 1e-9);
    }
}
