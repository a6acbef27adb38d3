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
}
