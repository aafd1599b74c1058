//! board-sim, seen from the master's side of a pseudo-terminal.

use std::time::Duration;

use acquisition::sim::calibration::{SteadyState, TABLE_4};
use acquisition::transport::{SerialTransport, Transport};
use fdi_tests::{TempDir, board_sim, instance, watchdog};
use shared::{Command, FrameDecoder, Inlet, RawFrame, Truth, topic};

/// Writes a scenario of one class for `seconds`.
fn constant_scenario(dir: &TempDir, class: u32, seconds: f64) -> String {
    let path = dir.join(&format!("class-{class}.toml"));
    std::fs::write(
        &path,
        format!("duration_s = {seconds}\n[[fault]]\nat_s = 0\nclass = {class}\n"),
    )
    .unwrap();
    path.to_str().unwrap().to_owned()
}

/// Opens the pty like any serial port, sends the request and reads until
/// `frames` valid frames came (or the line goes quiet for 10 s).
fn read_frames(
    link: &std::path::Path,
    frames: usize,
    mut on_frame: impl FnMut(RawFrame),
) -> FrameDecoder {
    let mut port = SerialTransport::open(link.to_str().unwrap(), 19_200).unwrap();
    port.write_all(&Command::request(20).encode()).unwrap();
    let mut dec = FrameDecoder::new();
    let mut buf = [0u8; 4096];
    let mut got = 0;
    while got < frames {
        let n = port.read_timeout(&mut buf, Duration::from_secs(10)).unwrap();
        assert!(n > 0, "line quiet for 10 s after {got} frames");
        dec.feed(&buf[..n], |_, f| {
            got += 1;
            on_frame(f);
        });
    }
    // board-sim exits as soon as it reads the token return, and may close
    // its side before our tcdrain returns (EIO): the caller checks its exit.
    let _ = port.write_all(&Command::token_return(20).encode());
    dec
}

#[test]
fn fast_mode_sends_every_frame_the_truth_describes() {
    let _w = watchdog("fast_mode_sends_every_frame", Duration::from_secs(120));
    let dir = TempDir::new("bs-fast");
    let inst = instance("bs-fast");
    let node = shared::ipc::node("test-truth").unwrap();
    let truth = Inlet::<Truth>::open(&node, &inst, topic::TRUTH).unwrap();
    let link = dir.join("tty");
    let scenario = constant_scenario(&dir, 0, 60.0);
    let mut sim = board_sim(&link, &inst, &["--fast", "--scenario", &scenario, "--linger", "30"]);
    // Attach before data flows (see shared::ipc::SUBSCRIBER_BUFFER).
    truth.attach().unwrap();
    let mut frames = Vec::new();
    let mut truths = Vec::new();
    let dec = read_frames(&link, 3000, |f| {
        frames.push(f);
        while let Ok(Some(t)) = truth.receive() {
            truths.push(*t);
        }
    });
    assert!(sim.wait().success());
    while let Ok(Some(t)) = truth.receive() {
        truths.push(*t);
    }
    assert_eq!(dec.stats().bad_frames() + dec.stats().sot, 0, "{:?}", dec.stats());
    assert_eq!(truths.len(), 3000);
    for (k, (f, t)) in frames.iter().zip(&truths).enumerate() {
        assert_eq!(t.seq, k as u64);
        assert_eq!(f.encode(), t.frame, "frame {k} differs from its truth");
    }
    // PWM excited, motor turning.
    let pwm: std::collections::BTreeSet<u8> = frames.iter().map(|f| f.pwm).collect();
    assert!(pwm.len() >= 2, "PWM not excited: {pwm:?}");
    assert!(frames.iter().all(|f| f.rpm > 0), "motor stopped");
}

#[test]
fn same_seed_gives_the_same_bytes() {
    let _w = watchdog("same_seed_gives_the_same_bytes", Duration::from_secs(120));
    let dir = TempDir::new("bs-seed");
    let run = |seed: &str| {
        let inst = instance("bs-seed");
        let link = dir.join(&format!("tty-{inst}"));
        let mut sim = board_sim(
            &link,
            &inst,
            &[
                "--fast",
                "--scenario",
                "paper-1",
                "--duration",
                "20",
                "--seed",
                seed,
                "--no-truth",
                "--linger",
                "30",
            ],
        );
        let mut frames = Vec::new();
        read_frames(&link, 1000, |f| frames.push(f));
        assert!(sim.wait().success());
        frames
    };
    let a = run("7");
    assert_eq!(a, run("7"));
    assert_ne!(a, run("8"));
}

/// SPEC §5: profile `paper`, each class for 600 s of motor time; the
/// exponentially weighted least-squares estimate (λ = 0.9999) from the
/// decoded frames lands within ±0.02 Ω of Table 4's mean, with a variance
/// between a tenth of Table 4's and Table 4's own. Statistics over the
/// steady state from 200 s (one RLS memory) to 600 s: 20 000 estimates, as
/// many as the paper's.
#[test]
fn paper_profile_meets_table_4() {
    let _w = watchdog("paper_profile_meets_table_4", Duration::from_secs(600));
    let dir = TempDir::new("bs-cal");
    let mut report = String::from("class | R̂ mean | Table 4 | R̂ var | var / Table 4\n");
    let mut failures = Vec::new();
    for class in 0..5u32 {
        let inst = instance("bs-cal");
        let link = dir.join(&format!("tty-{class}"));
        let scenario = constant_scenario(&dir, class, 600.0);
        let mut sim = board_sim(
            &link,
            &inst,
            &["--fast", "--scenario", &scenario, "--no-truth", "--linger", "30"],
        );
        let mut ss = SteadyState::new(0.9999, 24.0, 10_000);
        read_frames(&link, 30_000, |f| ss.add(&f));
        assert!(sim.wait().success());
        let s = ss.stats(class);
        let (m4, v4) = TABLE_4[class as usize];
        report += &format!(
            "{class} | {:.4} | {m4:.4} | {:.3e} | {:.3}\n",
            s.r.mean,
            s.r.var,
            s.r.var / v4
        );
        if (s.r.mean - m4).abs() > 0.02 {
            failures.push(format!("class {class}: mean {:.4} not within 0.02 of {m4}", s.r.mean));
        }
        if !(0.1 * v4..=v4).contains(&s.r.var) {
            failures.push(format!(
                "class {class}: variance {:.3e} outside [{:.3e}, {v4:.3e}]",
                s.r.var,
                0.1 * v4
            ));
        }
    }
    eprintln!("{report}");
    assert!(failures.is_empty(), "{}\n{report}", failures.join("\n"));
}
