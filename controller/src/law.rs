//! The pure control laws: the paper's adaptive Lyapunov-based law (docs/model.md §2, §3 steps
//! 3–7) and the task-space PD baseline, each implementing [`Law`], held by one
//! [`ControlLaw`] the real-time loop and the bench's replay both call.
//!
//! Adding a law: a variant and its row in `msr_shared::config::LawKind` (name, telemetry
//! code, whether it uses the LVDT and adapts), its configuration table in
//! `msr_shared::config::ControllerConfig` (as `[controller.pd]`, `PdConfig`), a module here
//! implementing [`Law`] whose constructor takes that table and the [`Task`], and its arm in
//! [`ControlLaw`] (`new`, `law`, `law_mut`; the compiler lists them).
//!
//! A step takes a [`Measurement`] (measured q, backward-difference q̇, measured xm, ẋm),
//! computes the torque before saturation and advances the law's states by forward Euler.
//! No allocation, IO, lock or clock.

pub mod adaptive;
pub mod pd;
pub mod projection;
pub mod task_space;

pub use adaptive::{AdaptiveIntermediates, AdaptiveLaw};
pub use pd::PdLaw;

#[cfg(doc)]
use msr_shared::config::LawInfo;
use msr_shared::config::{ControllerConfig, Gains, LawKind};

/// What every law is given besides its own configuration: the set points and the known
/// link lengths (`controller.xmd`, `xrd2`, `l1`, `l2`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Task {
    /// Set point xd = (xmd, xrd2): the mass's, and the tip's along X2, m.
    pub xd: [f64; 2],
    /// Known link 1 length, m.
    pub l1: f64,
    /// Known link 2 length, m.
    pub l2: f64,
}

impl Task {
    /// The task of `cfg`.
    pub fn of(cfg: &ControllerConfig) -> Self {
        Self {
            xd: [cfg.xmd, cfg.xrd2],
            l1: cfg.l1,
            l2: cfg.l2,
        }
    }
}

/// What the controller knows at one sample: measured joint angles and mass position and
/// their backward-difference velocities.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Joint angles q, rad.
    pub q: [f64; 2],
    /// Joint velocities q̇, rad/s.
    pub qdot: [f64; 2],
    /// Mass position xm, m.
    pub xm: f64,
    /// Mass velocity ẋm, m/s.
    pub xmdot: f64,
}

/// The signals every law reports at one step, for telemetry and the command; `tau` is
/// before saturation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawOutput {
    /// Mass error em = xmd − xm, m.
    pub em: f64,
    /// Desired tip trajectory xrd1, m.
    pub xrd1: f64,
    /// Its derivative ẋrd1, m/s.
    pub xrd1_dot: f64,
    /// Measured tip position xr, m.
    pub xr: [f64; 2],
    /// Tip error er = xrd − xr, m.
    pub er: [f64; 2],
    /// Filtered tip error rr = ėr + α er, m/s.
    pub rr: [f64; 2],
    /// Measured contact flag Λ (0 or 1).
    pub contact: f64,
    /// Task-space force F, N.
    pub force: [f64; 2],
    /// Joint torque τ = JᵀF before saturation, N·m.
    pub tau: [f64; 2],
    /// The filter and estimates of a law that adapts ([`LawInfo::adapts`]), `None` for
    /// one that does not.
    pub adaptation: Option<Adaptation>,
}

impl LawOutput {
    /// What telemetry reports before the law's first step: every signal zero.
    pub const ZERO: LawOutput = LawOutput {
        em: 0.0,
        xrd1: 0.0,
        xrd1_dot: 0.0,
        xr: [0.0; 2],
        er: [0.0; 2],
        rr: [0.0; 2],
        contact: 0.0,
        force: [0.0; 2],
        tau: [0.0; 2],
        adaptation: Some(Adaptation::ZERO),
    };
}

/// What an adapting law reports besides [`LawOutput`]'s common signals: its mass-error
/// filter and its estimates, the values *before* this step's update.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Adaptation {
    /// Filter state ef (before the update).
    pub ef: f64,
    /// Filter derivative ėf.
    pub ef_dot: f64,
    /// Filtered mass error ηm.
    pub eta_m: f64,
    /// θ̂dk before the update.
    pub theta_dk: f64,
    /// θ̂r before the update.
    pub theta_r: [f64; 10],
}

impl Adaptation {
    /// All zero.
    pub const ZERO: Adaptation = Adaptation {
        ef: 0.0,
        ef_dot: 0.0,
        eta_m: 0.0,
        theta_dk: 0.0,
        theta_r: [0.0; 10],
    };

    /// What telemetry reports for a law that does not adapt: a zero filter and the
    /// configured initial estimates (recorded runs of the PD baseline carry these).
    pub fn not_adapted(cfg: &ControllerConfig) -> Self {
        Self {
            theta_dk: cfg.theta_dk0,
            theta_r: cfg.theta_r0,
            ..Self::ZERO
        }
    }
}

/// The interface of a control law: one step from a measurement, its gains for live
/// tuning, a reset. What a law *is* (name, telemetry code, whether it uses the LVDT and
/// adapts) is its row of [`LawKind::info`]. No allocation, IO, lock or clock.
pub trait Law {
    /// Which law this is.
    fn kind(&self) -> LawKind;
    /// One control step (docs/model.md §3 steps 3–5 and 7): compute from `m` and the
    /// current states, then update the states.
    fn control(&mut self, m: &Measurement) -> LawOutput;
    /// The gains live tuning reads (`controller.gains`, the adaptive law's; a law with
    /// gains of its own, as the PD law, returns what was last set).
    fn gains(&self) -> Gains;
    /// Replaces the gains for live tuning; takes effect at the next step. The caller
    /// validates them ([`Gains::validate`]). A law that does not use them (the PD law)
    /// only keeps them to read back.
    fn set_gains(&mut self, g: &Gains);
    /// Returns the law's states to their configured initial values (a stateless law has
    /// nothing to do).
    fn reset(&mut self) {}
}

/// A control law selected by the configuration.
///
/// Both variants are held inline (no `Box`): the law is built once at start-up and
/// stepped in place in the real-time loop.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum ControlLaw {
    /// The paper's adaptive law.
    Adaptive(AdaptiveLaw),
    /// The PD baseline.
    Pd(PdLaw),
}

impl ControlLaw {
    /// The law `cfg.law` with its own configuration (the adaptive law: `controller.gains`,
    /// bounds and initial states; the PD law: `controller.pd`) and the set points and
    /// geometry; `period_s` is the forward-Euler period T. Every law starts with
    /// `controller.gains` as the gains live tuning reads.
    pub fn new(cfg: &ControllerConfig, period_s: f64) -> Self {
        let mut law = match cfg.law {
            LawKind::Adaptive => Self::Adaptive(AdaptiveLaw::new(cfg, period_s)),
            LawKind::Pd => Self::Pd(PdLaw::new(&cfg.pd, Task::of(cfg))),
        };
        law.set_gains(&cfg.gains);
        law
    }

    /// The law behind its interface.
    pub fn law(&self) -> &dyn Law {
        match self {
            Self::Adaptive(law) => law,
            Self::Pd(law) => law,
        }
    }

    /// The law behind its interface, to step or tune.
    pub fn law_mut(&mut self) -> &mut dyn Law {
        match self {
            Self::Adaptive(law) => law,
            Self::Pd(law) => law,
        }
    }

    /// One control step, see [`Law::control`].
    #[inline]
    pub fn step(&mut self, m: &Measurement) -> LawOutput {
        self.law_mut().control(m)
    }

    /// Which law this is.
    pub fn kind(&self) -> LawKind {
        self.law().kind()
    }

    /// The gains in use.
    pub fn gains(&self) -> Gains {
        self.law().gains()
    }

    /// Replaces the gains, see [`Law::set_gains`].
    pub fn set_gains(&mut self, g: &Gains) {
        self.law_mut().set_gains(g)
    }

    /// Returns the law's states to their configured initial values.
    pub fn reset(&mut self) {
        self.law_mut().reset()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_reports_estimates_before_update_and_gains_take_effect_next_step() {
        let cfg = ControllerConfig::default();
        let mut law = ControlLaw::new(&cfg, 0.5e-3);
        assert_eq!(law.kind(), LawKind::Adaptive);
        let q = msr_shared::kinematics::inverse_elbow_negative([0.2324, 0.37], 0.35, 0.35)
            .expect("reachable");
        let m = Measurement {
            q,
            qdot: [0.02, -0.01],
            xm: 0.2322,
            xmdot: 0.004,
        };
        let a0 = law.step(&m);
        let a = a0
            .adaptation
            .expect("the adaptive law reports its adaptation");
        assert_eq!(a.theta_r, cfg.theta_r0);
        assert_eq!(a.theta_dk, cfg.theta_dk0);
        assert_eq!(a.ef, cfg.ef0);
        assert_eq!(a0.contact, 1.0);
        let b = law.step(&m).adaptation.unwrap();
        assert_ne!(b.theta_r, a.theta_r);
        assert_eq!(b.ef, a.ef + 0.5e-3 * a.ef_dot);

        let mut g = law.gains();
        g.k3 = [2.0 * g.k3[0], g.k3[1]];
        law.set_gains(&g);
        assert_eq!(law.gains(), g);
        let mut reference = law.clone();
        reference.set_gains(&cfg.gains);
        let (c, c0) = (law.step(&m), reference.step(&m));
        assert_ne!(c.force[0], c0.force[0]);
        assert_eq!(c.force[1], c0.force[1]);

        let mut pd = ControlLaw::new(
            &ControllerConfig {
                law: LawKind::Pd,
                ..cfg
            },
            0.5e-3,
        );
        assert_eq!(pd.kind(), LawKind::Pd);
        assert_eq!(pd.step(&m).adaptation, None, "the PD law does not adapt");
    }
}
