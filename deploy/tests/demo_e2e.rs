//! The README's first command, `uavnav demo`, end to end: the launcher, the simulated
//! flight, both estimators, the selector, the CAN gateway and the RS-232 console as
//! separate processes (over the launcher's Unix-socket hub), then the summary it prints.

use std::process::Command;

/// The number after `prefix` in the line that contains it.
fn number_after(out: &str, prefix: &str) -> Option<f64> {
    let line = out.lines().find(|l| l.contains(prefix))?;
    let rest = &line[line.find(prefix)? + prefix.len()..];
    let num: String = rest
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.')
        .collect();
    num.parse().ok()
}

#[test]
fn demo_runs_the_whole_system_and_reports_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_uavnav"))
        .args(["demo", "--duration", "10", "--log-dir"])
        .arg(dir.path())
        .output()
        .expect("uavnav demo");
    let text = String::from_utf8_lossy(&out.stdout);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}\n{text}\n{err}", out.status);
    // Six processes, every one on the Unix-socket hub, none restarted, all exited cleanly.
    let procs: Vec<&str> = text.lines().filter(|l| l.contains(" --connect ")).collect();
    assert_eq!(procs.len(), 6, "{text}");
    assert!(
        procs
            .iter()
            .all(|l| l.contains("--connect unixsock-stream/")),
        "{text}"
    );
    assert!(
        text.contains("other tools connect to tcp/127.0.0.1:"),
        "{text}"
    );
    let restarts = text.lines().filter(|l| l.contains(" restarts ")).count();
    assert_eq!(restarts, 6, "{text}");
    assert!(
        text.lines()
            .filter(|l| l.contains(" restarts "))
            .all(|l| l.contains("restarts  0") && l.contains("exit status: 0")),
        "{text}"
    );
    // The selected solution at the IMU rate, nothing refused, errors against the truth
    // in the range of the estimators' own tests.
    let hz = text
        .lines()
        .find(|l| l.contains("nav/selected samples"))
        .and_then(|l| {
            let open = l.find('(')?;
            l[open + 1..].split_whitespace().next()?.parse::<f64>().ok()
        });
    assert!(hz.is_some_and(|h| h >= 100.0), "{hz:?}\n{text}");
    assert_eq!(
        number_after(&text, "payloads refused on nav/selected:"),
        Some(0.0)
    );
    let h_rms = number_after(&text, "horizontal RMS").unwrap_or(f64::NAN);
    assert!(h_rms < 3.0, "horizontal RMS {h_rms} m\n{text}");
    let can = text
        .lines()
        .find(|l| l.starts_with("CAN frames in"))
        .and_then(|l| l.rsplit(": ").next())
        .and_then(|n| n.trim().parse::<u64>().ok());
    assert!(can.is_some_and(|n| n > 1000), "{can:?}\n{text}");
    let nmea = number_after(&text, "NMEA sentences from the RS-232 console:");
    assert!(nmea.is_some_and(|n| n > 10.0), "{nmea:?}\n{text}");
}
