//! The SIL transport over iceoryx2: per-run isolation, the three services
//! `eigenorbit/<instance>/{sensors,command,telemetry}` with companion event services for blocking
//! waits, the plant's and the target's endpoints, wait strategies, and stale-resource cleanup.
//!
//! # Isolation
//! Every run has an [`Instance`] name. It appears in the service names *and* in the iceoryx2
//! config prefix (`eo_<instance>.`), so two runs never see each other's services, nodes or shared
//! memory, and the files of one run can be found (and checked gone) by their prefix. The prefix
//! ends in `.`, which an instance name cannot contain, so no instance's prefix is the beginning
//! of another's: with `eo_<instance>_` the files of `x_y` began with the prefix of `x`, and
//! `sim cleanup --instance x` removed those of a live run `x_y`.
//!
//! # Waiting
//! A subscriber is not waitable, so every data service has an event service of the same name:
//! the sender notifies after each sample and the receiver waits on its listener. [`Wait::Block`]
//! (the default) sleeps in the kernel and degrades gracefully when the 2 cores are busy;
//! [`Wait::Spin`] busy-polls (fastest with free cores, collapses to scheduler quanta without);
//! [`Wait::Hybrid`] spins for a while, then blocks.

use std::time::{Duration, Instant};

use eigenorbit_firmware::wire::{Command, SensorFrame, Telemetry};
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::payload::Wire;
use crate::process;

/// Errors of the transport. iceoryx2's own error types are kept as text: they differ per call.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TransportError {
    /// An instance name that cannot be used in service and file names.
    #[error("invalid instance name `{0}`: use 1–48 characters of A–Z a–z 0–9 _ -")]
    BadInstance(String),
    /// A wait-strategy name that is not `block`, `spin` or `hybrid[:µs]`.
    #[error("invalid wait strategy `{0}`: use block, spin or hybrid[:MICROSECONDS]")]
    BadWait(String),
    /// An iceoryx2 call failed; `what` names the step.
    #[error("iceoryx2 {what}: {message}")]
    Ipc {
        /// Which step failed.
        what: &'static str,
        /// iceoryx2's error, as text.
        message: String,
    },
    /// The peer did not show up in time.
    #[error("peer did not connect within {0:?}")]
    ConnectTimeout(Duration),
    /// Another live process already plays this role in the instance (a second plant or
    /// target, or a second run on a name in use).
    #[error(
        "instance `{instance}` is in use: {who} is running (pid {pid}); pick another --instance"
    )]
    InUse {
        /// The instance.
        instance: String,
        /// The live node's name (`eigenorbit-plant`, `eigenorbit-target`, …).
        who: String,
        /// Its process id (0 if unknown).
        pid: u32,
    },
    /// SIGTERM, SIGINT or SIGHUP was received (`crate::process`).
    #[error("terminated by {}", process::termination_requested().map_or("a signal", process::signal_name))]
    Terminated,
}

type Result<T> = std::result::Result<T, TransportError>;

fn ipc<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError::Ipc {
        what,
        message: format!("{e:?}"),
    }
}

/// A validated run-instance name.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Instance(String);

impl Instance {
    /// Checks a name: 1–48 characters of `[A-Za-z0-9_-]`.
    pub fn new(name: &str) -> Result<Self> {
        let ok = !name.is_empty()
            && name.len() <= 48
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(name.to_string()))
        } else {
            Err(TransportError::BadInstance(name.to_string()))
        }
    }

    /// A fresh name unique on this machine: `<stem>-<pid>-<nanoseconds>`.
    pub fn unique(stem: &str) -> Self {
        let ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() % 1_000_000_000_000)
            .unwrap_or(0);
        let stem: String = stem
            .chars()
            .filter(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
            .take(16)
            .collect();
        Self(format!("{stem}-{}-{ns}", std::process::id()))
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The iceoryx2 file prefix of this instance (in `/dev/shm` and the iceoryx2 root).
    pub fn prefix(&self) -> String {
        format!("eo_{}.", self.0)
    }

    /// The iceoryx2 configuration of this instance: compiled-in defaults (no config files are
    /// read, so runs are reproducible) with the instance prefix.
    pub fn config(&self) -> Result<Config> {
        let mut cfg = Config::default();
        cfg.global.prefix =
            FileName::new(self.prefix().as_bytes()).map_err(ipc("config prefix"))?;
        Ok(cfg)
    }

    fn service(&self, leaf: &str) -> Result<ServiceName> {
        ServiceName::new(&format!("eigenorbit/{}/{leaf}", self.0)).map_err(ipc("service name"))
    }
}

impl std::fmt::Display for Instance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// How a receiver waits for the next sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Wait {
    /// Block on the event listener (kernel wake-up, ≈ 25 µs per hop here).
    #[default]
    Block,
    /// Busy-poll the subscriber. Only with free cores.
    Spin,
    /// Busy-poll for the given time, then block.
    Hybrid(Duration),
}

impl std::str::FromStr for Wait {
    type Err = TransportError;
    fn from_str(s: &str) -> Result<Self> {
        let bad = || TransportError::BadWait(s.to_string());
        match s {
            "block" => Ok(Wait::Block),
            "spin" => Ok(Wait::Spin),
            "hybrid" => Ok(Wait::Hybrid(Duration::from_micros(50))),
            _ => {
                let us = s.strip_prefix("hybrid:").ok_or_else(bad)?;
                let us: u64 = us.parse().map_err(|_| bad())?;
                Ok(Wait::Hybrid(Duration::from_micros(us)))
            }
        }
    }
}

impl std::fmt::Display for Wait {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Wait::Block => f.write_str("block"),
            Wait::Spin => f.write_str("spin"),
            Wait::Hybrid(d) => write!(f, "hybrid:{}", d.as_micros()),
        }
    }
}

/// A receiving half: subscriber plus the listener of its companion event service.
#[derive(Debug)]
pub struct Rx<T: Copy + std::fmt::Debug + 'static>
where
    Wire<T>: ZeroCopySend,
{
    sub: Subscriber<ipc::Service, Wire<T>, ()>,
    listener: Option<Listener<ipc::Service>>,
    wait: Wait,
}

impl<T: Copy + std::fmt::Debug + 'static> Rx<T>
where
    Wire<T>: ZeroCopySend,
{
    /// The next sample if one is there, without waiting.
    pub fn try_recv(&self) -> Result<Option<T>> {
        Ok(self.sub.receive().map_err(ipc("receive"))?.map(|s| s.0))
    }

    /// The newest sample there is, dropping older ones, without waiting.
    pub fn latest(&self) -> Result<Option<T>> {
        let mut last = None;
        while let Some(v) = self.try_recv()? {
            last = Some(v);
        }
        Ok(last)
    }

    /// Waits up to `timeout` for a sample or for `other` (a file descriptor, e.g. a socket) to
    /// become readable, whichever comes first, in one `ppoll` on both: the receiver's listener
    /// and `other`. Returns whether `other` is readable; samples are taken with
    /// [`Rx::try_recv`]. Without a listener ([`Wait::Spin`]) it polls `other` alone for at most
    /// 100 µs at a time, so samples are seen at least that often.
    pub fn wait_or_readable(
        &self,
        other: std::os::fd::BorrowedFd<'_>,
        timeout: Duration,
    ) -> Result<bool> {
        use std::os::fd::AsRawFd;
        if self.sub.has_samples().map_err(ipc("has samples"))? {
            return Ok(poll_fds(&mut [(other.as_raw_fd(), false)], Duration::ZERO)?[0]);
        }
        let Some(l) = &self.listener else {
            let t = timeout.min(Duration::from_micros(100));
            return Ok(poll_fds(&mut [(other.as_raw_fd(), false)], t)?[0]);
        };
        let mut fds = [(listener_fd(l), false), (other.as_raw_fd(), false)];
        let r = poll_fds(&mut fds, timeout)?;
        if r[0] {
            // Consume the wake-ups, so the listener is not readable again for the same samples.
            l.try_wait(|_| {}).map_err(ipc("listener try_wait"))?;
        }
        Ok(r[1])
    }

    /// Waits up to `timeout` for a sample (check first, then wait, so stale or merged
    /// wake-ups only cost one more loop).
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<T>> {
        let t0 = Instant::now();
        let spin_for = match self.wait {
            Wait::Spin => timeout,
            Wait::Hybrid(d) => d.min(timeout),
            Wait::Block => Duration::ZERO,
        };
        if !spin_for.is_zero() {
            let mut i = 0u32;
            loop {
                if let Some(v) = self.try_recv()? {
                    return Ok(Some(v));
                }
                i = i.wrapping_add(1);
                if i.is_multiple_of(64) && t0.elapsed() >= spin_for {
                    break;
                }
                std::hint::spin_loop();
            }
        }
        loop {
            if let Some(v) = self.try_recv()? {
                return Ok(Some(v));
            }
            let left = timeout.saturating_sub(t0.elapsed());
            if left.is_zero() {
                return Ok(None);
            }
            match &self.listener {
                Some(l) => listener_wait(l, left)?,
                None => std::thread::sleep(left.min(Duration::from_micros(200))),
            }
        }
    }
}

/// Waits up to `timeout` for a wake-up of `l`, in `ppoll(2)` on its descriptor, and consumes
/// the wake-ups that came.
///
/// Not iceoryx2's `timed_wait`: that one waits with `SO_RCVTIMEO`, which the kernel counts in
/// scheduler ticks (4 ms here), so a wait of 200 µs took 8 ms (median of 50; `ppoll` 0.1 ms
/// above the asked time). In a real-time run each tick whose command came after its window
/// cost two of them: the plant of a real-time PIL run ticked every 2–5 ms at a 1 kHz rate and
/// fell behind by 23 s in 20 s. A zero `SO_RCVTIMEO` besides meant no timeout at all (a wait
/// below 1 µs blocked a plant for good); a zero `ppoll` returns at once. A signal that cuts the
/// wait short ends it (the caller loops), unless it asked to terminate (`crate::process`).
fn listener_wait(l: &Listener<ipc::Service>, timeout: Duration) -> Result<()> {
    if poll_fds(&mut [(listener_fd(l), false)], timeout)?[0] {
        l.try_wait(|_| {}).map_err(ipc("listener try_wait"))?;
    }
    Ok(())
}

/// The descriptor a listener's wake-ups arrive on, to be polled.
fn listener_fd(l: &Listener<ipc::Service>) -> std::os::fd::RawFd {
    // SAFETY: the listener's descriptor is valid while the listener lives (the callers borrow
    // it for the poll); it is only polled, never closed or read through this number.
    #[allow(unsafe_code)]
    unsafe {
        l.file_descriptor().native_handle()
    }
}

/// `ppoll(2)` on `fds` for reading, up to `timeout`; which of them are readable (an
/// interrupted wait: none).
fn poll_fds<const K: usize>(
    fds: &mut [(std::os::fd::RawFd, bool); K],
    timeout: Duration,
) -> Result<[bool; K]> {
    let mut p = fds.map(|(fd, _)| libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    });
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
    };
    // SAFETY: `p` is a valid array of K pollfd structs and `ts` a valid timespec, both live for
    // the call; no signal mask is passed.
    #[allow(unsafe_code)]
    let rc = unsafe { libc::ppoll(p.as_mut_ptr(), K as libc::nfds_t, &ts, std::ptr::null()) };
    if rc < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() == std::io::ErrorKind::Interrupted {
            terminating()?;
            return Ok([false; K]);
        }
        return Err(TransportError::Ipc {
            what: "ppoll",
            message: e.to_string(),
        });
    }
    let ready = |r: i16| r & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) != 0;
    Ok(p.map(|x| ready(x.revents)))
}

/// A sending half: publisher plus (optionally) the notifier of its companion event service.
#[derive(Debug)]
pub struct Tx<T: Copy + std::fmt::Debug + 'static>
where
    Wire<T>: ZeroCopySend,
{
    publisher: Publisher<ipc::Service, Wire<T>, ()>,
    notifier: Option<Notifier<ipc::Service>>,
    wait: Wait,
}

impl<T: Copy + std::fmt::Debug + 'static> Tx<T>
where
    Wire<T>: ZeroCopySend,
{
    /// Sends one sample (and wakes a blocked receiver). Returns how many subscribers it reached.
    pub fn send(&self, v: T) -> Result<usize> {
        let n = self.publisher.send_copy(Wire(v)).map_err(ipc("send"))?;
        // A pure spinner never blocks, so it needs no wake-up; block and hybrid do.
        if self.wait != Wait::Spin
            && let Some(nt) = &self.notifier
        {
            nt.notify().map_err(ipc("notify"))?;
        }
        Ok(n)
    }
}

const BUFFER: usize = 4;

/// The publish-subscribe service of one message type.
type Factory<T> = PubSubFactory<ipc::Service, Wire<T>, ()>;

fn pubsub<T: Copy + std::fmt::Debug + 'static>(
    node: &Node<ipc::Service>,
    name: &ServiceName,
) -> Result<PubSubFactory<ipc::Service, Wire<T>, ()>>
where
    Wire<T>: ZeroCopySend,
{
    node.service_builder(name)
        .publish_subscribe::<Wire<T>>()
        .subscriber_max_buffer_size(BUFFER)
        .history_size(0)
        .max_publishers(2)
        .max_subscribers(4)
        .open_or_create()
        .map_err(ipc("open pubsub service"))
}

fn make_rx<T: Copy + std::fmt::Debug + 'static>(
    node: &Node<ipc::Service>,
    name: &ServiceName,
    wait: Wait,
    with_event: bool,
) -> Result<(Rx<T>, Factory<T>)>
where
    Wire<T>: ZeroCopySend,
{
    let ps = pubsub::<T>(node, name)?;
    let sub = ps
        .subscriber_builder()
        .buffer_size(BUFFER)
        .create()
        .map_err(ipc("create subscriber"))?;
    let listener = if with_event {
        let ev = node
            .service_builder(name)
            .event()
            .open_or_create()
            .map_err(ipc("open event service"))?;
        Some(
            ev.listener_builder()
                .create()
                .map_err(ipc("create listener"))?,
        )
    } else {
        None
    };
    Ok((
        Rx {
            sub,
            listener,
            wait,
        },
        ps,
    ))
}

fn make_tx<T: Copy + std::fmt::Debug + 'static>(
    node: &Node<ipc::Service>,
    name: &ServiceName,
    wait: Wait,
    with_event: bool,
) -> Result<(Tx<T>, Factory<T>)>
where
    Wire<T>: ZeroCopySend,
{
    let ps = pubsub::<T>(node, name)?;
    let publisher = ps
        .publisher_builder()
        .create()
        .map_err(ipc("create publisher"))?;
    let notifier = if with_event {
        let ev = node
            .service_builder(name)
            .event()
            .open_or_create()
            .map_err(ipc("open event service"))?;
        Some(
            ev.notifier_builder()
                .create()
                .map_err(ipc("create notifier"))?,
        )
    } else {
        None
    };
    Ok((
        Tx {
            publisher,
            notifier,
            wait,
        },
        ps,
    ))
}

/// A live node of an instance: its name and process id.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LiveNode {
    /// The node's name (`eigenorbit-plant`, `eigenorbit-target`, a flash client's, …).
    pub name: String,
    /// Its process id (0 if iceoryx2 cannot tell).
    pub pid: u32,
    /// Its unique id.
    pub id: u128,
    /// When it was created (from its id; zero if iceoryx2 cannot tell).
    pub created: Duration,
}

/// The nodes of `instance` whose processes are alive.
pub fn live_nodes(instance: &Instance) -> Result<Vec<LiveNode>> {
    let cfg = instance.config()?;
    let mut out = Vec::new();
    Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Alive(view) = state {
            out.push(LiveNode {
                name: view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_string())
                    .unwrap_or_default(),
                pid: view
                    .id()
                    .pid::<ipc::Service>()
                    .ok()
                    .and_then(|p| u32::try_from(p.value()).ok())
                    .unwrap_or(0),
                id: view.id().value(),
                created: view
                    .id()
                    .creation_time::<ipc::Service>()
                    .map(|t| t.as_duration())
                    .unwrap_or_default(),
            });
        }
        CallbackProgression::Continue
    })
    .map_err(ipc("list nodes"))?;
    Ok(out)
}

/// Refuses `instance` when a live node of the same `name` exists (a second plant or target
/// would answer the first one's frames or publish frames of its own).
pub fn ensure_free(instance: &Instance, name: &str) -> Result<()> {
    ensure_first(instance, name, None)
}

/// [`ensure_free`] after this process created its own node `own`: refuses when another live
/// node of that name is older (or as old with a smaller id). Two processes that start together
/// both pass the check before their nodes exist; after, each sees the other, and only the
/// younger steps back.
fn ensure_first(instance: &Instance, name: &str, own: Option<&UniqueNodeId>) -> Result<()> {
    let me = own.map(|id| {
        let created = id
            .creation_time::<ipc::Service>()
            .map(|t| t.as_duration())
            .unwrap_or_default();
        (created, id.value())
    });
    let older = live_nodes(instance)?.into_iter().find(|n| {
        n.name == name
            && match me {
                None => true,
                Some((_, id)) if n.id == id => false,
                Some(m) => (n.created, n.id) < m,
            }
    });
    match older {
        Some(n) => Err(TransportError::InUse {
            instance: instance.as_str().to_string(),
            who: n.name,
            pid: n.pid,
        }),
        None => Ok(()),
    }
}

/// The node name of the plant process.
pub const PLANT_NODE: &str = "eigenorbit-plant";
/// The node name of the target process.
pub const TARGET_NODE: &str = "eigenorbit-target";

fn make_node(instance: &Instance, name: &str) -> Result<(Config, Node<ipc::Service>)> {
    ensure_free(instance, name)?;
    let cfg = instance.config()?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(name).map_err(ipc("node name"))?)
        .config(&cfg)
        // Signals are the process's (`crate::process`), not iceoryx2's.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(ipc("create node"))?;
    ensure_first(instance, name, Some(node.id()))?;
    Ok((cfg, node))
}

/// Liveness of the peer's node behind a service's publishers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PeerState {
    /// A publisher exists and its node is alive.
    Alive,
    /// The publishing node died (e.g. SIGKILL) and was not cleaned up yet.
    Dead,
    /// No publisher at all.
    Absent,
    /// A publisher exists but its node's state could not be read this time (iceoryx2 reports an
    /// interrupted or failed look-up of the node's monitor files as an error or as an
    /// undefined or inaccessible node).
    Unknown,
}

impl PeerState {
    /// Whether the peer may still be there: alive, or not known to be gone. Waiting on a slow
    /// peer (lockstep) goes on while this holds; only `Dead` or `Absent` ends it, so a failed
    /// look-up can never turn a stall into a missed tick (the lockstep stall test failed in one
    /// CI run in this way, the run differing from its reference from the tick of the stall).
    pub fn may_be_alive(self) -> bool {
        matches!(self, PeerState::Alive | PeerState::Unknown)
    }
}

fn peer_state<T: Copy + std::fmt::Debug + 'static>(
    cfg: &Config,
    own: &UniqueNodeId,
    ps: &PubSubFactory<ipc::Service, Wire<T>, ()>,
) -> PeerState
where
    Wire<T>: ZeroCopySend,
{
    let mut ids = Vec::new();
    ps.dynamic_config().list_publishers(|p| {
        ids.push(p.node_id);
        CallbackProgression::Continue
    });
    let (mut dead, mut unknown) = (false, false);
    for id in ids.into_iter().filter(|id| id != own) {
        match Node::<ipc::Service>::state_of(cfg, id) {
            Ok(Some(NodeState::Alive(_))) => return PeerState::Alive,
            Ok(Some(NodeState::Dead(_))) => dead = true,
            // Gone between the listing of the publishers and the look-up.
            Ok(None) => {}
            Ok(Some(NodeState::Inaccessible(_) | NodeState::Undefined(_))) | Err(_) => {
                unknown = true
            }
        }
    }
    match (unknown, dead) {
        (true, _) => PeerState::Unknown,
        (false, true) => PeerState::Dead,
        (false, false) => PeerState::Absent,
    }
}

/// The plant's side: publishes sensor frames, receives commands and telemetry.
#[derive(Debug)]
pub struct PlantEndpoint {
    cfg: Config,
    node: Node<ipc::Service>,
    /// Sensor frames out.
    pub sensors: Tx<SensorFrame>,
    /// Commands in.
    pub command: Rx<Command>,
    /// Telemetry in (no event: read after the command of the same tick).
    pub telemetry: Rx<Telemetry>,
    sensors_ps: PubSubFactory<ipc::Service, Wire<SensorFrame>, ()>,
    command_ps: PubSubFactory<ipc::Service, Wire<Command>, ()>,
}

impl PlantEndpoint {
    /// Creates the plant's node and ports of `instance`.
    pub fn new(instance: &Instance, wait: Wait) -> Result<Self> {
        let (cfg, node) = make_node(instance, PLANT_NODE)?;
        let (sensors, sensors_ps) = make_tx(&node, &instance.service("sensors")?, wait, true)?;
        let (command, command_ps) = make_rx(&node, &instance.service("command")?, wait, true)?;
        let (telemetry, _) = make_rx(&node, &instance.service("telemetry")?, wait, false)?;
        Ok(Self {
            cfg,
            node,
            sensors,
            command,
            telemetry,
            sensors_ps,
            command_ps,
        })
    }

    /// Whether a target is connected: it subscribes to frames and publishes commands.
    pub fn target_connected(&self) -> bool {
        // The target creates its frame subscriber and listener before its command publisher,
        // so a command publisher means the whole target side exists.
        self.sensors_ps.dynamic_config().number_of_subscribers() >= 1
            && self.command_ps.dynamic_config().number_of_publishers() >= 1
    }

    /// Waits until a target is connected, checking for termination requests.
    pub fn wait_for_target(&self, timeout: Duration) -> Result<()> {
        let t0 = Instant::now();
        while !self.target_connected() {
            if t0.elapsed() > timeout {
                return Err(TransportError::ConnectTimeout(timeout));
            }
            self.check_termination(Duration::from_millis(1))?;
        }
        Ok(())
    }

    /// Liveness of the target behind the command service.
    pub fn target_state(&self) -> PeerState {
        peer_state(&self.cfg, self.node.id(), &self.command_ps)
    }

    /// Removes the resources of dead nodes of this instance (a SIGKILLed target).
    pub fn cleanup_dead(&self) -> usize {
        self.node.try_cleanup_dead_nodes().cleanups as usize
    }

    /// Sleeps `d` (may be zero) and reports SIGTERM/SIGINT as [`TransportError::Terminated`].
    pub fn check_termination(&self, d: Duration) -> Result<()> {
        node_wait(d)
    }
}

/// `Err(Terminated)` once a termination signal came (`crate::process`).
fn terminating() -> Result<()> {
    match process::termination_requested() {
        Some(_) => Err(TransportError::Terminated),
        None => Ok(()),
    }
}

fn node_wait(d: Duration) -> Result<()> {
    terminating()?;
    if !d.is_zero() {
        std::thread::sleep(d);
    }
    terminating()
}

/// The target's side: receives sensor frames, publishes commands and telemetry.
#[derive(Debug)]
pub struct TargetEndpoint {
    cfg: Config,
    node: Node<ipc::Service>,
    /// Sensor frames in.
    pub sensors: Rx<SensorFrame>,
    /// Commands out.
    pub command: Tx<Command>,
    /// Telemetry out.
    pub telemetry: Tx<Telemetry>,
    sensors_ps: PubSubFactory<ipc::Service, Wire<SensorFrame>, ()>,
}

impl TargetEndpoint {
    /// Creates the target's node and ports of `instance`.
    pub fn new(instance: &Instance, wait: Wait) -> Result<Self> {
        let (cfg, node) = make_node(instance, TARGET_NODE)?;
        let (sensors, sensors_ps) = make_rx(&node, &instance.service("sensors")?, wait, true)?;
        let (command, _) = make_tx(&node, &instance.service("command")?, wait, true)?;
        let (telemetry, _) = make_tx(&node, &instance.service("telemetry")?, wait, false)?;
        Ok(Self {
            cfg,
            node,
            sensors,
            command,
            telemetry,
            sensors_ps,
        })
    }

    /// Liveness of the plant behind the sensor service.
    pub fn plant_state(&self) -> PeerState {
        peer_state(&self.cfg, self.node.id(), &self.sensors_ps)
    }

    /// Removes the resources of dead nodes of this instance (a SIGKILLed plant).
    pub fn cleanup_dead(&self) -> usize {
        self.node.try_cleanup_dead_nodes().cleanups as usize
    }

    /// Sleeps `d` (may be zero) and reports SIGTERM/SIGINT as [`TransportError::Terminated`].
    pub fn check_termination(&self, d: Duration) -> Result<()> {
        node_wait(d)
    }
}

/// What [`cleanup`] found and removed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Cleanup {
    /// Nodes of the instance still alive (nothing is removed while there are any).
    pub alive: usize,
    /// Dead nodes whose stale resources were removed.
    pub dead_removed: usize,
    /// Whether the instance's node-counter segment in /dev/shm was removed.
    pub global_removed: bool,
    /// Stale files of the instance removed from the iceoryx2 root directory.
    #[serde(default)]
    pub root_files_removed: usize,
}

/// Removes everything an instance left behind: the stale resources of dead nodes and, when no
/// node of the instance is alive, the per-prefix management segment iceoryx2 keeps in /dev/shm
/// even after a clean shutdown.
pub fn cleanup(instance: &Instance) -> Result<Cleanup> {
    let cfg = instance.config()?;
    let mut out = Cleanup::default();
    Node::<ipc::Service>::list(&cfg, |state| {
        match state {
            NodeState::Alive(_) => out.alive += 1,
            NodeState::Dead(view) => {
                out.dead_removed += usize::from(view.try_remove_stale_resources().is_ok());
            }
            _ => {}
        }
        CallbackProgression::Continue
    })
    .map_err(ipc("list nodes"))?;
    if out.alive == 0 {
        out.global_removed = remove_global_segment(&cfg)?;
        // iceoryx2's stale-resource cleanup leaves a SIGKILLed listener's socket (`<prefix>*.event`
        // in the root dir); nothing of the instance runs any more, so remove what carries its prefix.
        for f in root_files(instance) {
            if std::fs::remove_file(&f).is_ok() {
                out.root_files_removed += 1;
                // A node directory (`nodes/<id>/`) that held only this instance's tags goes too.
                if let Some(dir) = f
                    .parent()
                    .filter(|d| d.parent().and_then(|p| p.file_name()) == Some("nodes".as_ref()))
                {
                    let _ = std::fs::remove_dir(dir);
                }
            }
        }
    }
    Ok(out)
}

/// The iceoryx2 root directory of an instance's config (`/tmp/iceoryx2/` by default).
fn root_dir(instance: &Instance) -> Option<std::path::PathBuf> {
    let cfg = instance.config().ok()?;
    let root = String::from_utf8_lossy(cfg.global.root_path().as_bytes()).into_owned();
    Some(std::path::PathBuf::from(root))
}

/// Files of an instance under the iceoryx2 root (`<root>/<prefix>*`, `nodes/<prefix>*`,
/// `services/<prefix>*`), for leak checks.
pub fn root_files(instance: &Instance) -> Vec<std::path::PathBuf> {
    let prefix = instance.prefix();
    let Some(root) = root_dir(instance) else {
        return Vec::new();
    };
    let mut dirs = vec![root.clone(), root.join("services"), root.join("nodes")];
    // Each node also has a directory of its own, `nodes/<id>/`, of prefixed tags.
    if let Ok(rd) = std::fs::read_dir(root.join("nodes")) {
        dirs.extend(rd.flatten().map(|e| e.path()).filter(|p| p.is_dir()));
    }
    let mut out = Vec::new();
    for dir in dirs {
        if let Ok(rd) = std::fs::read_dir(&dir) {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    out.push(e.path());
                }
            }
        }
    }
    out
}

#[allow(unsafe_code)]
fn remove_global_segment(cfg: &Config) -> Result<bool> {
    // SAFETY: iceoryx2 requires that no process uses this config's domain. The prefix is private
    // to the instance and `cleanup` just listed its nodes and found none alive.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(cfg) }
        .map_err(ipc("remove management segment"))
}

/// Files of an instance in `/dev/shm` (for leak checks).
pub fn shm_files(instance: &Instance) -> Vec<String> {
    let prefix = instance.prefix();
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// Sets iceoryx2's console log level from `IOX2_LOG_LEVEL`, default errors only.
pub fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_waits_parse() {
        assert!(Instance::new("run-1_a").is_ok());
        assert!(Instance::new("").is_err());
        assert!(Instance::new("a/b").is_err());
        assert!(Instance::new(&"x".repeat(49)).is_err());
        let u = Instance::unique("t");
        assert!(Instance::new(u.as_str()).is_ok());
        assert_eq!("block".parse::<Wait>().unwrap(), Wait::Block);
        assert_eq!(
            "hybrid:20".parse::<Wait>().unwrap(),
            Wait::Hybrid(Duration::from_micros(20))
        );
        assert!(matches!(
            "fast".parse::<Wait>(),
            Err(TransportError::BadWait(_))
        ));
    }

    /// Every timeout returns, however short: with the remaining wait rounded down to a zero
    /// `timeval` the listener blocked forever, so one of these calls hung (a hard timeout here).
    #[test]
    fn sub_microsecond_waits_return() {
        quiet_logs();
        let inst = Instance::unique("unit-short");
        let (tx, rx) = std::sync::mpsc::channel();
        let inst2 = inst.clone();
        std::thread::spawn(move || {
            let target = TargetEndpoint::new(&inst2, Wait::Block).unwrap();
            for ns in (0..4000).step_by(7) {
                let got = target
                    .sensors
                    .recv_timeout(Duration::from_nanos(ns))
                    .unwrap();
                assert!(got.is_none());
            }
            drop(target);
            let _ = tx.send(());
        });
        let done = rx.recv_timeout(Duration::from_secs(20));
        assert!(done.is_ok(), "a sub-microsecond recv_timeout blocked");
        cleanup(&inst).unwrap();
        assert!(shm_files(&inst).is_empty(), "{:?}", shm_files(&inst));
    }

    /// Cleaning up `x` never touches `x_y`: the prefixes `eo_x.` and `eo_x_y.` do not nest.
    #[test]
    fn cleanup_matches_its_instance_exactly() {
        quiet_logs();
        let x = Instance::unique("unit-x");
        let xy = Instance::new(&format!("{}_y", x.as_str())).unwrap();
        let target = TargetEndpoint::new(&xy, Wait::Block).unwrap();
        let plant = PlantEndpoint::new(&xy, Wait::Block).unwrap();
        plant.wait_for_target(Duration::from_secs(2)).unwrap();
        let before = shm_files(&xy);
        assert!(!before.is_empty());
        assert!(shm_files(&x).is_empty(), "{:?}", shm_files(&x));
        assert!(root_files(&x).is_empty(), "{:?}", root_files(&x));
        let c = cleanup(&x).unwrap();
        assert_eq!(c.alive, 0, "x has no nodes of its own");
        assert_eq!(shm_files(&xy), before, "x_y's shared memory was touched");
        // x_y still works.
        let f = SensorFrame {
            tick: 3,
            ..SensorFrame::default()
        };
        assert_eq!(plant.sensors.send(f).unwrap(), 1);
        assert_eq!(
            target.sensors.recv_timeout(Duration::from_secs(2)).unwrap(),
            Some(f)
        );
        drop((target, plant));
        cleanup(&xy).unwrap();
        assert!(shm_files(&xy).is_empty(), "{:?}", shm_files(&xy));
        assert!(root_files(&xy).is_empty(), "{:?}", root_files(&xy));
    }

    #[test]
    fn in_process_round_trip_and_cleanup() {
        quiet_logs();
        let inst = Instance::unique("unit");
        {
            let target = TargetEndpoint::new(&inst, Wait::Block).unwrap();
            let plant = PlantEndpoint::new(&inst, Wait::Block).unwrap();
            plant.wait_for_target(Duration::from_secs(2)).unwrap();
            let f = SensorFrame {
                tick: 7,
                ..SensorFrame::default()
            };
            assert_eq!(plant.sensors.send(f).unwrap(), 1);
            let got = target.sensors.recv_timeout(Duration::from_secs(2)).unwrap();
            assert_eq!(got, Some(f));
            target
                .command
                .send(Command {
                    tick: 7,
                    ..Command::default()
                })
                .unwrap();
            let c = plant.command.recv_timeout(Duration::from_secs(2)).unwrap();
            assert_eq!(c.map(|c| c.tick), Some(7));
            assert_eq!(plant.target_state(), PeerState::Alive);
            assert!(!shm_files(&inst).is_empty());
        }
        let c = cleanup(&inst).unwrap();
        assert_eq!(c.alive, 0);
        assert!(shm_files(&inst).is_empty(), "{:?}", shm_files(&inst));
        assert!(root_files(&inst).is_empty(), "{:?}", root_files(&inst));
    }
}
