//! The `nmea:` source end to end: a recorded receiver stream served over TCP
//! (`nmea:tcp:HOST:PORT`) comes out as the GnssFix values its sentences state; bad
//! sentences are counted and the source keeps going.

use std::io::Write;
use std::net::TcpListener;
use std::thread;
use std::time::{Duration, Instant};

use common::msg::{FixType, GnssFix, UtcTime};
use sensor_publisher::sources::gnss::GnssSource;
use sensor_publisher::sources::{Endpoint, Event, Next, Source};

/// One second of a u-blox receiver at 1 Hz (RMC, VTG, GGA, GSA, GSV, GLL per epoch),
/// three epochs, as captured from the wire.
const RECORDED: [&str; 3] = [
    "$GNRMC,093015.00,A,5005.12345,N,01423.54321,E,0.012,,111226,,,A*60\r\n\
     $GNVTG,,T,,M,0.012,N,0.022,K,A*3E\r\n\
     $GNGGA,093015.00,5005.12345,N,01423.54321,E,1,09,1.02,285.3,M,44.1,M,,*4F\r\n\
     $GNGSA,A,3,05,13,15,18,20,23,24,,,,,,1.86,1.02,1.55*1E\r\n\
     $GPGSV,3,1,10,05,33,295,41,13,43,224,44,15,70,118,45,18,27,067,38*79\r\n\
     $GNGLL,5005.12345,N,01423.54321,E,093015.00,A,A*7D\r\n",
    "$GNRMC,093016.00,A,5005.12801,N,01423.56012,E,23.456,071.3,111226,,,A*77\r\n\
     $GNVTG,071.3,T,,M,23.456,N,43.441,K,A*16\r\n\
     $GNGGA,093016.00,5005.12801,N,01423.56012,E,1,10,0.98,286.1,M,44.1,M,,*4D\r\n\
     $GNGSA,A,3,05,13,15,18,20,23,24,29,,,,,1.80,0.98,1.51*15\r\n\
     $GNGLL,5005.12801,N,01423.56012,E,093016.00,A,A*74\r\n",
    "$GNRMC,093017.00,A,5005.13210,N,01423.57890,E,24.010,070.9,111226,,,D*71\r\n\
     $GNVTG,070.9,T,,M,24.010,N,44.467,K,D*1A\r\n\
     $GNGGA,093017.00,5005.13210,N,01423.57890,E,2,11,0.91,287.0,M,44.1,M,1.0,0131*63\r\n\
     $GNGSA,A,3,05,13,15,18,20,23,24,29,10,,,,1.70,0.91,1.44*16\r\n\
     $GNGLL,5005.13210,N,01423.57890,E,093017.00,A,D*78\r\n",
];

/// `$body*hh\r\n`.
fn sentence(body: &str) -> String {
    let ck = body.bytes().fold(0u8, |a, b| a ^ b);
    format!("${body}*{ck:02X}\r\n")
}

/// Serve `chunks` to the first client, `gap` apart, then keep the connection open for
/// `linger` and close it. Returns the port.
fn serve(chunks: Vec<Vec<u8>>, gap: Duration, linger: Duration) -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    thread::spawn(move || {
        let (mut s, _) = l.accept().unwrap();
        for c in chunks {
            s.write_all(&c).unwrap();
            s.flush().unwrap();
            thread::sleep(gap);
        }
        thread::sleep(linger);
    });
    port
}

/// Fixes from the source until `n` have come (or 10 s passed).
fn collect(src: &mut GnssSource, n: usize) -> Vec<GnssFix> {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut out = Vec::new();
    while out.len() < n && Instant::now() < deadline {
        match src.next_event() {
            Next::Event(t) => match t.ev {
                Event::Gnss(f) => {
                    assert_eq!(t.t_us, f.t_us);
                    out.push(f);
                }
                other => panic!("unexpected event {other:?}"),
            },
            Next::Idle => {}
            other => panic!("a live source never ends: {other:?}"),
        }
    }
    out
}

fn source(port: u16) -> GnssSource {
    GnssSource::nmea(Endpoint::Tcp {
        host: "127.0.0.1".into(),
        port,
    })
}

fn utc(second: u8) -> UtcTime {
    UtcTime {
        year: 2026,
        month: 12,
        day: 11,
        hour: 9,
        minute: 30,
        second,
        nanos: 0,
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// What the recorded stream states, field by field (the GGA + RMC of each epoch).
fn assert_recorded_fix(f: &GnssFix, k: usize) {
    // (lat ddmm.mmmmm, lon dddmm.mmmmm, fix, sats, HDOP, MSL m, speed kn, course °)
    let want = [
        (
            5005.12345,
            1423.54321,
            FixType::Fix3D,
            9,
            1.02,
            285.3,
            0.012,
            None,
        ),
        (
            5005.12801,
            1423.56012,
            FixType::Fix3D,
            10,
            0.98,
            286.1,
            23.456,
            Some(71.3),
        ),
        (
            5005.13210,
            1423.57890,
            FixType::Dgnss,
            11,
            0.91,
            287.0,
            24.010,
            Some(70.9),
        ),
    ][k];
    let deg = |v: f64| (v / 100.0).trunc() + (v - (v / 100.0).trunc() * 100.0) / 60.0;
    assert!(
        close(f.lat_deg, deg(want.0), 1e-12),
        "{k}: lat {}",
        f.lat_deg
    );
    assert!(
        close(f.lon_deg, deg(want.1), 1e-12),
        "{k}: lon {}",
        f.lon_deg
    );
    assert_eq!(f.fix, want.2, "{k}");
    assert_eq!(f.num_sv, want.3, "{k}");
    assert_eq!(f.hdop, Some(want.4), "{k}");
    assert_eq!(f.height_msl_m, Some(want.5), "{k}");
    // Ellipsoidal height = MSL + geoid separation (44.1 m).
    assert!(close(f.height_ellipsoid_m, want.5 + 44.1, 1e-9), "{k}");
    let v = f.ground_speed_mps.expect("speed from RMC");
    assert!(close(v, want.6 * 1852.0 / 3600.0, 1e-12), "{k}: speed {v}");
    assert_eq!(f.course_deg, want.7, "{k}");
    assert_eq!(f.utc, Some(utc(15 + k as u8)), "{k}");
    // N/E velocity from speed and course (at rest without a course: zero).
    let (vn, ve) = (f.vel_n_mps.unwrap(), f.vel_e_mps.unwrap());
    let (wn, we) = match want.7 {
        Some(c) => (v * c.to_radians().cos(), v * c.to_radians().sin()),
        None => (0.0, 0.0),
    };
    assert!(close(vn, wn, 1e-9) && close(ve, we, 1e-9), "{k}: {vn} {ve}");
    assert_eq!(f.vel_d_mps, None);
}

#[test]
fn nmea_source_gives_the_fixes_of_a_recorded_stream() {
    let chunks = RECORDED.iter().map(|s| s.as_bytes().to_vec()).collect();
    let port = serve(
        chunks,
        Duration::from_millis(30),
        Duration::from_millis(300),
    );
    let mut src = source(port);
    let fixes = collect(&mut src, 3);
    assert_eq!(fixes.len(), 3, "{fixes:?}");
    for (k, f) in fixes.iter().enumerate() {
        assert_recorded_fix(f, k);
    }
    // GSA joins its epoch: VDOP/PDOP.
    assert_eq!((fixes[1].pdop, fixes[1].vdop), (Some(1.80), Some(1.51)));
    assert!(fixes.windows(2).all(|w| w[0].t_us <= w[1].t_us));
    let n = src.nmea_counters().unwrap();
    assert_eq!(n.rejected(), 0, "{n:?}");
    assert_eq!(n.parser.sentences_ok, 16);
    assert_eq!(n.assembler.fixes, 3);
    let l = src.link_stats().unwrap();
    assert_eq!((l.frames_ok, l.checksum_errors), (16, 0));
    assert_eq!(
        l.bytes,
        RECORDED.iter().map(|s| s.len() as u64).sum::<u64>()
    );
}

#[test]
fn bad_sentences_are_counted_and_the_source_keeps_going() {
    let good: Vec<&str> = RECORDED.to_vec();
    // Epoch 1, then every kind of bad input, then epochs 2 and 3.
    let mut bad = Vec::new();
    // A wrong checksum (a flipped digit in the latitude).
    bad.extend_from_slice(
        b"$GNGGA,093015.50,5005.92345,N,01423.54321,E,1,09,1.02,285.3,M,44.1,M,,*4F\r\n",
    );
    // No checksum at all.
    bad.extend_from_slice(
        b"$GNGGA,093015.60,5005.12345,N,01423.54321,E,1,09,1.02,285.3,M,,M,,\r\n",
    );
    // Line noise between sentences, with non-printable bytes.
    bad.extend_from_slice(b"\x00\xff\x13garbage~~\r\n");
    // A non-printable byte inside a sentence.
    bad.extend_from_slice(b"$GNGGA,0930\x0115.70,5005.1,N*00\r\n");
    // Longer than 82 characters.
    bad.extend_from_slice(sentence(&format!("GNTXT,01,01,02,{}", "x".repeat(100))).as_bytes());
    // Cut short by the next `$`.
    bad.extend_from_slice(b"$GNGGA,093015.80,5005.1");
    // A valid checksum around a field that does not decode (minutes ≥ 60).
    bad.extend_from_slice(
        sentence("GNGGA,093015.90,5075.12345,N,01423.54321,E,1,09,1.02,285.3,M,44.1,M,,")
            .as_bytes(),
    );
    let chunks = vec![
        good[0].as_bytes().to_vec(),
        bad,
        good[1].as_bytes().to_vec(),
        good[2].as_bytes().to_vec(),
    ];
    let port = serve(
        chunks,
        Duration::from_millis(30),
        Duration::from_millis(300),
    );
    let mut src = source(port);
    let fixes = collect(&mut src, 3);
    // Only the good epochs become fixes, with their values untouched by the bad input.
    assert_eq!(fixes.len(), 3, "{fixes:?}");
    for (k, f) in fixes.iter().enumerate() {
        assert_recorded_fix(f, k);
    }
    let n = src.nmea_counters().unwrap();
    assert_eq!(n.parser.checksum_errors, 1, "{n:?}");
    assert_eq!(n.parser.missing_checksum, 1, "{n:?}");
    assert_eq!(n.parser.invalid_chars, 1, "{n:?}");
    assert_eq!(n.parser.too_long, 1, "{n:?}");
    assert_eq!(n.parser.truncated, 1, "{n:?}");
    assert_eq!(n.malformed, 1, "{n:?}");
    assert!(n.parser.resyncs >= 2, "{n:?}");
    assert_eq!(n.rejected(), 6);
    let l = src.link_stats().unwrap();
    assert_eq!(l.checksum_errors, 6);
    // 16 good sentences; the malformed one passed its checksum but is not a frame.
    assert_eq!(l.frames_ok, 16);
}

#[test]
fn a_gga_only_receiver_gets_each_fix_when_the_link_goes_quiet() {
    // Without RMC the assembler cannot tell when an epoch is complete from the
    // sentences alone; the pause after each epoch (longer than the read timeout) closes
    // it, so no fix waits for the next epoch.
    let epochs: Vec<Vec<u8>> = (0..3)
        .map(|k| {
            sentence(&format!(
                "GPGGA,1200{:02}.00,4807.03800,N,01131.00000,W,1,0{},1.1,{}.0,M,47.0,M,,",
                k,
                6 + k,
                500 + k
            ))
            .into_bytes()
        })
        .collect();
    let port = serve(
        epochs,
        Duration::from_millis(600),
        Duration::from_millis(300),
    );
    let mut src = source(port);
    let t0 = Instant::now();
    let mut arrivals = Vec::new();
    let mut fixes = Vec::new();
    while fixes.len() < 3 && t0.elapsed() < Duration::from_secs(10) {
        if let Next::Event(t) = src.next_event() {
            if let Event::Gnss(f) = t.ev {
                arrivals.push(t0.elapsed());
                fixes.push(f);
            }
        }
    }
    assert_eq!(fixes.len(), 3, "{fixes:?}");
    for (k, f) in fixes.iter().enumerate() {
        assert!(close(f.lat_deg, 48.0 + 7.038 / 60.0, 1e-12));
        assert!(close(f.lon_deg, -(11.0 + 31.0 / 60.0), 1e-12));
        assert_eq!(f.num_sv as usize, 6 + k);
        assert_eq!(f.height_msl_m, Some(500.0 + k as f64));
        assert_eq!(f.fix, FixType::Fix3D);
        // No RMC: no date, no speed.
        assert_eq!((f.utc, f.ground_speed_mps), (None, None));
    }
    // Each fix came out before the next epoch was sent (600 ms apart), one read
    // timeout after its sentence.
    assert!(
        arrivals[1] - arrivals[0] > Duration::from_millis(300),
        "{arrivals:?}"
    );
    assert!(arrivals[0] < Duration::from_millis(550), "{arrivals:?}");
}
