//! Page faults of the calling thread: what a real-time loop took after its start-up.
//!
//! A real-time thread locks its memory (mlockall) and pre-faults its stack so that the
//! loop never waits for the kernel to map a page. Whether that worked is counted, not
//! assumed: [`PageFaults::now`] reads the calling thread's minor and major fault counts
//! (`getrusage(RUSAGE_THREAD)`, one system call, no allocation), and a loop reports the
//! difference between its start and each read. The goal, as in the ROS 2 real-time demos,
//! is 0 of both after start-up.

use serde::{Deserialize, Serialize};

/// Page faults of one thread, or the difference of two reads.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PageFaults {
    /// Minor faults: a page mapped without IO (first touch of new memory, copy on write).
    pub minor: u64,
    /// Major faults: a page read from disk (swap, a file mapping).
    pub major: u64,
}

impl PageFaults {
    /// The calling thread's counts since it started.
    pub fn now() -> Self {
        // SAFETY: `ru` is a zeroed rusage that getrusage(2) fills; RUSAGE_THREAD names the
        // calling thread, so the call cannot fail with valid arguments.
        let ru = unsafe {
            let mut ru: libc::rusage = core::mem::zeroed();
            libc::getrusage(libc::RUSAGE_THREAD, &mut ru);
            ru
        };
        Self {
            minor: ru.ru_minflt.max(0) as u64,
            major: ru.ru_majflt.max(0) as u64,
        }
    }

    /// The faults taken since `start` (a read of the same thread).
    pub fn since(self, start: PageFaults) -> PageFaults {
        PageFaults {
            minor: self.minor.saturating_sub(start.minor),
            major: self.major.saturating_sub(start.major),
        }
    }
}

/// Touches `pages` pages of memory never used before, on the calling thread: each one a
/// minor page fault (unless memory is locked with MCL_FUTURE, which maps pages when they
/// are allocated, a fault as well). The test hook that shows a loop's counter is live
/// (`MSR_HIL_TEST_PAGE_FAULTS`); never called otherwise.
pub fn provoke(pages: usize) {
    let page = 4096;
    let len = pages * page;
    // SAFETY: an anonymous private mapping of `len` bytes, written within its bounds and
    // unmapped before returning; a failed mapping is left alone.
    unsafe {
        let p = libc::mmap(
            core::ptr::null_mut(),
            len,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
            -1,
            0,
        );
        if p == libc::MAP_FAILED {
            return;
        }
        for i in 0..pages {
            core::ptr::write_volatile((p as *mut u8).add(i * page), 1);
        }
        libc::munmap(p, len);
    }
}

/// The environment variable of the test hook: a number of pages that each real-time loop
/// (the controller's and the plant's) touches once, halfway through its run, so that a
/// test can show the page-fault counters are live. Read once at start-up; unset, empty or
/// not a whole number, the hook is off.
pub const TEST_HOOK_ENV: &str = "MSR_HIL_TEST_PAGE_FAULTS";

/// The kind of the event a program publishes, just before its stop event, with the page
/// faults its real-time loop took after start-up (`minor`, `major`).
pub const EVENT_KIND: &str = "page_faults";

/// The test hook of one loop ([`TEST_HOOK_ENV`]): armed at start-up with the instant it
/// fires (a cycle number or a plant time, whatever the loop counts), it touches its pages
/// once when the loop reaches it. Off, [`PageFaultHook::tick`] is one comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PageFaultHook {
    pages: usize,
    at: u64,
}

impl PageFaultHook {
    /// The hook that never fires.
    pub const OFF: PageFaultHook = PageFaultHook {
        pages: 0,
        at: u64::MAX,
    };

    /// The hook [`TEST_HOOK_ENV`] asks for, firing when the loop reaches `at`; off when
    /// the variable is unset or not a positive whole number. Reads the environment:
    /// call at start-up, never in the loop.
    pub fn from_env(at: u64) -> Self {
        match std::env::var(TEST_HOOK_ENV)
            .ok()
            .and_then(|v| v.trim().parse::<usize>().ok())
        {
            Some(pages) if pages > 0 => Self { pages, at },
            _ => Self::OFF,
        }
    }

    /// The loop is at `now`: touches the pages the first time `now` reaches the hook's
    /// instant.
    #[inline]
    pub fn tick(&mut self, now: u64) {
        if now >= self.at {
            provoke(self.pages);
            *self = Self::OFF;
        }
    }
}

/// A loop's page faults after start-up: read at its first cycle ([`LoopFaults::start`])
/// and at its end ([`LoopFaults::end`]), on the loop's thread, so the loop itself makes
/// no system call for them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopFaults {
    start: Option<PageFaults>,
    taken: Option<PageFaults>,
}

impl LoopFaults {
    /// The loop starts (after its start-up): the reference read.
    pub fn start(&mut self) {
        self.start = Some(PageFaults::now());
        self.taken = None;
    }

    /// The loop ended: the faults since [`Self::start`] (the first end counts; nothing if
    /// the loop never started).
    pub fn end(&mut self) {
        if let (Some(s), None) = (self.start, self.taken) {
            self.taken = Some(PageFaults::now().since(s));
        }
    }

    /// The faults the loop took, once it ended.
    pub fn taken(&self) -> Option<PageFaults> {
        self.taken
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn touching_new_pages_is_counted_on_this_thread() {
        let start = PageFaults::now();
        provoke(64);
        let d = PageFaults::now().since(start);
        assert!(d.minor >= 64, "{d:?}");
        // Another thread's faults are not this thread's.
        let start = PageFaults::now();
        std::thread::spawn(|| provoke(64)).join().unwrap();
        let d = PageFaults::now().since(start);
        assert!(d.minor < 64, "{d:?}");
    }

    #[test]
    fn the_hook_fires_once_at_its_instant_and_the_loop_counts_it() {
        let mut h = PageFaultHook { pages: 32, at: 5 };
        let mut f = LoopFaults::default();
        assert_eq!(f.taken(), None);
        f.start();
        h.tick(4);
        assert_eq!(h, PageFaultHook { pages: 32, at: 5 });
        h.tick(5);
        assert_eq!(h, PageFaultHook::OFF);
        h.tick(6);
        f.end();
        let t = f.taken().expect("ended");
        assert!(t.minor >= 32, "{t:?}");
        // A second end keeps the first count.
        provoke(64);
        f.end();
        assert_eq!(f.taken(), Some(t));
    }
}
