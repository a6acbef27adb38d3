//! The recorder: a thread of `msr-hil` that subscribes to every service of a bench instance
//! and writes `run.mcap`, off the real-time path.
//!
//! [`Recorder::start`] creates the iceoryx2 node, the five subscribers (with
//! [`RECORDER_BUFFER`]-sample buffers) and the file before it returns, so they exist before
//! any child publishes. The thread then drains all subscribers in turn, encodes and writes,
//! and sleeps about a millisecond whenever a pass finds nothing (it never spins). Messages
//! and sequence gaps are counted per topic as they arrive; [`RecorderHandle::live`] gives a
//! lock-free snapshot for the progress bar. [`RecorderHandle::stop`] drains what remains
//! and finishes the file.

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
use msr_shared::wire::{ControllerStatus, ControllerTelemetry, EventRecord, PlantTruth};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering::Relaxed};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Why the recorder could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// The iceoryx2 node, services or subscribers could not be created.
    #[error("recorder setup failed: {0}")]
    Setup(#[from] ServiceError),
    /// The MCAP file could not be created or written.
    #[error("recorder: {0}")]
    File(#[from] McapWriteError),
    /// The recorder thread could not be spawned.
    #[error("cannot spawn the recorder thread: {0}")]
    Spawn(std::io::Error),
    /// The scenario metadata handed to the recorder does not read back.
    #[error("recorder: {0}")]
    Metadata(#[from] crate::mcap_io::McapReadError),
    /// The recorder thread panicked (a bug).
    #[error("the recorder thread panicked")]
    Panicked,
}

/// Tuning of the recorder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecorderOptions {
    /// File options.
    pub writer: WriterOptions,
    /// Sleep when a pass over the subscribers finds nothing.
    pub idle_sleep: Duration,
    /// Most samples taken from one subscriber per pass (keeps the topics interleaved).
    pub batch: usize,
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
        let mut options = RecorderOptions::default();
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
            true => Some(RunData {
                scenario: scenario_from_metadata(&metadata, path)?,
                metadata: metadata.clone(),
                ..RunData::default()
            }),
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
    thread: Option<JoinHandle<Result<Finished, RecorderError>>>,
}

/// What the recorder thread hands back.
type Finished = (RecorderStats, Option<RunData>);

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
    pub fn stop(mut self) -> Result<RecorderStats, RecorderError> {
        self.stop_inner().map(|(stats, _)| stats)
    }

    /// Like [`RecorderHandle::stop`], and also returns the run as recorded (`None` unless
    /// [`RecorderOptions::capture`] was on).
    pub fn stop_with_run(mut self) -> Result<Finished, RecorderError> {
        self.stop_inner()
    }

    fn stop_inner(&mut self) -> Result<Finished, RecorderError> {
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
        if self.thread.is_some() {
            let _ = self.stop_inner();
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

/// The file side: writes until the first error, then only counts.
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
}

struct Loop {
    shared: Arc<Shared>,
    sink: Sink,
    capture: Option<RunData>,
    tallies: [Tally; TOPIC_COUNT],
    receive_errors: u64,
    batch: usize,
}

impl Loop {
    /// Takes up to `batch` samples from `sub`; returns how many.
    fn drain<T>(&mut self, sub: &Subscriber<Ipc, T, ()>, on_sample: impl Fn(&Shared, &T)) -> usize
    where
        T: RecordedMessage + Captured + core::fmt::Debug + ZeroCopySend,
    {
        let mut n = 0;
        while n < self.batch {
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
            let gap = self.tallies[T::SLOT]
                .note(sample.header().publisher_id().value(), msg.header().seq);
            if gap > 0 {
                self.shared.gaps.fetch_add(gap, Relaxed);
            }
            on_sample(&self.shared, msg);
            self.sink.put(&self.shared, |w| w.write(msg));
            if let Some(run) = self.capture.as_mut() {
                run.push(msg);
            }
        }
        if n > 0 {
            self.shared.messages.fetch_add(n as u64, Relaxed);
        }
        n
    }

    fn drain_events(&mut self, sub: &Subscriber<Ipc, EventRecord, ()>) -> usize {
        let mut n = 0;
        while n < self.batch {
            let sample = match sub.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(_) => {
                    self.receive_errors += 1;
                    break;
                }
            };
            n += 1;
            let e = sample.payload();
            let gap = self.tallies[TOPIC_COUNT - 1]
                .note(sample.header().publisher_id().value(), e.header.seq);
            if gap > 0 {
                self.shared.gaps.fetch_add(gap, Relaxed);
            }
            let log_time = match e.header.stamp_ns {
                0 => event_time(&serde_json::from_str(e.text()).unwrap_or_default()),
                t => t,
            };
            self.sink.put(&self.shared, |w| {
                w.write_event(log_time, e.header.seq as u32, e.text())
            });
            if let Some(run) = self.capture.as_mut() {
                run.events.push(parse_event(e.text().as_bytes()));
            }
        }
        if n > 0 {
            self.shared.messages.fetch_add(n as u64, Relaxed);
        }
        n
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
) -> Result<Finished, RecorderError> {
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
        Ok(x) => {
            let _ = ready.send(Ok(()));
            x
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return Err(RecorderError::Panicked);
        }
    };
    let capture = setup.capture;
    let mut lp = Loop {
        shared: shared.clone(),
        sink: Sink {
            writer: Some(writer),
            error: None,
        },
        capture,
        tallies: Default::default(),
        receive_errors: 0,
        batch: setup.options.batch.max(1),
    };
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
            let log_time = event_time(&ev);
            lp.sink
                .put(&lp.shared, |w| w.write_event(log_time, seq, &text));
            if let Some(run) = lp.capture.as_mut() {
                run.events.push(parse_event(text.as_bytes()));
            }
            n += 1;
        }
        if n == 0 {
            if stopping {
                break;
            }
            lp.sink.put(&lp.shared, |w| w.flush_if_due().map(|_| ()));
            std::thread::sleep(setup.options.idle_sleep);
        }
    }
    if let Some(e) = lp.sink.error.take() {
        return Err(e.into());
    }
    let Some(writer) = lp.sink.writer.take() else {
        return Err(RecorderError::Panicked);
    };
    let summary = writer.finish()?;
    let stats = RecorderStats {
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
        bytes: summary.bytes,
        chunks: summary.chunks,
        elapsed: started.elapsed(),
    };
    Ok((stats, lp.capture))
}
