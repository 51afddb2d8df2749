//! The console's command language: one command per line, words separated by blanks.
//!
//! Parsing is strict and every rejection says what was expected, so a technician at a
//! terminal and a script both learn what went wrong.

use std::fmt;

/// What a `stream` command streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamKind {
    /// The selected navigation solution.
    Nav,
    /// Raw sensor rates and latest samples.
    Raw,
    /// Health of every node.
    Health,
}

/// Calibration capture kinds (`cal capture KIND ...`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CaptureKind {
    /// Unit at rest (Allan variance, biases).
    Static,
    /// Accelerometer multi-position.
    Accel,
    /// Gyro rotations.
    Gyro,
    /// Magnetometer sphere coverage.
    Mag,
}

impl CaptureKind {
    /// Lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Static => "static",
            Self::Accel => "accel",
            Self::Gyro => "gyro",
            Self::Mag => "mag",
        }
    }
}

/// Output format of replies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Human-readable text.
    Human,
    /// One JSON object per line.
    Json,
}

/// A parsed command.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// `help [COMMAND]`.
    Help(Option<String>),
    /// `status`.
    Status,
    /// `nav`.
    Nav,
    /// `stream nav|raw|health RATE_HZ`.
    Stream(StreamKind, f64),
    /// `stream off`.
    StreamOff,
    /// `estimators`.
    Estimators,
    /// `select ID`.
    Select(String),
    /// `select auto`.
    SelectAuto,
    /// `param get ID [NAME]`.
    ParamGet(String, Option<String>),
    /// `param set ID NAME VALUE`.
    ParamSet(String, String, String),
    /// `reset ID`.
    Reset(String),
    /// `cal show`.
    CalShow,
    /// `cal load FILE`.
    CalLoad(String),
    /// `cal capture KIND SECONDS FILE`.
    CalCapture(CaptureKind, f64, String),
    /// `version`.
    Version,
    /// `format human|json`.
    SetFormat(Format),
    /// `nmea on [RATE_HZ]` / `nmea off`.
    Nmea(Option<f64>),
    /// `unlock CODE` — enter service mode.
    Unlock(String),
    /// `lock` — leave service mode.
    Lock,
}

impl Command {
    /// True for commands that change configuration, selection or calibration and so need
    /// service mode.
    pub fn privileged(&self) -> bool {
        matches!(
            self,
            Self::Select(_)
                | Self::SelectAuto
                | Self::ParamSet(..)
                | Self::Reset(_)
                | Self::CalLoad(_)
                | Self::CalCapture(..)
        )
    }
}

/// Why a line is not a command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseError(pub String);

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ParseError {}

fn err<T>(s: impl Into<String>) -> Result<T, ParseError> {
    Err(ParseError(s.into()))
}

/// Highest `stream` / `nmea` rate the parser accepts, Hz. A line of B baud (8N1) carries
/// B/10 bytes/s — 11 520 at 115 200, 960 at 9600 — so what really fits is set by the
/// bytes of each epoch: `nmea on` is further limited to what the port's baud rate carries
/// for the enabled sentences ([`crate::nmea_out::NmeaConfig::max_rate_hz`]: ~19 Hz at
/// 115 200 and ~1.6 Hz at 9600 with every sentence).
pub const MAX_RATE_HZ: f64 = 50.0;

fn rate(word: Option<&str>, usage: &str) -> Result<f64, ParseError> {
    let Some(w) = word else {
        return err(format!("missing rate; usage: {usage}"));
    };
    match w.parse::<f64>() {
        Ok(r) if r.is_finite() && r > 0.0 && r <= MAX_RATE_HZ => Ok(r),
        _ => err(format!(
            "rate `{w}` must be a number of Hz in (0, {MAX_RATE_HZ}]; usage: {usage}"
        )),
    }
}

fn no_more(words: &mut std::str::SplitWhitespace<'_>, usage: &str) -> Result<(), ParseError> {
    match words.next() {
        None => Ok(()),
        Some(w) => err(format!("unexpected `{w}`; usage: {usage}")),
    }
}

/// Usage lines of every command, for `help`.
pub const USAGE: &[(&str, &str, &str)] = &[
    ("help", "help [COMMAND]", "list commands or explain one"),
    (
        "status",
        "status",
        "processes, selected estimator, GNSS, sensor rates, link errors, vibration, alignment",
    ),
    (
        "nav",
        "nav",
        "one navigation solution (the selected estimator)",
    ),
    (
        "stream",
        "stream nav|raw|health RATE_HZ | stream off",
        "periodic output",
    ),
    (
        "estimators",
        "estimators",
        "every estimator with its health and test ratios",
    ),
    (
        "select",
        "select ID | select auto",
        "[service] force an estimator or return to automatic selection",
    ),
    (
        "param",
        "param get ID [NAME] | param set ID NAME VALUE",
        "estimator parameters (set needs service mode)",
    ),
    ("reset", "reset ID", "[service] reset an estimator"),
    (
        "cal",
        "cal show | cal load FILE | cal capture static|accel|gyro|mag SECONDS FILE",
        "calibration (load, capture need service mode)",
    ),
    ("version", "version", "software version"),
    (
        "format",
        "format human|json",
        "reply format; json = one object per line",
    ),
    (
        "nmea",
        "nmea on [RATE_HZ] | nmea off",
        "NMEA 0183 output (PSRFEPE RMC VTG GSA ZDA PASHR HDT GST GGA XDR PUAVATT; rate limited by the baud rate)",
    ),
    ("unlock", "unlock CODE", "enter service mode"),
    ("lock", "lock", "leave service mode"),
];

fn usage_of(cmd: &str) -> &'static str {
    USAGE
        .iter()
        .find(|(c, _, _)| *c == cmd)
        .map(|(_, u, _)| *u)
        .unwrap_or("")
}

/// Parse one line. Empty lines are `Ok(None)`.
pub fn parse(line: &str) -> Result<Option<Command>, ParseError> {
    let mut w = line.split_whitespace();
    let Some(head) = w.next() else {
        return Ok(None);
    };
    let head_lc = head.to_ascii_lowercase();
    let u = usage_of(&head_lc);
    let cmd = match head_lc.as_str() {
        "help" | "?" => {
            let c = w.next().map(|s| s.to_ascii_lowercase());
            no_more(&mut w, u)?;
            Command::Help(c)
        }
        "status" => {
            no_more(&mut w, u)?;
            Command::Status
        }
        "nav" => {
            no_more(&mut w, u)?;
            Command::Nav
        }
        "stream" => match w.next() {
            Some("off") => {
                no_more(&mut w, u)?;
                Command::StreamOff
            }
            Some(k @ ("nav" | "raw" | "health")) => {
                let kind = match k {
                    "nav" => StreamKind::Nav,
                    "raw" => StreamKind::Raw,
                    _ => StreamKind::Health,
                };
                let r = rate(w.next(), u)?;
                no_more(&mut w, u)?;
                Command::Stream(kind, r)
            }
            Some(x) => return err(format!("unknown stream `{x}`; usage: {u}")),
            None => return err(format!("usage: {u}")),
        },
        "estimators" => {
            no_more(&mut w, u)?;
            Command::Estimators
        }
        "select" => match w.next() {
            Some("auto") => {
                no_more(&mut w, u)?;
                Command::SelectAuto
            }
            Some(id) => {
                common::keys::validate_name(id)
                    .map_err(|e| ParseError(format!("estimator id `{id}`: {e}")))?;
                no_more(&mut w, u)?;
                Command::Select(id.to_string())
            }
            None => return err(format!("usage: {u}")),
        },
        "param" => match w.next() {
            Some("get") => {
                let Some(id) = w.next() else {
                    return err(format!("missing estimator id; usage: {u}"));
                };
                let name = w.next().map(str::to_string);
                no_more(&mut w, u)?;
                Command::ParamGet(id.to_string(), name)
            }
            Some("set") => {
                let (Some(id), Some(name), Some(val)) = (w.next(), w.next(), w.next()) else {
                    return err(format!("usage: {u}"));
                };
                no_more(&mut w, u)?;
                Command::ParamSet(id.to_string(), name.to_string(), val.to_string())
            }
            _ => return err(format!("usage: {u}")),
        },
        "reset" => {
            let Some(id) = w.next() else {
                return err(format!("missing estimator id; usage: {u}"));
            };
            no_more(&mut w, u)?;
            Command::Reset(id.to_string())
        }
        "cal" => match w.next() {
            Some("show") => {
                no_more(&mut w, u)?;
                Command::CalShow
            }
            Some("load") => {
                let Some(f) = w.next() else {
                    return err(format!("missing file; usage: {u}"));
                };
                no_more(&mut w, u)?;
                Command::CalLoad(f.to_string())
            }
            Some("capture") => {
                let kind = match w.next() {
                    Some("static") => CaptureKind::Static,
                    Some("accel") => CaptureKind::Accel,
                    Some("gyro") => CaptureKind::Gyro,
                    Some("mag") => CaptureKind::Mag,
                    _ => {
                        return err(format!(
                            "capture kind must be static|accel|gyro|mag; usage: {u}"
                        ))
                    }
                };
                let secs = match w.next().map(str::parse::<f64>) {
                    Some(Ok(s)) if s.is_finite() && s > 0.0 && s <= 4.0 * 3600.0 => s,
                    _ => return err(format!("SECONDS must be in (0, 14400]; usage: {u}")),
                };
                let Some(f) = w.next() else {
                    return err(format!("missing file; usage: {u}"));
                };
                no_more(&mut w, u)?;
                Command::CalCapture(kind, secs, f.to_string())
            }
            _ => return err(format!("usage: {u}")),
        },
        "version" => {
            no_more(&mut w, u)?;
            Command::Version
        }
        "format" => {
            let f = match w.next() {
                Some("human") => Format::Human,
                Some("json") => Format::Json,
                _ => return err(format!("usage: {u}")),
            };
            no_more(&mut w, u)?;
            Command::SetFormat(f)
        }
        "nmea" => match w.next() {
            Some("off") => {
                no_more(&mut w, u)?;
                Command::Nmea(None)
            }
            Some("on") => {
                let r = match w.next() {
                    None => 1.0,
                    Some(x) => rate(Some(x), u)?,
                };
                no_more(&mut w, u)?;
                Command::Nmea(Some(r))
            }
            _ => return err(format!("usage: {u}")),
        },
        "unlock" => {
            let Some(code) = w.next() else {
                return err(format!("usage: {u}"));
            };
            no_more(&mut w, u)?;
            Command::Unlock(code.to_string())
        }
        "lock" => {
            no_more(&mut w, u)?;
            Command::Lock
        }
        other => return err(format!("unknown command `{other}`; type `help`")),
    };
    Ok(Some(cmd))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_command() {
        assert_eq!(parse("").unwrap(), None);
        assert_eq!(parse("STATUS").unwrap(), Some(Command::Status));
        assert_eq!(
            parse("stream nav 5").unwrap(),
            Some(Command::Stream(StreamKind::Nav, 5.0))
        );
        assert_eq!(parse("stream off").unwrap(), Some(Command::StreamOff));
        assert_eq!(
            parse("select eskf-a").unwrap(),
            Some(Command::Select("eskf-a".into()))
        );
        assert_eq!(parse("select auto").unwrap(), Some(Command::SelectAuto));
        assert_eq!(
            parse("param set eskf-a gnss_gate 5").unwrap(),
            Some(Command::ParamSet(
                "eskf-a".into(),
                "gnss_gate".into(),
                "5".into()
            ))
        );
        assert_eq!(
            parse("cal capture accel 120 /tmp/a.csv").unwrap(),
            Some(Command::CalCapture(
                CaptureKind::Accel,
                120.0,
                "/tmp/a.csv".into()
            ))
        );
        assert_eq!(parse("nmea on").unwrap(), Some(Command::Nmea(Some(1.0))));
        assert_eq!(parse("nmea on 5").unwrap(), Some(Command::Nmea(Some(5.0))));
        assert_eq!(
            parse("format json").unwrap(),
            Some(Command::SetFormat(Format::Json))
        );
    }

    #[test]
    fn clear_errors() {
        assert!(parse("foo")
            .unwrap_err()
            .0
            .contains("unknown command `foo`"));
        assert!(parse("stream nav").unwrap_err().0.contains("missing rate"));
        assert!(parse("stream nav 1000").unwrap_err().0.contains("(0, 50]"));
        assert!(parse("stream nav NaN")
            .unwrap_err()
            .0
            .contains("must be a number"));
        assert!(parse("status now")
            .unwrap_err()
            .0
            .contains("unexpected `now`"));
        assert!(parse("select a/b").unwrap_err().0.contains("not allowed"));
        assert!(parse("cal capture accel -1 f")
            .unwrap_err()
            .0
            .contains("SECONDS"));
    }

    #[test]
    fn privileged_set() {
        assert!(parse("select auto").unwrap().unwrap().privileged());
        assert!(parse("reset x").unwrap().unwrap().privileged());
        assert!(parse("cal load f").unwrap().unwrap().privileged());
        assert!(!parse("param get x").unwrap().unwrap().privileged());
        assert!(parse("param set x a 1").unwrap().unwrap().privileged());
        assert!(!parse("status").unwrap().unwrap().privileged());
    }
}
