//! The floor under the CPU cost of a frame: what three processes cost per
//! frame on this machine when each does nothing but wake once per frame and
//! wake the next, the shape of acquisition → estimator → classifier.
//!
//! Stage 0 sleeps on absolute CLOCK_MONOTONIC time to each 20 ms tick and
//! writes one byte into a pipe; stage 1 blocks in `read`, writes one byte
//! into the next pipe; stage 2 blocks in `read`. Each reports its CPU time
//! (`/proc/self/schedstat`) and context switches per frame. No work, no
//! iceoryx2, no serial line: whatever it costs is the kernel's wake-up,
//! switch and pipe path, which the pipeline pays at least once per process
//! per frame.
//!
//! `cargo run --release --example wake_floor -- [SECONDS] [PERIOD_MS]`
//! (default 20 s at 20 ms).

use std::io::{Read, Write};
use std::os::fd::{FromRawFd, IntoRawFd};
use std::process::{Command, Stdio};

fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid timespec for the call.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn sleep_until(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: a valid timespec; EINTR only shortens one sleep.
    unsafe {
        libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut())
    };
}

/// (CPU ns, voluntary + involuntary context switches) of this process.
fn usage() -> (u64, u64) {
    let cpu = std::fs::read_to_string("/proc/self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0);
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let sw = status
        .lines()
        .filter_map(|l| {
            l.strip_prefix("voluntary_ctxt_switches:")
                .or_else(|| l.strip_prefix("nonvoluntary_ctxt_switches:"))
        })
        .filter_map(|v| v.trim().parse::<u64>().ok())
        .sum();
    (cpu, sw)
}

fn stage(k: u32, frames: u64, period_ns: u64) {
    let mut input = (k > 0).then(|| std::io::stdin().lock());
    let mut output = (k < 2).then(|| std::io::stdout().lock());
    let mut byte = [0u8; 1];
    let mut start = None;
    let t0 = now_ns() + period_ns;
    for n in 0..frames {
        match &mut input {
            None => sleep_until(t0 + n * period_ns),
            Some(i) => {
                if i.read_exact(&mut byte).is_err() {
                    break;
                }
            }
        }
        if let Some(o) = &mut output {
            let _ = o.write_all(&byte);
            let _ = o.flush();
        }
        // The first second is not measured (start-up, page faults).
        if n == 50 {
            start = Some(usage());
        }
    }
    let (c1, s1) = usage();
    let (c0, s0) = start.unwrap_or((0, 0));
    let n = frames.saturating_sub(51).max(1) as f64;
    eprintln!(
        "stage {k}: {:.1} µs CPU and {:.2} context switches per frame",
        (c1 - c0) as f64 / n / 1e3,
        (s1 - s0) as f64 / n
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--stage") {
        let k = args[2].parse().expect("stage number");
        let frames = args[3].parse().expect("frames");
        let period_ns = args[4].parse().expect("period");
        stage(k, frames, period_ns);
        return;
    }
    let secs: f64 = args.get(1).map_or(20.0, |s| s.parse().expect("SECONDS: a number"));
    let period_ms: u64 = args.get(2).map_or(20, |s| s.parse().expect("PERIOD_MS: a number"));
    let frames = (secs * 1e3 / period_ms as f64) as u64;
    let period_ns = (period_ms * 1_000_000).to_string();
    let exe = std::env::current_exe().expect("own path");
    let spawn = |k: u32, stdin: Stdio, stdout: Stdio| {
        Command::new(&exe)
            .args(["--stage", &k.to_string(), &frames.to_string(), &period_ns])
            .stdin(stdin)
            .stdout(stdout)
            .spawn()
            .expect("spawn a stage")
    };
    let mut s0 = spawn(0, Stdio::null(), Stdio::piped());
    let p01 = s0.stdout.take().expect("pipe").into_raw_fd();
    // SAFETY: the fd was just taken from the child handle and is owned here.
    let mut s1 = spawn(1, unsafe { Stdio::from_raw_fd(p01) }, Stdio::piped());
    let p12 = s1.stdout.take().expect("pipe").into_raw_fd();
    // SAFETY: as above.
    let mut s2 = spawn(2, unsafe { Stdio::from_raw_fd(p12) }, Stdio::null());
    for c in [&mut s0, &mut s1, &mut s2] {
        let _ = c.wait();
    }
}
