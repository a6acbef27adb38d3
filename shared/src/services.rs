//! Service names and quality of service, defined once for every participant.
//!
//! Every name carries the bench *instance* (`msr-hil/<instance>/sensor`, ...), so two
//! benches on one box, or tests running in parallel, never collide. Every participant
//! opens a service through the functions here, so the QoS always matches.

use crate::config::TimeMode;
use crate::faults::FaultRequest;
use crate::streams::Stream;
use crate::wire::{
    Command, ControllerTelemetry, EventRecord, LinkPassage, PlantTruth, SensorFrame, SensorWindow,
};
use core::time::Duration;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

/// The iceoryx2 service flavour used everywhere: inter-process, shared memory.
pub type Ipc = ipc::Service;

/// A publish-subscribe port factory for payload `T`.
pub type PubSub<T> = PortFactory<Ipc, T, ()>;

/// Errors while creating a node or opening a service.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The instance name is not usable in a service name.
    #[error("invalid bench instance name {0:?}: use 1 to 64 characters from [A-Za-z0-9_-]")]
    BadInstance(String),
    /// iceoryx2 refused to create the node.
    #[error("cannot create the iceoryx2 node {name:?}: {reason}")]
    Node {
        /// Node name.
        name: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// The bench's iceoryx2 folder cannot be used (the message says why and what to do).
    #[error("{0}")]
    Folder(String),
    /// iceoryx2 refused to open or create a service.
    #[error("cannot open iceoryx2 service {service:?}: {reason}")]
    Service {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// iceoryx2 refused to create a port.
    #[error("cannot create a {port} on {service:?}: {reason}")]
    Port {
        /// Port kind.
        port: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        reason: String,
    },
}

/// Largest subscriber buffer a bench service allows, in samples, and what the recorder
/// asks for: 2 s of data at the default 2 kHz (0.4 s at 10 kHz), against a recorder that
/// drains every millisecond and, on this kind of VM, is descheduled for 100 ms at worst.
/// Every publisher preallocates `MAX_SUBSCRIBERS × (this + borrowed)` samples and every
/// process that opens the service maps them (and, under `mlockall`, locks them), so this
/// sets most of the bench's memory: 16 384 cost the controller 335 MB locked.
pub const RECORDER_BUFFER: usize = 4_096;
/// Largest buffer of a viewer on a view service (`ServiceNames::view_*`), in samples:
/// half a second at 2 kHz, for viewers that redraw a few times a second (a slow viewer
/// loses its own oldest samples, counted as gaps).
pub const VIEW_BUFFER: usize = 1_024;
/// Buffer of a hot-path subscriber that wants only the newest sample (controller ←
/// sensor).
pub const HOT_BUFFER: usize = 64;
/// Buffer of the plant's command subscriber: every command must act, in order, so a
/// plant descheduled for up to 2 s at 2 kHz loses none (the publisher preallocates for
/// [`RECORDER_BUFFER`] per subscriber anyway, so this costs no memory). A command that is
/// lost all the same is counted by the plant (`commands_lost` of its stop event).
pub const COMMAND_BUFFER: usize = RECORDER_BUFFER;
/// Subscribers per bench service: the hot-path peer, the recorder, and two more (the
/// viewers' relay in realtime, the viewers themselves in lockstep).
pub const MAX_SUBSCRIBERS: usize = 4;
/// Publishers per service (one owner, plus spares for fault injection, restarts and the
/// controller's tuning thread, which publishes its events on the events service).
pub const MAX_PUBLISHERS: usize = 4;
/// Nodes that may open one service.
pub const MAX_NODES: usize = 8;
/// In lockstep, how long a publisher waits for a full subscriber before it gives up on
/// that subscriber for this sample (a dead subscriber must not hang the plant).
pub const LOCKSTEP_BACKPRESSURE_GIVE_UP: Duration = Duration::from_millis(200);
/// In lockstep, the pause between two tries to deliver to a full subscriber, after the
/// first 64 tries.
pub const LOCKSTEP_BACKPRESSURE_PAUSE: Duration = Duration::from_micros(50);

/// Checks a bench instance name.
pub fn validate_instance(instance: &str) -> Result<(), ServiceError> {
    let ok = !instance.is_empty()
        && instance.len() <= 64
        && instance
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(ServiceError::BadInstance(instance.to_string()))
    }
}

/// The names of one bench instance's services.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    instance: String,
}

impl ServiceNames {
    /// Names for `instance`, validated.
    pub fn new(instance: &str) -> Result<Self, ServiceError> {
        validate_instance(instance)?;
        Ok(Self {
            instance: instance.to_string(),
        })
    }
    /// The instance name.
    pub fn instance(&self) -> &str {
        &self.instance
    }
    fn name(&self, leaf: &str) -> String {
        format!("msr-hil/{}/{}", self.instance, leaf)
    }
    /// `msr-hil/<instance>/<leaf>` of `stream` ([`crate::streams`]).
    pub fn stream(&self, stream: Stream) -> String {
        self.name(stream.leaf())
    }
    /// Sensor frames, plant → controller.
    pub fn sensor(&self) -> String {
        self.stream(Stream::Sensor)
    }
    /// `msr-hil/<instance>/sensor-window`: realtime register windows, plant → controller.
    pub fn sensor_window(&self) -> String {
        self.stream(Stream::SensorWindow)
    }
    /// Commands, controller → plant.
    pub fn command(&self) -> String {
        self.stream(Stream::Command)
    }
    /// Controller telemetry.
    pub fn controller_telemetry(&self) -> String {
        self.stream(Stream::ControllerTelemetry)
    }
    /// Plant truth.
    pub fn plant_truth(&self) -> String {
        self.stream(Stream::PlantTruth)
    }
    /// Low-rate JSON events from every process.
    pub fn events(&self) -> String {
        self.stream(Stream::Events)
    }
    /// What the plant's link did while a link fault acted, plant → recorder.
    pub fn link(&self) -> String {
        self.stream(Stream::Link)
    }
    /// `msr-hil/<instance>/device`: status and reset requests (the plant daemon is the
    /// server, see [`crate::device`]).
    pub fn device(&self) -> String {
        self.name("device")
    }
    /// Live tuning requests (controller is the server).
    pub fn tuning(&self) -> String {
        self.name("tuning")
    }
    /// `msr-hil/<instance>/view/controller-telemetry`: the bench's copy of the controller
    /// telemetry for viewers (realtime runs, see `msr-hil`'s `live::relay`).
    pub fn view_controller_telemetry(&self) -> String {
        self.name(&format!("view/{}", Stream::ControllerTelemetry.leaf()))
    }
    /// `msr-hil/<instance>/view/plant-truth`: the bench's copy of the plant truth for
    /// viewers.
    pub fn view_plant_truth(&self) -> String {
        self.name(&format!("view/{}", Stream::PlantTruth.leaf()))
    }
    /// `msr-hil/<instance>/view/events`: the bench's copy of the events for viewers.
    pub fn view_events(&self) -> String {
        self.name(&format!("view/{}", Stream::Events.leaf()))
    }
    /// `msr-hil/<instance>/sensor-ready`: lockstep wake-ups, plant → controller (an event
    /// service, see [`crate::wake`]): a new sensor frame was sent.
    pub fn sensor_ready(&self) -> String {
        self.name("sensor-ready")
    }
    /// `msr-hil/<instance>/command-ready`: lockstep wake-ups, controller → plant (an event
    /// service, see [`crate::wake`]): a new command was sent.
    pub fn command_ready(&self) -> String {
        self.name("command-ready")
    }
}

/// The name of an instance's fault service: `msr-hil/<instance>/faults`.
pub fn fault_service_name(instance: &str) -> String {
    format!("msr-hil/{instance}/faults")
}

/// Opens (or creates) the fault service of `instance` on `node`. Realtime semantics
/// (safe overflow; a slow reader loses old requests, never blocks the writer).
pub fn open_fault_service(
    node: &Node<Ipc>,
    instance: &str,
) -> Result<PubSub<FaultRequest>, ServiceError> {
    let name = fault_service_name(instance);
    let err = |reason: String| ServiceError::Service {
        service: name.clone(),
        reason,
    };
    let sname = ServiceName::new(&name).map_err(|e| err(format!("{e:?}")))?;
    node.service_builder(&sname)
        .publish_subscribe::<FaultRequest>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(64)
        .history_size(0)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_publishers(4)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| err(format!("{e:?}")))
}

/// Environment variable that moves the bench's iceoryx2 files (node and service records)
/// to another folder: an absolute path ending in `/`.
pub const IOX2_ROOT_ENV: &str = "MSR_HIL_IOX2_ROOT";

/// The calling process's effective user id: the owner of the files it creates.
pub fn current_uid() -> u32 {
    // SAFETY: geteuid(2) takes nothing and cannot fail.
    unsafe { libc::geteuid() }
}

/// Where this user's benches keep iceoryx2's node and service records (and the instance
/// locks, see [`crate::instance_lock`]) by default: `/dev/shm/msr-hil-<uid>/`, on tmpfs;
/// `<temp dir>/msr-hil-<uid>/` where there is no `/dev/shm`. iceoryx2's own default,
/// `/tmp/iceoryx2/`, is on the root disk here, and every node, service and port it creates
/// is a file it fsyncs: measured, that costs a lockstep run ~30–50 ms of its ~250 ms. One
/// folder per user, because iceoryx2 makes its folders and files readable by their owner
/// only: a folder root made first would lock every other user out.
pub fn default_iox2_root() -> String {
    let uid = current_uid();
    if std::path::Path::new("/dev/shm").is_dir() {
        format!("/dev/shm/msr-hil-{uid}/")
    } else {
        let tmp = std::env::temp_dir();
        format!(
            "{}/msr-hil-{uid}/",
            tmp.display().to_string().trim_end_matches('/')
        )
    }
}

/// The prefix of every iceoryx2 file this user's benches create (`iox2_msr<uid>_`). The
/// shared memory of every service is in `/dev/shm` whatever the root folder, named after
/// the prefix and the service name: with a prefix per user, two users' benches on the same
/// instance name have separate services instead of one user's failing on the other's files.
pub fn iox2_prefix() -> String {
    format!("iox2_msr{}_", current_uid())
}

/// The iceoryx2 configuration every process of the bench uses, and the root folder in it.
#[derive(Debug)]
pub struct Iox2Setup {
    /// iceoryx2's configuration: its own (its config file, if any) with the root folder
    /// and the per-user prefix set.
    pub config: Config,
    /// The root folder (ends in `/`), created and checked to be usable.
    pub root: String,
}

/// The iceoryx2 configuration every process of the bench uses (they must agree, or they
/// do not see each other's services): iceoryx2's own (its config file, if any) with the
/// root folder set to [`IOX2_ROOT_ENV`], else [`default_iox2_root`], and the file prefix
/// [`iox2_prefix`]. The root folder is created (mode 700) if missing and checked: a
/// folder this user cannot write, or a default folder that belongs to another user, is an
/// error naming the folder, its owner and mode, and what to do. An invalid
/// [`IOX2_ROOT_ENV`] is an error naming the variable and what it allows.
pub fn iox2_setup() -> Result<&'static Iox2Setup, &'static String> {
    static SETUP: std::sync::OnceLock<Result<Iox2Setup, String>> = std::sync::OnceLock::new();
    SETUP
        .get_or_init(|| {
            // iceoryx2 warns that no config file exists (the defaults are what we want).
            set_log_level_from_env_or(LogLevel::Error);
            let mut config = Config::global_config().clone();
            let (root, explicit) = match std::env::var(IOX2_ROOT_ENV) {
                Ok(v) => {
                    if !(v.starts_with('/') && v.ends_with('/') && v.len() > 2) {
                        return Err(format!(
                            "invalid {IOX2_ROOT_ENV}={v:?}: allowed: an absolute folder path that ends in '/', e.g. {}",
                            default_iox2_root()
                        ));
                    }
                    (v, true)
                }
                Err(_) => (default_iox2_root(), false),
            };
            prepare_root(&root, explicit)?;
            let path = Path::new(root.as_bytes())
                .map_err(|e| format!("invalid {IOX2_ROOT_ENV}={root:?}: {e:?}"))?;
            config.global.set_root_path(&path);
            let prefix = iox2_prefix();
            config.global.prefix = FileName::new(prefix.as_bytes())
                .map_err(|e| format!("invalid iceoryx2 file prefix {prefix:?}: {e:?}"))?;
            Ok(Iox2Setup { config, root })
        })
        .as_ref()
}

/// [`iox2_setup`]'s configuration.
pub fn iceoryx2_config() -> Result<&'static Config, &'static String> {
    iox2_setup().map(|s| &s.config)
}

/// Creates the root folder `root` (mode 700) if missing, and checks that this user can
/// use it: writable, and (for the default, per-user folder) owned by this user.
fn prepare_root(root: &str, explicit: bool) -> Result<(), String> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    let dir = std::path::Path::new(root);
    let uid = current_uid();
    let whence = if explicit {
        format!("{IOX2_ROOT_ENV}={root}")
    } else {
        format!("the bench's iceoryx2 folder {root}")
    };
    let other = if explicit {
        format!(
            "unset {IOX2_ROOT_ENV} to use your own {}",
            default_iox2_root()
        )
    } else {
        format!(
            "remove it (it holds only iceoryx2 records of msr-hil benches), or set {IOX2_ROOT_ENV} to a folder of your own"
        )
    };
    if let Err(e) = std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
    {
        return Err(format!(
            "cannot create {whence} as user uid {uid}: {e}; {other}"
        ));
    }
    let meta = std::fs::metadata(dir).map_err(|e| format!("cannot read {whence}: {e}"))?;
    if !meta.is_dir() {
        return Err(format!("{whence} is not a folder; {other}"));
    }
    let mode = meta.mode() & 0o7777;
    let foreign = !explicit && meta.uid() != uid;
    let c = std::ffi::CString::new(root).map_err(|_| format!("{whence}: not a path"))?;
    // SAFETY: access(2) reads the NUL-terminated path `c` lives for the call.
    let writable = unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } == 0;
    if foreign || !writable {
        return Err(format!(
            "{whence} belongs to uid {} (mode {mode:o}): this user (uid {uid}) cannot run a bench there (iceoryx2 keeps its records readable by their owner only); {other}",
            meta.uid()
        ));
    }
    Ok(())
}

/// Creates an iceoryx2 node named `name` with iceoryx2's own signal handling off (the
/// processes handle SIGINT/SIGTERM themselves), after cleaning up resources that dead
/// nodes (e.g. killed with SIGKILL) left behind.
pub fn create_node(name: &str) -> Result<Node<Ipc>, ServiceError> {
    // iceoryx2 warns on every start that no config file exists (the defaults are what we
    // want); keep its log to real errors so the processes' own start-up lines stay readable.
    set_log_level_from_env_or(LogLevel::Error);
    let err = |reason: String| ServiceError::Node {
        name: name.to_string(),
        reason,
    };
    let node_name = NodeName::new(name).map_err(|e| err(format!("{e:?}")))?;
    let config = iceoryx2_config().map_err(|e| ServiceError::Folder(e.clone()))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| err(format!("{e:?}")))?;
    let _ = node.try_cleanup_dead_nodes();
    Ok(node)
}

/// Opens (or creates) the bench service `name` with the QoS of `mode` and a history of
/// `history` samples (what [`BenchServices::open`] does for each of its services).
pub fn open<T>(
    node: &Node<Ipc>,
    name: &str,
    mode: TimeMode,
    history: usize,
) -> Result<PubSub<T>, ServiceError>
where
    T: core::fmt::Debug + ZeroCopySend + 'static,
{
    // Realtime: a slow reader loses its oldest samples (counted as sequence gaps) and
    // the real-time writer never blocks. Lockstep: nothing is ever dropped; writers
    // wait for slow readers (see `publisher`).
    build(
        node,
        name,
        mode == TimeMode::Realtime,
        RECORDER_BUFFER,
        4,
        history,
        MAX_SUBSCRIBERS,
    )
}

/// Opens (or creates) publish-subscribe service `name` with the bench's limits and the
/// given overflow, buffer, borrow, history and subscriber settings: the one place every
/// service's QoS is set. A service allows `subscribers + MAX_PUBLISHERS` nodes, at least
/// [`MAX_NODES`].
fn build<T>(
    node: &Node<Ipc>,
    name: &str,
    safe_overflow: bool,
    max_buffer: usize,
    max_borrowed: usize,
    history: usize,
    subscribers: usize,
) -> Result<PubSub<T>, ServiceError>
where
    T: core::fmt::Debug + ZeroCopySend + 'static,
{
    let err = |reason: String| ServiceError::Service {
        service: name.to_string(),
        reason,
    };
    let sname = ServiceName::new(name).map_err(|e| err(format!("{e:?}")))?;
    node.service_builder(&sname)
        .publish_subscribe::<T>()
        .enable_safe_overflow(safe_overflow)
        .subscriber_max_buffer_size(max_buffer)
        .subscriber_max_borrowed_samples(max_borrowed)
        .history_size(history)
        .max_subscribers(subscribers)
        .max_publishers(MAX_PUBLISHERS)
        .max_nodes(MAX_NODES.max(subscribers + MAX_PUBLISHERS))
        .open_or_create()
        .map_err(|e| err(format!("{e:?}")))
}

/// Windows kept per subscriber of the controller: it only wants the newest.
pub const WINDOW_BUFFER: usize = 4;
/// Windows kept for the debug window log (`msr-hil run --record-windows`), which wants
/// every one: 32 ms at 2 kHz.
pub const WINDOW_LOG_BUFFER: usize = 64;

/// Opens the register-window service: a 16 KiB payload, so subscriber buffers of at most
/// [`WINDOW_LOG_BUFFER`] (the controller asks for [`WINDOW_BUFFER`]: it reads the newest
/// window only), safe overflow (the plant never blocks), and a history of 1 so a late
/// subscriber gets the window in force.
pub fn open_window(node: &Node<Ipc>, name: &str) -> Result<PubSub<SensorWindow>, ServiceError> {
    build(node, name, true, WINDOW_LOG_BUFFER, 2, 1, MAX_SUBSCRIBERS)
}

/// Viewers one realtime run's view services take at once (`msr-hil watch`, `msr-hil
/// live`, the bench's own `--live`).
pub const VIEW_SUBSCRIBERS: usize = 8;

/// Opens (or creates) a view service (`ServiceNames::view_*`): the bench's copy of a
/// service for viewers, so a viewer joining or leaving never connects to a port a
/// real-time loop owns. Safe overflow (a slow viewer loses its own oldest samples, the
/// relay never waits), buffers up to [`VIEW_BUFFER`], [`VIEW_SUBSCRIBERS`] viewers.
pub fn open_view<T>(node: &Node<Ipc>, name: &str) -> Result<PubSub<T>, ServiceError>
where
    T: core::fmt::Debug + ZeroCopySend + 'static,
{
    build(node, name, true, VIEW_BUFFER, 4, 0, VIEW_SUBSCRIBERS)
}

/// The bench's services, opened with the QoS of `mode`.
pub struct BenchServices {
    /// Names.
    pub names: ServiceNames,
    /// Time mode the services were opened for.
    pub mode: TimeMode,
    /// Sensor frames.
    pub sensor: PubSub<SensorFrame>,
    /// Realtime register windows ([`open_window`]).
    pub window: PubSub<SensorWindow>,
    /// Commands.
    pub command: PubSub<Command>,
    /// Controller telemetry.
    pub controller_telemetry: PubSub<ControllerTelemetry>,
    /// Plant truth.
    pub plant_truth: PubSub<PlantTruth>,
    /// Events.
    pub events: PubSub<EventRecord>,
    /// The link's passages while a link fault acts.
    pub link: PubSub<LinkPassage>,
}

impl core::fmt::Debug for BenchServices {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("BenchServices")
            .field("names", &self.names)
            .field("mode", &self.mode)
            .finish()
    }
}

impl BenchServices {
    /// Opens (or creates) all six publish-subscribe services of an instance.
    pub fn open(
        node: &Node<Ipc>,
        names: &ServiceNames,
        mode: TimeMode,
    ) -> Result<Self, ServiceError> {
        Ok(Self {
            names: names.clone(),
            mode,
            sensor: open(node, &names.sensor(), mode, 1)?,
            window: open_window(node, &names.sensor_window())?,
            command: open(node, &names.command(), mode, 0)?,
            controller_telemetry: open(node, &names.controller_telemetry(), mode, 0)?,
            plant_truth: open(node, &names.plant_truth(), mode, 0)?,
            events: open(node, &names.events(), mode, 0)?,
            link: open(node, &names.link(), mode, 0)?,
        })
    }
}

/// Creates a publisher on `service` with the backpressure behaviour of `mode`: in
/// realtime the sample goes to whoever has room (safe overflow); in lockstep the
/// publisher waits for a full subscriber, but gives up on it after
/// [`LOCKSTEP_BACKPRESSURE_GIVE_UP`] so a dead reader cannot hang the writer.
pub fn publisher<T>(
    service: &PubSub<T>,
    mode: TimeMode,
    name: &str,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, T, ()>, ServiceError>
where
    T: core::fmt::Debug + ZeroCopySend + 'static,
{
    let b = service.publisher_builder().max_loaned_samples(2);
    let b = match mode {
        TimeMode::Realtime => b.backpressure_strategy(BackpressureStrategy::DiscardData),
        TimeMode::Lockstep => b
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(|info: &BackpressureInfo| {
                if info.elapsed_time >= LOCKSTEP_BACKPRESSURE_GIVE_UP {
                    BackpressureAction::DiscardData
                } else {
                    if info.retries > 64 {
                        // Sleep, not yield: at SCHED_FIFO (lockstep's loop) a yield gives
                        // the core to no SCHED_OTHER reader (a viewer), a sleep does.
                        std::thread::sleep(LOCKSTEP_BACKPRESSURE_PAUSE);
                    }
                    BackpressureAction::Retry
                }
            }),
    };
    b.create().map_err(|e| ServiceError::Port {
        port: "publisher",
        service: name.to_string(),
        reason: format!("{e:?}"),
    })
}

/// Creates a subscriber on `service` with a buffer of `buffer` samples.
pub fn subscriber<T>(
    service: &PubSub<T>,
    buffer: usize,
    name: &str,
) -> Result<iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>, ServiceError>
where
    T: core::fmt::Debug + ZeroCopySend + 'static,
{
    service
        .subscriber_builder()
        .buffer_size(buffer.min(RECORDER_BUFFER))
        .create()
        .map_err(|e| ServiceError::Port {
            port: "subscriber",
            service: name.to_string(),
            reason: format!("{e:?}"),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instance_names_are_checked() {
        assert!(ServiceNames::new("bench-1_a").is_ok());
        for bad in ["", "a/b", "a b", &"x".repeat(65)] {
            let e = ServiceNames::new(bad).unwrap_err().to_string();
            assert!(e.contains("[A-Za-z0-9_-]"), "{e}");
        }
        let n = ServiceNames::new("t1").unwrap();
        assert_eq!(n.sensor(), "msr-hil/t1/sensor");
        assert_ne!(n.sensor(), ServiceNames::new("t2").unwrap().sensor());
    }
}
