//! The serial line: arbitrary bytes into `shared::FrameDecoder`, byte by
//! byte (`push`) and in chunks cut from the input itself (`feed`).
//!
//! Invariants: every frame yielded re-encodes to 11 bytes `RawFrame::decode`
//! accepts (and decodes back to the same frame); no counter ever decreases;
//! every byte is accounted for (`bytes == 11·frames + sot + buffered`, as
//! `DecodeStats` documents); chunking changes nothing; a stream of valid
//! frames is decoded exactly, with no bad frame counted.
#![no_main]

use libfuzzer_sys::fuzz_target;
use shared::{DecodeStats, FRAME_LEN, FrameDecoder, RawFrame};

fn check_frame(f: &RawFrame) {
    let bytes: [u8; FRAME_LEN] = f.encode();
    assert_eq!(bytes.len(), 11);
    assert_eq!(RawFrame::decode(&bytes), Ok(*f), "yielded frame {f:?} does not re-decode");
}

fn check_monotone(prev: &DecodeStats, now: &DecodeStats) {
    let pairs = [
        ("frames", prev.frames, now.frames),
        ("sot", prev.sot, now.sot),
        ("eot", prev.eot, now.eot),
        ("checksum", prev.checksum, now.checksum),
        ("range", prev.range, now.range),
        ("bytes", prev.bytes, now.bytes),
    ];
    for (name, a, b) in pairs {
        assert!(b >= a, "counter {name} went down: {a} -> {b}");
    }
}

fn check_accounting(d: &FrameDecoder) {
    let s = d.stats();
    assert!(d.buffered() < FRAME_LEN, "buffered {} ≥ a whole frame", d.buffered());
    assert_eq!(
        s.bytes,
        FRAME_LEN as u64 * s.frames + s.sot + d.buffered() as u64,
        "bytes not accounted for: {s:?}, buffered {}",
        d.buffered()
    );
}

/// Chunk `k`'s length, 1–32, taken from the input so the fuzzer steers it.
fn chunk_len(data: &[u8], k: usize) -> usize {
    1 + usize::from(data[(k * 7 + 3) % data.len()] % 32)
}

fuzz_target!(|data: &[u8]| {
    // 1. Byte by byte.
    let mut a = FrameDecoder::new();
    let mut frames_a = Vec::new();
    let mut prev = a.stats();
    for (i, &byte) in data.iter().enumerate() {
        let got = a.push(byte);
        let now = a.stats();
        check_monotone(&prev, &now);
        assert_eq!(now.bytes, prev.bytes + 1);
        assert_eq!(now.frames, prev.frames + u64::from(got.is_some()));
        check_accounting(&a);
        if let Some(f) = got {
            check_frame(&f);
            frames_a.push((i, f));
        }
        prev = now;
    }

    // 2. In chunks: the same frames at the same positions, the same counters.
    let mut b = FrameDecoder::new();
    let mut frames_b = Vec::new();
    let mut prev = b.stats();
    let (mut pos, mut k) = (0, 0);
    while pos < data.len() {
        let chunk = &data[pos..(pos + chunk_len(data, k)).min(data.len())];
        let mut yielded = 0u64;
        b.feed(chunk, |i, f| {
            assert!(i < chunk.len(), "feed index {i} outside a chunk of {}", chunk.len());
            check_frame(&f);
            frames_b.push((pos + i, f));
            yielded += 1;
        });
        let now = b.stats();
        check_monotone(&prev, &now);
        assert_eq!(now.bytes, prev.bytes + chunk.len() as u64);
        assert_eq!(now.frames, prev.frames + yielded);
        check_accounting(&b);
        prev = now;
        pos += chunk.len();
        k += 1;
    }
    assert_eq!(frames_a, frames_b, "chunking changed the frames");
    assert_eq!(a.stats(), b.stats(), "chunking changed the counters");
    assert_eq!(a.buffered(), b.buffered());

    // clear() forgets the buffer and keeps the counters.
    let before = b.stats();
    b.clear();
    assert_eq!((b.buffered(), b.stats()), (0, before));

    // 3. Valid frames built from the input (codes cut to 10 bits), back to
    // back: every one comes out, in order, and nothing is counted as bad.
    let sent: Vec<RawFrame> = data
        .chunks_exact(8)
        .map(|c| RawFrame {
            ph1: u16::from_be_bytes([c[0], c[1]]) & 0x3FF,
            ph2: u16::from_be_bytes([c[2], c[3]]) & 0x3FF,
            ib: u16::from_be_bytes([c[4], c[5]]) & 0x3FF,
            pwm: c[6],
            rpm: c[7],
        })
        .collect();
    let stream: Vec<u8> = sent.iter().flat_map(|f| f.encode()).collect();
    let mut c = FrameDecoder::new();
    let mut got = Vec::new();
    c.feed(&stream, |_, f| got.push(f));
    assert_eq!(got, sent, "a clean stream of valid frames was not decoded exactly");
    let s = c.stats();
    assert_eq!((s.bad_frames(), s.sot, c.buffered()), (0, 0, 0), "{s:?}");
});
