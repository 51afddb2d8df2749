//! Terminal monitor (`uavnav-ground tui`): the same live state as the web monitor
//! ([`crate::monitor::MonitorState::snapshot`]) drawn with ratatui.
//!
//! [`draw`] renders one frame from a snapshot and the view state ([`View`]); it needs no
//! terminal, so it is tested on ratatui's `TestBackend`. [`View::on_key`] turns key
//! presses into [`Action`]s; the binary runs the loop (crossterm events, Zenoh
//! subscriptions, commands through [`crate::command`]).
//!
//! Screen: a title line with the command state (read-only or unlocked), UTC and flight
//! time; the active alarms; the nodes with health, heartbeat rate (counted over a
//! window), age of the last heartbeat, loss and their link counters; the estimators side
//! by side (the selected one marked) with status (`STALE` in red once their data is
//! older than the timeout), attitude, height, speed and the innovation test ratios
//! (above 1 = rejected, highlighted); the selected solution as a text artificial horizon
//! with roll, pitch, heading, altitude and speeds; its position, σ and MSL height; GNSS
//! fix, satellites and DOP; the track; and a key help / status line.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{Canvas, Points};
use ratatui::widgets::{Block, Borders, Cell, Paragraph, Row, Table};
use ratatui::Frame;
use serde_json::Value;

use crate::command::Command;

/// What the key line is doing.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Input {
    /// Normal keys.
    #[default]
    Keys,
    /// Typing the command code (shown masked).
    Code(String),
}

/// View state of the terminal monitor.
#[derive(Debug, Clone, Default)]
pub struct View {
    /// Index of the highlighted estimator row.
    pub cursor: usize,
    /// Key line mode.
    pub input: Input,
    /// Last message (command replies, refusals).
    pub message: String,
    /// Vehicle name for the title.
    pub vehicle: String,
}

/// What a key press asks the loop to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    /// Nothing beyond redrawing.
    None,
    /// Leave the monitor.
    Quit,
    /// Unlock commands with this code.
    Unlock(String),
    /// Lock commands.
    Lock,
    /// Send a command (the gate decides whether it goes out).
    Send(Command),
}

/// A key, independent of the terminal library.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// A character.
    Char(char),
    /// Enter.
    Enter,
    /// Escape.
    Esc,
    /// Backspace.
    Backspace,
    /// Arrow up.
    Up,
    /// Arrow down.
    Down,
}

impl View {
    /// Handle a key; `estimators` are the ids in the order shown.
    pub fn on_key(&mut self, key: Key, estimators: &[String]) -> Action {
        if let Input::Code(code) = &mut self.input {
            match key {
                Key::Enter => {
                    let c = std::mem::take(code);
                    self.input = Input::Keys;
                    return Action::Unlock(c);
                }
                Key::Esc => self.input = Input::Keys,
                Key::Backspace => {
                    code.pop();
                }
                Key::Char(ch) => code.push(ch),
                _ => {}
            }
            return Action::None;
        }
        let chosen = estimators.get(self.cursor).cloned();
        match key {
            Key::Char('q') | Key::Esc => Action::Quit,
            Key::Up => {
                self.cursor = self.cursor.saturating_sub(1);
                Action::None
            }
            Key::Down => {
                if self.cursor + 1 < estimators.len() {
                    self.cursor += 1;
                }
                Action::None
            }
            Key::Char('u') => {
                self.input = Input::Code(String::new());
                Action::None
            }
            Key::Char('l') => Action::Lock,
            Key::Char('a') => Action::Send(Command::Select { id: None }),
            Key::Char('s') => match chosen {
                Some(id) => Action::Send(Command::Select { id: Some(id) }),
                None => Action::None,
            },
            Key::Char('r') => match chosen {
                Some(id) => Action::Send(Command::Reset { id }),
                None => Action::None,
            },
            _ => Action::None,
        }
    }
}

/// Estimator ids of a snapshot, in the order shown.
pub fn estimator_ids(snap: &Value) -> Vec<String> {
    arr(&snap["estimators"])
        .iter()
        .filter_map(|e| e["id"].as_str().map(str::to_string))
        .collect()
}

fn arr(v: &Value) -> &[Value] {
    v.as_array().map_or(&[], Vec::as_slice)
}

fn num(v: &Value, digits: usize) -> String {
    v.as_f64()
        .map_or_else(|| "—".to_string(), |x| format!("{x:.digits$}"))
}

fn health_style(h: &str) -> Style {
    match h {
        "ok" | "Valid" => Style::default().fg(Color::Green),
        "starting" | "degraded" | "Aligning" | "Degraded" => Style::default().fg(Color::Yellow),
        "stale" | "gone" | "STALE" => Style::default()
            .fg(Color::White)
            .bg(Color::Red)
            .add_modifier(Modifier::BOLD),
        _ => Style::default().fg(Color::Red),
    }
}

fn ratio_cell(v: &Value) -> Cell<'static> {
    match v.as_f64() {
        Some(r) => {
            let s = Style::default().fg(if r > 1.0 {
                Color::Red
            } else if r > 0.5 {
                Color::Yellow
            } else {
                Color::Green
            });
            Cell::from(format!("{r:.2}")).style(s)
        }
        None => Cell::from("—"),
    }
}

/// Draw one frame of the terminal monitor. `gate` is
/// [`crate::command::CommandGate::to_json`].
pub fn draw(f: &mut Frame, snap: &Value, gate: &Value, view: &View) {
    let [title, alarms, nodes, ests, bottom, keys] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(alarms_height(snap)),
        Constraint::Length(nodes_height(snap)),
        Constraint::Length(ests_height(snap)),
        Constraint::Min(8),
        Constraint::Length(2),
    ])
    .areas(f.area());
    draw_title(f, title, snap, gate, view);
    draw_alarms(f, alarms, snap);
    draw_nodes(f, nodes, snap);
    draw_estimators(f, ests, snap, view);
    let [att, pos, gnss, track] = Layout::horizontal([
        Constraint::Percentage(34),
        Constraint::Percentage(24),
        Constraint::Percentage(22),
        Constraint::Percentage(20),
    ])
    .areas(bottom);
    draw_attitude(f, att, &snap["selected"]);
    draw_position(f, pos, snap);
    draw_gnss(f, gnss, snap);
    draw_track(f, track, snap);
    draw_keys(f, keys, gate, view);
}

fn alarms_height(snap: &Value) -> u16 {
    (arr(&snap["alarms"]["active"]).len().max(1) as u16 + 2).min(8)
}

fn level_style(l: &str) -> Style {
    match l {
        "critical" => Style::default()
            .fg(Color::White)
            .bg(Color::Red)
            .add_modifier(Modifier::BOLD),
        "warning" => Style::default().fg(Color::Yellow),
        _ => Style::default(),
    }
}

fn draw_alarms(f: &mut Frame, a: Rect, snap: &Value) {
    let act = arr(&snap["alarms"]["active"]);
    let lines: Vec<Line> = if act.is_empty() {
        vec![Line::from("none")]
    } else {
        act.iter()
            .map(|x| {
                let l = x["level"].as_str().unwrap_or("?");
                Line::from(vec![
                    Span::styled(format!(" {} ", l.to_uppercase()), level_style(l)),
                    Span::raw(format!(" {}", x["text"].as_str().unwrap_or(""))),
                ])
            })
            .collect()
    };
    f.render_widget(
        Paragraph::new(lines).block(
            Block::default()
                .borders(Borders::ALL)
                .title(format!(" alarms · {} active ", act.len())),
        ),
        a,
    );
}

/// `h:mm:ss` of seconds.
fn hms(s: f64) -> String {
    let s = s.max(0.0) as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// UTC of ms since 1970, `YYYY-MM-DD hh:mm:ss`.
fn utc_text(ms: i64) -> String {
    let u = common::msg::UtcTime::from_unix_us(ms.saturating_mul(1000));
    format!(
        "{:04}-{:02}-{:02} {:02}:{:02}:{:02}",
        u.year, u.month, u.day, u.hour, u.minute, u.second
    )
}

fn lat_lon(v: &Value, pos: char, neg: char) -> String {
    v.as_f64().map_or("—".into(), |x| {
        format!("{:.7}° {}", x.abs(), if x >= 0.0 { pos } else { neg })
    })
}

fn draw_position(f: &mut Frame, a: Rect, snap: &Value) {
    let s = &snap["selected"];
    let t = &snap["time"];
    let mut text = vec![
        Line::from(format!(
            "UTC {} ({})",
            t["utc_unix_ms"].as_i64().map_or("—".into(), utc_text),
            t["utc_source"].as_str().unwrap_or("?")
        )),
        Line::from(format!(
            "flight {} ({})",
            t["flight"]["flight_s"].as_f64().map_or("—".into(), hms),
            t["flight"]["state"].as_str().unwrap_or("?")
        )),
    ];
    if s.is_object() {
        let sa = &s["sigma_att_deg"];
        text.extend([
            Line::from(format!("lat  {}", lat_lon(&s["lat_deg"], 'N', 'S'))),
            Line::from(format!("lon  {}", lat_lon(&s["lon_deg"], 'E', 'W'))),
            Line::from(format!(
                "MSL  {}",
                s["h_msl_m"]
                    .as_f64()
                    .map_or("— (no geoid in GNSS)".into(), |h| format!("{h:.1} m"))
            )),
            Line::from(format!(
                "σ h {} v {} m",
                num(&s["sigma_h_m"], 2),
                num(&s["sigma_v_m"], 2)
            )),
            Line::from(format!(
                "σ yaw {}° vel {} m/s",
                num(&sa[2], 2),
                num(&s["sigma_vel_mps"], 2)
            )),
        ]);
    }
    f.render_widget(
        Paragraph::new(text).block(Block::default().borders(Borders::ALL).title(" position ")),
        a,
    );
}

fn nodes_height(snap: &Value) -> u16 {
    (arr(&snap["nodes"]).len().max(1) as u16 + 3).min(12)
}

fn ests_height(snap: &Value) -> u16 {
    (arr(&snap["estimators"]).len().max(1) as u16 + 3).min(10)
}

fn draw_title(f: &mut Frame, a: Rect, snap: &Value, gate: &Value, view: &View) {
    let state = if gate["unlocked"].as_bool() == Some(true) {
        Span::styled(
            format!(
                " COMMANDS UNLOCKED ({} s) ",
                gate["seconds_left"].as_u64().unwrap_or(0)
            ),
            Style::default()
                .fg(Color::Black)
                .bg(Color::Yellow)
                .add_modifier(Modifier::BOLD),
        )
    } else {
        Span::styled(
            " READ-ONLY ",
            Style::default().fg(Color::Black).bg(Color::Cyan),
        )
    };
    let v = if view.vehicle.is_empty() {
        String::new()
    } else {
        format!(" · vehicle {}", view.vehicle)
    };
    f.render_widget(
        Paragraph::new(Line::from(vec![
            Span::styled(
                format!("uavnav ground station{v}  "),
                Style::default().add_modifier(Modifier::BOLD),
            ),
            state,
            Span::raw(format!(
                "  {} UTC · flight {}",
                snap["time"]["utc_unix_ms"]
                    .as_i64()
                    .map_or("—".into(), utc_text),
                snap["time"]["flight"]["flight_s"]
                    .as_f64()
                    .map_or("—".into(), hms)
            )),
        ])),
        a,
    );
}

fn draw_nodes(f: &mut Frame, a: Rect, snap: &Value) {
    let rows: Vec<Row> = arr(&snap["nodes"])
        .iter()
        .map(|n| {
            let hb = &n["heartbeat"];
            let h = n["health"].as_str().unwrap_or("?");
            let link = &n["link"];
            let link_s = if link.is_object() {
                format!(
                    "ok {} crc {} lost {} resync {} reconn {}",
                    link["frames_ok"],
                    link["checksum_errors"],
                    link["lost_frames"],
                    link["resyncs"],
                    link["reconnects"]
                )
            } else {
                "—".into()
            };
            Row::new(vec![
                Cell::from(n["name"].as_str().unwrap_or("?").to_string()),
                Cell::from(n["role"].as_str().unwrap_or("—").to_string()),
                Cell::from(h.to_uppercase()).style(health_style(h)),
                Cell::from(num(&hb["rate_hz"], 1)),
                Cell::from(num(&hb["age_ms"], 0)),
                Cell::from(
                    hb["loss"]
                        .as_f64()
                        .map_or("—".into(), |l| format!("{:.1}%", l * 100.0)),
                ),
                Cell::from(format!(
                    "{}/{}/{}",
                    n["msgs_in"].as_u64().unwrap_or(0),
                    n["msgs_out"].as_u64().unwrap_or(0),
                    n["msgs_rejected"].as_u64().unwrap_or(0)
                )),
                Cell::from(link_s),
            ])
        })
        .collect();
    let t = Table::new(
        rows,
        [
            Constraint::Length(16),
            Constraint::Length(16),
            Constraint::Length(12),
            Constraint::Length(7),
            Constraint::Length(7),
            Constraint::Length(7),
            Constraint::Length(20),
            Constraint::Min(20),
        ],
    )
    .header(
        Row::new([
            "node",
            "role",
            "health",
            "hb Hz",
            "age ms",
            "loss",
            "in/out/rejected",
            "link",
        ])
        .style(Style::default().add_modifier(Modifier::BOLD)),
    )
    .block(Block::default().borders(Borders::ALL).title(format!(
        " nodes · payloads refused here: {} ",
        snap["rejected"].as_u64().unwrap_or(0)
    )));
    f.render_widget(t, a);
}

fn draw_estimators(f: &mut Frame, a: Rect, snap: &Value, view: &View) {
    let rows: Vec<Row> = arr(&snap["estimators"])
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let sel = e["selected"].as_bool() == Some(true);
            let t = &e["test_ratios"];
            let st = &e["stream"];
            let mark = match (sel, i == view.cursor) {
                (true, true) => "▶›",
                (true, false) => "▶ ",
                (false, true) => " ›",
                _ => "  ",
            };
            let row = Row::new(vec![
                Cell::from(format!("{mark}{}", e["id"].as_str().unwrap_or("?"))),
                Cell::from(e["variant"].as_str().unwrap_or("—").to_string()),
                {
                    let st = e["status"].as_str().unwrap_or("—");
                    Cell::from(st.to_string()).style(health_style(st))
                },
                Cell::from(num(&st["rate_hz"], 0)),
                Cell::from(num(&st["age_ms"], 0)),
                Cell::from(
                    st["loss"]
                        .as_f64()
                        .map_or("—".into(), |l| format!("{:.1}%", l * 100.0)),
                ),
                Cell::from(format!(
                    "{}/{}/{}",
                    num(&e["roll_deg"], 1),
                    num(&e["pitch_deg"], 1),
                    num(&e["yaw_deg"], 1)
                )),
                Cell::from(num(&e["h_m"], 1)),
                Cell::from(num(&e["ground_speed_mps"], 1)),
                ratio_cell(&t["gnss_pos"]),
                ratio_cell(&t["gnss_vel"]),
                ratio_cell(&t["height"]),
                ratio_cell(&t["mag"]),
                ratio_cell(&t["max"]),
            ]);
            if sel {
                row.style(Style::default().add_modifier(Modifier::BOLD))
            } else {
                row
            }
        })
        .collect();
    let s = &snap["selected"];
    let title = if s.is_object() {
        format!(
            " estimators · selected {} ({}{}), {} switches ",
            s["id"]
                .as_str()
                .or(s["estimator_id"].as_str())
                .unwrap_or("?"),
            s["reason"].as_str().unwrap_or("?"),
            if s["manual"].as_bool() == Some(true) {
                ", manual"
            } else {
                ""
            },
            s["switches"].as_u64().unwrap_or(0)
        )
    } else {
        " estimators · no selection received ".into()
    };
    let t = Table::new(
        rows,
        [
            Constraint::Length(14),
            Constraint::Length(8),
            Constraint::Length(10),
            Constraint::Length(5),
            Constraint::Length(7),
            Constraint::Length(6),
            Constraint::Length(18),
            Constraint::Length(8),
            Constraint::Length(6),
            Constraint::Length(6),
            Constraint::Length(6),
            Constraint::Length(6),
            Constraint::Length(6),
            Constraint::Length(6),
        ],
    )
    .header(
        Row::new([
            "  id",
            "variant",
            "status",
            "Hz",
            "age ms",
            "loss",
            "roll/pitch/yaw°",
            "h m",
            "gs m/s",
            "τ pos",
            "τ vel",
            "τ hgt",
            "τ mag",
            "τ max",
        ])
        .style(Style::default().add_modifier(Modifier::BOLD)),
    )
    .block(Block::default().borders(Borders::ALL).title(title));
    f.render_widget(t, a);
}

/// A text artificial horizon: `w`×`h` characters, sky blank, ground `░`, the aircraft
/// symbol in the middle; pitch moves the horizon by `h / 40` rows per degree.
pub fn horizon_lines(roll_deg: f64, pitch_deg: f64, w: usize, h: usize) -> Vec<String> {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let per_deg = h as f64 / 40.0;
    let (s, c) = roll_deg.to_radians().sin_cos();
    let mut out = Vec::with_capacity(h);
    for r in 0..h {
        let mut line = String::with_capacity(w);
        for col in 0..w {
            // Screen coordinates (x right, y up), characters about twice as tall as wide.
            let x = (col as f64 + 0.5 - cx) / 2.0;
            let y = cy - (r as f64 + 0.5);
            // Height above the horizon: a right roll turns the world, and so the horizon,
            // counter-clockwise on the screen (the ground rises on the right); nose up
            // lowers the horizon.
            let yh = -x * s + y * c + pitch_deg * per_deg;
            line.push(if yh < 0.0 { '░' } else { ' ' });
        }
        out.push(line);
    }
    if h > 0 && w >= 7 {
        let mid = h / 2;
        let mut chars: Vec<char> = out[mid].chars().collect();
        let c0 = w / 2 - 3;
        for (i, ch) in "──╋──".chars().enumerate() {
            chars[c0 + 1 + i] = ch;
        }
        out[mid] = chars.into_iter().collect();
    }
    out
}

fn draw_attitude(f: &mut Frame, a: Rect, s: &Value) {
    let block = Block::default()
        .borders(Borders::ALL)
        .title(" attitude (selected) ");
    let inner = block.inner(a);
    f.render_widget(block, a);
    if !s.is_object() {
        f.render_widget(Paragraph::new("no nav/selected yet"), inner);
        return;
    }
    let [hz, nums] = Layout::horizontal([Constraint::Min(12), Constraint::Length(24)]).areas(inner);
    let roll = s["roll_deg"].as_f64().unwrap_or(0.0);
    let pitch = s["pitch_deg"].as_f64().unwrap_or(0.0);
    let lines: Vec<Line> = horizon_lines(roll, pitch, hz.width as usize, hz.height as usize)
        .into_iter()
        .map(|l| Line::styled(l, Style::default().fg(Color::Rgb(176, 128, 64))))
        .collect();
    f.render_widget(Paragraph::new(lines), hz);
    let bar = |v: f64, full: f64| {
        let n = ((v.abs() / full).min(1.0) * 8.0).round() as usize;
        format!("{}{}", "█".repeat(n), "·".repeat(8 - n))
    };
    let gs = s["ground_speed_mps"].as_f64().unwrap_or(0.0);
    let text = vec![
        Line::from(format!("roll    {:>7.1}°", roll)),
        Line::from(format!("        {}", bar(roll, 60.0))),
        Line::from(format!("pitch   {:>7.1}°", pitch)),
        Line::from(format!("        {}", bar(pitch, 30.0))),
        Line::from(format!(
            "heading {:>7.1}°",
            s["yaw_deg"].as_f64().unwrap_or(0.0)
        )),
        Line::from(format!(
            "alt     {:>7.1} m",
            s["h_m"].as_f64().unwrap_or(0.0)
        )),
        Line::from(format!("speed   {:>7.1} m/s", gs)),
        Line::from(format!(
            "climb   {:>7.1} m/s",
            s["climb_mps"].as_f64().unwrap_or(0.0)
        )),
        Line::from(vec![
            Span::raw("status  "),
            Span::styled(
                s["status"].as_str().unwrap_or("?").to_string(),
                health_style(s["status"].as_str().unwrap_or("?")),
            ),
        ]),
    ];
    f.render_widget(Paragraph::new(text), nums);
}

fn draw_gnss(f: &mut Frame, a: Rect, snap: &Value) {
    let g = &snap["gnss"];
    let text = if g.is_object() {
        let st = &g["stream"];
        vec![
            Line::from(format!(
                "fix     {} ({})",
                g["fix_name"].as_str().unwrap_or("?"),
                g["fix"]
            )),
            Line::from(format!("sats    {}", g["num_sv"])),
            Line::from(format!(
                "DOP     h {} v {} p {}",
                num(&g["hdop"], 1),
                num(&g["vdop"], 1),
                num(&g["pdop"], 1)
            )),
            Line::from(format!("hacc    {} m", num(&g["hacc_m"], 1))),
            Line::from(format!("lat     {}", num(&g["lat_deg"], 6))),
            Line::from(format!("lon     {}", num(&g["lon_deg"], 6))),
            Line::from(format!("h       {} m", num(&g["h_m"], 1))),
            Line::from(format!(
                "rate    {} Hz, age {} ms",
                num(&st["rate_hz"], 1),
                num(&st["age_ms"], 0)
            )),
            Line::from(format!(
                "loss    {} of {}",
                st["lost"].as_u64().unwrap_or(0),
                st["received"].as_u64().unwrap_or(0) + st["lost"].as_u64().unwrap_or(0)
            )),
        ]
    } else {
        vec![Line::from("no GNSS fix received")]
    };
    f.render_widget(
        Paragraph::new(text).block(Block::default().borders(Borders::ALL).title(" GNSS ")),
        a,
    );
}

fn draw_track(f: &mut Frame, a: Rect, snap: &Value) {
    let pts: Vec<(f64, f64)> = arr(&snap["track"])
        .iter()
        .filter_map(|p| Some((p[1].as_f64()?, p[0].as_f64()?)))
        .collect();
    let block = Block::default().borders(Borders::ALL).title(" track ");
    if pts.is_empty() {
        f.render_widget(Paragraph::new("no track yet").block(block), a);
        return;
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in &pts {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    let pad = ((x1 - x0).max(y1 - y0) * 0.05).max(1e-5);
    let c = Canvas::default()
        .block(block)
        .x_bounds([x0 - pad, x1 + pad])
        .y_bounds([y0 - pad, y1 + pad])
        .paint(move |ctx| {
            ctx.draw(&Points {
                coords: &pts,
                color: Color::Cyan,
            });
        });
    f.render_widget(c, a);
}

fn draw_keys(f: &mut Frame, a: Rect, gate: &Value, view: &View) {
    let first = match &view.input {
        Input::Code(c) => Line::from(format!(
            "command code: {}_   (Enter unlocks, Esc cancels)",
            "*".repeat(c.chars().count())
        )),
        Input::Keys => {
            let cmds = if gate["enabled"].as_bool() == Some(true) {
                if gate["unlocked"].as_bool() == Some(true) {
                    "s select · a automatic · r reset · l lock"
                } else {
                    "u unlock commands"
                }
            } else {
                "commands disabled (no --command-code)"
            };
            Line::from(format!("q quit · ↑↓ choose estimator · {cmds}"))
        }
    };
    f.render_widget(
        Paragraph::new(vec![
            first.style(Style::default().add_modifier(Modifier::DIM)),
            Line::from(view.message.clone()),
        ]),
        a,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::command::CommandGate;
    use crate::monitor::MonitorState;
    use common::msg::{
        name, FixType, GnssFix, HealthState, Heartbeat, LinkStats, NavState, NodeRole, SelectedNav,
        SolutionStatus, TestRatios,
    };
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;
    use std::time::{Duration, Instant};

    fn nav(id: &str, roll: f64, pos_ratio: f32) -> NavState {
        NavState {
            estimator_id: name(id).unwrap(),
            variant: name(if id.starts_with("eskf") {
                "eskf"
            } else {
                "thesis"
            })
            .unwrap(),
            status: SolutionStatus::Valid,
            roll_deg: roll,
            pitch_deg: 4.0,
            yaw_deg: 271.5,
            vel_ned_mps: [30.0, 40.0, -2.0],
            lat_deg: 49.5,
            lon_deg: 16.25,
            height_m: 612.3,
            test_ratios: TestRatios {
                gnss_pos: Some(pos_ratio),
                gnss_vel: Some(0.2),
                height: Some(0.1),
                ..Default::default()
            },
            ..Default::default()
        }
    }

    /// A known state: a publisher with link counters, two workers, the selection, GNSS.
    fn known_snapshot() -> (Value, Instant) {
        let mut s = MonitorState::default();
        let t0 = Instant::now();
        for i in 0..20u32 {
            let at = t0 + Duration::from_millis(50 * u64::from(i));
            s.on_heartbeat(
                i,
                Heartbeat {
                    node: name("sensors").unwrap(),
                    role: NodeRole::SensorPublisher,
                    state: HealthState::Ok,
                    msgs_out: 1000 + u64::from(i),
                    link: Some(LinkStats {
                        frames_ok: 5000,
                        checksum_errors: 3,
                        lost_frames: 7,
                        reconnects: 1,
                        bytes: 80_000,
                        resyncs: 2,
                    }),
                    ..Default::default()
                },
                at,
            );
            // One heartbeat of the eskf worker lost (seq 10 missing).
            s.on_heartbeat(
                if i >= 10 { i + 1 } else { i },
                Heartbeat {
                    node: name("eskf-a").unwrap(),
                    role: NodeRole::EkfWorker,
                    state: HealthState::Ok,
                    ..Default::default()
                },
                at,
            );
            s.on_nav("eskf-a", i, nav("eskf-a", 15.0, 0.3), at);
            s.on_nav("thesis-a", i, nav("thesis-a", 14.0, 1.7), at);
            s.on_selected(
                i,
                SelectedNav {
                    nav: nav("eskf-a", 15.0, 0.3),
                    switches: 2,
                    ..Default::default()
                },
                at,
            );
        }
        s.on_gnss(
            0,
            GnssFix {
                fix: FixType::Fix3D,
                num_sv: 14,
                hdop: Some(0.7),
                vdop: Some(1.1),
                pdop: Some(1.3),
                hacc_m: Some(1.8),
                lat_deg: 49.5,
                lon_deg: 16.25,
                height_ellipsoid_m: 612.0,
                ..Default::default()
            },
            t0,
        );
        let now = t0 + Duration::from_millis(1000);
        (s.snapshot(now), now)
    }

    fn render(snap: &Value, gate: &Value, view: &View) -> Vec<String> {
        let mut term = Terminal::new(TestBackend::new(140, 40)).unwrap();
        term.draw(|f| draw(f, snap, gate, view)).unwrap();
        let buf = term.backend().buffer().clone();
        (0..buf.area.height)
            .map(|y| {
                (0..buf.area.width)
                    .map(|x| buf[(x, y)].symbol().to_string())
                    .collect::<String>()
            })
            .collect()
    }

    fn line_with<'a>(lines: &'a [String], needle: &str) -> &'a str {
        lines
            .iter()
            .find(|l| l.contains(needle))
            .unwrap_or_else(|| panic!("no line with `{needle}`:\n{}", lines.join("\n")))
    }

    #[test]
    fn renders_nodes_estimators_attitude_gnss_and_read_only_state() {
        let (snap, now) = known_snapshot();
        let gate = CommandGate::new(Some("1234".into())).to_json(now);
        let view = View {
            vehicle: "ul-01".into(),
            ..Default::default()
        };
        let lines = render(&snap, &gate, &view);
        let text = lines.join("\n");
        // The screen, for a look with `--nocapture`.
        eprintln!("{text}");
        assert!(line_with(&lines, "uavnav ground station").contains("READ-ONLY"));
        assert!(text.contains("u unlock commands"), "{text}");
        // Nodes: health, heartbeat rate (20 heartbeats 50 ms apart, counted over the
        // 1 s since the first: 19 Hz), the lost heartbeat, link counters.
        let sensors = line_with(&lines, "sensors");
        assert!(sensors.contains("SensorPublisher") && sensors.contains("OK"));
        assert!(sensors.contains("19.0"), "{sensors}");
        assert!(
            sensors.contains("ok 5000 crc 3 lost 7 resync 2 reconn 1"),
            "{sensors}"
        );
        let eskf_node = lines
            .iter()
            .find(|l| l.contains("eskf-a") && l.contains("EkfWorker"))
            .unwrap();
        assert!(
            eskf_node.contains("4.8%"),
            "1 of 21 heartbeats lost: {eskf_node}"
        );
        // Estimators side by side; the selected one marked, test ratios shown.
        let e = lines
            .iter()
            .find(|l| l.contains("▶") && l.contains("eskf-a"))
            .expect("selected row");
        assert!(e.contains("Valid") && e.contains("15.0/4.0/271.5") && e.contains("0.30"));
        assert!(e.contains("612.3") && e.contains("50.0"), "{e}");
        let t = lines
            .iter()
            .find(|l| l.contains("thesis-a") && l.contains("thesis"))
            .unwrap();
        assert!(t.contains("1.70") && !t.contains('▶'), "{t}");
        assert!(text.contains("selected eskf-a"), "{text}");
        assert!(text.contains("2 switches"));
        // Attitude numbers, GNSS.
        assert!(line_with(&lines, "roll ").contains("15.0°"));
        assert!(line_with(&lines, "heading").contains("271.5°"));
        assert!(line_with(&lines, "alt ").contains("612.3 m"));
        assert!(line_with(&lines, "speed ").contains("50.0 m/s"));
        assert!(line_with(&lines, "fix ").contains("Fix3D (3)"));
        assert!(line_with(&lines, "sats").contains("14"));
        assert!(line_with(&lines, "DOP").contains("h 0.7 v 1.1 p 1.3"));
        // The horizon: ground below, sky above, the aircraft symbol.
        assert!(text.contains("──╋──"));
        assert!(text.contains('░'));
    }

    #[test]
    fn unlocked_state_and_code_prompt_are_shown_masked() {
        let (snap, now) = known_snapshot();
        let mut g = CommandGate::new(Some("1234".into()));
        g.unlock("1234", now).unwrap();
        let mut view = View::default();
        let ids = estimator_ids(&snap);
        assert_eq!(ids, ["eskf-a", "thesis-a"]);
        let lines = render(&snap, &g.to_json(now), &view);
        assert!(line_with(&lines, "uavnav ground").contains("COMMANDS UNLOCKED (300 s)"));
        assert!(lines
            .join("\n")
            .contains("s select · a automatic · r reset"));
        // Key handling: choose the second row, select it, reset it.
        assert_eq!(view.on_key(Key::Down, &ids), Action::None);
        assert_eq!(
            view.on_key(Key::Char('s'), &ids),
            Action::Send(Command::Select {
                id: Some("thesis-a".into())
            })
        );
        assert_eq!(
            view.on_key(Key::Char('r'), &ids),
            Action::Send(Command::Reset {
                id: "thesis-a".into()
            })
        );
        assert!(render(&snap, &g.to_json(now), &view)
            .iter()
            .any(|l| l.contains(" ›thesis-a")));
        // Typing the code shows stars only, Enter hands it over.
        view.on_key(Key::Char('u'), &ids);
        for c in "98".chars() {
            view.on_key(Key::Char(c), &ids);
        }
        let lines = render(&snap, &g.to_json(now), &view);
        assert!(line_with(&lines, "command code").contains("**_"));
        assert!(!lines.join("").contains("98"));
        assert_eq!(view.on_key(Key::Enter, &ids), Action::Unlock("98".into()));
        assert_eq!(view.on_key(Key::Char('q'), &ids), Action::Quit);
    }

    #[test]
    fn horizon_follows_roll_and_pitch() {
        // Level: top half sky, bottom half ground.
        let l = horizon_lines(0.0, 0.0, 20, 10);
        assert!(!l[0].contains('░') && l[9].chars().all(|c| c == '░'));
        // Nose up 10°: the horizon drops by 2.5 rows; more sky.
        let up = horizon_lines(0.0, 10.0, 20, 10);
        let ground = |v: &[String]| {
            v.iter()
                .flat_map(|s| s.chars())
                .filter(|c| *c == '░')
                .count()
        };
        assert!(ground(&up) < ground(&l));
        // Right roll: the ground rises on the right.
        let r = horizon_lines(30.0, 0.0, 20, 10);
        let left = r.iter().filter(|s| s.starts_with('░')).count();
        let right = r.iter().filter(|s| s.ends_with('░')).count();
        assert!(right > left, "{r:?}");
    }
}
