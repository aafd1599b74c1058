//! acquisition against board-sim over a pseudo-terminal: every frame the
//! board sent is published, in order; with link faults, nothing invalid is
//! published, the stream recovers, and the counters account for it.

use std::time::Duration;

use fdi_tests::{TempDir, acquisition, board_sim, instance, watchdog};
use shared::{Frame, Inlet, LinkHealth, RawFrame, Truth, link_fault, topic};

fn drain<T: Copy + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    inlet: &Inlet<T>,
    out: &mut Vec<T>,
) {
    while let Some(s) = inlet.receive().unwrap() {
        out.push(*s);
    }
}

fn raw(f: &Frame) -> [u8; 11] {
    RawFrame::from(f.raw).encode()
}

struct Run {
    frames: Vec<Frame>,
    truth: Vec<Truth>,
    health: Vec<LinkHealth>,
}

/// board-sim --fast on `scenario` and acquisition --lossless, all of it.
fn run_fast(tag: &str, scenario: &str, extra_sim: &[&str]) -> Run {
    let dir = TempDir::new(tag);
    let inst = instance(tag);
    let node = shared::ipc::node("test-acq").unwrap();
    let frames_in = Inlet::<Frame>::open(&node, &inst, topic::FRAMES).unwrap();
    let truth_in = Inlet::<Truth>::open(&node, &inst, topic::TRUTH).unwrap();
    let link_in = Inlet::<LinkHealth>::open(&node, &inst, topic::LINK).unwrap();
    let link = dir.join("tty");
    let mut args = vec!["--fast", "--scenario", scenario, "--linger", "30"];
    args.extend_from_slice(extra_sim);
    let mut sim = board_sim(&link, &inst, &args);
    // Attach before data flows (see shared::ipc::SUBSCRIBER_BUFFER).
    truth_in.attach().unwrap();
    let mut acq = acquisition(&link, &inst, &["--lossless", "--wait-subscribers", "1"]);
    assert!(
        frames_in.wait(Duration::from_secs(30)).unwrap(),
        "acquisition's publisher never appeared"
    );
    let mut run = Run { frames: Vec::new(), truth: Vec::new(), health: Vec::new() };
    // Until the board has built every frame and no frame came for 3 s.
    let total = |t: &[Truth]| t.last().map_or(0, |t| t.seq + 1);
    let mut quiet_since = shared::monotonic_ns();
    loop {
        let got = frames_in.wait(Duration::from_millis(200)).unwrap();
        let before = run.frames.len();
        drain(&frames_in, &mut run.frames);
        drain(&truth_in, &mut run.truth);
        drain(&link_in, &mut run.health);
        let now = shared::monotonic_ns();
        if got || run.frames.len() > before {
            quiet_since = now;
        } else if now - quiet_since > 3_000_000_000 && !run.truth.is_empty() {
            eprintln!(
                "quiet: frames {} truth {} health {:?}",
                run.frames.len(),
                run.truth.len(),
                run.health.last()
            );
            break;
        }
    }
    acq.signal(libc::SIGTERM);
    assert!(acq.wait().success(), "acquisition did not exit 0 on SIGTERM");
    assert!(sim.wait().success(), "board-sim did not exit 0 after token return");
    drain(&truth_in, &mut run.truth);
    drain(&link_in, &mut run.health);
    drain(&frames_in, &mut run.frames);
    let gaps: Vec<(u64, u64)> = run
        .truth
        .windows(2)
        .filter(|w| w[1].seq != w[0].seq + 1)
        .map(|w| (w[0].seq, w[1].seq))
        .collect();
    assert_eq!(
        run.truth.len() as u64,
        total(&run.truth),
        "truth channel lost samples: gaps {gaps:?}"
    );
    run
}

#[test]
fn fast_mode_publishes_every_frame_in_order() {
    let _w = watchdog("fast_mode_publishes_every_frame_in_order", Duration::from_secs(180));
    let run = run_fast("acq-fast", "paper-1", &["--duration", "120"]);
    assert_eq!(run.truth.len(), 6000);
    assert_eq!(run.frames.len(), run.truth.len(), "frames published vs sent");
    for (k, (f, t)) in run.frames.iter().zip(&run.truth).enumerate() {
        assert_eq!(f.seq, k as u64, "sequence numbers run from 0 without gaps");
        assert_eq!(raw(f), t.frame, "frame {k} is not the one the board sent");
        assert!(f.stamps.first_byte_ns <= f.stamps.last_byte_ns);
        assert!(f.stamps.last_byte_ns <= f.stamps.frame_published_ns);
        assert!(f.pwm > 0.0 && f.rpm > 0.0);
    }
    let h = run.health.last().expect("a link-health report");
    assert_eq!(h.frames_good, 6000);
    assert_eq!(h.bad_eot + h.bad_checksum + h.bad_range + h.bad_sot, 0);
}

/// Link faults during paper-1: bit errors at 1e-3, dropped and inserted
/// bytes, 2 s of silence, a disconnect and reconnect.
#[test]
fn link_faults_publish_nothing_invalid_and_recover() {
    let _w = watchdog("link_faults_publish_nothing_invalid_and_recover", Duration::from_secs(180));
    let dir = TempDir::new("acq-faults-scn");
    let scenario = dir.join("faults.toml");
    std::fs::write(
        &scenario,
        r#"duration_s = 120
[[fault]]
at_s = 0
class = 0
[[link]]
kind = "bit_errors"
from_s = 10
to_s = 30
ber = 1e-3
[[link]]
kind = "drop"
at_s = 40
bytes = 3
[[link]]
kind = "insert"
at_s = 45
bytes = 5
[[link]]
kind = "drop"
at_s = 50
bytes = 1
[[link]]
kind = "silence"
from_s = 60
to_s = 62
[[link]]
kind = "disconnect"
from_s = 80
to_s = 81
"#,
    )
    .unwrap();
    let run = run_fast("acq-faults", scenario.to_str().unwrap(), &["--seed", "3"]);
    assert_eq!(run.truth.len(), 6000);

    // Align the published frames with the truth, in order.
    let mut j = 0;
    let mut published = vec![false; run.truth.len()];
    let mut undetectable = 0;
    for f in &run.frames {
        let b = raw(f);
        match (j..run.truth.len()).find(|&k| run.truth[k].frame == b) {
            Some(k) => {
                published[k] = true;
                j = k + 1;
            }
            None => {
                // Passed every check yet was not sent: the 8-bit checksum
                // can miss two cancelling bit errors. Only in a hit frame.
                let hit = run.truth[j.saturating_sub(1)..(j + 2).min(run.truth.len())]
                    .iter()
                    .any(|t| t.link_fault & link_fault::BIT_ERROR != 0);
                assert!(
                    hit,
                    "published frame {:?} was never sent, and no bit error explains it",
                    f.seq
                );
                undetectable += 1;
            }
        }
    }
    // Sequence numbers stay contiguous: acquisition numbers what it publishes.
    for (k, f) in run.frames.iter().enumerate() {
        assert_eq!(f.seq, k as u64);
    }
    // Every clean frame is published, except around the disconnect: bytes
    // still in the line's buffer when it goes down are lost with it (as with
    // a pulled adapter), and so are frames the board wrote while acquisition
    // was still reopening the port.
    let down = run.truth.iter().position(|t| t.motor_time_s >= 80.0).unwrap();
    let last_before =
        (0..down).rev().find(|&k| published[k]).expect("frames before the disconnect");
    let reconnect = run.truth.iter().position(|t| t.motor_time_s >= 81.0).unwrap();
    let resumed = (reconnect..run.truth.len())
        .find(|&k| published[k])
        .expect("stream resumed after reconnect");
    for (k, t) in run.truth.iter().enumerate() {
        let in_flight = (last_before + 1..down).contains(&k);
        let clean = t.link_fault == 0 && !in_flight && !(reconnect..resumed).contains(&k);
        assert!(
            !clean || published[k],
            "clean frame {k} at {:.2} s was not published",
            t.motor_time_s
        );
        if t.link_fault & (link_fault::SILENCE | link_fault::DISCONNECT) != 0 {
            assert!(!published[k], "frame {k} was never sent but is published");
        }
    }
    let hit = run.truth.iter().filter(|t| t.link_fault & link_fault::BIT_ERROR != 0).count();
    let h = run.health.last().expect("a link-health report");
    eprintln!(
        "frames hit by bit errors {hit}, undetectable {undetectable}, lost in flight at the disconnect {}, lost at reconnect {}, health {h:?}",
        down - last_before - 1,
        resumed - reconnect
    );
    // The counters account: each damaged frame failed a check.
    assert_eq!(h.frames_good as usize, run.frames.len());
    assert!(h.bad_checksum + h.bad_eot + h.bad_range >= (hit - undetectable) as u64 / 2, "{h:?}");
    assert!(h.bad_eot > 0, "dropped and inserted bytes show as missing EOT: {h:?}");
    assert!(h.reopens >= 1, "the disconnect was not seen: {h:?}");
    assert!(h.deadline_misses >= 1, "the disconnect's gap was not counted: {h:?}");
}

/// Real time: 2 s of silence are 100 missed slots, and the request goes out
/// again every 25 of them.
#[test]
fn real_time_silence_counts_misses_and_rerequests() {
    let _w = watchdog("real_time_silence_counts_misses_and_rerequests", Duration::from_secs(120));
    let dir = TempDir::new("acq-rt");
    let scenario = dir.join("silence.toml");
    std::fs::write(
        &scenario,
        "duration_s = 6\n[[link]]\nkind = \"silence\"\nfrom_s = 2\nto_s = 4\n",
    )
    .unwrap();
    let inst = instance("acq-rt");
    let node = shared::ipc::node("test-acq-rt").unwrap();
    let frames_in = Inlet::<Frame>::open(&node, &inst, topic::FRAMES).unwrap();
    let link_in = Inlet::<LinkHealth>::open(&node, &inst, topic::LINK).unwrap();
    let link = dir.join("tty");
    let mut sim = board_sim(
        &link,
        &inst,
        &["--scenario", scenario.to_str().unwrap(), "--linger", "30", "--no-truth"],
    );
    let mut acq = acquisition(&link, &inst, &[]);
    let mut frames = Vec::new();
    let mut health = Vec::new();
    // Samples of a publisher that has exited are gone: read health as it comes.
    while frames.len() < 200 {
        if !frames_in.wait(Duration::from_secs(5)).unwrap() {
            break;
        }
        drain(&frames_in, &mut frames);
        drain(&link_in, &mut health);
    }
    // One more report after the silence's misses (reports come once a second).
    let seen = health.len();
    while health.len() < seen + 2 {
        assert!(link_in.wait(Duration::from_secs(5)).unwrap(), "no link health");
        drain(&link_in, &mut health);
    }
    acq.signal(libc::SIGTERM);
    assert!(acq.wait().success());
    assert!(sim.wait().success());
    let h = health.last().expect("link health");
    assert_eq!(frames.len(), 200, "4 s of frames");
    assert!(h.deadline_misses >= 95, "2 s silence should miss ~100 slots: {h:?}");
    assert!(h.rerequests >= 3, "{h:?}");
    // Sample instants: last byte minus the 5.729 ms wire time.
    for f in &frames {
        assert_eq!(f.stamps.last_byte_ns - f.stamps.sample_ns, 5_729_166);
    }
}

/// `[link] rs485 = true` on a line whose driver has no RS-485 mode (a
/// pseudo-terminal, as a USB adapter): one line naming the device and the
/// driver's answer, and a non-zero exit.
#[test]
fn rs485_mode_asked_of_a_driver_without_one_is_one_line_naming_the_device() {
    let _w = watchdog("rs485 refused", Duration::from_secs(120));
    let dir = TempDir::new("acq-rs485");
    let inst = instance("acq-rs485");
    let link = dir.join("tty");
    let cfg = dir.join("rs485.toml");
    std::fs::write(&cfg, "[link]\nrs485 = true\nrs485_delay_after_send_ms = 1\n").unwrap();
    let _sim = board_sim(&link, &inst, &["--linger", "30"]);
    let (ok, err) = fdi_tests::run_to_end(
        "acquisition",
        &["--port", link.to_str().unwrap(), "--instance", &inst, "--config", cfg.to_str().unwrap()],
    );
    assert!(!ok, "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(
        last.contains(link.to_str().unwrap())
            && last.contains("rs485 = true")
            && last.contains("Inappropriate ioctl"),
        "{err}"
    );
}

/// `[link] rs485 = false` (the default) makes no RS-485 ioctl: acquisition
/// under strace, its frames flowing, never asks for TIOCGRS485/TIOCSRS485.
#[test]
fn without_rs485_mode_no_rs485_ioctl_is_made() {
    fdi_tests::need(&["strace"]);
    let _w = watchdog("no rs485 ioctl", Duration::from_secs(120));
    let dir = TempDir::new("acq-strace");
    let inst = instance("acq-strace");
    let link = dir.join("tty");
    let trace = dir.join("strace.txt");
    let node = shared::ipc::node("test-acq-strace").unwrap();
    let frames_in = Inlet::<Frame>::open(&node, &inst, topic::FRAMES).unwrap();
    let _sim = board_sim(&link, &inst, &["--linger", "30", "--no-truth"]);
    let mut cmd = std::process::Command::new("strace");
    cmd.args(["-f", "-qq", "-e", "trace=ioctl", "-o"])
        .arg(&trace)
        .arg(fdi_tests::bin("acquisition"))
        .arg("--port")
        .arg(&link)
        .args(["--instance", &inst])
        .env("RUST_LOG", "warn");
    let mut acq = fdi_tests::Proc::spawn("strace acquisition", cmd);
    let mut frames = Vec::new();
    while frames.len() < 50 {
        assert!(frames_in.wait(Duration::from_secs(10)).unwrap(), "no frames under strace");
        drain(&frames_in, &mut frames);
    }
    // the tracee, not strace (which would detach and leave it running)
    let pid = acq.pid();
    let children = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")).unwrap();
    let tracee: i32 = children.split_whitespace().next().expect("strace's tracee").parse().unwrap();
    // SAFETY: kill(2) on the acquisition this test started.
    unsafe { libc::kill(tracee, libc::SIGTERM) };
    assert!(acq.wait().success(), "acquisition under strace did not stop cleanly");
    let text = std::fs::read_to_string(&trace).unwrap();
    assert!(text.contains("TCGETS") || text.contains("TIOCEXCL"), "strace saw no ioctl:\n{text}");
    for asked in ["TIOCGRS485", "TIOCSRS485", "0x542e", "0x542f"] {
        assert!(!text.contains(asked), "{asked} made with rs485 = false:\n{text}");
    }
}
