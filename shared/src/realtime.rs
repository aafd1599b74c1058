//! Real-time set-up of a process: pin to a core, SCHED_FIFO, mlockall.
//!
//! Off by default. Each is asked for at start-up; one that the system does
//! not allow (no CAP_SYS_NICE, a core that does not exist) comes back as a
//! warning for the caller to log, never as an exit.

use serde::{Deserialize, Serialize};

/// Real-time wishes of one process (a `realtime` sub-table of its config
/// table, e.g. `[estimator.realtime]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Realtime {
    /// Core to pin the process to. By default, none (the scheduler decides).
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority 1–99. By default, none (SCHED_OTHER).
    pub fifo_priority: Option<i32>,
    /// Lock all current and future pages in memory. By default, false.
    pub mlockall: bool,
}

impl Realtime {
    /// Applies what is asked; returns one line per wish that was refused.
    pub fn apply(&self) -> Vec<String> {
        let mut warnings = Vec::new();
        if let Some(cpu) = self.cpu {
            let ids = core_affinity::get_core_ids().unwrap_or_default();
            match ids.into_iter().find(|c| c.id == cpu) {
                Some(id) if core_affinity::set_for_current(id) => {}
                Some(_) => warnings.push(format!("realtime: could not pin to core {cpu}")),
                None => {
                    warnings.push(format!("realtime: core {cpu} does not exist on this machine"))
                }
            }
        }
        if let Some(prio) = self.fifo_priority {
            let param = libc::sched_param { sched_priority: prio };
            // SAFETY: plain syscall on the calling process with a valid sched_param.
            let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
            if rc != 0 {
                warnings.push(format!(
                    "realtime: SCHED_FIFO priority {prio} refused ({}); run with CAP_SYS_NICE or drop fifo_priority",
                    std::io::Error::last_os_error()
                ));
            }
        }
        if self.mlockall {
            // SAFETY: plain syscall; locking pages has no memory-safety effect.
            let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
            if rc != 0 {
                warnings.push(format!(
                    "realtime: mlockall refused ({}); raise RLIMIT_MEMLOCK or drop mlockall",
                    std::io::Error::last_os_error()
                ));
            }
        }
        warnings
    }
}
