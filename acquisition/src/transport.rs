//! The serial line behind a small trait, so a real port (RS-485 adapter), a
//! pseudo-terminal and a test double are interchangeable.
//!
//! - [`Transport`]: write bytes; wait until readable, read what has arrived.
//! - [`FdTransport`]: any file descriptor (a pseudo-terminal's master side).
//! - [`SerialTransport`]: a device opened with `serialport` at 19200 8N1.
//! - [`Pty`]: a pseudo-terminal whose slave side is linked at a path, so
//!   another process opens the path exactly as it would `/dev/ttyUSB0`.

use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::{AsFd, AsRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A byte link.
///
/// The acquisition loop waits with [`Transport::wait_readable`] (or on its
/// clock) and takes what has arrived with [`Transport::read_available`],
/// which never blocks; [`Transport::read_timeout`] is the two together.
pub trait Transport: Send {
    /// Writes all of `bytes`, blocking while the line (or reader) is behind.
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// Waits until a byte can be read or `timeout` passes: true if one can
    /// (a closed or vanished line is an error, not a timeout). A signal
    /// ends the wait early with [`io::ErrorKind::Interrupted`].
    fn wait_readable(&mut self, timeout: Duration) -> io::Result<bool>;
    /// Reads what has arrived, without waiting: `Ok(0)` if nothing has. A
    /// closed or vanished line is an error.
    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize>;
    /// Reads what is there, waiting up to `timeout` for the first byte;
    /// `Ok(0)` on timeout. A closed or vanished line is an error.
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        if !self.wait_readable(timeout)? {
            return Ok(0);
        }
        self.read_available(buf)
    }
    /// A second handle on the same line (for a reader thread).
    fn try_clone_box(&self) -> io::Result<Box<dyn Transport>>;
}

/// Waits until `fd` is readable or `timeout` passes; true if readable.
///
/// ppoll(2) with the timeout in nanoseconds: poll(2)'s whole milliseconds
/// would round a wait of 0.9 ms down to a poll that returns at once, and
/// the caller would spin until its deadline.
pub fn wait_readable(fd: &impl AsRawFd, timeout: Duration) -> io::Result<bool> {
    let mut pfd = libc::pollfd { fd: fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd and one timespec for the duration of the
    // call; a null signal mask leaves the thread's mask as it is.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    match rc {
        -1 => Err(io::Error::last_os_error()),
        0 => Ok(false),
        _ if pfd.revents & (libc::POLLERR | libc::POLLNVAL) != 0 => {
            Err(io::Error::new(io::ErrorKind::BrokenPipe, "line closed"))
        }
        // POLLHUP with no data: the other side is gone.
        _ if pfd.revents & libc::POLLIN == 0 && pfd.revents & libc::POLLHUP != 0 => {
            Err(io::Error::new(io::ErrorKind::BrokenPipe, "line hung up"))
        }
        _ => Ok(true),
    }
}

/// A transport over a file descriptor.
#[derive(Debug)]
pub struct FdTransport {
    file: File,
}

impl FdTransport {
    /// Wraps an open descriptor.
    pub fn new(fd: OwnedFd) -> Self {
        Self { file: File::from(fd) }
    }
}

impl Transport for FdTransport {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.file.write_all(bytes)
    }

    fn wait_readable(&mut self, timeout: Duration) -> io::Result<bool> {
        wait_readable(&self.file, timeout)
    }

    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        // A blocking descriptor (board-sim's side of a pseudo-terminal, whose
        // writes must block): ask first, so the read cannot block.
        if !wait_readable(&self.file, Duration::ZERO)? {
            return Ok(0);
        }
        self.read_ready(buf)
    }

    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        if !wait_readable(&self.file, timeout)? {
            return Ok(0);
        }
        self.read_ready(buf)
    }

    fn try_clone_box(&self) -> io::Result<Box<dyn Transport>> {
        Ok(Box::new(Self { file: self.file.try_clone()? }))
    }
}

impl FdTransport {
    /// One read of a descriptor that poll(2) said is readable.
    fn read_ready(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self.file.read(buf) {
            Ok(0) => Err(io::Error::new(io::ErrorKind::UnexpectedEof, "line closed")),
            other => other,
        }
    }
}

/// A serial device at 19200 8N1, no flow control (SPEC §2), opened
/// exclusively (TIOCEXCL and flock, by `serialport`).
pub struct SerialTransport {
    port: serialport::TTYPort,
}

impl std::fmt::Debug for SerialTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        use serialport::SerialPort;
        f.debug_struct("SerialTransport").field("port", &self.port.name()).finish()
    }
}

/// Why a serial device could not be opened.
#[derive(Debug, thiserror::Error)]
#[error("cannot open serial port {path}: {reason}")]
pub struct PortOpenError {
    /// The device.
    pub path: String,
    /// Why, with what to do.
    pub reason: String,
}

impl SerialTransport {
    /// Opens `path` at `baud` 8N1, exclusively.
    pub fn open(path: &str, baud: u32) -> Result<Self, PortOpenError> {
        let builder = serialport::new(path, baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(100));
        let port = serialport::TTYPort::open(&builder).map_err(|e| PortOpenError {
            path: path.to_owned(),
            reason: match e.kind() {
                // serialport's flock(LOCK_EX | LOCK_NB) on the device failed.
                _ if e.description.contains("exclusive lock") => format!(
                    "another program holds it open exclusively (fuser -v {path} names it); stop that program"
                ),
                serialport::ErrorKind::NoDevice => {
                    format!("{e}; is the adapter plugged in and the path right?")
                }
                serialport::ErrorKind::Io(io::ErrorKind::NotFound) => {
                    "no such device; is the adapter plugged in and the path right?".into()
                }
                serialport::ErrorKind::Io(io::ErrorKind::PermissionDenied) => {
                    format!("{e}; add the user to the dialout group")
                }
                _ => format!("{e}; is another program holding it?"),
            },
        })?;
        // Non-blocking reads: `read_available` takes what has arrived in one
        // read(2) and never waits (serialport leaves the descriptor blocking).
        set_nonblocking(port.as_raw_fd()).map_err(|e| PortOpenError {
            path: path.to_owned(),
            reason: format!("cannot make it non-blocking ({e})"),
        })?;
        Ok(Self { port })
    }

    /// Asks the driver to pass received bytes on at once (ASYNC_LOW_LATENCY):
    /// an FTDI USB adapter otherwise holds them up to 16 ms, most of a 20 ms
    /// period. Fails on a line that is no UART (a pseudo-terminal).
    pub fn set_low_latency(&self) -> io::Result<()> {
        set_low_latency(self.port.as_raw_fd())
    }

    /// Whether the driver passes bytes on at once ([`low_latency_state`]).
    pub fn low_latency(&self) -> io::Result<bool> {
        low_latency_state(self.port.as_raw_fd())
    }

    /// The port's RS-485 mode ([`rs485_state`]).
    pub fn rs485(&self) -> io::Result<Option<Rs485>> {
        rs485_state(self.port.as_raw_fd())
    }

    /// Puts the port in RS-485 mode ([`set_rs485`]).
    pub fn set_rs485(&self, want: &Rs485) -> io::Result<()> {
        set_rs485(self.port.as_raw_fd(), want)
    }
}

/// The kernel's RS-485 mode of a UART (`struct serial_rs485`,
/// `TIOCSRS485`): RTS drives the transceiver's direction around each send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rs485 {
    /// RTS active while sending (SER_RS485_RTS_ON_SEND).
    pub rts_on_send: bool,
    /// RTS active after sending (SER_RS485_RTS_AFTER_SEND).
    pub rts_after_send: bool,
    /// ms of RTS before the first byte.
    pub delay_before_send_ms: u32,
    /// ms of RTS after the last byte.
    pub delay_after_send_ms: u32,
}

/// `struct serial_rs485` of `<linux/serial.h>` (32 bytes).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy)]
struct SerialRs485 {
    flags: u32,
    delay_rts_before_send: u32,
    delay_rts_after_send: u32,
    padding: [u32; 5],
}

const TIOCGRS485: libc::c_ulong = 0x542E;
const TIOCSRS485: libc::c_ulong = 0x542F;
const SER_RS485_ENABLED: u32 = 1 << 0;
const SER_RS485_RTS_ON_SEND: u32 = 1 << 1;
const SER_RS485_RTS_AFTER_SEND: u32 = 1 << 2;

/// The RS-485 mode of `fd` now: `Some` when it is on, `None` when off;
/// `ENOTTY` (or `EINVAL`) from a driver without one (a USB adapter, a
/// pseudo-terminal).
pub fn rs485_state(fd: i32) -> io::Result<Option<Rs485>> {
    let mut r = SerialRs485::default();
    // SAFETY: TIOCGRS485 writes one serial_rs485, whose layout above is the
    // kernel's, into `r`, which outlives the call.
    if unsafe { libc::ioctl(fd, TIOCGRS485 as _, &mut r) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok((r.flags & SER_RS485_ENABLED != 0).then_some(Rs485 {
        rts_on_send: r.flags & SER_RS485_RTS_ON_SEND != 0,
        rts_after_send: r.flags & SER_RS485_RTS_AFTER_SEND != 0,
        delay_before_send_ms: r.delay_rts_before_send,
        delay_after_send_ms: r.delay_rts_after_send,
    }))
}

/// Puts `fd` in RS-485 mode with `want`, read-modify-write: the driver's
/// other flags (and fields this does not know) stay as they are.
pub fn set_rs485(fd: i32, want: &Rs485) -> io::Result<()> {
    let mut r = SerialRs485::default();
    // SAFETY: as in `rs485_state`.
    if unsafe { libc::ioctl(fd, TIOCGRS485 as _, &mut r) } < 0 {
        return Err(io::Error::last_os_error());
    }
    let mut flags = r.flags | SER_RS485_ENABLED;
    for (bit, on) in
        [(SER_RS485_RTS_ON_SEND, want.rts_on_send), (SER_RS485_RTS_AFTER_SEND, want.rts_after_send)]
    {
        flags = if on { flags | bit } else { flags & !bit };
    }
    r.flags = flags;
    r.delay_rts_before_send = want.delay_before_send_ms;
    r.delay_rts_after_send = want.delay_after_send_ms;
    // SAFETY: TIOCSRS485 reads one serial_rs485 from `r` (and may write back
    // what the driver made of it).
    if unsafe { libc::ioctl(fd, TIOCSRS485 as _, &mut r) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// The latency timer (ms) of the USB serial adapter behind `path` (a
/// `/dev/serial/by-id/…` link is followed), where its driver has one in
/// sysfs (FTDI's `latency_timer`); `None` elsewhere.
pub fn latency_timer_ms(path: &str) -> Option<u32> {
    let real = std::fs::canonicalize(path).ok()?;
    let name = real.file_name()?.to_string_lossy().into_owned();
    std::fs::read_to_string(format!("/sys/class/tty/{name}/device/latency_timer"))
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// `struct serial_struct` of `<linux/serial.h>`.
#[repr(C)]
#[derive(Debug, Default)]
struct SerialStruct {
    kind: libc::c_int,
    line: libc::c_int,
    port: libc::c_uint,
    irq: libc::c_int,
    flags: libc::c_int,
    xmit_fifo_size: libc::c_int,
    custom_divisor: libc::c_int,
    baud_base: libc::c_int,
    close_delay: libc::c_ushort,
    io_type: libc::c_char,
    reserved_char: libc::c_char,
    hub6: libc::c_int,
    closing_wait: libc::c_ushort,
    closing_wait2: libc::c_ushort,
    iomem_base: usize,
    iomem_reg_shift: libc::c_ushort,
    port_high: libc::c_uint,
    iomap_base: libc::c_ulong,
}

const ASYNC_LOW_LATENCY: libc::c_int = 1 << 13;

/// Sets O_NONBLOCK on `fd` (and every descriptor that shares its open file).
fn set_nonblocking(fd: i32) -> io::Result<()> {
    // SAFETY: F_GETFL / F_SETFL on a descriptor we own; no memory involved.
    unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        if flags < 0 || libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) < 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

/// Whether the driver of `fd` passes bytes on at once (ASYNC_LOW_LATENCY
/// set). `ENOTTY` for a line that is no UART (a pseudo-terminal).
pub fn low_latency_state(fd: i32) -> io::Result<bool> {
    let mut ss = SerialStruct::default();
    // SAFETY: TIOCGSERIAL writes one serial_struct, whose layout above is the
    // kernel's, into `ss`, which outlives the call.
    if unsafe { libc::ioctl(fd, libc::TIOCGSERIAL, &mut ss) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(ss.flags & ASYNC_LOW_LATENCY != 0)
}

fn set_low_latency(fd: i32) -> io::Result<()> {
    let mut ss = SerialStruct::default();
    // SAFETY: TIOCGSERIAL / TIOCSSERIAL read and write one serial_struct, whose
    // layout above is the kernel's; `ss` lives across both calls.
    unsafe {
        if libc::ioctl(fd, libc::TIOCGSERIAL, &mut ss) != 0 {
            return Err(io::Error::last_os_error());
        }
        if ss.flags & ASYNC_LOW_LATENCY != 0 {
            return Ok(());
        }
        ss.flags |= ASYNC_LOW_LATENCY;
        if libc::ioctl(fd, libc::TIOCSSERIAL, &ss) != 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

impl Transport for SerialTransport {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        // serialport's write waits for room (poll(2), its timeout) before each
        // write(2), so the descriptor being non-blocking changes nothing here.
        self.port.write_all(bytes)?;
        self.port.flush()
    }

    fn wait_readable(&mut self, timeout: Duration) -> io::Result<bool> {
        // poll(2) ourselves: it reports a vanished device (POLLHUP / POLLERR),
        // which serialport's read with timeout would take for a quiet line.
        wait_readable(&self.port, timeout)
    }

    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        // One read(2) of the non-blocking descriptor (see `open`), not
        // serialport's read, which polls first: one system call, not two.
        // SAFETY: `buf` is valid for writes of `buf.len()` bytes for the call.
        let n = unsafe { libc::read(self.port.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
        match n {
            0 if !buf.is_empty() => {
                Err(io::Error::new(io::ErrorKind::UnexpectedEof, "line closed"))
            }
            n if n >= 0 => Ok(n as usize),
            _ => {
                let e = io::Error::last_os_error();
                if e.kind() == io::ErrorKind::WouldBlock { Ok(0) } else { Err(e) }
            }
        }
    }

    fn try_clone_box(&self) -> io::Result<Box<dyn Transport>> {
        let port = self.port.try_clone_native().map_err(io::Error::other)?;
        Ok(Box::new(Self { port }))
    }
}

/// A pseudo-terminal linked at a path. The slave side is set raw and held
/// open (so the master does not see a hang-up before the other process
/// opens it); dropping the `Pty` closes both sides and removes the link.
#[derive(Debug)]
pub struct Pty {
    master: Option<OwnedFd>,
    _slave: OwnedFd,
    link: PathBuf,
    device: PathBuf,
}

impl Pty {
    /// Opens a pseudo-terminal and makes `link` a symbolic link to its
    /// slave device. An existing symbolic link at `link` is replaced; any
    /// other file there is an error.
    pub fn open_linked(link: &Path) -> io::Result<Self> {
        let pair = nix::pty::openpty(None, None).map_err(io::Error::from)?;
        let device = nix::unistd::ttyname(pair.slave.as_fd()).map_err(io::Error::from)?;
        let mut t = nix::sys::termios::tcgetattr(pair.slave.as_fd()).map_err(io::Error::from)?;
        nix::sys::termios::cfmakeraw(&mut t);
        nix::sys::termios::tcsetattr(pair.slave.as_fd(), nix::sys::termios::SetArg::TCSANOW, &t)
            .map_err(io::Error::from)?;
        match std::fs::symlink_metadata(link) {
            Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)?,
            Ok(_) => {
                return Err(io::Error::new(
                    io::ErrorKind::AlreadyExists,
                    format!(
                        "{} exists and is not a symbolic link; choose another --link path",
                        link.display()
                    ),
                ));
            }
            Err(_) => {}
        }
        std::os::unix::fs::symlink(&device, link)?;
        Ok(Self { master: Some(pair.master), _slave: pair.slave, link: link.to_owned(), device })
    }

    /// The slave device (`/dev/pts/N`).
    pub fn device(&self) -> &Path {
        &self.device
    }

    /// The link path.
    pub fn link(&self) -> &Path {
        &self.link
    }

    /// The master side as a transport (call once).
    pub fn take_master(&mut self) -> Option<FdTransport> {
        self.master.take().map(FdTransport::new)
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        // Only remove the link if it still points at our device.
        if std::fs::read_link(&self.link).is_ok_and(|t| t == self.device) {
            let _ = std::fs::remove_file(&self.link);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_cross_a_linked_pty_both_ways() {
        let dir = std::env::temp_dir().join(format!("fdi-pty-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("tty");
        let mut pty = Pty::open_linked(&link).unwrap();
        let mut master = pty.take_master().unwrap();
        let mut port = SerialTransport::open(link.to_str().unwrap(), 19_200).unwrap();
        master.write_all(&[1, 2, 3]).unwrap();
        let mut buf = [0u8; 8];
        let mut got = Vec::new();
        while got.len() < 3 {
            let n = port.read_timeout(&mut buf, Duration::from_secs(5)).unwrap();
            assert!(n > 0, "timed out");
            got.extend_from_slice(&buf[..n]);
        }
        assert_eq!(got, [1, 2, 3]);
        port.write_all(&[9, 8]).unwrap();
        let mut got = Vec::new();
        while got.len() < 2 {
            let n = master.read_timeout(&mut buf, Duration::from_secs(5)).unwrap();
            assert!(n > 0, "timed out");
            got.extend_from_slice(&buf[..n]);
        }
        assert_eq!(got, [9, 8]);
        drop(pty);
        assert!(!link.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_serial_port_reads_what_has_arrived_without_waiting_and_sees_a_hang_up() {
        let dir = std::env::temp_dir().join(format!("fdi-pty-nb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("tty");
        let mut pty = Pty::open_linked(&link).unwrap();
        let mut master = pty.take_master().unwrap();
        let mut port = SerialTransport::open(link.to_str().unwrap(), 19_200).unwrap();
        let mut buf = [0u8; 64];
        // Nothing there: at once, nothing.
        assert_eq!(port.read_available(&mut buf).unwrap(), 0);
        assert!(!port.wait_readable(Duration::from_millis(1)).unwrap());
        master.write_all(&[1, 2, 3, 4, 5]).unwrap();
        assert!(port.wait_readable(Duration::from_secs(5)).unwrap());
        // Everything that has arrived, in one read (the pty may pass it on in pieces).
        let mut got = Vec::new();
        while got.len() < 5 {
            assert!(port.wait_readable(Duration::from_secs(5)).unwrap(), "timed out");
            let n = port.read_available(&mut buf).unwrap();
            got.extend_from_slice(&buf[..n]);
        }
        assert_eq!(got, [1, 2, 3, 4, 5]);
        assert_eq!(port.read_available(&mut buf).unwrap(), 0);
        // Writes still block for room as before (the command reader's side).
        port.write_all(&[7]).unwrap();
        assert_eq!(master.read_timeout(&mut buf, Duration::from_secs(5)).unwrap(), 1);
        // The other side goes away: an error, not a quiet line.
        drop(master);
        drop(pty);
        let waited = port.wait_readable(Duration::from_secs(5));
        let read = port.read_available(&mut buf);
        assert!(waited.is_err() || read.is_err(), "{waited:?} {read:?}");
        assert!(read.is_err(), "{read:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
