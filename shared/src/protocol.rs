//! Wire protocol v1 (SPEC §2): the 5-byte command frame from master to board
//! and the 11-byte data frame from board to master, plus the streaming
//! [`FrameDecoder`] that finds frames in a byte stream of any chunking.
//!
//! Nothing here allocates; every type is `Copy`.

use core::fmt;
use core::time::Duration;

/// Start of transmission, byte 0 of every frame.
pub const SOT: u8 = 0x02;
/// End of transmission, the last byte of every frame.
pub const EOT: u8 = 0x03;
/// Command byte: request, the token goes to the board, which starts sending.
pub const CMD_REQUEST: u8 = 0x52;
/// Command byte: token return, the board stops sending.
pub const CMD_TOKEN_RETURN: u8 = 0x54;
/// Length of a master → board command frame.
pub const COMMAND_LEN: usize = 5;
/// Length of a board → master data frame (paper Table 1).
pub const FRAME_LEN: usize = 11;
/// Line rate of protocol v1.
pub const BAUD: u32 = 19_200;
/// Bits on the wire per character: start + 8 data + stop (8N1).
pub const BITS_PER_CHAR: u32 = 10;
/// Largest value of the 10-bit ADC codes.
pub const CODE_MAX: u16 = 1023;
/// The paper's frame period.
pub const DEFAULT_PERIOD_MS: u8 = 20;

/// [`DEFAULT_PERIOD_MS`] in seconds.
pub const DEFAULT_PERIOD_S: f64 = DEFAULT_PERIOD_MS as f64 / 1000.0;

/// Time one character occupies on the line at `baud` (520.83 µs at 19200).
pub const fn char_time_ns(baud: u32) -> u64 {
    (BITS_PER_CHAR as u64 * 1_000_000_000) / baud as u64
}

/// Time `bytes` characters occupy on the line at `baud`; for one data frame
/// at 19200 baud, 11 × 10 / 19200 s = 5.729 ms (SPEC §2).
pub const fn wire_time_ns(bytes: usize, baud: u32) -> u64 {
    (bytes as u64 * BITS_PER_CHAR as u64 * 1_000_000_000) / baud as u64
}

/// Wire time of one data frame at the protocol's 19200 baud.
pub const FRAME_WIRE_TIME: Duration = Duration::from_nanos(FRAME_WIRE_NS);

/// [`FRAME_WIRE_TIME`] in ns (5 729 166): the floor of any end-to-end delay.
pub const FRAME_WIRE_NS: u64 = wire_time_ns(FRAME_LEN, BAUD);

/// What the master asks of the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandKind {
    /// `0x52` 'R': token to the board, which then sends a frame every period.
    Request,
    /// `0x54` 'T': token back to the master, the board stops sending.
    TokenReturn,
}

/// A master → board command frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Command {
    /// Request or token return.
    pub kind: CommandKind,
    /// Frame period in ms, 1–255.
    pub period_ms: u8,
}

impl Command {
    /// A request for one frame every `period_ms`.
    pub const fn request(period_ms: u8) -> Self {
        Self { kind: CommandKind::Request, period_ms }
    }

    /// A token return (the period byte is carried but has no meaning).
    pub const fn token_return(period_ms: u8) -> Self {
        Self { kind: CommandKind::TokenReturn, period_ms }
    }

    /// The five bytes on the wire: SOT, CMD, PERIOD, CS = (CMD + PERIOD) mod 256, EOT.
    pub const fn encode(&self) -> [u8; COMMAND_LEN] {
        let cmd = match self.kind {
            CommandKind::Request => CMD_REQUEST,
            CommandKind::TokenReturn => CMD_TOKEN_RETURN,
        };
        [SOT, cmd, self.period_ms, cmd.wrapping_add(self.period_ms), EOT]
    }

    /// Parses five bytes; a board answers a malformed command with silence.
    pub fn decode(bytes: &[u8; COMMAND_LEN]) -> Result<Self, CommandDecodeError> {
        if bytes[0] != SOT {
            return Err(CommandDecodeError::Sot);
        }
        if bytes[4] != EOT {
            return Err(CommandDecodeError::Eot);
        }
        if bytes[1].wrapping_add(bytes[2]) != bytes[3] {
            return Err(CommandDecodeError::Checksum);
        }
        let kind = match bytes[1] {
            CMD_REQUEST => CommandKind::Request,
            CMD_TOKEN_RETURN => CommandKind::TokenReturn,
            other => return Err(CommandDecodeError::UnknownCommand(other)),
        };
        if bytes[2] == 0 {
            return Err(CommandDecodeError::ZeroPeriod);
        }
        Ok(Self { kind, period_ms: bytes[2] })
    }
}

/// Why five bytes are not a command frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandDecodeError {
    /// Byte 0 is not SOT.
    Sot,
    /// Byte 4 is not EOT.
    Eot,
    /// Byte 3 is not (byte 1 + byte 2) mod 256.
    Checksum,
    /// Byte 1 is neither 'R' nor 'T'.
    UnknownCommand(u8),
    /// The period byte is 0 (SPEC §2 allows 1–255).
    ZeroPeriod,
}

impl fmt::Display for CommandDecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Sot => write!(f, "command frame does not start with SOT 0x02"),
            Self::Eot => write!(f, "command frame does not end with EOT 0x03"),
            Self::Checksum => write!(f, "command frame checksum is not (CMD + PERIOD) mod 256"),
            Self::UnknownCommand(b) => {
                write!(f, "command byte {b:#04x} is neither 'R' (0x52) nor 'T' (0x54)")
            }
            Self::ZeroPeriod => write!(f, "command period 0 ms is outside 1–255"),
        }
    }
}

impl std::error::Error for CommandDecodeError {}

/// The eight information bytes of a data frame as raw codes (paper Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RawFrame {
    /// Phase 1 current, 10-bit ADC code, 512 = 0 A.
    pub ph1: u16,
    /// Phase 2 current, 10-bit ADC code, 512 = 0 A.
    pub ph2: u16,
    /// Bridge current i_b, 10-bit ADC code, 0 = 0 A.
    pub ib: u16,
    /// PWM duty × 255.
    pub pwm: u8,
    /// Rotor speed / 4 rpm.
    pub rpm: u8,
}

impl RawFrame {
    /// The 11 bytes on the wire. Codes above 1023 are encoded as given, so
    /// tests can build frames a receiver must reject.
    pub const fn encode(&self) -> [u8; FRAME_LEN] {
        let mut b = [
            SOT,
            (self.ph1 >> 8) as u8,
            self.ph1 as u8,
            (self.ph2 >> 8) as u8,
            self.ph2 as u8,
            (self.ib >> 8) as u8,
            self.ib as u8,
            self.pwm,
            self.rpm,
            0,
            EOT,
        ];
        b[9] = checksum(&b);
        b
    }

    /// Checks and parses one frame (SPEC §2: SOT, EOT, checksum, code range).
    pub fn decode(b: &[u8; FRAME_LEN]) -> Result<Self, FrameDecodeError> {
        if b[0] != SOT {
            return Err(FrameDecodeError::Sot);
        }
        if b[10] != EOT {
            return Err(FrameDecodeError::Eot);
        }
        if checksum(b) != b[9] {
            return Err(FrameDecodeError::Checksum);
        }
        let ph1 = u16::from_be_bytes([b[1], b[2]]);
        let ph2 = u16::from_be_bytes([b[3], b[4]]);
        let ib = u16::from_be_bytes([b[5], b[6]]);
        if ph1 > CODE_MAX || ph2 > CODE_MAX || ib > CODE_MAX {
            return Err(FrameDecodeError::Range);
        }
        Ok(Self { ph1, ph2, ib, pwm: b[7], rpm: b[8] })
    }
}

/// CS = (sum of bytes 1–8) mod 256.
const fn checksum(b: &[u8; FRAME_LEN]) -> u8 {
    let mut s = 0u8;
    let mut i = 1;
    while i <= 8 {
        s = s.wrapping_add(b[i]);
        i += 1;
    }
    s
}

/// Why 11 bytes are not a valid data frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameDecodeError {
    /// Byte 0 is not SOT.
    Sot,
    /// Byte 10 is not EOT.
    Eot,
    /// Byte 9 is not the sum of bytes 1–8 mod 256.
    Checksum,
    /// A 16-bit code is above 1023.
    Range,
}

impl FrameDecodeError {
    /// A short, stable name for counters and logs.
    pub const fn kind(&self) -> &'static str {
        match self {
            Self::Sot => "sot",
            Self::Eot => "eot",
            Self::Checksum => "checksum",
            Self::Range => "range",
        }
    }
}

impl fmt::Display for FrameDecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Sot => write!(f, "data frame does not start with SOT 0x02"),
            Self::Eot => {
                write!(f, "data frame byte 10 is not EOT 0x03: bytes lost or inserted on the line")
            }
            Self::Checksum => {
                write!(f, "data frame checksum mismatch: bytes corrupted on the line")
            }
            Self::Range => {
                write!(f, "data frame carries a current code above 1023: not a 10-bit ADC value")
            }
        }
    }
}

impl std::error::Error for FrameDecodeError {}

/// Counts of what a [`FrameDecoder`] saw. Every byte fed is either part of a
/// yielded frame, a dropped byte, or still buffered:
/// `bytes == 11 × frames + sot + buffered`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecodeStats {
    /// Frames that passed every check and were yielded.
    pub frames: u64,
    /// Bytes dropped while looking for SOT: noise, and each failed
    /// candidate's first byte and whatever follows it up to the next SOT.
    pub sot: u64,
    /// 11-byte candidates whose byte 10 was not EOT.
    pub eot: u64,
    /// Candidates with SOT and EOT whose checksum failed.
    pub checksum: u64,
    /// Candidates that passed the checksum but carried a code above 1023.
    pub range: u64,
    /// Every byte fed to the decoder.
    pub bytes: u64,
}

impl DecodeStats {
    /// Candidates that failed a check (EOT, checksum or range).
    pub const fn bad_frames(&self) -> u64 {
        self.eot + self.checksum + self.range
    }
}

/// Streaming decoder: feed it bytes in any chunking, it yields each valid
/// frame once, framing by length (data bytes may be 0x02 or 0x03).
///
/// On a failed check it drops one byte and looks for the next SOT in what it
/// holds (SPEC §2), so it resynchronises within one frame after corruption
/// ends. It never yields a frame that failed a check and allocates nothing.
#[derive(Debug, Clone, Default)]
pub struct FrameDecoder {
    buf: [u8; FRAME_LEN],
    len: usize,
    stats: DecodeStats,
}

impl FrameDecoder {
    /// An empty decoder with zeroed counters.
    pub const fn new() -> Self {
        Self {
            buf: [0; FRAME_LEN],
            len: 0,
            stats: DecodeStats { frames: 0, sot: 0, eot: 0, checksum: 0, range: 0, bytes: 0 },
        }
    }

    /// The counters so far.
    pub const fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Bytes held that may begin the next frame.
    pub const fn buffered(&self) -> usize {
        self.len
    }

    /// Forgets buffered bytes (after a reconnect); counters are kept.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Feeds one byte; returns a frame when this byte completed a valid one.
    pub fn push(&mut self, byte: u8) -> Option<RawFrame> {
        self.stats.bytes += 1;
        if self.len == 0 && byte != SOT {
            self.stats.sot += 1;
            return None;
        }
        self.buf[self.len] = byte;
        self.len += 1;
        if self.len < FRAME_LEN {
            return None;
        }
        match RawFrame::decode(&self.buf) {
            Ok(frame) => {
                self.len = 0;
                self.stats.frames += 1;
                Some(frame)
            }
            Err(e) => {
                match e {
                    FrameDecodeError::Sot => unreachable!("buf[0] is SOT by construction"),
                    FrameDecodeError::Eot => self.stats.eot += 1,
                    FrameDecodeError::Checksum => self.stats.checksum += 1,
                    FrameDecodeError::Range => self.stats.range += 1,
                }
                // Drop the candidate's SOT, then everything up to the next SOT held.
                let next = self.buf[1..].iter().position(|&b| b == SOT).map(|p| p + 1);
                match next {
                    Some(start) => {
                        self.stats.sot += start as u64;
                        self.buf.copy_within(start.., 0);
                        self.len = FRAME_LEN - start;
                    }
                    None => {
                        self.stats.sot += FRAME_LEN as u64;
                        self.len = 0;
                    }
                }
                None
            }
        }
    }

    /// Feeds a chunk, calling `on_frame` for each valid frame with the index
    /// in `bytes` of the byte that completed it.
    pub fn feed(&mut self, bytes: &[u8], mut on_frame: impl FnMut(usize, RawFrame)) {
        for (i, &b) in bytes.iter().enumerate() {
            if let Some(f) = self.push(b) {
                on_frame(i, f);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(ph1: u16, ph2: u16, ib: u16, pwm: u8, rpm: u8) -> RawFrame {
        RawFrame { ph1, ph2, ib, pwm, rpm }
    }

    #[test]
    fn wire_time_of_a_frame_is_5_729_ms() {
        assert_eq!(FRAME_WIRE_TIME.as_nanos(), 5_729_166);
        assert_eq!(char_time_ns(BAUD), 520_833);
    }

    #[test]
    fn every_code_round_trips_in_every_field() {
        for code in 0..=CODE_MAX {
            for f in [frame(code, 0, 0, 0, 0), frame(0, code, 0, 0, 0), frame(0, 0, code, 0, 0)] {
                assert_eq!(RawFrame::decode(&f.encode()), Ok(f));
            }
        }
        for byte in 0..=255u8 {
            for f in [frame(512, 512, 0, byte, 0), frame(512, 512, 0, 0, byte)] {
                assert_eq!(RawFrame::decode(&f.encode()), Ok(f));
            }
        }
    }

    #[test]
    fn encodes_big_endian_with_checksum_of_bytes_1_to_8() {
        let b = frame(0x0123, 0x03FF, 0x0200, 0x80, 0x7F).encode();
        assert_eq!(b, [SOT, 0x01, 0x23, 0x03, 0xFF, 0x02, 0x00, 0x80, 0x7F, 0x27, EOT]);
    }

    #[test]
    fn rejects_each_kind_of_bad_frame() {
        let good = frame(600, 400, 100, 128, 75).encode();
        let mut b = good;
        b[0] = 0x00;
        assert_eq!(RawFrame::decode(&b), Err(FrameDecodeError::Sot));
        let mut b = good;
        b[10] = 0x04;
        assert_eq!(RawFrame::decode(&b), Err(FrameDecodeError::Eot));
        let mut b = good;
        b[7] ^= 0x10;
        assert_eq!(RawFrame::decode(&b), Err(FrameDecodeError::Checksum));
        let b = frame(1024, 400, 100, 128, 75).encode();
        assert_eq!(RawFrame::decode(&b), Err(FrameDecodeError::Range));
    }

    #[test]
    fn command_round_trips_and_matches_spec_bytes() {
        assert_eq!(Command::request(20).encode(), [0x02, 0x52, 20, 0x66, 0x03]);
        assert_eq!(Command::token_return(20).encode(), [0x02, 0x54, 20, 0x68, 0x03]);
        for p in 1..=255u8 {
            for c in [Command::request(p), Command::token_return(p)] {
                assert_eq!(Command::decode(&c.encode()), Ok(c));
            }
        }
    }

    #[test]
    fn rejects_malformed_commands() {
        let good = Command::request(20).encode();
        let mut b = good;
        b[3] ^= 1;
        assert_eq!(Command::decode(&b), Err(CommandDecodeError::Checksum));
        let mut b = good;
        b[1] = 0x41;
        b[3] = 0x41u8.wrapping_add(20);
        assert_eq!(Command::decode(&b), Err(CommandDecodeError::UnknownCommand(0x41)));
        let b = [SOT, CMD_REQUEST, 0, CMD_REQUEST, EOT];
        assert_eq!(Command::decode(&b), Err(CommandDecodeError::ZeroPeriod));
    }

    #[test]
    fn decodes_frames_whose_data_bytes_look_like_sot_and_eot() {
        // Data bytes 0x02 / 0x03 everywhere: framing is by length.
        let f = frame(0x0302, 0x0203, 0x0303, 0x02, 0x03);
        let mut sut = FrameDecoder::new();
        let mut got = Vec::new();
        for _ in 0..3 {
            sut.feed(&f.encode(), |_, f| got.push(f));
        }
        assert_eq!(got, vec![f; 3]);
        assert_eq!(sut.stats().bad_frames(), 0);
    }

    #[test]
    fn resyncs_after_dropped_byte() {
        let a = frame(1, 2, 3, 4, 5);
        let b = frame(6, 7, 8, 9, 10);
        let mut stream = Vec::new();
        stream.extend_from_slice(&a.encode()[..6]);
        stream.extend_from_slice(&a.encode()[7..]); // one byte lost
        stream.extend_from_slice(&b.encode());
        let mut sut = FrameDecoder::new();
        let mut got = Vec::new();
        sut.feed(&stream, |_, f| got.push(f));
        assert_eq!(got, vec![b]);
        let s = sut.stats();
        assert!(s.eot >= 1);
        assert_eq!(s.bytes, 11 * s.frames + s.sot + sut.buffered() as u64);
    }

    #[test]
    fn counts_checksum_and_range_failures() {
        let mut bad_cs = frame(1, 2, 3, 4, 5).encode();
        bad_cs[9] ^= 0xFF;
        let bad_range = frame(2000, 2, 3, 4, 5).encode();
        let mut sut = FrameDecoder::new();
        let mut n = 0;
        sut.feed(&bad_cs, |_, _| n += 1);
        sut.feed(&bad_range, |_, _| n += 1);
        sut.feed(&frame(9, 9, 9, 9, 9).encode(), |_, _| n += 1);
        assert_eq!(n, 1);
        assert_eq!((sut.stats().checksum, sut.stats().range), (1, 1));
    }
}
