//! `plant-link`: an instance's diagnoses to the plant over MQTT, as its
//! own process beside acquisition, estimator and classifier, so that the
//! frame path never waits on a network.
//!
//! ```text
//! classifier ──Diagnosis──▶ plant-link ──MQTT (TLS)──▶ broker ──▶ plant
//! acquisition ──LinkHealth──▶
//! ```
//!
//! - [`MqttTable`]: the `[mqtt]` table; [`resolve`]: the [`Settings`] it
//!   makes (none without a host); [`Connect`]: the files they name read
//!   and checked (TLS through rustls, the password), each
//!   misconfiguration one line ([`SetupError`]).
//! - [`Reporter`]: diagnoses → [`StateRecord`] (rate-limited) and
//!   [`EventRecord`] (one per change of class or state).
//! - [`EventQueue`]: the bounded on-disk store-and-forward queue of events.
//! - [`Forwarder`]: queue, latest state and session, driven by messages;
//!   events leave the queue only when the broker acknowledges them.
//! - [`run()`]: the process (diagnosis thread, forwarder thread, connection
//!   thread with backoff); [`main`]: the binary's.
//!
//! Topics `<topic_prefix>/<instance>/state` (retained, QoS 1),
//! `…/events` (QoS 1), `…/status` (retained `online`; `offline` on a clean
//! stop and as the last will). Payloads: see [`payload`].
#![warn(missing_docs)]

mod config;
mod connect;
mod forward;
mod net;
pub mod payload;
mod queue;
mod report;
mod run;
mod tls;

pub use config::{
    MqttTable, PLAIN_PORT, Security, Settings, SetupError, TLS_PORT, Topics, resolve,
};
pub use connect::{Connect, Failure, OFFLINE, ONLINE};
pub use forward::{Broker, Counters, Flow, Forwarder, Msg, WINDOW};
pub use net::{BACKOFF_MAX, BACKOFF_MIN};
pub use payload::{EventRecord, LinkView, Reported, StateRecord};
pub use queue::{EventQueue, FILE_NAME as QUEUE_FILE, QueueError};
pub use report::{LINK_STALE, Output, Reporter, SILENCE};
pub use run::{RunError, main, run};
