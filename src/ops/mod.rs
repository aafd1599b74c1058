//! Operations: the tools an installer and an operator use beside the
//! running instances.
//!
//! - [`commission`]: learn the motor from a healthy run and write its
//!   profile (`fdi commission`).
//! - [`check`]: everything an instance needs before it runs, one line each,
//!   for every member of its plan (`fdi check`).
//! - [`config`]: the effective configuration of an instance, each key with
//!   its origin (`fdi config`), and the generated shipped `fdi.toml`.
//! - [`top`]: every instance running on this machine, one row per motor
//!   (`fdi top`).
//! - [`units`]: the systemd targets of a plant file (`fdi units`).

pub mod check;
pub mod commission;
pub mod config;
pub mod top;
pub mod units;
