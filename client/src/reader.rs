//! The controller's side of the realtime register window: the window pick, the read
//! flags and the held-read rule, once, for every controller.

use crate::ports::Ports;
use iceoryx2::sample::Sample;
use msr_shared::services::Ipc;
use msr_shared::wire::{SensorFrame, SensorWindow, read};

/// The controller's side of the realtime register window: holds the newest window (in
/// shared memory) and reads the entry of a read instant from it, as a board register read
/// would return the value of that instant.
#[derive(Default)]
pub struct WindowReader {
    newest: Option<Sample<Ipc, SensorWindow, ()>>,
    last_seq: Option<u64>,
}

impl core::fmt::Debug for WindowReader {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WindowReader")
            .field("has_window", &self.newest.is_some())
            .field("last_seq", &self.last_seq)
            .finish()
    }
}

impl WindowReader {
    /// A reader with no window yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets which window was read last (the start-up wait only looks for a window; the
    /// first cycle's read is then a first read, even of the same window).
    pub fn forget_last_read(&mut self) {
        self.last_seq = None;
    }

    /// Reads the registers of the present instant from the newest window into `into` (see
    /// [`SensorWindow::pick`]) and returns that read instant (CLOCK_MONOTONIC, taken once
    /// the newest window is in hand, as a board's register read returns the value of the
    /// moment it is read). When the bench cannot give a sample of this instant, the read is
    /// no new sample: `into` keeps the previous frame (so the cycle holds, as on a stale
    /// frame, and the next backward difference spans the ticks since) with the read flag
    /// that says why: [`read::OLD_WINDOW`] for a window read before (the plant has not
    /// prepared the next one yet), [`read::LATE`] for a read past the window's end. A
    /// window that says END_OF_RUN is always taken, late or not. `None`, `into`
    /// unchanged, while no window has come.
    #[inline]
    pub fn read(&mut self, ports: &Ports, into: &mut SensorFrame) -> Option<u64> {
        ports.newest_window(|w| self.newest = Some(w));
        let read_ns = msr_shared::clock::monotonic_ns();
        let frame = self
            .newest
            .as_ref()
            .and_then(|w| w.payload().pick(read_ns))?;
        let again = self.last_seq == Some(frame.header.seq);
        let off = frame.read_flags & (read::LATE | read::EARLY) != 0;
        // The end of the run is news whenever it is read: a plant that woke late at its
        // end publishes the last window from the end instant, which a read may be past.
        let end = frame.board_flags & msr_shared::wire::board::END_OF_RUN != 0 && !again;
        if self.last_seq.is_some() && (again || off) && !end {
            into.read_flags =
                frame.read_flags | read::HELD | if again { read::OLD_WINDOW } else { 0 };
            return Some(read_ns);
        }
        self.last_seq = Some(frame.header.seq);
        *into = frame;
        Some(read_ns)
    }
}
