//! The bench command: launching, supervising and stopping the processes.
