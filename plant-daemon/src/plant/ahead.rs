//! The look-ahead: the registers a board would latch at the read instants of a window,
//! from a copy of the committed plant integrated ahead with the commands already taken.
//!
//! A window has `len` read instants `start + i·step`. [`Plant::look_ahead`] begins one: it
//! copies the committed [`Motion`] (not the commands in flight: it reads those through a
//! cursor), computes the truth at the start and the registers of entry 0, and
//! [`Plant::fill_ahead`] then computes any later entries, in time order, integrating on
//! only as far as the last entry asked for. Entries it is not asked for are skipped (no
//! interpolation, no encoding, no tap), so a window can be computed where reads can come
//! and continued later where a late read might still come; every entry computed is the one
//! the whole window would hold, bit for bit: the pieces run on the grid from the committed
//! instant toward the window's end, whichever entries are computed (the window's end cuts
//! its last piece, so the end is fixed when the window begins).
//!
//! Between the pieces' ends, positions are cubic Hermite interpolations from the exact
//! states and velocities at the ends. The look-ahead keeps the state at the start of each
//! piece that holds a computed entry ([`Snapshot`]), so the truth at a read instant inside
//! one is a single partial piece from there ([`Plant::truth_ahead`]) instead of an
//! integration from the committed instant. All of it holds while the committed plant is
//! as it was when the window began ([`LookAhead::holds`]).

use super::Plant;
use super::sim::{Cursor, Motion, NoneDue};
use crate::devices::BoardLatch;
use crate::seam::RegisterTaps;
use msr_shared::wire::{PlantTruth, RegisterEntry};

/// Piece starts a look-ahead keeps for [`Plant::truth_ahead`]: a window of two periods
/// holds 40 substeps at the default 50 µs, 20 at the paper's 2 kHz (plus the splits at
/// events); pieces after these fall back to an integration from the committed instant.
pub const SNAPSHOTS: usize = 48;

/// The motion at the start of a piece and where the piece ends.
#[derive(Debug, Clone)]
pub struct Snapshot {
    m: Motion,
    end_ns: u64,
}

/// The piece the next entries fall in: its ends, and the board at its start (what the
/// registers of its instants latch: amplifier status, board flags, noise).
#[derive(Debug, Clone)]
struct Open {
    t_a: u64,
    x_a: crate::model::State,
    latch: BoardLatch,
    t_b: u64,
    x_b: crate::model::State,
}

/// A window being computed: see the module documentation. Allocated once (it holds
/// [`SNAPSHOTS`] states) and reused for every window.
#[derive(Debug, Clone)]
pub struct LookAhead {
    m: Motion,
    /// Commands in flight the look-ahead has applied.
    applied: usize,
    /// The plant's change count when the window began.
    epoch: u64,
    start_ns: u64,
    step_ns: u64,
    len: usize,
    end_ns: u64,
    extra_flags: u32,
    /// The next entry to visit.
    next: usize,
    open: Option<Open>,
    snaps: Vec<Snapshot>,
}

impl LookAhead {
    /// Plant time of entry `i`, ns.
    #[inline]
    pub fn instant(&self, i: usize) -> u64 {
        self.start_ns + i as u64 * self.step_ns
    }

    /// Entries of the whole window.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True for a window of no entries.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Entries visited so far (computed or skipped): every later entry can still be
    /// computed.
    pub fn visited(&self) -> usize {
        self.next
    }

    /// True while `plant` is as it was when the window began (so it can be continued,
    /// and its truths stand).
    pub fn holds<F: RegisterTaps>(&self, plant: &Plant<F>) -> bool {
        self.epoch == plant.epoch
    }
}

impl<F: RegisterTaps> Plant<F> {
    /// A look-ahead for [`Plant::look_ahead`], allocated once (set-up, not the hot path).
    pub fn new_look_ahead(&self) -> LookAhead {
        LookAhead {
            m: self.sim.m.clone(),
            applied: 0,
            epoch: self.epoch.wrapping_sub(1),
            start_ns: 0,
            step_ns: 1,
            len: 0,
            end_ns: 0,
            extra_flags: 0,
            next: 0,
            open: None,
            snaps: Vec::with_capacity(SNAPSHOTS),
        }
    }

    /// Begins window `la`: `len` read instants `step_ns` apart from plant instant
    /// `start_ns` (not before the present instant: clamped to it), board flags
    /// `extra_flags` (the daemon's: END_OF_RUN). Returns the true state at the start as a
    /// truth sample with `seq`, and the registers of entry 0. The committed plant does not
    /// move. One sensor sample ([`Plant::begin_sample`]) is one window.
    ///
    /// The look-ahead runs on the substep grid from the present instant, whatever
    /// `start_ns` is, so the registers of an instant depend only on the committed plant,
    /// that instant and the window's end.
    pub fn look_ahead(
        &mut self,
        la: &mut LookAhead,
        start_ns: u64,
        step_ns: u64,
        len: usize,
        extra_flags: u32,
        seq: u64,
    ) -> (PlantTruth, RegisterEntry) {
        let (st, model) = (self.st, self.model);
        let step_ns = step_ns.max(1);
        let start_ns = start_ns.max(self.sim.m.t_ns);
        la.m.clone_from(&self.sim.m);
        la.applied = 0;
        la.epoch = self.epoch;
        la.start_ns = start_ns;
        la.step_ns = step_ns;
        la.len = len;
        la.end_ns = start_ns + len as u64 * step_ns;
        la.extra_flags = extra_flags;
        la.next = 0;
        la.open = None;
        la.snaps.clear();
        // To the last grid instant at or before the start (or stay at the present one).
        let mut due = Cursor {
            queue: &self.sim.q,
            at: 0,
        };
        la.m.run_to(
            &mut due,
            &model,
            &st,
            &mut self.faults,
            start_ns / st.h_ns * st.h_ns,
        );
        la.applied = due.at;
        // The truth at the start: on from there, exactly (a copy: the window's pieces run
        // toward its end, not to its start).
        let truth = if start_ns <= self.sim.m.t_ns {
            self.truth(seq)
        } else {
            let mut m = la.m.clone();
            m.run_to(&mut due, &model, &st, &mut self.faults, start_ns);
            self.truth_of(&m, seq)
        };
        let mut first = [RegisterEntry::default()];
        if len > 0 {
            self.fill_ahead(la, 0, 1, &mut first, 0);
        }
        (truth, first[0])
    }

    /// Computes entries `from..to` of window `la` (entries past `to`, or past the
    /// window, are left) into `out[i - base]`, integrating the look-ahead on as far as
    /// they need; entries between those visited before and `from` are skipped. Entries
    /// come out in time order, so call it with increasing ranges. False (nothing
    /// computed) if the committed plant changed since the window began: a window can
    /// only be continued from the plant it began on.
    pub fn fill_ahead(
        &mut self,
        la: &mut LookAhead,
        from: usize,
        to: usize,
        out: &mut [RegisterEntry],
        base: usize,
    ) -> bool {
        if !la.holds(self) {
            return false;
        }
        let (st, model) = (self.st, self.model);
        let to = to.min(la.len);
        let from_ns = la.instant(from.max(la.next));
        let mut due = Cursor {
            queue: &self.sim.q,
            at: la.applied,
        };
        while la.next < to {
            let i = la.next;
            let e = la.instant(i);
            match &la.open {
                None => {
                    // At a piece's start, its events applied.
                    let (t_a, x_a) = (la.m.t_ns, la.m.x);
                    if e == t_a {
                        if i >= from {
                            let latch = la.m.board.latch_status(la.extra_flags);
                            out[i - base] =
                                entry(&mut self.faults, &latch, [x_a[0], x_a[1]], x_a[4], e);
                        }
                        la.next += 1;
                        continue;
                    }
                    let t_b = la.m.piece_end(&due, &st, la.end_ns);
                    if t_b > from_ns && la.snaps.len() < SNAPSHOTS {
                        la.snaps.push(Snapshot {
                            m: la.m.clone(),
                            end_ns: t_b,
                        });
                    }
                    let latch = la.m.board.latch_status(la.extra_flags);
                    la.m.integrate(&model, &st, &mut self.faults, t_b);
                    la.open = Some(Open {
                        t_a,
                        x_a,
                        latch,
                        t_b,
                        x_b: la.m.x,
                    });
                }
                Some(p) if e < p.t_b => {
                    // The entries of this piece up to `to`: skipped before `from`, else
                    // interpolated.
                    let past = (p.t_b - la.start_ns).div_ceil(la.step_ns) as usize;
                    if i < from {
                        la.next = from.min(past).max(i + 1);
                        continue;
                    }
                    let run = past.min(to);
                    let span = (p.t_b - p.t_a) as f64 * 1e-9;
                    let (x_a, x_b) = (&p.x_a, &p.x_b);
                    for (j, o) in (i..run).zip(&mut out[i - base..run - base]) {
                        let e = la.start_ns + j as u64 * la.step_ns;
                        let s = (e - p.t_a) as f64 * 1e-9 / span;
                        let q = [
                            hermite(x_a[0], x_a[2], x_b[0], x_b[2], s, span),
                            hermite(x_a[1], x_a[3], x_b[1], x_b[3], s, span),
                        ];
                        let xm = hermite(x_a[4], x_a[5], x_b[4], x_b[5], s, span);
                        *o = entry(&mut self.faults, &p.latch, q, xm, e);
                    }
                    la.next = run.max(i + 1);
                }
                Some(_) => {
                    // Past the piece: its end's events, then the next piece.
                    la.m.events(&mut due, &st);
                    la.open = None;
                }
            }
        }
        la.applied = due.at;
        true
    }

    /// [`Plant::truth_at`] for a read instant of window `la`: from the start of the
    /// look-ahead's piece that holds `t_ns`, one partial piece (the piece holds no event
    /// before its end), while the plant is as the window began on; else from the
    /// committed instant. The same truth, bit for bit.
    pub fn truth_ahead(&mut self, la: &LookAhead, t_ns: u64, seq: u64) -> PlantTruth {
        let snap = la
            .snaps
            .iter()
            .find(|s| s.m.t_ns <= t_ns && t_ns < s.end_ns)
            .filter(|_| la.holds(self) && t_ns > self.sim.m.t_ns);
        let Some(s) = snap else {
            return self.truth_at(t_ns, seq);
        };
        let (st, model) = (self.st, self.model);
        let mut m = s.m.clone();
        m.run_to(&mut NoneDue, &model, &st, &mut self.faults, t_ns);
        self.truth_of(&m, seq)
    }

    /// Writes the registers a board would latch at plant instants `start_ns + i·step_ns`
    /// into `out[i]`: a whole window ([`Plant::look_ahead`] and [`Plant::fill_ahead`] of
    /// every entry), on a look-ahead of its own (it allocates: re-simulations and tests,
    /// not the loops). Returns the true state at `start_ns` as a truth sample with `seq`.
    /// A window of one entry at instant t (a re-simulation) gives the same registers as
    /// any window that holds t, but for the last piece of the longer one (cut at its end).
    pub fn fill_window(
        &mut self,
        start_ns: u64,
        step_ns: u64,
        out: &mut [RegisterEntry],
        extra_flags: u32,
        seq: u64,
    ) -> PlantTruth {
        let mut la = self.new_look_ahead();
        let (truth, first) =
            self.look_ahead(&mut la, start_ns, step_ns, out.len(), extra_flags, seq);
        if let Some(o) = out.first_mut() {
            *o = first;
        }
        self.fill_ahead(&mut la, 1, out.len(), out, 0);
        truth
    }
}

/// The registers of one read instant: the board at the piece's start latches the
/// positions, the taps see them.
#[inline]
fn entry<F: RegisterTaps>(
    taps: &mut F,
    latch: &BoardLatch,
    q: [f64; 2],
    xm: f64,
    t_ns: u64,
) -> RegisterEntry {
    let mut regs = latch.positions(q, xm);
    taps.sensors(t_ns as f64 * 1e-9, &mut regs);
    RegisterEntry {
        resolver_counts: regs.resolver_counts,
        lvdt_code: regs.lvdt_code,
        amp_status: [regs.amp_status[0] as u8, regs.amp_status[1] as u8],
        board_flags: regs.board_flags,
    }
}

/// Cubic Hermite interpolation at fraction `s` of a piece of length `span` (s) between
/// positions `p0`, `p1` with velocities `v0`, `v1`.
#[inline]
fn hermite(p0: f64, v0: f64, p1: f64, v1: f64, s: f64, span: f64) -> f64 {
    let s2 = s * s;
    let s3 = s2 * s;
    let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
    let h10 = s3 - 2.0 * s2 + s;
    let h01 = -2.0 * s3 + 3.0 * s2;
    let h11 = s3 - s2;
    h00 * p0 + h10 * span * v0 + h01 * p1 + h11 * span * v1
}
