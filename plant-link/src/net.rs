//! The connection thread: one rumqttc session after another, each a new
//! `Client` and `Connection` (so that nothing of a lost session is sent
//! twice by the client itself: the forwarder resends from its queue), with
//! backoff from [`BACKOFF_MIN`] doubling to [`BACKOFF_MAX`] between
//! failed attempts. It tells the forwarder what happens ([`Msg`]) and logs
//! one line per change of the connection's condition, not one per retry.
//! A fatal failure ([`Failure::Fatal`]) is kept for [`crate::run()`] and stops the
//! process.

use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rumqttc::{Client, Event, Outgoing, Packet};
use tracing::{info, warn};

use crate::connect::{Connect, Failure, classify};
use crate::forward::{Msg, WINDOW};

/// First wait after a failed attempt.
pub const BACKOFF_MIN: Duration = Duration::from_secs(1);
/// Longest wait between attempts.
pub const BACKOFF_MAX: Duration = Duration::from_secs(30);
/// A session that lasted this long resets the backoff.
const STABLE: Duration = Duration::from_secs(30);

/// The fatal failure, once there is one.
pub type FatalSlot = Arc<Mutex<Option<String>>>;

/// Runs sessions until `stop` is closed (or sent to) or a fatal failure.
pub fn run(
    connect: &Connect,
    tx: &SyncSender<Msg<Client>>,
    stop: &Receiver<()>,
    fatal: &FatalSlot,
) {
    let mut backoff = BACKOFF_MIN;
    // The kind of the last failure logged: the same again is not logged.
    let mut last_kind: Option<&'static str> = None;
    let mut failures = 0u64;
    loop {
        // The channel holds only the requests of one window.
        let (client, mut conn) = Client::new(connect.options(), WINDOW + 4);
        if tx.send(Msg::Session(client)).is_err() {
            return;
        }
        let mut up_at = None;
        let failure = loop {
            match conn.recv() {
                Ok(Ok(Event::Incoming(Packet::ConnAck(_)))) => {
                    up_at = Some(Instant::now());
                    if last_kind.is_some() {
                        info!(
                            "mqtt host {} is back after {failures} failed attempt(s)",
                            connect.address
                        );
                    } else {
                        info!("connected to mqtt host {}", connect.address);
                    }
                    last_kind = None;
                    failures = 0;
                    if tx.send(Msg::Up).is_err() {
                        return;
                    }
                }
                Ok(Ok(Event::Outgoing(Outgoing::Publish(id)))) => {
                    if tx.send(Msg::Sent(id)).is_err() {
                        return;
                    }
                }
                Ok(Ok(Event::Incoming(Packet::PubAck(a)))) => {
                    if tx.send(Msg::Acked(a.pkid)).is_err() {
                        return;
                    }
                }
                Ok(Ok(Event::Outgoing(Outgoing::Disconnect))) => break None,
                Ok(Ok(_)) => {}
                Ok(Err(e)) => break Some(classify(&e, connect)),
                Err(_) => break None,
            }
        };
        drop(conn);
        if tx.send(Msg::Down).is_err() {
            return;
        }
        let Some(failure) = failure else { return };
        match failure {
            Failure::Fatal(line) => {
                *fatal.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(line);
                shared::shutdown::request();
                return;
            }
            Failure::Transient { kind, line } => {
                failures += 1;
                if up_at.is_some_and(|t| t.elapsed() >= STABLE) {
                    backoff = BACKOFF_MIN;
                }
                if last_kind != Some(kind) {
                    warn!(
                        "{line} (every {}–{} s until it answers)",
                        BACKOFF_MIN.as_secs(),
                        BACKOFF_MAX.as_secs()
                    );
                    last_kind = Some(kind);
                }
            }
        }
        match stop.recv_timeout(backoff) {
            Err(RecvTimeoutError::Timeout) => {}
            _ => return,
        }
        backoff = (backoff * 2).min(BACKOFF_MAX);
    }
}
