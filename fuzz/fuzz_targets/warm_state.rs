//! The classifier's warm state file (`classifier.state`):
//! `classifier::WarmState::decode`. A state that decodes encodes back to
//! text that decodes to the same state.
#![no_main]

use classifier::WarmState;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(s) = WarmState::decode(text) {
        assert_eq!(WarmState::decode(&s.encode()), Ok(s));
    }
});
