//! The real `estimator` binary between a synthetic acquisition (our
//! `Outlet<Frame>`) and a synthetic classifier (our `Inlet<Estimate>`).

use std::time::Duration;

use estimator::Checkpoint;
use shared::{Delivery, Estimate, Frame, Inlet, Outlet, Stamps, topic};

use crate::{KE, Proc, R, TempDir, Watchdog, excited, frame, unique, until};

struct Rig {
    _node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    frames: Outlet<Frame>,
    estimates: Inlet<Estimate>,
}

impl Rig {
    fn open(instance: &str) -> Self {
        let node = shared::ipc::node("est-test").unwrap();
        let estimates = Inlet::<Estimate>::open(&node, instance, topic::ESTIMATES).unwrap();
        let frames =
            Outlet::<Frame>::open(&node, instance, topic::FRAMES, Delivery::Lossless).unwrap();
        Self { _node: node, frames, estimates }
    }

    fn stamped(f: Frame) -> Frame {
        let now = shared::monotonic_ns();
        Frame {
            stamps: Stamps {
                sample_ns: now - 7_000_000,
                first_byte_ns: now - 6_000_000,
                last_byte_ns: now - 1_000_000,
                frame_published_ns: now,
                ..Stamps::default()
            },
            ..f
        }
    }

    /// Sends `first` until the estimator's subscriber has it: frames nobody
    /// received do not exist for the estimator.
    fn handshake(&self, first: Frame, p: &Proc) {
        until(
            "the estimator to subscribe",
            Duration::from_secs(60),
            Duration::from_millis(10),
            || {
                assert!(p.pid() > 0);
                (self.frames.send(Self::stamped(first)).unwrap() > 0).then_some(())
            },
        );
    }

    fn send(&self, f: Frame) -> Frame {
        let f = Self::stamped(f);
        assert_eq!(self.frames.send(f).unwrap(), 1, "the estimator should be the one subscriber");
        f
    }

    /// Takes estimates until `n` have come.
    fn take(&self, n: usize, out: &mut Vec<Estimate>, p: &mut Proc) {
        let target = out.len() + n;
        while out.len() < target {
            while let Some(s) = self.estimates.receive().unwrap() {
                out.push(*s.payload());
            }
            if out.len() >= target {
                break;
            }
            if let Some(status) = p.exited() {
                panic!("estimator exited ({status}) early:\n{}", p.stderr());
            }
            self.estimates.wait(Duration::from_millis(200)).unwrap();
        }
    }
}

/// Frames 1..=1000 with two gaps (6 lost) and a low-pwm frame every 97th.
fn plan() -> (Vec<Frame>, u64, u64) {
    let mut frames = Vec::new();
    let (mut lost, mut low) = (0, 0);
    for seq in 1..=1000u64 {
        if (300..305).contains(&seq) || seq == 700 {
            lost += 1;
            continue;
        }
        if seq % 97 == 0 {
            low += 1;
            frames.push(frame(seq, 0.02, 0.0));
        } else {
            frames.push(excited(seq));
        }
    }
    (frames, lost, low)
}

#[test]
fn one_estimate_per_frame_converges_counts_and_resumes_after_sigterm() {
    let _dog = Watchdog::new("process", Duration::from_secs(120));
    let dir = TempDir::new("proc");
    let ckpt = dir.path("est.ckpt");
    let instance = unique("test");
    let rig = Rig::open(&instance);
    let config = crate::no_heating(&dir);
    let args = [
        "--config",
        config.to_str().unwrap(),
        "--instance",
        &instance,
        "--lossless",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--checkpoint-interval-ms",
        "100",
    ];
    let mut p = Proc::spawn(&args, &dir.path("stderr-1"));

    rig.handshake(excited(0), &p);
    let mut sent = vec![Rig::stamped(excited(0))];
    let mut got = Vec::new();
    rig.take(1, &mut got, &mut p);
    let (frames, lost, low) = plan();
    for batch in frames.chunks(50) {
        for f in batch {
            sent.push(rig.send(*f));
        }
        rig.take(batch.len(), &mut got, &mut p);
    }

    assert_eq!(got.len(), sent.len(), "one estimate per frame");
    for (e, f) in got.iter().zip(&sent).skip(1) {
        assert_eq!(e.seq, f.seq);
        let mut expect = f.stamps;
        expect.frame_received_ns = e.stamps.frame_received_ns;
        expect.estimate_published_ns = e.stamps.estimate_published_ns;
        assert_eq!(e.stamps, expect, "frame stamps copied");
        assert!(e.stamps.frame_received_ns >= f.stamps.frame_published_ns);
        assert!(e.stamps.estimate_published_ns >= e.stamps.frame_received_ns);
        if f.pwm < 0.05 {
            assert_eq!(e.updated, 0, "low-pwm frame {} must not update", f.seq);
        }
    }
    let last = got.last().unwrap();
    assert!((last.motor.r_ohm - R).abs() < 1e-3, "R̂ = {}", last.motor.r_ohm);
    assert!((last.motor.ke_v_per_rpm - KE).abs() < 1e-5, "K̂_E = {}", last.motor.ke_v_per_rpm);
    let c = last.counters;
    assert_eq!(c.frames, sent.len() as u64);
    assert_eq!(c.lost_frames, lost);
    assert_eq!(c.skipped_low_pwm, low);
    // every frame is accounted for once: used, skipped or gated (these
    // synthetic frames jump between operating points further than the
    // paper's motor can, so the plausibility gate holds many out)
    assert_eq!(c.updates + c.skipped_low_pwm + c.skipped_low_excitation + c.gated(), c.frames);
    assert!(got.iter().filter(|e| e.updated == 0).count() as u64 >= low);
    assert!(last.p_diag[0] > 0.0 && last.p_diag[1] > 0.0);

    // Silence for many deadlines (period 20 ms + 10 ms), then one more frame.
    std::thread::sleep(Duration::from_millis(500));
    sent.push(rig.send(excited(1001)));
    rig.take(1, &mut got, &mut p);
    assert!(got.last().unwrap().counters.deadline_misses >= 1, "{:?}", got.last().unwrap());

    p.signal(libc::SIGTERM);
    let status = p.wait();
    assert!(status.success(), "exit {status}:\n{}", p.stderr());
    let stderr = p.stderr();
    assert!(stderr.contains("checkpoint written"), "{stderr}");
    let (cp, _) = Checkpoint::<2>::load(&ckpt).unwrap().expect("checkpoint on exit");
    assert_eq!(cp.last_seq, Some(1001));
    let final_theta = cp.state.theta;
    assert!((final_theta[0] - R).abs() < 1e-3);

    // Restarted (and acquisition restarted: seq from 0): resumes, no gap counted.
    let mut p = Proc::spawn(&args, &dir.path("stderr-2"));
    rig.handshake(frame(0, 0.5, 1.0), &p);
    let mut again = Vec::new();
    rig.take(1, &mut again, &mut p);
    let first = again[0];
    assert!((first.motor.r_ohm - final_theta[0]).abs() < 1e-6, "resumed R̂ = {}", first.motor.r_ohm);
    assert_eq!(first.counters.frames, 1);
    assert!(p.stderr().contains("warm start: resumed from checkpoint"), "{}", p.stderr());

    p.signal(libc::SIGINT);
    let status = p.wait();
    assert!(status.success(), "exit {status}:\n{}", p.stderr());
    assert!(Checkpoint::<2>::load(&ckpt).unwrap().is_some());
}

#[test]
fn corrupt_checkpoint_is_warned_about_and_replaced() {
    let _dog = Watchdog::new("corrupt checkpoint", Duration::from_secs(120));
    let dir = TempDir::new("corrupt");
    let ckpt = dir.path("est.ckpt");
    std::fs::write(&ckpt, "fdi-estimator-checkpoint v2\nparams 2\ngarbage\n").unwrap();
    let instance = unique("test");
    let rig = Rig::open(&instance);
    let config = crate::no_heating(&dir);
    let args = [
        "--config",
        config.to_str().unwrap(),
        "--instance",
        &instance,
        "--lossless",
        "--checkpoint",
        ckpt.to_str().unwrap(),
    ];
    let mut p = Proc::spawn(&args, &dir.path("stderr"));
    rig.handshake(excited(0), &p);
    let mut got = Vec::new();
    rig.take(1, &mut got, &mut p);
    for seq in 1..=200 {
        rig.send(excited(seq));
        rig.take(1, &mut got, &mut p);
    }
    assert!((got.last().unwrap().motor.r_ohm - R).abs() < 1e-2);
    assert_eq!(got.last().unwrap().counters.covariance_resets, 0);

    // SIGUSR1: P back to P0, seen at the latest on a frame after the signal.
    p.signal(libc::SIGUSR1);
    let mut seq = 201;
    until("the SIGUSR1 reset", Duration::from_secs(30), Duration::from_millis(20), || {
        rig.send(excited(seq));
        seq += 1;
        rig.take(1, &mut got, &mut p);
        (got.last().unwrap().counters.covariance_resets >= 1).then_some(())
    });
    p.signal(libc::SIGTERM);
    let status = p.wait();
    let stderr = p.stderr();
    assert!(status.success(), "exit {status}:\n{stderr}");
    assert!(stderr.contains("WARN") && stderr.contains("cold start"), "{stderr}");
    let (cp, _) =
        Checkpoint::<2>::load(&ckpt).unwrap().expect("valid checkpoint replaces the bad one");
    assert_eq!(cp.last_seq, Some(seq - 1));
}
