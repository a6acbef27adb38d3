//! Every rule on the inputs, and [`InputFault`], the reasons a frame is refused
//! (docs/model.md §9). The per-sample rules (register range, speed, singularity,
//! finiteness: [`SampleRules`], in `sanity/sample.rs`) run as the measurement path
//! decodes a frame; the rules that need more than one sample run on the decoded frame
//! ([`Sanity`]): the LVDT rail, the frozen register and the cross-check of the resolvers
//! against the LVDT.
//!
//! Two of them reason about the mass the way the physics does. A mass on a spring that
//! nothing touches obeys `m ẍ + ks (x − x0) = 0`; the contact force the LVDT's own motion
//! implies, `F̂ = m ẍ + ks (x − x0)`, taken over a short window as an impulse
//! ([`MassObserver`]), says whether the tip is pushing it, without trusting the resolvers.
//! When it is:
//! * the tip computed from the resolvers must be at the mass ([`CrossCheck`]): a reversed
//!   or stuck resolver makes the measured tip leave a mass that is still being pushed, and
//!   a stuck LVDT makes a pushing tip seem to leave the mass;
//! * the tip's X1 is the mass's X1, so the LVDT and one resolver imply how far the other
//!   resolver must have turned (the X1 row of the Jacobian), and the tip implies how far
//!   the LVDT must have moved ([`FrozenRule`]).
//!
//! Out of contact the arm's two joints are independent degrees of freedom; they are
//! coupled only by the law's approach, which turns both, so there a register that stays
//! still while the other joint turns is taken as frozen. Everything here is fixed-size
//! and allocates nothing.

mod sample;
pub use sample::SampleRules;

use crate::law::Measurement;
use msr_shared::config::{ControllerConfig, CrossCheckConfig};
use msr_shared::constants::RESOLVER_COUNTS_PER_REV;
use msr_shared::encoding::{LVDT_M_PER_LSB, RESOLVER_RAD_PER_COUNT, counts_step, lvdt_at_rail};
use msr_shared::kinematics::{jacobian, tip_position};
use msr_shared::wire::SensorFrame;

/// Why a sensor frame was refused. Joints are numbered 1 and 2.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum InputFault {
    /// A resolver register holds a count outside one revolution.
    #[error(
        "resolver {joint} reads {counts} counts, outside 0..{max} (register glitch)",
        max = RESOLVER_COUNTS_PER_REV
    )]
    ResolverOutOfRange {
        /// Joint, 1 or 2.
        joint: u8,
        /// The raw count.
        counts: u32,
    },
    /// The LVDT code sits on an ADC rail, open circuit or mass out of range, for more
    /// cycles than allowed ([`RailRule`]).
    #[error(
        "LVDT code {code} is at the ADC rail (−32768/32767): sensor open or mass outside ±50.8 mm"
    )]
    LvdtAtRail {
        /// The raw code.
        code: i16,
    },
    /// A joint moved further in one period than its speed limit allows.
    #[error(
        "joint {joint} moved {step_rad:.6} rad in one period; limit {limit_rad:.6} rad (controller.safety.max_joint_speed_rad_s)"
    )]
    JointJump {
        /// Joint, 1 or 2.
        joint: u8,
        /// The step q_k − q_{k−1}, rad.
        step_rad: f64,
        /// The largest step accepted, rad.
        limit_rad: f64,
    },
    /// The mass moved further in one period than its speed limit allows.
    #[error(
        "mass moved {step_m:.6} m in one period; limit {limit_m:.6} m (controller.safety.max_mass_speed_m_s)"
    )]
    MassJump {
        /// The step xm_k − xm_{k−1}, m.
        step_m: f64,
        /// The largest step accepted, m.
        limit_m: f64,
    },
    /// The elbow is too close to the singularity (|sin q2| too small for J⁻¹).
    #[error(
        "elbow near singular: q2 = {q2:.6} rad, |sin q2| = {abs_sin_q2:.4} < {limit} (controller.safety.min_abs_sin_q2)"
    )]
    NearSingular {
        /// Measured q2, rad.
        q2: f64,
        /// |sin q2|.
        abs_sin_q2: f64,
        /// The smallest |sin q2| accepted.
        limit: f64,
    },
    /// A decoded value or velocity is not finite.
    #[error("a decoded measurement is not finite")]
    NonFinite,
    /// A register stopped changing while the channels coupled to it say it should have
    /// moved: a stuck or dropped-out sensor ([`FrozenRule`]).
    #[error(
        "{} register frozen for {cycles} cycles while the coupled channels imply it moved {moved} counts (stuck or dropped-out sensor)",
        match channel { 1 => "resolver 1", 2 => "resolver 2", _ => "LVDT" }
    )]
    Frozen {
        /// 1, 2: resolver of that joint; 3: LVDT.
        channel: u8,
        /// Consecutive fresh frames with the same value.
        cycles: u32,
        /// How far the coupled channels imply it moved meanwhile, counts (resolver) or
        /// LSB (LVDT).
        moved: u32,
    },
    /// The tip from the resolvers and the mass from the LVDT disagree: the mass is pushed
    /// with no tip at it, or the tip is deep inside the mass ([`CrossCheck`]).
    #[error(
        "resolvers and LVDT disagree for {cycles} cycles: the tip is {:.3} mm {} the mass while the mass's motion implies {force_n:.0} N of contact force (controller.safety.cross_check)",
        delta_m.abs() * 1e3, if *delta_m < 0.0 { "behind" } else { "inside" }
    )]
    SensorMismatch {
        /// Measured penetration xr1 − xm, m (negative: the tip behind the mass).
        delta_m: f64,
        /// Contact force the LVDT's motion implies, N.
        force_n: f64,
        /// Consecutive fresh frames of disagreement.
        cycles: u32,
    },
}

/// Frozen-sensor rule: a register (resolver 1, resolver 2, LVDT) that has not changed for
/// this many consecutive fresh frames while the coupled channels imply it should have
/// moved more than [`FROZEN_MOTION_COUNTS`] is a stuck or dropped-out sensor. The response
/// is a safe stop ([`msr_shared::wire::ControllerStatus::InvalidInput`]), not a hold: the
/// law would integrate a lie, and holding the last torque in contact pushes blind. 40
/// cycles = 20 ms at 2 kHz. An LVDT code on a rail is clipped, not frozen: the rail rule
/// (`controller.safety.lvdt_rail_max_cycles`) owns it.
pub const FROZEN_CYCLES: u32 = 40;
/// See [`FROZEN_CYCLES`]: resolver counts (1e-5 rad) or LVDT LSB (1.55 µm).
pub const FROZEN_MOTION_COUNTS: u32 = 50;
/// Fresh frames the implied force is taken over (3 ms at 2 kHz): long enough that the
/// LVDT's quantisation makes at most ±4 N of it, short enough that it follows an impact.
pub const FORCE_WINDOW: usize = 6;
/// Smallest |∂xr1/∂q| (m/rad) for which the X1 row says how far that joint turned; below
/// it the joint barely moves the tip along X1 and the rule falls back to the other joint.
const MIN_X1_LEVER_M: f64 = 0.02;

/// The contact force the LVDT's motion implies, from the last [`FORCE_WINDOW`] + 1 fresh
/// samples: the impulse `m Δẋ + ∫ ks (x − x0) dt` over the window divided by its length.
/// Irregular sample times (held reads, a stall) are allowed: the impulse stays an impulse.
#[derive(Debug, Clone, Copy)]
pub struct MassObserver {
    t: [f64; FORCE_WINDOW + 2],
    x: [f64; FORCE_WINDOW + 2],
    delta: [f64; FORCE_WINDOW + 2],
    n: usize,
    head: usize,
    mass_kg: f64,
    spring: f64,
    x0: f64,
}

impl MassObserver {
    /// An observer of a mass `mass_kg` on a spring `spring` N/m with rest position `x0`.
    pub fn new(mass_kg: f64, spring: f64, x0: f64) -> Self {
        Self {
            t: [0.0; FORCE_WINDOW + 2],
            x: [0.0; FORCE_WINDOW + 2],
            delta: [0.0; FORCE_WINDOW + 2],
            n: 0,
            head: 0,
            mass_kg,
            spring,
            x0,
        }
    }

    /// Forgets every sample (the LVDT left the rail, or the run restarted).
    pub fn reset(&mut self) {
        self.n = 0;
    }

    /// Adds the sample `x` (m) taken at `t` (s), with the measured penetration `delta`
    /// (xr1 − xm from the resolvers and this LVDT sample, m).
    pub fn push(&mut self, t: f64, x: f64, delta: f64) {
        self.head = (self.head + 1) % self.t.len();
        self.t[self.head] = t;
        self.x[self.head] = x;
        self.delta[self.head] = delta;
        self.n = (self.n + 1).min(self.t.len());
    }

    /// The largest measured penetration over the samples the force is taken from (the tip
    /// came closest to the mass), once the window is full.
    pub fn max_delta(&self) -> Option<f64> {
        (self.n == self.t.len()).then(|| self.delta.iter().copied().fold(f64::MIN, f64::max))
    }

    /// The longest interval between two samples of the window, s, once it is full.
    pub fn max_interval(&self) -> Option<f64> {
        (self.n == self.t.len()).then(|| {
            (0..self.t.len() - 1)
                .map(|i| self.at(i).0 - self.at(i + 1).0)
                .fold(0.0, f64::max)
        })
    }

    /// Sample `i` back from the newest (0 = newest).
    fn at(&self, i: usize) -> (f64, f64) {
        let k = (self.head + self.t.len() - i) % self.t.len();
        (self.t[k], self.x[k])
    }

    /// The implied force, N, once the window is full.
    pub fn force(&self) -> Option<f64> {
        if self.n < self.t.len() {
            return None;
        }
        let w = FORCE_WINDOW + 1;
        let v = |i: usize| {
            let (t1, x1) = self.at(i);
            let (t0, x0) = self.at(i + 1);
            (x1 - x0) / (t1 - t0)
        };
        // Velocities at the window's two ends, each the backward difference over its
        // own interval, placed at that interval's middle.
        let mid = |i: usize| 0.5 * (self.at(i).0 + self.at(i + 1).0);
        let span_v = mid(0) - mid(w - 1);
        let (t_end, t_start) = (self.at(0).0, self.at(w - 1).0);
        if !(span_v > 0.0 && t_end > t_start) {
            return None;
        }
        let mut spring = 0.0;
        for i in 0..w - 1 {
            let ((t1, x1), (t0, x0)) = (self.at(i), self.at(i + 1));
            spring += 0.5 * (x1 + x0 - 2.0 * self.x0) * (t1 - t0);
        }
        Some(self.mass_kg * (v(0) - v(w - 1)) / span_v + self.spring * spring / (t_end - t_start))
    }
}

/// Longest interval between two fresh frames of the window, in control periods, for the
/// window to establish that the tip never touched the mass: a bounce lasts about 7 ms, so
/// between sparse frames (a loaded box, held reads) a whole contact could go unseen.
pub const MAX_WINDOW_INTERVAL_PERIODS: f64 = 4.0;

/// The cross-check: while the mass is pushed (implied force above `push_force_n`) the tip
/// must have been at the mass in the same window (within `max_gap_m` behind it at one of
/// its samples at least); it may never be more than `max_penetration_m` inside it.
/// `cycles` consecutive disagreeing frames stop the run.
#[derive(Debug, Clone)]
pub struct CrossCheck {
    cfg: CrossCheckConfig,
    max_interval_s: f64,
    run: u32,
}

/// What the window of fresh frames says, for the cross-check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowView {
    /// Implied contact force on the mass, N.
    pub force: f64,
    /// Largest measured penetration xr1 − xm over the window, m.
    pub max_delta: f64,
    /// Longest interval between two of its frames, s.
    pub max_interval_s: f64,
}

impl CrossCheck {
    /// A cross-check with these limits at control period `period_s`.
    pub fn new(cfg: &CrossCheckConfig, period_s: f64) -> Self {
        Self {
            cfg: cfg.clone(),
            max_interval_s: MAX_WINDOW_INTERVAL_PERIODS * period_s * (1.0 + 1e-9),
            run: 0,
        }
    }

    /// Checks one fresh frame: the measured penetration `delta` (xr1 − xm, m) of this
    /// frame and the window, once it is full.
    pub fn check(&mut self, delta: f64, window: Option<WindowView>) -> Result<(), InputFault> {
        let unpushed_gap = window.is_some_and(|w| {
            w.force > self.cfg.push_force_n
                && w.max_interval_s <= self.max_interval_s
                && w.max_delta < -self.cfg.max_gap_m
        });
        let disagree = unpushed_gap || delta > self.cfg.max_penetration_m;
        if !disagree {
            self.run = 0;
            return Ok(());
        }
        self.run += 1;
        if self.run >= self.cfg.cycles {
            return Err(InputFault::SensorMismatch {
                delta_m: delta,
                force_n: window.map_or(f64::NAN, |w| w.force),
                cycles: self.run,
            });
        }
        Ok(())
    }
}

/// Signed difference a − b of two registers, counts: resolvers the short way round the
/// revolution, the LVDT plainly.
fn register_step(ch: usize, a: i64, b: i64) -> i64 {
    if ch < 2 { counts_step(a, b) } else { a - b }
}

/// Per-channel freeze tracking for the frozen-sensor rule.
#[derive(Debug, Clone, Copy, Default)]
struct Freeze {
    last: i64,
    cycles: u32,
    /// All three registers when this one last changed or contact last came or went.
    snap: [i64; 3],
    /// The mass was pushed at that point (and in every cycle since).
    contact: bool,
}

/// The frozen-register rule, see [`FROZEN_CYCLES`] and the module documentation.
#[derive(Debug, Clone)]
pub struct FrozenRule {
    freeze: [Freeze; 3],
    started: bool,
    uses_xm: bool,
    l: [f64; 2],
}

impl FrozenRule {
    /// The rule for a law that uses the LVDT (`uses_xm`) on links `l` (m).
    pub fn new(uses_xm: bool, l: [f64; 2]) -> Self {
        Self {
            freeze: [Freeze::default(); 3],
            started: false,
            uses_xm,
            l,
        }
    }

    /// Checks one fresh frame: `q` the measured joint angles, `pushed` whether the mass is
    /// pushed now (from the implied force), `armed` whether the controller has commanded
    /// yet (nothing moves before).
    pub fn check(
        &mut self,
        frame: &SensorFrame,
        q: [f64; 2],
        pushed: bool,
        armed: bool,
    ) -> Result<(), InputFault> {
        let raw = [
            i64::from(frame.resolver_counts[0]),
            i64::from(frame.resolver_counts[1]),
            i64::from(frame.lvdt_code),
        ];
        if !self.started {
            self.started = true;
            self.freeze = [0, 1, 2].map(|ch| Freeze {
                last: raw[ch],
                cycles: 0,
                snap: raw,
                contact: false,
            });
            return Ok(());
        }
        let contact = pushed && self.uses_xm;
        // A code on a rail is not frozen but clipped: the rail rule owns it.
        let at_rail = lvdt_at_rail(frame.lvdt_code);
        let j = jacobian(q, self.l[0], self.l[1]);
        for ch in 0..3 {
            let f = &mut self.freeze[ch];
            if raw[ch] != f.last || (ch == 2 && at_rail) {
                *f = Freeze {
                    last: raw[ch],
                    cycles: 0,
                    snap: raw,
                    contact,
                };
                continue;
            }
            f.cycles = f.cycles.saturating_add(1);
            if f.contact != contact {
                // Contact came or went: the coupling changed, so the motion the other
                // channels imply is counted afresh from here.
                f.snap = raw;
                f.contact = contact;
            }
            if f.cycles < FROZEN_CYCLES || !armed {
                continue;
            }
            let step = |o: usize| register_step(o, raw[o], f.snap[o]);
            let implied = match ch {
                0 | 1 if f.contact && !at_rail => {
                    // The tip's X1 followed the mass: Δxm = J1i Δqi + J1j Δqj.
                    let (i, jj) = (1 - ch, ch);
                    let dxm = step(2) as f64 * LVDT_M_PER_LSB;
                    let dqi = step(i) as f64 * RESOLVER_RAD_PER_COUNT;
                    if j[0][jj].abs() >= MIN_X1_LEVER_M {
                        ((dxm - j[0][i] * dqi) / j[0][jj] / RESOLVER_RAD_PER_COUNT).abs()
                    } else {
                        step(i).unsigned_abs() as f64
                    }
                }
                0 | 1 => step(1 - ch).unsigned_abs() as f64,
                _ if f.contact => {
                    // The mass followed the tip's X1.
                    let dx1 = j[0][0] * step(0) as f64 * RESOLVER_RAD_PER_COUNT
                        + j[0][1] * step(1) as f64 * RESOLVER_RAD_PER_COUNT;
                    (dx1 / LVDT_M_PER_LSB).abs()
                }
                _ => 0.0,
            };
            if implied > f64::from(FROZEN_MOTION_COUNTS) {
                return Err(InputFault::Frozen {
                    channel: ch as u8 + 1,
                    cycles: f.cycles,
                    moved: implied.min(f64::from(u32::MAX)) as u32,
                });
            }
        }
        Ok(())
    }
}

/// The LVDT rail rule: a code on a rail for more than `limit` consecutive fresh frames.
#[derive(Debug, Clone, Copy)]
pub struct RailRule {
    limit: u32,
    cycles: u32,
}

impl RailRule {
    /// Safe stop after more than `limit` consecutive railed frames.
    pub fn new(limit: u32) -> Self {
        Self { limit, cycles: 0 }
    }

    /// Checks one fresh frame.
    pub fn check(&mut self, code: i16) -> Result<(), InputFault> {
        if !lvdt_at_rail(code) {
            self.cycles = 0;
            return Ok(());
        }
        self.cycles += 1;
        if self.cycles > self.limit {
            return Err(InputFault::LvdtAtRail { code });
        }
        Ok(())
    }
}

/// Every multi-sample rule on the inputs, in the order they run.
#[derive(Debug, Clone)]
pub struct Sanity {
    /// The rail rule (laws that use the LVDT only).
    rail: Option<RailRule>,
    observer: MassObserver,
    cross: Option<CrossCheck>,
    frozen: FrozenRule,
    l: [f64; 2],
    push_force_n: f64,
    /// Fresh frames since the LVDT last sat on a rail (the observer's window is clipped).
    off_rail: usize,
}

impl Sanity {
    /// The rules for `cfg` at control period `period_s`.
    pub fn new(cfg: &ControllerConfig, period_s: f64) -> Self {
        let uses_xm = cfg.law.info().uses_lvdt;
        let cc = &cfg.safety.cross_check;
        Self {
            rail: uses_xm.then(|| RailRule::new(cfg.safety.lvdt_rail_max_cycles)),
            observer: MassObserver::new(cc.mass_kg, cc.spring_n_per_m, cfg.x0),
            cross: (uses_xm && cc.enabled).then(|| CrossCheck::new(cc, period_s)),
            frozen: FrozenRule::new(uses_xm, [cfg.l1, cfg.l2]),
            l: [cfg.l1, cfg.l2],
            push_force_n: cc.push_force_n,
            off_rail: 0,
        }
    }

    /// Checks one fresh frame, decoded as `m`, sampled at `t_s` (the controller's tick
    /// times the period); `armed` once the controller has commanded.
    pub fn check(
        &mut self,
        frame: &SensorFrame,
        m: &Measurement,
        t_s: f64,
        armed: bool,
    ) -> Result<(), InputFault> {
        if let Some(r) = &mut self.rail {
            r.check(frame.lvdt_code)?;
        }
        let delta = tip_position(m.q, self.l[0], self.l[1])[0] - m.xm;
        if lvdt_at_rail(frame.lvdt_code) {
            self.off_rail = 0;
            self.observer.reset();
        } else {
            self.off_rail = self.off_rail.saturating_add(1);
            self.observer.push(t_s, m.xm, delta);
        }
        let force = self.observer.force();
        let pushed = force.is_some_and(|f| f > self.push_force_n);
        if let Some(c) = &mut self.cross
            && self.off_rail > 0
        {
            let window = match (
                force,
                self.observer.max_delta(),
                self.observer.max_interval(),
            ) {
                (Some(force), Some(max_delta), Some(max_interval_s)) => Some(WindowView {
                    force,
                    max_delta,
                    max_interval_s,
                }),
                _ => None,
            };
            c.check(delta, window)?;
        }
        self.frozen.check(frame, m.q, pushed, armed)
    }

    /// The contact force the LVDT implies, N, when the observer's window is full.
    pub fn implied_force(&self) -> Option<f64> {
        self.observer.force()
    }
}

#[cfg(test)]
mod tests;
