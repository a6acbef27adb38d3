//! Proof that the realtime plant's per-command work does not allocate.
//!
//! A counting global allocator counts allocations made on this thread while a flag is
//! set. Over a second of a closed loop (2 kHz) of the plant alone — each command taken
//! at a send instant inside a substep, the committed plant advanced to it, a register
//! window of 1000 entries begun ahead, its entries computed around the next read and then
//! continued, and the truth of a read instant taken from the look-ahead or computed, as
//! `plant-daemon/src/realtime.rs` does per command — it counts the allocations, which
//! must be zero: without faults, and with the fault injector's sensor and amplifier
//! faults active (noise, dropout, reversed, bias, gain, derate: every per-entry and
//! per-piece register tap). The iceoryx2 ports around this work are measured in the
//! controller's test (one small allocation per loan, iceoryx2's own); fault activation
//! events (JSON, rare) are outside the loop counted here.

use msr_shared::Scenario;
use msr_shared::wire::window_geometry;
use msr_shared::wire::{Command, Header, PlantTruth, RegisterEntry, WINDOW_ENTRIES};
use msr_testkit::alloc_count::counted;
use plant_daemon::faults::FaultInjector;
use plant_daemon::plant::{LookAhead, Plant};
use plant_daemon::seam::{FaultSeam, RegisterTaps, Scheduler};

#[global_allocator]
static GLOBAL: msr_testkit::alloc_count::Counting = msr_testkit::alloc_count::Counting;

/// One second of the realtime plant's per-command work, from the next period on;
/// returns the last truth and the number of events raised (fault transitions).
fn loop_1s<F: FaultSeam>(
    plant: &mut Plant<F>,
    la: &mut LookAhead,
    out: &mut [RegisterEntry],
    step: u64,
) -> (PlantTruth, u32) {
    let mut truth = PlantTruth::default();
    let mut events = 0;
    let base = plant.time_ns().div_ceil(500_000) * 500_000;
    for k in 0..2_000u64 {
        // The read of window k happened 17 µs after tick k; the command from it is sent
        // 2.3 µs later, mid-substep.
        let read = base + k * 500_000 + 17_000;
        truth = if k % 2 == 0 {
            plant.truth_ahead(la, read, k)
        } else {
            plant.truth_at(read, k)
        };
        plant.faults_mut().tick(&truth);
        plant.tap_amplifiers();
        while plant.faults_mut().next_event().is_some() {
            events += 1;
        }
        let c = Command {
            header: Header {
                seq: k,
                stamp_ns: read + 2_300,
            },
            sensor_seq: k,
            torque: [40.0 * ((k as f64) * 0.01).sin(), -10.0],
            enable: 1,
            ..Command::default()
        };
        plant.receive_at(&c, read + 2_300, read + 60_000);
        plant.advance_to(read + 2_300);
        plant.begin_sample();
        let len = out.len();
        let (_, first) = plant.look_ahead(la, read + 60_000, step, len, 0, k + 1);
        out[0] = first;
        // Entries around the next read (440 µs into the window), then the rest.
        assert!(plant.fill_ahead(la, 350, 600, out, 0));
        assert!(plant.fill_ahead(la, 600, len, out, 0));
    }
    assert_eq!(plant.late_commands(), 0);
    (truth, events)
}

#[test]
fn the_realtime_plant_does_not_allocate_per_command() {
    let sc = Scenario::resolve("paper").unwrap();
    let (step, len) = window_geometry(500_000);
    let mut out = vec![RegisterEntry::default(); WINDOW_ENTRIES];
    let out = &mut out[..len as usize];

    let mut plant = Plant::new(&sc).unwrap();
    let mut la = plant.new_look_ahead();
    loop_1s(&mut plant, &mut la, out, step); // warm-up
    let ((t, _), n) = counted(|| loop_1s(&mut plant, &mut la, out, step));
    assert_eq!(n, 0, "{n} allocations in 2000 commands without faults");
    assert!(t.contact_force > 0.0 || t.q[0].is_finite());

    let mut faulty = sc.clone();
    let tables: Vec<toml::Table> = [
        "kind = \"resolver-noise\"\nstart = 0.0\nsigma = 3.0",
        "kind = \"resolver-dropout\"\nstart = 0.0\njoint = 2\nevery = 3",
        "kind = \"lvdt-bias\"\nstart = 0.0\nbias_m = 1e-4\ndrift_m_s = 1e-4",
        "kind = \"lvdt-noise\"\nstart = 0.0\nsigma = 1e-5",
        "kind = \"amp-gain\"\nstart = 0.0\ngain = 0.9\noffset_nm = 0.5",
        "kind = \"amp-derate\"\nstart = 0.0\nlimit_nm = 50.0",
        // Activated and cleared inside the counted second: its events are fixed records.
        "kind = \"lvdt-stuck\"\nstart = 1.3\nduration_s = 0.2\nname = \"a \\\"quoted\\\" name\"",
    ]
    .iter()
    .map(|t| t.parse::<toml::Table>().unwrap())
    .collect();
    faulty.faults = msr_shared::faults::parse_faults(&tables).unwrap();
    let mut plant = Plant::with_faults(&faulty, FaultInjector::new(&faulty.faults, 7)).unwrap();
    let mut la = plant.new_look_ahead();
    loop_1s(&mut plant, &mut la, out, step); // warm-up: the faults activate (their events allocate)
    while plant.faults_mut().next_event().is_some() {}
    assert_eq!(plant.faults().active_faults().count_ones(), 6);
    let (_, n) = counted(|| loop_1s(&mut plant, &mut la, out, step));
    assert_eq!(
        n, 0,
        "{n} allocations in 2000 commands with six faults active"
    );
}

/// A live fault request reaching the plant's loop (activation into a fresh slot, its
/// clearing, a reuse of the finished slot, and a refusal) allocates nothing: the name of
/// a live slot is the catalogue's `live:<kind>` (it was a `format!`).
#[test]
fn live_fault_requests_do_not_allocate() {
    use msr_shared::faults::{FaultKind, FaultRequest, FaultSpec, FaultStart, LIVE_SLOTS};
    let mut f = FaultInjector::new(&[], 3);
    let request = |kind: FaultKind, activate: bool| {
        let mut r = FaultRequest::activate(&FaultSpec::new(kind, FaultStart::At(0.0), None));
        r.activate = u32::from(activate);
        r
    };
    let gain = request(FaultKind::AmpGain, true);
    let clear = request(FaultKind::AmpGain, false);
    let drain = |f: &mut FaultInjector| {
        let mut n = 0;
        while f.next_event().is_some() {
            n += 1;
        }
        n
    };
    let (events, allocs) = counted(|| {
        let mut n = 0;
        for _ in 0..LIVE_SLOTS + 1 {
            f.take_request(&gain);
        }
        n += drain(&mut f);
        f.take_request(&clear);
        n += drain(&mut f);
        for _ in 0..3 {
            f.take_request(&gain);
            f.take_request(&clear);
            n += drain(&mut f);
        }
        n
    });
    // LIVE_SLOTS activations, one refusal, LIVE_SLOTS clearings, 3 × (reuse + clear).
    assert_eq!(events, 2 * LIVE_SLOTS + 1 + 6);
    assert_eq!(allocs, 0, "live requests allocated {allocs} times");
}

/// The link with a fault on each direction (a reorder of the windows, a delay of the
/// commands) passes windows and commands, and says what it did with each (its passages,
/// fixed records in a fixed queue), without allocating.
#[test]
fn link_faults_and_their_passages_do_not_allocate() {
    use msr_shared::faults::{FaultKind, FaultSpec, FaultStart};
    use msr_shared::wire::SensorWindow;
    use plant_daemon::seam::Link;
    let faults = [
        FaultSpec::new(FaultKind::SensorReorder, FaultStart::At(0.0), None),
        FaultSpec::new(FaultKind::CommandDelay, FaultStart::At(0.0), None),
    ];
    let mut f = FaultInjector::new(&faults, 3);
    f.tick(&PlantTruth::default());
    while f.next_event().is_some() {}
    let mut window = Box::new(SensorWindow {
        len: 1,
        ..SensorWindow::default()
    });
    let ((sent, passages), allocs) = counted(|| {
        let (mut sent, mut passages) = (0, 0);
        for k in 0..2_000u64 {
            window.header.seq = k;
            f.window(&window, &mut |_| sent += 1);
            let c = Command {
                header: Header {
                    seq: k,
                    stamp_ns: 0,
                },
                ..Command::default()
            };
            Link::command(&mut f, &c, &mut |_| sent += 1);
            while f.next_passage().is_some() {
                passages += 1;
            }
        }
        (sent, passages)
    });
    assert_eq!(allocs, 0, "the link allocated {allocs} times");
    assert_eq!(passages, 4_000, "one passage per window and per command");
    assert!(sent > 3_900, "{sent} items sent on");
}
