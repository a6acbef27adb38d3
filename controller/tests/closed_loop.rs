//! The control law and the pure plant model in one thread, no IPC, with the discrete scheme
//! of docs/model.md §3: 2 kHz control, RK4 with h = 50 µs ×10 per period, zero-order-hold
//! torque, resolvers and LVDT quantised through the `SensorFrame` encodings and decoded by
//! the [`MeasurementPath`] (backward-difference velocities), saturation at
//! `ControllerConfig::saturation_nm()`, no computational delay. Errors are evaluated on
//! the TRUE plant states.

use controller::law::ControlLaw;
use controller::measurement::MeasurementPath;
use controller::sanity::{InputFault, RailRule};
use controller::saturation::saturate;
use msr_shared::config::{ControllerConfig, LawKind, PlantConfig, TimingConfig};
use msr_shared::constants::{LVDT_CENTRE_M, LVDT_CODE_MAX};
use msr_shared::encoding::{LVDT_M_PER_LSB, angle_to_counts, position_to_lvdt};
use msr_shared::kinematics::tip_position;
use msr_shared::wire::SensorFrame;
use plant_daemon::model::PlantModel;

/// Figures of one run.
#[derive(Debug)]
struct Run {
    /// Control steps run (fewer than asked when an input fault stopped the run).
    steps: usize,
    /// The input fault that stopped the run (the real-time loop's safe stop), and when.
    fault: Option<(f64, InputFault)>,
    /// Largest true mass position, m.
    xm_max: f64,
    /// Impacts within the final window.
    impacts_in_window: usize,
    /// θ̂dk range over the final window.
    theta_dk_window: [f64; 2],
    /// Time of the first contact (true δ ≥ 0), s.
    first_contact_s: Option<f64>,
    /// Last control instant with the tip off the mass (true δ < 0) after the first
    /// contact, s.
    last_separation_s: Option<f64>,
    /// Number of contact onsets (impacts) seen at the control rate.
    impacts: usize,
    /// Over the final window: max |em|, max |er1|, max |er2| (true states), m.
    max_em: f64,
    max_er1: f64,
    max_er2: f64,
    /// Over the final window: mean em, mean er2, m.
    mean_em: f64,
    mean_er2: f64,
    /// Contact fraction over the final window.
    contact_fraction: f64,
    /// θ̂dk at the end.
    theta_dk_end: f64,
    /// Control steps with the torque limited.
    limited_steps: usize,
    /// Peak contact force, N.
    peak_force: f64,
    /// Final true penetration, m.
    final_penetration: f64,
    /// Mechanical energy at the end, J.
    final_energy: f64,
}

/// Runs the loop for `duration_s`; statistics over the final `window_s`. With
/// `lvdt_rail_fault` the first railed LVDT code stops the run (the rail rule with no
/// railed cycle allowed); without, it decodes as the rail position.
fn run(
    plant_cfg: &PlantConfig,
    ctrl: &ControllerConfig,
    duration_s: f64,
    window_s: f64,
    lvdt_rail_fault: bool,
) -> Run {
    let timing = TimingConfig::default();
    let t = timing.control_period_s;
    let h = timing.substep_s;
    let n_sub = timing.substeps_per_period();
    assert_eq!(n_sub, 10);
    let model = PlantModel::from_config(plant_cfg);
    let mut s = model.initial_state().expect("initial pose reachable");
    let mut path = MeasurementPath::new(&ctrl.safety, t);
    let mut rail = lvdt_rail_fault.then(|| RailRule::new(0));
    let mut law = ControlLaw::new(ctrl, t);
    let limit = ctrl.saturation_nm();

    let steps = (duration_s / t).round() as usize;
    let window_from = steps - (window_s / t).round() as usize;
    let mut r = Run {
        steps: 0,
        fault: None,
        xm_max: f64::NEG_INFINITY,
        impacts_in_window: 0,
        theta_dk_window: [f64::INFINITY, f64::NEG_INFINITY],
        first_contact_s: None,
        last_separation_s: None,
        impacts: 0,
        max_em: 0.0,
        max_er1: 0.0,
        max_er2: 0.0,
        mean_em: 0.0,
        mean_er2: 0.0,
        contact_fraction: 0.0,
        theta_dk_end: f64::NAN,
        limited_steps: 0,
        peak_force: 0.0,
        final_penetration: f64::NAN,
        final_energy: f64::NAN,
    };
    let mut was_in_contact = false;
    let mut n_window = 0usize;
    for k in 0..steps {
        let time = k as f64 * t;
        // 1–2: sample the registers, decode, backward differences.
        let frame = SensorFrame {
            resolver_counts: [angle_to_counts(s[0]), angle_to_counts(s[1])],
            lvdt_code: position_to_lvdt(s[4]),
            ..SensorFrame::default()
        };
        let checked = match &mut rail {
            Some(rail) => rail.check(frame.lvdt_code),
            None => Ok(()),
        };
        let m = match checked.and_then(|()| path.update(&frame)) {
            Ok(m) => m,
            Err(e) => {
                r.fault = Some((time, e));
                break;
            }
        };
        r.steps += 1;
        // 3–5 and 7: the law.
        let out = law.step(&m);
        // 6: saturation.
        assert!(
            out.tau[0].is_finite() && out.tau[1].is_finite(),
            "non-finite torque at t = {time}"
        );
        let (tau, limited) = saturate(out.tau, limit);
        r.limited_steps += usize::from(limited);

        // Record on the true state at t_k.
        let xr = tip_position([s[0], s[1]], plant_cfg.l1, plant_cfg.l2);
        let delta = xr[0] - s[4];
        let in_contact = delta >= 0.0;
        r.xm_max = r.xm_max.max(s[4]);
        if in_contact && !was_in_contact {
            r.impacts += 1;
            r.impacts_in_window += usize::from(k >= window_from);
            r.first_contact_s.get_or_insert(time);
        }
        if !in_contact && r.first_contact_s.is_some() {
            r.last_separation_s = Some(time);
        }
        was_in_contact = in_contact;
        r.peak_force = r.peak_force.max(model.contact_force(&s));
        if k >= window_from {
            let em = ctrl.xmd - s[4];
            let er1 = out.xrd1 - xr[0];
            let er2 = ctrl.xrd2 - xr[1];
            r.max_em = r.max_em.max(em.abs());
            r.max_er1 = r.max_er1.max(er1.abs());
            r.max_er2 = r.max_er2.max(er2.abs());
            r.mean_em += em;
            r.mean_er2 += er2;
            r.contact_fraction += if in_contact { 1.0 } else { 0.0 };
            let theta_dk = out.adaptation.map_or(ctrl.theta_dk0, |a| a.theta_dk);
            r.theta_dk_window[0] = r.theta_dk_window[0].min(theta_dk);
            r.theta_dk_window[1] = r.theta_dk_window[1].max(theta_dk);
            n_window += 1;
        }
        // 8: integrate the plant over [t_k, t_k + T] with the torque held.
        for _ in 0..n_sub {
            s = model.rk4_step(&s, tau, h);
        }
        assert!(
            s.iter().all(|x| x.is_finite()),
            "plant diverged at t = {time}"
        );
    }
    r.theta_dk_end = match &law {
        ControlLaw::Adaptive(a) => a.theta_dk(),
        ControlLaw::Pd(_) => ctrl.theta_dk0,
    };
    let nw = n_window as f64;
    r.mean_em /= nw;
    r.mean_er2 /= nw;
    r.contact_fraction /= nw;
    let xr = tip_position([s[0], s[1]], plant_cfg.l1, plant_cfg.l2);
    r.final_penetration = xr[0] - s[4];
    r.final_energy = model.energy(&s);
    r
}

fn report(name: &str, r: &Run) {
    eprintln!(
        "{name}: {} steps, fault {:?}; max xm {:.2} mm (LVDT top rail {:.2} mm); \
         first contact {:?} s, last separation {:?} s, {} impacts ({} in the last 2 s); \
         last 2 s: max|em| {:.2} µm, max|er1| {:.2} µm, max|er2| {:.2} µm, mean em {:.2} µm, \
         mean er2 {:.2} µm, contact {:.1} %, θ̂dk in [{:.5}, {:.5}]; \
         θ̂dk(end) {:.6} ({:+.2} % of ks/KI); limited {} steps; peak Fm {:.1} N; \
         final δ {:.2} µm; final energy {:.4} J",
        r.steps,
        r.fault.map(|(t, e)| format!("{e} at t = {t:.4} s")),
        r.xm_max * 1e3,
        (LVDT_CENTRE_M + LVDT_CODE_MAX as f64 * LVDT_M_PER_LSB) * 1e3,
        r.first_contact_s,
        r.last_separation_s,
        r.impacts,
        r.impacts_in_window,
        r.max_em * 1e6,
        r.max_er1 * 1e6,
        r.max_er2 * 1e6,
        r.mean_em * 1e6,
        r.mean_er2 * 1e6,
        100.0 * r.contact_fraction,
        r.theta_dk_window[0],
        r.theta_dk_window[1],
        r.theta_dk_end,
        100.0 * (r.theta_dk_end / 0.005 - 1.0),
        r.limited_steps,
        r.peak_force,
        r.final_penetration * 1e6,
        r.final_energy,
    );
}

#[test]
fn adaptive_law_converges_on_the_dissipative_plant() {
    let plant = PlantConfig::default();
    assert!(!plant.lossless && plant.contact_damping > 0.0);
    let ctrl = ControllerConfig::default();
    let r = run(&plant, &ctrl, 10.0, 2.0, true);
    report("adaptive, dissipative plant", &r);
    assert!(r.fault.is_none(), "input fault: {:?}", r.fault);
    assert_eq!(r.steps, 20_000);
    assert!(
        r.first_contact_s.is_some(),
        "the robot never reached the mass"
    );
    let last_sep = r.last_separation_s.unwrap_or(0.0);
    assert!(
        last_sep < 8.0,
        "contact not permanent: last separation at {last_sep} s"
    );
    assert_eq!(r.contact_fraction, 1.0);
    assert!(r.max_em < 20e-6, "max |em| = {} µm", r.max_em * 1e6);
    assert!(r.max_er1 < 20e-6, "max |er1| = {} µm", r.max_er1 * 1e6);
    assert!(r.max_er2 < 50e-6, "max |er2| = {} µm", r.max_er2 * 1e6);
    let ratio = r.theta_dk_end / plant.theta_dk_true();
    assert!((ratio - 1.0).abs() < 0.05, "θ̂dk(end)/θdk = {ratio}");
    // In steady contact the penetration is the spring load over KI: ks (xmd − x0)/KI.
    let delta_eq = plant.ks * (ctrl.xmd - plant.x0) / plant.ki;
    assert!((r.final_penetration - delta_eq).abs() < 0.05 * delta_eq);
}

fn pd_config() -> ControllerConfig {
    ControllerConfig {
        law: LawKind::Pd,
        ..ControllerConfig::default()
    }
}

/// The PD approach overshoots: the tip drives the mass beyond the LVDT's +50.8 mm, and
/// the measurement path stops the run (the real-time loop would safe-stop) during the
/// first half second.
#[test]
fn pd_baseline_overshoot_rails_the_lvdt() {
    let r = run(&PlantConfig::default(), &pd_config(), 10.0, 2.0, true);
    report("PD, dissipative plant, LVDT rail fault on", &r);
    match r.fault {
        Some((t, InputFault::LvdtAtRail { code })) => {
            assert_eq!(code as i32, LVDT_CODE_MAX);
            assert!(t < 0.5, "{t}");
        }
        other => panic!("expected an LVDT rail fault, got {other:?}"),
    }
}

#[test]
fn pd_baseline_leaves_a_millimetre_mass_error() {
    let plant = PlantConfig::default();
    let ctrl = pd_config();
    // PD does not use xm, so the railed LVDT during the approach does not affect it.
    let r = run(&plant, &ctrl, 10.0, 2.0, false);
    report("PD, dissipative plant, LVDT rail fault off", &r);
    assert!(r.fault.is_none(), "{:?}", r.fault);
    // Static balance in contact: k3₁α₁(xmd − xr1) = ks(xm − x0) = KI δ. With
    // e = xmd − xm and δ = ks (xmd − x0 − e)/KI:
    // e = ks (xmd − x0)(1 + kp/KI) / (kp + ks + kp ks/KI), kp = k3₁α₁.
    let kp = ctrl.gains.k3[0] * ctrl.gains.alpha[0];
    let (ks, ki) = (plant.ks, plant.ki);
    let span = ctrl.xmd - plant.x0;
    let em_static = (ks * span * (1.0 + kp / ki)) / (kp + ks + kp * ks / ki);
    eprintln!("PD static em prediction {:.1} µm", em_static * 1e6);
    assert!(r.first_contact_s.is_some());
    assert_eq!(r.contact_fraction, 1.0);
    assert!(
        r.mean_em > 1e-3,
        "PD should leave a millimetre-scale mass error, mean em = {} µm",
        r.mean_em * 1e6
    );
    assert!(
        (r.mean_em - em_static).abs() < 0.02 * em_static,
        "mean em {} µm vs static prediction {} µm",
        r.mean_em * 1e6,
        em_static * 1e6
    );
}

/// The paper's loss-free plant (docs/model.md §5), reported. With the real measurement path
/// the first rebound rails the LVDT and the run stops; with the rail check off, the run
/// is reported with only sanity assertions (finite, mass in the working range).
#[test]
fn adaptive_law_on_the_lossless_plant_is_reported() {
    let plant = PlantConfig {
        lossless: true,
        ..PlantConfig::default()
    };
    let ctrl = ControllerConfig::default();
    let r = run(&plant, &ctrl, 10.0, 2.0, true);
    report("adaptive, paper-lossless plant, LVDT rail fault on", &r);
    let r = run(&plant, &ctrl, 10.0, 2.0, false);
    report("adaptive, paper-lossless plant, LVDT rail fault off", &r);
    assert!(r.fault.is_none(), "{:?}", r.fault);
    assert!(r.first_contact_s.is_some());
    assert!(r.max_em < 0.05, "mass left the working range");
}
