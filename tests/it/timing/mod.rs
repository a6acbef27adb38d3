//! Timing: `msr-hil latency`, page faults of the loops, realtime I/O re-simulated.

mod latency;
mod page_faults;
mod resim;
mod resim_faults;
