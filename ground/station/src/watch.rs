//! `sar ground watch`: the ground station in a terminal. Every vehicle heard on the
//! network; for the selected one a map (fence, track, ROIs, pending route), its mode,
//! battery, failsafe, link and the age of its newest sample, its ROIs and events; keys send
//! commands after a confirmation. `--json` prints the samples instead, one per line.
//!
//! The station beats (`sar/ground/<station>/heartbeat`) twice a second: the vehicles'
//! failsafes count it as the ground link.

use ratatui::crossterm::event::{self, Event as TermEvent, KeyCode, KeyEventKind};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::Line;
use ratatui::widgets::canvas::{Canvas, Line as MapLine, Points};
use ratatui::widgets::{Block, List, ListItem, Paragraph};
use sar_telemetry::CommandReply;
use sar_telemetry::GroundCommand;
use sar_telemetry::ground::{GroundView, VehicleView, describe_reply};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// `sar ground watch`: the ground station in a terminal: every vehicle heard, the
/// selected one's map, status, ROIs and events; keys send commands (with a confirmation).
#[derive(clap::Args)]
pub struct Options {
    /// A Zenoh configuration (a client of the router: what `certs` wrote for a station).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Listen here in peer mode (a LAN, or a vehicle that connects to this station).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Connect here (a router, or a vehicle listening).
    #[arg(long)]
    pub connect: Vec<String>,
    /// This station's name: its heartbeat key and the name its commands are logged with.
    #[arg(long, default_value = "ground")]
    pub station: String,
    /// Print every sample as a JSON line instead of drawing (for scripts).
    #[arg(long)]
    pub json: bool,
    /// With `--json`: stop after this many samples (0: never).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
}

fn session(o: &Options) -> anyhow::Result<zenoh::Session> {
    let mut z = match &o.config {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        None => {
            let mut z = zenoh::Config::default();
            z.insert_json5("mode", "\"peer\"")
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            z.insert_json5("scouting/multicast/enabled", "false")
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            z
        }
    };
    if !o.listen.is_empty() {
        z.insert_json5("listen/endpoints", &serde_json::to_string(&o.listen)?)
            .map_err(|e| anyhow::anyhow!("--listen: {e}"))?;
    }
    if !o.connect.is_empty() {
        z.insert_json5("connect/endpoints", &serde_json::to_string(&o.connect)?)
            .map_err(|e| anyhow::anyhow!("--connect: {e}"))?;
    }
    zenoh::open(z)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))
}

/// A command on its way: the vehicle's answer comes back on a thread of its own, so the
/// screen never waits for the radio.
fn send(
    session: &zenoh::Session,
    vehicle: &str,
    command: GroundCommand,
    station: &str,
    tx: mpsc::Sender<String>,
) {
    let session = session.clone();
    let key = format!("sar/{vehicle}/cmd/{}?station={station}", command.name());
    std::thread::spawn(move || {
        let line = match session.get(&key).timeout(Duration::from_secs(8)).wait() {
            Err(e) => format!("{}: not sent: {e}", command.name()),
            Ok(replies) => match replies.recv() {
                Ok(r) => match r.result() {
                    Ok(s) => match serde_json::from_slice::<CommandReply>(&s.payload().to_bytes()) {
                        Ok(reply) => describe_reply(&reply, None),
                        Err(e) => format!("{}: unreadable answer: {e}", command.name()),
                    },
                    Err(e) => format!(
                        "{}: refused: {}",
                        command.name(),
                        String::from_utf8_lossy(&e.payload().to_bytes())
                    ),
                },
                // No answer at all: the router's access control (a viewer), or the vehicle is gone.
                Err(_) => format!(
                    "{}: no answer (not allowed, or the vehicle is out of reach)",
                    command.name()
                ),
            },
        };
        let _ = tx.send(line);
    });
}

/// The name the station beats under: its user name when it authenticates to a router
/// (the router lets a station publish only its own heartbeat), else `--station`.
fn heartbeat_name(o: &Options) -> anyhow::Result<String> {
    let Some(p) = &o.config else {
        return Ok(o.station.clone());
    };
    let z = zenoh::Config::from_file(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    Ok(z.get_json("transport/auth/usrpwd/user")
        .ok()
        .and_then(|j| serde_json::from_str::<Option<String>>(&j).ok().flatten())
        .unwrap_or_else(|| o.station.clone()))
}

pub fn run(o: Options) -> anyhow::Result<()> {
    let session = session(&o)?;
    let samples = session
        .declare_subscriber("sar/**")
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing: {e}"))?;
    let heartbeat = session
        .declare_publisher(format!("sar/ground/{}/heartbeat", heartbeat_name(&o)?))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the heartbeat: {e}"))?;
    let start = Instant::now();
    let mut view = GroundView::default();
    // A late joiner: the newest of every key now, not at the next change.
    if let Ok(replies) = session.get("sar/*/**").timeout(Duration::from_secs(2)).wait() {
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                take(&mut view, &o, s, start);
            }
        }
    }
    if o.json {
        return json_loop(&o, &samples, &heartbeat);
    }
    let mut terminal = ratatui::init();
    let result = (|| -> anyhow::Result<()> {
        let (tx, rx) = mpsc::channel();
        let mut selected = 0usize;
        let mut confirm: Option<(String, GroundCommand)> = None;
        let mut last_reply =
            String::from("keys: ↑/↓ vehicle  h hold  r resume  t return home  l land  q quit");
        let mut next_beat = Instant::now();
        loop {
            if Instant::now() >= next_beat {
                let _ = heartbeat.put(format!("{{\"station\":\"{}\"}}", o.station)).wait();
                next_beat += Duration::from_millis(500);
            }
            while let Ok(Some(s)) = samples.try_recv() {
                take(&mut view, &o, &s, start);
            }
            while let Ok(line) = rx.try_recv() {
                last_reply = line;
            }
            let ids: Vec<String> = view.vehicles.keys().cloned().collect();
            selected = selected.min(ids.len().saturating_sub(1));
            let now_s = start.elapsed().as_secs_f64();
            let prompt = match &confirm {
                Some((v, c)) => format!("send {} to {v}? y / n", c.name().to_uppercase()),
                None => last_reply.clone(),
            };
            terminal.draw(|f| draw(f, &view, &ids, selected, now_s, &o.station, &prompt))?;
            if !event::poll(Duration::from_millis(100))? {
                continue;
            }
            let TermEvent::Key(k) = event::read()? else {
                continue;
            };
            if k.kind != KeyEventKind::Press {
                continue;
            }
            if let Some((v, c)) = confirm.take() {
                if matches!(k.code, KeyCode::Char('y') | KeyCode::Char('Y')) {
                    last_reply = format!("{}: sent to {v}, waiting for the answer", c.name());
                    send(&session, &v, c, &o.station, tx.clone());
                } else {
                    last_reply = format!("{}: not sent", c.name());
                }
                continue;
            }
            let command = match k.code {
                KeyCode::Char('q') | KeyCode::Esc => return Ok(()),
                KeyCode::Up => {
                    selected = selected.saturating_sub(1);
                    None
                }
                KeyCode::Down => {
                    selected += 1;
                    None
                }
                KeyCode::Char('h') => Some(GroundCommand::Hold),
                KeyCode::Char('r') => Some(GroundCommand::Resume),
                KeyCode::Char('t') => Some(GroundCommand::ReturnHome),
                KeyCode::Char('l') => Some(GroundCommand::Land),
                _ => None,
            };
            if let (Some(c), Some(v)) = (command, ids.get(selected)) {
                confirm = Some((v.clone(), c));
            }
        }
    })();
    ratatui::restore();
    result
}

fn take(view: &mut GroundView, _o: &Options, s: &zenoh::sample::Sample, start: Instant) {
    view.on_sample(
        s.key_expr().as_str(),
        &s.payload().to_bytes(),
        start.elapsed().as_secs_f64(),
    );
}

fn json_loop(
    o: &Options,
    samples: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    heartbeat: &zenoh::pubsub::Publisher<'_>,
) -> anyhow::Result<()> {
    let mut printed = 0u64;
    let mut next_beat = Instant::now();
    loop {
        if Instant::now() >= next_beat {
            let _ = heartbeat.put(format!("{{\"station\":\"{}\"}}", o.station)).wait();
            next_beat += Duration::from_millis(500);
        }
        let Ok(Some(s)) = samples.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        let payload = s.payload().to_bytes();
        let value: serde_json::Value = serde_json::from_slice(&payload)
            .unwrap_or_else(|_| serde_json::Value::String(format!("{} bytes", payload.len())));
        println!(
            "{}",
            serde_json::json!({"key": s.key_expr().as_str(), "value": value})
        );
        printed += 1;
        if o.count > 0 && printed >= o.count {
            return Ok(());
        }
    }
}

fn draw(
    f: &mut ratatui::Frame,
    view: &GroundView,
    ids: &[String],
    selected: usize,
    now_s: f64,
    station: &str,
    prompt: &str,
) {
    let [title, body, bottom] =
        Layout::vertical([Constraint::Length(1), Constraint::Min(10), Constraint::Length(1)]).areas(f.area());
    f.render_widget(
        Paragraph::new(format!(
            "sar ground · station {station} · {} vehicle(s) · {} malformed sample(s)",
            ids.len(),
            view.malformed
        ))
        .bold(),
        title,
    );
    f.render_widget(Paragraph::new(prompt.to_string()).fg(Color::Yellow), bottom);
    let [left, right] =
        Layout::horizontal([Constraint::Percentage(40), Constraint::Percentage(60)]).areas(body);
    let [list_area, status_area, rois_area, events_area] = Layout::vertical([
        Constraint::Length(ids.len().clamp(1, 6) as u16 + 2),
        Constraint::Length(8),
        Constraint::Min(4),
        Constraint::Length(7),
    ])
    .areas(left);
    let items: Vec<ListItem> = ids
        .iter()
        .enumerate()
        .map(|(i, id)| {
            let v = &view.vehicles[id];
            let mode = v
                .planner
                .as_ref()
                .map(|p| format!("{:?}", p.mode))
                .unwrap_or_else(|| "?".into());
            let line = format!(
                "{} {id:<8} {mode:<10} {:5.1} s",
                if i == selected { ">" } else { " " },
                v.age_s(now_s)
            );
            let style = if i == selected {
                Style::new().bold()
            } else {
                Style::new()
            };
            ListItem::new(line).style(style)
        })
        .collect();
    f.render_widget(
        List::new(items).block(Block::bordered().title("vehicles")),
        list_area,
    );
    let Some(v) = ids.get(selected).map(|id| &view.vehicles[id]) else {
        f.render_widget(
            Paragraph::new("no vehicle heard yet").block(Block::bordered().title("map")),
            right,
        );
        return;
    };
    f.render_widget(
        Paragraph::new(status_lines(v, now_s)).block(Block::bordered().title("status")),
        status_area,
    );
    let rois: Vec<ListItem> = v
        .rois
        .iter()
        .map(|r| {
            ListItem::new(format!(
                "ROI {:>3} {:<9} ({:6.1}, {:6.1}) m {:3.0} %",
                r.id,
                format!("{:?}", r.state),
                r.position_ned.north,
                r.position_ned.east,
                r.confidence * 100.0
            ))
        })
        .collect();
    f.render_widget(
        List::new(rois).block(Block::bordered().title(format!("ROIs ({})", v.rois.len()))),
        rois_area,
    );
    let events: Vec<ListItem> = v
        .events
        .iter()
        .rev()
        .take(5)
        .map(|e| ListItem::new(e.clone()))
        .collect();
    f.render_widget(
        List::new(events).block(Block::bordered().title("events")),
        events_area,
    );
    f.render_widget(map(v), right);
}

fn status_lines(v: &VehicleView, now_s: f64) -> Vec<Line<'static>> {
    let mut out = Vec::new();
    if let Some(s) = &v.state {
        out.push(Line::from(format!(
            "{:?} {}  alt {:.0} m  battery {:.0} % {:.1} V",
            s.flight_mode,
            if s.armed { "armed" } else { "disarmed" },
            -s.position_ned.down,
            s.battery_percent,
            s.battery_voltage
        )));
    }
    if let Some(p) = &v.planner {
        out.push(Line::from(format!(
            "planner {:?}  sweep {}/{}  ROIs pending {} visited {}",
            p.mode, p.sweep_index, p.sweep_total, p.pending_rois, p.visited_rois
        )));
    }
    let fs = v
        .failsafe
        .as_ref()
        .map(|f| format!("{:?} ({:?})", f.action, f.reason))
        .unwrap_or_else(|| "?".into());
    out.push(Line::from(format!("failsafe {fs}")));
    if let Some(l) = &v.link {
        out.push(Line::from(format!(
            "autopilot link {:?}  losses {}  silence {} ms",
            l.status, l.losses, l.silence_ms
        )));
    }
    out.push(Line::from(format!(
        "newest sample {:.1} s ago, {} samples",
        v.age_s(now_s),
        v.samples
    )));
    out
}

/// The map, north up: x is east, y is north (m about home).
fn map(v: &VehicleView) -> impl ratatui::widgets::Widget + '_ {
    let mut pts: Vec<[f64; 2]> = v.track.iter().copied().collect();
    if let Some(m) = &v.mission {
        pts.extend(m.fence.iter().copied());
    }
    pts.extend(v.rois.iter().map(|r| [r.position_ned.north, r.position_ned.east]));
    let (mut n0, mut n1, mut e0, mut e1) = (-10.0f64, 10.0f64, -10.0f64, 10.0f64);
    for p in &pts {
        n0 = n0.min(p[0]);
        n1 = n1.max(p[0]);
        e0 = e0.min(p[1]);
        e1 = e1.max(p[1]);
    }
    let pad = 0.05 * (n1 - n0).max(e1 - e0);
    Canvas::default()
        .block(Block::bordered().title("map (north up): fence, track, ROIs, route"))
        .x_bounds([e0 - pad, e1 + pad])
        .y_bounds([n0 - pad, n1 + pad])
        .paint(move |ctx| {
            if let Some(m) = &v.mission {
                for (a, b) in m.fence.iter().zip(m.fence.iter().cycle().skip(1)) {
                    ctx.draw(&MapLine {
                        x1: a[1],
                        y1: a[0],
                        x2: b[1],
                        y2: b[0],
                        color: Color::White,
                    });
                }
            }
            let route: Vec<(f64, f64)> = v.route.iter().map(|p| (p.east as f64, p.north as f64)).collect();
            for w in route.windows(2) {
                ctx.draw(&MapLine {
                    x1: w[0].0,
                    y1: w[0].1,
                    x2: w[1].0,
                    y2: w[1].1,
                    color: Color::Blue,
                });
            }
            let track: Vec<(f64, f64)> = v.track.iter().map(|p| (p[1], p[0])).collect();
            ctx.draw(&Points {
                coords: &track,
                color: Color::Green,
            });
            for r in &v.rois {
                ctx.print(
                    r.position_ned.east,
                    r.position_ned.north,
                    Line::from(format!("R{}", r.id)).fg(Color::Red),
                );
            }
            if let Some(p) = v.track.back() {
                ctx.print(p[1], p[0], Line::from("▲").fg(Color::Yellow));
            }
        })
}
