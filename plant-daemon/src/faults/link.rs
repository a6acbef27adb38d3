//! Link faults: what the plant sends (register windows in realtime, sensor frames in
//! lockstep) and what it receives (commands) dropped, delayed, duplicated or reordered.
//!
//! One link fault per direction acts at a time (the lowest active slot). The window or
//! frame that ends the run (END_OF_RUN) and the controller's FINAL command always pass,
//! flushing one held back by a reorder first, so a run can always end. In lockstep a lost
//! frame or command is a missed exchange and trips the watchdog (the lockstep handshake is
//! the link); the campaign runs link faults in realtime.
//!
//! In realtime, what the link does with each window and each command while a link fault
//! acts on its direction (and when it sends on one it held back after the fault ended) is
//! said as a [`LinkPassage`]: the items sent on and where it fell among the plant's work
//! (the commands that came to the link before it, the commands the board took, the
//! samples begun, the truth last ticked). Queued in a fixed queue and published by the
//! daemon ([`Link::next_passage`]), without allocating; a closed-loop re-simulation
//! ([`super::replay`]) makes the same decisions at the same places.

use super::FaultInjector;
use super::queue::{Queue, Ring};
use crate::seam::{Link, ends_the_run};
use msr_shared::faults::{FaultKind, FaultParams};
use msr_shared::rng::Rng;
use msr_shared::wire::{
    Command, Header, LinkPassage, PASSAGE_SENT, SensorFrame, SensorWindow, board, cmd, passage,
};

/// What a link fault does to each item of its direction.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Action {
    /// Lost with probability `probability`.
    Drop,
    /// Sent `cycles` items late.
    Delay,
    /// Sent twice.
    Duplicate,
    /// Swapped with the next one.
    Reorder,
}

/// The link faults of one direction, in the order of [`Action`].
struct Kinds([FaultKind; 4]);

const SENSOR: Kinds = Kinds([
    FaultKind::SensorDrop,
    FaultKind::SensorDelay,
    FaultKind::SensorDuplicate,
    FaultKind::SensorReorder,
]);
const COMMAND: Kinds = Kinds([
    FaultKind::CommandDrop,
    FaultKind::CommandDelay,
    FaultKind::CommandDuplicate,
    FaultKind::CommandReorder,
]);

impl Kinds {
    fn action(&self, kind: FaultKind) -> Option<Action> {
        let i = self.0.iter().position(|&k| k == kind)?;
        Some(
            [
                Action::Drop,
                Action::Delay,
                Action::Duplicate,
                Action::Reorder,
            ][i],
        )
    }
}

/// One direction's state: the items a delay keeps, and the one a reorder holds back.
#[derive(Debug, Clone, Copy)]
pub(super) struct Direction<T: Copy + Default> {
    delayed: Ring<T>,
    held: Option<T>,
}

impl<T: Copy + Default> Direction<T> {
    pub(super) fn new() -> Self {
        Self {
            delayed: Ring::new(),
            held: None,
        }
    }

    /// A delay starts from an empty line.
    pub(super) fn restart_delay(&mut self) {
        self.delayed.clear();
    }

    /// Passes `item` through `fault` (none: sent as it is, after any item held back).
    fn pass(
        &mut self,
        fault: Option<(Action, FaultParams)>,
        rng: &mut Rng,
        item: T,
        emit: &mut dyn FnMut(T),
    ) {
        let Some((action, p)) = fault else {
            if let Some(h) = self.held.take() {
                emit(h);
            }
            emit(item);
            return;
        };
        match action {
            Action::Drop => {
                if rng.uniform() >= p.probability {
                    emit(item);
                }
            }
            Action::Delay => {
                self.delayed.push(item);
                if let Some(d) = self.delayed.back(p.cycles as usize) {
                    emit(d);
                }
            }
            Action::Duplicate => {
                emit(item);
                emit(item);
            }
            Action::Reorder => match self.held.take() {
                Some(h) => {
                    emit(item);
                    emit(h);
                }
                None => self.held = Some(item),
            },
        }
    }
}

/// Passages one wake may queue (one per window and per command that came).
pub(super) const PASSAGE_QUEUE: usize = 32;

/// The link state of the injector: windows and frames out, commands in.
#[derive(Debug, Clone, Copy)]
pub(super) struct LinkState {
    /// Realtime: the `seq` of each window.
    pub(super) windows: Direction<u64>,
    /// Lockstep: each frame.
    pub(super) frames: Direction<SensorFrame>,
    pub(super) commands: Direction<Command>,
    /// Passages numbered so far (their `header.seq`).
    numbered: u64,
    /// Passages waiting to be published.
    passages: Queue<LinkPassage, PASSAGE_QUEUE>,
}

impl LinkState {
    pub(super) fn new() -> Self {
        Self {
            windows: Direction::new(),
            frames: Direction::new(),
            commands: Direction::new(),
            numbered: 0,
            passages: Queue::new(LinkPassage::default()),
        }
    }

    /// A link fault of `kind` became active.
    pub(super) fn activated(&mut self, kind: FaultKind) {
        match kind {
            FaultKind::SensorDelay => {
                self.windows.restart_delay();
                self.frames.restart_delay();
            }
            FaultKind::CommandDelay => self.commands.restart_delay(),
            _ => {}
        }
    }
}

/// A passage being written: the items sent on, as they are sent.
fn push_sent(p: &mut LinkPassage, seq: u64) {
    if (p.sent as usize) < PASSAGE_SENT {
        p.sent_seq[p.sent as usize] = seq;
    }
    p.sent += 1;
}

impl FaultInjector {
    /// A passage of `item` in `direction`, where the plant's work is now.
    fn passage(&self, direction: u32, item: u64) -> LinkPassage {
        LinkPassage {
            header: Header::default(),
            direction,
            sent: 0,
            item,
            arrivals: self.counts.arrivals,
            commands: self.counts.commands,
            samples: self.counts.samples,
            truth_seq: self.counts.truth_seq,
            sent_seq: [0; PASSAGE_SENT],
        }
    }

    /// Queues passage `p` of an item that went through `fault`, if the fault acted or the
    /// link sent on anything but the item itself, once (a re-simulation says nothing).
    fn note_passage(&mut self, mut p: LinkPassage, fault: bool) {
        if self.replaying || (!fault && p.sent_on() == [p.item]) {
            return;
        }
        p.header.seq = self.link.numbered;
        self.link.numbered += 1;
        self.link.passages.push(p);
    }

    /// The link fault acting on a direction: the lowest active slot of its kinds, unless
    /// this item ends the run.
    fn link_fault(&self, kinds: &Kinds, last: bool) -> Option<(Action, FaultParams)> {
        if last {
            return None;
        }
        let i = self.first_active(&kinds.0)?;
        let s = self.spec(i)?;
        Some((kinds.action(s.kind)?, s.params))
    }
}

impl Link for FaultInjector {
    fn window(&mut self, window: &SensorWindow, emit: &mut dyn FnMut(u64)) {
        let fault = self.link_fault(&SENSOR, ends_the_run(window));
        let mut p = self.passage(passage::WINDOW, window.header.seq);
        self.link
            .windows
            .pass(fault, &mut self.link_rng, window.header.seq, &mut |q| {
                push_sent(&mut p, q);
                emit(q);
            });
        self.note_passage(p, fault.is_some());
    }

    fn delivers_as_sent(&self) -> bool {
        self.first_active(&SENSOR.0).is_none()
    }

    fn frame(&mut self, frame: SensorFrame, emit: &mut dyn FnMut(SensorFrame)) {
        let fault = self.link_fault(&SENSOR, frame.board_flags & board::END_OF_RUN != 0);
        self.link
            .frames
            .pass(fault, &mut self.link_rng, frame, emit);
    }

    fn command(&mut self, c: &Command, emit: &mut dyn FnMut(Command)) {
        if self.replaying {
            return self.replay_command(c, emit);
        }
        let fault = self.link_fault(&COMMAND, c.flags & cmd::FINAL != 0);
        let mut p = self.passage(passage::COMMAND, c.header.seq);
        self.counts.arrivals += 1;
        self.link
            .commands
            .pass(fault, &mut self.link_rng, *c, &mut |x| {
                push_sent(&mut p, x.header.seq);
                emit(x);
            });
        self.note_passage(p, fault.is_some());
    }

    fn next_passage(&mut self) -> Option<LinkPassage> {
        self.link.passages.pop()
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::active;
    use super::*;
    use msr_shared::wire::Header;

    fn frame(seq: u64) -> SensorFrame {
        SensorFrame {
            header: Header { seq, stamp_ns: 0 },
            ..Default::default()
        }
    }

    fn link(f: &mut FaultInjector, seqs: impl IntoIterator<Item = u64>) -> Vec<u64> {
        let mut out = Vec::new();
        for s in seqs {
            f.frame(frame(s), &mut |x| out.push(x.header.seq));
        }
        out
    }

    #[test]
    fn link_faults_drop_delay_duplicate_and_reorder() {
        let mut f = active(FaultKind::SensorDrop, |_| {});
        assert!(link(&mut f, 0..5).is_empty());
        let mut f = active(FaultKind::SensorDelay, |p| p.cycles = 2);
        assert_eq!(link(&mut f, 0..5), [0, 1, 2]);
        let mut f = active(FaultKind::SensorDuplicate, |_| {});
        assert_eq!(link(&mut f, 0..2), [0, 0, 1, 1]);
        let mut f = active(FaultKind::SensorReorder, |_| {});
        assert_eq!(link(&mut f, 0..5), [1, 0, 3, 2]);
        let mut end = frame(9);
        end.board_flags = board::END_OF_RUN;
        let mut out = Vec::new();
        f.frame(end, &mut |x| out.push(x.header.seq));
        assert_eq!(out, [4, 9], "the last frame flushes and passes");

        let mut f = active(FaultKind::CommandDrop, |_| {});
        let mut n = 0;
        let c = Command::default();
        Link::command(&mut f, &c, &mut |_| n += 1);
        assert_eq!(n, 0);
        let fin = Command {
            flags: cmd::FINAL,
            ..c
        };
        Link::command(&mut f, &fin, &mut |_| n += 1);
        assert_eq!(n, 1, "FINAL always passes");
    }

    /// Windows travel as windows: the link sends window seqs, the one that ends the run
    /// always passes, flushing one held back.
    #[test]
    fn windows_are_delayed_and_reordered_as_windows() {
        let window = |seq: u64, flags: u32| {
            let mut w = SensorWindow {
                header: Header { seq, stamp_ns: 0 },
                len: 1,
                ..SensorWindow::default()
            };
            w.entries[0].board_flags = flags;
            w
        };
        let sent = |f: &mut FaultInjector, seqs: core::ops::Range<u64>| {
            let mut out = Vec::new();
            for s in seqs {
                f.window(&window(s, 0), &mut |q| out.push(q));
            }
            out
        };
        let mut f = active(FaultKind::SensorDelay, |p| p.cycles = 1);
        assert!(!f.delivers_as_sent());
        assert_eq!(sent(&mut f, 0..4), [0, 1, 2]);
        let mut f = active(FaultKind::SensorReorder, |_| {});
        assert_eq!(sent(&mut f, 0..3), [1, 0]);
        let mut out = Vec::new();
        f.window(&window(7, board::END_OF_RUN), &mut |q| out.push(q));
        assert_eq!(out, [2, 7]);
        let mut f = active(FaultKind::CommandDelay, |p| p.cycles = 3);
        assert_eq!(
            sent(&mut f, 0..3),
            [0, 1, 2],
            "a command fault leaves windows alone"
        );
    }
}
