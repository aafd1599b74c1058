//! A running instance: its [`Plan`]'s processes under one [`Supervisor`],
//! the instance taken for as long as it runs.
//!
//! Taking it comes first ([`Claim::new`]): the launcher's lock, and a
//! refusal if one of the instance's processes already runs (by hand or
//! under systemd). The caller opens its subscriptions, then starts the
//! processes ([`Claim::start`]), so that it sees their first messages. The
//! processes are stopped in [`STOP_ORDER`], all instances of a plant
//! together ([`stop_all`]).

use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::Duration;

use runtime::InstanceLock;

use super::plan::{Plan, STOP_ORDER, in_stop_order};
use super::procs::{self, Proc};
use super::supervise::{Event, Supervisor};

/// How long a group of processes has to exit after SIGTERM before SIGKILL.
pub const STOP_GRACE: Duration = Duration::from_secs(5);

/// An instance taken by this launcher, its processes not started yet.
#[derive(Debug)]
pub struct Claim {
    plan: Plan,
    lock: InstanceLock,
}

impl Claim {
    /// Takes the instance of `plan`: the launcher's own lock, then fails if
    /// a member already holds its lock: one line naming the instance, the
    /// holder and `what_to_do`. Makes the state directory.
    pub fn new(plan: Plan, what_to_do: &str) -> anyhow::Result<Self> {
        let lock = InstanceLock::acquire(&plan.instance, "fdi")?;
        for kind in in_stop_order(&plan.names()) {
            if let Some(holder) = InstanceLock::holder(&plan.instance, kind) {
                anyhow::bail!(
                    "instance {} is already running: {holder} holds {}; {what_to_do}",
                    plan.instance,
                    runtime::lock::lock_path(&plan.instance, kind).display()
                );
            }
        }
        std::fs::create_dir_all(&plan.state_dir)?;
        Ok(Self { plan, lock })
    }

    /// The plan.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Starts the members from `bins` in order ([`Supervisor::start`]); what
    /// happened to them goes to `events`.
    pub fn start(
        self,
        bins: &Path,
        now_ns: u64,
        events: &mut Vec<Event>,
    ) -> anyhow::Result<Instance> {
        let mut sup = Supervisor::new(self.plan.prepare(bins));
        sup.start(now_ns, Path::exists, events)?;
        Ok(Instance { plan: self.plan, sup, _lock: self.lock })
    }
}

/// An instance whose processes run, supervised.
#[derive(Debug)]
pub struct Instance {
    plan: Plan,
    sup: Supervisor<Proc>,
    _lock: InstanceLock,
}

/// How a process ended when the launcher stopped it.
#[derive(Debug)]
pub struct Stopped {
    /// The member.
    pub name: &'static str,
    /// Its exit status (success if it never started).
    pub status: ExitStatus,
    /// Its log.
    pub log: PathBuf,
}

impl Instance {
    /// Instance name.
    pub fn name(&self) -> &str {
        &self.plan.instance
    }

    /// Its state directory.
    pub fn state_dir(&self) -> &Path {
        &self.plan.state_dir
    }

    /// Supervises, on the caller's schedule ([`Supervisor::tick`]).
    pub fn tick(&mut self, now_ns: u64, events: &mut Vec<Event>) {
        self.sup.tick(now_ns, Path::exists, events);
    }

    /// Why the run cannot go on, if it cannot ([`Supervisor::failure`]).
    pub fn failure(&self) -> Option<&str> {
        self.sup.failure()
    }

    /// Restarts per member, in start order.
    pub fn restarts(&self) -> Vec<(&'static str, u32)> {
        self.sup.restarts()
    }

    /// The processes, in start order (their pids, for what they use).
    pub fn procs(&self) -> impl Iterator<Item = &Proc> {
        self.sup.members().iter().map(|m| &m.child)
    }

    /// Stops its processes in [`STOP_ORDER`]; returns how each ended, in that order.
    pub fn stop(&mut self) -> Vec<Stopped> {
        stop_all([self]).pop().unwrap_or_default()
    }
}

/// Stops the processes of every instance group by group ([`STOP_ORDER`]),
/// each group of all instances together, with [`STOP_GRACE`] for the group.
/// Returns how each process ended, per instance, in stop order.
pub fn stop_all<'a>(instances: impl IntoIterator<Item = &'a mut Instance>) -> Vec<Vec<Stopped>> {
    let mut instances: Vec<&mut Instance> = instances.into_iter().collect();
    let mut out: Vec<Vec<Stopped>> = instances.iter().map(|_| Vec::new()).collect();
    for group in STOP_ORDER {
        let (owners, mut procs): (Vec<usize>, Vec<&mut Proc>) = instances
            .iter_mut()
            .enumerate()
            .flat_map(|(k, inst)| inst.sup.members_mut().iter_mut().map(move |m| (k, &mut m.child)))
            .filter(|(_, p)| group.contains(&p.name))
            .unzip();
        let statuses = procs::stop_all(&mut procs, STOP_GRACE);
        for ((k, p), status) in owners.into_iter().zip(procs).zip(statuses) {
            out[k].push(Stopped { name: p.name, status, log: p.log_path().to_owned() });
        }
    }
    out
}
