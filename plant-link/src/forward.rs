//! The forwarding side: [`Forwarder`] owns the event queue, the latest
//! state and the session with the broker, and is driven by one channel of
//! [`Msg`] from the diagnosis side (records) and the connection thread
//! (session up and down, packet ids sent and acknowledged). It never
//! waits on the network: a publish is handed to the MQTT client without
//! blocking ([`Broker::publish`]), at most [`WINDOW`] unacknowledged.
//!
//! Events are queued on disk first ([`EventQueue::push`]) and leave the
//! queue only when the broker acknowledges them (PUBACK): after a broker
//! outage or a restart, the queue is sent again from its oldest event, in
//! order. The state is not queued: a new session gets the latest (retained).
//!
//! PUBACKs name a packet id; the client assigns ids in the order the
//! publishes were handed to it and reports each (`Outgoing::Publish(id)`),
//! so the forwarder keeps the publishes it handed over in order and pairs
//! each with its id as it is reported.

use std::collections::{HashMap, VecDeque};

use tracing::{error, info, warn};

use crate::config::Topics;
use crate::connect::{OFFLINE, ONLINE};
use crate::payload::{EventRecord, StateRecord, event_json, state_json};
use crate::queue::EventQueue;

/// Publishes handed to the client and not yet acknowledged, at most.
pub const WINDOW: usize = 32;

/// The MQTT client as the forwarder uses it: QoS 1 publishes that never block.
pub trait Broker {
    /// Hands a QoS 1 publish to the client; false if it cannot take it now.
    fn publish(&self, topic: &str, retain: bool, payload: Vec<u8>) -> bool;
    /// Ends the session cleanly (no last will).
    fn disconnect(&self);
}

impl Broker for rumqttc::Client {
    fn publish(&self, topic: &str, retain: bool, payload: Vec<u8>) -> bool {
        self.try_publish(topic, rumqttc::QoS::AtLeastOnce, retain, payload).is_ok()
    }

    fn disconnect(&self) {
        let _ = self.try_disconnect();
    }
}

/// What the forwarder is told.
#[derive(Debug)]
pub enum Msg<B> {
    /// A change, from the diagnosis side.
    Event(Box<EventRecord>),
    /// A state, from the diagnosis side.
    State(Box<StateRecord>),
    /// A new session's client, not yet connected.
    Session(B),
    /// The session is connected (CONNACK accepted).
    Up,
    /// The session ended.
    Down,
    /// The client sent the next publish handed to it with this packet id.
    Sent(u16),
    /// The broker acknowledged this packet id.
    Acked(u16),
    /// Stop: `offline` on the status topic, then disconnect.
    Shutdown,
}

/// What a publish was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Item {
    Event(u64),
    State,
    Online,
    Offline,
}

#[derive(Debug)]
struct Session<B> {
    broker: B,
    up: bool,
    /// Handed to the client, id not yet reported.
    handed: VecDeque<Item>,
    /// Sent, not yet acknowledged.
    by_id: HashMap<u16, Item>,
    /// The next event to send is the first waiting from this seq.
    next_event: u64,
}

impl<B> Session<B> {
    fn outstanding(&self) -> usize {
        self.handed.len() + self.by_id.len()
    }
}

/// Counters of the forwarder since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Events queued.
    pub events: u64,
    /// Events acknowledged by the broker.
    pub events_acked: u64,
    /// Event publishes sent again after a reconnect or a restart.
    pub events_resent: u64,
    /// Events dropped as the oldest of a full queue.
    pub events_dropped: u64,
    /// States handed to the client.
    pub states: u64,
    /// Sessions that came up.
    pub sessions: u64,
    /// Queue file errors (the events stay queued in memory).
    pub queue_errors: u64,
}

/// The forwarding side's state.
#[derive(Debug)]
pub struct Forwarder<B> {
    topics: Topics,
    class_names: Vec<String>,
    queue: EventQueue,
    session: Option<Session<B>>,
    latest_state: Option<String>,
    /// The latest state still has to go out in this session.
    state_due: bool,
    /// Shutting down: waiting for `offline` to be acknowledged.
    closing: bool,
    /// Dropping oldest events now (logged once per episode).
    dropping: bool,
    /// The queue file is failing (logged once per episode).
    queue_failing: bool,
    /// Highest event seq ever handed to a client (a lower one again is a resend).
    highest_sent: u64,
    counters: Counters,
}

/// What the caller does after a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Go on.
    Continue,
    /// Stopped: `offline` acknowledged and disconnected (or no session).
    Done,
}

impl<B: Broker> Forwarder<B> {
    /// A forwarder over `queue`.
    pub fn new(topics: Topics, class_names: Vec<String>, queue: EventQueue) -> Self {
        Self {
            topics,
            class_names,
            queue,
            session: None,
            latest_state: None,
            state_due: false,
            closing: false,
            dropping: false,
            queue_failing: false,
            highest_sent: 0,
            counters: Counters::default(),
        }
    }

    /// The counters.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The queue.
    pub fn queue(&self) -> &EventQueue {
        &self.queue
    }

    /// Whether a session is connected.
    pub fn is_up(&self) -> bool {
        self.session.as_ref().is_some_and(|s| s.up)
    }

    /// One message.
    pub fn step(&mut self, msg: Msg<B>) -> Flow {
        match msg {
            Msg::Event(e) => self.on_event(&e),
            Msg::State(s) => {
                self.latest_state = Some(state_json(&s, &self.class_names));
                self.state_due = true;
            }
            Msg::Session(b) => {
                self.session = Some(Session {
                    broker: b,
                    up: false,
                    handed: VecDeque::new(),
                    by_id: HashMap::new(),
                    next_event: 0,
                });
            }
            Msg::Up => {
                if let Some(s) = &mut self.session {
                    s.up = true;
                    self.counters.sessions += 1;
                    self.state_due = self.latest_state.is_some();
                    if !self.queue.is_empty() {
                        info!(
                            "sending the {} queued event(s) from seq {}",
                            self.queue.len(),
                            self.queue.from_seq(0).next().map_or(0, |e| e.seq)
                        );
                    }
                    let online = ONLINE.as_bytes().to_vec();
                    if s.broker.publish(&self.topics.status, true, online) {
                        s.handed.push_back(Item::Online);
                    }
                }
            }
            Msg::Down => {
                // Whatever was not acknowledged is in the queue still; it
                // is sent again in the next session.
                self.session = None;
                if self.closing {
                    return Flow::Done;
                }
            }
            Msg::Sent(id) => {
                if let Some(s) = &mut self.session
                    && let Some(item) = s.handed.pop_front()
                {
                    s.by_id.insert(id, item);
                }
            }
            Msg::Acked(id) => {
                let item = self.session.as_mut().and_then(|s| s.by_id.remove(&id));
                match item {
                    Some(Item::Event(seq)) => {
                        self.counters.events_acked += 1;
                        match self.queue.ack(seq) {
                            Ok(_) => self.queue_ok(),
                            Err(e) => self.queue_failed(&e),
                        }
                        if self.dropping && self.queue.len() < self.queue.max() / 2 {
                            self.dropping = false;
                            info!(
                                "event queue draining: {} waiting; {} dropped in all since start",
                                self.queue.len(),
                                self.counters.events_dropped
                            );
                        }
                    }
                    Some(Item::Offline) => {
                        if let Some(s) = &self.session {
                            s.broker.disconnect();
                        }
                        return Flow::Done;
                    }
                    _ => {}
                }
            }
            Msg::Shutdown => {
                self.closing = true;
                match &mut self.session {
                    Some(s) if s.up => {
                        if s.broker.publish(&self.topics.status, true, OFFLINE.as_bytes().to_vec())
                        {
                            s.handed.push_back(Item::Offline);
                        } else {
                            s.broker.disconnect();
                            return Flow::Done;
                        }
                    }
                    _ => return Flow::Done,
                }
                return Flow::Continue;
            }
        }
        self.pump();
        Flow::Continue
    }

    fn on_event(&mut self, e: &EventRecord) {
        let seq = self.queue.next_seq();
        let payload = event_json(e, seq, &self.class_names);
        self.counters.events += 1;
        match self.queue.push(payload) {
            Ok(p) => {
                self.queue_ok();
                if p.dropped_oldest {
                    self.counters.events_dropped += 1;
                    if !self.dropping {
                        self.dropping = true;
                        error!(
                            "event queue {} is full ({} events): dropping the oldest until the broker takes them",
                            self.queue.path().display(),
                            self.queue.len()
                        );
                    }
                }
            }
            Err(err) => self.queue_failed(&err),
        }
    }

    fn queue_ok(&mut self) {
        if self.queue_failing {
            self.queue_failing = false;
            info!("event queue {} is written again", self.queue.path().display());
        }
    }

    fn queue_failed(&mut self, e: &crate::queue::QueueError) {
        self.counters.queue_errors += 1;
        if !self.queue_failing {
            self.queue_failing = true;
            warn!("{e}; the events are kept in memory meanwhile");
        }
    }

    /// Hands the client what is due, within the window: the latest state
    /// first, then the waiting events in order.
    fn pump(&mut self) {
        if self.closing {
            return;
        }
        let Some(s) = &mut self.session else { return };
        if !s.up {
            return;
        }
        if self.state_due
            && s.outstanding() < WINDOW
            && let Some(state) = &self.latest_state
        {
            if !s.broker.publish(&self.topics.state, true, state.clone().into_bytes()) {
                return;
            }
            s.handed.push_back(Item::State);
            self.state_due = false;
            self.counters.states += 1;
        }
        while s.outstanding() < WINDOW {
            let Some(e) = self.queue.from_seq(s.next_event).next() else { break };
            let seq = e.seq;
            if !s.broker.publish(&self.topics.events, false, e.payload.clone().into_bytes()) {
                break;
            }
            if seq <= self.highest_sent {
                self.counters.events_resent += 1;
            }
            self.highest_sent = self.highest_sent.max(seq);
            s.handed.push_back(Item::Event(seq));
            s.next_event = seq + 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::payload::Reported;
    use shared::DiagnosisState;
    use std::cell::RefCell;
    use std::rc::Rc;
    use std::time::SystemTime;

    /// A broker that records what it is handed, and numbers the publishes.
    #[derive(Debug, Clone, Default)]
    struct Fake {
        log: Rc<RefCell<Vec<(String, bool, String)>>>,
        disconnected: Rc<RefCell<bool>>,
    }

    impl Broker for Fake {
        fn publish(&self, topic: &str, retain: bool, payload: Vec<u8>) -> bool {
            self.log.borrow_mut().push((
                topic.to_owned(),
                retain,
                String::from_utf8(payload).unwrap(),
            ));
            true
        }
        fn disconnect(&self) {
            *self.disconnected.borrow_mut() = true;
        }
    }

    struct Rig {
        sut: Forwarder<Fake>,
        fake: Fake,
        /// Publishes reported sent so far in this session (the next id - 1).
        ids: u16,
        _dir: tempfile::TempDir,
        path: std::path::PathBuf,
    }

    fn event(n: i32) -> Msg<Fake> {
        Msg::Event(Box::new(EventRecord {
            before: None,
            after: Reported { class: Some(n), state: DiagnosisState::Ok },
            r_ohm: 2.0,
            ke_v_per_rpm: 0.01,
            motor_time_s: None,
            time: SystemTime::UNIX_EPOCH,
        }))
    }

    fn state(n: i32) -> Msg<Fake> {
        Msg::State(Box::new(StateRecord {
            reported: Reported { class: Some(n), state: DiagnosisState::Ok },
            posteriors: vec![],
            r_ohm: 2.0,
            ke_v_per_rpm: 0.01,
            delta_r_ohm: 0.0,
            delta_r_sd: 0.01,
            delta_i_a: 0.0,
            delta_i_sd: 0.01,
            why: "",
            link: None,
            motor_time_s: None,
            time: SystemTime::UNIX_EPOCH,
        }))
    }

    impl Rig {
        fn new() -> Self {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join(crate::queue::FILE_NAME);
            let q = EventQueue::open(&path, 100).unwrap();
            let sut = Forwarder::new(Topics::new("fdi", "m1"), vec!["a".into()], q);
            Self { sut, fake: Fake::default(), ids: 0, _dir: dir, path }
        }

        fn connect(&mut self) {
            self.fake = Fake::default();
            self.ids = 0;
            self.sut.step(Msg::Session(self.fake.clone()));
            self.sut.step(Msg::Up);
        }

        /// The client reports every publish handed to it as sent; returns
        /// what was handed over, as (topic leaf, seq or payload).
        fn send_all(&mut self) -> Vec<(String, String)> {
            let handed: Vec<_> = self.fake.log.borrow_mut().drain(..).collect();
            for _ in &handed {
                self.ids += 1;
                self.sut.step(Msg::Sent(self.ids));
            }
            handed
                .into_iter()
                .map(|(t, _, p)| {
                    let leaf = t.rsplit('/').next().unwrap().to_owned();
                    let v = serde_json::from_str::<serde_json::Value>(&p)
                        .ok()
                        .and_then(|v| v.get("seq").map(|s| s.to_string()));
                    (leaf, v.unwrap_or(p))
                })
                .collect()
        }

        fn ack(&mut self, ids: impl IntoIterator<Item = u16>) {
            for id in ids {
                self.sut.step(Msg::Acked(id));
            }
        }
    }

    fn pair(a: &str, b: &str) -> (String, String) {
        (a.to_owned(), b.to_owned())
    }

    #[test]
    fn online_then_latest_state_then_events_in_order() {
        let mut rig = Rig::new();
        rig.sut.step(state(0));
        rig.sut.step(state(1));
        rig.sut.step(event(1));
        rig.sut.step(event(2));
        assert!(rig.fake.log.borrow().is_empty(), "nothing without a session");
        rig.connect();
        let sent = rig.send_all();
        assert_eq!(sent[0], pair("status", "online"));
        assert_eq!(sent[1].0, "state");
        assert!(sent[1].1.contains("\"class\":1"), "only the latest state: {}", sent[1].1);
        assert_eq!(&sent[2..], [pair("events", "1"), pair("events", "2")]);
        assert_eq!(rig.fake.log.borrow().len(), 0);
    }

    #[test]
    fn events_leave_the_queue_only_when_acknowledged_and_are_resent_after_an_outage() {
        let mut rig = Rig::new();
        rig.connect();
        for n in 0..3 {
            rig.sut.step(event(n));
        }
        let sent = rig.send_all();
        assert_eq!(sent.len(), 4);
        rig.ack([1, 2]); // online and event 1
        assert_eq!(rig.sut.queue().len(), 2);
        // the broker goes away with 2 and 3 unacknowledged; 4 and 5 come meanwhile
        rig.sut.step(Msg::Down);
        rig.sut.step(event(3));
        rig.sut.step(event(4));
        assert!(rig.fake.log.borrow().is_empty());
        rig.connect();
        let sent = rig.send_all();
        let events: Vec<_> =
            sent.iter().filter(|(t, _)| t == "events").map(|(_, s)| s.as_str()).collect();
        assert_eq!(events, ["2", "3", "4", "5"]);
        assert_eq!(rig.sut.counters().events_resent, 2);
        rig.ack(1..=5);
        assert!(rig.sut.queue().is_empty());
        // and the file agrees
        drop(rig.sut);
        assert!(EventQueue::open(&rig.path, 100).unwrap().is_empty());
    }

    #[test]
    fn a_restart_resends_what_the_file_holds() {
        let mut rig = Rig::new();
        rig.sut.step(event(0));
        rig.sut.step(event(1));
        drop(rig.sut);
        let q = EventQueue::open(&rig.path, 100).unwrap();
        rig.sut = Forwarder::new(Topics::new("fdi", "m1"), vec![], q);
        rig.connect();
        let sent = rig.send_all();
        assert_eq!(&sent[1..], [pair("events", "1"), pair("events", "2")]);
    }

    #[test]
    fn no_more_than_the_window_is_outstanding() {
        let mut rig = Rig::new();
        rig.connect();
        for n in 0..(WINDOW as i32 + 10) {
            rig.sut.step(event(n));
        }
        let sent = rig.send_all();
        assert_eq!(sent.len(), WINDOW, "online + WINDOW - 1 events");
        rig.ack([1, 2, 3]);
        assert_eq!(rig.send_all().len(), 3);
    }

    #[test]
    fn shutdown_says_offline_and_disconnects_once_acknowledged() {
        let mut rig = Rig::new();
        rig.connect();
        rig.send_all();
        assert_eq!(rig.sut.step(Msg::Shutdown), Flow::Continue);
        let sent = rig.send_all();
        assert_eq!(sent, [pair("status", "offline")]);
        assert!(!*rig.fake.disconnected.borrow());
        assert_eq!(rig.sut.step(Msg::Acked(2)), Flow::Done);
        assert!(*rig.fake.disconnected.borrow());
        // without a session there is nothing to wait for
        let mut rig = Rig::new();
        assert_eq!(rig.sut.step(Msg::Shutdown), Flow::Done);
    }
}
