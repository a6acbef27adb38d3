use super::*;
use crate::cycle::{CycleEngine, Verdict};
use msr_shared::Scenario;
use msr_shared::constants::{KS_N_PER_M, M_KG, X0_M, XMD_M, XRD2_M};
use msr_shared::encoding::{LVDT_M_PER_LSB, angle_to_counts, lvdt_to_position, position_to_lvdt};
use msr_shared::kinematics::inverse_elbow_negative;
use msr_shared::wire::{Command, ControllerStatus, ControllerTelemetry, Header, amp, board};

const T: f64 = 0.5e-3;

/// The LVDT's reading of `x`: quantised like the register.
fn lvdt(x: f64) -> f64 {
    lvdt_to_position(position_to_lvdt(x))
}

fn observer() -> MassObserver {
    MassObserver::new(M_KG, KS_N_PER_M, X0_M)
}

#[test]
fn a_free_mass_implies_no_force_and_a_held_one_its_spring_force() {
    // Free: m ẍ + ks (x − x0) = 0 from 20 mm of compression (inside the LVDT's range),
    // read through the LVDT.
    let w = (KS_N_PER_M / M_KG).sqrt();
    let mut free = observer();
    let mut worst: f64 = 0.0;
    for k in 0..400 {
        let t = k as f64 * T;
        free.push(t, lvdt(X0_M + 0.02 * (w * t).cos()), -0.01);
        if let Some(f) = free.force() {
            worst = worst.max(f.abs());
        }
    }
    // The LVDT's quantisation alone: each end velocity is off by up to one LSB per period,
    // over a window of FORCE_WINDOW periods.
    let bound = 2.0 * M_KG * LVDT_M_PER_LSB / T / (FORCE_WINDOW as f64 * T);
    assert!(
        worst < bound + 0.5,
        "a free mass implied {worst} N (bound {bound})"
    );
    // Held at the set point: the spring's 45 N, also across a 20 ms gap in the samples.
    let mut held = observer();
    for k in (0..40).chain(80..90) {
        held.push(k as f64 * T, lvdt(XMD_M), 0.0);
        if k > 10 {
            let f = held.force().expect("the window is full");
            assert!(
                (f - 45.0).abs() < 1.0,
                "held mass implied {f} N at sample {k}"
            );
        }
    }
}

fn view(force: f64, max_delta: f64) -> Option<WindowView> {
    Some(WindowView {
        force,
        max_delta,
        max_interval_s: T,
    })
}

#[test]
fn the_cross_check_stops_only_on_a_pushed_mass_without_its_tip_or_a_deep_tip() {
    let cfg = CrossCheckConfig::default();
    let n = cfg.cycles;
    // The tip 2 mm behind a free mass: a bounce, fine for ever.
    let mut c = CrossCheck::new(&cfg, T);
    for _ in 0..100 {
        c.check(-2e-3, view(1.0, -2e-3)).unwrap();
    }
    // Pushed, and the tip touched the mass inside the window (it just left): fine.
    for _ in 0..100 {
        c.check(-2e-3, view(300.0, 0.1e-3)).unwrap();
    }
    // The tip 2 mm behind a mass pushed with 45 N through the whole window: a stop after
    // `cycles` frames.
    for k in 1..n {
        assert!(
            c.check(-2e-3, view(45.0, -2e-3)).is_ok(),
            "stopped after {k}"
        );
    }
    match c.check(-2e-3, view(45.0, -2e-3)) {
        Err(InputFault::SensorMismatch { cycles, .. }) => assert_eq!(cycles, n),
        other => panic!("expected a mismatch, got {other:?}"),
    }
    // A good frame in between starts the count again.
    let mut c = CrossCheck::new(&cfg, T);
    for _ in 0..10 {
        for _ in 1..n {
            c.check(-2e-3, view(45.0, -2e-3)).unwrap();
        }
        c.check(0.1e-3, view(45.0, 0.1e-3)).unwrap();
    }
    // Frames 5 periods apart (a loaded box): a whole bounce could hide between two of
    // them, so the window cannot say the tip never touched; no stop.
    let sparse = Some(WindowView {
        force: 45.0,
        max_delta: -2e-3,
        max_interval_s: 5.0 * T,
    });
    for _ in 0..100 {
        c.check(-2e-3, sparse).unwrap();
    }
    // The tip 6 mm inside the mass: a stop whatever the force (or none known yet).
    let mut c = CrossCheck::new(&cfg, T);
    for _ in 1..n {
        c.check(6e-3, None).unwrap();
    }
    assert!(matches!(
        c.check(6e-3, None),
        Err(InputFault::SensorMismatch { .. })
    ));
}

/// A frame of the paper's arm at joint counts `c` with the LVDT at `xm`.
fn frame(seq: u64, c: [u32; 2], xm: f64) -> SensorFrame {
    SensorFrame {
        header: Header { seq, stamp_ns: seq },
        sample_ns: seq,
        plant_time_ns: seq * 500_000,
        resolver_counts: c,
        amp_status: [amp::ENABLED; 2],
        board_flags: board::LOCKSTEP,
        lvdt_code: position_to_lvdt(xm),
        read_flags: 0,
    }
}

/// The joint counts of the tip at (`x1`, xrd2).
fn counts_at(x1: f64) -> [u32; 2] {
    let q = inverse_elbow_negative([x1, XRD2_M], 0.35, 0.35).unwrap();
    [angle_to_counts(q[0]), angle_to_counts(q[1])]
}

/// Runs the engine over `frames` (tick, counts, xm); returns the first stop.
fn drive(frames: &[(u64, [u32; 2], f64)]) -> Option<(ControllerStatus, String)> {
    let sc = Scenario::builtin("paper").unwrap();
    let mut e = CycleEngine::new(&sc.controller, T);
    let (mut c, mut t) = (Command::default(), ControllerTelemetry::default());
    for (k, &(tick, counts, xm)) in frames.iter().enumerate() {
        e.set_tick(tick, tick * 500_000);
        if let Verdict::Stop(s) = e.run(&frame(k as u64, counts, xm), &mut c, &mut t) {
            return Some((s, format!("{:?}", e.stop_detail())));
        }
    }
    None
}

/// Issue 16: in steady contact, a 12 ms gap in the frames, after which the elbow has
/// turned 51 counts (the tip moved 0.16 mm along X2, the mass did not move) while the
/// base joint stays still for 57 frames. The old rule (the two resolvers always coupled)
/// stopped a healthy run on that; the base joint is genuinely still.
#[test]
fn a_still_joint_in_steady_contact_after_a_stall_is_not_frozen() {
    let stall = |x1: f64, xm: f64| {
        let g = counts_at(x1);
        let mut frames: Vec<_> = (0..100).map(|k| (k, g, xm)).collect();
        for k in 0..57 {
            frames.push((124 + k, [g[0], g[1] + 51], xm));
        }
        frames
    };
    // Steady contact at the set point: the tip 0.15 mm into the mass held at xmd.
    assert_eq!(drive(&stall(XMD_M + 0.15e-3, XMD_M)), None);
    // The same motion out of contact (the mass at rest, the tip 5 mm short of it) is the
    // out-of-contact coupling, and the rule is live there.
    let stop = drive(&stall(X0_M - 5e-3, X0_M)).expect("the out-of-contact rule fires");
    assert_eq!(stop.0, ControllerStatus::InvalidInput, "{}", stop.1);
    assert!(stop.1.contains("Frozen"), "{}", stop.1);
}

/// A stuck base resolver while the arm pushes the mass along X1 at 5 mm/s (both joints
/// turn, the mass follows): caught, in contact, through the mass.
#[test]
fn a_stuck_resolver_while_pushing_is_caught_through_the_mass() {
    let at = |k: u64| XMD_M + 0.15e-3 + 5e-3 * k as f64 * T;
    let frames: Vec<_> = (0..300u64)
        .map(|k| {
            let c = counts_at(at(k));
            let c1 = if k < 100 { c[0] } else { counts_at(at(100))[0] };
            (k, [c1, c[1]], at(k) - 0.15e-3)
        })
        .collect();
    let stop = drive(&frames).expect("a stuck resolver is caught");
    println!("stuck resolver while pushing: {stop:?}");
    assert!(
        stop.1.contains("Frozen { channel: 1") || stop.0 == ControllerStatus::SensorMismatch,
        "{stop:?}"
    );
}
