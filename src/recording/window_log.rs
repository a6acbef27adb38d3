//! `msr-hil run --record-windows`: a debug recording of every register window the
//! realtime plant prepared, in `windows.mcap` beside `run.mcap`.
//!
//! `run.mcap` keeps what the controller read (the entry of each read, `/msr/sensor`, and
//! the telemetry's read instants); this file keeps every window as published (its entries
//! are the read instants the plant computed: all of the look-ahead, or those from the
//! forecast read on; a window the plant continued for a late read is there again, under
//! its `seq`, with more entries), for when the reads themselves are in question. Topic `/msr/sensor_window`, a `ros2msg` schema in CDR like the other topics,
//! so every field plots in Foxglove; zstd chunks. A thread of the bench subscribes before
//! the children start; windows it could not keep up with show as sequence gaps, counted.

use crate::recording::mcap_io::cdr::CdrWriter;
use anyhow::Context;
use msr_shared::services::{ServiceNames, WINDOW_LOG_BUFFER, create_node, open_window};
use msr_shared::wire::SensorWindow;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// The file name in the run folder.
pub const FILE: &str = "windows.mcap";
/// The topic.
pub const TOPIC: &str = "/msr/sensor_window";
/// The schema name.
pub const SCHEMA_NAME: &str = "msr_hil/msg/SensorWindow";
/// The `ros2msg` schema: the window's header and geometry, then one sequence per
/// register (entry i is the read instant `start_ns + i·step_ns`); `amp_status` packs
/// joint 1 in the low byte, joint 2 in the high byte.
pub const SCHEMA: &str = "uint64 seq\nuint64 stamp_ns\nuint64 start_ns\nuint64 start_plant_ns\n\
uint64 step_ns\nuint32 len\nuint32[] resolver_counts_1\nuint32[] resolver_counts_2\n\
int16[] lvdt_code\nuint16[] amp_status\nuint32[] board_flags\n";

/// What the window log wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WindowLogStats {
    /// Windows written.
    pub windows: u64,
    /// Windows missing (sequence gaps: the log could not keep up).
    pub gaps: u64,
}

/// The running window log.
#[derive(Debug)]
pub struct WindowLog {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<anyhow::Result<WindowLogStats>>,
    path: PathBuf,
}

/// Encodes one window as the CDR payload of [`SCHEMA`].
pub fn encode(w: &SensorWindow, out: &mut CdrWriter) {
    let n = (w.len as usize).min(w.entries.len());
    let e = &w.entries[..n];
    out.begin();
    for v in [
        w.header.seq,
        w.header.stamp_ns,
        w.start_ns,
        w.start_plant_ns,
        w.step_ns,
    ] {
        out.put(v.to_le_bytes());
    }
    out.put(w.len.to_le_bytes());
    let len = (n as u32).to_le_bytes();
    out.put(len);
    e.iter()
        .for_each(|x| out.put(x.resolver_counts[0].to_le_bytes()));
    out.put(len);
    e.iter()
        .for_each(|x| out.put(x.resolver_counts[1].to_le_bytes()));
    out.put(len);
    e.iter().for_each(|x| out.put(x.lvdt_code.to_le_bytes()));
    out.put(len);
    e.iter().for_each(|x| {
        out.put((u16::from(x.amp_status[0]) | u16::from(x.amp_status[1]) << 8).to_le_bytes())
    });
    out.put(len);
    e.iter().for_each(|x| out.put(x.board_flags.to_le_bytes()));
}

impl WindowLog {
    /// Subscribes to the register windows of `names` and writes them to `path` until
    /// [`WindowLog::stop`].
    pub fn start(names: &ServiceNames, path: &Path) -> anyhow::Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let p = path.to_path_buf();
        let names = names.clone();
        // iceoryx2's ports stay on the thread that made them; it says when it subscribed.
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let thread = std::thread::Builder::new()
            .name("window-log".into())
            .spawn(move || -> anyhow::Result<WindowLogStats> {
                let ports = (|| -> anyhow::Result<_> {
                    let node = create_node(&format!("msr-hil-windows-{}", names.instance()))?;
                    let service = open_window(&node, &names.sensor_window())?;
                    let sub = msr_shared::services::subscriber(
                        &service,
                        WINDOW_LOG_BUFFER,
                        &names.sensor_window(),
                    )?;
                    Ok((sub, service, node))
                })();
                let (sub, _service, _node) = match ports {
                    Ok(p) => {
                        let _ = ready_tx.send(Ok(()));
                        p
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(format!("{e:#}")));
                        return Err(e);
                    }
                };
                let err = |e: mcap::McapError| anyhow::anyhow!("{}: {e}", p.display());
                let mut w = mcap::WriteOptions::new()
                    .compression(Some(mcap::Compression::Zstd))
                    .compression_threads(0)
                    .profile("ros2")
                    .create(BufWriter::with_capacity(1 << 20, file))
                    .map_err(err)?;
                let schema = w
                    .add_schema(SCHEMA_NAME, "ros2msg", SCHEMA.as_bytes())
                    .map_err(err)?;
                let channel = w
                    .add_channel(schema, TOPIC, "cdr", &BTreeMap::new())
                    .map_err(err)?;
                let mut buf = CdrWriter::with_capacity(64 << 10);
                let mut stats = WindowLogStats::default();
                // The seq and entry count of the last window written.
                let mut last: Option<(u64, u32)> = None;
                loop {
                    let stopping = flag.load(Ordering::Relaxed);
                    let mut any = false;
                    while let Ok(Some(s)) = sub.receive() {
                        any = true;
                        let win = s.payload();
                        if let Some((l, _)) = last
                            && win.header.seq > l + 1
                        {
                            stats.gaps += win.header.seq - l - 1;
                        }
                        // A duplicate from the sensor link is left out; a window continued
                        // for a late read (the same seq, more entries) is written again.
                        if last.is_some_and(|(l, n)| {
                            win.header.seq < l || (win.header.seq == l && win.len <= n)
                        }) {
                            continue;
                        }
                        let again = last.is_some_and(|(l, _)| l == win.header.seq);
                        last = Some((win.header.seq, win.len));
                        encode(win, &mut buf);
                        let header = mcap::records::MessageHeader {
                            channel_id: channel,
                            sequence: win.header.seq as u32,
                            log_time: win.header.stamp_ns,
                            publish_time: win.header.stamp_ns,
                        };
                        w.write_to_known_channel(&header, buf.bytes())
                            .map_err(err)?;
                        if !again {
                            stats.windows += 1;
                        }
                    }
                    if stopping {
                        break;
                    }
                    if !any {
                        std::thread::sleep(std::time::Duration::from_micros(200));
                    }
                }
                w.finish().map_err(err)?;
                Ok(stats)
            })
            .context("cannot start the window-log thread")?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => anyhow::bail!("the window log cannot subscribe: {e}"),
            Err(_) => anyhow::bail!("the window-log thread ended before it subscribed"),
        }
        Ok(Self {
            stop,
            thread,
            path: path.to_path_buf(),
        })
    }

    /// Takes the last windows, finishes the file and says what it wrote.
    pub fn stop(self) -> anyhow::Result<WindowLogStats> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the window-log thread panicked"))?
            .with_context(|| format!("cannot finish {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::wire::{Header, RegisterEntry};

    #[test]
    fn a_window_encodes_as_its_schema_says() {
        let mut w = SensorWindow {
            header: Header {
                seq: 3,
                stamp_ns: 9,
            },
            start_ns: 100,
            start_plant_ns: 50,
            step_ns: 1_000,
            len: 2,
            ..SensorWindow::default()
        };
        w.entries[1] = RegisterEntry {
            resolver_counts: [7, 8],
            lvdt_code: -2,
            amp_status: [1, 5],
            board_flags: 4,
        };
        let mut out = CdrWriter::with_capacity(256);
        encode(&w, &mut out);
        let b = out.bytes();
        let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap());
        let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        // 4-byte encapsulation header, then the fields aligned from its end.
        assert_eq!((u64_at(4), u64_at(12), u64_at(36)), (3, 9, 1_000));
        assert_eq!(u32_at(44), 2, "len");
        assert_eq!(
            (u32_at(48), u32_at(52), u32_at(56)),
            (2, 0, 7),
            "resolver 1"
        );
        assert_eq!(
            (u32_at(60), u32_at(64), u32_at(68)),
            (2, 0, 8),
            "resolver 2"
        );
        assert_eq!(u32_at(72), 2);
        assert_eq!(i16::from_le_bytes([b[78], b[79]]), -2, "lvdt");
        assert_eq!(u32_at(80), 2);
        assert_eq!(u16::from_le_bytes([b[86], b[87]]), 1 | 5 << 8, "amp status");
        assert_eq!(u32_at(88), 2);
        assert_eq!(u32_at(96), 4, "board flags");
        assert_eq!(b.len(), 100);
    }
}
