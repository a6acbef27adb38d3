//! Writer → reader round trips, truncation and recovery.

use super::schemas::tests::filled;
use super::*;
use crate::run_data::{RunData, topics};
use msr_shared::Scenario;
use msr_shared::wire::{Command, ControllerTelemetry, Header, PlantTruth, SensorFrame};
use msr_testkit::temp_dir::TempDir;
use std::path::Path;
use std::time::Duration;

/// A fresh, empty directory for one test, removed when dropped (kept if the test fails).
pub(crate) fn test_dir(name: &str) -> TempDir {
    TempDir::new(&format!("msr-mcap-{}-{name}", std::process::id())).unwrap()
}

fn header(i: usize) -> Header {
    Header {
        seq: i as u64,
        stamp_ns: 5_000_000_000 + i as u64 * 500_000,
    }
}

/// `n` messages of every numeric topic with pseudo-random field bits and increasing
/// headers, and an event every 100 cycles.
pub(crate) fn sample_run(n: usize) -> RunData {
    let mut r = RunData::default();
    for i in 0..n {
        let seed = i as u64 * 8;
        let mut s: SensorFrame = filled(seed);
        s.header = header(i);
        let mut c: Command = filled(seed + 1);
        c.header = header(i);
        let mut t: ControllerTelemetry = filled(seed + 2);
        t.header = header(i);
        let mut p: PlantTruth = filled(seed + 3);
        p.header = header(i);
        r.sensor.push(s);
        r.command.push(c);
        r.controller.push(t);
        r.plant.push(p);
        if i % 100 == 0 {
            r.events
                .push(serde_json::json!({"source": "test", "kind": "tick", "i": i}));
        }
    }
    r
}

/// Writes `run` interleaved as the recorder would, without finishing.
pub(crate) fn write_messages(w: &mut RunWriter, run: &RunData) {
    let mut events = run.events.iter();
    for i in 0..run.sensor.len() {
        w.write(&run.sensor[i]).unwrap();
        w.write(&run.command[i]).unwrap();
        w.write(&run.controller[i]).unwrap();
        w.write(&run.plant[i]).unwrap();
        if i % 100 == 0
            && let Some(e) = events.next()
        {
            w.write_event(header(i).stamp_ns, i as u32, &e.to_string())
                .unwrap();
        }
    }
}

fn encoded<T: CdrMessage>(v: &[T]) -> Vec<Vec<u8>> {
    v.iter()
        .map(|m| {
            let mut w = cdr::CdrWriter::default();
            m.encode(&mut w);
            w.bytes().to_vec()
        })
        .collect()
}

/// `got` is bit-for-bit the first `got.len()` messages of `want`, topic by topic.
fn assert_prefix(got: &RunData, want: &RunData) {
    fn prefix<T: CdrMessage>(got: &[T], want: &[T], what: &str) {
        assert!(
            got.len() <= want.len(),
            "{what}: more messages than written"
        );
        assert_eq!(encoded(got), encoded(&want[..got.len()]), "{what}");
    }
    prefix(&got.sensor, &want.sensor, "sensor");
    prefix(&got.command, &want.command, "command");
    prefix(&got.controller, &want.controller, "controller");
    prefix(&got.plant, &want.plant, "plant");
    assert_eq!(got.events[..], want.events[..got.events.len()]);
}

fn run_meta() -> std::collections::BTreeMap<String, String> {
    [
        ("mode", "lockstep"),
        ("instance", "t-1"),
        ("started", "2024"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

fn write_file(path: &Path, run: &RunData, opts: WriterOptions) -> WriteSummary {
    let mut w = RunWriter::create_with(path, opts).unwrap();
    w.write_scenario(&Scenario::default()).unwrap();
    w.write_metadata(RUN_METADATA, &run_meta()).unwrap();
    write_messages(&mut w, run);
    w.finish().unwrap()
}

fn small_chunks(compression: Compression) -> WriterOptions {
    WriterOptions {
        flush_interval: Duration::from_secs(3600),
        chunk_bytes: 64 << 10,
        compression,
        ..WriterOptions::default()
    }
}

const ALL_COMPRESSIONS: [Compression; 3] = [Compression::Zstd, Compression::Lz4, Compression::None];

#[test]
fn a_written_run_reads_back_bit_exact_with_metadata() {
    for c in ALL_COMPRESSIONS {
        roundtrip(c);
    }
}

fn roundtrip(compression: Compression) {
    let d = test_dir(&format!("roundtrip-{}", compression.name()));
    let path = d.join("run.mcap");
    let want = sample_run(3000);
    let opts = WriterOptions {
        compression,
        ..WriterOptions::default()
    };
    let summary = write_file(&path, &want, opts);
    assert_eq!(summary.messages[topics::SENSOR], 3000);
    assert_eq!(summary.messages[topics::EVENTS], 30);
    assert!(summary.bytes > 0);

    let got = read_run(&path).unwrap();
    assert_eq!(got.sensor.len(), 3000);
    assert_eq!(got.controller.len(), 3000);
    assert_eq!(got.events.len(), 30);
    assert_prefix(&got, &want);
    assert_eq!(got.scenario, Some(Scenario::default()));
    assert_eq!(got.metadata[RUN_METADATA], run_meta());
    assert!(got.metadata[SCENARIO_METADATA][SCENARIO_TOML_KEY].contains("duration_s"));
    assert_eq!(got.dropped_messages(), 0);
    assert_eq!(got.recorded_messages(), 4 * 3000 + 30);

    // The file indexes and counts through the standard summary, as Foxglove reads it.
    let bytes = std::fs::read(&path).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    let want_name = match compression {
        Compression::None => "",
        c => c.name(),
    };
    assert!(
        s.chunk_indexes.iter().all(|c| c.compression == want_name),
        "{compression:?}"
    );
    // The cheap check the bench runs on its own files agrees, and sees a wrong count.
    let counts = got
        .stats()
        .into_iter()
        .map(|(t, s)| (t, s.messages))
        .collect();
    verify_counts(&path, &counts).unwrap();
    let mut wrong = counts.clone();
    *wrong.get_mut(topics::PLANT).unwrap() += 1;
    let e = verify_counts(&path, &wrong).unwrap_err().to_string();
    assert!(
        e.contains("/msr/plant has 3000 messages, the recorder wrote 3001"),
        "{e}"
    );
    let stats = s.stats.unwrap();
    assert_eq!(stats.message_count, 4 * 3000 + 30);
    assert_eq!(stats.metadata_count, 2);
    let ch = s
        .channels
        .values()
        .find(|c| c.topic == topics::CONTROLLER)
        .unwrap();
    let schema = ch.schema.as_ref().unwrap();
    assert_eq!(schema.name, "msr_hil/msg/ControllerTelemetry");
    assert_eq!(schema.encoding, "ros2msg");
    assert_eq!(ch.message_encoding, "cdr");
    assert_eq!(
        std::str::from_utf8(&schema.data).unwrap(),
        ControllerTelemetry::schema()
    );
    let ev = s
        .channels
        .values()
        .find(|c| c.topic == topics::EVENTS)
        .unwrap();
    assert_eq!(ev.message_encoding, "json");
    // log time = header stamp, sequence = header seq.
    let m = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .find(|m| m.channel.topic == topics::PLANT && m.sequence == 17)
        .unwrap();
    assert_eq!(m.log_time, header(17).stamp_ns);
    assert_eq!(m.publish_time, header(17).stamp_ns);
}

#[test]
fn unfinished_and_foreign_files_give_clear_errors() {
    let d = test_dir("errors");
    let path = d.join("run.mcap");
    write_file(&path, &sample_run(500), small_chunks(Compression::Zstd));
    let bytes = std::fs::read(&path).unwrap();
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_run(&cut).unwrap_err();
    assert!(matches!(e, McapReadError::Truncated { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("truncated") && msg.contains("msr-hil recover") && msg.contains(" -o "),
        "the hint shows the real syntax: {msg}"
    );
    assert!(msg.contains("cut.mcap"), "{msg}");
    // The bench's cheap check of its own files says the same.
    let none = std::collections::BTreeMap::new();
    let e = verify_counts(&cut, &none).unwrap_err();
    assert!(matches!(e, McapReadError::Truncated { .. }), "{e}");

    let junk = d.join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    let e = read_run(&junk).unwrap_err();
    assert!(matches!(e, McapReadError::NotMcap { .. }), "{e}");
    let e = verify_counts(&junk, &none).unwrap_err();
    assert!(matches!(e, McapReadError::NotMcap { .. }), "{e}");
    let e = recover(&junk, &d.join("out.mcap")).unwrap_err();
    assert!(e.to_string().contains("is not an MCAP file"), "{e}");
    assert!(recover(&d.join("missing.mcap"), &d.join("out.mcap")).is_err());
    let e = recover(&path, &path).unwrap_err();
    assert!(matches!(e, RecoverError::SameFile { .. }), "{e}");

    // A flipped byte inside a chunk is a CRC failure, reported as damage.
    let mut bad = bytes.clone();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    let c = &s.chunk_indexes[1];
    bad[(c.chunk_start_offset + c.chunk_length / 2) as usize] ^= 0x40;
    let badp = d.join("bad.mcap");
    std::fs::write(&badp, &bad).unwrap();
    let e = read_run(&badp).unwrap_err();
    assert!(matches!(e, McapReadError::Corrupt { .. }), "{e}");
    assert!(e.to_string().contains(" -o <fixed.mcap>"), "{e}");
    // recover skips the damaged chunk and keeps the others, and says what that cost: the
    // input is complete, so its statistics count what is missing.
    let counts = chunk_message_counts(&bytes, &s);
    assert!(counts[1] > 0);
    let r = recover(&badp, &d.join("fixed-bad.mcap")).unwrap();
    assert_eq!(r.damaged_chunks, 1, "{r}");
    assert_eq!(r.chunks as usize, s.chunk_indexes.len() - 1, "{r}");
    assert_eq!(r.lost_messages(), Some(counts[1] as u64), "{r}");
    assert_eq!(r.damaged_chunk_messages, Some(counts[1] as u64), "{r}");
    let text = r.to_string();
    assert!(!text.contains("nothing was lost"), "{text}");
    assert!(
        text.contains(&format!("{} messages lost in 1 damaged chunk", counts[1])),
        "{text}"
    );
    // Cut after chunk 2 (no summary): chunk 1's message indexes count its messages.
    let ci = &s.chunk_indexes[1];
    let chunk_end = (ci.chunk_start_offset + ci.chunk_length) as usize;
    let two = &s.chunk_indexes[2];
    let two_end = (two.chunk_start_offset + two.chunk_length + two.message_index_length) as usize;
    let cut = d.join("bad-cut.mcap");
    std::fs::write(&cut, &bad[..two_end]).unwrap();
    let r = recover(&cut, &d.join("fixed-bad-cut.mcap")).unwrap();
    assert_eq!(r.expected_messages, None, "{r}");
    assert_eq!(r.total_messages(), counts[2] as u64, "{r}");
    assert_eq!(r.lost_messages(), Some(counts[1] as u64), "{r}");
    assert!(
        r.to_string()
            .contains(&format!("{} messages lost in 1 damaged chunk", counts[1])),
        "{r}"
    );
    // Cut right after it: chunk 0 holds no message and chunk 1 is damaged, so nothing
    // can be recovered, and that is an error.
    std::fs::write(&cut, &bad[..chunk_end]).unwrap();
    let e = recover(&cut, &d.join("fixed-bad-cut.mcap")).unwrap_err();
    assert!(matches!(e, RecoverError::NoMessages { .. }), "{e}");
    assert!(e.to_string().contains("1 damaged chunk"), "{e}");
}

/// A damaged chunk nothing counts (cut before its message indexes) is reported as an
/// unknown number of lost messages, never as "nothing was lost".
#[test]
fn recover_says_when_the_loss_cannot_be_counted() {
    let d = test_dir("uncounted");
    let path = d.join("run.mcap");
    write_file(&path, &sample_run(2000), small_chunks(Compression::Zstd));
    let bytes = std::fs::read(&path).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    let counts = chunk_message_counts(&bytes, &s);
    // Chunk 1 whole, chunk 2 damaged and the file cut right after it.
    let two = &s.chunk_indexes[2];
    let mut bad = bytes.clone();
    bad[(two.chunk_start_offset + two.chunk_length / 2) as usize] ^= 0x40;
    let cut = d.join("cut.mcap");
    std::fs::write(
        &cut,
        &bad[..(two.chunk_start_offset + two.chunk_length) as usize],
    )
    .unwrap();
    let r = recover(&cut, &d.join("fixed.mcap")).unwrap();
    assert_eq!(r.total_messages(), counts[1] as u64, "{r}");
    assert_eq!(r.damaged_chunks, 1, "{r}");
    assert_eq!(r.lost_messages(), None, "{r}");
    let text = r.to_string();
    assert!(
        text.contains("an unknown number of messages lost in 1 damaged chunk"),
        "{text}"
    );
    assert!(
        !text.contains("nothing was lost") && !text.contains("no data lost"),
        "{text}"
    );
    assert!(
        text.ends_with(
            "lost: an unknown number of messages of the damaged records present, and an \
             unknown number the writer had not yet written when it stopped (nothing in the \
             file counts them)\n"
        ),
        "{text}"
    );
}

/// Every recovery ends with how many messages were lost: none for a complete file, a
/// count where the file says, "an unknown number" for what a killed writer never wrote;
/// and the next step names the recovered file.
#[test]
fn recover_always_says_how_many_were_lost() {
    let d = test_dir("lost-count");
    let path = d.join("run.mcap");
    write_file(&path, &sample_run(2000), small_chunks(Compression::Zstd));
    let whole = recover(&path, &d.join("whole.mcap")).unwrap();
    assert!(whole.to_string().ends_with("lost: none\n"), "{whole}");
    // Cut after a complete chunk, as a writer killed there leaves it.
    let bytes = std::fs::read(&path).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    let one = &s.chunk_indexes[1];
    let cut = d.join("cut.mcap");
    std::fs::write(
        &cut,
        &bytes[..(one.chunk_start_offset + one.chunk_length) as usize],
    )
    .unwrap();
    let r = recover(&cut, &d.join("fixed.mcap")).unwrap();
    let text = r.to_string();
    assert!(
        text.ends_with(
            "lost: an unknown number the writer had not yet written when it stopped \
             (nothing in the file counts them); none of the records present\n"
        ),
        "{text}"
    );
    assert_eq!(
        super::recover::next_step(&d.join("fixed.mcap")),
        format!(
            "next: `msr-hil report {}` writes its summary, report and figures",
            d.join("fixed.mcap").display()
        )
    );
}

/// A file without any message (a writer killed before its first chunk, or only chunk 0
/// of schemas and channels) is an error, and no empty output is left.
#[test]
fn recover_of_a_file_without_messages_fails() {
    let d = test_dir("empty");
    let path = d.join("run.mcap");
    write_file(&path, &sample_run(500), small_chunks(Compression::Zstd));
    let bytes = std::fs::read(&path).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    let c0 = &s.chunk_indexes[0];
    let header_only = c0.chunk_start_offset as usize;
    let chunk0 = (c0.chunk_start_offset + c0.chunk_length + c0.message_index_length) as usize;
    for (tag, cut) in [("header", header_only), ("chunk0", chunk0)] {
        let broken = d.join(format!("{tag}.mcap"));
        std::fs::write(&broken, &bytes[..cut]).unwrap();
        let fixed = d.join(format!("{tag}-fixed.mcap"));
        let e = recover(&broken, &fixed).unwrap_err();
        assert!(matches!(e, RecoverError::NoMessages { .. }), "{tag}: {e}");
        let msg = e.to_string();
        assert!(
            msg.contains("no message") && msg.contains(&format!("{tag}.mcap")),
            "{tag}: {msg}"
        );
        assert!(!fixed.exists(), "{tag}: no empty output is left behind");
    }
}

/// Messages per chunk of a finished file, in file order.
fn chunk_message_counts(bytes: &[u8], s: &mcap::Summary) -> Vec<usize> {
    s.chunk_indexes
        .iter()
        .map(|ci| {
            s.stream_chunk(bytes, ci)
                .unwrap()
                .map(Result::unwrap)
                .count()
        })
        .collect()
}

#[test]
fn recover_keeps_every_complete_chunk_at_any_cut() {
    for c in ALL_COMPRESSIONS {
        recover_cuts(c);
    }
}

fn recover_cuts(compression: Compression) {
    let d = test_dir(&format!("cuts-{}", compression.name()));
    let path = d.join("run.mcap");
    let want = sample_run(4000);
    write_file(&path, &want, small_chunks(compression));
    let bytes = std::fs::read(&path).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    let counts = chunk_message_counts(&bytes, &s);
    assert!(counts.len() >= 10, "want many chunks, got {}", counts.len());
    // Chunk 0 holds schemas and channels only.
    assert_eq!(counts[0], 0);

    let mut cuts = Vec::new();
    for (k, ci) in s.chunk_indexes.iter().enumerate().step_by(3) {
        let start = ci.chunk_start_offset as usize;
        let end = start + ci.chunk_length as usize;
        let after_index = end + ci.message_index_length as usize;
        // (cut, complete chunks before it, cut lies on a record boundary)
        cuts.push((start + 5, k, false)); // inside the opcode/length
        cuts.push((start + 60, k, false)); // inside the chunk header
        cuts.push((start + ci.chunk_length as usize / 2, k, false)); // mid-chunk
        cuts.push((end, k + 1, true)); // chunk complete, indexes missing
        cuts.push((end + 3, k + 1, false)); // inside a message index
        cuts.push((after_index, k + 1, true)); // flushed chunk with its indexes
    }
    for (cut, complete, boundary) in cuts {
        let broken = d.join("broken.mcap");
        let fixed = d.join("fixed.mcap");
        std::fs::write(&broken, &bytes[..cut]).unwrap();
        let r = match recover(&broken, &fixed) {
            Err(RecoverError::NoMessages { .. }) if complete <= 1 => {
                // Cut within or right after chunk 0 (schemas and channels only), and
                // nothing of the torn chunk 1 decompressed: an error, no output.
                assert!(!fixed.exists(), "cut {cut}");
                continue;
            }
            r => r.unwrap_or_else(|e| panic!("cut {cut}: {e}")),
        };
        let got = read_run(&fixed).unwrap_or_else(|e| panic!("cut {cut}: {e}"));
        let at_least: usize = counts[..complete].iter().sum();
        let total = got.recorded_messages() as usize;
        assert!(total >= at_least, "cut {cut}: {total} < {at_least}\n{r}");
        assert_eq!(r.total_messages() as usize, total, "cut {cut}");
        assert_eq!(r.chunks as usize, complete, "cut {cut}\n{r}");
        assert_eq!(r.tail_lost, !boundary, "cut {cut}\n{r}");
        assert!(!r.was_complete);
        if complete > 1 {
            // Metadata sits after chunk 0; with it the scenario comes back.
            assert_eq!(got.scenario, Some(Scenario::default()), "cut {cut}");
        }
        assert_prefix(&got, &want);
        // What is beyond the complete chunks came from the torn chunk, never more.
        assert_eq!(
            total - at_least,
            r.partial_chunk_messages as usize,
            "cut {cut}\n{r}"
        );
    }

    // A complete file recovers whole.
    let fixed = d.join("whole.mcap");
    let r = recover(&path, &fixed).unwrap();
    assert!(r.was_complete && !r.tail_lost, "{r}");
    assert_eq!(r.lost_messages(), Some(0), "{r}");
    assert!(r.to_string().contains("nothing was lost"), "{r}");
    assert_eq!(r.total_messages(), 4 * 4000 + 40);
    assert_eq!(r.messages[topics::SENSOR], 4000);
    assert_prefix(&read_run(&fixed).unwrap(), &want);
}

/// A killed writer: the file as it is on disk while the writer is still open.
#[test]
fn a_killed_writer_loses_at_most_the_unflushed_tail() {
    let d = test_dir("killed");
    let path = d.join("run.mcap");
    let want = sample_run(12_000);
    let opts = WriterOptions {
        flush_interval: Duration::from_millis(200),
        ..WriterOptions::default()
    };
    let mut w = RunWriter::create_with(&path, opts).unwrap();
    w.write_scenario(&Scenario::default()).unwrap();
    let first = 4000;
    let mut part = RunData {
        events: Vec::new(),
        ..want.clone()
    };
    part.sensor.truncate(first);
    part.command.truncate(first);
    part.controller.truncate(first);
    part.plant.truncate(first);
    write_messages(&mut w, &part);
    // More than the flush interval passes with the writer idle: flush_if_due closes and
    // writes the chunk, as the recorder's idle loop does.
    std::thread::sleep(Duration::from_millis(250));
    assert!(w.flush_if_due().unwrap());
    let flushed = 4 * first;
    // Killed right now, nothing would be lost: every message is in a closed chunk on disk.
    let at_flush = d.join("at-flush.mcap");
    std::fs::write(&at_flush, std::fs::read(&path).unwrap()).unwrap();
    let r = recover(&at_flush, &d.join("at-flush-fixed.mcap")).unwrap();
    assert_eq!(r.total_messages() as usize, flushed, "{r}");
    assert!(!r.tail_lost && r.partial_chunk_messages == 0, "{r}");
    // Then 8000 more cycles stream into an open chunk (about 7 MB uncompressed: at least
    // one chunk closes by size, and the open one is partly on disk).
    let rest = RunData {
        sensor: want.sensor[first..].to_vec(),
        command: want.command[first..].to_vec(),
        controller: want.controller[first..].to_vec(),
        plant: want.plant[first..].to_vec(),
        ..RunData::default()
    };
    write_messages(&mut w, &rest);
    let snapshot = std::fs::read(&path).unwrap();
    drop(w);
    let broken = d.join("broken.mcap");
    std::fs::write(&broken, &snapshot).unwrap();
    assert!(matches!(
        read_run(&broken),
        Err(McapReadError::Truncated { .. })
    ));
    let fixed = d.join("fixed.mcap");
    let r = recover(&broken, &fixed).unwrap();
    let got = read_run(&fixed).unwrap();
    let total = got.recorded_messages() as usize;
    assert!(r.tail_lost, "{r}");
    assert!(total > flushed, "{r}");
    assert!(
        r.partial_chunk_messages > 0,
        "the torn chunk's prefix is salvaged\n{r}"
    );
    // Bit-exact prefix of what was written, first part then the rest.
    let mut all = part.clone();
    all.sensor.extend(&rest.sensor);
    all.command.extend(&rest.command);
    all.controller.extend(&rest.controller);
    all.plant.extend(&rest.plant);
    assert_prefix(&got, &all);
    assert_eq!(got.scenario, Some(Scenario::default()));
    eprintln!(
        "killed writer: {total} of {} messages recovered\n{r}",
        4 * 12_000
    );
}
