//! board-sim on a line: waits for the master's request, then sends a frame
//! every period until token return or the scenario's end, and publishes the
//! truth of each frame on `fdi/<instance>/truth`.
//!
//! Real time (the default): frame k starts at t₀ + k·period on CLOCK_MONOTONIC
//! (absolute sleeps: no drift), and its bytes leave one character time
//! (520.83 µs at 19200 baud) apart, since a pseudo-terminal does not enforce
//! the baud rate. Fast: frames go as fast as the reader takes them; the
//! blocking write is the back-pressure, so none is lost.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Duration;

use runtime::Process;
use runtime::args::BoardSimArgs;
use runtime::process::StartError;
use shared::{
    BAUD, COMMAND_LEN, Command, CommandKind, Delivery, Outlet, Truth, monotonic_ns,
    protocol::char_time_ns, shutdown, sleep_until_ns, topic,
};

use super::board::{Board, BoardSample};
use super::config::{Line, SimConfig, resolve};
use super::link::{Impaired, Link, LinkAction};
use crate::transport::{Pty, SerialTransport, Transport};

/// Wall time a disconnect lasts in fast mode (in real time it lasts its
/// scenario interval).
const FAST_DISCONNECT: Duration = Duration::from_millis(500);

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
    /// The process could not start (another board-sim runs this instance,
    /// or the signals or iceoryx2 failed).
    #[error(transparent)]
    Start(#[from] StartError),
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

/// A run on its line: the outlet of the truth, the commands from the
/// master, and what it did so far.
struct Sim<'a> {
    cfg: &'a SimConfig,
    truth: Option<Outlet<Truth>>,
    commands: mpsc::Receiver<Command>,
    commands_tx: mpsc::Sender<Command>,
    line: Option<OpenLine>,
    summary: SimSummary,
}

/// When frame k starts: t₀ + (k − k₀)·period, restarted after a token return.
#[derive(Debug, Clone, Copy)]
struct Schedule {
    t0: u64,
    k0: u64,
    period_ns: u64,
}

impl Schedule {
    /// Frame 0 a millisecond from now.
    fn new(period_ns: u64) -> Self {
        Self { t0: monotonic_ns() + 1_000_000, k0: 0, period_ns }
    }

    /// Frame `k` a millisecond from now.
    fn restart(&mut self, k: u64) {
        *self = Self { k0: k, ..Self::new(self.period_ns) };
    }

    fn at(&self, k: u64) -> u64 {
        self.t0 + (k - self.k0) * self.period_ns
    }
}

impl Sim<'_> {
    /// Sends frames from `request` on until the board's last frame (true:
    /// wait for the token), a stop (true), or a token return after which no
    /// request comes (false).
    fn send_frames(&mut self, request: Command) -> Result<bool, SimError> {
        let cfg = self.cfg;
        let mut board =
            Board::new(cfg.profile.clone(), cfg.scenario.clone(), cfg.seed, request.period_ms);
        let mut link = Link::new(&cfg.scenario, cfg.seed, board.period_s());
        tracing::info!(
            period_ms = request.period_ms,
            frames = board.total_frames(),
            "token received, sending"
        );
        let mut schedule = Schedule::new(u64::from(request.period_ms) * 1_000_000);
        let mut down_until: Option<f64> = None;
        while let Some(mut sample) = board.next_frame() {
            self.summary.frames_built += 1;
            if shutdown::requested() {
                break;
            }
            if !self.take_commands(&mut schedule, sample.truth.seq) {
                return Ok(false);
            }
            let sample_ns = if cfg.fast {
                monotonic_ns()
            } else {
                let at = schedule.at(sample.truth.seq);
                let _ = sleep_until_ns(at); // EINTR: the loop sees shutdown next frame
                at
            };
            let t = sample.truth.motor_time_s;
            let imp = link.impair(t, &sample.bytes);
            self.publish_truth(&mut sample, sample_ns, &imp)?;
            // A disconnect: close the line, and bring a new one up when it ends.
            if let LinkAction::Disconnect { until_s } = imp.action {
                self.disconnect(t, until_s);
                down_until = Some(until_s);
                continue;
            }
            if down_until.take().is_some() {
                self.line = Some(open_line(&cfg.line, &self.commands_tx)?);
                tracing::info!(motor_time_s = t, "link up again");
            }
            if imp.action != LinkAction::Silence {
                self.write_frame(imp.as_slice(), sample_ns)?;
            }
        }
        Ok(true)
    }

    /// The master's commands since the last frame: after a token return,
    /// the wait for the next request (false: none came), then the schedule
    /// starts again at frame `k`.
    fn take_commands(&mut self, schedule: &mut Schedule, k: u64) -> bool {
        while let Ok(c) = self.commands.try_recv() {
            match c.kind {
                CommandKind::TokenReturn => {
                    self.summary.token_returns += 1;
                    tracing::info!("token returned, idle");
                    if wait_for_request(&self.commands, &mut self.summary, None).is_none() {
                        return false;
                    }
                    schedule.restart(k);
                }
                CommandKind::Request => self.summary.requests += 1, // already sending
            }
        }
        true
    }

    fn publish_truth(
        &mut self,
        sample: &mut BoardSample,
        sample_ns: u64,
        imp: &Impaired,
    ) -> Result<(), SimError> {
        sample.truth.sample_ns = sample_ns;
        sample.truth.link_fault = imp.flags;
        if let Some(out) = &self.truth {
            out.send(sample.truth)?;
        }
        Ok(())
    }

    fn disconnect(&mut self, t: f64, until_s: f64) {
        if self.line.take().is_some() {
            self.summary.disconnects += 1;
            tracing::info!(motor_time_s = t, until_s, "link down (disconnect)");
            if self.cfg.fast {
                std::thread::sleep(FAST_DISCONNECT);
            }
        }
    }

    /// Puts one (impaired) frame on the line: at once in fast mode, else
    /// each byte when its stop bit ends, t_k + (j+1)·10/baud.
    fn write_frame(&mut self, bytes: &[u8], sample_ns: u64) -> Result<(), SimError> {
        let Some(l) = self.line.as_mut() else { return Ok(()) };
        let res = if self.cfg.fast {
            l.tx.write_all(bytes)
        } else {
            let char_ns = char_time_ns(BAUD);
            let mut r = Ok(());
            for (j, b) in bytes.iter().enumerate() {
                let at = sample_ns + (j as u64 + 1) * char_ns;
                let _ = sleep_until_ns(at);
                let late = monotonic_ns().saturating_sub(at);
                self.summary.max_late_ns = self.summary.max_late_ns.max(late);
                self.summary.late_bytes += u64::from(late > 1_000_000);
                r = l.tx.write_all(std::slice::from_ref(b));
                if r.is_err() {
                    break;
                }
            }
            r
        };
        res.map_err(|e| SimError::Line(l.name.clone(), e))?;
        self.summary.frames_sent += 1;
        self.summary.bytes_sent += bytes.len() as u64;
        Ok(())
    }

    /// After the scenario's end: the token return, for at most `linger`.
    fn linger(&mut self) {
        tracing::info!(
            frames = self.summary.frames_sent,
            "scenario over, waiting for token return"
        );
        let deadline = monotonic_ns() + self.cfg.linger.as_nanos() as u64;
        while !shutdown::requested() && monotonic_ns() < deadline {
            match self.commands.recv_timeout(Duration::from_millis(200)) {
                Ok(c) if c.kind == CommandKind::TokenReturn => {
                    self.summary.token_returns += 1;
                    break;
                }
                Ok(_) => self.summary.requests += 1,
                Err(_) => {}
            }
        }
    }
}

/// Runs board-sim until the scenario ends (and the master returns the token
/// or `linger` passes), token return, or SIGINT / SIGTERM. `on_ready` gets
/// the line's name once it is up.
pub fn run(cfg: &SimConfig, on_ready: impl FnOnce(&str)) -> Result<SimSummary, SimError> {
    // One board-sim per instance: a second would publish a second truth.
    let process = Process::start("board-sim", &cfg.instance)?;
    let delivery = if cfg.fast { Delivery::Lossless } else { Delivery::RealTime };
    let truth = match cfg.publish_truth {
        true => Some(Outlet::<Truth>::open(process.node(), &cfg.instance, topic::TRUTH, delivery)?),
        false => None,
    };
    let (commands_tx, commands) = mpsc::channel();
    let line = open_line(&cfg.line, &commands_tx)?;
    on_ready(&line.name);
    tracing::info!(line = %line.name, scenario = %cfg.scenario.name,
        profile = %cfg.profile.name, fast = cfg.fast, "waiting for the master's request");
    let mut sim =
        Sim { cfg, truth, commands, commands_tx, line: Some(line), summary: SimSummary::default() };
    let Some(request) = wait_for_request(&sim.commands, &mut sim.summary, None) else {
        return Ok(sim.summary);
    };
    if !sim.send_frames(request)? {
        return Ok(sim.summary);
    }
    if shutdown::requested() {
        tracing::info!(frames = sim.summary.frames_sent, "stopping on a signal");
    } else {
        sim.linger();
    }
    Ok(sim.summary)
}

/// The `board-sim` binary: its settings ([`resolve`]: `[board_sim]` of the
/// instance's files and the flags), then [`run()`], which prints
/// `ready <line>` on stdout once the line is up.
pub fn main(args: BoardSimArgs) -> anyhow::Result<()> {
    shared::ipc::validate_instance(&args.instance)?;
    let file = runtime::config::load_for(&args.instance, args.config.as_deref())?;
    let cfg = resolve(&file, &args)?;
    let summary = run(&cfg, |name| {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "ready {name}");
        let _ = out.flush();
    })?;
    tracing::info!(?summary, "board-sim done");
    Ok(())
}
