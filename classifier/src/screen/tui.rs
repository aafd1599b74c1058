//! The terminal while the dashboard runs: alternate screen, hidden cursor,
//! no echo, no line buffering — but signals kept (ISIG), so Ctrl-C still
//! sends SIGINT and the process stops the same way as under SIGTERM. `q`
//! asks for a stop too. Everything is restored on drop.

use std::io::{Read, Stdout};
use std::os::fd::AsRawFd;

use nix::sys::termios::{self, LocalFlags, SetArg, SpecialCharacterIndices, Termios};
use ratatui::Terminal;
use ratatui::backend::CrosstermBackend;
use ratatui::crossterm::{cursor, execute, terminal};

use super::View;

/// A terminal taken over on stdout: alternate screen, hidden cursor, no
/// echo, no line buffering, signals kept (ISIG). Given back by
/// [`RawTerminal::restore`] or on drop. The dashboard and `fdi top` both
/// draw on one.
pub struct RawTerminal {
    /// The ratatui terminal to draw on.
    pub terminal: Terminal<CrosstermBackend<Stdout>>,
    saved: Option<Termios>,
    active: bool,
}

impl core::fmt::Debug for RawTerminal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RawTerminal").field("active", &self.active).finish_non_exhaustive()
    }
}

impl RawTerminal {
    /// Takes over the terminal on stdout (stdin's modes saved for the restore).
    pub fn enter() -> std::io::Result<Self> {
        let stdin = std::io::stdin();
        let saved = termios::tcgetattr(&stdin).ok();
        if let Some(old) = &saved {
            let mut t = old.clone();
            t.local_flags.remove(LocalFlags::ECHO | LocalFlags::ICANON);
            t.local_flags.insert(LocalFlags::ISIG);
            t.control_chars[SpecialCharacterIndices::VMIN as usize] = 1;
            t.control_chars[SpecialCharacterIndices::VTIME as usize] = 0;
            termios::tcsetattr(&stdin, SetArg::TCSANOW, &t).map_err(std::io::Error::from)?;
        }
        let mut stdout = std::io::stdout();
        let entered = execute!(stdout, terminal::EnterAlternateScreen, cursor::Hide);
        let tui = Terminal::new(CrosstermBackend::new(std::io::stdout()));
        let mut me = match (entered, tui) {
            (Ok(()), Ok(terminal)) => Self { terminal, saved, active: true },
            (Err(e), _) | (_, Err(e)) => {
                restore(&saved);
                return Err(e);
            }
        };
        me.terminal.clear()?;
        Ok(me)
    }

    /// Gives the terminal back as it was (once; drop does it too).
    pub fn restore(&mut self) {
        if std::mem::replace(&mut self.active, false) {
            restore(&self.saved);
        }
    }
}

impl Drop for RawTerminal {
    fn drop(&mut self) {
        self.restore();
    }
}

/// The dashboard's terminal.
#[derive(Debug)]
pub struct Tui {
    raw: RawTerminal,
}

impl Tui {
    /// Takes over the terminal on stdout.
    pub fn enter() -> std::io::Result<Self> {
        Ok(Self { raw: RawTerminal::enter()? })
    }

    /// Redraws.
    pub fn draw(&mut self, view: &View, logs: &[String]) -> std::io::Result<()> {
        self.raw.terminal.draw(|f| super::dashboard::render(f, view, logs))?;
        Ok(())
    }

    /// Whether `q` (or Esc) was typed since the last call; never blocks.
    pub fn quit_typed(&mut self) -> bool {
        let stdin = std::io::stdin();
        let mut quit = false;
        loop {
            let mut pfd = libc::pollfd { fd: stdin.as_raw_fd(), events: libc::POLLIN, revents: 0 };
            // SAFETY: one valid pollfd, zero timeout: a non-blocking readiness check.
            let ready = unsafe { libc::poll(&mut pfd, 1, 0) };
            if ready <= 0 || pfd.revents & libc::POLLIN == 0 {
                return quit;
            }
            let mut buf = [0u8; 64];
            match stdin.lock().read(&mut buf) {
                Ok(0) | Err(_) => return quit,
                Ok(n) => quit |= buf[..n].iter().any(|&b| b == b'q' || b == b'Q' || b == 0x1b),
            }
        }
    }
}

fn restore(saved: &Option<Termios>) {
    let mut stdout = std::io::stdout();
    let _ = execute!(stdout, terminal::LeaveAlternateScreen, cursor::Show);
    if let Some(t) = saved {
        let _ = termios::tcsetattr(std::io::stdin(), SetArg::TCSANOW, t);
    }
}
