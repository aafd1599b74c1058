//! `fdi top`: every instance running on this machine, one row per motor.
//!
//! Instances are found by listing the iceoryx2 services `fdi/*/stats`
//! (nothing to keep by hand); each row is the last once-a-second summary
//! ([`shared::Stats`]) of that instance's classifier. `fdi top` only
//! subscribes, to services that exist: it never creates one, and starting
//! or stopping it disturbs no instance. It wakes once a second (absolute
//! time), or on a key.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Read as _;
use std::os::fd::AsRawFd as _;

use shared::{CLASS_NONE, CLASS_UNKNOWN, Inlet, Stats, monotonic_ns, shutdown, topic};

/// A summary older than this is of a classifier that stopped reporting (s).
const STALE_S: f64 = 3.0;

/// What `fdi top` knows of one instance.
#[derive(Debug)]
struct Row {
    inlet: Inlet<Stats>,
    last: Option<Stats>,
}

/// The instances and their last summaries.
#[derive(Debug, Default)]
struct Fleet {
    rows: BTreeMap<String, Row>,
}

impl Fleet {
    /// Lists the instances again (new ones subscribed, gone ones dropped)
    /// and takes every summary waiting.
    fn refresh(&mut self, node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>) {
        match shared::ipc::instances_with(topic::STATS) {
            Ok(names) => {
                self.rows.retain(|k, _| names.contains(k));
                for n in names {
                    if !self.rows.contains_key(&n)
                        && let Ok(inlet) = Inlet::open_existing(node, &n, topic::STATS)
                    {
                        self.rows.insert(n, Row { inlet, last: None });
                    }
                }
            }
            Err(e) => eprintln!("fdi top: {e}"),
        }
        for r in self.rows.values_mut() {
            while let Ok(Some(s)) = r.inlet.receive() {
                r.last = Some(*s);
            }
        }
    }

    fn names(&self) -> Vec<String> {
        self.rows.keys().cloned().collect()
    }
}

fn class_text(s: &Stats) -> String {
    match s.reported_class {
        CLASS_NONE => "-".into(),
        CLASS_UNKNOWN => "unknown".into(),
        c if s.n_classes as usize == shared::paper::N_CLASSES && c >= 0 => {
            format!("{c} {}", shared::paper::CLASS_NAMES[c as usize])
        }
        c => c.to_string(),
    }
}

/// The table's header.
pub const HEADER: [&str; COLUMNS] = [
    "instance", "class", "state", "post", "R [Ω]", "ΔR [Ω]", "Δī [A]", "change", "link", "bad",
    "gated", "BER", "e2e p99", "age",
];

/// Columns of the table.
pub const COLUMNS: usize = 14;

/// A departure and its sd, `+0.165±0.004`; `-` while unknown.
fn size(v: f64, sd: f64) -> String {
    if v.is_finite() { format!("{v:+.3}±{sd:.3}") } else { "-".into() }
}

/// One row's cells.
fn cells(name: &str, s: Option<&Stats>, now_ns: u64) -> [String; COLUMNS] {
    let Some(s) = s else {
        let mut c: [String; COLUMNS] = Default::default();
        c[0] = name.to_owned();
        c[2] = "starting".into();
        return c;
    };
    let age = now_ns.saturating_sub(s.t_ns) as f64 / 1e9;
    let state = if age > STALE_S { "gone".to_owned() } else { s.state().as_str().to_owned() };
    let period_s = match s.period_ms {
        0 => shared::protocol::DEFAULT_PERIOD_S,
        ms => f64::from(ms) / 1e3,
    };
    let change = if s.motor.since_change == u64::MAX {
        format!("none ({})", s.changes)
    } else {
        format!("{:.0}s ago ({})", s.motor.since_change as f64 * period_s, s.changes)
    };
    let l = &s.link;
    let link = if l.t_ns == 0 {
        "-".to_owned()
    } else if l.connected != 0 {
        format!("up {}", l.frames_good)
    } else {
        "down".to_owned()
    };
    let bad = l.bad_sot + l.bad_eot + l.bad_checksum + l.bad_range;
    [
        name.to_owned(),
        class_text(s),
        state,
        format!("{:.3}", s.posterior),
        format!("{:.3}", s.motor.r_ohm),
        size(s.motor.delta_r_ohm, s.motor.delta_r_sd),
        size(s.motor.delta_i_a, s.motor.delta_i_sd),
        change,
        link,
        format!("{bad}/{}", l.deadline_misses),
        s.estimator.gated().to_string(),
        if l.t_ns == 0 { "-".into() } else { format!("{:.0e}", s.ber) },
        if s.e2e_last.count > 0 {
            format!("{:.2} ms", s.e2e_last.p99_ns as f64 / 1e6)
        } else {
            "-".into()
        },
        format!("{age:.0}s"),
    ]
}

const WIDTHS: [usize; COLUMNS] = [20, 16, 9, 6, 7, 13, 13, 14, 12, 9, 6, 6, 10, 5];

/// The table as text (`--plain`).
fn plain_table(f: &Fleet, now_ns: u64) -> String {
    let mut out = String::new();
    let line = |out: &mut String, c: &[String]| {
        for (i, (cell, w)) in c.iter().zip(WIDTHS).enumerate() {
            if i > 0 {
                out.push(' ');
            }
            let _ = write!(out, "{cell:<w$}");
        }
        let end = out.trim_end().len();
        out.truncate(end);
        out.push('\n');
    };
    line(&mut out, &HEADER.map(str::to_owned));
    for (name, r) in &f.rows {
        line(&mut out, &cells(name, r.last.as_ref(), now_ns));
    }
    if f.rows.is_empty() {
        out += "(no instance running: no fdi/*/stats service)\n";
    }
    out
}

/// Runs `fdi top` until `q`, Ctrl-C or (plain) `count` tables.
pub fn run(plain: bool, count: Option<u64>) -> anyhow::Result<()> {
    use std::io::IsTerminal;
    let node = shared::ipc::node("fdi-top")?;
    let mut fleet = Fleet::default();
    let mut next = monotonic_ns();
    if plain || !std::io::stdout().is_terminal() || !std::io::stdin().is_terminal() {
        let mut printed = 0u64;
        // Subscribe first and print a second later: a summary comes once a
        // second and a new subscriber gets none of the past.
        fleet.refresh(&node);
        next += 1_100_000_000;
        let _ = shared::sleep_until_ns(next);
        while !shutdown::requested() && count.is_none_or(|c| printed < c) {
            fleet.refresh(&node);
            let now = monotonic_ns();
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            print!(
                "# fdi top, unix time {t}, {} instances\n{}\n",
                fleet.rows.len(),
                plain_table(&fleet, now)
            );
            use std::io::Write;
            std::io::stdout().flush()?;
            printed += 1;
            next += 1_000_000_000;
            let _ = shared::sleep_until_ns(next);
        }
        return Ok(());
    }
    let mut screen = tui::Screen::enter()?;
    let mut selected = 0usize;
    loop {
        fleet.refresh(&node);
        let names = fleet.names();
        selected = selected.min(names.len().saturating_sub(1));
        let now = monotonic_ns();
        let rows: Vec<[String; COLUMNS]> =
            fleet.rows.iter().map(|(n, r)| cells(n, r.last.as_ref(), now)).collect();
        screen.draw(&rows, selected)?;
        next += 1_000_000_000;
        // Keys until the next second.
        loop {
            if shutdown::requested() {
                return Ok(());
            }
            match screen.key_until(next)? {
                None => break,
                Some(tui::Key::Quit) => return Ok(()),
                Some(tui::Key::Up) => selected = selected.saturating_sub(1),
                Some(tui::Key::Down) => {
                    selected = (selected + 1).min(names.len().saturating_sub(1))
                }
                Some(tui::Key::Enter) => {
                    if let Some(name) = names.get(selected) {
                        screen.suspend()?;
                        open_dashboard(name);
                        screen = tui::Screen::enter()?;
                    }
                }
                Some(tui::Key::Other) => continue,
            }
            let rows: Vec<[String; COLUMNS]> =
                fleet.rows.iter().map(|(n, r)| cells(n, r.last.as_ref(), monotonic_ns())).collect();
            screen.draw(&rows, selected)?;
        }
        if next < monotonic_ns() {
            next = monotonic_ns();
        }
    }
}

/// The motor's full dashboard, `classifier watch --instance NAME`, on this
/// terminal until it is closed.
fn open_dashboard(instance: &str) {
    let bin = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("classifier")))
        .filter(|p| p.exists())
        .unwrap_or_else(|| "classifier".into());
    match std::process::Command::new(&bin).args(["watch", "--instance", instance]).status() {
        Ok(_) => {}
        Err(e) => eprintln!("fdi top: cannot start {} ({e})", bin.display()),
    }
}

/// The interactive table.
mod tui {
    use super::*;
    use ratatui::layout::Constraint;
    use ratatui::style::{Modifier, Style};
    use ratatui::widgets::{Block, Borders, Row as TRow, Table, TableState};

    /// A key typed.
    pub enum Key {
        Up,
        Down,
        Enter,
        Quit,
        Other,
    }

    /// The terminal while the table is up; restored on drop.
    pub struct Screen {
        raw: classifier::RawTerminal,
    }

    impl Screen {
        pub fn enter() -> std::io::Result<Self> {
            Ok(Self { raw: classifier::RawTerminal::enter()? })
        }

        /// Gives the terminal back (to open a dashboard).
        pub fn suspend(mut self) -> std::io::Result<()> {
            self.raw.restore();
            Ok(())
        }

        pub fn draw(&mut self, rows: &[[String; COLUMNS]], selected: usize) -> std::io::Result<()> {
            let widths = WIDTHS.map(|w| Constraint::Length(w as u16));
            let body: Vec<TRow> = rows.iter().map(|r| TRow::new(r.clone())).collect();
            let n = rows.len();
            let table = Table::new(body, widths)
                .header(TRow::new(HEADER).style(Style::default().add_modifier(Modifier::BOLD)))
                .row_highlight_style(Style::default().add_modifier(Modifier::REVERSED))
                .block(Block::default().borders(Borders::ALL).title(format!(
                    " fdi top: {n} instances — ↑/↓ pick, Enter opens its dashboard, q quits "
                )));
            let mut state = TableState::default();
            if n > 0 {
                state.select(Some(selected));
            }
            self.raw.terminal.draw(|f| f.render_stateful_widget(table, f.area(), &mut state))?;
            Ok(())
        }

        /// Waits for a key until `deadline_ns` (CLOCK_MONOTONIC); `None` at the deadline.
        pub fn key_until(&mut self, deadline_ns: u64) -> std::io::Result<Option<Key>> {
            let stdin = std::io::stdin();
            let left = deadline_ns.saturating_sub(monotonic_ns());
            let timeout = std::time::Duration::from_nanos(left);
            let mut pfd = libc::pollfd { fd: stdin.as_raw_fd(), events: libc::POLLIN, revents: 0 };
            let ts = libc::timespec {
                tv_sec: timeout.as_secs() as libc::time_t,
                tv_nsec: timeout.subsec_nanos() as libc::c_long,
            };
            // SAFETY: one valid pollfd and timespec for the call; null sigmask.
            let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
            if rc <= 0 || pfd.revents & libc::POLLIN == 0 {
                return Ok(None);
            }
            let mut buf = [0u8; 16];
            let n = stdin.lock().read(&mut buf)?;
            Ok(Some(match &buf[..n] {
                [b'q' | b'Q'] | [0x1b] => Key::Quit,
                [0x1b, b'[', b'A'] | [b'k'] => Key::Up,
                [0x1b, b'[', b'B'] | [b'j'] => Key::Down,
                [b'\r' | b'\n'] => Key::Enter,
                [] => Key::Quit,
                _ => Key::Other,
            }))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_says_class_state_and_latency() {
        let s = Stats {
            t_ns: 10_000_000_000,
            n_classes: 5,
            reported_class: 1,
            posterior: 0.991,
            motor: shared::MotorState {
                r_ohm: 4.321,
                since_change: u64::MAX,
                delta_r_ohm: 0.6104,
                delta_r_sd: 0.0201,
                delta_i_a: f64::NAN,
                ..Default::default()
            },
            e2e_last: shared::LatencySummary { count: 50, p99_ns: 6_500_000, ..Default::default() },
            estimator: shared::EstimatorCounters {
                gated_implausible: 2,
                gated_innovation: 3,
                ..Default::default()
            },
            ber: 1e-3,
            link: shared::LinkHealth {
                t_ns: 1,
                connected: 1,
                frames_good: 77,
                ..Default::default()
            },
            ..Stats::default()
        };
        let c = cells("pump1", Some(&s), 11_000_000_000);
        assert_eq!(c[0], "pump1");
        assert!(c[1].starts_with("1 "), "{}", c[1]);
        assert_eq!(c[2], "ok");
        assert_eq!(c[4], "4.321");
        assert_eq!((c[5].as_str(), c[6].as_str()), ("+0.610±0.020", "-"), "ΔR, Δī");
        assert_eq!(c[8], "up 77");
        assert_eq!((c[10].as_str(), c[11].as_str()), ("5", "1e-3"), "gated, BER");
        assert_eq!(c[12], "6.50 ms");
        // A classifier that stopped reporting is gone, whatever it said last.
        assert_eq!(cells("pump1", Some(&s), 20_000_000_000)[2], "gone");
    }
}
