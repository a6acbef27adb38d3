//! One line for an error and its causes, for the messages the binaries print.
//!
//! Many error types here (and in the libraries they wrap) already put their cause's text
//! into their own message ("cannot read X: No such file or directory"); printing the
//! cause chain as well (`{:#}` of anyhow) would then say it twice. [`chain_text`] adds a
//! cause only when the text so far does not already contain it.

use std::error::Error;

/// Parses the command line `args` (the first item is the program name) as `C`. On
/// `--help` or `--version` clap prints them and this returns the exit code 0; on a bad
/// command line clap prints the error with the usage and this returns `bad_input`. Every
/// binary of the bench (and the programs `msr-hil` runs as) starts with it.
pub fn parse_args<C, I, T>(args: I, bad_input: u8) -> Result<C, std::process::ExitCode>
where
    C: clap::Parser,
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    C::try_parse_from(args).map_err(|e| {
        let _ = e.print();
        std::process::ExitCode::from(if e.use_stderr() { bad_input } else { 0 })
    })
}

/// The error's message followed by each cause not already part of it, joined by ": ".
pub fn chain_text(e: &(dyn Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        cause = c.source();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::chain_text;

    #[derive(Debug)]
    struct Outer(std::io::Error, bool);
    impl std::fmt::Display for Outer {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            if self.1 {
                write!(f, "cannot read x.toml: {}", self.0)
            } else {
                write!(f, "cannot read x.toml")
            }
        }
    }
    impl std::error::Error for Outer {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn a_cause_is_said_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        assert_eq!(
            chain_text(&Outer(io(), true)),
            "cannot read x.toml: no such file"
        );
        assert_eq!(
            chain_text(&Outer(io(), false)),
            "cannot read x.toml: no such file"
        );
    }
}
