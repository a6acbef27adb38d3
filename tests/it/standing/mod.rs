//! The plant daemon as a standing device (`plant-daemon --serve`) and recordings attached
//! to it.

mod attach;
mod serve;
