//! Commands from the ground (estimator selection, worker reset) behind an unlock.
//!
//! The monitors (web and terminal) are read-only by default: they subscribe and never
//! query a command key. A [`CommandGate`] holds the unlock code the operator configured
//! (`--command-code`, or `UAVNAV_COMMAND_CODE`); only after the same code is entered does
//! it let a [`Command`] through, and it locks again after [`UNLOCK_FOR`] or on request.
//! Without a configured code commands cannot be unlocked at all.
//!
//! What a command may touch is fixed here, in step with the deployment's access control
//! (`deploy/zenoh/aircraft-router.json5`, rule `ground-commands`: the ground subject may
//! only send `query` messages, on `uavnav/*/cmd/**` and `uavnav/*/nav/*`; every `put` is
//! denied): a command is a Zenoh query on `cmd/selector/select` or `cmd/<worker>/reset`
//! and nothing else, so the aircraft's router would refuse anything beyond it anyway.

use std::time::{Duration, Instant};

use common::keys::Keys;
use serde_json::{json, Value};

/// How long an unlock lasts without another command.
pub const UNLOCK_FOR: Duration = Duration::from_secs(300);

/// Failed unlock attempts after which unlocking is refused for [`LOCKOUT`].
pub const MAX_ATTEMPTS: u32 = 5;
/// Lock-out after [`MAX_ATTEMPTS`] wrong codes.
pub const LOCKOUT: Duration = Duration::from_secs(60);

/// A command the ground may send.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    /// Force the selector to estimator `id`, or back to automatic selection (`None`).
    Select {
        /// Estimator id, `None` = automatic.
        id: Option<String>,
    },
    /// Reset worker `id`'s estimator (`Estimator::reset`, parameters kept).
    Reset {
        /// Worker id.
        id: String,
    },
}

impl Command {
    /// Parse the JSON a monitor page sends: `{"cmd": "select", "id": "eskf-a" | null}` or
    /// `{"cmd": "reset", "id": "eskf-a"}`. Ids must be valid key names.
    pub fn from_json(v: &Value) -> Result<Self, Refused> {
        let bad = |w: &str| Refused::Invalid(w.to_string());
        let id = match v.get("id") {
            None | Some(Value::Null) => None,
            Some(Value::String(s)) => {
                common::keys::validate_name(s).map_err(|e| bad(&format!("id: {e}")))?;
                Some(s.clone())
            }
            Some(_) => return Err(bad("id must be a string or null")),
        };
        match v.get("cmd").and_then(Value::as_str) {
            Some("select") => Ok(Self::Select { id }),
            Some("reset") => Ok(Self::Reset {
                id: id.ok_or_else(|| bad("reset needs an id"))?,
            }),
            _ => Err(bad("cmd must be \"select\" or \"reset\"")),
        }
    }

    /// The key the command is a query on, and the query body.
    pub fn query(&self, keys: &Keys) -> (String, Option<Value>) {
        match self {
            Self::Select { id } => (keys.cmd("selector", "select"), Some(json!({ "id": id }))),
            Self::Reset { id } => (keys.cmd(id, "reset"), None),
        }
    }

    /// Short description for logs and the screens.
    pub fn describe(&self) -> String {
        match self {
            Self::Select { id: Some(i) } => format!("select {i}"),
            Self::Select { id: None } => "select automatic".into(),
            Self::Reset { id } => format!("reset {id}"),
        }
    }
}

/// Why a command or an unlock was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    /// Commands are locked (read-only monitor).
    #[error("read-only: commands are locked (unlock with the command code first)")]
    Locked,
    /// No command code is configured, so commands cannot be unlocked.
    #[error("read-only: no command code configured (--command-code), commands are disabled")]
    Disabled,
    /// The code entered is wrong.
    #[error("wrong command code ({left} attempts left)")]
    WrongCode {
        /// Attempts before the lock-out.
        left: u32,
    },
    /// Too many wrong codes.
    #[error("too many wrong codes: unlocking refused for {0} s")]
    LockedOut(u64),
    /// The command itself is malformed.
    #[error("invalid command: {0}")]
    Invalid(String),
}

/// The unlock state of one monitor.
#[derive(Debug, Clone)]
pub struct CommandGate {
    code: Option<String>,
    unlocked_until: Option<Instant>,
    failures: u32,
    locked_out_until: Option<Instant>,
}

impl CommandGate {
    /// A locked gate; `code` = the unlock code (`None` or empty: commands disabled).
    pub fn new(code: Option<String>) -> Self {
        Self {
            code: code.filter(|c| !c.is_empty()),
            unlocked_until: None,
            failures: 0,
            locked_out_until: None,
        }
    }

    /// Whether a code is configured.
    pub fn enabled(&self) -> bool {
        self.code.is_some()
    }

    /// Whether commands are unlocked at `now`.
    pub fn unlocked(&self, now: Instant) -> bool {
        self.unlocked_until.is_some_and(|t| now < t)
    }

    /// Unlock with `code` (constant-time comparison); counts wrong codes.
    pub fn unlock(&mut self, code: &str, now: Instant) -> Result<(), Refused> {
        let Some(want) = &self.code else {
            return Err(Refused::Disabled);
        };
        if let Some(t) = self.locked_out_until {
            if now < t {
                return Err(Refused::LockedOut((t - now).as_secs().max(1)));
            }
            self.locked_out_until = None;
            self.failures = 0;
        }
        let (a, b) = (want.as_bytes(), code.as_bytes());
        let mut diff = a.len() ^ b.len();
        for i in 0..a.len().max(b.len()) {
            diff |= usize::from(a.get(i).copied().unwrap_or(0) ^ b.get(i).copied().unwrap_or(0));
        }
        if diff == 0 {
            self.failures = 0;
            self.unlocked_until = Some(now + UNLOCK_FOR);
            Ok(())
        } else {
            self.failures += 1;
            if self.failures >= MAX_ATTEMPTS {
                self.locked_out_until = Some(now + LOCKOUT);
                return Err(Refused::LockedOut(LOCKOUT.as_secs()));
            }
            Err(Refused::WrongCode {
                left: MAX_ATTEMPTS - self.failures,
            })
        }
    }

    /// Lock again.
    pub fn lock(&mut self) {
        self.unlocked_until = None;
    }

    /// Let `cmd` through if unlocked (and extend the unlock), else refuse it.
    pub fn check(&mut self, cmd: &Command, now: Instant) -> Result<(), Refused> {
        if !self.enabled() {
            return Err(Refused::Disabled);
        }
        if !self.unlocked(now) {
            self.unlocked_until = None;
            return Err(Refused::Locked);
        }
        let _ = cmd;
        self.unlocked_until = Some(now + UNLOCK_FOR);
        Ok(())
    }

    /// JSON for the screens: `{"enabled", "unlocked", "seconds_left"}`.
    pub fn to_json(&self, now: Instant) -> Value {
        json!({
            "enabled": self.enabled(),
            "unlocked": self.unlocked(now),
            "seconds_left": self.unlocked_until.filter(|t| now < *t).map(|t| (t - now).as_secs()),
        })
    }
}

/// Something that sends a command the gate let through, returning the reply or an error.
pub type Dispatch = dyn Fn(&Command) -> Result<Value, String> + Send + Sync;

/// The `POST` routes of the web monitor ([`crate::monitor::serve_with_commands`]):
///
/// - `/api/unlock` `{"code": "…"}` → 200 `{"ok": true}` or 403 with the reason;
/// - `/api/lock` → 200;
/// - `/api/cmd` `{"cmd": "select" | "reset", "id": …}` → 403 unless unlocked, else the
///   command goes to `dispatch`: 200 with its reply, or 502 with its error.
pub fn routes(
    gate: std::sync::Arc<std::sync::Mutex<CommandGate>>,
    dispatch: std::sync::Arc<Dispatch>,
) -> std::sync::Arc<crate::monitor::PostHandler> {
    std::sync::Arc::new(move |path: &str, body: &[u8]| {
        let now = Instant::now();
        let refused = |e: Refused| {
            let code = match e {
                Refused::Invalid(_) => 400,
                Refused::LockedOut(_) => 429,
                _ => 403,
            };
            (code, json!({"ok": false, "error": e.to_string()}))
        };
        let parsed: Result<Value, _> = if body.is_empty() {
            Ok(json!({}))
        } else {
            serde_json::from_slice(body)
        };
        let Ok(v) = parsed else {
            return (400, json!({"ok": false, "error": "body is not JSON"}));
        };
        let Ok(mut g) = gate.lock() else {
            return (
                500,
                json!({"ok": false, "error": "command gate unavailable"}),
            );
        };
        match path {
            "/api/unlock" => match g.unlock(v["code"].as_str().unwrap_or(""), now) {
                Ok(()) => {
                    tracing::info!("commands unlocked from the web monitor");
                    (200, json!({"ok": true, "commands": g.to_json(now)}))
                }
                Err(e) => refused(e),
            },
            "/api/lock" => {
                g.lock();
                (200, json!({"ok": true, "commands": g.to_json(now)}))
            }
            "/api/cmd" => {
                let cmd = match Command::from_json(&v) {
                    Ok(c) => c,
                    Err(e) => return refused(e),
                };
                if let Err(e) = g.check(&cmd, now) {
                    tracing::warn!("command refused: {} ({e})", cmd.describe());
                    return refused(e);
                }
                drop(g);
                match dispatch(&cmd) {
                    Ok(reply) => (200, json!({"ok": true, "reply": reply})),
                    Err(e) => (502, json!({"ok": false, "error": e})),
                }
            }
            _ => (404, json!({"ok": false, "error": "no such route"})),
        }
    })
}

/// Send `cmd` as a Zenoh query after the gate let it through; the reply's JSON or the
/// error text.
#[cfg(feature = "zenoh")]
pub async fn send(
    bus: &common::bus::Bus,
    gate: &std::sync::Mutex<CommandGate>,
    cmd: &Command,
    timeout: Duration,
) -> Result<Value, String> {
    gate.lock()
        .map_err(|_| "command gate unavailable".to_string())?
        .check(cmd, Instant::now())
        .map_err(|e| e.to_string())?;
    let (key, body) = cmd.query(bus.keys());
    tracing::info!("command: {} (query {key})", cmd.describe());
    let replies = bus
        .query_json(&key, body.as_ref(), timeout)
        .await
        .map_err(|e| format!("{key}: {e}"))?;
    match replies.into_iter().next() {
        Some((_, Ok(v))) => Ok(v),
        Some((_, Err(e))) => Err(format!("{key}: {e}")),
        None => Err(format!("{key}: no reply")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locked_until_the_right_code_then_expires() {
        let t0 = Instant::now();
        let mut g = CommandGate::new(Some("4711".into()));
        let c = Command::Select {
            id: Some("eskf-a".into()),
        };
        assert_eq!(g.check(&c, t0), Err(Refused::Locked));
        assert_eq!(g.unlock("0000", t0), Err(Refused::WrongCode { left: 4 }));
        assert_eq!(g.check(&c, t0), Err(Refused::Locked));
        g.unlock("4711", t0).unwrap();
        assert_eq!(g.check(&c, t0 + Duration::from_secs(10)), Ok(()));
        // Extended by the command, then expires.
        let late = t0 + Duration::from_secs(10) + UNLOCK_FOR + Duration::from_secs(1);
        assert_eq!(g.check(&c, late), Err(Refused::Locked));
        g.unlock("4711", late).unwrap();
        g.lock();
        assert_eq!(g.check(&c, late), Err(Refused::Locked));
    }

    #[test]
    fn lockout_after_repeated_wrong_codes_and_disabled_without_code() {
        let t0 = Instant::now();
        let mut g = CommandGate::new(Some("secret".into()));
        for _ in 0..MAX_ATTEMPTS - 1 {
            assert!(matches!(g.unlock("x", t0), Err(Refused::WrongCode { .. })));
        }
        assert!(matches!(g.unlock("x", t0), Err(Refused::LockedOut(_))));
        // Even the right code is refused during the lock-out.
        assert!(matches!(g.unlock("secret", t0), Err(Refused::LockedOut(_))));
        g.unlock("secret", t0 + LOCKOUT + Duration::from_secs(1))
            .unwrap();
        let mut d = CommandGate::new(None);
        assert_eq!(d.unlock("", t0), Err(Refused::Disabled));
        assert_eq!(
            d.check(&Command::Reset { id: "w".into() }, t0),
            Err(Refused::Disabled)
        );
        assert!(!CommandGate::new(Some(String::new())).enabled());
    }

    #[test]
    fn commands_parse_and_map_to_the_allowed_query_keys() {
        let k = Keys::new("ul-01").unwrap();
        let c = Command::from_json(&json!({"cmd": "select", "id": "eskf-a"})).unwrap();
        assert_eq!(
            c.query(&k),
            (
                "uavnav/ul-01/cmd/selector/select".into(),
                Some(json!({"id": "eskf-a"}))
            )
        );
        let c = Command::from_json(&json!({"cmd": "select", "id": null})).unwrap();
        assert_eq!(c.query(&k).1, Some(json!({ "id": null })));
        let c = Command::from_json(&json!({"cmd": "reset", "id": "thesis-a"})).unwrap();
        assert_eq!(
            c.query(&k),
            ("uavnav/ul-01/cmd/thesis-a/reset".into(), None)
        );
        assert!(Command::from_json(&json!({"cmd": "reset"})).is_err());
        assert!(Command::from_json(&json!({"cmd": "param_set", "id": "a"})).is_err());
        assert!(Command::from_json(&json!({"cmd": "reset", "id": "../x"})).is_err());
    }
}
