//! Property tests of the streaming decoder: random bytes, random chunkings,
//! random corruptions of valid streams.
//!
//! The checksum is 8 bits, so a misaligned window over corrupted bytes can
//! pass every check by chance (about 1 in 65 536 windows). The runs use a
//! fixed seed so the properties below are exact regression tests; a new
//! generator that trips on such a chance frame shows it as a failure here.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use shared::{FRAME_LEN, FrameDecoder, RawFrame};

fn raw_frame() -> impl Strategy<Value = RawFrame> {
    (0u16..=1023, 0u16..=1023, 0u16..=1023, any::<u8>(), any::<u8>())
        .prop_map(|(ph1, ph2, ib, pwm, rpm)| RawFrame { ph1, ph2, ib, pwm, rpm })
}

/// Feeds `bytes` in chunks of the given sizes (cycled), returning the frames
/// and, for each, the stream index of its last byte.
fn decode_chunked(bytes: &[u8], chunks: &[usize]) -> (Vec<(usize, RawFrame)>, FrameDecoder) {
    let mut sut = FrameDecoder::new();
    let mut out = Vec::new();
    let mut pos = 0;
    let mut k = 0;
    while pos < bytes.len() {
        let n = chunks[k % chunks.len()].max(1).min(bytes.len() - pos);
        sut.feed(&bytes[pos..pos + n], |i, f| out.push((pos + i, f)));
        pos += n;
        k += 1;
    }
    (out, sut)
}

fn config() -> Config {
    Config { cases: 512, rng_seed: RngSeed::Fixed(0x5eed_f00d), ..Config::default() }
}

#[derive(Debug, Clone)]
enum Corruption {
    Flip { at: usize, mask: u8 },
    Drop { at: usize, n: usize },
    Insert { at: usize, bytes: Vec<u8> },
}

fn corruption() -> impl Strategy<Value = Corruption> {
    prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(at, mask)| Corruption::Flip { at, mask }),
        (any::<usize>(), 1usize..=15).prop_map(|(at, n)| Corruption::Drop { at, n }),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..30))
            .prop_map(|(at, bytes)| Corruption::Insert { at, bytes }),
    ]
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn random_bytes_never_panic_and_account_for_every_byte(
        bytes in prop::collection::vec(any::<u8>(), 0..2000),
        chunks in prop::collection::vec(1usize..64, 1..8),
    ) {
        let (frames, sut) = decode_chunked(&bytes, &chunks);
        let s = sut.stats();
        prop_assert_eq!(s.bytes, bytes.len() as u64);
        prop_assert_eq!(s.bytes, 11 * s.frames + s.sot + sut.buffered() as u64);
        // Whatever it yields is a window of the input that passes every check.
        for (end, f) in frames {
            let start = end + 1 - FRAME_LEN;
            prop_assert_eq!(&f.encode()[..], &bytes[start..=end]);
        }
    }

    #[test]
    fn clean_stream_in_any_chunking_yields_every_frame_in_order(
        sent in prop::collection::vec(raw_frame(), 0..200),
        chunks in prop::collection::vec(1usize..40, 1..8),
    ) {
        let bytes: Vec<u8> = sent.iter().flat_map(|f| f.encode()).collect();
        let (frames, sut) = decode_chunked(&bytes, &chunks);
        let got: Vec<RawFrame> = frames.into_iter().map(|(_, f)| f).collect();
        prop_assert_eq!(got, sent);
        prop_assert_eq!(sut.stats().sot + sut.stats().bad_frames(), 0);
    }

    #[test]
    fn corrupted_stream_yields_only_sent_frames_and_resyncs_within_one_frame(
        sent in prop::collection::vec(raw_frame(), 4..60),
        hit in corruption(),
        chunks in prop::collection::vec(1usize..40, 1..8),
    ) {
        let clean: Vec<u8> = sent.iter().flat_map(|f| f.encode()).collect();
        let mut bytes = clean.clone();
        // The damage as a range [a, b) of the clean stream (an insert: the
        // empty range at its point), and the byte count it adds (or removes).
        let (a, b, shift) = match &hit {
            Corruption::Flip { at, mask } => {
                let at = at % bytes.len();
                bytes[at] ^= mask;
                (at, at + 1, 0isize)
            }
            Corruption::Drop { at, n } => {
                let at = at % (bytes.len() - n);
                bytes.drain(at..at + n);
                (at, at + n, -(*n as isize))
            }
            Corruption::Insert { at, bytes: ins } => {
                let at = at % bytes.len();
                bytes.splice(at..at, ins.iter().copied());
                (at, at, ins.len() as isize)
            }
        };
        let (frames, _) = decode_chunked(&bytes, &chunks);

        // Every frame yielded was really sent, and in order.
        let mut it = sent.iter();
        for (_, f) in &frames {
            prop_assert!(it.any(|s| s == f), "frame {:?} was never sent (or out of order)", f);
        }
        // Every frame wholly before the damage, and every frame that starts
        // after it, arrives where it lies in the damaged stream: the decoder
        // resyncs within one frame.
        for (k, f) in sent.iter().enumerate() {
            let s0 = k * FRAME_LEN;
            let new_start = if s0 + FRAME_LEN <= a {
                s0 as isize
            } else if s0 >= b {
                s0 as isize + shift
            } else {
                continue; // this frame was hit
            };
            let end = (new_start + FRAME_LEN as isize - 1) as usize;
            prop_assert!(
                frames.iter().any(|(e, g)| g == f && *e == end),
                "frame {} ({:?}) lost though the damage was elsewhere", k, f
            );
        }
    }
}
