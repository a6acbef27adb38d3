//! The look-ahead as it was first written, kept as the reference the tests hold the
//! lazy one to: a whole copy of the plant (its 128-command queue with it) integrated over
//! the whole window, every entry computed, and the truth of an instant integrated from
//! the committed one. [`Reference::of`] takes the state of a [`Plant`]; the tests compare
//! every entry and truth bit for bit.

use super::Plant;
use super::sim::{CommandStamps, MAX_PENDING, Pending, Steps};
use crate::devices::IoBoard;
use crate::model::{PlantModel, State};
use crate::seam::RegisterTaps;
use msr_shared::wire::{PlantTruth, RegisterEntry};

/// The plant's state as the old look-ahead copied it.
#[derive(Debug, Clone)]
struct Sim {
    x: State,
    t_ns: u64,
    pieces: u64,
    board: IoBoard,
    pending: [Pending; MAX_PENDING],
    n_pending: usize,
    tau_applied: [f64; 2],
    cmd: CommandStamps,
    trip_ns: Option<u64>,
}

impl Sim {
    fn events(&mut self, st: &Steps) {
        while self.n_pending > 0 && self.pending[0].act_ns <= self.t_ns {
            let p = self.pending[0];
            self.pending.copy_within(1..self.n_pending, 0);
            self.n_pending -= 1;
            self.board.write_command(&p.regs, p.act_ns);
            self.cmd = p.stamps;
            self.cmd.applied_ns = st.t0_mono + p.act_ns;
        }
        if let Some(d) = self.board.watchdog().deadline_ns()
            && d <= self.t_ns
        {
            self.board.trip_watchdog();
            self.trip_ns = Some(d);
            self.tau_applied = [0.0; 2];
        }
    }

    fn next_event_ns(&self) -> u64 {
        let mut t = u64::MAX;
        if self.n_pending > 0 {
            t = self.pending[0].act_ns;
        }
        if let Some(d) = self.board.watchdog().deadline_ns() {
            t = t.min(d);
        }
        t
    }

    fn piece<H: RegisterTaps>(
        &mut self,
        model: &PlantModel,
        st: &Steps,
        hook: &mut H,
        target_ns: u64,
    ) -> [f64; 2] {
        let grid_next = (self.t_ns / st.h_ns + 1) * st.h_ns;
        let next = grid_next
            .min(target_ns)
            .min(self.next_event_ns().max(self.t_ns + 1));
        let full = next - self.t_ns == st.h_ns;
        let dt = if full {
            st.h
        } else {
            (next - self.t_ns) as f64 * 1e-9
        };
        let mut tau = self.board.torque_piece(dt, full);
        hook.torque(self.t_ns as f64 * 1e-9, self.board.enabled(), &mut tau);
        self.tau_applied = tau;
        self.x = model.rk4_step(&self.x, tau, dt);
        self.t_ns = next;
        self.pieces += 1;
        tau
    }

    fn run_to<H: RegisterTaps>(
        &mut self,
        model: &PlantModel,
        st: &Steps,
        hook: &mut H,
        target_ns: u64,
    ) {
        self.events(st);
        while self.t_ns < target_ns {
            self.piece(model, st, hook, target_ns);
            self.events(st);
        }
    }
}

/// The old look-ahead over a plant's state, its taps borrowed from the plant.
pub(super) struct Reference<'p, F: RegisterTaps> {
    plant: &'p mut Plant<F>,
    sim: Sim,
}

impl<'p, F: RegisterTaps> Reference<'p, F> {
    /// The old look-ahead over `plant` as it is now.
    pub(super) fn of(plant: &'p mut Plant<F>) -> Self {
        let q = &plant.sim.q;
        let mut pending = [Pending::default(); MAX_PENDING];
        for (i, p) in pending.iter_mut().enumerate().take(q.len()) {
            *p = *q.get(i).expect("in the queue");
        }
        let m = &plant.sim.m;
        let sim = Sim {
            x: m.x,
            t_ns: m.t_ns,
            pieces: m.pieces,
            board: m.board.clone(),
            pending,
            n_pending: q.len(),
            tau_applied: m.tau_applied,
            cmd: m.cmd,
            trip_ns: m.trip_ns,
        };
        Self { plant, sim }
    }

    fn truth(&self, sim: &Sim, seq: u64) -> PlantTruth {
        let mut m = self.plant.sim.m.clone();
        m.x = sim.x;
        m.t_ns = sim.t_ns;
        m.pieces = sim.pieces;
        m.board = sim.board.clone();
        m.tau_applied = sim.tau_applied;
        m.cmd = sim.cmd;
        m.trip_ns = sim.trip_ns;
        self.plant.truth_of(&m, seq)
    }

    /// The old `Plant::truth_at`.
    pub(super) fn truth_at(&mut self, t_ns: u64, seq: u64) -> PlantTruth {
        let (st, model) = (self.plant.st, self.plant.model);
        if t_ns <= self.sim.t_ns {
            return self.truth(&self.sim.clone(), seq);
        }
        let mut sim = self.sim.clone();
        sim.run_to(&model, &st, &mut self.plant.faults, t_ns);
        self.truth(&sim, seq)
    }

    /// The old `Plant::fill_window`: every entry of `out`, and the truth at the start.
    pub(super) fn fill_window(
        &mut self,
        start_ns: u64,
        step_ns: u64,
        out: &mut [RegisterEntry],
        extra_flags: u32,
        seq: u64,
    ) -> PlantTruth {
        let (st, model) = (self.plant.st, self.plant.model);
        let step_ns = step_ns.max(1);
        let start_ns = start_ns.max(self.sim.t_ns);
        let start_truth = self.truth_at(start_ns, seq);
        let mut sim = self.sim.clone();
        sim.run_to(
            &model,
            &st,
            &mut self.plant.faults,
            start_ns / st.h_ns * st.h_ns,
        );
        let n = out.len();
        let end = start_ns + n as u64 * step_ns;
        let mut i = 0;
        while i < n {
            let (t_a, x_a) = (sim.t_ns, sim.x);
            let board = sim.board.clone();
            if start_ns + i as u64 * step_ns == t_a {
                out[i] = self.entry(&board, [x_a[0], x_a[1]], x_a[4], t_a, extra_flags);
                i += 1;
                continue;
            }
            sim.piece(&model, &st, &mut self.plant.faults, end);
            let (t_b, x_b) = (sim.t_ns, sim.x);
            let span = (t_b - t_a) as f64 * 1e-9;
            while i < n {
                let e = start_ns + i as u64 * step_ns;
                if e >= t_b {
                    break;
                }
                let s = (e - t_a) as f64 * 1e-9 / span;
                let q = [
                    hermite(x_a[0], x_a[2], x_b[0], x_b[2], s, span),
                    hermite(x_a[1], x_a[3], x_b[1], x_b[3], s, span),
                ];
                let xm = hermite(x_a[4], x_a[5], x_b[4], x_b[5], s, span);
                out[i] = self.entry(&board, q, xm, e, extra_flags);
                i += 1;
            }
            sim.events(&st);
        }
        start_truth
    }

    fn entry(
        &mut self,
        board: &IoBoard,
        q: [f64; 2],
        xm: f64,
        t_ns: u64,
        extra_flags: u32,
    ) -> RegisterEntry {
        let mut regs = board.latch_positions(q, xm, extra_flags);
        self.plant.faults.sensors(t_ns as f64 * 1e-9, &mut regs);
        RegisterEntry {
            resolver_counts: regs.resolver_counts,
            lvdt_code: regs.lvdt_code,
            amp_status: [regs.amp_status[0] as u8, regs.amp_status[1] as u8],
            board_flags: regs.board_flags,
        }
    }
}

fn hermite(p0: f64, v0: f64, p1: f64, v1: f64, s: f64, span: f64) -> f64 {
    let s2 = s * s;
    let s3 = s2 * s;
    let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
    let h10 = s3 - 2.0 * s2 + s;
    let h01 = -2.0 * s3 + 3.0 * s2;
    let h11 = s3 - s2;
    h00 * p0 + h10 * span * v0 + h01 * p1 + h11 * span * v1
}
