//! The console driven line by line as a technician would, against a scripted unit.

mod support;

use std::time::{Duration, Instant};

use rs232_console::session::{Session, SessionConfig};
use support::FakeUnit;

fn say(s: &mut Session, u: &mut FakeUnit, line: &str, now: Instant) -> String {
    s.input(format!("{line}\r").as_bytes(), u, now).concat()
}

#[test]
fn help_status_nav_version() {
    let t0 = Instant::now();
    let mut u = FakeUnit::new();
    let mut s = Session::new(SessionConfig::default(), t0);
    let h = say(&mut s, &mut u, "help", t0);
    for c in [
        "status",
        "stream",
        "select",
        "param",
        "cal capture",
        "nmea",
        "unlock",
    ] {
        assert!(h.contains(c), "help lacks {c}: {h}");
    }
    let st = say(&mut s, &mut u, "status", t0);
    assert!(st.contains("selected: eskf-a (eskf, Valid)"), "{st}");
    assert!(st.contains("alignment: aligned"));
    assert!(st.contains("gnss: Fix3D 11 sats hdop 0.9"));
    assert!(st.contains("imu 500.0 Hz"));
    let n = say(&mut s, &mut u, "nav", t0);
    assert!(n.contains("r+30.00 p+2.50 y095.00"), "{n}");
    // The height says its datum, and MSL through the fix's geoid separation (620 − 575).
    assert!(n.contains("h620.0m ellipsoid (575.0m MSL)"), "{n}");
    let h = say(&mut s, &mut u, "help nmea", t0);
    assert!(h.contains("XDR") && h.contains("PASHR"), "{h}");
    assert!(say(&mut s, &mut u, "version", t0).contains("schema 1"));
    assert!(
        say(&mut s, &mut u, "frobnicate", t0).starts_with("error: unknown command `frobnicate`")
    );
}

#[test]
fn json_output_is_one_object_per_line() {
    let t0 = Instant::now();
    let mut u = FakeUnit::new();
    let mut s = Session::new(SessionConfig::default(), t0);
    say(&mut s, &mut u, "format json", t0);
    for cmd in [
        "status",
        "nav",
        "estimators",
        "help",
        "param get eskf-a",
        "bogus",
    ] {
        let out = say(&mut s, &mut u, cmd, t0);
        let lines: Vec<_> = out.split("\r\n").filter(|l| !l.is_empty()).collect();
        assert_eq!(lines.len(), 1, "{cmd}: {out}");
        let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
        assert_eq!(v["ok"], cmd != "bogus", "{cmd}: {v}");
    }
    let v: serde_json::Value = serde_json::from_str(say(&mut s, &mut u, "nav", t0).trim()).unwrap();
    assert_eq!(v["estimator"], "eskf-a");
    assert_eq!(v["roll_deg"], 30.0);
    let v: serde_json::Value =
        serde_json::from_str(say(&mut s, &mut u, "estimators", t0).trim()).unwrap();
    assert_eq!(v["estimators"][0]["selected"], true);
    assert_eq!(v["estimators"][1]["id"], "thesis-a");
}

#[test]
fn privileged_commands_need_service_mode() {
    let t0 = Instant::now();
    let mut u = FakeUnit::new();
    let cfg = SessionConfig {
        service_code: "1234".into(),
        service_idle: Duration::from_secs(60),
        ..Default::default()
    };
    let mut s = Session::new(cfg, t0);
    for cmd in [
        "select eskf-a",
        "select auto",
        "param set eskf-a gnss_gate 3",
        "reset eskf-a",
        "cal load x.toml",
        "cal capture mag 10 m.csv",
    ] {
        assert!(
            say(&mut s, &mut u, cmd, t0).contains("enter service mode first"),
            "{cmd}"
        );
    }
    assert!(
        u.actions.is_empty(),
        "nothing may reach the unit while locked: {:?}",
        u.actions
    );
    // Reading is allowed.
    assert!(say(&mut s, &mut u, "param get eskf-a gnss_gate", t0).contains("eskf-a.gnss_gate = 5"));
    assert!(say(&mut s, &mut u, "unlock 0000", t0).contains("wrong service code"));
    assert!(say(&mut s, &mut u, "unlock 1234", t0).contains("service mode on"));
    assert!(say(&mut s, &mut u, "select eskf-a", t0).contains("selected eskf-a"));
    assert!(say(&mut s, &mut u, "select nope", t0).contains("error: no such estimator `nope`"));
    assert!(say(&mut s, &mut u, "reset eskf-a", t0).contains("did not answer"));
    assert_eq!(u.actions.len(), 3);
    // Idle timeout relocks.
    let later = t0 + Duration::from_secs(61);
    assert!(say(&mut s, &mut u, "select auto", later).contains("enter service mode first"));
    // Three wrong codes block unlocking for a minute, even with the right code.
    for _ in 0..3 {
        say(&mut s, &mut u, "unlock bad", later);
    }
    assert!(say(&mut s, &mut u, "unlock 1234", later).contains("blocked"));
    assert!(say(
        &mut s,
        &mut u,
        "unlock 1234",
        later + Duration::from_secs(61)
    )
    .contains("service mode on"));
    assert!(
        say(&mut s, &mut u, "lock", later + Duration::from_secs(62)).contains("service mode off")
    );
}

#[test]
fn garbage_long_lines_and_floods_get_errors_and_console_keeps_working() {
    let t0 = Instant::now();
    let mut u = FakeUnit::new();
    let mut s = Session::new(SessionConfig::default(), t0);
    let out = s
        .input(&[0xff, 0x00, 0x13, 0x80, b'\r'], &mut u, t0)
        .concat();
    assert!(out.contains("non-text input"), "{out}");
    let long = vec![b'x'; 10_000];
    let out = s.input(&long, &mut u, t0).concat();
    assert!(out.is_empty(), "nothing until the line ends");
    let out = s.input(b"\r", &mut u, t0).concat();
    assert!(out.contains("longer than 256"), "{out}");
    // 1000 lines in one burst: one flood error, no more than the limit executed.
    let t1 = t0 + Duration::from_secs(2);
    let flood = "version\r".repeat(1000);
    let out = s.input(flood.as_bytes(), &mut u, t1);
    let floods = out.iter().filter(|l| l.contains("input flood")).count();
    let answered = out.iter().filter(|l| l.contains("schema")).count();
    assert_eq!(floods, 1);
    assert_eq!(answered, 20);
    // Next second: works again.
    let out = say(&mut s, &mut u, "version", t1 + Duration::from_secs(1));
    assert!(out.contains("schema"), "{out}");
}

#[test]
fn streams_and_nmea_at_their_rates() {
    let t0 = Instant::now();
    let mut u = FakeUnit::new();
    let mut s = Session::new(SessionConfig::default(), t0);
    say(&mut s, &mut u, "stream nav 10", t0);
    let mut n = 0;
    for k in 0..1000 {
        let now = t0 + Duration::from_millis(k);
        n += s
            .tick(&mut u, now)
            .iter()
            .filter(|l| l.starts_with("nav "))
            .count();
    }
    assert!((9..=11).contains(&n), "{n} nav lines in 1 s at 10 Hz");
    say(&mut s, &mut u, "stream off", t0);
    assert!(s.tick(&mut u, t0 + Duration::from_secs(5)).is_empty());
    let t5 = t0 + Duration::from_secs(5);
    say(&mut s, &mut u, "nmea on 2", t5);
    assert!(s.banner().is_empty(), "no banner in NMEA mode");
    let t_nav0 = u.snap.selected.as_ref().unwrap().0.nav.t_us;
    let mut sentences = Vec::new();
    for k in 0..1000u64 {
        // The solution advances with the clock (sensor µs = console ms).
        u.snap.selected.as_mut().unwrap().0.nav.t_us = t_nav0 + k * 1000;
        sentences.extend(s.tick(&mut u, t5 + Duration::from_millis(k)));
    }
    let gga: Vec<_> = sentences
        .iter()
        .filter(|l| l.starts_with("$GNGGA"))
        .collect();
    assert_eq!(gga.len(), 2, "{sentences:?}");
    // UTC from the fix (10:20:30.000 at sensor 12.300 s), on the 2 Hz grid.
    assert!(gga[0].starts_with("$GNGGA,102030.50,"), "{}", gga[0]);
    // The solution at the epoch (49.8 m/s east moves it 0.03 m in the 0.7 ms between the
    // sample and the epoch); no altitude: the fake's height is not flagged valid.
    assert!(
        gga[1].starts_with("$GNGGA,102031.00,5006.00000,N,01415.5999"),
        "{}",
        gga[1]
    );
    assert!(gga[1].contains(",E,1,11,0.9,,M,,M,,*"), "{}", gga[1]);
    assert!(sentences.iter().any(|l| l.starts_with("$GNHDT,95.0,T*")));
    assert!(sentences
        .iter()
        .any(|l| l.starts_with("$PASHR,102031.00,95.00,T,30.00,2.50,")));
    // Stale solution: the console keeps sending, at the rate, with empty fields.
    u.snap.selected.as_mut().unwrap().1 = 3.0;
    let out: Vec<_> = (0..1000)
        .flat_map(|k| {
            s.tick(
                &mut u,
                t0 + Duration::from_secs(7) + Duration::from_millis(k),
            )
        })
        .collect();
    let gga: Vec<_> = out.iter().filter(|l| l.starts_with("$GNGGA")).collect();
    // The epochs of the second without ticks come at once, then 2 a second.
    assert!((2..=4).contains(&gga.len()), "{out:?}");
    assert!(gga.iter().all(|l| l.contains(",,,,,0,")), "{gga:?}");
    assert!(out
        .iter()
        .any(|l| l.starts_with("$GNRMC,") && l.contains(",V,,,,,,,")));
    assert!(out.iter().all(|l| !l.contains("HDT")));
}

#[test]
fn nmea_rate_must_fit_the_baud_rate() {
    let t0 = Instant::now();
    let mut u = FakeUnit::new();
    let cfg = SessionConfig {
        baud: 4800,
        ..Default::default()
    };
    let mut s = Session::new(cfg, t0);
    let out = say(&mut s, &mut u, "nmea on 5", t0);
    assert!(out.starts_with("error: NMEA at 5 Hz needs"), "{out}");
    assert!(out.contains("4800 baud carries 480 bytes/s"), "{out}");
    assert!(!s.nmea_on());
    let cfg = SessionConfig {
        baud: 4800,
        nmea: rs232_console::nmea_out::NmeaConfig {
            sentences: rs232_console::nmea_out::NmeaConfig::parse_sentences("RMC,GGA").unwrap(),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut s = Session::new(cfg, t0);
    let out = say(&mut s, &mut u, "nmea on 2", t0);
    assert!(out.contains("NMEA output at 2 Hz: RMC,GGA"), "{out}");
}

#[test]
fn capture_reports_progress_and_result() {
    let t0 = Instant::now();
    let mut u = FakeUnit::new();
    let mut s = Session::new(SessionConfig::default(), t0);
    say(&mut s, &mut u, "unlock uavnav", t0);
    let out = say(&mut s, &mut u, "cal capture accel 60 /tmp/acc.csv", t0);
    assert!(out.contains("capturing accel for 60 s"), "{out}");
    let mut all = String::new();
    for k in 0..20 {
        all += &s.tick(&mut u, t0 + Duration::from_secs(k)).concat();
    }
    assert!(all.contains("capture accel done"), "{all}");
    assert!(all.contains("NOT sufficient"), "{all}");
}
