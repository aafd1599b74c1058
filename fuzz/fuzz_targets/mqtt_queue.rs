//! plant-link's on-disk event queue (`mqtt-queue.jsonl`), as a power cut, a
//! full disk or a hand edit may leave it: `plant_link::EventQueue::open` on
//! any bytes.
//!
//! It opens (the file is a real file in the fuzzer's working directory);
//! what waits is in strictly increasing `seq` order, within the bound, and
//! below `next_seq`; the file it leaves opens again to the same queue; and
//! one more event can always be pushed.
//!
//! The queue module is compiled here from plant-link's own source file
//! (it needs only std, serde_json and thiserror): the plant-link crate
//! would bring its network stack (tokio, rustls, ring) into the fuzz build.
#![no_main]

#[allow(dead_code, missing_docs)]
#[path = "../../plant-link/src/queue.rs"]
mod queue;

use libfuzzer_sys::fuzz_target;
use queue::EventQueue;

const MAX: usize = 8;

fn waiting(q: &EventQueue) -> Vec<(u64, String)> {
    q.from_seq(0).map(|e| (e.seq, e.payload.clone())).collect()
}

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("fdi-fuzz-queue-{}.jsonl", std::process::id()));
    std::fs::write(&path, data).expect("write the fuzz file");
    let q = EventQueue::open(&path, MAX).expect("a queue file of any content opens");
    let first = waiting(&q);
    assert!(first.len() <= MAX, "{} events over the bound {MAX}", first.len());
    assert!(first.windows(2).all(|w| w[0].0 < w[1].0), "seq in order: {first:?}");
    assert!(first.iter().all(|(s, _)| *s < q.next_seq()), "next_seq above every event");
    let next = q.next_seq();
    drop(q);
    let mut again = EventQueue::open(&path, MAX).expect("the file it left opens");
    assert_eq!(waiting(&again), first, "reopened, the same events wait");
    assert_eq!(again.next_seq(), next);
    if next < u64::MAX {
        let payload = format!("{{\"seq\":{next}}}");
        let pushed = again.push(payload).expect("one more event");
        assert_eq!(pushed.seq, next);
    }
    let _ = std::fs::remove_file(&path);
});
