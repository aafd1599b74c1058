//! Master → board commands: `shared::Command::decode` on every 5-byte window
//! of the input. A command that decodes re-encodes to the same five bytes;
//! every command built from the input round-trips (or is refused for its
//! zero period).
#![no_main]

use libfuzzer_sys::fuzz_target;
use shared::{COMMAND_LEN, Command, CommandDecodeError};

fuzz_target!(|data: &[u8]| {
    for w in data.windows(COMMAND_LEN) {
        let w: &[u8; COMMAND_LEN] = w.try_into().expect("a window of COMMAND_LEN");
        match Command::decode(w) {
            Ok(c) => {
                assert_eq!(&c.encode(), w, "{c:?} does not re-encode to its bytes");
                assert_ne!(c.period_ms, 0, "decoded a zero period");
            }
            Err(e) => {
                let _ = e.to_string();
            }
        }
    }
    for p in data.chunks_exact(2) {
        let c = if p[0] & 1 == 0 { Command::request(p[1]) } else { Command::token_return(p[1]) };
        let expected = if p[1] == 0 { Err(CommandDecodeError::ZeroPeriod) } else { Ok(c) };
        assert_eq!(Command::decode(&c.encode()), expected);
    }
});
