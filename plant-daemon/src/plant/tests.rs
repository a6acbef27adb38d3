use super::*;
use crate::devices::Amplifier;
use msr_shared::encoding::{angle_to_counts, position_to_lvdt};
use msr_shared::wire::{RegisterEntry, WINDOW_ENTRIES, amp, board, cmd};

fn command(seq: u64, torque: [f64; 2], enable: bool) -> Command {
    Command {
        header: Header {
            seq,
            stamp_ns: 1000 + seq,
        },
        sensor_seq: seq,
        sensor_sample_ns: 500 + seq,
        read_ns: 700 + seq,
        torque,
        enable: enable as u32,
        flags: 0,
    }
}

const H_NS: u64 = 50_000;

#[test]
fn zoh_torque_matches_the_model() {
    let sc = Scenario::default();
    let mut p = Plant::new(&sc).unwrap();
    p.set_clock_origin(20_000);
    let m = *p.model();
    let mut s = m.initial_state().unwrap();
    let n = sc.timing.substeps_per_period() as u64;
    for k in 0..20u64 {
        let tau = [5.0 * (k as f64 * 0.3).sin(), -2.0 + 0.1 * k as f64];
        let t = p.time_ns();
        p.receive(&command(k, tau, true), 10_000 + k);
        p.advance(n);
        for _ in 0..n {
            s = m.rk4_step(&s, tau, sc.timing.substep_s);
        }
        assert_eq!(p.state(), &s, "step {k}");
        let tr = p.truth(k);
        assert_eq!(tr.tau_applied, tau);
        assert_eq!(tr.command_seq, k);
        assert_eq!(tr.command_applied_ns, 20_000 + t, "acts at its tick");
        assert_eq!(tr.command_received_ns, 10_000 + k);
        assert_eq!(tr.command_sent_ns, 1000 + k);
        assert_eq!(tr.command_sample_ns, 500 + k);
    }
    assert_eq!(p.substeps(), 200, "no substep was split");
    assert_eq!(p.time_ns(), 10_000_000);
    assert_eq!(p.commands_received(), 20);
    assert_eq!(p.late_commands(), 0);
}

/// A command written in the middle of a substep acts from that instant: the substep is
/// integrated with the old torque up to it and with the new one after it, checked
/// against the model integrated by hand.
#[test]
fn a_command_acts_exactly_at_its_send_instant() {
    let sc = Scenario::default();
    let m = PlantModel::from_config(&sc.plant);
    let h = sc.timing.substep_s;
    let mut p = Plant::new(&sc).unwrap();
    p.set_clock_origin(1_000_000);
    let old = [40.0, -8.0];
    let new = [-25.0, 12.0];
    p.receive_at(&command(0, old, true), 0, 0);
    // Sent 3 substeps + 17.3 µs in.
    let send = 3 * H_NS + 17_300;
    p.advance_to(2 * H_NS);
    p.receive_at(&command(1, new, true), send, 0);
    p.advance_to(6 * H_NS);

    let mut s = m.initial_state().unwrap();
    for _ in 0..3 {
        s = m.rk4_step(&s, old, h);
    }
    s = m.rk4_step(&s, old, 17_300e-9);
    s = m.rk4_step(&s, new, (H_NS - 17_300) as f64 * 1e-9);
    for _ in 4..6 {
        s = m.rk4_step(&s, new, h);
    }
    assert_eq!(p.state(), &s);
    let t = p.truth(1);
    assert_eq!(t.command_seq, 1);
    assert_eq!(t.command_applied_ns, 1_000_000 + send);
    assert_eq!(t.tau_applied, new);
    assert_eq!(p.substeps(), 7, "one substep split in two");
    assert_eq!(p.late_commands(), 0);
    // Integrating in other chunks gives the same state: only the command splits.
    let mut q = Plant::new(&sc).unwrap();
    q.receive_at(&command(0, old, true), 0, 0);
    q.advance_to(3 * H_NS + 5);
    q.receive_at(&command(1, new, true), send, 0);
    for t in [3 * H_NS + 9_000, 4 * H_NS, 6 * H_NS] {
        q.advance_to(t);
    }
    assert_ne!(q.substeps(), p.substeps());
    assert!(
        q.state()
            .iter()
            .zip(p.state())
            .all(|(a, b)| (a - b).abs() < 1e-12),
        "{:?} vs {:?}",
        q.state(),
        p.state()
    );
}

#[test]
fn the_amplifier_delay_shifts_the_action() {
    let mut sc = Scenario::default();
    sc.devices.amp_delay_s = 120e-6;
    let mut p = Plant::new(&sc).unwrap();
    p.receive_at(&command(0, [10.0, 1.0], true), 10_000, 0);
    assert_eq!(p.pending_commands(), 1);
    p.advance_to(129_999);
    assert_eq!(
        p.truth(0).command_seq,
        u64::MAX,
        "acted before send + delay"
    );
    assert_eq!(p.truth(0).tau_applied, [0.0, 0.0]);
    p.advance_to(130_001);
    assert_eq!(p.truth(0).command_seq, 0);
    assert_eq!(p.truth(0).command_applied_ns, 130_000);
    assert_eq!(p.pending_commands(), 0);
}

#[test]
fn a_late_command_acts_now_and_is_counted() {
    let mut p = Plant::new(&Scenario::default()).unwrap();
    p.advance_to(500_000);
    assert!(p.receive_at(&command(0, [3.0, 0.0], true), 200_000, 7));
    assert_eq!(p.late_commands(), 1);
    let t = p.truth(0);
    assert_eq!(t.command_applied_ns, 500_000, "acted before the present");
    assert!(!p.receive_at(&command(1, [3.0, 0.0], true), 500_000, 8));
    assert_eq!(p.late_commands(), 1);
}

#[test]
fn a_read_at_an_instant_returns_the_encoded_state_at_it() {
    let sc = Scenario::builtin("paper").unwrap();
    let mut p = Plant::new(&sc).unwrap();
    // Drive the arm fast so the registers change from entry to entry.
    p.receive_at(&command(0, [200.0, -60.0], true), 0, 0);
    p.advance_to(2_000 * H_NS + 1_234);
    let before = *p.state();
    let start = p.time_ns() + 3_000;
    let mut out = [RegisterEntry::default(); WINDOW_ENTRIES];
    p.begin_sample();
    let t0 = p.fill_window(start, 1_000, &mut out, 0, 5);
    assert_eq!(p.state(), &before, "filling a window moved the plant");
    assert_eq!(t0.header.seq, 5);
    let distinct: std::collections::HashSet<u32> =
        out.iter().map(|e| e.resolver_counts[0]).collect();
    assert!(
        distinct.len() > 200,
        "the window holds one sample: {}",
        distinct.len()
    );
    for (i, e) in out.iter().enumerate() {
        let t = start + i as u64 * 1_000;
        let truth = p.truth_at(t, 0);
        assert_eq!(
            e.resolver_counts,
            [angle_to_counts(truth.q[0]), angle_to_counts(truth.q[1])],
            "entry {i}"
        );
        assert_eq!(e.lvdt_code, position_to_lvdt(truth.xm), "entry {i}");
        assert_eq!(
            e.amp_status,
            [truth.amp_status[0] as u8, truth.amp_status[1] as u8]
        );
        assert!(e.amp_status[0] & amp::ENABLED as u8 != 0);
    }
    assert_eq!(p.state(), &before);
    // A window of one entry at any of those instants (a re-simulation) gives the same
    // registers, bit for bit.
    for i in [0usize, 1, 37, 500, 999] {
        let mut one = [RegisterEntry::default(); 1];
        p.fill_window(start + i as u64 * 1_000, 1_000, &mut one, 0, 0);
        assert_eq!(one[0], out[i], "entry {i}");
    }
    // The committed plant reaches the same state later.
    let end = start + 700_000;
    let ahead = p.truth_at(end, 0);
    p.advance_to(end);
    assert_eq!(p.truth(0).q, ahead.q);
    assert_eq!(p.truth(0).xm, ahead.xm);
}

#[test]
fn a_window_shows_the_watchdog_trip_it_foresees() {
    let mut sc = Scenario::default();
    sc.devices.watchdog_timeout_s = 0.001;
    let mut p = Plant::new(&sc).unwrap();
    p.receive_at(&command(0, [10.0, 2.0], true), 0, 0);
    let mut out = [RegisterEntry::default(); 1_000];
    p.begin_sample();
    p.fill_window(0, 2_000, &mut out, 0, 0);
    // Entry 500 is the deadline itself (1 ms).
    assert_eq!(out[499].amp_status, [amp::ENABLED as u8; 2]);
    assert_eq!(out[501].amp_status, [(amp::FAULT | amp::WATCHDOG) as u8; 2]);
    assert_eq!(out[501].board_flags, board::WATCHDOG_TRIPPED);
    assert_eq!(
        p.take_watchdog_trip(),
        None,
        "the look-ahead tripped the plant"
    );
    p.advance_to(3_000_000);
    assert_eq!(p.take_watchdog_trip(), Some(1_000_000));
    assert_eq!(p.truth(0).tau_applied, [0.0, 0.0]);
}

#[test]
fn watchdog_trip_stops_the_torque() {
    let mut p = Plant::new(&Scenario::default()).unwrap();
    p.receive(&command(0, [10.0, 2.0], true), 0);
    p.advance(10);
    assert_eq!(p.watchdog_deadline_ns(), Some(250_000_000));
    p.advance_to(260_000_000);
    assert_eq!(p.take_watchdog_trip(), Some(250_000_000));
    let t = p.truth(1);
    assert_eq!(t.tau_applied, [0.0, 0.0]);
    assert_eq!(t.amp_status, [amp::FAULT | amp::WATCHDOG; 2]);
    let f = p.sensor_frame(1, 0, 0);
    assert_eq!(f.board_flags, board::WATCHDOG_TRIPPED);
    // A latched amplifier ignores further commands.
    p.receive(&command(2, [10.0, 2.0], true), 270_000_000);
    p.advance(1);
    assert_eq!(p.truth(2).tau_applied, [0.0, 0.0]);
    let mut clear = command(3, [0.0; 2], false);
    clear.flags = cmd::CLEAR_FAULT;
    p.receive(&clear, 280_000_000);
    assert_eq!(p.sensor_frame(3, 0, 0).board_flags, 0);
}

#[test]
fn frame_and_truth_agree() {
    let mut p = Plant::new(&Scenario::default()).unwrap();
    p.receive(&command(0, [300.0, 1.0], true), 5);
    p.advance(10);
    let f = p.sensor_frame(7, 123, board::LOCKSTEP | board::END_OF_RUN);
    let t = p.truth(7);
    assert_eq!(f.header.seq, 7);
    assert_eq!(t.header.seq, 7);
    assert_eq!(f.sample_ns, 123);
    assert_eq!(f.plant_time_ns, 500_000);
    assert_eq!(f.amp_status, t.amp_status);
    assert_eq!(f.board_flags, t.board_flags);
    assert_eq!(f.amp_status[0], amp::ENABLED | amp::LIMITING);
    assert_eq!(t.tau_applied, [240.0, 1.0]);
    assert_eq!(t.tau_commanded, [300.0, 1.0]);
    assert_eq!(f.resolver_counts[0], angle_to_counts(t.q[0]));
    let e = p.model().energy(p.state());
    assert_eq!(t.energy, e);
}

#[test]
fn an_amplifier_lag_split_in_two_is_one_substep() {
    let mut a = Amplifier::new(240.0, 300.0, 50e-6);
    let mut b = a;
    a.command(10.0, true, false);
    b.command(10.0, true, false);
    a.substep();
    b.step(20e-6, false);
    b.step(30e-6, false);
    assert!((a.output_nm() - b.output_nm()).abs() < 1e-12);
}

/// Taps that exercise every tap of the seam.
#[derive(Default)]
struct Probe {
    commands: u32,
    pieces: u32,
    samples: u32,
}

impl RegisterTaps for Probe {
    fn command(&mut self, _now_ns: u64, regs: &mut CommandRegisters) {
        self.commands += 1;
        regs.torque[1] = 0.0;
    }
    fn amplifiers(&mut self, t: f64, amps: &mut [Amplifier; 2]) {
        if t >= 0.25e-3 {
            amps[0].latch_fault(amp::TRIP);
        }
    }
    fn torque(&mut self, _t: f64, _enabled: [bool; 2], _tau: &mut [f64; 2]) {
        self.pieces += 1;
    }
    fn begin_sample(&mut self) {
        self.samples += 1;
    }
    fn sensors(&mut self, _t: f64, regs: &mut SensorRegisters) {
        regs.lvdt_code = i16::MAX;
    }
    fn active_faults(&self) -> u64 {
        0b101
    }
}

#[test]
fn the_taps_sit_between_model_and_registers() {
    let mut p = Plant::with_faults(&Scenario::default(), Probe::default()).unwrap();
    p.receive(&command(0, [10.0, 2.0], true), 0);
    p.tap_amplifiers();
    p.advance(5);
    assert_eq!(p.truth(0).tau_applied, [10.0, 0.0]);
    p.tap_amplifiers();
    p.advance(5);
    let t = p.truth(0);
    assert_eq!(t.tau_applied, [0.0, 0.0]);
    assert_eq!(t.amp_status[0], amp::FAULT | amp::TRIP);
    assert_eq!(t.active_faults, 0b101);
    assert_eq!(p.sensor_frame(0, 0, 0).lvdt_code, i16::MAX);
    assert_eq!(
        (p.faults().commands, p.faults().pieces, p.faults().samples),
        (1, 10, 1)
    );
}

/// The plants the lazy look-ahead is held to the reference on: the paper scenario in
/// contact; with commands in flight (an amplifier delay of 0.7 ms, so commands act inside
/// the windows) and an amplifier lag (partial pieces of the lag); with the watchdog tripping
/// inside a window; and with register and torque faults active and LVDT noise (a stuck
/// resolver and a dropout hold the sample's first register, noise is drawn per sample).
fn reference_plants() -> Vec<(&'static str, Plant<crate::faults::FaultInjector>)> {
    use crate::faults::FaultInjector;
    let paper = Scenario::builtin("paper").unwrap();
    let mut delayed = paper.clone();
    delayed.devices.amp_delay_s = 700e-6;
    delayed.devices.amp_bandwidth_hz = 300.0;
    let mut watchdog = paper.clone();
    // Fed every 0.5 ms, it trips in each window: 0.6 ms after the last command.
    watchdog.devices.watchdog_timeout_s = 0.000_6;
    let mut faulty = paper.clone();
    faulty.devices.lvdt_noise_m = 20e-6;
    let tables: Vec<toml::Table> = [
        "kind = \"resolver-stuck\"\nstart = 0.0\njoint = 2",
        "kind = \"resolver-dropout\"\nstart = 0.0\njoint = 1\nevery = 3",
        "kind = \"lvdt-bias\"\nstart = 0.0\nbias_m = 1e-4\ndrift_m_s = 1e-3",
        "kind = \"lvdt-noise\"\nstart = 0.0\nsigma = 1e-5",
        "kind = \"amp-gain\"\nstart = 0.0\ngain = 0.9\noffset_nm = 0.5",
        "kind = \"amp-derate\"\nstart = 0.0\nlimit_nm = 50.0",
    ]
    .iter()
    .map(|t| t.parse::<toml::Table>().unwrap())
    .collect();
    faulty.faults = msr_shared::faults::parse_faults(&tables).unwrap();
    [
        ("paper", paper),
        ("delayed", delayed),
        ("watchdog", watchdog),
        ("faulty", faulty),
    ]
    .into_iter()
    .map(|(name, sc)| {
        let faults = FaultInjector::new(&sc.faults, 7);
        let mut p = Plant::with_faults(&sc, faults).unwrap();
        p.set_clock_origin(1_000_000_000);
        let t = p.truth(0);
        p.faults_mut().tick(&t);
        (name, p)
    })
    .collect()
}

/// One period of the realtime plant's work on `p`, as its loop does it: command `k` of a
/// 2 kHz controller (sent mid-substep), taken and committed to; returns the start of the
/// next window.
fn take_command_k<F: RegisterTaps>(p: &mut Plant<F>, k: u64) -> u64 {
    let send = k * 500_000 + 17_300 + (k % 7) * 3_100;
    let c = Command {
        header: Header {
            seq: k,
            stamp_ns: send,
        },
        sensor_seq: k,
        torque: [60.0 * ((k as f64) * 0.21).cos(), -15.0 + (k % 5) as f64],
        enable: 1,
        ..Command::default()
    };
    p.receive_at(&c, send, send + 40_000);
    p.advance_to(send);
    // The next window starts where the loop would: the wake after the send, whole µs.
    (send + 23_000 + (k % 3) * 50_000) / 1_000 * 1_000
}

use crate::seam::Scheduler;

/// The lazy look-ahead (entry 0, a band, then continued in pieces, with skipped entries
/// between) gives every entry it computes as the reference's whole window does, and the
/// same truths (at the start, and at any read instant of the computed entries: from the
/// look-ahead's pieces), bit for bit, over many windows of every reference plant; the
/// whole window (`fill_window`) matches too.
#[test]
fn the_lazy_look_ahead_is_the_reference_bit_for_bit() {
    let (step, len) = msr_shared::wire::window_geometry(500_000);
    let len = len as usize;
    let mut compared = 0u64;
    for (name, mut p) in reference_plants() {
        // Up to time: the command stream from 0 (contact comes at ~0.3 s).
        for k in 0..600 {
            take_command_k(&mut p, k);
        }
        assert!(p.amplifier_enabled(), "{name}: the amplifiers must drive");
        let mut la = p.new_look_ahead();
        for k in 600..660u64 {
            let start = take_command_k(&mut p, k);
            p.begin_sample();
            let t = p.truth(k);
            p.faults_mut().tick(&t);
            p.tap_amplifiers();
            // The reference, on a copy (the taps' per-sample state is the copy's own).
            let mut r = p.clone();
            let mut want = vec![RegisterEntry::default(); len];
            let want_truth =
                reference::Reference::of(&mut r).fill_window(start, step, &mut want, 0, k);
            // The lazy one: entry 0, a band, the band continued, a jump, the rest.
            let mut lazy = p.clone();
            let (truth, first) = lazy.look_ahead(&mut la, start, step, len, 0, k);
            assert_eq!(truth, want_truth, "{name} window {k}: truth at the start");
            assert_eq!(first, want[0], "{name} window {k}: entry 0");
            let lo = 150 + (k as usize * 37) % 300;
            let cuts = [lo, lo + 90, lo + 91, lo + 250, len - 3, len];
            let mut got = vec![RegisterEntry::default(); len];
            let mut from = lo;
            for &to in &cuts[1..] {
                assert!(lazy.fill_ahead(&mut la, from, to, &mut got[lo..], lo));
                from = to;
            }
            for i in lo..len {
                assert_eq!(got[i], want[i], "{name} window {k}: entry {i}");
            }
            // Truth at read instants among the computed entries, from the pieces.
            for i in [lo, lo + 1, lo + 49, lo + 250, len - 1] {
                let t = la.instant(i) + 317;
                let want = reference::Reference::of(&mut p.clone()).truth_at(t, k);
                assert_eq!(
                    lazy.truth_ahead(&la, t, k),
                    want,
                    "{name} window {k}: truth {i}"
                );
            }
            // The whole window at once.
            let mut all = vec![RegisterEntry::default(); len];
            assert_eq!(
                p.clone().fill_window(start, step, &mut all, 0, k),
                want_truth
            );
            assert_eq!(all, want, "{name} window {k}: whole window");
            if name == "watchdog" {
                let tripped = want
                    .iter()
                    .filter(|e| e.board_flags & board::WATCHDOG_TRIPPED != 0);
                assert!(tripped.count() > 100, "{name} window {k}: no trip foreseen");
            }
            if name == "delayed" {
                assert!(
                    p.pending_commands() > 0,
                    "{name} window {k}: nothing in flight"
                );
            }
            compared += 1;
        }
        // The truths of a window do not hold once the plant moved on (the next command):
        // the look-ahead says so, and truth_ahead falls back to the committed plant.
        take_command_k(&mut p, 660);
        assert!(!la.holds(&p), "{name}: a look-ahead held past a command");
        let t = p.time_ns() + 123_456;
        let want = reference::Reference::of(&mut p.clone()).truth_at(t, 0);
        assert_eq!(p.truth_ahead(&la, t, 0), want, "{name}: fallback truth");
        assert!(!p.fill_ahead(&mut la, 0, len, &mut vec![RegisterEntry::default(); len], 0));
    }
    assert_eq!(compared, 4 * 60);
}
