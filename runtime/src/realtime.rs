//! Real-time set-up of a process's frame thread: pin to a core, SCHED_FIFO,
//! mlockall.
//!
//! Off by default. [`Realtime::validate`] rejects a priority outside
//! SCHED_FIFO's range when the configuration is read; [`Realtime::apply`]
//! asks for the rest once, from the thread that handles frames, after every
//! helper thread (screen, log, checkpoint) is started and every iceoryx2
//! segment is mapped:
//!
//! - **Only the calling thread** is pinned and made SCHED_FIFO (on Linux
//!   both are per thread). Threads inherit both from their creator, so a
//!   helper started before the call stays at normal priority on any core;
//!   one started after would inherit them (do not).
//! - **Any CPU the machine has** can be chosen, read from
//!   `/sys/devices/system/cpu/online`, not from the current affinity mask: a
//!   core kept free with `isolcpus=` is outside every process's mask and is
//!   exactly the core a frame thread should get.
//! - **mlockall after the segments exist**, and only when
//!   `RLIMIT_MEMLOCK` (or CAP_IPC_LOCK) allows what the process maps now:
//!   with a finite limit, `MCL_FUTURE` would otherwise make later mappings
//!   fail with errors that point elsewhere.
//!
//! A wish the system refuses comes back as one line naming the limit and
//! the systemd setting that raises it, for the caller to log; never an exit
//! (a motor diagnosed a little later beats a motor not diagnosed).
//! `fdi check` reports the same refusals before a run ([`Realtime::check`]).

use serde::{Deserialize, Serialize};

/// Real time of the process's frame thread (a `realtime` sub-table of its
/// config table, e.g. `[estimator.realtime]`). The units allow SCHED_FIFO up
/// to 95 and mlockall without root (LimitRTPRIO=95, LimitMEMLOCK=infinity);
/// a wish the system refuses is a warning in the journal, never an exit.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(default, deny_unknown_fields)]
pub struct Realtime {
    /// CPU to pin the frame thread to, isolated ones included (none: the
    /// scheduler decides).
    #[schemars(example = 1)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority of the frame thread, 1–99 (none: SCHED_OTHER).
    #[schemars(example = 50)]
    pub fifo_priority: Option<i32>,
    /// lock all pages of the process in memory.
    pub mlockall: bool,
}

/// A realtime table that cannot work on any machine.
#[derive(Debug, thiserror::Error)]
#[error("[{table}] {message}")]
pub struct RealtimeError {
    /// The table, e.g. `estimator.realtime`.
    pub table: String,
    /// What is wrong and what to do.
    pub message: String,
}

/// What the process may do, as the kernel sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// `RLIMIT_RTPRIO` (soft); `u64::MAX` for unlimited.
    pub rtprio: u64,
    /// `RLIMIT_MEMLOCK` (soft) in bytes; `u64::MAX` for unlimited.
    pub memlock: u64,
    /// CAP_SYS_NICE in the effective set (any priority).
    pub cap_sys_nice: bool,
    /// CAP_IPC_LOCK in the effective set (no memlock limit).
    pub cap_ipc_lock: bool,
}

impl Limits {
    /// The calling process's limits and capabilities.
    pub fn current() -> Self {
        let caps = effective_capabilities();
        Self {
            rtprio: rlimit(libc::RLIMIT_RTPRIO),
            memlock: rlimit(libc::RLIMIT_MEMLOCK),
            cap_sys_nice: caps & (1 << 23) != 0,
            cap_ipc_lock: caps & (1 << 14) != 0,
        }
    }
}

fn rlimit(resource: libc::__rlimit_resource_t) -> u64 {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes one rlimit into `r`, which outlives the call.
    if unsafe { libc::getrlimit(resource, &mut r) } != 0 {
        return 0;
    }
    if r.rlim_cur == libc::RLIM_INFINITY { u64::MAX } else { r.rlim_cur }
}

/// `CapEff` of `/proc/self/status`, 0 if unreadable.
fn effective_capabilities() -> u64 {
    proc_status_field("CapEff:").and_then(|v| u64::from_str_radix(v.trim(), 16).ok()).unwrap_or(0)
}

fn proc_status_field(key: &str) -> Option<String> {
    status_field("/proc/self/status", key)
}

fn status_field(path: &str, key: &str) -> Option<String> {
    let status = std::fs::read_to_string(path).ok()?;
    status.lines().find_map(|l| l.strip_prefix(key)).map(|v| v.trim().to_owned())
}

fn vm_size(status_path: &str) -> Option<u64> {
    status_field(status_path, "VmSize:")
        .and_then(|v| v.trim_end_matches("kB").trim().parse::<u64>().ok())
        .map(|kb| kb * 1024)
}

/// Bytes the process maps now (`VmSize`), 0 if unreadable.
pub fn mapped_bytes() -> u64 {
    vm_size("/proc/self/status").unwrap_or(0)
}

/// Bytes process `pid` maps now (`VmSize`), if it can be read.
pub fn mapped_bytes_of(pid: u32) -> Option<u64> {
    vm_size(&format!("/proc/{pid}/status"))
}

/// Bytes `mlockall` will need: what is mapped now plus a quarter (and at
/// least 32 MiB) for the log queues and buffers that come later.
pub fn memlock_needed(mapped: u64) -> u64 {
    mapped + (mapped / 4).max(32 << 20)
}

/// Parses a kernel CPU list (`0-3,8,10-11`).
pub fn parse_cpu_list(text: &str) -> Vec<usize> {
    let mut cpus = Vec::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        let (a, b) = part.split_once('-').unwrap_or((part, part));
        if let (Ok(a), Ok(b)) = (a.trim().parse::<usize>(), b.trim().parse::<usize>()) {
            cpus.extend(a..=b);
        }
    }
    cpus
}

/// The CPUs the machine has online (`/sys/devices/system/cpu/online`),
/// whatever this process's affinity mask.
pub fn online_cpus() -> Vec<usize> {
    std::fs::read_to_string("/sys/devices/system/cpu/online")
        .map(|t| parse_cpu_list(&t))
        .unwrap_or_default()
}

/// SCHED_FIFO's priority range on this system (1–99 on Linux).
pub fn fifo_range() -> (i32, i32) {
    // SAFETY: plain queries without pointers.
    unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    }
}

fn mib(bytes: u64) -> String {
    if bytes == u64::MAX { "unlimited".into() } else { format!("{} MiB", bytes.div_ceil(1 << 20)) }
}

/// What to do when SCHED_FIFO `prio` is beyond `limits` (one text for the
/// check before a run and the refusal during one).
fn rtprio_advice(prio: i32, limits: &Limits) -> String {
    let have =
        if limits.rtprio == u64::MAX { "unlimited".into() } else { limits.rtprio.to_string() };
    format!(
        "fifo_priority = {prio} needs RLIMIT_RTPRIO ≥ {prio}, which is {have}; set LimitRTPRIO={prio} (or more) in the unit (ulimit -r in a shell), or drop fifo_priority"
    )
}

/// Why `mlockall` cannot cover `mapped` bytes under `limits`, if it cannot.
fn memlock_refusal(limits: &Limits, mapped: u64) -> Option<String> {
    let need = memlock_needed(mapped);
    (!limits.cap_ipc_lock && limits.memlock != u64::MAX && need > limits.memlock).then(|| {
        format!(
            "mlockall needs about {} locked (the process maps {}) but RLIMIT_MEMLOCK is {}; set LimitMEMLOCK=infinity in the unit (ulimit -l in a shell), or drop mlockall",
            mib(need),
            mib(mapped),
            mib(limits.memlock)
        )
    })
}

impl Realtime {
    /// Checks what holds on any machine: the priority is in SCHED_FIFO's
    /// range. `table` names the table in the error (`estimator.realtime`).
    pub fn validate(&self, table: &str) -> Result<(), RealtimeError> {
        if let Some(p) = self.fifo_priority {
            let (lo, hi) = fifo_range();
            if p < lo || p > hi {
                return Err(RealtimeError {
                    table: table.to_owned(),
                    message: format!(
                        "fifo_priority = {p} is outside SCHED_FIFO's range {lo}–{hi}; choose one in it (the kernel's own threads run at 50)"
                    ),
                });
            }
        }
        Ok(())
    }

    /// Whether anything is asked.
    pub fn is_requested(&self) -> bool {
        self.cpu.is_some() || self.fifo_priority.is_some() || self.mlockall
    }

    /// Refusals the machine and `limits` would give, one line each with
    /// what to do, without changing anything (`mapped`: bytes the process
    /// will map, for the memlock check).
    pub fn check(&self, limits: &Limits, online: &[usize], mapped: u64) -> Vec<String> {
        let mut refusals = Vec::new();
        if let Some(cpu) = self.cpu
            && !online.contains(&cpu)
        {
            refusals.push(format!(
                "cpu = {cpu} is not an online CPU of this machine (online: {}); choose one of them",
                format_cpu_list(online)
            ));
        }
        if let Some(p) = self.fifo_priority
            && !limits.cap_sys_nice
            && u64::try_from(p).unwrap_or(0) > limits.rtprio
        {
            refusals.push(rtprio_advice(p, limits));
        }
        if self.mlockall {
            refusals.extend(memlock_refusal(limits, mapped));
        }
        refusals
    }

    /// Applies what is asked to the **calling thread** (pin, SCHED_FIFO) and
    /// the process (mlockall); returns one line per wish that was refused.
    /// Call it from the frame thread, after the helper threads are started
    /// and the iceoryx2 ports are open.
    pub fn apply(&self) -> Vec<String> {
        let mut warnings = Vec::new();
        if let Some(cpu) = self.cpu {
            let online = online_cpus();
            if !online.contains(&cpu) {
                warnings.push(format!(
                    "realtime: cpu {cpu} is not an online CPU of this machine (online: {}); not pinned",
                    format_cpu_list(&online)
                ));
            } else if let Err(e) = pin_this_thread(cpu) {
                warnings.push(format!(
                    "realtime: pinning to cpu {cpu} refused ({e}); the process's cpuset (AllowedCPUs= of the unit or its slice) must include it"
                ));
            }
        }
        if let Some(prio) = self.fifo_priority {
            let param = libc::sched_param { sched_priority: prio };
            // SAFETY: pthread_self() is the calling thread; `param` is valid.
            let rc = unsafe {
                libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param)
            };
            if rc != 0 {
                let why = std::io::Error::from_raw_os_error(rc);
                warnings.push(format!(
                    "realtime: SCHED_FIFO refused ({why}): {}",
                    rtprio_advice(prio, &Limits::current())
                ));
            }
        }
        if self.mlockall {
            let limits = Limits::current();
            if let Some(why) = memlock_refusal(&limits, mapped_bytes()) {
                warnings.push(format!("realtime: not done: {why}"));
            } else {
                // SAFETY: plain syscall; locking pages has no memory-safety effect.
                let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
                if rc != 0 {
                    warnings.push(format!(
                        "realtime: mlockall refused ({}); RLIMIT_MEMLOCK is {}: set LimitMEMLOCK=infinity in the unit, or drop mlockall",
                        std::io::Error::last_os_error(),
                        mib(limits.memlock)
                    ));
                }
            }
        }
        warnings
    }
}

/// `0-1,4` from a sorted list.
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut out = String::new();
    let mut i = 0;
    while i < cpus.len() {
        let mut j = i;
        while j + 1 < cpus.len() && cpus[j + 1] == cpus[j] + 1 {
            j += 1;
        }
        if !out.is_empty() {
            out.push(',');
        }
        if j > i {
            out.push_str(&format!("{}-{}", cpus[i], cpus[j]));
        } else {
            out.push_str(&cpus[i].to_string());
        }
        i = j + 1;
    }
    if out.is_empty() { "none".into() } else { out }
}

/// Pins the calling thread (sched_setaffinity with pid 0 is the calling
/// thread on Linux) to `cpu` alone.
fn pin_this_thread(cpu: usize) -> std::io::Result<()> {
    // SAFETY: cpu_set_t is plain data, zeroed is the empty set; CPU_SET
    // bounds-checks `cpu` against the set's size; the set outlives the call.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if cpu >= 8 * std::mem::size_of::<libc::cpu_set_t>() {
            return Err(std::io::Error::from_raw_os_error(libc::EINVAL));
        }
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_parse_and_print() {
        assert_eq!(parse_cpu_list("0-3,8,10-11\n"), vec![0, 1, 2, 3, 8, 10, 11]);
        assert_eq!(format_cpu_list(&[0, 1, 2, 3, 8, 10, 11]), "0-3,8,10-11");
        assert_eq!(parse_cpu_list(""), Vec::<usize>::new());
        assert!(!online_cpus().is_empty());
    }

    #[test]
    fn priority_outside_the_range_is_an_error_naming_the_table() {
        let rt = Realtime { fifo_priority: Some(120), ..Realtime::default() };
        let e = rt.validate("estimator.realtime").unwrap_err().to_string();
        assert!(e.starts_with("[estimator.realtime] fifo_priority = 120"), "{e}");
        assert!(Realtime { fifo_priority: Some(80), ..rt }.validate("x").is_ok());
        assert!(Realtime { fifo_priority: Some(0), ..rt }.validate("x").is_err());
    }

    #[test]
    fn check_names_the_limit_and_the_unit_setting() {
        let rt = Realtime { cpu: Some(4096), fifo_priority: Some(80), mlockall: true };
        let none = Limits { rtprio: 0, memlock: 8 << 20, cap_sys_nice: false, cap_ipc_lock: false };
        let r = rt.check(&none, &[0, 1], 100 << 20);
        assert_eq!(r.len(), 3, "{r:?}");
        assert!(r[0].contains("cpu = 4096") && r[0].contains("online: 0-1"), "{}", r[0]);
        assert!(r[1].contains("RLIMIT_RTPRIO") && r[1].contains("LimitRTPRIO=80"), "{}", r[1]);
        assert!(
            r[2].contains("RLIMIT_MEMLOCK is 8 MiB") && r[2].contains("LimitMEMLOCK="),
            "{}",
            r[2]
        );
        let unit =
            Limits { rtprio: 95, memlock: u64::MAX, cap_sys_nice: false, cap_ipc_lock: false };
        assert!(Realtime { cpu: Some(1), ..rt }.check(&unit, &[0, 1], 100 << 20).is_empty());
        let root = Limits { rtprio: 0, memlock: 8 << 20, cap_sys_nice: true, cap_ipc_lock: true };
        assert!(Realtime { cpu: Some(0), ..rt }.check(&root, &[0, 1], 100 << 20).is_empty());
    }
}
