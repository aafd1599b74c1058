//! Orchestration: the processes of an instance, planned once, started,
//! supervised and stopped.
//!
//! - [`plan`]: the one [`Plan`] of an instance: its members (acquisition,
//!   estimator, classifier; plant-link when `[mqtt] host` is set; board-sim
//!   in the lab), their typed command lines, start and stop order.
//! - [`instance`]: a running instance ([`Claim`] → [`Instance`]): its lock,
//!   its plan's processes under the [`Supervisor`], stopped in order.
//! - [`run`]: one instance until its end ([`Run`]: `fdi run --port`, and the
//!   lab's runs on board-sim through a [`Watch`]); [`report`] formats its
//!   summary from what happened.
//! - [`fleet`]: many instances (a plant file, `fdi bench latency --motors
//!   N`); [`plant`]: the plant file's motors and their closing lines.
//! - [`supervise`]: start, restart with backoff, hold back until the port
//!   exists: a state machine that never sleeps or reads the clock.
//! - [`procs`]: finds, starts and stops the process binaries.
//!
//! Nothing here knows the lab or the operations tools.

pub mod fleet;
pub mod instance;
pub mod plan;
pub mod plant;
pub mod procs;
pub mod report;
pub mod run;
pub mod supervise;

pub use instance::{Claim, Instance};
pub use plan::Plan;
pub use run::{Run, Watch};
pub use supervise::Supervisor;
