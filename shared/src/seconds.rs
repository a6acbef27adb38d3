//! Durations in seconds, as command lines and configuration give them: [`Seconds`] is the
//! allowed range of one, and its one checked conversion to a [`Duration`]. Every duration
//! option of every binary parses through it (it is a `clap` value parser), so no option
//! can take a negative, NaN, infinite or over-large number (`Duration::from_secs_f64`
//! panics on those): each is refused naming the option and the range.
//!
//! ```ignore
//! /// Seconds to wait for the plant.
//! #[arg(long, value_name = "SECONDS", default_value = "30", allow_negative_numbers = true,
//!       value_parser = Seconds::positive(3600.0))]
//! startup_timeout: Duration,
//! ```

use crate::check::{ConfigError, invalid};
use std::time::Duration;

/// The value name every duration option shows in `--help` (`--wait <SECONDS>`).
pub const VALUE_NAME: &str = "SECONDS";

/// The allowed range of a duration in seconds: from `min` (itself allowed or not) to
/// `max`, both finite and far below what a [`Duration`] holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seconds {
    min: f64,
    min_allowed: bool,
    max: f64,
}

impl Seconds {
    /// More than 0, at most `max`: `(0, max]`.
    pub const fn positive(max: f64) -> Self {
        Self {
            min: 0.0,
            min_allowed: false,
            max,
        }
    }

    /// From 0 (itself allowed) to `max`: `[0, max]`.
    pub const fn up_to(max: f64) -> Self {
        Self::between(0.0, max)
    }

    /// From `min` to `max`, both allowed: `[min, max]`.
    pub const fn between(min: f64, max: f64) -> Self {
        Self {
            min,
            min_allowed: true,
            max,
        }
    }

    /// The largest value allowed, s.
    pub const fn max(&self) -> f64 {
        self.max
    }

    /// The range in words, for the errors: `a number of seconds in (0, 600]`.
    pub fn allowed(&self) -> String {
        format!(
            "a number of seconds in {}{}, {}]",
            if self.min_allowed { '[' } else { '(' },
            self.min,
            self.max
        )
    }

    /// Whether `v` is in the range (NaN and the infinities never are).
    pub fn contains(&self, v: f64) -> bool {
        v.is_finite() && v <= self.max && (v > self.min || (self.min_allowed && v == self.min))
    }

    /// `v` seconds as a [`Duration`], or an error naming `field` and the range.
    pub fn check(&self, field: &str, v: f64) -> Result<Duration, ConfigError> {
        self.convert(v)
            .ok_or_else(|| invalid(field, v, &self.allowed()))
    }

    /// The number `text` (as a command line gives it) as a [`Duration`], or an error
    /// naming `field`, the text and the range.
    pub fn parse(&self, field: &str, text: &str) -> Result<Duration, ConfigError> {
        text.trim()
            .parse::<f64>()
            .ok()
            .and_then(|v| self.convert(v))
            .ok_or_else(|| invalid(field, text, &self.allowed()))
    }

    fn convert(&self, v: f64) -> Option<Duration> {
        if !self.contains(v) {
            return None;
        }
        Duration::try_from_secs_f64(v).ok()
    }
}

impl clap::builder::TypedValueParser for Seconds {
    type Value = Duration;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<Duration, clap::Error> {
        let field = arg
            .and_then(|a| a.get_long())
            .map_or_else(|| "the value".to_string(), |l| format!("--{l}"));
        self.parse(&field, &value.to_string_lossy()).map_err(|e| {
            clap::Error::raw(clap::error::ErrorKind::ValueValidation, format!("{e}\n"))
                .with_cmd(cmd)
        })
    }
}

/// The options of `cmd` (and of its subcommands, at any depth) that parse durations:
/// `(path, option)`, e.g. `("msr-hil tune", "--timeout")`. A binary's tests check with it
/// that each shows [`VALUE_NAME`] and that no other option takes a number of seconds.
pub fn duration_options(cmd: &clap::Command) -> Vec<(String, String)> {
    let mut out = Vec::new();
    walk(cmd, cmd.get_name().to_string(), &mut |path, a| {
        if a.get_value_parser().type_id() == std::any::TypeId::of::<Duration>() {
            out.push((path.to_string(), long(a)));
        }
    });
    out
}

/// The duration options of `cmd` ([`duration_options`]) when it takes every duration
/// through [`Seconds`]; else what keeps it from that: an option that takes a bare `f64`
/// and is not one of `numbers` (the options that take a number other than seconds, e.g.
/// `--rate`), and a duration option whose value name is not [`VALUE_NAME`]. Each
/// binary's tests check it.
pub fn checked_durations(
    cmd: &clap::Command,
    numbers: &[&str],
) -> Result<Vec<(String, String)>, Vec<String>> {
    let mut out = Vec::new();
    walk(cmd, cmd.get_name().to_string(), &mut |path, a| {
        let id = a.get_value_parser().type_id();
        let name = long(a);
        if id == std::any::TypeId::of::<f64>() && !numbers.contains(&name.as_str()) {
            out.push(format!(
                "{path} {name} takes a bare f64: a duration parses through Seconds"
            ));
        }
        let named = a
            .get_value_names()
            .is_some_and(|n| n.len() == 1 && n[0] == VALUE_NAME);
        if id == std::any::TypeId::of::<Duration>() && !named {
            out.push(format!(
                "{path} {name} is a duration not shown as <{VALUE_NAME}>"
            ));
        }
    });
    if out.is_empty() {
        Ok(duration_options(cmd))
    } else {
        Err(out)
    }
}

fn long(a: &clap::Arg) -> String {
    a.get_long()
        .map_or_else(|| a.get_id().to_string(), |l| format!("--{l}"))
}

fn walk(cmd: &clap::Command, path: String, f: &mut dyn FnMut(&str, &clap::Arg)) {
    for a in cmd.get_arguments() {
        f(&path, a);
    }
    for sub in cmd.get_subcommands() {
        walk(sub, format!("{path} {}", sub.get_name()), f);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn the_range_is_checked_once_and_said_in_words() {
        let p = Seconds::positive(600.0);
        assert_eq!(p.allowed(), "a number of seconds in (0, 600]");
        assert_eq!(p.check("--t", 0.25), Ok(Duration::from_millis(250)));
        assert_eq!(p.check("--t", 600.0), Ok(Duration::from_secs(600)));
        for v in [0.0, -1.0, 600.5, 1e20, f64::NAN, f64::INFINITY, -0.0] {
            let e = p.check("--t", v).unwrap_err().to_string();
            assert_eq!(
                e,
                format!("invalid value for `--t`: {v}; allowed: a number of seconds in (0, 600]")
            );
        }
        let z = Seconds::up_to(10.0);
        assert_eq!(z.allowed(), "a number of seconds in [0, 10]");
        assert_eq!(z.check("--w", 0.0), Ok(Duration::ZERO));
        let b = Seconds::between(0.02, 10.0);
        assert!(b.contains(0.02) && !b.contains(0.019) && b.contains(10.0));
        assert_eq!(b.parse("--i", " 0.5 "), Ok(Duration::from_millis(500)));
        let e = b.parse("--i", "1e20").unwrap_err().to_string();
        assert_eq!(
            e,
            "invalid value for `--i`: 1e20; allowed: a number of seconds in [0.02, 10]"
        );
        assert!(b.parse("--i", "soon").is_err());
    }

    #[derive(Debug, Parser)]
    #[command(name = "x")]
    struct Cli {
        /// A wait.
        #[arg(long, value_name = VALUE_NAME, default_value = "30",
              allow_negative_numbers = true, value_parser = Seconds::positive(3600.0))]
        wait: Duration,
        /// A rate.
        #[arg(long)]
        rate: Option<f64>,
        #[command(subcommand)]
        sub: Option<Sub>,
    }

    #[derive(Debug, clap::Subcommand)]
    enum Sub {
        /// A subcommand.
        Go {
            /// Its own duration, misnamed.
            #[arg(long, value_parser = Seconds::up_to(5.0))]
            after: Option<Duration>,
        },
    }

    /// As a value parser: the default parses, a bad value is a clap error that names the
    /// option and the range, and the walk finds every duration option at any depth.
    #[test]
    fn as_a_value_parser_it_names_the_option() {
        let c = Cli::try_parse_from(["x"]).unwrap();
        assert_eq!(c.wait, Duration::from_secs(30));
        for bad in ["1e20", "-1", "nan", "inf", "0"] {
            let e = Cli::try_parse_from(["x", "--wait", bad]).unwrap_err();
            assert_eq!(e.kind(), clap::error::ErrorKind::ValueValidation);
            let text = e.to_string();
            assert!(
                text.contains(&format!(
                    "invalid value for `--wait`: {bad}; allowed: a number of seconds in (0, 3600]"
                )),
                "{text}"
            );
        }
        use clap::CommandFactory;
        let cmd = Cli::command();
        let d = duration_options(&cmd);
        assert_eq!(
            d,
            [
                ("x".to_string(), "--wait".to_string()),
                ("x go".to_string(), "--after".to_string())
            ]
        );
        assert_eq!(
            checked_durations(&cmd, &[]),
            Err(vec![
                "x --rate takes a bare f64: a duration parses through Seconds".to_string(),
                "x go --after is a duration not shown as <SECONDS>".to_string()
            ])
        );
        assert_eq!(
            checked_durations(&cmd, &["--rate"]),
            Err(vec![
                "x go --after is a duration not shown as <SECONDS>".to_string()
            ])
        );
    }
}
