//! iceoryx2 plumbing shared by every process: service names, node creation,
//! and the publisher/notifier and subscriber/listener pairs, with the one set
//! of quality-of-service settings all processes of an instance must agree on.
//!
//! Every service is `fdi/<instance>/<topic>` (SPEC §1). Each topic is a
//! publish-subscribe service plus an event service of the same name: the
//! publisher notifies after each send, so subscribers block on the event and
//! nobody polls.

use core::fmt;
use core::marker::PhantomData;
use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

/// The default instance name (SPEC §1).
pub const DEFAULT_INSTANCE: &str = "motor0";

/// Samples a subscriber can hold before the publisher discards (real time)
/// or waits (lossless): 1024 frames, 20 s at 20 ms.
///
/// It also bounds a start-up race of iceoryx2: a subscriber is attached to
/// a new publisher only by its next `receive`, and until then a lossless
/// publisher that fills the buffer discards instead of waiting. Listeners
/// are therefore woken when a publisher's notifier is created
/// ([`EVENT_PUBLISHER_CREATED`]), and every loop receives on each wake-up.
pub const SUBSCRIBER_BUFFER: usize = 1024;

/// How long a lossless publisher waits for a full subscriber before it
/// gives up on it (a dead or stuck subscriber): 3 s.
pub const LOSSLESS_GIVE_UP: Duration = Duration::from_secs(3);

/// The subscribers a lossless publisher gave up waiting for (the last 16).
#[derive(Debug, Default)]
struct GaveUp {
    ids: [u128; 16],
    next: usize,
}

impl GaveUp {
    fn contains(&self, id: u128) -> bool {
        id != 0 && self.ids.contains(&id)
    }

    fn insert(&mut self, id: u128) {
        self.ids[self.next % self.ids.len()] = id;
        self.next += 1;
    }
}

/// Event id sent when a publisher's notifier is created: subscribers wake
/// and attach before data flows.
pub const EVENT_PUBLISHER_CREATED: usize = 1;

/// A topic of an instance together with the type of its payload: the
/// service `fdi/<instance>/<name>` carries `T` and nothing else, so a
/// subscriber of the wrong type does not compile (iceoryx2's own typed
/// services, by name). The topics are the constants of [`topic`].
pub struct Topic<T> {
    name: &'static str,
    _payload: PhantomData<fn() -> T>,
}

impl<T> Topic<T> {
    const fn new(name: &'static str) -> Self {
        Self { name, _payload: PhantomData }
    }

    /// The last path element of the service name.
    pub const fn as_str(self) -> &'static str {
        self.name
    }
}

impl<T> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Topic<T> {}

impl<T> PartialEq for Topic<T> {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
    }
}

impl<T> Eq for Topic<T> {}

impl<T> fmt::Debug for Topic<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Topic<{}>({})", core::any::type_name::<T>(), self.name)
    }
}

/// The topics of one instance, each with its payload type.
pub mod topic {
    use super::Topic;
    use crate::messages::{Diagnosis, Estimate, Frame, LinkHealth, Stats, Truth};

    /// Valid frames from acquisition.
    pub const FRAMES: Topic<Frame> = Topic::new("frames");
    /// Estimates from the estimator.
    pub const ESTIMATES: Topic<Estimate> = Topic::new("estimates");
    /// Diagnoses from the classifier.
    pub const DIAGNOSIS: Topic<Diagnosis> = Topic::new("diagnosis");
    /// Link health from acquisition.
    pub const LINK: Topic<LinkHealth> = Topic::new("link");
    /// Ground truth from board-sim.
    pub const TRUTH: Topic<Truth> = Topic::new("truth");
    /// The instance's once-a-second summary from the classifier: what
    /// `fdi top` and the launcher read.
    pub const STATS: Topic<Stats> = Topic::new("stats");
}

/// `fdi/<instance>/<topic>`.
pub fn service_name<T>(instance: &str, topic: Topic<T>) -> String {
    format!("fdi/{instance}/{}", topic.as_str())
}

/// Checks an instance name: 1–64 characters of `A–Z a–z 0–9 _ -`.
pub fn validate_instance(instance: &str) -> Result<(), IpcError> {
    let ok = !instance.is_empty()
        && instance.len() <= 64
        && instance.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(IpcError::new(format!(
            "instance name {instance:?} must be 1–64 characters of A–Z, a–z, 0–9, '_' or '-'"
        )))
    }
}

/// How a publisher treats a subscriber whose buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Delivery {
    /// Discard the sample for that subscriber and go on: the publisher never
    /// blocks on a slow or dead subscriber; the loss shows as a sequence gap.
    #[default]
    RealTime,
    /// Wait until the subscriber has room (back-pressure): nothing is lost.
    /// For `--fast` runs.
    Lossless,
}

/// An iceoryx2 failure, with what was being done.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcError(String);

impl IpcError {
    fn new(msg: String) -> Self {
        Self(msg)
    }
}

impl fmt::Display for IpcError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for IpcError {}

fn err(what: &str, name: &str, e: impl fmt::Debug) -> IpcError {
    IpcError::new(format!(
        "iceoryx2: {what} '{name}' failed ({e:?}); check that {} and /dev/shm are writable for this user (fdi check) and that every process runs the same build",
        root().display()
    ))
}

/// iceoryx2's root directory for every FDI process: `/dev/shm/fdi.iceoryx2/`
/// (iceoryx2's own default is `/tmp/iceoryx2/`).
///
/// Why not `/tmp`: a systemd unit with `PrivateTmp=yes` has a `/tmp` of its
/// own, so the three units of an instance would never meet there, and
/// systemd-tmpfiles deletes files in `/tmp` untouched for 10 days, which
/// would take the service files of an instance that has run for months.
/// `/dev/shm` is one tmpfs for every process on the machine, writable under
/// `ProtectSystem=strict`, never aged, and where iceoryx2 keeps its
/// segments anyway.
pub const DEFAULT_ROOT: &str = "/dev/shm/fdi.iceoryx2/";

/// The environment variable that moves the root (tests, unusual set-ups):
/// an absolute directory. Every process of an instance must see the same.
pub const ROOT_ENV: &str = "FDI_IPC_ROOT";

/// The root in use: `$FDI_IPC_ROOT` if set (with a trailing `/`), else [`DEFAULT_ROOT`].
pub fn root() -> std::path::PathBuf {
    match std::env::var_os(ROOT_ENV).filter(|v| !v.is_empty()) {
        Some(v) => {
            let mut s = v.to_string_lossy().into_owned();
            if !s.ends_with('/') {
                s.push('/');
            }
            s.into()
        }
        None => DEFAULT_ROOT.into(),
    }
}

/// iceoryx2's built-in defaults with the root moved to [`root`].
pub fn config() -> Result<Config, IpcError> {
    let root = root();
    let text = root.to_string_lossy();
    if !root.is_absolute() {
        return Err(IpcError::new(format!(
            "{ROOT_ENV}={text} is not an absolute directory; unset it or give one"
        )));
    }
    let path = iceoryx2::prelude::Path::new(text.as_bytes())
        .map_err(|e| IpcError::new(format!("{ROOT_ENV}={text} is not a usable path ({e:?})")))?;
    let mut config = Config::default();
    config.global.set_root_path(&path);
    Ok(config)
}

/// A node named `name` with iceoryx2's built-in defaults but the root of
/// [`root`] (no config file is looked up, so none is warned about) and
/// iceoryx2's own signal handling off: [`crate::shutdown`] handles SIGINT /
/// SIGTERM.
///
/// iceoryx2's own log is set to errors only (it warns about a missing
/// config file on some paths that ignore the config given here);
/// `IOX2_LOG_LEVEL` (trace, debug, info, warn, error, fatal) overrides.
pub fn node(name: &str) -> Result<Node<ipc::Service>, IpcError> {
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error);
    let node_name: NodeName = name.try_into().map_err(|e| err("node name", name, e))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&config()?)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err("create node", name, e))
}

fn names<T>(instance: &str, topic: Topic<T>) -> Result<(String, ServiceName), IpcError> {
    validate_instance(instance)?;
    let name = service_name(instance, topic);
    let service: ServiceName =
        name.as_str().try_into().map_err(|e| err("service name", &name, e))?;
    Ok((name, service))
}

fn event_service(
    node: &Node<ipc::Service>,
    name: &str,
    service: &ServiceName,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, IpcError> {
    node.service_builder(service)
        .event()
        .max_listeners(8)
        .max_notifiers(4)
        .notifier_created_event(EventId::new(EVENT_PUBLISHER_CREATED))
        // Ids 0 (a sample) and EVENT_PUBLISHER_CREATED only: a listener's
        // drain then clears 2 counters, not iceoryx2's default 256.
        .event_id_max_value(EVENT_PUBLISHER_CREATED)
        .open_or_create()
        .map_err(|e| err("open event service", name, e))
}

fn pubsub_service<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    service: &ServiceName,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    IpcError,
> {
    node.service_builder(service)
        .publish_subscribe::<T>()
        .enable_safe_overflow(false)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .history_size(0)
        .max_subscribers(8)
        .max_publishers(2)
        .open_or_create()
        .map_err(|e| err("open publish-subscribe service", name, e))
}

/// The sending end of a topic: publish, then wake the listeners.
#[derive(Debug)]
pub struct Outlet<T: core::fmt::Debug + ZeroCopySend + 'static> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    name: String,
}

impl<T: core::fmt::Debug + ZeroCopySend + 'static> Outlet<T> {
    /// Opens (or creates) `fdi/<instance>/<topic>` for sending.
    pub fn open(
        node: &Node<ipc::Service>,
        instance: &str,
        topic: Topic<T>,
        delivery: Delivery,
    ) -> Result<Self, IpcError> {
        let (name, service) = names(instance, topic)?;
        let strategy = match delivery {
            Delivery::RealTime => BackpressureStrategy::DiscardData,
            Delivery::Lossless => BackpressureStrategy::RetryUntilDelivered,
        };
        let factory = pubsub_service::<T>(node, &name, &service)?;
        let mut builder =
            factory.publisher_builder().backpressure_strategy(strategy).max_loaned_samples(2);
        if delivery == Delivery::Lossless {
            // Wait for a full subscriber, but not past a shutdown request,
            // and not for a subscriber that has taken nothing for
            // LOSSLESS_GIVE_UP: a killed process's subscriber stays "full"
            // until iceoryx2 cleans up its dead node, and a fast run must
            // not hang on it.
            // A subscriber given up on once (full for LOSSLESS_GIVE_UP) is not
            // waited for again when it is full: a dead one (kill -9) stays full
            // until iceoryx2 removes its node, and must cost one wait, not one
            // per sample. A live one that drains gets every sample it has room
            // for: the handler only runs while its buffer is full.
            let gave_up = std::sync::Arc::new(std::sync::Mutex::new(GaveUp::default()));
            builder =
                builder.set_backpressure_handler(move |i: &iceoryx2::port::BackpressureInfo| {
                    let mut g = gave_up.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                    if crate::shutdown::requested() || g.contains(i.receiver_port_id) {
                        iceoryx2::port::BackpressureAction::DiscardData
                    } else if i.elapsed_time >= LOSSLESS_GIVE_UP {
                        g.insert(i.receiver_port_id);
                        iceoryx2::port::BackpressureAction::DiscardData
                    } else {
                        iceoryx2::port::BackpressureAction::Retry
                    }
                });
        }
        let publisher = builder.create().map_err(|e| err("create publisher", &name, e))?;
        let notifier = event_service(node, &name, &service)?
            .notifier_builder()
            .create()
            .map_err(|e| err("create notifier", &name, e))?;
        Ok(Self { publisher, notifier, factory, name })
    }

    /// Subscribers registered on the service now.
    pub fn subscribers(&self) -> usize {
        self.factory.dynamic_config().number_of_subscribers()
    }

    /// For a lossless run: waits until at least `n` subscribers exist, then
    /// `grace` more for them to attach (they are woken by this publisher's
    /// creation, see [`SUBSCRIBER_BUFFER`]). Returns early on shutdown;
    /// returns false if `timeout` passed first.
    pub fn wait_for_subscribers(&self, n: usize, grace: Duration, timeout: Duration) -> bool {
        let deadline = crate::monotonic_ns() + timeout.as_nanos() as u64;
        while self.subscribers() < n {
            if crate::shutdown::requested() || crate::monotonic_ns() > deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // Wake them (again) and give them time to attach.
        let _ = self.notifier.notify_with_custom_event_id(EventId::new(EVENT_PUBLISHER_CREATED));
        std::thread::sleep(grace);
        true
    }

    /// Writes `value` into a loaned sample, sends it and notifies. Returns
    /// how many subscribers received it.
    pub fn send(&self, value: T) -> Result<usize, IpcError> {
        let sample = self.publisher.loan_uninit().map_err(|e| err("loan on", &self.name, e))?;
        let sample = sample.write_payload(value);
        let delivered = sample.send().map_err(|e| err("send on", &self.name, e))?;
        self.notifier.notify().map_err(|e| err("notify on", &self.name, e))?;
        Ok(delivered)
    }

    /// The service name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

/// The instances that have `topic` on this machine (under [`root`]): the
/// `<instance>` of every publish-subscribe service `fdi/<instance>/<topic>`,
/// sorted. `fdi top` finds the running instances with [`topic::STATS`].
pub fn instances_with<T>(topic: Topic<T>) -> Result<Vec<String>, IpcError> {
    use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;
    let config = config()?;
    let mut found = Vec::new();
    <ipc::Service as iceoryx2::service::Service>::list(&config, |s| {
        if matches!(s.static_details.messaging_pattern(), MessagingPattern::PublishSubscribe(_))
            && let Some(rest) = s.static_details.name().as_str().strip_prefix("fdi/")
            && let Some((instance, t)) = rest.rsplit_once('/')
            && t == topic.as_str()
            && validate_instance(instance).is_ok()
        {
            found.push(instance.to_owned());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("list services under", &root().display().to_string(), e))?;
    found.sort();
    found.dedup();
    Ok(found)
}

/// The receiving end of a topic: a subscriber and the listener to block on.
#[derive(Debug)]
pub struct Inlet<T: core::fmt::Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    name: String,
}

impl<T: core::fmt::Debug + ZeroCopySend + 'static> Inlet<T> {
    /// Opens (or creates) `fdi/<instance>/<topic>` for receiving.
    pub fn open(
        node: &Node<ipc::Service>,
        instance: &str,
        topic: Topic<T>,
    ) -> Result<Self, IpcError> {
        let (name, service) = names(instance, topic)?;
        Self::attach_to(node, name, &service)
    }

    /// Opens `fdi/<instance>/<topic>` for receiving only if it exists: an
    /// observer (`fdi top`) never creates the service of an instance that
    /// is gone.
    pub fn open_existing(
        node: &Node<ipc::Service>,
        instance: &str,
        topic: Topic<T>,
    ) -> Result<Self, IpcError> {
        let (name, service) = names(instance, topic)?;
        let exists = ipc::Service::does_exist(
            &service,
            &config()?,
            iceoryx2::prelude::MessagingPattern::PublishSubscribe,
        )
        .map_err(|e| err("look up", &name, e))?;
        if !exists {
            return Err(IpcError::new(format!(
                "{name} does not exist (the instance is not running)"
            )));
        }
        Self::attach_to(node, name, &service)
    }

    fn attach_to(
        node: &Node<ipc::Service>,
        name: String,
        service: &ServiceName,
    ) -> Result<Self, IpcError> {
        // The listener first: a sample published before it exists would
        // wait in the buffer with nobody woken for it.
        let listener = event_service(node, &name, service)?
            .listener_builder()
            .create()
            .map_err(|e| err("create listener", &name, e))?;
        let subscriber = pubsub_service::<T>(node, &name, service)?
            .subscriber_builder()
            .buffer_size(SUBSCRIBER_BUFFER)
            .create()
            .map_err(|e| err("create subscriber", &name, e))?;
        Ok(Self { subscriber, listener, name })
    }

    /// The listener, to wait on (`runtime::wait::Wait`, or a WaitSet).
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Takes the next sample, if any.
    pub fn receive(&self) -> Result<Option<Sample<ipc::Service, T, ()>>, IpcError> {
        self.subscriber.receive().map_err(|e| err("receive on", &self.name, e))
    }

    /// Consumes pending event notifications without blocking.
    pub fn drain_events(&self) -> Result<(), IpcError> {
        self.listener.try_wait(|_| {}).map_err(|e| err("read events on", &self.name, e))?;
        Ok(())
    }

    /// Attaches to publishers that appeared since the last call (a
    /// `receive` does it too) without taking a sample. Returns whether
    /// samples are waiting.
    pub fn attach(&self) -> Result<bool, IpcError> {
        self.subscriber.has_samples().map_err(|e| err("attach on", &self.name, e))
    }

    /// Blocks until a notification arrives or `timeout` passes, then
    /// consumes all pending ones. Returns whether one arrived.
    ///
    /// A wake-up without a notification (a signal, a spurious wake) goes
    /// back to waiting for the rest of `timeout`.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        let deadline = crate::monotonic_ns() + timeout.as_nanos() as u64;
        let mut got = false;
        loop {
            let left = deadline.saturating_sub(crate::monotonic_ns());
            if left < 1_000 {
                // A zero timeout would block for good (SO_RCVTIMEO 0): look only.
                self.listener
                    .try_wait(|_| got = true)
                    .map_err(|e| err("wait on", &self.name, e))?;
                break;
            }
            match self.listener.timed_wait(|_| got = true, Duration::from_nanos(left)) {
                Ok(_) => {}
                // A signal (SIGINT, SIGCHLD …) ends the wait early: not a failure.
                Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(err("wait on", &self.name, e)),
            }
            if got || crate::shutdown::requested() {
                break;
            }
        }
        if got {
            self.drain_events()?;
        }
        self.attach()?;
        Ok(got)
    }

    /// The service name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Frame;

    #[test]
    fn rejects_bad_instance_names() {
        assert!(validate_instance("motor0").is_ok());
        assert!(validate_instance("").is_err());
        assert!(validate_instance("a/b").is_err());
    }

    #[test]
    fn outlet_wakes_inlet_and_delivers_in_order() {
        let instance = format!("unit-ipc-{}", std::process::id());
        let node = node("ipc-test").unwrap();
        let inlet = Inlet::<Frame>::open(&node, &instance, topic::FRAMES).unwrap();
        let outlet =
            Outlet::<Frame>::open(&node, &instance, topic::FRAMES, Delivery::Lossless).unwrap();
        for seq in 0..10 {
            let delivered = outlet.send(Frame { seq, ..Frame::default() }).unwrap();
            assert_eq!(delivered, 1);
        }
        assert!(inlet.wait(Duration::from_secs(5)).unwrap());
        let mut got = Vec::new();
        while let Some(s) = inlet.receive().unwrap() {
            got.push(s.seq);
        }
        assert_eq!(got, (0..10).collect::<Vec<_>>());
        assert_eq!(outlet.name(), format!("fdi/{instance}/frames"));
    }
}

#[cfg(test)]
mod lossless_tests {
    use super::*;
    use crate::messages::Truth;

    #[test]
    fn lossless_outlet_waits_for_a_slow_inlet() {
        let instance = format!("unit-lossless-{}", std::process::id());
        let node = node("ipc-lossless").unwrap();
        let inlet = Inlet::<Truth>::open(&node, &instance, topic::TRUTH).unwrap();
        let inst = instance.clone();
        let sender = std::thread::spawn(move || {
            let node = super::node("ipc-lossless-tx").unwrap();
            let outlet =
                Outlet::<Truth>::open(&node, &inst, topic::TRUTH, Delivery::Lossless).unwrap();
            // The lossless start-up protocol: subscribers first, time to attach.
            assert!(outlet.wait_for_subscribers(
                1,
                Duration::from_millis(100),
                Duration::from_secs(10)
            ));
            for seq in 0..3000 {
                outlet.send(Truth { seq, ..Truth::default() }).unwrap();
            }
        });
        // Woken by the publisher's creation, and attached by the wait.
        assert!(inlet.wait(Duration::from_secs(10)).unwrap());
        let mut got = Vec::new();
        while got.len() < 3000 {
            std::thread::sleep(Duration::from_millis(5));
            while let Some(s) = inlet.receive().unwrap() {
                got.push(s.seq);
            }
            if sender.is_finished() && inlet.receive().unwrap().is_none() {
                break;
            }
        }
        sender.join().unwrap();
        while let Some(s) = inlet.receive().unwrap() {
            got.push(s.seq);
        }
        assert_eq!(got, (0..3000).collect::<Vec<_>>());
    }
}
