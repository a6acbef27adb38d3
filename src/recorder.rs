//! The recorder: two threads of `msr-hil` that subscribe to every service of a bench
//! instance and write `run.mcap`, off the real-time path.
//!
//! [`Recorder::start`] creates the iceoryx2 node, the five subscribers (with
//! [`RECORDER_BUFFER`]-sample buffers) and the file before it returns, so they exist before
//! any child publishes. The receiving thread then drains all subscribers in turn and
//! sleeps about a millisecond whenever a pass finds nothing (it never spins). Messages
//! and sequence gaps are counted per topic as they arrive; [`RecorderHandle::live`] gives a
//! lock-free snapshot for the progress bar. It keeps every message as a [`RunData`] (the
//! capture, [`RecorderOptions::capture`]) and hands them to the writer thread, which
//! encodes, compresses and writes them, merged by log time.
//!
//! * Realtime: the writer is handed every pass and flushes at least once a second, so a
//!   killed bench loses at most the last second (`msr-hil recover`).
//! * Lockstep: the loop's two processes keep both cores busy (each waits for the other a
//!   few µs, spinning; they block only when the other is late, see `msr_shared::wake`),
//!   so any work beside them is wall time of the run (measured on the 10 s paper
//!   run: writing alongside cost the loop ~40 ms, ~30 %, even at nice 19). The writer is
//!   handed the messages only at the end, or (then writing at nice 19) whenever
//!   [`RecorderOptions::lockstep_hold_bytes`] (256 MB, ~2.5 min of the paper scenario's
//!   plant time) have queued; until then the file holds only its header. Lockstep runs
//!   are deterministic: a run whose bench was killed can be run again.
//!
//! [`RecorderHandle::stop_receiving`] drains what remains and returns the capture while
//! the writer finishes the file, so the bench analyses the run meanwhile;
//! [`RecorderHandle::stop`] waits for both.

use crate::mcap_io::reader::{parse_event, scenario_from_metadata};
use crate::mcap_io::writer::{Compression, RunWriter, TOPICS, WriterOptions};
use crate::mcap_io::{
    McapWriteError, MetadataMap, RUN_METADATA, RecordedMessage, TOPIC_COUNT, scenario_metadata,
};
use crate::run_data::{Captured, RunData, TopicStats};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use msr_shared::Scenario;
use msr_shared::clock::monotonic_ns;
use msr_shared::config::TimeMode;
use msr_shared::services::{
    BenchServices, Ipc, RECORDER_BUFFER, ServiceError, ServiceNames, create_node, subscriber,
};
use msr_shared::wire::{
    Command, ControllerStatus, ControllerTelemetry, EventRecord, PlantTruth, SensorFrame,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering::Relaxed};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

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
    Metadata(crate::mcap_io::McapReadError),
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

impl From<crate::mcap_io::McapReadError> for RecorderError {
    fn from(e: crate::mcap_io::McapReadError) -> Self {
        Self::Metadata(e)
    }
}

/// Lockstep: the writer holds up to this much before writing (~2.5 min of the paper
/// scenario's plant time at 2 kHz).
pub const LOCKSTEP_HOLD_BYTES: usize = 256 << 20;

/// Most messages per topic the capture reserves room for up front (~1.3 GB of address
/// space for the four topics; pages are only touched as messages arrive).
pub const CAPTURE_RESERVE_MAX: usize = 1 << 21;

/// Tuning of the recorder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecorderOptions {
    /// File options.
    pub writer: WriterOptions,
    /// Sleep when a pass over the subscribers finds nothing.
    pub idle_sleep: Duration,
    /// Most samples taken from one subscriber per pass (keeps the topics interleaved).
    pub batch: usize,
    /// Lockstep: how much the writer holds before it writes (see the module docs).
    pub lockstep_hold_bytes: usize,
    /// Messages per numeric topic the run is expected to have (the capture reserves
    /// room for them up to [`CAPTURE_RESERVE_MAX`], so it never copies itself to grow
    /// while the loop runs); 0 if unknown.
    pub expected_messages: usize,
    /// Also keep every recorded message in memory as a [`RunData`], returned by
    /// [`RecorderHandle::stop_with_run`], so the bench can analyse the run without decoding
    /// the file again. It holds exactly what was written (the tests compare it with
    /// [`crate::mcap_io::reader::read_run`] of the file).
    pub capture: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            writer: WriterOptions::default(),
            idle_sleep: Duration::from_millis(1),
            batch: 1024,
            lockstep_hold_bytes: LOCKSTEP_HOLD_BYTES,
            expected_messages: 0,
            capture: true,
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
    /// Writing the file failed (the recorder keeps draining, but stops writing).
    pub write_failed: bool,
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

/// Starts the recorder thread.
#[derive(Debug)]
pub struct Recorder;

impl Recorder {
    /// Starts recording instance `names` (services opened with the QoS of `mode`) into
    /// `path`, with metadata records `scenario` (its TOML) and `run` (`run`'s entries),
    /// chunks compressed with `compression` (`None`: [`Compression::for_mode`]).
    /// Returns once the subscribers exist and the file is created.
    pub fn start(
        names: &ServiceNames,
        mode: TimeMode,
        path: &Path,
        scenario: &Scenario,
        run: BTreeMap<String, String>,
        compression: Option<Compression>,
    ) -> Result<RecorderHandle, RecorderError> {
        let mut metadata = MetadataMap::new();
        let (name, entries) = scenario_metadata(scenario);
        metadata.insert(name, entries);
        metadata.insert(RUN_METADATA.to_string(), run);
        let mut options = RecorderOptions {
            // One message per topic per control cycle, k = 0..=N, and a little slack.
            expected_messages: usize::try_from(scenario.cycles()).unwrap_or(0) + 16,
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
        // The in-memory copy starts as the file does: its metadata, and the scenario read
        // back from it exactly as the reader will.
        let capture = match options.capture {
            true => {
                let n = options.expected_messages.min(CAPTURE_RESERVE_MAX);
                Some(RunData {
                    scenario: scenario_from_metadata(&metadata, path)?,
                    metadata: metadata.clone(),
                    sensor: Vec::with_capacity(n),
                    command: Vec::with_capacity(n),
                    controller: Vec::with_capacity(n),
                    plant: Vec::with_capacity(n),
                    events: Vec::new(),
                })
            }
            false => None,
        };
        let setup = Setup {
            names: names.clone(),
            mode,
            path: path.to_path_buf(),
            metadata,
            options,
            capture,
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

/// What the recorder thread hands back.
type Finished = (RecorderStats, Option<RunData>);

/// What the receiving thread hands back when it has drained everything: its counts, its
/// copy of the run (shared with the writer thread, which may still be writing from it),
/// and the writer thread still finishing the file.
struct Drained {
    partial: RecorderStats,
    capture: Option<Arc<RunData>>,
    writer: JoinHandle<Result<Written, McapWriteError>>,
}

/// What the writer thread hands back.
struct Written {
    summary: crate::mcap_io::WriteSummary,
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
        self.stop_with_run().map(|(stats, _)| stats)
    }

    /// Like [`RecorderHandle::stop`], and also returns the run as recorded (`None` unless
    /// [`RecorderOptions::capture`] was on).
    pub fn stop_with_run(self) -> Result<Finished, RecorderError> {
        let (finishing, capture) = self.stop_receiving()?;
        let stats = finishing.finish()?;
        // The writer has finished, so this is the only reference left.
        let run = capture.map(|a| Arc::try_unwrap(a).unwrap_or_else(|a| (*a).clone()));
        Ok((stats, run))
    }

    /// Drains what the children published and closes the subscribers; returns the run as
    /// recorded and the file still being finished by the writer thread, so the caller can
    /// analyse the run meanwhile. The file is complete once [`FileFinishing::finish`]
    /// returns.
    pub fn stop_receiving(
        mut self,
    ) -> Result<(FileFinishing, Option<Arc<RunData>>), RecorderError> {
        let d = self.stop_inner()?;
        Ok((
            FileFinishing {
                partial: d.partial,
                writer: Some(d.writer),
            },
            d.capture,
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
    capture: Option<RunData>,
}

/// Per-topic accounting: messages, and gaps per publisher (a new publisher, or a `seq`
/// that goes backwards, starts a new count, as in [`crate::run_data::sequence_gaps`]).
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
            self.error = Some(e);
            self.writer = None;
            shared.write_failed.store(true, Relaxed);
        }
    }

    /// Writes `lists[from..]` merged by log time, so every chunk covers one stretch of
    /// the run (each topic keeps its own order).
    fn write_merged(&mut self, shared: &Shared, lists: &RunData, events: &[EventOut], from: Sent) {
        let mut i = from;
        loop {
            // The topic whose next message is earliest (ties: topic order).
            let heads = [
                lists.sensor.get(i[0]).map(|m| m.header.stamp_ns),
                lists.command.get(i[1]).map(|m| m.header.stamp_ns),
                lists.controller.get(i[2]).map(|m| m.header.stamp_ns),
                lists.plant.get(i[3]).map(|m| m.header.stamp_ns),
                events.get(i[4]).map(|e| e.0),
            ];
            let Some((k, _)) = heads
                .iter()
                .enumerate()
                .filter_map(|(k, t)| t.map(|t| (k, t)))
                .min_by_key(|&(k, t)| (t, k))
            else {
                return;
            };
            match k {
                0 => self.put(shared, |w| w.write(&lists.sensor[i[0]])),
                1 => self.put(shared, |w| w.write(&lists.command[i[1]])),
                2 => self.put(shared, |w| w.write(&lists.controller[i[2]])),
                3 => self.put(shared, |w| w.write(&lists.plant[i[3]])),
                _ => {
                    let (log_time, seq, text) = &events[i[4]];
                    self.put(shared, |w| w.write_event(*log_time, *seq, text));
                }
            }
            i[k] += 1;
        }
    }
}

/// An event as it is written: log time, sequence, JSON text.
type EventOut = (u64, u32, String);

/// How far into each list (sensor, command, controller, plant, events) the writer has
/// been handed the messages.
type Sent = [usize; TOPIC_COUNT];

/// What the receiving thread hands the writer thread.
enum ToWriter {
    /// New messages: per topic in arrival order (`data.events` unused).
    Batch {
        data: Box<RunData>,
        events: Vec<EventOut>,
    },
    /// The end: the rest of the capture, from `from` on.
    Tail {
        run: Arc<RunData>,
        events: Vec<EventOut>,
        from: Sent,
    },
}

/// Sets this thread's nice value (failure, e.g. raising it back without CAP_SYS_NICE,
/// leaves it as it was).
fn set_nice(nice: i32) {
    // SAFETY: setpriority on this thread's own tid.
    unsafe { libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, nice) };
}

/// The writer thread: writes what it is handed, flushes at least every
/// [`WriterOptions::flush_interval`], and finishes the file once the receiving thread has
/// gone. In lockstep (`background`) it is handed everything at the end, or once
/// [`RecorderOptions::lockstep_hold_bytes`] have queued (see the module docs), and writes
/// such a batch, during the loop, at nice 19. The end (the tail) comes after the loop and
/// is written at nice 0: at nice 19 beside other load (two busy loops on the two cores)
/// the writer got ~1.5 % of a core, and finishing the 10 s paper run's file took 7–14 s.
/// After a batch, going back to nice 0 needs CAP_SYS_NICE; without it the tail is
/// written at nice 19 too.
fn write_loop(
    writer: RunWriter,
    rx: mpsc::Receiver<ToWriter>,
    shared: Arc<Shared>,
    background: bool,
) -> Result<Written, McapWriteError> {
    let mut sink = Sink {
        writer: Some(writer),
        error: None,
    };
    let mut lowered = false;
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(ToWriter::Batch { data, events }) => {
                if background && !lowered {
                    set_nice(19);
                    lowered = true;
                }
                sink.write_merged(&shared, &data, &events, [0; TOPIC_COUNT])
            }
            Ok(ToWriter::Tail { run, events, from }) => {
                if lowered {
                    set_nice(0);
                }
                sink.write_merged(&shared, &run, &events, from)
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
    let summary = writer.finish()?;
    Ok(Written {
        summary,
        cpu: Duration::from_nanos(msr_shared::clock::thread_cpu_ns()),
    })
}

/// What the receiving thread holds: with the capture on, everything received (the
/// capture is these lists; the writer is handed copies of their new part, or at the end
/// the lists themselves, shared); with it off, what the writer has not been handed yet.
struct Store {
    run: RunData,
    events: Vec<EventOut>,
    sent: Sent,
    capture: bool,
}

impl Store {
    /// How long each list is (sensor, command, controller, plant, events).
    fn lens(&self) -> Sent {
        [
            self.run.sensor.len(),
            self.run.command.len(),
            self.run.controller.len(),
            self.run.plant.len(),
            self.events.len(),
        ]
    }

    /// Bytes received and not yet handed to the writer, roughly.
    fn unsent_bytes(&self) -> usize {
        let s = &self.sent;
        (self.run.sensor.len() - s[0]) * size_of::<SensorFrame>()
            + (self.run.command.len() - s[1]) * size_of::<Command>()
            + (self.run.controller.len() - s[2]) * size_of::<ControllerTelemetry>()
            + (self.run.plant.len() - s[3]) * size_of::<PlantTruth>()
            + self.events[s[4]..]
                .iter()
                .map(|e| e.2.len() + 16)
                .sum::<usize>()
    }

    fn has_unsent(&self) -> bool {
        self.lens() != self.sent
    }

    /// The unsent part as a batch: copied when the capture keeps it, moved otherwise.
    fn batch(&mut self) -> ToWriter {
        if !self.capture {
            return ToWriter::Batch {
                data: Box::new(RunData {
                    sensor: std::mem::take(&mut self.run.sensor),
                    command: std::mem::take(&mut self.run.command),
                    controller: std::mem::take(&mut self.run.controller),
                    plant: std::mem::take(&mut self.run.plant),
                    ..RunData::default()
                }),
                events: std::mem::take(&mut self.events),
            };
        }
        let s = self.sent;
        let msg = ToWriter::Batch {
            data: Box::new(RunData {
                sensor: self.run.sensor[s[0]..].to_vec(),
                command: self.run.command[s[1]..].to_vec(),
                controller: self.run.controller[s[2]..].to_vec(),
                plant: self.run.plant[s[3]..].to_vec(),
                ..RunData::default()
            }),
            events: self.events[s[4]..].to_vec(),
        };
        self.sent = self.lens();
        msg
    }
}

struct Loop {
    shared: Arc<Shared>,
    store: Store,
    tallies: [Tally; TOPIC_COUNT],
    receive_errors: u64,
    max_batch: usize,
}

impl Loop {
    /// Takes up to `max_batch` samples from `sub`, counts them and their sequence gaps
    /// (topic `slot`, sequence number `seq`) and hands each to `each`; returns how many.
    fn receive_each<T>(
        &mut self,
        sub: &Subscriber<Ipc, T, ()>,
        slot: usize,
        seq: impl Fn(&T) -> u64,
        mut each: impl FnMut(&mut Self, &T),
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
            let gap = self.tallies[slot].note(sample.header().publisher_id().value(), seq(msg));
            if gap > 0 {
                self.shared.gaps.fetch_add(gap, Relaxed);
            }
            each(self, msg);
        }
        if n > 0 {
            self.shared.messages.fetch_add(n as u64, Relaxed);
        }
        n
    }

    /// Takes the waiting samples of a numeric topic into the store.
    fn drain<T>(&mut self, sub: &Subscriber<Ipc, T, ()>, on_sample: impl Fn(&Shared, &T)) -> usize
    where
        T: RecordedMessage + Captured + core::fmt::Debug + ZeroCopySend,
    {
        self.receive_each(
            sub,
            T::SLOT,
            |m| m.header().seq,
            |lp, msg| {
                on_sample(&lp.shared, msg);
                lp.store.run.push(msg);
            },
        )
    }

    fn event(&mut self, log_time: u64, seq: u32, text: String) {
        if self.store.capture {
            self.store.run.events.push(parse_event(text.as_bytes()));
        }
        self.store.events.push((log_time, seq, text));
    }

    /// Takes the waiting events into the store.
    fn drain_events(&mut self, sub: &Subscriber<Ipc, EventRecord, ()>) -> usize {
        self.receive_each(
            sub,
            TOPIC_COUNT - 1,
            |e| e.header.seq,
            |lp, e| {
                let log_time = match e.header.stamp_ns {
                    0 => event_time(&serde_json::from_str(e.text()).unwrap_or_default()),
                    t => t,
                };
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

fn record(
    setup: Setup,
    shared: Arc<Shared>,
    ready: mpsc::SyncSender<Result<(), RecorderError>>,
    bench_events: mpsc::Receiver<serde_json::Value>,
) -> Result<Drained, RecorderError> {
    let started = Instant::now();
    let opened = (|| -> Result<_, RecorderError> {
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
        );
        let mut writer = RunWriter::create_with(&setup.path, setup.options.writer)?;
        for (name, entries) in &setup.metadata {
            writer.write_metadata(name, entries)?;
        }
        writer.flush()?;
        Ok((node, s, subs, writer))
    })();
    let (_node, _services, (sensor, command, controller, plant, events), writer) = match opened {
        Ok(x) => x,
        Err(e) => {
            let _ = ready.send(Err(e));
            return Err(RecorderError::Panicked);
        }
    };
    let (tx, rx) = mpsc::channel::<ToWriter>();
    let writer_shared = shared.clone();
    let lockstep = setup.mode == TimeMode::Lockstep;
    let writer = match std::thread::Builder::new()
        .name("msr-writer".into())
        .spawn(move || write_loop(writer, rx, writer_shared, lockstep))
    {
        Ok(h) => h,
        Err(e) => {
            let _ = ready.send(Err(RecorderError::Spawn(e)));
            return Err(RecorderError::Panicked);
        }
    };
    let _ = ready.send(Ok(()));
    let capture = setup.capture.is_some();
    let mut lp = Loop {
        shared: shared.clone(),
        store: Store {
            run: setup.capture.unwrap_or_default(),
            events: Vec::new(),
            sent: [0; TOPIC_COUNT],
            capture,
        },
        tallies: Default::default(),
        receive_errors: 0,
        max_batch: setup.options.batch.max(1),
    };
    let hold_bytes = setup.options.lockstep_hold_bytes;
    let mut bench_seq: u32 = 0;
    loop {
        let stopping = shared.stop.load(std::sync::atomic::Ordering::Acquire);
        let mut n = 0;
        n += lp.drain(&sensor, |_, _| {});
        n += lp.drain(&command, |_, _| {});
        n += lp.drain(&controller, |s, t: &ControllerTelemetry| {
            s.cycles.fetch_add(1, Relaxed);
            s.on_controller(t);
        });
        n += lp.drain(&plant, Shared::on_plant);
        n += lp.drain_events(&events);
        while let Ok(ev) = bench_events.try_recv() {
            let text = ev.to_string();
            let seq = bench_seq;
            bench_seq = bench_seq.wrapping_add(1);
            lp.tallies[TOPIC_COUNT - 1].messages += 1;
            lp.shared.messages.fetch_add(1, Relaxed);
            lp.event(event_time(&ev), seq, text);
            n += 1;
        }
        // Realtime: hand the writer every pass. Lockstep: only past the hold limit (the
        // rest goes at the end).
        if n > 0 && (!lockstep || lp.store.unsent_bytes() >= hold_bytes) {
            // The writer only goes away after this thread (or on a panic, which its join
            // reports); a failed send cannot lose anything else.
            let _ = tx.send(lp.store.batch());
        }
        if n == 0 {
            if stopping {
                break;
            }
            std::thread::sleep(setup.options.idle_sleep);
        }
    }
    let capture = if lp.store.capture {
        let run = Arc::new(std::mem::take(&mut lp.store.run));
        let _ = tx.send(ToWriter::Tail {
            run: run.clone(),
            events: std::mem::take(&mut lp.store.events),
            from: lp.store.sent,
        });
        Some(run)
    } else {
        if lp.store.has_unsent() {
            let _ = tx.send(lp.store.batch());
        }
        None
    };
    drop(tx);
    let partial = RecorderStats {
        topics: TOPICS
            .iter()
            .copied()
            .zip(lp.tallies.iter().map(|t| TopicStats {
                messages: t.messages,
                gaps: t.gaps,
            }))
            .collect(),
        bench_events: u64::from(bench_seq),
        receive_errors: lp.receive_errors,
        path: setup.path,
        bytes: 0,
        chunks: 0,
        elapsed: started.elapsed(),
        cpu: Duration::from_nanos(msr_shared::clock::thread_cpu_ns()),
        write_cpu: Duration::ZERO,
    };
    Ok(Drained {
        partial,
        capture,
        writer,
    })
}
