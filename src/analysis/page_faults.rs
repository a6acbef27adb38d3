//! The page faults of the real-time loops, as a run's summary reports them.

use msr_shared::page_faults::PageFaults;
use serde::{Deserialize, Serialize};

/// The page faults the real-time loops took after their start-up (the goal is 0 of each):
/// each program counts its loop thread's faults from its first cycle to its last and
/// reports them at its stop. `None`: not reported (the program did not stop, as a
/// standing plant, or it came from a recording made before they were counted).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoopPageFaults {
    /// The controller's loop thread.
    pub controller: Option<PageFaults>,
    /// The plant's loop thread.
    pub plant: Option<PageFaults>,
}

impl LoopPageFaults {
    /// `controller 0 minor / 0 major, plant 3 minor / 0 major` (`not reported` for each
    /// missing).
    pub fn text(&self) -> String {
        let one = |p: Option<PageFaults>| {
            p.map_or("not reported".to_string(), |p| {
                format!("{} minor / {} major", p.minor, p.major)
            })
        };
        format!(
            "controller {}, plant {}",
            one(self.controller),
            one(self.plant)
        )
    }
}
