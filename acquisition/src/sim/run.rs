//! board-sim on a line: waits for the master's request, then sends a frame
//! every period until token return or the scenario's end, and publishes the
//! truth of each frame on `fdi/<instance>/truth`.
//!
//! Real time (the default): frame k starts at t₀ + k·period on CLOCK_MONOTONIC
//! (absolute sleeps: no drift), and its bytes leave one character time
//! (520.83 µs at 19200 baud) apart, since a pseudo-terminal does not enforce
//! the baud rate. Fast: frames go as fast as the reader takes them; the
//! blocking write is the back-pressure, so none is lost.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Duration;

use shared::{
    BAUD, COMMAND_LEN, Command, CommandKind, Delivery, Outlet, Truth, monotonic_ns,
    protocol::char_time_ns, shutdown, sleep_until_ns, topic,
};

use super::board::Board;
use super::link::{Link, LinkAction};
use super::profile::Profile;
use super::scenario::Scenario;
use crate::transport::{Pty, SerialTransport, Transport};

/// Where board-sim talks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Line {
    /// A pseudo-terminal whose slave is linked at this path.
    Pty(PathBuf),
    /// A real serial device.
    Port(String),
}

/// Everything a board-sim run needs. [`SimConfig::new`] states the defaults.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// The line.
    pub line: Line,
    /// As fast as the reader takes frames, instead of real time. By default, false.
    pub fast: bool,
    /// Motor profile. By default, `paper`.
    pub profile: Profile,
    /// Scenario. By default, `paper-1`.
    pub scenario: Scenario,
    /// Seed of all randomness. By default, 1.
    pub seed: u64,
    /// Instance name for the truth channel. By default, `motor0`.
    pub instance: String,
    /// Publish the truth channel. By default, true.
    pub publish_truth: bool,
    /// How long to wait for token return after the scenario's end. By default, 10 s.
    pub linger: Duration,
    /// Wall time a disconnect lasts in fast mode (in real time it lasts its
    /// scenario interval). By default, 500 ms.
    pub fast_disconnect: Duration,
}

impl SimConfig {
    /// Defaults on `line`.
    pub fn new(line: Line) -> Self {
        Self {
            line,
            fast: false,
            profile: Profile::paper(),
            scenario: Scenario::builtin("paper-1").expect("built-in"),
            seed: 1,
            instance: shared::DEFAULT_INSTANCE.to_owned(),
            publish_truth: true,
            linger: Duration::from_secs(10),
            fast_disconnect: Duration::from_millis(500),
        }
    }
}

/// Why board-sim stopped early.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The line could not be opened or written.
    #[error("line {0}: {1}")]
    Line(String, std::io::Error),
    /// The serial device could not be opened.
    #[error(transparent)]
    Port(#[from] crate::transport::PortOpenError),
    /// iceoryx2 failed.
    #[error(transparent)]
    Ipc(#[from] shared::IpcError),
}

/// What a run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimSummary {
    /// Frames the board built (sent or not).
    pub frames_built: u64,
    /// Frames put on the line (possibly impaired).
    pub frames_sent: u64,
    /// Bytes put on the line.
    pub bytes_sent: u64,
    /// Request commands received.
    pub requests: u64,
    /// Token returns received.
    pub token_returns: u64,
    /// Disconnects simulated.
    pub disconnects: u64,
    /// Real time: bytes written more than 1 ms after their instant.
    pub late_bytes: u64,
    /// Real time: the latest a byte was written after its instant (ns).
    pub max_late_ns: u64,
}

/// An open line: the transport, the pty keeping the link alive, and the
/// reader thread delivering commands.
struct OpenLine {
    tx: Box<dyn Transport>,
    _pty: Option<Pty>,
    name: String,
    /// Tells the reader thread to let go of its handle, so that closing the
    /// line really closes it (the other side sees the hang-up).
    stop: Arc<AtomicBool>,
}

impl Drop for OpenLine {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

fn open_line(line: &Line, commands: &mpsc::Sender<Command>) -> Result<OpenLine, SimError> {
    let (tx, pty, name): (Box<dyn Transport>, Option<Pty>, String) = match line {
        Line::Pty(path) => {
            let mut pty = Pty::open_linked(path)
                .map_err(|e| SimError::Line(path.display().to_string(), e))?;
            let name = format!("{} -> {}", path.display(), pty.device().display());
            let master = pty.take_master().expect("fresh pty");
            (Box::new(master), Some(pty), name)
        }
        Line::Port(dev) => (Box::new(SerialTransport::open(dev, BAUD)?), None, dev.clone()),
    };
    let rx = tx.try_clone_box().map_err(|e| SimError::Line(name.clone(), e))?;
    let stop = Arc::new(AtomicBool::new(false));
    spawn_command_reader(rx, commands.clone(), stop.clone());
    Ok(OpenLine { tx, _pty: pty, name, stop })
}

/// Reads the master's commands on its own thread: a 5-byte window slides
/// over the input; a malformed command is answered with silence (SPEC §2).
fn spawn_command_reader(
    mut rx: Box<dyn Transport>,
    out: mpsc::Sender<Command>,
    stop: Arc<AtomicBool>,
) {
    std::thread::spawn(move || {
        let mut win = [0u8; COMMAND_LEN];
        let mut len = 0;
        let mut buf = [0u8; 64];
        while !stop.load(Ordering::SeqCst) {
            let n = match rx.read_timeout(&mut buf, Duration::from_millis(50)) {
                Ok(n) => n,
                Err(_) => return, // line closed: a disconnect or the end
            };
            for &b in &buf[..n] {
                if len == COMMAND_LEN {
                    win.copy_within(1.., 0);
                    len -= 1;
                }
                win[len] = b;
                len += 1;
                if len == COMMAND_LEN
                    && let Ok(cmd) = Command::decode(&win)
                {
                    len = 0;
                    if out.send(cmd).is_err() {
                        return;
                    }
                }
            }
        }
    });
}

/// Waits for a request; `None` on shutdown or after `limit`.
fn wait_for_request(
    commands: &mpsc::Receiver<Command>,
    summary: &mut SimSummary,
    limit: Option<Duration>,
) -> Option<Command> {
    let start = monotonic_ns();
    loop {
        if shutdown::requested() {
            return None;
        }
        if let Some(l) = limit
            && monotonic_ns() - start > l.as_nanos() as u64
        {
            return None;
        }
        match commands.recv_timeout(Duration::from_millis(200)) {
            Ok(c) if c.kind == CommandKind::Request => {
                summary.requests += 1;
                return Some(c);
            }
            Ok(_) => summary.token_returns += 1,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                // No reader (line closed under us): sleep out the wait.
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }
}

/// Runs board-sim until the scenario ends (and the master returns the token
/// or `linger` passes), token return, or SIGINT / SIGTERM.
pub fn run(cfg: SimConfig, mut on_ready: impl FnMut(&str)) -> Result<SimSummary, SimError> {
    let mut summary = SimSummary::default();
    let node = shared::ipc::node("board-sim")?;
    let delivery = if cfg.fast { Delivery::Lossless } else { Delivery::RealTime };
    let truth = if cfg.publish_truth {
        Some(Outlet::<Truth>::open(&node, &cfg.instance, topic::TRUTH, delivery)?)
    } else {
        None
    };
    let (cmd_tx, cmd_rx) = mpsc::channel();
    let mut line = Some(open_line(&cfg.line, &cmd_tx)?);
    on_ready(&line.as_ref().expect("open").name);
    tracing::info!(line = %line.as_ref().expect("open").name, scenario = %cfg.scenario.name,
        profile = cfg.profile.name, fast = cfg.fast, "waiting for the master's request");

    let Some(request) = wait_for_request(&cmd_rx, &mut summary, None) else {
        return Ok(summary);
    };
    let period_ns = u64::from(request.period_ms) * 1_000_000;
    let mut board =
        Board::new(cfg.profile.clone(), cfg.scenario.clone(), cfg.seed, request.period_ms);
    let mut link = Link::new(&cfg.scenario, cfg.seed, board.period_s());
    let char_ns = char_time_ns(BAUD);
    tracing::info!(
        period_ms = request.period_ms,
        frames = board.total_frames(),
        "token received, sending"
    );

    let mut t0 = monotonic_ns() + 1_000_000;
    let mut k0 = 0u64; // frame index at t0 (the schedule restarts after token return)
    let mut down_until: Option<f64> = None;
    while let Some(mut sample) = board.next_frame() {
        summary.frames_built += 1;
        if shutdown::requested() {
            break;
        }
        // Token return: stop sending until the next request.
        while let Ok(c) = cmd_rx.try_recv() {
            match c.kind {
                CommandKind::TokenReturn => {
                    summary.token_returns += 1;
                    tracing::info!("token returned, idle");
                    if wait_for_request(&cmd_rx, &mut summary, None).is_none() {
                        return Ok(summary);
                    }
                    t0 = monotonic_ns() + 1_000_000;
                    k0 = sample.truth.seq;
                }
                CommandKind::Request => summary.requests += 1, // already sending
            }
        }
        let sample_ns = if cfg.fast {
            monotonic_ns()
        } else {
            let at = t0 + (sample.truth.seq - k0) * period_ns;
            let _ = sleep_until_ns(at); // EINTR: the loop sees shutdown next frame
            at
        };
        let t = sample.truth.motor_time_s;
        let imp = link.impair(t, &sample.bytes);
        sample.truth.sample_ns = sample_ns;
        sample.truth.link_fault = imp.flags;
        if let Some(out) = &truth {
            out.send(sample.truth)?;
        }
        // A disconnect: close the line, and bring a new one up when it ends.
        if let LinkAction::Disconnect { until_s } = imp.action {
            if line.take().is_some() {
                summary.disconnects += 1;
                tracing::info!(motor_time_s = t, until_s, "link down (disconnect)");
                if cfg.fast {
                    std::thread::sleep(cfg.fast_disconnect);
                }
            }
            down_until = Some(until_s);
            continue;
        }
        if down_until.take().is_some() {
            line = Some(open_line(&cfg.line, &cmd_tx)?);
            tracing::info!(motor_time_s = t, "link up again");
        }
        if imp.action == LinkAction::Silence {
            continue;
        }
        let Some(l) = line.as_mut() else { continue };
        let bytes = imp.as_slice();
        let res = if cfg.fast {
            l.tx.write_all(bytes)
        } else {
            // Each byte arrives when its stop bit ends: t_k + (j+1)·10/baud.
            let mut r = Ok(());
            for (j, b) in bytes.iter().enumerate() {
                let at = sample_ns + (j as u64 + 1) * char_ns;
                let _ = sleep_until_ns(at);
                let late = monotonic_ns().saturating_sub(at);
                summary.max_late_ns = summary.max_late_ns.max(late);
                summary.late_bytes += u64::from(late > 1_000_000);
                r = l.tx.write_all(std::slice::from_ref(b));
                if r.is_err() {
                    break;
                }
            }
            r
        };
        res.map_err(|e| SimError::Line(l.name.clone(), e))?;
        summary.frames_sent += 1;
        summary.bytes_sent += bytes.len() as u64;
    }
    if shutdown::requested() {
        tracing::info!(frames = summary.frames_sent, "stopping on a signal");
        return Ok(summary);
    }
    tracing::info!(frames = summary.frames_sent, "scenario over, waiting for token return");
    let deadline = monotonic_ns() + cfg.linger.as_nanos() as u64;
    while !shutdown::requested() && monotonic_ns() < deadline {
        match cmd_rx.recv_timeout(Duration::from_millis(200)) {
            Ok(c) if c.kind == CommandKind::TokenReturn => {
                summary.token_returns += 1;
                break;
            }
            Ok(_) => summary.requests += 1,
            Err(_) => {}
        }
    }
    Ok(summary)
}
