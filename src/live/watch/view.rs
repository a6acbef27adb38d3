//! The full-screen form of `msr-hil watch`: [`render`] draws a [`Dashboard`] into a ratatui
//! frame of any size. It is a pure function of the state (no clock, no IO), so the tests
//! draw it into ratatui's `TestBackend` and read the cells.
//!
//! Top to bottom: a title line; the figures (rates and worst times, controller, errors,
//! torques, plant), which come first when the terminal is small; the sparklines of |em| and
//! of the contact force, newest at the right; the last events.

use super::plain::status_name;
use super::state::{Dashboard, EVENTS_KEPT, HISTORY_BIN_S, HISTORY_BINS, History, Phase};
use msr_shared::wire::ControllerStatus;
use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style, Stylize};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Paragraph, RenderDirection, Sparkline, Wrap};

/// Lines of figures below the title.
pub const FIGURE_LINES: u16 = 5;

/// Heights of the sections below the title and the figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// Rows of the figures (up to [`FIGURE_LINES`]).
    pub figures: u16,
    /// Rows of each sparkline section, its title line included (0: not shown).
    pub sparks: [u16; 2],
    /// Rows of the events section, its title line included (0: not shown).
    pub events: u16,
}

/// How `height` rows below the title are shared: the figures first, then a title and one
/// row for each sparkline, then the events (up to those held), then the rest to the
/// sparklines.
pub fn plan(height: u16, events_held: usize) -> Plan {
    let figures = height.min(FIGURE_LINES);
    let mut left = height - figures;
    let mut sparks = [0u16; 2];
    for s in &mut sparks {
        if left >= 2 {
            *s = 2;
            left -= 2;
        }
    }
    let want_events = 1 + events_held.clamp(1, EVENTS_KEPT) as u16;
    let events = if left >= 2 { want_events.min(left) } else { 0 };
    left -= events;
    if sparks[1] > 0 {
        sparks[0] += left / 2;
        sparks[1] += left - left / 2;
    } else if sparks[0] > 0 {
        sparks[0] += left;
    }
    Plan {
        figures,
        sparks,
        events,
    }
}

/// Narrower than this, the labels are not padded to a column.
pub const WIDE: u16 = 72;

fn label(s: &str, wide: bool) -> Span<'static> {
    let text = if wide {
        format!("{s:<11}")
    } else {
        format!("{s} ")
    };
    Span::styled(text, Style::new().add_modifier(Modifier::BOLD))
}

fn status_style(code: u32) -> Style {
    match ControllerStatus::from_code(code) {
        Some(ControllerStatus::Running) => Style::new().fg(Color::Green),
        Some(ControllerStatus::Finished) => Style::new().fg(Color::Cyan),
        Some(s) if s.is_safe_stop() => Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        _ => Style::new().fg(Color::Yellow),
    }
}

fn flagged(nonzero: bool) -> Style {
    if nonzero {
        Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)
    } else {
        Style::new()
    }
}

/// The figures, one line each (the fields of the dashboard before ratatui), the labels
/// in a column when `wide`.
pub fn figure_lines(d: &Dashboard, wide: bool) -> Vec<Line<'static>> {
    let label = |s: &str| label(s, wide);
    let mut l = Vec::with_capacity(FIGURE_LINES as usize);
    l.push(match &d.window {
        Some(w) => Line::from(vec![
            label("rates"),
            Span::raw(format!(
                "controller {:.0} Hz  plant {:.0} Hz  worst wake lateness {:.1} µs  worst compute {:.1} µs",
                w.ctrl_hz,
                w.plant_hz,
                w.worst_lateness_ns as f64 / 1e3,
                w.worst_compute_ns as f64 / 1e3
            )),
        ]),
        None => Line::from(vec![label("rates"), Span::raw("measuring…")]),
    });
    match &d.ctrl {
        Some(c) => {
            l.push(Line::from(vec![
                label("controller"),
                Span::raw(format!("cycle {}  status ", c.header.seq)),
                Span::styled(status_name(c.status), status_style(c.status)),
                Span::raw("  overruns "),
                Span::styled(c.overruns.to_string(), flagged(c.overruns > 0)),
                Span::raw(format!(
                    "  contact {}",
                    if c.contact > 0.5 { "yes" } else { "no" }
                )),
            ]));
            l.push(Line::from(vec![
                label("errors"),
                Span::raw(format!(
                    "em {:+.3} mm  er1 {:+.3} mm  er2 {:+.3} mm",
                    c.em * 1e3,
                    c.er[0] * 1e3,
                    c.er[1] * 1e3
                )),
            ]));
            l.push(Line::from(vec![
                label("torques"),
                Span::raw(format!(
                    "applied {:+.2} {:+.2} N·m  computed {:+.2} {:+.2} N·m",
                    c.tau_applied[0], c.tau_applied[1], c.tau_computed[0], c.tau_computed[1]
                )),
            ]));
        }
        None => {
            l.push(Line::from(vec![
                label("controller"),
                Span::raw("no telemetry yet"),
            ]));
            l.push(Line::from(vec![label("errors"), Span::raw("-")]));
            l.push(Line::from(vec![label("torques"), Span::raw("-")]));
        }
    }
    l.push(match &d.plant {
        Some(p) => Line::from(vec![
            label("plant"),
            Span::raw(format!(
                "t {:.3} s  contact force {:.2} N  active faults ",
                p.time_s, p.contact_force
            )),
            Span::styled(
                format!("{:#x}", p.active_faults),
                flagged(p.active_faults != 0),
            ),
            Span::raw(format!(
                "  amp status {:#x} {:#x}",
                p.amp_status[0], p.amp_status[1]
            )),
        ]),
        None => Line::from(vec![label("plant"), Span::raw("no truth yet")]),
    });
    l
}

fn title_line(d: &Dashboard, width: u16) -> Line<'static> {
    let phase = match &d.phase {
        Phase::Waiting { .. } => "waiting for the bench".to_string(),
        Phase::Watching { relayed: true } => "watching (realtime run, via its relay)".into(),
        Phase::Watching { relayed: false } => "watching".into(),
        Phase::Ended => "the run has ended".into(),
    };
    let left = format!(" msr-hil watch · {} · {phase}", d.instance);
    let right = "q quit ";
    let pad = (width as usize).saturating_sub(left.chars().count() + right.chars().count());
    let style = Style::new().add_modifier(Modifier::REVERSED);
    if pad == 0 {
        return Line::styled(left, style);
    }
    Line::styled(format!("{left}{}{right}", " ".repeat(pad)), style)
}

/// A sparkline section: a title line naming the span shown and its peak, then the bars,
/// newest at the right. `scale` converts the value to the unit of `unit`.
fn spark(frame: &mut Frame, area: Rect, what: &str, h: &History, scale: f64, unit: &str) {
    let shown = (area.width as usize).min(h.len());
    let bins: Vec<Option<f64>> = h.bins().rev().take(shown).collect();
    let peak = bins.iter().flatten().copied().reduce(f64::max);
    let least = bins.iter().flatten().copied().reduce(f64::min);
    let span_s = (area.width as usize).min(HISTORY_BINS) as f64 * HISTORY_BIN_S;
    let title = match (least, peak) {
        (Some(l), Some(p)) => format!(
            " {what}, last {span_s:.1} s: peak {:.3} {unit} (bins' peaks from {:.3}) ",
            p * scale,
            l * scale
        ),
        _ => format!(" {what}, last {span_s:.1} s: no samples "),
    };
    // Integer bars on a scale where the peak is 1000.
    let top = peak.filter(|p| *p > 0.0);
    let bars: Vec<Option<u64>> = bins
        .iter()
        .map(|b| b.map(|v| top.map_or(0, |t| (v / t * 1000.0).round() as u64)))
        .collect();
    let w = Sparkline::default()
        .block(Block::new().borders(Borders::TOP).title(title))
        .data(bars)
        .max(1000)
        .direction(RenderDirection::RightToLeft)
        .style(Style::new().fg(Color::Cyan));
    frame.render_widget(w, area);
}

fn rows(area: Rect, y: &mut u16, h: u16) -> Rect {
    let r = Rect::new(
        area.x,
        *y,
        area.width,
        h.min(area.bottom().saturating_sub(*y)),
    );
    *y += r.height;
    r
}

/// Draws the dashboard into the whole frame.
pub fn render(frame: &mut Frame, d: &Dashboard) {
    let area = frame.area();
    if area.height == 0 || area.width == 0 {
        return;
    }
    let mut y = area.y;
    let title = rows(area, &mut y, 1);
    frame.render_widget(Paragraph::new(title_line(d, area.width)), title);
    let body_h = area.bottom() - y;
    if let Phase::Waiting {
        waited,
        timeout,
        looking_for,
    } = &d.phase
    {
        let text = vec![
            Line::from(format!(
                "Waiting for bench instance {:?}: {} s of {} s.",
                d.instance,
                waited.as_secs(),
                msr_shared::clock::secs_text(timeout.as_secs_f64())
            ))
            .bold(),
            Line::from(format!("Looking for {looking_for}.")),
            Line::from(format!(
                "Start it with `msr-hil run --instance {}`.",
                d.instance
            )),
        ];
        let body = rows(area, &mut y, body_h);
        frame.render_widget(Paragraph::new(text).wrap(Wrap { trim: true }), body);
        return;
    }
    let p = plan(body_h, d.events.len());
    let figures = rows(area, &mut y, p.figures);
    frame.render_widget(Paragraph::new(figure_lines(d, area.width >= WIDE)), figures);
    if p.sparks[0] > 0 {
        let r = rows(area, &mut y, p.sparks[0]);
        spark(frame, r, "|em|", &d.em_history, 1e3, "mm");
    }
    if p.sparks[1] > 0 {
        let r = rows(area, &mut y, p.sparks[1]);
        spark(frame, r, "contact force", &d.force_history, 1.0, "N");
    }
    if p.events > 0 {
        let r = rows(area, &mut y, p.events);
        let shown = (p.events - 1) as usize;
        let lines: Vec<Line> = if d.events.is_empty() {
            vec![Line::from("none yet")]
        } else {
            d.events
                .iter()
                .skip(d.events.len().saturating_sub(shown))
                .map(|e| Line::from(e.as_str()))
                .collect()
        };
        let w = Paragraph::new(lines).block(
            Block::new()
                .borders(Borders::TOP)
                .title(format!(" events ({} in all) ", d.events_seen)),
        );
        frame.render_widget(w, r);
    }
}

#[cfg(test)]
mod tests {
    use super::super::state::HISTORY_BINS;
    use super::*;
    use msr_shared::wire::{ControllerTelemetry, PlantTruth};
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;
    use std::time::Duration;

    /// The screen's rows as text.
    fn rows_of(t: &Terminal<TestBackend>) -> Vec<String> {
        let b = t.backend().buffer();
        (0..b.area.height)
            .map(|y| (0..b.area.width).map(|x| b[(x, y)].symbol()).collect())
            .collect()
    }

    fn draw(t: &mut Terminal<TestBackend>, d: &Dashboard) -> Vec<String> {
        t.draw(|f| render(f, d)).expect("draw");
        rows_of(t)
    }

    fn screen(w: u16, h: u16) -> Terminal<TestBackend> {
        Terminal::new(TestBackend::new(w, h)).expect("terminal")
    }

    /// A dashboard 12 s into a run: telemetry and truth every 10 ms with |em| and the
    /// force rising, a gap of 1 s without truth, three events.
    fn running() -> Dashboard {
        let mut d = Dashboard::new("bench1", Phase::Watching { relayed: true });
        for i in 0..1200u64 {
            let s = i as f64 * 0.01;
            d.set_clock(Duration::from_secs_f64(s));
            let mut t = ControllerTelemetry {
                status: ControllerStatus::Running as u32,
                em: 0.001 + s * 1e-4,
                er: [0.000_25, -0.000_5],
                contact: 1.0,
                tau_applied: [12.5, -3.25],
                tau_computed: [20.0, -3.25],
                overruns: 0,
                ..Default::default()
            };
            t.header.seq = 4000 + i;
            d.on_ctrl(&t);
            if !(10.0..11.0).contains(&s) {
                d.on_plant(&PlantTruth {
                    time_s: s,
                    contact_force: 1.0 + s,
                    amp_status: [1, 1],
                    ..Default::default()
                });
            }
        }
        d.refresh(0.2);
        for k in ["start", "fault", "tuning"] {
            d.on_event(&format!(
                r#"{{"source":"controller","kind":"{k}","t_ns":1}}"#
            ));
        }
        d
    }

    fn has(rows: &[String], s: &str) -> bool {
        rows.iter().any(|r| r.contains(s))
    }

    #[test]
    fn the_full_dashboard_shows_every_field_the_sparklines_and_the_events() {
        let d = running();
        let mut t = screen(120, 30);
        let r = draw(&mut t, &d);
        let text = r.join("\n");
        for want in [
            "msr-hil watch · bench1 · watching (realtime run, via its relay)",
            "q quit",
            "rates      controller",
            "worst wake lateness",
            "cycle 5199  status running  overruns 0  contact yes",
            "em +2.199 mm  er1 +0.250 mm  er2 -0.500 mm",
            "applied +12.50 -3.25 N·m  computed +20.00 -3.25 N·m",
            "t 11.990 s  contact force 12.99 N  active faults 0x0  amp status 0x1 0x1",
            // The oldest bin shown holds 6.00 to 6.04 s (or 6.05, rounding).
            "|em|, last 6.0 s: peak 2.199 mm (bins' peaks from 1.60",
            "contact force, last 6.0 s: peak 12.990 N (bins' peaks from 7.0",
            "events (3 in all)",
            "controller start",
            "controller tuning",
        ] {
            assert!(text.contains(want), "{want:?} not on the screen:\n{text}");
        }
        // Each sparkline: its title row, then bars; the newest bin (the peak) is a full
        // bar at the right edge of its bottom row, the oldest shown is lower.
        for title in ["|em|", "contact force,"] {
            let ty = r.iter().position(|l| l.contains(title)).expect(title);
            let below: Vec<&String> = r[ty + 1..]
                .iter()
                .take_while(|l| !l.contains('─'))
                .collect();
            assert!(below.len() >= 2, "{title}: {below:?}");
            let bottom: Vec<char> = below.last().unwrap().chars().collect();
            assert_eq!(bottom.len(), 120);
            assert_eq!(bottom[119], '█', "{title}: newest bar\n{text}");
            let top: Vec<char> = below[0].chars().collect();
            assert_eq!(
                top[119], '█',
                "{title}: the peak reaches the top row\n{text}"
            );
            assert_ne!(
                top[0], '█',
                "{title}: the oldest bar shown is not the peak\n{text}"
            );
            assert!(
                bottom.iter().filter(|c| "▁▂▃▄▅▆▇█".contains(**c)).count() >= 90,
                "{title}: bars\n{text}"
            );
        }
        // The second without truth (10 to 11 s) is a gap of 20 empty bins in the force
        // sparkline, its newest bin (11.95 s) at column 119 − 20 = 99: columns 80 to 99,
        // give or take the bins at its edges.
        let fy = r.iter().position(|l| l.contains("contact force,")).unwrap();
        let force_rows: Vec<Vec<char>> = r[fy + 1..]
            .iter()
            .take_while(|l| !l.contains('─'))
            .map(|l| l.chars().collect())
            .collect();
        let bottom = force_rows.last().unwrap();
        assert!(
            (81..99).all(|x| bottom[x] == ' '),
            "the gap is not drawn empty: {:?}",
            &bottom[75..105]
        );
        assert!(
            bottom[78] != ' ' && bottom[101] != ' ',
            "{:?}",
            &bottom[75..105]
        );
    }

    #[test]
    fn a_history_wider_than_the_window_shows_its_newest_part() {
        let d = running();
        let mut t = screen(300, 30);
        let r = draw(&mut t, &d);
        // The whole 10 s history fits; the title says so.
        assert!(has(&r, "|em|, last 10.0 s"), "{}", r.join("\n"));
        assert_eq!(d.em_history.len(), HISTORY_BINS);
    }

    #[test]
    fn resizing_never_panics_and_small_screens_keep_the_key_figures() {
        let d = running();
        let mut t = screen(120, 30);
        draw(&mut t, &d);
        for (w, h) in [
            (80, 24),
            (60, 12),
            (50, 8),
            (40, 6),
            (20, 3),
            (10, 1),
            (1, 1),
            (0, 0),
            (200, 60),
        ] {
            t.backend_mut().resize(w, h);
            let r = draw(&mut t, &d);
            assert_eq!(r.len(), h as usize);
            if h >= 6 && w >= 40 {
                let text = r.join("\n");
                for want in [
                    "cycle 5199",
                    "status running",
                    "em +2.199 mm",
                    "contact force 12.99",
                ] {
                    assert!(text.contains(want), "{w}x{h}: {want:?} missing:\n{text}");
                }
            }
        }
        // 50x8: the figures, and one sparkline (title and one row of bars).
        t.backend_mut().resize(50, 8);
        let r = draw(&mut t, &d);
        assert!(r[6].contains("|em|"), "{}", r.join("\n"));
        assert!(r[7].contains('█'), "{}", r.join("\n"));
    }

    #[test]
    fn the_waiting_screen_says_what_it_waits_for() {
        let d = Dashboard::new(
            "bench9",
            Phase::Waiting {
                waited: Duration::from_millis(3_400),
                timeout: Duration::from_secs(30),
                looking_for: crate::live::Taps::looking_for("bench9"),
            },
        );
        let mut t = screen(80, 12);
        let text = draw(&mut t, &d).join("\n");
        for want in [
            "waiting for the bench",
            "Waiting for bench instance \"bench9\": 3 s of 30 s.",
            "msr-hil/bench9/view/{controller-telemetry,plant-truth,events}",
            "msr-hil/bench9/{controller-telemetry,plant-truth,events}",
            "msr-hil run --instance bench9",
        ] {
            assert!(text.contains(want), "{want:?} missing:\n{text}");
        }
        // Narrow: the text wraps instead of being lost.
        let mut t = screen(30, 12);
        let text = draw(&mut t, &d).join("\n");
        assert!(text.contains("bench9"), "{text}");
    }

    #[test]
    fn before_data_the_figures_say_so() {
        let d = Dashboard::new("b", Phase::Watching { relayed: false });
        let text = draw(&mut screen(80, 20), &d).join("\n");
        for want in [
            "measuring…",
            "no telemetry yet",
            "no truth yet",
            "no samples",
            "none yet",
        ] {
            assert!(text.contains(want), "{want:?} missing:\n{text}");
        }
    }

    #[test]
    fn the_plan_puts_the_figures_first_and_never_overflows() {
        for h in 0..80u16 {
            for ev in [0, 3, 20] {
                let p = plan(h, ev);
                assert!(
                    p.figures + p.sparks[0] + p.sparks[1] + p.events <= h,
                    "{h} {p:?}"
                );
                assert_eq!(p.figures, h.min(FIGURE_LINES));
                if h >= FIGURE_LINES + 4 {
                    assert!(p.sparks[0] >= 2 && p.sparks[1] >= 2, "{h} {p:?}");
                }
            }
        }
        assert_eq!(
            plan(24, 3),
            Plan {
                figures: 5,
                sparks: [7, 8],
                events: 4
            }
        );
    }
}
