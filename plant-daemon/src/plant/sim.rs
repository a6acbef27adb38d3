//! What changes as plant time passes, and how it is integrated: the [`Motion`] (state,
//! board, the command in force), the commands in flight ([`InFlight`]), and the pieces
//! between grid instants and events. The committed plant and its look-ahead
//! ([`super::ahead`]) run the same code: the look-ahead copies only the motion and reads
//! the commands in flight through a [`Cursor`], so looking ahead never copies the queue.

use crate::devices::{CommandRegisters, IoBoard};
use crate::model::{PlantModel, State};
use crate::seam::RegisterTaps;

/// Commands written but not yet acting (an amplifier delay longer than a control period
/// keeps several in flight). One more is applied at once, counted in
/// [`super::Plant::late_commands`].
pub const MAX_PENDING: usize = 128;

/// The command in force and its stamps, for `PlantTruth`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct CommandStamps {
    pub(super) seq: u64,
    pub(super) sample_ns: u64,
    pub(super) sent_ns: u64,
    pub(super) received_ns: u64,
    pub(super) applied_ns: u64,
}

impl Default for CommandStamps {
    fn default() -> Self {
        Self {
            seq: u64::MAX,
            sample_ns: 0,
            sent_ns: 0,
            received_ns: 0,
            applied_ns: 0,
        }
    }
}

/// A command through the taps, waiting for its instant.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Pending {
    pub(super) regs: CommandRegisters,
    /// Plant time it acts, ns.
    pub(super) act_ns: u64,
    pub(super) stamps: CommandStamps,
}

/// The commands in flight, oldest first: a ring of [`MAX_PENDING`].
#[derive(Debug, Clone)]
pub(super) struct InFlight {
    items: [Pending; MAX_PENDING],
    head: usize,
    len: usize,
}

impl InFlight {
    pub(super) fn new() -> Self {
        Self {
            items: [Pending::default(); MAX_PENDING],
            head: 0,
            len: 0,
        }
    }

    /// The `i`-th command from the oldest.
    #[inline]
    pub(super) fn get(&self, i: usize) -> Option<&Pending> {
        (i < self.len).then(|| &self.items[(self.head + i) % MAX_PENDING])
    }

    pub(super) fn len(&self) -> usize {
        self.len
    }

    /// The newest.
    pub(super) fn last(&self) -> Option<&Pending> {
        self.len.checked_sub(1).and_then(|i| self.get(i))
    }

    /// Adds the newest; false (nothing added) when full.
    pub(super) fn push(&mut self, p: Pending) -> bool {
        if self.len == MAX_PENDING {
            return false;
        }
        self.items[(self.head + self.len) % MAX_PENDING] = p;
        self.len += 1;
        true
    }

    /// The oldest, to act now.
    pub(super) fn front_mut(&mut self) -> Option<&mut Pending> {
        (self.len > 0).then(|| &mut self.items[self.head])
    }

    fn pop(&mut self) {
        if self.len > 0 {
            self.head = (self.head + 1) % MAX_PENDING;
            self.len -= 1;
        }
    }

    pub(super) fn clear(&mut self) {
        self.len = 0;
    }
}

/// Where the commands in flight come from as an integration applies them: the committed
/// plant takes them off its queue; a look-ahead moves a [`Cursor`] along it.
pub(super) trait Due {
    /// The oldest command not yet applied.
    fn front(&self) -> Option<&Pending>;
    /// That command was applied.
    fn advance(&mut self);
}

impl Due for InFlight {
    #[inline]
    fn front(&self) -> Option<&Pending> {
        self.get(0)
    }
    #[inline]
    fn advance(&mut self) {
        self.pop();
    }
}

/// A look-ahead's place in the committed plant's queue: the commands before `at` it has
/// applied already.
#[derive(Debug, Clone, Copy)]
pub(super) struct Cursor<'q> {
    pub(super) queue: &'q InFlight,
    pub(super) at: usize,
}

impl Due for Cursor<'_> {
    #[inline]
    fn front(&self) -> Option<&Pending> {
        self.queue.get(self.at)
    }
    #[inline]
    fn advance(&mut self) {
        self.at += 1;
    }
}

/// No command to come (a piece that ends before the next event, see
/// [`super::ahead::Snapshot`]).
pub(super) struct NoneDue;

impl Due for NoneDue {
    fn front(&self) -> Option<&Pending> {
        None
    }
    fn advance(&mut self) {}
}

/// What changes as plant time passes, but the commands in flight: the state and the
/// board, and the stamps of the command in force. It holds no heap memory; a look-ahead
/// copies it (a few hundred bytes).
#[derive(Debug, Clone)]
pub(super) struct Motion {
    pub(super) x: State,
    pub(super) t_ns: u64,
    pub(super) pieces: u64,
    pub(super) board: IoBoard,
    pub(super) tau_applied: [f64; 2],
    pub(super) cmd: CommandStamps,
    /// Plant time of a watchdog trip not yet reported, ns.
    pub(super) trip_ns: Option<u64>,
}

/// Integration constants.
#[derive(Debug, Clone, Copy)]
pub(super) struct Steps {
    pub(super) h_ns: u64,
    pub(super) h: f64,
    /// CLOCK_MONOTONIC of plant time 0, ns (for the stamps in `PlantTruth`).
    pub(super) t0_mono: u64,
}

impl Motion {
    /// Applies what is due at the current instant: commands whose instant has come, and a
    /// watchdog whose deadline has come.
    #[inline]
    pub(super) fn events<Q: Due>(&mut self, due: &mut Q, st: &Steps) {
        while let Some(&p) = due.front()
            && p.act_ns <= self.t_ns
        {
            due.advance();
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

    /// The next instant something changes after `t_ns`: a command or a watchdog trip.
    #[inline]
    fn next_event_ns<Q: Due>(&self, due: &Q) -> u64 {
        let mut t = u64::MAX;
        if let Some(p) = due.front() {
            t = p.act_ns;
        }
        if let Some(d) = self.board.watchdog().deadline_ns() {
            t = t.min(d);
        }
        t
    }

    /// Where the next piece ends: at the next grid instant, event or `target_ns`,
    /// whichever is first.
    #[inline]
    pub(super) fn piece_end<Q: Due>(&self, due: &Q, st: &Steps, target_ns: u64) -> u64 {
        let grid_next = (self.t_ns / st.h_ns + 1) * st.h_ns;
        grid_next
            .min(target_ns)
            .min(self.next_event_ns(due).max(self.t_ns + 1))
    }

    /// Integrates one piece to `next` (from [`Motion::piece_end`]). Returns the torque
    /// held over it.
    #[inline]
    pub(super) fn integrate<H: RegisterTaps>(
        &mut self,
        model: &PlantModel,
        st: &Steps,
        taps: &mut H,
        next: u64,
    ) -> [f64; 2] {
        let full = next - self.t_ns == st.h_ns;
        let dt = if full {
            st.h
        } else {
            (next - self.t_ns) as f64 * 1e-9
        };
        let mut tau = self.board.torque_piece(dt, full);
        taps.torque(self.t_ns as f64 * 1e-9, self.board.enabled(), &mut tau);
        self.tau_applied = tau;
        self.x = model.rk4_step(&self.x, tau, dt);
        self.t_ns = next;
        self.pieces += 1;
        tau
    }

    /// Integrates to `target_ns` (no-op if it is not ahead), applying the events due on
    /// the way, and those due at `target_ns` itself.
    #[inline]
    pub(super) fn run_to<H: RegisterTaps, Q: Due>(
        &mut self,
        due: &mut Q,
        model: &PlantModel,
        st: &Steps,
        taps: &mut H,
        target_ns: u64,
    ) {
        self.events(due, st);
        while self.t_ns < target_ns {
            let next = self.piece_end(due, st, target_ns);
            self.integrate(model, st, taps, next);
            self.events(due, st);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(act_ns: u64) -> Pending {
        Pending {
            act_ns,
            ..Pending::default()
        }
    }

    #[test]
    fn the_queue_is_a_ring_and_a_cursor_reads_it_without_taking() {
        let mut q = InFlight::new();
        for round in 0..3u64 {
            for i in 0..MAX_PENDING as u64 {
                assert!(q.push(p(round * 1000 + i)));
            }
            assert!(!q.push(p(0)), "full");
            assert_eq!(q.last().map(|x| x.act_ns), Some(round * 1000 + 127));
            let mut c = Cursor { queue: &q, at: 0 };
            for i in 0..MAX_PENDING as u64 {
                assert_eq!(c.front().map(|x| x.act_ns), Some(round * 1000 + i));
                c.advance();
            }
            assert!(c.front().is_none());
            for i in 0..MAX_PENDING as u64 {
                assert_eq!(Due::front(&q).map(|x| x.act_ns), Some(round * 1000 + i));
                q.advance();
            }
            assert_eq!(q.len(), 0);
            // Leave the head somewhere else for the next round.
            q.push(p(1));
            q.advance();
        }
        q.push(p(5));
        q.clear();
        assert!(q.get(0).is_none());
    }
}
