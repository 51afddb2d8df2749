//! Properties of the NMEA output, over arbitrary solutions and epoch sequences (valid,
//! invalid, stale, across UTC midnight, year ends and the leap second of 2016-12-31):
//! every sentence is `$…*hh` CR LF with a correct checksum, at most 82 characters (and
//! within its documented maximum, which the baud budget uses), and its fields parse back
//! to the values; a stream keeps one epoch per period on the UTC grid whatever the
//! solution does, and never shows a position for an invalid or stale solution.

use std::time::{Duration, Instant};

use common::msg::*;
use proptest::prelude::*;
use rs232_console::command::CaptureKind;
use rs232_console::nmea_out::{epoch, Epoch, NmeaConfig, Sentence, MAX_SENTENCE_LEN};
use rs232_console::nmea_stream::NmeaStream;
use rs232_console::unit::*;
use rs232_console::utc::LeapSeconds;

/// Checks framing and checksum; returns the fields (after `$`, before `*`).
fn fields(s: &str) -> Vec<String> {
    assert!(s.len() <= MAX_SENTENCE_LEN, "{} chars: {s:?}", s.len());
    assert!(s.is_ascii(), "{s:?}");
    assert!(s.starts_with('$') && s.ends_with("\r\n"), "{s:?}");
    let body_end = s.len() - 5;
    assert_eq!(&s[body_end..body_end + 1], "*", "{s:?}");
    let body = &s[1..body_end];
    let ck = body.bytes().fold(0u8, |a, b| a ^ b);
    assert_eq!(format!("{ck:02X}"), &s[body_end + 1..body_end + 3], "{s:?}");
    assert!(!body.contains(['$', '*', '\r', '\n']), "{s:?}");
    body.split(',').map(String::from).collect()
}

fn kind(f: &[String]) -> &str {
    let t = f[0].as_str();
    if ["PSRFEPE", "PASHR", "PUAVATT"].contains(&t) {
        t
    } else {
        &t[2..]
    }
}

fn sentence_of(k: &str) -> Sentence {
    *Sentence::ALL
        .iter()
        .find(|s| s.name() == k)
        .unwrap_or_else(|| panic!("unknown sentence {k}"))
}

fn latlon(v: &str, h: &str, deg_digits: usize) -> f64 {
    let d: f64 = v[..deg_digits].parse().unwrap();
    let m: f64 = v[deg_digits..].parse().unwrap();
    assert!(m < 60.0, "{v}");
    let x = d + m / 60.0;
    if h == "S" || h == "W" {
        -x
    } else {
        x
    }
}

fn f(x: &str) -> f64 {
    x.parse().unwrap_or_else(|_| panic!("not a number: {x:?}"))
}

fn time_text(u: &UtcTime) -> String {
    format!(
        "{:02}{:02}{:02}.{:02}",
        u.hour,
        u.minute,
        u.second,
        u.nanos / 10_000_000
    )
}

fn ang_diff(a: f64, b: f64) -> f64 {
    common::geo::wrap_180(a - b).abs()
}

/// A UTC: any day, or the last seconds of a day / year / the leap-second day of 2016.
fn utc() -> impl Strategy<Value = UtcTime> {
    let any = (
        1990u16..2100,
        1u8..=12,
        1u8..=28,
        0u8..24,
        0u8..60,
        0u8..60,
        0u32..100,
    )
        .prop_map(|(year, month, day, hour, minute, second, cs)| UtcTime {
            year,
            month,
            day,
            hour,
            minute,
            second,
            nanos: cs * 10_000_000,
        });
    let edge = (0usize..3, 57u8..=60, 0u32..100).prop_map(|(which, second, cs)| {
        let (year, month, day) = [(2016, 12, 31), (2026, 12, 31), (2027, 2, 28)][which];
        UtcTime {
            year,
            month,
            day,
            hour: 23,
            minute: 59,
            // Second 60 only on the leap-second day.
            second: if which == 0 { second } else { second.min(59) },
            nanos: cs * 10_000_000,
        }
    });
    prop_oneof![any, edge]
}

fn nav_state() -> impl Strategy<Value = NavState> {
    (
        (-90.0f64..=90.0, -180.0f64..=180.0, -500.0f64..12_000.0),
        (-120.0f64..120.0, -120.0f64..120.0, -30.0f64..30.0),
        (-180.0f64..=180.0, -90.0f64..=90.0, -720.0f64..720.0),
        (0.0f64..500.0, 0.0f64..500.0, 0.0f64..0.5),
        (0u32..(1 << 17), 0u8..4),
    )
        .prop_map(|(p, v, a, s, (flags, st))| NavState {
            t_us: 5_000_000,
            status: [
                SolutionStatus::Invalid,
                SolutionStatus::Aligning,
                SolutionStatus::Degraded,
                SolutionStatus::Valid,
            ][st as usize],
            flags: NavFlags(flags),
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            lat_deg: p.0,
            lon_deg: p.1,
            height_m: p.2,
            vel_ned_mps: [v.0, v.1, v.2],
            roll_deg: a.0,
            pitch_deg: a.1,
            yaw_deg: a.2,
            sigma: NavSigma {
                pos_ned_m: [s.0, s.1, s.0 * 1.5],
                vel_ned_mps: [s.2, s.2, s.2],
                att_rad: [s.2 * 0.1, s.2 * 0.2, s.2],
                ..Default::default()
            },
            ..Default::default()
        })
}

fn gnss() -> impl Strategy<Value = Option<GnssFix>> {
    proptest::option::of(
        (0u8..40, 0.5f64..30.0, -100.0f64..100.0).prop_map(|(n, dop, sep)| GnssFix {
            num_sv: n,
            hdop: Some(dop),
            pdop: Some(dop * 1.5),
            vdop: Some(dop * 1.2),
            height_ellipsoid_m: 100.0,
            height_msl_m: Some(100.0 - sep),
            fix: FixType::Fix3D,
            ..Default::default()
        }),
    )
}

/// One epoch: every sentence checked and parsed back.
fn check_epoch(e: &Epoch<'_>, cfg: &NmeaConfig) {
    let out = epoch(e, cfg);
    let nav = e.nav;
    let flags = nav.map_or(NavFlags(0), |n| n.flags);
    let pos_ok = nav.is_some_and(|n| {
        flags.has(NavFlags::POSITION_VALID) && n.status >= SolutionStatus::Degraded
    });
    let hgt_ok = pos_ok && flags.has(NavFlags::HEIGHT_VALID);
    let vel_ok = pos_ok && flags.has(NavFlags::VELOCITY_VALID);
    let att_ok = nav.is_some_and(|n| {
        flags.has(NavFlags::ATTITUDE_VALID) && n.status >= SolutionStatus::Aligning
    });
    let hdg_ok = att_ok && flags.has(NavFlags::HEADING_VALID);
    let tf = e.utc.as_ref().map_or(String::new(), time_text);
    let sep = e
        .gnss
        .and_then(|g| g.height_msl_m.map(|m| g.height_ellipsoid_m - m))
        .unwrap_or(0.0);
    let mut seen = Vec::new();
    for s in &out {
        let fl = fields(s);
        let k = kind(&fl).to_string();
        assert!(
            s.len() <= sentence_of(&k).max_len(),
            "{s:?} over its max length"
        );
        seen.push(sentence_of(&k));
        match k.as_str() {
            "GGA" => {
                assert_eq!(fl[1], tf);
                if pos_ok {
                    let n = nav.unwrap();
                    assert!(
                        (latlon(&fl[2], &fl[3], 2) - n.lat_deg).abs() < 1e-7 + 1e-9,
                        "{s}"
                    );
                    assert!(
                        ang_diff(latlon(&fl[4], &fl[5], 3), n.lon_deg) < 1e-7 + 1e-9,
                        "{s}"
                    );
                    assert!(["1", "6"].contains(&fl[6].as_str()), "{s}");
                    if hgt_ok {
                        let h = f(&fl[9]) + f(&fl[11]);
                        assert!(
                            (h - n.height_m).abs() <= 0.1 + 1e-9,
                            "{s} vs {}",
                            n.height_m
                        );
                        assert!((f(&fl[11]) - sep).abs() <= 0.05 + 1e-9);
                    } else {
                        assert_eq!(fl[9], "");
                    }
                } else {
                    assert_eq!(&fl[2..7], &["", "", "", "", "0"], "{s}");
                    assert_eq!(fl[9], "", "{s}");
                }
            }
            "RMC" => {
                assert_eq!(fl[1], tf);
                assert_eq!(fl[2], if pos_ok { "A" } else { "V" });
                let date = e.utc.map_or(String::new(), |u| {
                    format!("{:02}{:02}{:02}", u.day, u.month, u.year % 100)
                });
                assert_eq!(fl[9], date);
                if vel_ok {
                    let [vn, ve, _] = nav.unwrap().vel_ned_mps;
                    let kn = vn.hypot(ve) * 3600.0 / 1852.0;
                    assert!((f(&fl[7]) - kn).abs() <= 0.005 + 1e-9, "{s}");
                    let tr = common::geo::wrap_360(ve.atan2(vn).to_degrees());
                    assert!(ang_diff(f(&fl[8]), tr) <= 0.05 + 1e-9, "{s}");
                    assert!(f(&fl[8]) < 360.0);
                } else {
                    assert_eq!((fl[7].as_str(), fl[8].as_str()), ("", ""));
                }
                if !pos_ok {
                    assert_eq!(
                        (fl[3].as_str(), fl[5].as_str(), fl[12].as_str()),
                        ("", "", "N")
                    );
                }
            }
            "VTG" => {
                if vel_ok {
                    let [vn, ve, _] = nav.unwrap().vel_ned_mps;
                    assert!(
                        (f(&fl[7]) - vn.hypot(ve) * 3.6).abs() <= 0.005 + 1e-9,
                        "{s}"
                    );
                } else {
                    assert_eq!(fl[7], "");
                }
            }
            "GSA" => {
                let fix = if !pos_ok {
                    "1"
                } else if hgt_ok {
                    "3"
                } else {
                    "2"
                };
                assert_eq!(fl[2], fix, "{s}");
                assert_eq!(fl.len(), 18);
            }
            "ZDA" => {
                let u = e.utc.unwrap();
                assert_eq!(fl[1], tf);
                assert_eq!(
                    (f(&fl[2]) as u8, f(&fl[3]) as u8, f(&fl[4]) as u16),
                    (u.day, u.month, u.year)
                );
            }
            "PASHR" => {
                assert!(att_ok, "{s}");
                let n = nav.unwrap();
                assert_eq!(fl[1], tf);
                assert_eq!(fl[3], "T");
                assert!(ang_diff(f(&fl[4]), n.roll_deg) <= 0.005 + 1e-9, "{s}");
                assert!((f(&fl[5]) - n.pitch_deg).abs() <= 0.005 + 1e-9, "{s}");
                if hdg_ok {
                    assert!(ang_diff(f(&fl[2]), n.yaw_deg) <= 0.005 + 1e-9, "{s}");
                    assert!(f(&fl[2]) < 360.0);
                } else {
                    assert_eq!(fl[2], "");
                }
                assert_eq!(fl[6], "", "heave is not estimated");
                assert!((f(&fl[7]) - n.sigma.att_rad[0].to_degrees()).abs() <= 0.0005 + 1e-9);
                assert_eq!(
                    fl[11],
                    if n.status == SolutionStatus::Valid {
                        "1"
                    } else {
                        "0"
                    }
                );
            }
            "HDT" => {
                assert!(hdg_ok);
                let h = f(&fl[1]);
                assert!(
                    h < 360.0 && ang_diff(h, nav.unwrap().yaw_deg) <= 0.05 + 1e-9,
                    "{s}"
                );
            }
            "GST" => {
                assert_eq!(fl[1], tf);
                if pos_ok {
                    let sg = nav.unwrap().sigma.pos_ned_m;
                    assert!((f(&fl[6]) - sg[0]).abs() <= 0.005 + 1e-9, "{s}");
                    assert!((f(&fl[7]) - sg[1]).abs() <= 0.005 + 1e-9, "{s}");
                    assert!(f(&fl[3]) >= f(&fl[4]));
                } else {
                    assert!(fl[2..].iter().all(String::is_empty), "{s}");
                }
            }
            "PSRFEPE" => {
                assert_eq!(fl[1], tf);
                assert_eq!(fl[2], if pos_ok { "A" } else { "V" });
                if pos_ok {
                    let sg = nav.unwrap().sigma.pos_ned_m;
                    let r95 = 2.4477 * ((sg[0] * sg[0] + sg[1] * sg[1]) / 2.0).sqrt();
                    assert!((f(&fl[4]) - r95).abs() <= 0.05 + 1e-9, "{s}");
                } else {
                    assert!(fl[3..].iter().all(String::is_empty), "{s}");
                }
            }
            "XDR" => {
                assert!(att_ok);
                assert!((f(&fl[2]) - nav.unwrap().pitch_deg).abs() <= 0.05 + 1e-9);
            }
            "PUAVATT" => {
                let st = fl[5].as_str();
                match nav {
                    None => assert_eq!(st, "X"),
                    Some(n) => {
                        assert!(ang_diff(f(&fl[2]), n.roll_deg) <= 0.005 + 1e-9);
                        assert_eq!(st, ["X", "A", "D", "V"][n.status as usize], "{s}");
                    }
                }
            }
            other => panic!("unexpected {other}"),
        }
    }
    // Documented order, GGA present, attitude sentences only with a valid attitude.
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    assert!(seen.contains(&Sentence::Gga));
    let expected: Vec<_> = cfg
        .sentences
        .iter()
        .copied()
        .filter(|s| match s {
            _ if e.first => matches!(s, Sentence::Epe | Sentence::Zda | Sentence::Gga),
            Sentence::Pashr | Sentence::Xdr => att_ok,
            Sentence::Hdt => hdg_ok,
            _ => true,
        })
        .collect();
    assert_eq!(seen, expected);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn every_epoch_is_well_formed_and_parses_back(
        u in utc(),
        nav in proptest::option::of(nav_state()),
        g in gnss(),
        first in proptest::bool::weighted(0.1),
        tp in "[A-Z]{2}", th in prop_oneof![Just("GN"), Just("GP"), Just("HC")],
    ) {
        let cfg = NmeaConfig {
            talkers: rs232_console::nmea_out::Talkers::new(&tp, th, "II").unwrap(),
            ..Default::default()
        };
        let e = Epoch { utc: Some(u), nav: nav.as_ref(), gnss: g.as_ref(), first };
        check_epoch(&e, &cfg);
    }
}

/// A scripted unit: the test sets what the console sees.
#[derive(Default)]
struct Script {
    history: Vec<(NavState, Instant)>,
    gnss: Option<(GnssFix, Instant)>,
    now: Option<Instant>,
}

impl Unit for Script {
    fn snapshot(&self) -> Snapshot {
        Snapshot::default()
    }
    fn latest_selected(&self) -> Option<(NavState, f64)> {
        let now = self.now?;
        self.history
            .last()
            .map(|(n, t)| (n.clone(), now.duration_since(*t).as_secs_f64()))
    }
    fn latest_gnss(&self) -> Option<(GnssFix, f64)> {
        let now = self.now?;
        self.gnss
            .as_ref()
            .map(|(g, t)| (*g, now.duration_since(*t).as_secs_f64()))
    }
    fn selected_around(&self, t_us: u64) -> (Option<NavState>, Option<NavState>) {
        let i = self.history.partition_point(|(n, _)| n.t_us <= t_us);
        (
            i.checked_sub(1).map(|j| self.history[j].0.clone()),
            self.history.get(i).map(|x| x.0.clone()),
        )
    }
    fn select(&mut self, _: Option<&str>) -> Result<String, UnitError> {
        Err(UnitError::Busy)
    }
    fn param_get(&mut self, _: &str, _: Option<&str>) -> Result<Vec<(String, String)>, UnitError> {
        Err(UnitError::Busy)
    }
    fn param_set(&mut self, _: &str, _: &str, _: &str) -> Result<String, UnitError> {
        Err(UnitError::Busy)
    }
    fn reset(&mut self, _: &str) -> Result<String, UnitError> {
        Err(UnitError::Busy)
    }
    fn calibration(&self) -> Vec<(String, String)> {
        Vec::new()
    }
    fn cal_load(&mut self, _: &str) -> Result<String, UnitError> {
        Err(UnitError::Busy)
    }
    fn cal_capture_start(&mut self, _: CaptureKind, _: f64, _: &str) -> Result<(), UnitError> {
        Err(UnitError::Busy)
    }
    fn cal_capture_poll(&mut self) -> Option<Result<CaptureProgress, UnitError>> {
        None
    }
}

#[derive(Debug, Clone, Copy)]
enum Phase {
    /// The solution is valid and arrives every 20 ms.
    Valid,
    /// The solution arrives but is invalid (aligning estimator).
    Invalid,
    /// Nothing arrives (the estimator stopped); GNSS fixes still do if the flag is set.
    Stale(bool),
}

fn phase() -> impl Strategy<Value = (Phase, u64)> {
    (
        prop_oneof![
            Just(Phase::Valid),
            Just(Phase::Invalid),
            Just(Phase::Stale(true)),
            Just(Phase::Stale(false))
        ],
        200u64..2500,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn a_stream_keeps_the_grid_through_any_sequence(
        start in utc(),
        rate in prop_oneof![Just(1.0), Just(2.0), Just(5.0), Just(10.0)],
        phases in proptest::collection::vec(phase(), 1..6),
    ) {
        let cfg = NmeaConfig::default();
        let mut leaps = LeapSeconds::default();
        let u0 = leaps.to_linear(&start);
        let t0 = Instant::now();
        let mut s = NmeaStream::new(rate, cfg.clone(), 0.5, t0);
        let mut unit = Script::default();
        let mut all: Vec<String> = Vec::new();
        let mut epochs: Vec<(i64, bool)> = Vec::new(); // (linear UTC, valid position)
        let mut ms = 0u64;
        let (lat, lon) = (47.25, -122.5);
        for (p, dur) in phases {
            for _ in 0..dur / 5 {
                ms += 5;
                let now = t0 + Duration::from_millis(ms);
                unit.now = Some(now);
                let t_us = 10_000_000 + ms * 1000;
                if ms % 20 == 0 && !matches!(p, Phase::Stale(_)) {
                    let valid = matches!(p, Phase::Valid);
                    unit.history.push((NavState {
                        t_us,
                        status: if valid { SolutionStatus::Valid } else { SolutionStatus::Aligning },
                        flags: NavFlags(if valid {
                            NavFlags::POSITION_VALID | NavFlags::HEIGHT_VALID | NavFlags::VELOCITY_VALID
                                | NavFlags::ATTITUDE_VALID | NavFlags::HEADING_VALID
                        } else { 0 }),
                        quat_nb: [1.0, 0.0, 0.0, 0.0],
                        lat_deg: lat,
                        lon_deg: lon,
                        height_m: 250.0,
                        vel_ned_mps: [0.5, -0.5, 0.0],
                        yaw_deg: 359.99,
                        ..Default::default()
                    }, now));
                }
                if ms % 200 == 0 && !matches!(p, Phase::Stale(false)) {
                    let label = leaps.to_utc(u0 + (ms * 1000) as i64);
                    unit.gnss = Some((GnssFix {
                        t_us,
                        utc: Some(label),
                        fix: FixType::Fix3D,
                        num_sv: 12,
                        height_ellipsoid_m: 250.0,
                        height_msl_m: Some(200.0),
                        hdop: Some(0.8),
                        ..Default::default()
                    }, now));
                }
                for l in s.poll(&unit, now) {
                    let fl = fields(&l);
                    if kind(&fl) == "GGA" && !fl[1].is_empty() {
                        // The date from the ZDA of the same epoch.
                        let zda = all.iter().rev().find(|x| x.contains("ZDA")).unwrap();
                        let z = fields(zda);
                        prop_assert_eq!(&z[1], &fl[1]);
                        let t = &fl[1];
                        let u = UtcTime {
                            year: f(&z[4]) as u16, month: f(&z[3]) as u8, day: f(&z[2]) as u8,
                            hour: t[0..2].parse().unwrap(), minute: t[2..4].parse().unwrap(),
                            second: t[4..6].parse().unwrap(),
                            nanos: t[7..9].parse::<u32>().unwrap() * 10_000_000,
                        };
                        let valid = fl[6] != "0";
                        if valid {
                            prop_assert!((latlon(&fl[2], &fl[3], 2) - lat).abs() < 1e-5, "{}", l);
                            prop_assert!((latlon(&fl[4], &fl[5], 3) - lon).abs() < 1e-5, "{}", l);
                        } else {
                            prop_assert_eq!(&fl[2], "");
                        }
                        epochs.push((leaps.to_linear(&u), valid));
                    }
                    all.push(l);
                }
            }
        }
        // Epoch times: on the grid of the rate, one period apart — stale or not — after
        // the first UTC arrived (the first fix is at 200 ms).
        let period = (1e6 / rate) as i64;
        for w in epochs.windows(2) {
            prop_assert_eq!(w[1].0 - w[0].0, period, "{:?}", w);
        }
        for (t, _) in &epochs {
            let lab = leaps.to_utc(*t);
            prop_assert_eq!(i64::from(lab.nanos / 1000) % period.min(1_000_000), 0, "{:?}", lab);
        }
        if let Some((last, _)) = epochs.last() {
            // Still sending at the end, whatever the last phase was.
            let u_end = u0 + (ms * 1000) as i64;
            prop_assert!(*last >= u_end - period - 200_000, "last epoch {} µs before the end", u_end - last);
            // The first epoch with UTC is the time-only one.
            let first_gga = all.iter().position(|l| l.contains("GGA,") && !l.contains("GGA,,")).unwrap();
            prop_assert!(!all[..first_gga].iter().rev().take_while(|l| !l.contains("GGA")).any(|l| l.contains("RMC")));
        }
    }
}
