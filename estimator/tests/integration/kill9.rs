//! A checkpoint survives kill -9 at any instant: the file is always the old
//! or the new complete checkpoint, never a torn one, and each restart
//! resumes from the last.

use std::time::{Duration, Instant};

use estimator::Checkpoint;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::{Delivery, Frame, Outlet, topic};

use crate::{Proc, TempDir, Watchdog, excited, unique, until};

#[test]
fn checkpoint_survives_kill_9_between_and_during_writes() {
    let _dog = Watchdog::new("kill -9", Duration::from_secs(240));
    let dir = TempDir::new("kill9");
    let ckpt = dir.path("est.ckpt");
    let node = shared::ipc::node("est-kill-test").unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x9);
    let mut last_updates = 0u64;
    let mut seq = 0u64;
    let mut loads = 0u32;
    let mut advanced = 0u32;
    let cycles = 25;
    let mut mid_write = 0u32;

    // One instance throughout: a checkpoint is resumed only by its own instance.
    let instance = unique("kill");
    let frames =
        Outlet::<Frame>::open(&node, &instance, topic::FRAMES, Delivery::RealTime).unwrap();
    for cycle in 0..cycles {
        let args = [
            "--instance",
            &instance,
            "--checkpoint",
            ckpt.to_str().unwrap(),
            "--checkpoint-interval-ms",
            "1",
        ];
        let mut p = Proc::spawn(&args, &dir.path(&format!("stderr-{cycle}")));
        until(
            "the estimator to subscribe",
            Duration::from_secs(60),
            Duration::from_millis(5),
            || {
                if let Some(status) = p.exited() {
                    panic!("estimator exited ({status}):\n{}", p.stderr());
                }
                (frames.send(excited(seq)).unwrap() > 0).then_some(())
            },
        );
        seq += 1;

        // Frames at ~1 kHz (a checkpoint after nearly each), reading the file as it goes.
        let run_for = Duration::from_millis(rng.random_range(20..150));
        let start = Instant::now();
        while start.elapsed() < run_for {
            frames.send(excited(seq)).unwrap();
            seq += 1;
            if seq.is_multiple_of(16)
                && let Some(cp) = Checkpoint::<2>::load(&ckpt)
                    .expect("torn checkpoint while running")
                    .map(|c| c.0)
            {
                assert!(cp.state.lifetime_updates >= last_updates);
                loads += 1;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        p.signal(libc::SIGKILL);
        let status = p.wait();
        assert!(!status.success());
        // A temporary left behind: killed between create and rename.
        mid_write += u32::from(estimator::temporary_path(&ckpt).exists());

        let cp = Checkpoint::<2>::load(&ckpt)
            .unwrap_or_else(|e| panic!("cycle {cycle}: torn checkpoint after kill -9: {e}"))
            .map(|c| c.0);
        if let Some(cp) = cp {
            assert!(
                cp.state.lifetime_updates >= last_updates,
                "cycle {cycle}: went back from {last_updates} to {} updates: not resumed",
                cp.state.lifetime_updates
            );
            if cp.state.lifetime_updates > last_updates {
                advanced += 1;
            }
            last_updates = cp.state.lifetime_updates;
        }
    }
    eprintln!("kill -9: {cycles} kills, {mid_write} of them in the middle of a write");
    // Not vacuous: the runs wrote, and later runs built on earlier ones.
    assert!(advanced >= cycles / 2, "only {advanced} of {cycles} runs advanced the checkpoint");
    assert!(loads > 0);
    assert!(last_updates > 100, "{last_updates}");
}
