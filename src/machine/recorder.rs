//! The recorder: threads of `msr-hil` that subscribe to every service of a bench instance,
//! write `run.mcap` and analyse the run as it comes, off the real-time path.
//!
//! [`Recorder::start`] creates the iceoryx2 node, the five subscribers (with
//! [`RECORDER_BUFFER`]-sample buffers) and the file before it returns, so they exist before
//! any child publishes. The receiving thread then drains all subscribers in turn and
//! sleeps about a millisecond whenever a pass finds nothing (it never spins). Messages
//! and sequence gaps are counted per topic as they arrive; [`RecorderHandle::live`] gives a
//! lock-free snapshot for the progress bar. It hands what it received, in batches shared
//! by both, to the writer thread, which encodes, compresses and writes them merged by log
//! time, and to the analysis thread ([`RecorderOptions::analyse`]), which feeds them, in the
//! same order, to an [`Analyzer`]: the summary and figures come from its bounded state, so
//! nothing is kept for the end and the recorder's memory does not grow with the run.
//!
//! * Realtime: each pass's messages are handed on at once; the writer flushes at least
//!   once a second, so a killed bench loses at most the last second (`msr-hil recover`).
//! * Lockstep: the loop's two processes keep both cores busy (each waits for the other a
//!   few µs, spinning; they block only when the other is late, see `msr_shared::wake`),
//!   so any work beside them is wall time of the run (measured on the 10 s paper
//!   run: writing alongside cost the loop ~40 ms, ~30 %, even at nice 19). The writer and
//!   the analysis, at nice 19, are handed the messages only at the end, or whenever
//!   [`RecorderOptions::lockstep_hold_bytes`] ([`LOCKSTEP_HOLD_BYTES`]) have queued; until
//!   then the file holds only its header; past the first hold, every eighth of it
//!   ([`LOCKSTEP_BATCH_DIVISOR`]). If they fall [`LOCKSTEP_BACKLOG`] batches behind, they
//!   are raised to nice 0 until they catch up (this needs CAP_SYS_NICE, as realtime's
//!   SCHED_FIFO does), so what waits for them stays bounded. Lockstep runs are
//!   deterministic: a run whose bench was killed can be run again.
//!
//! A write that fails (a full disk) is reported at once ([`RecorderHandle::write_error`],
//! with the OS's reason and the file); the recorder keeps receiving and analysing, and
//! stops writing.
//!
//! [`RecorderHandle::stop_receiving`] drains what remains and returns the analysis while
//! the writer finishes the file, so the bench writes the summary meanwhile;
//! [`RecorderHandle::stop`] waits for both.

use crate::analysis::{Analysis, Analyzer};
use crate::recording::mcap_io::reader::{parse_event, scenario_from_metadata};
use crate::recording::mcap_io::writer::{Compression, RunWriter, TOPICS, WriterOptions};
use crate::recording::mcap_io::{
    McapWriteError, MetadataMap, RUN_METADATA, RecordedMessage, TOPIC_COUNT, scenario_metadata,
};
use crate::recording::run_data::{Captured, Message, RunData, TopicStats};
use iceoryx2::node::Node;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use msr_shared::Scenario;
use msr_shared::clock::monotonic_ns;
use msr_shared::config::TimeMode;
use msr_shared::services::{
    BenchServices, Ipc, RECORDER_BUFFER, ServiceError, ServiceNames, create_node, subscriber,
};
use msr_shared::streams::{RECORDED, Stream};
use msr_shared::wire::{
    Command, ControllerStatus, ControllerTelemetry, EventRecord, LinkPassage, PlantTruth,
    SensorFrame,
};
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU32, AtomicU64, Ordering::Relaxed};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The slot of the events in `run.mcap` ([`msr_shared::streams`]).
const EVENTS: usize = msr_shared::streams::Stream::Events.slot();

/// Why the recorder could not start or finish. Each message already includes its
/// cause's, so the cause is not chained again (`{:#}` would print it twice).
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// The iceoryx2 node, services or subscribers could not be created.
    #[error("recorder setup failed: {0}")]
    Setup(ServiceError),
    /// The MCAP file could not be created or written.
    #[error("recorder: {0}")]
    File(McapWriteError),
    /// The recorder thread could not be spawned.
    #[error("cannot spawn the recorder thread: {0}")]
    Spawn(std::io::Error),
    /// The scenario metadata handed to the recorder does not read back.
    #[error("recorder: {0}")]
    Metadata(crate::recording::mcap_io::McapReadError),
    /// The recorder thread panicked (a bug).
    #[error("the recorder thread panicked")]
    Panicked,
}

impl From<ServiceError> for RecorderError {
    fn from(e: ServiceError) -> Self {
        Self::Setup(e)
    }
}

impl From<McapWriteError> for RecorderError {
    fn from(e: McapWriteError) -> Self {
        Self::File(e)
    }
}

impl From<crate::recording::mcap_io::McapReadError> for RecorderError {
    fn from(e: crate::recording::mcap_io::McapReadError) -> Self {
        Self::Metadata(e)
    }
}

/// Lockstep: the recorder holds up to this much before it hands the messages to the
/// writer and the analysis (~16 s of the paper scenario's plant time at 2 kHz, so a 10 s
/// run is handed on only at its end); after that first hold, it hands them on every
/// eighth of it ([`LOCKSTEP_BATCH_DIVISOR`]), so what a long lockstep run holds stays at
/// about this hold.
pub const LOCKSTEP_HOLD_BYTES: usize = 32 << 20;
/// Lockstep: after the first hold, batches are `lockstep_hold_bytes / this`.
pub const LOCKSTEP_BATCH_DIVISOR: usize = 8;
/// Lockstep: batches handed on and not yet worked through by both the writer and the
/// analysis at which they are raised to nice 0 ([`set_workers_nice`]) until they have
/// caught up (64 MB behind: a safety valve; measured, 600 s runs stayed within ~6).
pub const LOCKSTEP_BACKLOG: usize = 16;

/// Tuning of the recorder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecorderOptions {
    /// File options.
    pub writer: WriterOptions,
    /// Sleep when a pass over the subscribers finds nothing.
    pub idle_sleep: Duration,
    /// Most samples taken from one subscriber per pass (keeps the topics interleaved).
    pub batch: usize,
    /// Lockstep: how much the recorder holds before it hands it on (see the module docs).
    pub lockstep_hold_bytes: usize,
    /// Messages per numeric topic the run is expected to have (in lockstep the recorder
    /// reserves room for them, up to the hold, so it never copies itself to grow while
    /// the loop runs); 0 if unknown.
    pub expected_messages: usize,
    /// Also analyse the run as it is recorded: an [`Analyzer`] fed exactly what is
    /// written, in the same order, whose [`Analysis`] [`RecorderHandle::stop_receiving`]
    /// returns (the tests compare it with [`crate::analysis::analyse_file`] of the file).
    pub analyse: bool,
    /// An attached recording (`msr-hil run --attach`): record only one controller's run
    /// of a standing plant daemon whose watchdog trips after this many seconds (see
    /// [`crate::recording::gate`]); `None`: everything from the start.
    pub attach_watchdog_s: Option<f64>,
    /// Lockstep: run the receiving thread at this SCHED_FIFO priority (the loop's
    /// processes run SCHED_FIFO just below it, see [`lockstep_fifo_priority`]), so that the
    /// loop, which keeps both cores busy, never starves it; when the writer and the
    /// analysis fall behind they are raised to it too. `None`: SCHED_OTHER.
    pub lockstep_fifo: Option<u8>,
}

/// The recorder's SCHED_FIFO priority in a lockstep run of `scenario`: one above the
/// higher of the plant's and the controller's, at most 99; `None` when neither asks for
/// SCHED_FIFO.
pub fn lockstep_fifo_priority(scenario: &Scenario) -> Option<u8> {
    let p = scenario
        .rt
        .plant
        .priority
        .max(scenario.rt.controller.priority);
    (p > 0).then(|| p.saturating_add(1).min(99))
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            writer: WriterOptions::default(),
            idle_sleep: Duration::from_millis(1),
            batch: 1024,
            lockstep_hold_bytes: LOCKSTEP_HOLD_BYTES,
            expected_messages: 0,
            analyse: true,
            lockstep_fifo: None,
            attach_watchdog_s: None,
        }
    }
}

/// A snapshot of the run as the recorder sees it, for the progress bar.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LiveStats {
    /// Controller telemetry messages received (one per control cycle).
    pub cycles: u64,
    /// Messages received, all topics.
    pub messages: u64,
    /// Messages missing (sequence gaps), all topics.
    pub gaps: u64,
    /// Last measured contact flag Λ of the controller.
    pub contact: bool,
    /// Last |em|, m.
    pub em_abs_m: f64,
    /// Last |er| per axis, m.
    pub er_abs_m: [f64; 2],
    /// Last plant time, s.
    pub plant_time_s: f64,
    /// Controller overruns so far.
    pub overruns: u64,
    /// Last controller status, if any telemetry arrived.
    pub status: Option<ControllerStatus>,
    /// The first safe-stop status the controller reported, if any.
    pub safe_stop: Option<ControllerStatus>,
    /// Writing the file failed (the recorder keeps draining and analysing, but stops
    /// writing); [`RecorderHandle::write_error`] says why.
    pub write_failed: bool,
    /// An attached recording: where its gate is ([`crate::recording::gate::Phase::Off`]
    /// otherwise).
    pub attach: crate::recording::gate::Phase,
}

/// What the recorder counted over the run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecorderStats {
    /// Messages and sequence gaps per topic (all five topics).
    pub topics: BTreeMap<&'static str, TopicStats>,
    /// Bench events logged through [`RecorderHandle::log_event`] (included in the events
    /// topic count).
    pub bench_events: u64,
    /// Receive errors from iceoryx2 (counted, never silent).
    pub receive_errors: u64,
    /// The file.
    pub path: PathBuf,
    /// File size, bytes.
    pub bytes: u64,
    /// Chunks in the file.
    pub chunks: u32,
    /// Time from start to stop.
    pub elapsed: Duration,
    /// CPU time the recorder's receiving thread used (in lockstep it shares the cores
    /// with the loop).
    pub cpu: Duration,
    /// CPU time the recorder's writer thread used (encoding, compression, file writes).
    pub write_cpu: Duration,
    /// CPU time the analysis thread used.
    pub analysis_cpu: Duration,
}

impl RecorderStats {
    /// All messages recorded.
    pub fn messages(&self) -> u64 {
        self.topics.values().map(|t| t.messages).sum()
    }

    /// All messages missing (sequence gaps).
    pub fn dropped(&self) -> u64 {
        self.topics.values().map(|t| t.gaps).sum()
    }
}

const NO_STATUS: u32 = u32::MAX;

#[derive(Default)]
struct Shared {
    stop: AtomicBool,
    cycles: AtomicU64,
    messages: AtomicU64,
    gaps: AtomicU64,
    contact: AtomicBool,
    em_abs: AtomicU64,
    er_abs: [AtomicU64; 2],
    plant_time: AtomicU64,
    overruns: AtomicU64,
    status: AtomicU32,
    safe_stop: AtomicU32,
    write_failed: AtomicBool,
    /// Why writing failed, once it has.
    write_error: Mutex<Option<String>>,
    /// Thread ids of the writer and the analysis thread (0 until they start), so the
    /// receiving thread can raise their priority when they fall behind in lockstep.
    worker_tids: [AtomicI32; 2],
    /// Lockstep with [`RecorderOptions::lockstep_fifo`]: the SCHED_FIFO priority the
    /// receiving thread got, or why it did not (see [`RecorderHandle::lockstep_fifo`]).
    fifo: Mutex<Option<Result<u8, String>>>,
    /// The priority the workers are raised to when they fall behind (0: nice 0 instead).
    hurry_fifo: AtomicU32,
    /// The attached recording's gate phase ([`crate::recording::gate::Phase::code`]).
    attach: AtomicU32,
    /// The bench ends the attached run: why (0 none; see [`RecorderHandle::end_attached`]).
    attach_end: AtomicU32,
}

impl Shared {
    fn snapshot(&self) -> LiveStats {
        let status = |a: &AtomicU32| ControllerStatus::from_code(a.load(Relaxed));
        let f = |a: &AtomicU64| f64::from_bits(a.load(Relaxed));
        LiveStats {
            cycles: self.cycles.load(Relaxed),
            messages: self.messages.load(Relaxed),
            gaps: self.gaps.load(Relaxed),
            contact: self.contact.load(Relaxed),
            em_abs_m: f(&self.em_abs),
            er_abs_m: [f(&self.er_abs[0]), f(&self.er_abs[1])],
            plant_time_s: f(&self.plant_time),
            overruns: self.overruns.load(Relaxed),
            status: status(&self.status),
            safe_stop: status(&self.safe_stop),
            write_failed: self.write_failed.load(Relaxed),
            attach: crate::recording::gate::Phase::from_code(self.attach.load(Relaxed)),
        }
    }

    fn on_controller(&self, t: &ControllerTelemetry) {
        self.contact.store(t.contact > 0.5, Relaxed);
        self.em_abs.store(t.em.abs().to_bits(), Relaxed);
        self.er_abs[0].store(t.er[0].abs().to_bits(), Relaxed);
        self.er_abs[1].store(t.er[1].abs().to_bits(), Relaxed);
        self.overruns.store(t.overruns, Relaxed);
        self.status.store(t.status, Relaxed);
        if ControllerStatus::from_code(t.status).is_some_and(|s| s.is_safe_stop()) {
            let _ = self
                .safe_stop
                .compare_exchange(NO_STATUS, t.status, Relaxed, Relaxed);
        }
    }

    fn on_plant(&self, p: &PlantTruth) {
        self.plant_time.store(p.time_s.to_bits(), Relaxed);
    }
}

/// How [`Recorder::start`] records a run, besides what and where: the default is a run of
/// its own without RT settings, compressed for its mode, with an empty `run` record.
#[derive(Debug, Clone, Default)]
pub struct StartOptions {
    /// The entries of the `run` metadata record.
    pub run: BTreeMap<String, String>,
    /// Chunk compression (`None`: [`Compression::for_mode`]).
    pub compression: Option<Compression>,
    /// The bench's processes apply their RT settings (not `--no-rt`), so in lockstep the
    /// receiving thread runs SCHED_FIFO ([`RecorderOptions::lockstep_fifo`]).
    pub rt: bool,
    /// An attached recording (see [`RecorderOptions::attach_watchdog_s`]); `None`:
    /// everything from the start.
    pub attach_watchdog_s: Option<f64>,
}

/// Starts the recorder thread.
#[derive(Debug)]
pub struct Recorder;

impl Recorder {
    /// Starts recording instance `names` (services opened with the QoS of `mode`) into
    /// `path`, with metadata records `scenario` (its TOML) and `run` (`how.run`'s
    /// entries), compressed, RT and gated as `how` says. Returns once the subscribers
    /// exist and the file is created.
    pub fn start(
        names: &ServiceNames,
        mode: TimeMode,
        path: &Path,
        scenario: &Scenario,
        how: StartOptions,
    ) -> Result<RecorderHandle, RecorderError> {
        let StartOptions {
            run,
            compression,
            rt,
            attach_watchdog_s,
        } = how;
        let mut metadata = MetadataMap::new();
        let (name, entries) = scenario_metadata(scenario);
        metadata.insert(name, entries);
        let mut run = run;
        run.insert(
            crate::recording::mcap_io::LINK_RECORDED_KEY.to_string(),
            "true".to_string(),
        );
        metadata.insert(RUN_METADATA.to_string(), run);
        let mut options = RecorderOptions {
            // One message per topic per control cycle, k = 0..=N, and a little slack.
            expected_messages: usize::try_from(scenario.cycles()).unwrap_or(0) + 16,
            lockstep_fifo: match (rt, mode) {
                (true, TimeMode::Lockstep) => lockstep_fifo_priority(scenario),
                _ => None,
            },
            attach_watchdog_s,
            ..RecorderOptions::default()
        };
        options.writer.compression = compression.unwrap_or(Compression::for_mode(mode));
        Self::start_with(names, mode, path, metadata, options)
    }

    /// Like [`Recorder::start`], with any metadata records and explicit options.
    pub fn start_with(
        names: &ServiceNames,
        mode: TimeMode,
        path: &Path,
        metadata: MetadataMap,
        options: RecorderOptions,
    ) -> Result<RecorderHandle, RecorderError> {
        let shared = Arc::new(Shared {
            status: AtomicU32::new(NO_STATUS),
            safe_stop: AtomicU32::new(NO_STATUS),
            ..Shared::default()
        });
        let (ready_tx, ready_rx) = mpsc::sync_channel(1);
        let (event_tx, event_rx) = mpsc::channel();
        // The analysis starts as the file does: with the scenario read back from its
        // metadata exactly as the reader will.
        let analyzer = match options.analyse {
            true => Some(Analyzer::new(scenario_from_metadata(&metadata, path)?)),
            false => None,
        };
        let setup = Setup {
            names: names.clone(),
            mode,
            path: path.to_path_buf(),
            metadata,
            options,
            analyzer,
        };
        let thread_shared = shared.clone();
        let thread = std::thread::Builder::new()
            .name("msr-recorder".into())
            .spawn(move || record(setup, thread_shared, ready_tx, event_rx))
            .map_err(RecorderError::Spawn)?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(RecorderHandle {
                shared,
                events: Some(event_tx),
                thread: Some(thread),
            }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(_) => {
                let _ = thread.join();
                Err(RecorderError::Panicked)
            }
        }
    }
}

/// The running recorder. Dropping it stops the recorder and finishes the file (errors are
/// then lost: call [`RecorderHandle::stop`]).
#[derive(Debug)]
pub struct RecorderHandle {
    shared: Arc<Shared>,
    events: Option<mpsc::Sender<serde_json::Value>>,
    thread: Option<JoinHandle<Result<Drained, RecorderError>>>,
}

/// What the analysis thread hands back: the analysis and its CPU time.
type Analysed = (Analysis, Duration);

/// What the receiving thread hands back when it has drained everything: its counts, and
/// the writer and analysis threads still working through the last batch.
struct Drained {
    partial: RecorderStats,
    analysis: Option<JoinHandle<Analysed>>,
    writer: JoinHandle<Result<Written, McapWriteError>>,
}

/// What the writer thread hands back.
struct Written {
    summary: crate::recording::mcap_io::WriteSummary,
    cpu: Duration,
}

/// A recorder whose subscribers are drained and closed while its writer thread finishes
/// `run.mcap` (summary section, footer, fsync). [`FileFinishing::finish`] waits for it.
#[derive(Debug)]
pub struct FileFinishing {
    partial: RecorderStats,
    writer: Option<JoinHandle<Result<Written, McapWriteError>>>,
}

impl std::fmt::Debug for Drained {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.partial.fmt(f)
    }
}

impl FileFinishing {
    /// Waits until the file is finished and returns the recorder's counts.
    pub fn finish(mut self) -> Result<RecorderStats, RecorderError> {
        self.finish_inner()
    }

    /// What the receiving thread counted (file size and chunks not known yet): the
    /// counts to report when [`FileFinishing::finish`] fails.
    pub fn counted(&self) -> &RecorderStats {
        &self.partial
    }

    fn finish_inner(&mut self) -> Result<RecorderStats, RecorderError> {
        let Some(w) = self.writer.take() else {
            return Err(RecorderError::Panicked);
        };
        let written = w.join().map_err(|_| RecorderError::Panicked)??;
        let mut stats = self.partial.clone();
        stats.bytes = written.summary.bytes;
        stats.chunks = written.summary.chunks;
        stats.write_cpu = written.cpu;
        Ok(stats)
    }
}

impl Drop for FileFinishing {
    fn drop(&mut self) {
        if self.writer.is_some() {
            let _ = self.finish_inner();
        }
    }
}

impl std::fmt::Debug for Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.snapshot().fmt(f)
    }
}

impl RecorderHandle {
    /// The latest figures (lock-free).
    pub fn live(&self) -> LiveStats {
        self.shared.snapshot()
    }

    /// Lockstep with [`RecorderOptions::lockstep_fifo`]: the SCHED_FIFO priority the
    /// receiving thread got, or the OS's reason it did not; `None` when not asked for.
    pub fn lockstep_fifo(&self) -> Option<Result<u8, String>> {
        self.shared.fifo.lock().ok().and_then(|s| s.clone())
    }

    /// Why writing the file failed, once it has (the OS's reason and the file, e.g.
    /// `writing /x/run.mcap failed: No space left on device (os error 28)`); `None` while
    /// every write has succeeded.
    pub fn write_error(&self) -> Option<String> {
        if !self.shared.write_failed.load(Relaxed) {
            return None;
        }
        self.shared
            .write_error
            .lock()
            .map(|e| e.clone())
            .unwrap_or_else(|e| e.into_inner().clone())
    }

    /// Ends an attached run (`msr-hil run --attach`): the controller's process is gone
    /// (`gone`) or the user pressed Ctrl-C. The gate passes its last messages and closes
    /// ([`LiveStats::attach`]).
    pub fn end_attached(&self, gone: bool) {
        self.shared
            .attach_end
            .store(if gone { 1 } else { 2 }, Relaxed);
    }

    /// Closes an attached run's gate at once, without waiting for its last messages: the
    /// plant daemon is gone (`daemon_gone`), or the end waited too long for plant time
    /// ([`crate::recording::gate::Gate::close`]).
    pub fn close_attached(&self, daemon_gone: bool) {
        self.shared
            .attach_end
            .store(if daemon_gone { 3 } else { 4 }, Relaxed);
    }

    /// Queues a bench event (a JSON object) for the events topic, stamped now.
    pub fn log_event(&self, event: serde_json::Value) {
        if let Some(tx) = &self.events {
            // The thread only goes away in `stop`; a send error cannot lose anything else.
            let _ = tx.send(event);
        }
    }

    /// Drains what the children published, finishes the file and returns the counts.
    /// Call it after the children have ended.
    pub fn stop(self) -> Result<RecorderStats, RecorderError> {
        self.stop_with_analysis().map(|(stats, _)| stats)
    }

    /// Like [`RecorderHandle::stop`], and also returns the run's analysis (`None` unless
    /// [`RecorderOptions::analyse`] was on).
    pub fn stop_with_analysis(self) -> Result<(RecorderStats, Option<Analysis>), RecorderError> {
        let (finishing, analysis) = self.stop_receiving()?;
        let stats = finishing.finish()?;
        Ok((stats, analysis))
    }

    /// Drains what the children published and closes the subscribers; waits for the
    /// analysis of the last messages and returns it with the file still being finished by
    /// the writer thread, so the caller can write the summary meanwhile. The file is
    /// complete once [`FileFinishing::finish`] returns.
    pub fn stop_receiving(mut self) -> Result<(FileFinishing, Option<Analysis>), RecorderError> {
        let d = self.stop_inner()?;
        let mut partial = d.partial;
        let analysis = match d.analysis {
            Some(h) => {
                let (a, cpu) = h.join().map_err(|_| RecorderError::Panicked)?;
                partial.analysis_cpu = cpu;
                Some(a)
            }
            None => None,
        };
        Ok((
            FileFinishing {
                partial,
                writer: Some(d.writer),
            },
            analysis,
        ))
    }

    fn stop_inner(&mut self) -> Result<Drained, RecorderError> {
        self.shared
            .stop
            .store(true, std::sync::atomic::Ordering::Release);
        self.events = None;
        match self.thread.take() {
            Some(t) => t.join().unwrap_or(Err(RecorderError::Panicked)),
            None => Err(RecorderError::Panicked),
        }
    }
}

impl Drop for RecorderHandle {
    fn drop(&mut self) {
        if self.thread.is_some()
            && let Ok(d) = self.stop_inner()
        {
            if let Some(a) = d.analysis {
                let _ = a.join();
            }
            let _ = d.writer.join();
        }
    }
}

struct Setup {
    names: ServiceNames,
    mode: TimeMode,
    path: PathBuf,
    metadata: MetadataMap,
    options: RecorderOptions,
    analyzer: Option<Analyzer>,
}

/// Per-topic accounting: messages, and gaps per publisher (a new publisher, or a `seq`
/// that goes backwards, starts a new count, as in [`crate::recording::run_data::sequence_gaps`]).
#[derive(Default)]
struct Tally {
    messages: u64,
    gaps: u64,
    last: Vec<(u128, u64)>,
}

impl Tally {
    /// Counts one message; returns the gaps it reveals.
    #[inline]
    fn note(&mut self, publisher: u128, seq: u64) -> u64 {
        self.messages += 1;
        let mut gap = 0;
        match self.last.iter_mut().find(|(p, _)| *p == publisher) {
            Some((_, last)) => {
                if seq > *last + 1 {
                    gap = seq - *last - 1;
                }
                *last = seq;
            }
            None => self.last.push((publisher, seq)),
        }
        self.gaps += gap;
        gap
    }
}

/// An event as it is written: log time, sequence, JSON text.
type EventOut = (u64, u32, String);

/// Messages handed on at once to the writer and the analysis: per topic in arrival order
/// (`data.events` unused: the events are in `events`, as written).
struct Batch {
    data: RunData,
    events: Vec<EventOut>,
    /// The end of the run: nothing follows.
    last: bool,
}

/// One message of a batch.
enum Out<'a> {
    Numeric(Message<'a>),
    Event(&'a EventOut),
}

impl Batch {
    /// Every message, merged by log time (ties: topic order), each topic in its own
    /// order: the order of the file.
    fn for_each(&self, mut f: impl FnMut(Out<'_>)) {
        let d = &self.data;
        let mut i = [0usize; TOPIC_COUNT];
        // The log time of the next message of stream `s` (slot order breaks ties).
        let head = |s: Stream, i: &[usize; TOPIC_COUNT]| -> Option<u64> {
            let j = i[s.slot()];
            match s {
                Stream::Sensor => d.sensor.get(j).map(|m| m.header.stamp_ns),
                Stream::Command => d.command.get(j).map(|m| m.header.stamp_ns),
                Stream::ControllerTelemetry => d.controller.get(j).map(|m| m.header.stamp_ns),
                Stream::PlantTruth => d.plant.get(j).map(|m| m.header.stamp_ns),
                Stream::Events => self.events.get(j).map(|e| e.0),
                Stream::Link => d.link.get(j).map(|m| m.header.stamp_ns),
                Stream::SensorWindow => None,
            }
        };
        loop {
            let Some((s, _)) = RECORDED
                .iter()
                .filter_map(|&s| head(s, &i).map(|t| (s, t)))
                .min_by_key(|&(s, t)| (t, s.slot()))
            else {
                return;
            };
            let j = i[s.slot()];
            f(match s {
                Stream::Sensor => Out::Numeric(Message::Sensor(&d.sensor[j])),
                Stream::Command => Out::Numeric(Message::Command(&d.command[j])),
                Stream::ControllerTelemetry => Out::Numeric(Message::Controller(&d.controller[j])),
                Stream::PlantTruth => Out::Numeric(Message::Plant(&d.plant[j])),
                Stream::Events => Out::Event(&self.events[j]),
                Stream::Link => Out::Numeric(Message::Link(&d.link[j])),
                // Not recorded in run.mcap: `head` never picks it.
                Stream::SensorWindow => return,
            });
            i[s.slot()] += 1;
        }
    }
}

/// Sets the nice value of thread `tid` (0: this thread). Best effort: raising a priority
/// again needs CAP_SYS_NICE (root has it), without which it stays where it was.
fn set_nice(tid: i32, nice: i32) {
    let tid = if tid == 0 { this_tid() } else { tid };
    // SAFETY: setpriority on a thread id of this process; failure only leaves it unchanged.
    unsafe { libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice) };
}

/// Lockstep's last batch: this worker thread back at SCHED_OTHER, nice 0 (from nice 19, or
/// the SCHED_FIFO it was hurried at), to finish the run's last work at once.
fn back_to_normal() {
    msr_shared::rt::set_other(0);
    set_nice(0, 0);
}

/// This thread's id.
fn this_tid() -> i32 {
    // SAFETY: gettid has no preconditions.
    unsafe { libc::gettid() }
}

/// Lockstep: the writer and the analysis run at nice 19 beside the loop; when they fall
/// behind ([`LOCKSTEP_BACKLOG`] batches handed on and not worked through), they are raised
/// to nice 0 until they have caught up, so what waits for them stays bounded instead of
/// growing with the run (raising needs CAP_SYS_NICE; lowering again does not).
fn set_workers_nice(shared: &Shared, nice: i32) {
    let fifo = u8::try_from(shared.hurry_fifo.load(Relaxed)).unwrap_or(0);
    for t in &shared.worker_tids {
        let tid = t.load(Relaxed);
        if tid != 0 {
            // Beside a SCHED_FIFO loop a nice value gives nothing: hurry at its priority.
            match (fifo, nice) {
                (0, _) => {}
                (p, 0) => {
                    let _ = msr_shared::rt::set_fifo(tid, p);
                }
                _ => msr_shared::rt::set_other(tid),
            }
            set_nice(tid, nice);
        }
    }
}

/// The file side, on the writer thread: writes until the first error, then only drains.
struct Sink {
    writer: Option<RunWriter>,
    error: Option<McapWriteError>,
}

impl Sink {
    #[inline]
    fn put(
        &mut self,
        shared: &Shared,
        f: impl FnOnce(&mut RunWriter) -> Result<(), McapWriteError>,
    ) {
        if let Some(w) = self.writer.as_mut()
            && let Err(e) = f(w)
        {
            // Said at once: the bench polls for it and stops the run.
            if let Ok(mut slot) = shared.write_error.lock() {
                *slot = Some(e.to_string());
            }
            shared.write_failed.store(true, Relaxed);
            self.error = Some(e);
            self.writer = None;
        }
    }

    /// Writes a batch merged by log time, so every chunk covers one stretch of the run.
    fn write(&mut self, shared: &Shared, batch: &Batch) {
        batch.for_each(|m| match m {
            Out::Numeric(Message::Sensor(x)) => self.put(shared, |w| w.write(x)),
            Out::Numeric(Message::Command(x)) => self.put(shared, |w| w.write(x)),
            Out::Numeric(Message::Controller(x)) => self.put(shared, |w| w.write(x)),
            Out::Numeric(Message::Plant(x)) => self.put(shared, |w| w.write(x)),
            Out::Numeric(Message::Link(x)) => self.put(shared, |w| w.write(x)),
            Out::Numeric(Message::Event(_)) => {}
            Out::Event((log_time, seq, text)) => {
                self.put(shared, |w| w.write_event(*log_time, *seq, text))
            }
        });
    }
}

/// The writer thread: writes what it is handed, flushes at least every
/// [`WriterOptions::flush_interval`], and finishes the file once the receiving thread has
/// gone. In lockstep (`background`) it runs at nice 19 until the last batch (see the
/// module docs).
fn write_loop(
    writer: RunWriter,
    rx: mpsc::Receiver<Arc<Batch>>,
    shared: Arc<Shared>,
    background: bool,
) -> Result<Written, McapWriteError> {
    shared.worker_tids[0].store(this_tid(), Relaxed);
    if background {
        set_nice(0, 19);
    }
    let mut sink = Sink {
        writer: Some(writer),
        error: None,
    };
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(batch) => {
                if background && batch.last {
                    back_to_normal();
                }
                sink.write(&shared, &batch);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        sink.put(&shared, |w| w.flush_if_due().map(|_| ()));
    }
    if let Some(e) = sink.error.take() {
        return Err(e);
    }
    let Some(writer) = sink.writer.take() else {
        unreachable!("the writer is only taken on an error")
    };
    crate::machine::pause_hook::reached(crate::machine::pause_hook::FILE_END);
    // Finishing can fail too (the summary section on a full disk): said at once as well.
    let summary = writer.finish().inspect_err(|e| {
        if let Ok(mut slot) = shared.write_error.lock() {
            *slot = Some(e.to_string());
        }
        shared.write_failed.store(true, Relaxed);
    })?;
    Ok(Written {
        summary,
        cpu: Duration::from_nanos(msr_shared::clock::thread_cpu_ns()),
    })
}

/// The analysis thread: feeds every batch, in the writer's order, to the analyzer. In
/// lockstep (`background`) it runs at nice 19 until the last batch.
fn analyse_loop(
    mut a: Analyzer,
    rx: mpsc::Receiver<Arc<Batch>>,
    shared: Arc<Shared>,
    background: bool,
) -> Analysed {
    shared.worker_tids[1].store(this_tid(), Relaxed);
    if background {
        set_nice(0, 19);
    }
    for batch in rx {
        if background && batch.last {
            back_to_normal();
        }
        batch.for_each(|m| match m {
            Out::Numeric(m) => a.push(m),
            Out::Event((_, _, text)) => a.push(Message::Event(&parse_event(text.as_bytes()))),
        });
    }
    let analysis = a.finish();
    (
        analysis,
        Duration::from_nanos(msr_shared::clock::thread_cpu_ns()),
    )
}

/// What the receiving thread holds: what it has not handed on yet.
struct Store {
    run: RunData,
    events: Vec<EventOut>,
    /// Messages per numeric topic each new list reserves room for.
    reserve: usize,
}

impl Store {
    fn new(reserve: usize) -> Self {
        let mut s = Store {
            run: RunData::default(),
            events: Vec::new(),
            reserve,
        };
        s.reserve_lists();
        s
    }

    fn reserve_lists(&mut self) {
        let n = self.reserve;
        self.run.sensor.reserve(n);
        self.run.command.reserve(n);
        self.run.controller.reserve(n);
        self.run.plant.reserve(n);
    }

    /// Bytes held, roughly.
    fn bytes(&self) -> usize {
        self.run.sensor.len() * size_of::<SensorFrame>()
            + self.run.command.len() * size_of::<Command>()
            + self.run.controller.len() * size_of::<ControllerTelemetry>()
            + self.run.plant.len() * size_of::<PlantTruth>()
            + self.run.link.len() * size_of::<LinkPassage>()
            + self.events.iter().map(|e| e.2.len() + 16).sum::<usize>()
    }

    fn is_empty(&self) -> bool {
        self.run.sensor.is_empty()
            && self.run.command.is_empty()
            && self.run.controller.is_empty()
            && self.run.plant.is_empty()
            && self.run.link.is_empty()
            && self.events.is_empty()
    }

    /// What is held, as a batch; the store starts again empty.
    fn batch(&mut self, last: bool) -> Arc<Batch> {
        let b = Batch {
            data: std::mem::take(&mut self.run),
            events: std::mem::take(&mut self.events),
            last,
        };
        if !last {
            self.reserve_lists();
        }
        Arc::new(b)
    }
}

/// Where the receiving thread hands its batches: the writer and, if on, the analysis.
struct Outlets {
    writer: mpsc::Sender<Arc<Batch>>,
    analysis: Option<mpsc::Sender<Arc<Batch>>>,
    /// Lockstep: the batches handed on that the workers still hold.
    in_flight: VecDeque<std::sync::Weak<Batch>>,
    /// The workers are raised to nice 0 ([`set_workers_nice`]).
    hurried: bool,
}

impl Outlets {
    /// Lockstep: hands on a full hold, raising the workers' priority first if they are
    /// [`LOCKSTEP_BACKLOG`] batches behind, and lowering it again once they are not.
    fn send_hold(&mut self, shared: &Shared, b: Arc<Batch>) {
        self.in_flight.retain(|w| w.strong_count() > 0);
        if !self.hurried && self.in_flight.len() >= LOCKSTEP_BACKLOG {
            self.hurried = true;
            set_workers_nice(shared, 0);
        } else if self.hurried && self.in_flight.len() <= 1 {
            self.hurried = false;
            set_workers_nice(shared, 19);
        }
        self.in_flight.push_back(Arc::downgrade(&b));
        self.send(b);
    }

    fn send(&self, b: Arc<Batch>) {
        // The threads only go away after this one (or on a panic, which their joins
        // report); a failed send cannot lose anything else.
        if let Some(a) = &self.analysis {
            let _ = a.send(b.clone());
        }
        let _ = self.writer.send(b);
    }
}

struct Loop {
    shared: Arc<Shared>,
    store: Store,
    tallies: [Tally; TOPIC_COUNT],
    receive_errors: u64,
    max_batch: usize,
    /// An attached recording's gate (see [`crate::recording::gate`]).
    gate: Option<crate::recording::gate::Gate>,
    /// Lockstep: batches are held until `hand_on_at` bytes have queued.
    lockstep: bool,
    /// [`RecorderOptions::lockstep_hold_bytes`].
    hold_bytes: usize,
    /// Lockstep: the bytes held that hand a batch on (the first hold, then eighths of it).
    hand_on_at: usize,
    /// The next bench event's sequence number; at the end, how many there were.
    bench_seq: u32,
}

impl Loop {
    /// Takes up to `max_batch` samples from `sub`, counts them and their sequence gaps
    /// (topic `slot`, sequence number `seq`) and hands each to `each`; returns how many.
    fn receive_each<T>(
        &mut self,
        sub: &Subscriber<Ipc, T, ()>,
        slot: usize,
        seq: impl Fn(&T) -> u64,
        mut each: impl FnMut(&mut Self, u128, &T),
    ) -> usize
    where
        T: core::fmt::Debug + ZeroCopySend,
    {
        let mut n = 0;
        while n < self.max_batch {
            let sample = match sub.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(_) => {
                    self.receive_errors += 1;
                    break;
                }
            };
            n += 1;
            let msg = sample.payload();
            let publisher = sample.header().publisher_id().value();
            if self.gate.is_none() {
                self.count(slot, publisher, seq(msg));
            }
            each(self, publisher, msg);
        }
        n
    }

    /// Counts one message of topic `slot` that is recorded, and its sequence gap.
    #[inline]
    fn count(&mut self, slot: usize, publisher: u128, seq: u64) {
        let gap = self.tallies[slot].note(publisher, seq);
        if gap > 0 {
            self.shared.gaps.fetch_add(gap, Relaxed);
        }
        self.shared.messages.fetch_add(1, Relaxed);
    }

    /// An attached recording: offers a message to the gate, and records what it passes.
    fn offer(&mut self, m: crate::recording::gate::Owned) {
        use crate::recording::gate::Owned;
        let Some(mut gate) = self.gate.take() else {
            return;
        };
        gate.offer(m, &mut |m| match m {
            Owned::Sensor(p, x) => self.record_numeric(p, &x, |_, _| {}),
            Owned::Command(p, x) => self.record_numeric(p, &x, |_, _| {}),
            Owned::Controller(p, x) => self.record_numeric(p, &x, |s, t| {
                s.cycles.fetch_add(1, Relaxed);
                s.on_controller(t);
            }),
            Owned::Plant(p, x) => self.record_numeric(p, &x, Shared::on_plant),
            Owned::Link(p, x) => self.record_numeric(p, &x, |_, _| {}),
            Owned::Event {
                publisher,
                log_time,
                seq,
                text,
                bench,
            } => {
                if bench {
                    self.tallies[EVENTS].messages += 1;
                    self.shared.messages.fetch_add(1, Relaxed);
                } else {
                    self.count(EVENTS, publisher, u64::from(seq));
                }
                self.event(log_time, seq, text);
            }
        });
        self.shared.attach.store(gate.phase().code(), Relaxed);
        self.gate = Some(gate);
    }

    /// Records a numeric message the gate passed.
    fn record_numeric<T: RecordedMessage + Captured>(
        &mut self,
        publisher: u128,
        msg: &T,
        on_sample: impl Fn(&Shared, &T),
    ) {
        self.count(T::SLOT, publisher, msg.header().seq);
        on_sample(&self.shared, msg);
        self.store.run.push(msg);
    }

    /// Takes the waiting samples of a numeric topic into the store (through the gate of
    /// an attached recording: `own` makes the gate's copy).
    fn drain<T>(
        &mut self,
        sub: &Subscriber<Ipc, T, ()>,
        on_sample: impl Fn(&Shared, &T),
        own: impl Fn(u128, T) -> crate::recording::gate::Owned,
    ) -> usize
    where
        T: RecordedMessage + Captured + core::fmt::Debug + ZeroCopySend,
    {
        self.receive_each(
            sub,
            T::SLOT,
            |m| m.header().seq,
            |lp, publisher, msg| {
                if lp.gate.is_some() {
                    lp.offer(own(publisher, *msg));
                    return;
                }
                on_sample(&lp.shared, msg);
                lp.store.run.push(msg);
            },
        )
    }

    fn event(&mut self, log_time: u64, seq: u32, text: String) {
        self.store.events.push((log_time, seq, text));
    }

    /// Takes the waiting events into the store.
    fn drain_events(&mut self, sub: &Subscriber<Ipc, EventRecord, ()>) -> usize {
        self.receive_each(
            sub,
            EVENTS,
            |e| e.header.seq,
            |lp, publisher, e| {
                let log_time = match e.header.stamp_ns {
                    0 => event_time(&serde_json::from_str(e.text()).unwrap_or_default()),
                    t => t,
                };
                if lp.gate.is_some() {
                    lp.offer(crate::recording::gate::Owned::Event {
                        publisher,
                        log_time,
                        seq: e.header.seq as u32,
                        text: e.text().to_string(),
                        bench: false,
                    });
                    return;
                }
                lp.event(log_time, e.header.seq as u32, e.text().to_string());
            },
        )
    }
}

/// Log time of an event without a header stamp: its `t_ns` field (CLOCK_MONOTONIC, as
/// [`msr_shared::events::event`] sets it), else now.
fn event_time(event: &serde_json::Value) -> u64 {
    event
        .get("t_ns")
        .and_then(serde_json::Value::as_u64)
        .filter(|&t| t != 0)
        .unwrap_or_else(monotonic_ns)
}

/// The iceoryx2 node, services and subscribers the recorder holds, and the file it writes.
type Opened = (
    Node<Ipc>,
    BenchServices,
    (
        Subscriber<Ipc, SensorFrame, ()>,
        Subscriber<Ipc, Command, ()>,
        Subscriber<Ipc, ControllerTelemetry, ()>,
        Subscriber<Ipc, PlantTruth, ()>,
        Subscriber<Ipc, EventRecord, ()>,
        Subscriber<Ipc, LinkPassage, ()>,
    ),
    RunWriter,
);

/// Creates the node, opens the services and their subscribers, and creates the file with
/// the run's metadata written and flushed.
fn open(setup: &Setup) -> Result<Opened, RecorderError> {
    let names = &setup.names;
    let node = create_node(&format!("msr-hil-recorder-{}", names.instance()))?;
    let s = BenchServices::open(&node, names, setup.mode)?;
    let subs = (
        subscriber(&s.sensor, RECORDER_BUFFER, &names.sensor())?,
        subscriber(&s.command, RECORDER_BUFFER, &names.command())?,
        subscriber(
            &s.controller_telemetry,
            RECORDER_BUFFER,
            &names.controller_telemetry(),
        )?,
        subscriber(&s.plant_truth, RECORDER_BUFFER, &names.plant_truth())?,
        subscriber(&s.events, RECORDER_BUFFER, &names.events())?,
        subscriber(&s.link, RECORDER_BUFFER, &names.link())?,
    );
    let mut writer = RunWriter::create_with(&setup.path, setup.options.writer)?;
    for (name, entries) in &setup.metadata {
        writer.write_metadata(name, entries)?;
    }
    writer.flush()?;
    Ok((node, s, subs, writer))
}

/// The writer thread and, with an analyzer, the analysis thread, behind the outlets that
/// hand them batches. A thread that cannot be spawned is reported on `ready`.
fn spawn_workers(
    writer: RunWriter,
    analyzer: Option<Analyzer>,
    shared: &Arc<Shared>,
    lockstep: bool,
    ready: &mpsc::SyncSender<Result<(), RecorderError>>,
) -> Result<Workers, RecorderError> {
    let spawn_err = |e| {
        let _ = ready.send(Err(RecorderError::Spawn(e)));
        RecorderError::Panicked
    };
    let (tx, rx) = mpsc::channel::<Arc<Batch>>();
    let writer_shared = shared.clone();
    let writer = std::thread::Builder::new()
        .name("msr-writer".into())
        .spawn(move || write_loop(writer, rx, writer_shared, lockstep))
        .map_err(spawn_err)?;
    let (analysis_tx, analysis) = match analyzer {
        Some(a) => {
            let (atx, arx) = mpsc::channel::<Arc<Batch>>();
            let analysis_shared = shared.clone();
            let h = std::thread::Builder::new()
                .name("msr-analysis".into())
                .spawn(move || analyse_loop(a, arx, analysis_shared, lockstep))
                .map_err(spawn_err)?;
            (Some(atx), Some(h))
        }
        None => (None, None),
    };
    let outlets = Outlets {
        writer: tx,
        analysis: analysis_tx,
        in_flight: VecDeque::new(),
        hurried: false,
    };
    Ok(Workers {
        outlets,
        writer,
        analysis,
    })
}

/// The worker threads: where batches go, and the joins of both threads.
struct Workers {
    outlets: Outlets,
    writer: JoinHandle<Result<Written, McapWriteError>>,
    analysis: Option<JoinHandle<Analysed>>,
}

/// Lockstep at SCHED_FIFO: this thread above the loop, so the loop never starves it (to
/// be called after the writer and the analysis started: they must not inherit it). The
/// outcome goes to [`RecorderHandle::lockstep_fifo`]; returns the priority asked for.
fn enter_lockstep_fifo(shared: &Shared, options: &RecorderOptions, lockstep: bool) -> Option<u8> {
    let fifo = options.lockstep_fifo.filter(|_| lockstep);
    if let Some(p) = fifo {
        let got = msr_shared::rt::set_fifo(0, p).map(|()| p);
        if got.is_ok() {
            shared.hurry_fifo.store(u32::from(p), Relaxed);
        }
        if let Ok(mut slot) = shared.fifo.lock() {
            *slot = Some(got);
        }
    }
    fifo
}

impl Loop {
    /// The receiving loop's state before its first pass.
    fn new(shared: Arc<Shared>, options: &RecorderOptions, lockstep: bool) -> Self {
        let hold_bytes = options.lockstep_hold_bytes;
        // Lockstep: room for the whole hold (or the whole run, if shorter), reserved up
        // front and again after each hand-over, so the lists never copy themselves to grow
        // while the loop runs. Realtime: each pass's few messages.
        let per_cycle = size_of::<SensorFrame>()
            + size_of::<Command>()
            + size_of::<ControllerTelemetry>()
            + size_of::<PlantTruth>();
        let reserve = match lockstep {
            true => options.expected_messages.min(hold_bytes / per_cycle + 16),
            false => 0,
        };
        let lp = Loop {
            shared,
            store: Store::new(reserve),
            tallies: Default::default(),
            receive_errors: 0,
            max_batch: options.batch.max(1),
            gate: options
                .attach_watchdog_s
                .map(crate::recording::gate::Gate::new),
            lockstep,
            hold_bytes,
            // The first hold, then eighths of it.
            hand_on_at: hold_bytes,
            bench_seq: 0,
        };
        if let Some(g) = &lp.gate {
            lp.shared.attach.store(g.phase().code(), Relaxed);
        }
        lp
    }

    /// One pass over the five subscribers, in topic order; returns how many messages it took.
    fn take_waiting(
        &mut self,
        sensor: &Subscriber<Ipc, SensorFrame, ()>,
        command: &Subscriber<Ipc, Command, ()>,
        controller: &Subscriber<Ipc, ControllerTelemetry, ()>,
        plant: &Subscriber<Ipc, PlantTruth, ()>,
        events: &Subscriber<Ipc, EventRecord, ()>,
        link: &Subscriber<Ipc, LinkPassage, ()>,
    ) -> usize {
        use crate::recording::gate::Owned;
        let mut n = 0;
        n += self.drain(sensor, |_, _| {}, Owned::Sensor);
        n += self.drain(command, |_, _| {}, Owned::Command);
        n += self.drain(
            controller,
            |s, t: &ControllerTelemetry| {
                s.cycles.fetch_add(1, Relaxed);
                s.on_controller(t);
            },
            Owned::Controller,
        );
        n += self.drain(plant, Shared::on_plant, Owned::Plant);
        n += self.drain_events(events);
        n += self.drain(link, |_, _| {}, Owned::Link);
        n
    }

    /// Takes the events the bench logged ([`RecorderHandle::log_event`]), numbered in
    /// order; returns how many.
    fn take_bench_events(&mut self, bench_events: &mpsc::Receiver<serde_json::Value>) -> usize {
        let mut n = 0;
        while let Ok(ev) = bench_events.try_recv() {
            let text = ev.to_string();
            let seq = self.bench_seq;
            self.bench_seq = self.bench_seq.wrapping_add(1);
            n += 1;
            if self.gate.is_some() {
                self.offer(crate::recording::gate::Owned::Event {
                    publisher: 0,
                    log_time: event_time(&ev),
                    seq,
                    text,
                    bench: true,
                });
                continue;
            }
            self.tallies[EVENTS].messages += 1;
            self.shared.messages.fetch_add(1, Relaxed);
            self.event(event_time(&ev), seq, text);
        }
        n
    }

    /// An attached recording: ends the gate if the bench said so
    /// ([`RecorderHandle::end_attached`]), and publishes its phase.
    fn end_attached_if_asked(&mut self) {
        if let Some(g) = &mut self.gate {
            match self.shared.attach_end.swap(0, Relaxed) {
                1 => g.end("the controller's process is gone"),
                2 => g.end("interrupted"),
                3 => g.close("the plant daemon is gone"),
                4 => g.close("no plant time came to end the run"),
                _ => {}
            }
            self.shared.attach.store(g.phase().code(), Relaxed);
        }
    }

    /// After a pass that took `n` messages: realtime hands on every such pass; lockstep
    /// only past the hold limit (the rest goes at the end).
    fn hand_on(&mut self, outlets: &mut Outlets, n: usize) {
        if n > 0 && !self.lockstep {
            outlets.send(self.store.batch(false));
        } else if n > 0 && self.store.bytes() >= self.hand_on_at {
            self.hand_on_at = (self.hold_bytes / LOCKSTEP_BATCH_DIVISOR).max(1);
            self.store.reserve = self.store.reserve.div_ceil(LOCKSTEP_BATCH_DIVISOR);
            outlets.send_hold(&self.shared, self.store.batch(false));
        }
    }

    /// The receiving thread's counts once it has stopped (the file's size and the
    /// workers' CPU come later).
    fn stats(&self, path: PathBuf, started: Instant) -> RecorderStats {
        RecorderStats {
            topics: TOPICS
                .iter()
                .copied()
                .zip(self.tallies.iter().map(|t| TopicStats {
                    messages: t.messages,
                    gaps: t.gaps,
                }))
                .collect(),
            bench_events: u64::from(self.bench_seq),
            receive_errors: self.receive_errors,
            path,
            bytes: 0,
            chunks: 0,
            elapsed: started.elapsed(),
            cpu: Duration::from_nanos(msr_shared::clock::thread_cpu_ns()),
            write_cpu: Duration::ZERO,
            analysis_cpu: Duration::ZERO,
        }
    }
}

/// The receiving thread: opens everything, starts the workers, says so on `ready`, then
/// drains the subscribers (and the bench's own events) until told to stop with nothing
/// left, handing batches on as it goes.
fn record(
    setup: Setup,
    shared: Arc<Shared>,
    ready: mpsc::SyncSender<Result<(), RecorderError>>,
    bench_events: mpsc::Receiver<serde_json::Value>,
) -> Result<Drained, RecorderError> {
    let started = Instant::now();
    let (_node, _services, (sensor, command, controller, plant, events, link), writer) =
        match open(&setup) {
            Ok(x) => x,
            Err(e) => {
                let _ = ready.send(Err(e));
                return Err(RecorderError::Panicked);
            }
        };
    let lockstep = setup.mode == TimeMode::Lockstep;
    let Workers {
        mut outlets,
        writer,
        analysis,
    } = spawn_workers(writer, setup.analyzer, &shared, lockstep, &ready)?;
    let fifo = enter_lockstep_fifo(&shared, &setup.options, lockstep);
    let _ = ready.send(Ok(()));
    let mut lp = Loop::new(shared.clone(), &setup.options, lockstep);
    loop {
        let stopping = shared.stop.load(std::sync::atomic::Ordering::Acquire);
        let mut n = lp.take_waiting(&sensor, &command, &controller, &plant, &events, &link);
        n += lp.take_bench_events(&bench_events);
        lp.end_attached_if_asked();
        lp.hand_on(&mut outlets, n);
        if n == 0 {
            if stopping {
                break;
            }
            std::thread::sleep(setup.options.idle_sleep);
        }
    }
    if fifo.is_some() {
        msr_shared::rt::set_other(0);
    }
    // The last batch (empty if everything went already) tells the threads the run is over.
    debug_assert!(lockstep || lp.store.is_empty());
    outlets.send(lp.store.batch(true));
    drop(outlets);
    let partial = lp.stats(setup.path, started);
    Ok(Drained {
        partial,
        analysis,
        writer,
    })
}
