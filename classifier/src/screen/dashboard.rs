//! The live dashboard, drawn with ratatui from a [`View`]: the reported
//! class with the departure's size (ΔR̂, Δī and their sd), each posterior
//! as a bar, R̂ and K̂_E over the chart span, link
//! health, latency percentiles, counters and the latest log lines.
//!
//! [`render`] draws into any backend, so tests draw into `TestBackend`.

use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, Paragraph};
use shared::{CLASS_NONE, CLASS_UNKNOWN};

use super::View;

fn class_color(c: i32) -> Color {
    match c {
        CLASS_NONE => Color::Gray,
        CLASS_UNKNOWN => Color::Magenta,
        0 => Color::Green,
        _ => Color::Red,
    }
}

/// Draws the whole dashboard. `logs`: the latest log lines, oldest first.
pub fn render(frame: &mut Frame, m: &View, logs: &[String]) {
    let n = m.class_names.len() as u16;
    let area = frame.area();
    let [head, mid, charts, log] = Layout::vertical([
        Constraint::Length(5),
        Constraint::Length((n + 2).max(10)),
        Constraint::Min(6),
        // two log lines on a small terminal, three from 32 rows
        Constraint::Length(if area.height >= 32 { 5 } else { 4 }),
    ])
    .areas(area);
    render_head(frame, head, m);
    let [post, link, lat] =
        Layout::horizontal([Constraint::Min(30), Constraint::Length(21), Constraint::Length(26)])
            .areas(mid);
    render_posteriors(frame, post, m);
    render_link(frame, link, m);
    render_latency(frame, lat, m);
    let [rc, kc] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(charts);
    render_chart(frame, rc, m, 0);
    render_chart(frame, kc, m, 1);
    let lines: Vec<Line> = logs
        .iter()
        .rev()
        .take(log.height.saturating_sub(2) as usize)
        .rev()
        .map(|l| Line::raw(compact_log_line(l)))
        .collect();
    frame.render_widget(Paragraph::new(lines).block(Block::bordered().title(" log ")), log);
}

/// `2026-12-13T05:57:14.284212Z  INFO …` → `05:57:14 INFO …`.
fn compact_log_line(l: &str) -> String {
    let b = l.as_bytes();
    if b.len() > 27 && b[10] == b'T' && b[26] == b'Z' && l.is_char_boundary(27) {
        format!("{} {}", &l[11..19], l[27..].trim_start())
    } else {
        l.to_owned()
    }
}

fn render_head(frame: &mut Frame, area: Rect, m: &View) {
    let features = &m.features;
    let title = format!(
        " FDI classifier · {} · model {} ({}; {} classes) · unknown past r² {:.2} · hold {} · q quits ",
        m.instance,
        m.model_name,
        features.join(", "),
        m.class_names.len(),
        m.bound,
        m.hold
    );
    let lines = match &m.last {
        None => vec![
            Line::raw("REPORTED  none yet: waiting for estimates"),
            Line::raw(""),
            Line::raw(""),
        ],
        Some(d) => {
            let color = class_color(d.reported_class);
            let mut second = format!(
                "instant {}   R̂ {:.4} Ω   K̂_E {:.6} V/rpm   for {} estimates",
                crate::fmt::class_label(d.instant_class),
                d.motor.r_ohm,
                d.motor.ke_v_per_rpm,
                m.reported_for
            );
            if m.last_motor_time_s.is_finite() {
                second.push_str(&format!("   motor time {:.1} s", m.last_motor_time_s));
            }
            vec![
                Line::from(vec![
                    Span::raw("REPORTED  "),
                    Span::styled(
                        m.class_text(d.reported_class),
                        Style::default().fg(color).add_modifier(Modifier::BOLD),
                    ),
                    Span::raw("   state "),
                    Span::styled(
                        d.state().as_str().to_uppercase(),
                        Style::default().fg(state_color(d.state())).add_modifier(Modifier::BOLD),
                    ),
                    // the departure's size, whatever the class
                    Span::raw(format!("   {}", super::size_text(d))),
                ]),
                Line::raw(second),
                Line::raw(format!(
                    "certainty: p {:.4}   {}",
                    d.posteriors[..(d.n_classes as usize).max(1)]
                        .iter()
                        .cloned()
                        .fold(0.0, f64::max),
                    super::change_text(d, m.period_s)
                )),
            ]
        }
    };
    frame.render_widget(Paragraph::new(lines).block(Block::bordered().title(title)), area);
}

fn state_color(s: shared::DiagnosisState) -> Color {
    use shared::DiagnosisState::*;
    match s {
        Ok => Color::Green,
        Changing => Color::Yellow,
        Unknown | Degraded => Color::Magenta,
        Stale => Color::Red,
    }
}

fn render_posteriors(frame: &mut Frame, area: Rect, m: &View) {
    let width = area.width.saturating_sub(2) as usize;
    let name_w = m.class_names.iter().map(|s| s.chars().count()).max().unwrap_or(0).min(16);
    // "i name bar 0.000  r² 12.3"; r² only where the bar keeps 8 cells
    let fixed = name_w + 3 + 6;
    let show_r2 = width >= fixed + 10 + 8;
    let bar_w = width.saturating_sub(fixed + if show_r2 { 10 } else { 0 }).max(1);
    let mut lines = Vec::new();
    for (i, name) in m.class_names.iter().enumerate() {
        let (p, r2) = match &m.last {
            Some(d) => (d.posteriors[i], d.mahalanobis2[i]),
            None => (0.0, f64::NAN),
        };
        let filled = ((p.clamp(0.0, 1.0) * bar_w as f64).round() as usize).min(bar_w);
        let reported = m.last.map(|d| d.reported_class) == Some(i as i32);
        let color = if reported { class_color(i as i32) } else { Color::Cyan };
        let name: String = name.chars().take(name_w).collect();
        lines.push(Line::from(vec![
            Span::raw(format!("{i} {name:<name_w$} ")),
            Span::styled("█".repeat(filled), Style::default().fg(color)),
            Span::styled("·".repeat(bar_w - filled), Style::default().fg(Color::DarkGray)),
            Span::raw(if show_r2 { format!(" {p:.3}  r² {r2:>5.1}") } else { format!(" {p:.3}") }),
        ]));
    }
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" posteriors P(ωᵢ|x) ")),
        area,
    );
}

fn render_link(frame: &mut Frame, area: Rect, m: &View) {
    let state = m.link_state;
    let color = match state {
        "up" => Color::Green,
        _ => Color::Yellow,
    };
    let mut lines = vec![Line::from(vec![
        Span::raw("link "),
        Span::styled(state, Style::default().fg(color).add_modifier(Modifier::BOLD)),
    ])];
    if let Some(l) = &m.link {
        let age = m.link_age_s;
        lines.extend([
            Line::raw(format!("report {age:.1} s ago")),
            Line::raw(format!("frames {}", l.frames_good)),
            Line::raw(format!("bad sot {} eot {}", l.bad_sot, l.bad_eot)),
            Line::raw(format!("bad cs {} range {}", l.bad_checksum, l.bad_range)),
            Line::raw(format!("misses {} rereq {}", l.deadline_misses, l.rerequests)),
            Line::raw(format!("reopens {} drops {}", l.reopens, l.publish_drops)),
        ]);
        if let Some(d) = &m.last {
            // what the checks cannot see: the gate's count and the line's rates
            lines.push(Line::raw(format!("gated {} BER {:.0e}", d.gated, d.ber)));
        }
    } else {
        lines.push(Line::raw("(acquisition's fdi/…/link)"));
    }
    frame.render_widget(Paragraph::new(lines).block(Block::bordered().title(" link ")), area);
}

fn render_latency(frame: &mut Frame, area: Rect, m: &View) {
    let e = m.e2e;
    let o = m.own;
    let c = &m.counters;
    let lines = vec![
        Line::raw("sample → diagnosis [ms]"),
        Line::raw(format!("p50 {:.2}  p90 {:.2}", e.p50, e.p90)),
        Line::raw(format!("p99 {:.2}  p99.9 {:.1}", e.p99, e.p999)),
        Line::raw(format!("max {:.2}  n {}", e.max, e.count)),
        Line::raw(format!("own p50 {:.2} p99 {:.2}", o.p50, o.p99)),
        Line::raw(format!("est {} gaps {} rst {}", c.estimates, c.seq_gaps, c.seq_restarts)),
        Line::raw(format!("log {} errors {}", c.log_rows, c.publish_errors + c.log_errors)),
    ];
    frame.render_widget(Paragraph::new(lines).block(Block::bordered().title(" latency ")), area);
}

fn render_chart(frame: &mut Frame, area: Rect, m: &View, k: usize) {
    let data = &m.series[k];
    let name = m.charted[k];
    let (unit, decimals) = match name {
        "ke_v_per_rpm" => ("V/rpm", 5),
        "i_mean_a" => ("A", 3),
        _ => ("Ω", 3),
    };
    let means: Vec<f64> = m.class_means.iter().map(|c| c[k]).filter(|v| v.is_finite()).collect();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in data.iter().map(|p| p.1).chain(means.iter().copied()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(hi.abs() * 1e-3).max(1e-9);
    let (lo, hi) = (lo - pad, hi + pad);
    let span = m.span_s;
    let lines: Vec<Vec<(f64, f64)>> = means.iter().map(|&v| vec![(-span, v), (0.0, v)]).collect();
    let mut sets = vec![
        Dataset::default()
            .name(name)
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Yellow))
            .data(data),
    ];
    for l in &lines {
        sets.push(
            Dataset::default()
                .marker(Marker::Dot)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(Color::DarkGray))
                .data(l),
        );
    }
    let title = format!(" {name} [{unit}] · last {:.0} min · • class means ", span / 60.0);
    let chart = Chart::new(sets)
        .block(Block::bordered().title(title))
        .legend_position(None)
        .x_axis(
            Axis::default()
                .bounds([-span, 0.0])
                .labels([format!("-{span:.0} s"), "now".to_owned()]),
        )
        .y_axis(
            Axis::default()
                .bounds([lo, hi])
                .labels([format!("{lo:.decimals$}"), format!("{hi:.decimals$}")]),
        );
    frame.render_widget(chart, area);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Model;
    use crate::screen::Monitor;
    use ratatui::{Terminal, backend::TestBackend};
    use shared::{Diagnosis, LinkHealth, Stamps};

    fn screen_text(t: &Terminal<TestBackend>) -> String {
        let buf = t.backend().buffer();
        let mut s = String::new();
        for y in 0..buf.area.height {
            for x in 0..buf.area.width {
                s.push_str(buf[(x, y)].symbol());
            }
            s.push('\n');
        }
        s
    }

    #[test]
    fn shows_reported_class_and_posteriors() {
        let model = Model::paper();
        let mut m = Monitor::new("motor0", &model, 10.828, 50, 20, 600);
        for k in 0..200u64 {
            let mut d = Diagnosis {
                seq: k,
                stamps: Stamps {
                    sample_ns: 1_000_000_000 + k * 20_000_000,
                    estimate_published_ns: 1_006_000_000 + k * 20_000_000,
                    diagnosis_published_ns: 1_006_100_000 + k * 20_000_000,
                    ..Stamps::default()
                },
                motor: shared::MotorState {
                    r_ohm: 2.4658,
                    ke_v_per_rpm: 0.0297,
                    i_mean_a: 0.615,
                    winding_c: 33.4,
                    change_level: [0.12, 0.03],
                    since_change: 600 + k,
                    delta_r_ohm: 0.3164,
                    delta_r_sd: 0.0042,
                    delta_i_a: -0.004,
                    delta_i_sd: 0.011,
                    ..Default::default()
                },
                n_classes: 5,
                reported_class: 2,
                instant_class: 2,
                features: [2.4658, f64::NAN],
                feature_sd: [0.0042, f64::NAN],
                changes: 3,
                gated: 7,
                ber: 1e-3,
                ..Diagnosis::default()
            };
            d.posteriors[..5].copy_from_slice(&[0.0, 0.012, 0.987, 0.001, 0.0]);
            m.record(&d, k as f64 * 0.02, k + 1);
        }
        let now = shared::monotonic_ns();
        m.record_link(
            &LinkHealth { frames_good: 1234, connected: 1, ..LinkHealth::default() },
            now,
        );
        let mut t = Terminal::new(TestBackend::new(120, 32)).unwrap();
        let view = m.view(now);
        t.draw(|f| render(f, &view, &["INFO classifier started".to_owned()])).unwrap();
        let text = screen_text(&t);
        assert!(text.contains("REPORTED  2 +4 Ω on a phase"), "{text}");
        assert!(text.contains("ΔR +0.316 Ω ± 0.004, Δī -0.004 A ± 0.011"), "{text}");
        for p in ["0.000", "0.012", "0.987", "0.001"] {
            assert!(text.contains(p), "posterior {p} missing:\n{text}");
        }
        assert!(text.contains("fault free") && text.contains("+2 kg load"), "{text}");
        assert!(text.contains("link up") && text.contains("frames 1234"), "{text}");
        assert!(text.contains("gated 7 BER 1e-3"), "{text}");
        assert!(text.contains("p50 6.10"), "{text}");
        assert!(text.contains("[Ω] · last 10 min"), "{text}");
        assert!(text.contains("classifier started"), "{text}");
        // the change state and how sure the estimate is
        assert!(text.contains("certainty: p 0.9870"), "{text}");
        assert!(text.contains("change 16.0 s ago (#3), level 0.12/0.03 | sd 0.0042"), "{text}");
        assert!(text.contains("I 0.615 A T 33.4 °C"), "{text}");
        // the smallest usual terminal still shows class and posteriors
        let mut t = Terminal::new(TestBackend::new(80, 24)).unwrap();
        t.draw(|f| render(f, &view, &[])).unwrap();
        let small = screen_text(&t);
        assert!(small.contains("REPORTED  2 +4 Ω on a phase"), "{small}");
        assert!(small.contains("0.987") && small.contains("+2 kg load"), "{small}");
        assert_eq!(
            compact_log_line("2026-12-13T05:57:14.284212Z  INFO reported class now 0"),
            "05:57:14 INFO reported class now 0"
        );
    }

    #[test]
    fn draws_before_any_estimate_and_on_a_tiny_terminal() {
        let model = Model::paper();
        let m = Monitor::new("motor0", &model, 10.828, 50, 20, 600);
        for (w, h) in [(120, 32), (20, 5)] {
            let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
            let view = m.view(0);
            t.draw(|f| render(f, &view, &[])).unwrap();
            if w == 120 {
                assert!(screen_text(&t).contains("none yet"));
            }
        }
    }
}
