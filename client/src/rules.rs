//! The contract's rules on what a controller reads, once: when a frame is new, when too
//! many cycles without one are a stale sensor, and which frames end the run (the plant's
//! end of run, an amplifier fault once the controller has commanded). Our controller's
//! cycle engine and the client's checked read ([`crate::Client::read_checked`]) both
//! decide with these. Pure, no allocation.

use msr_shared::wire::{ControllerStatus, SensorFrame, amp, board};

/// What a read frame is, against the frames read before ([`Freshness::observe`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    /// A frame not read before: compute on it.
    Fresh,
    /// The frame read last, again: hold the last command (`n` such cycles in a row).
    Held(u32),
    /// `n` cycles in a row without a new frame, at or past the limit: stop (stale sensor).
    Stale(u32),
}

/// Tracks the sequence numbers of the frames read: a frame whose `header.seq` was read
/// last is no new sample; `limit` such cycles in a row are a stale sensor
/// (`controller.safety.stale_cycles`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Freshness {
    last_seq: Option<u64>,
    stale: u32,
    limit: u32,
}

impl Freshness {
    /// No frame read yet; `limit` held cycles in a row are a stale sensor.
    pub const fn new(limit: u32) -> Self {
        Self {
            last_seq: None,
            stale: 0,
            limit,
        }
    }

    /// Notes one cycle's frame, numbered `seq`.
    #[inline]
    pub fn observe(&mut self, seq: u64) -> Seen {
        if self.last_seq != Some(seq) {
            self.last_seq = Some(seq);
            self.stale = 0;
            return Seen::Fresh;
        }
        self.stale += 1;
        if self.stale >= self.limit {
            Seen::Stale(self.stale)
        } else {
            Seen::Held(self.stale)
        }
    }
}

/// The stop a fresh `frame` calls for before any computation: the plant's end of run
/// ([`ControllerStatus::Finished`]), or a latched amplifier fault once the controller has
/// commanded (`commanded`: a command of its own went out; the hardware has stopped it,
/// [`ControllerStatus::AmplifierFault`]). A fault latched before the first command is the
/// start-up's to clear.
#[inline]
pub fn frame_stop(frame: &SensorFrame, commanded: bool) -> Option<ControllerStatus> {
    if frame.board_flags & board::END_OF_RUN != 0 {
        return Some(ControllerStatus::Finished);
    }
    if commanded && latched(frame) {
        return Some(ControllerStatus::AmplifierFault);
    }
    None
}

/// True if an amplifier of `frame` has its fault latch set.
#[inline]
pub fn latched(frame: &SensorFrame) -> bool {
    frame.amp_status.iter().any(|s| s & amp::FAULT != 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_frames_count_up_to_the_stale_limit_and_a_new_one_resets() {
        let mut f = Freshness::new(3);
        assert_eq!(f.observe(7), Seen::Fresh);
        assert_eq!(f.observe(7), Seen::Held(1));
        assert_eq!(f.observe(7), Seen::Held(2));
        assert_eq!(f.observe(7), Seen::Stale(3));
        assert_eq!(f.observe(8), Seen::Fresh);
        assert_eq!(f.observe(8), Seen::Held(1));
    }

    #[test]
    fn end_of_run_and_a_fault_after_commanding_stop_a_fresh_frame() {
        let mut fr = SensorFrame::default();
        assert_eq!(frame_stop(&fr, true), None);
        fr.amp_status[1] = amp::FAULT;
        assert_eq!(frame_stop(&fr, false), None, "the start-up clears it");
        assert_eq!(
            frame_stop(&fr, true),
            Some(ControllerStatus::AmplifierFault)
        );
        fr.board_flags = board::END_OF_RUN;
        assert_eq!(frame_stop(&fr, true), Some(ControllerStatus::Finished));
    }
}
