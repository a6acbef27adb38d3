//! The terminal while the full-screen dashboard runs: raw mode and the alternate screen,
//! given back on every way out — a normal return, an error (the guard's `Drop`), a panic
//! (ratatui's panic hook restores the terminal before the message is printed, then the
//! guard drops while unwinding).

use ratatui::DefaultTerminal;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use std::time::Duration;

/// The terminal in dashboard mode; restores it when dropped.
pub struct Screen {
    /// The ratatui terminal on stdout.
    pub terminal: DefaultTerminal,
}

impl Screen {
    /// Enters raw mode and the alternate screen (and installs ratatui's restoring panic
    /// hook).
    pub fn enter() -> std::io::Result<Self> {
        let terminal = ratatui::try_init().inspect_err(|_| {
            // A half-done init (raw mode on, no alternate screen) is undone too.
            let _ = ratatui::try_restore();
        })?;
        Ok(Self { terminal })
    }
}

impl Drop for Screen {
    fn drop(&mut self) {
        let _ = self.terminal.show_cursor();
        let _ = ratatui::try_restore();
    }
}

/// What the user did at the keyboard or to the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// `q`, or Ctrl-C (in raw mode Ctrl-C is a key, not SIGINT).
    Quit,
    /// The window changed size.
    Resized,
}

/// Whether a key quits: `q`/`Q`, or Ctrl-C.
pub fn quits(code: KeyCode, mods: KeyModifiers) -> bool {
    matches!(code, KeyCode::Char('q' | 'Q'))
        || (code == KeyCode::Char('c') && mods.contains(KeyModifiers::CONTROL))
}

/// Waits up to `timeout` for input and reads all that is waiting; the first that matters.
pub fn poll_input(timeout: Duration) -> std::io::Result<Option<Input>> {
    let mut got = None;
    let mut wait = timeout;
    while event::poll(wait)? {
        wait = Duration::ZERO;
        match event::read()? {
            Event::Key(k) if k.kind != KeyEventKind::Release && quits(k.code, k.modifiers) => {
                return Ok(Some(Input::Quit));
            }
            Event::Resize(..) => got = Some(Input::Resized),
            _ => {}
        }
    }
    Ok(got)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn q_and_ctrl_c_quit_other_keys_do_not() {
        assert!(quits(KeyCode::Char('q'), KeyModifiers::NONE));
        assert!(quits(KeyCode::Char('Q'), KeyModifiers::SHIFT));
        assert!(quits(KeyCode::Char('c'), KeyModifiers::CONTROL));
        assert!(!quits(KeyCode::Char('c'), KeyModifiers::NONE));
        assert!(!quits(KeyCode::Char('x'), KeyModifiers::CONTROL));
        assert!(!quits(KeyCode::Enter, KeyModifiers::NONE));
    }
}
