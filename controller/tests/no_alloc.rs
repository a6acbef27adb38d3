//! Proof that the controller's cycle does not allocate after start-up.
//!
//! A counting global allocator counts allocations made on this thread while a flag is
//! set. The test closes the loop in-process (the pure plant model produces the sensor
//! registers, published over a real iceoryx2 service), and counts, over thousands of
//! cycles after warm-up, the allocations made by (a) receiving the frame, checking the
//! live-tuning mailbox (including one cycle that applies a posted change) and running the
//! cycle engine (measurement path, control law, saturation, safety checks) — must be
//! zero — and (b) iceoryx2's `loan_uninit` + `send` of the command and the telemetry,
//! which is measured and bounded (iceoryx2 0.10 allocates a small shared-state block per
//! loan). Every other cycle runs the loop's own cycle function (`LoopState::cycle`: mailbox,
//! engine, stamps, histograms and both sends), which must allocate no more than its two
//! sends do, preceded by the lockstep wait's block on the plant's wake-up (which the test
//! has sent). The command send includes the lockstep wake-up of the plant: the test, as
//! the plant, takes each one, so every notify writes to the plant's socket as it does
//! when the plant is blocked.

use controller::cycle::{CycleEngine, Verdict};
use controller::runner::LoopState;
use msr_client::{Client, Read, Settings};
use msr_shared::Scenario;
use msr_shared::config::TimeMode;
use msr_shared::encoding::{angle_to_counts, position_to_lvdt};
use msr_shared::services::{BenchServices, ServiceNames, create_node, publisher, subscriber};
use msr_shared::wake::{SPIN_NS, Wake, WakeListener};
use msr_shared::wire::SensorFrame;
use msr_testkit::alloc_count::counted;
use plant_daemon::model::PlantModel;

#[global_allocator]
static GLOBAL: msr_testkit::alloc_count::Counting = msr_testkit::alloc_count::Counting;

#[test]
fn cycle_does_not_allocate_after_warm_up() {
    let sc = Scenario::builtin("paper").expect("builtin");
    let instance = format!("noalloc{}", std::process::id());
    let names = ServiceNames::new(&instance).expect("instance");
    let mode = TimeMode::Lockstep;
    // The test plays the plant: its own node, sensor publisher, command subscriber.
    let node = create_node(&format!("noalloc-plant-{}", std::process::id())).expect("node");
    let services = BenchServices::open(&node, &names, mode).expect("services");
    let sensor_pub = publisher(&services.sensor, mode, "sensor").expect("publisher");
    let command_sub = subscriber(&services.command, 64, "command").expect("subscriber");
    let command_ready = WakeListener::open(&node, &names.command_ready()).expect("listener");
    let frame_ready = Wake::open(&node, &names.sensor_ready()).expect("notifier");
    let mut settings = Settings::of_scenario(&sc, &instance);
    settings.mode = mode;
    let mut client = Client::open(settings).expect("controller ports");
    let mailbox = controller::tuning::TuningMailbox::new();
    let never = std::sync::atomic::AtomicBool::new(false);

    let model = PlantModel::from_config(&sc.plant);
    let mut state = model.initial_state().expect("initial state");
    let period = sc.timing.control_period_s;
    let period_ns = msr_shared::clock::secs_to_ns(period);
    let n_sub = sc.timing.substeps_per_period();
    let h = sc.timing.substep_s;
    let mut engine = CycleEngine::new(&sc.controller, period);
    let mut frame_in = SensorFrame::default();
    let mut torque = [0.0; 2];

    let cycles = 6000u64; // 3 s of the paper's run: approach, impact, contact
    let warm_up = 200u64;
    let mut engine_allocs = 0u64;
    let mut send_allocs = 0u64;
    let mut counted_cycles = 0u64;
    let mut real_allocs = 0u64;
    let mut real_cycles = 0u64;
    let mut hist = controller::runner::Hists::new();
    // The loop's state, as the runner builds it: the command and telemetry it fills.
    let mut lp = LoopState::new(&mut client, &mailbox, &mut engine, &mut hist);
    let tune_at = 3000u64;
    let mut tuned = msr_shared::tuning::TuningState {
        gains: sc.controller.gains,
        limit: sc.controller.saturation_nm(),
    };
    tuned.gains.k2 *= 0.9;
    tuned.limit[0] *= 0.9;
    for k in 0..cycles {
        let frame = SensorFrame {
            header: msr_shared::wire::Header {
                seq: k,
                stamp_ns: k,
            },
            sample_ns: k,
            plant_time_ns: k * period_ns,
            resolver_counts: [angle_to_counts(state[0]), angle_to_counts(state[1])],
            amp_status: [msr_shared::wire::amp::ENABLED; 2],
            board_flags: msr_shared::wire::board::LOCKSTEP,
            lvdt_code: position_to_lvdt(state[4]),
            read_flags: 0,
        };
        sensor_pub.send_copy(frame).expect("send frame");
        assert!(frame_ready.notify(), "cycle {k}: notify");

        // Live tuning: the test plays the tuning thread too and posts a change (outside
        // the counted region) that the cycle path below applies (inside it).
        if k == tune_at {
            assert!(mailbox.post(&tuned), "mailbox busy");
        }
        // Alternate: the engine's part alone (must be zero), and the loop's real cycle
        // function, sends included (iceoryx2's loans, bounded).
        let real = k % 2 == 1 && k != tune_at;
        let ((got, applied, verdict), a) = counted(|| {
            if real {
                // The wait's block: the wake-up is already there, so it returns at once;
                // then the client's read takes the frame.
                lp.client
                    .ports()
                    .pause_for_frame(SPIN_NS, SPIN_NS + 1_000_000_000);
                let got = usize::from(lp.client.read(&never) == Read::Frame);
                let v = lp.cycle();
                return (got, false, v);
            }
            let got = lp.client.ports().newest_frame(&mut frame_in);
            let applied = mailbox.apply_pending(lp.engine);
            let v = lp.engine.run(&frame_in, &mut lp.command, &mut lp.telemetry);
            (got, applied, v)
        });
        assert_eq!(applied, k == tune_at, "cycle {k}: mailbox check");
        if applied {
            assert_eq!(mailbox.take_ack(), Some(k), "effective cycle");
            assert_eq!(lp.engine.law().gains(), tuned.gains);
            assert_eq!(lp.engine.saturation(), tuned.limit);
        }
        let b = if real {
            0
        } else {
            counted(|| {
                lp.client.send(&mut lp.command);
                lp.client.send_telemetry(&mut lp.telemetry);
            })
            .1
        };
        assert_eq!(got, 1, "cycle {k}: the frame did not arrive");
        assert_eq!(verdict, Verdict::Continue, "cycle {k}: unexpected stop");
        if k >= warm_up {
            if real {
                real_allocs += a;
                real_cycles += 1;
            } else {
                engine_allocs += a;
                send_allocs += b;
                counted_cycles += 1;
            }
        }
        while let Ok(Some(s)) = command_sub.receive() {
            torque = s.payload().torque;
        }
        // As the blocked plant does: take the wake-up, so the next one is written again.
        assert!(
            command_ready.take() > 0,
            "cycle {k}: the command woke nobody"
        );
        for _ in 0..n_sub {
            state = model.rk4_step(&state, torque, h);
        }
    }
    assert!(
        lp.telemetry.contact > 0.5,
        "the run never reached contact, so the test did not cover it"
    );
    assert_eq!(
        engine_allocs, 0,
        "receive + mailbox + cycle engine allocated {engine_allocs} times in {counted_cycles} cycles"
    );
    let per_send = send_allocs as f64 / (2 * counted_cycles) as f64;
    println!(
        "iceoryx2 loan+send: {send_allocs} allocations over {} sends ({per_send:.2} per send)",
        2 * counted_cycles
    );
    assert!(
        per_send <= 1.0,
        "iceoryx2 loan+send allocated {per_send} times per send (documented bound: 1)"
    );
    // The loop's own cycle function: the receive, the mailbox, the engine, the stamps,
    // the histograms and the two sends allocate no more than the two sends do.
    let per_cycle = real_allocs as f64 / real_cycles as f64;
    println!("the real cycle function: {real_allocs} allocations over {real_cycles} cycles");
    assert!(real_cycles > 2000);
    assert!(
        per_cycle <= 2.0 * per_send.max(f64::MIN_POSITIVE) + 1e-9 && per_cycle <= 2.0,
        "the cycle function allocated {per_cycle} times per cycle (its two sends: {})",
        2.0 * per_send
    );
    assert_eq!(lp.client.counts().send_errors, 0);
}
