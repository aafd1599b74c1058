//! The floor under the CPU cost of a frame, measured beside the pipeline:
//! three processes that do nothing but wake once per frame and wake the
//! next, the shape of acquisition → estimator → classifier.
//!
//! Stage 0 sleeps on absolute CLOCK_MONOTONIC time to each frame's tick and
//! writes one byte into a pipe; stage 1 blocks in `read` and writes one byte
//! into the next pipe; stage 2 blocks in `read`. No work, no iceoryx2, no
//! serial line: what they cost is the kernel's wake-up, switch and pipe
//! path, which the pipeline pays at least once per process per frame.
//! `fdi bench latency` runs them while it measures the pipeline, and reads
//! their CPU time exactly as it reads the FDI processes' (schedstat over the
//! same window), so the ratio pipeline / floor is one run's, under one load.
//!
//! The stages are the `fdi` binary itself (`fdi floor-stage K PERIOD_NS`,
//! hidden); `examples/wake_floor.rs` runs them alone.

use std::io::{Read, Write};
use std::os::fd::{FromRawFd, IntoRawFd};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// The three stages, running until [`Floor::stop`] (or dropped).
#[derive(Debug)]
pub struct Floor {
    stages: Vec<Child>,
}

/// One stage: wakes per frame (stage 0 on time, the others on a byte) and
/// wakes the next; runs until its input closes (stage 0: until killed).
pub fn stage(k: u32, period_ns: u64) {
    let mut input = (k > 0).then(|| std::io::stdin().lock());
    let mut output = (k < 2).then(|| std::io::stdout().lock());
    let mut byte = [0u8; 1];
    let t0 = shared::monotonic_ns() + period_ns;
    for n in 0u64.. {
        match &mut input {
            None => {
                let _ = shared::sleep_until_ns(t0 + n * period_ns);
            }
            Some(i) => {
                if i.read_exact(&mut byte).is_err() {
                    return;
                }
            }
        }
        if let Some(o) = &mut output
            && (o.write_all(&byte).is_err() || o.flush().is_err())
        {
            return;
        }
    }
}

impl Floor {
    /// Starts the three stages of `exe` (the `fdi` binary) at `period`.
    pub fn start(exe: &Path, period: Duration) -> std::io::Result<Self> {
        let period_ns = period.as_nanos().to_string();
        let spawn = |k: u32, stdin: Stdio, stdout: Stdio| {
            Command::new(exe)
                .args(["floor-stage", &k.to_string(), &period_ns])
                .stdin(stdin)
                .stdout(stdout)
                .stderr(Stdio::null())
                .spawn()
        };
        let mut s0 = spawn(0, Stdio::null(), Stdio::piped())?;
        let p01 = s0.stdout.take().map(IntoRawFd::into_raw_fd);
        let stdin1 = p01.map_or_else(Stdio::null, |fd| {
            // SAFETY: the descriptor was just taken from the child handle and is owned here.
            unsafe { Stdio::from_raw_fd(fd) }
        });
        let mut stages = vec![s0];
        let mut s1 = spawn(1, stdin1, Stdio::piped())?;
        let p12 = s1.stdout.take().map(IntoRawFd::into_raw_fd);
        let stdin2 = p12.map_or_else(Stdio::null, |fd| {
            // SAFETY: as above.
            unsafe { Stdio::from_raw_fd(fd) }
        });
        stages.push(s1);
        stages.push(spawn(2, stdin2, Stdio::null())?);
        Ok(Self { stages })
    }

    /// The stages' process ids, stage 0 first.
    pub fn pids(&self) -> Vec<u32> {
        self.stages.iter().map(Child::id).collect()
    }

    /// Stops the stages (stage 0 killed; the others see their input close).
    pub fn stop(mut self) {
        self.kill();
    }

    fn kill(&mut self) {
        for c in &mut self.stages {
            let _ = c.kill();
            let _ = c.wait();
        }
        self.stages.clear();
    }
}

impl Drop for Floor {
    fn drop(&mut self) {
        self.kill();
    }
}
