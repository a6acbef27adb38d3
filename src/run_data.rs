//! A decoded run: every recorded message, in order.
