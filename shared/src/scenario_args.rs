//! The scenario a process runs, resolved once: the command-line options every binary
//! shares (`--scenario`, `--config`, `--mode`, [`ScenarioArgs`]) and the one resolution
//! ([`ScenarioChoice::resolve`]) that applies them, with a binary's own `--rate` and
//! `--duration`, to a built-in or file scenario and validates the result.

use crate::config::{ConfigError, Scenario, TimeMode};
use std::path::{Path, PathBuf};

/// Lowest and highest `--rate` accepted, Hz.
pub const RATE_HZ_RANGE: [f64; 2] = [10.0, 20_000.0];

/// The scenario a binary runs when `--scenario` is not given.
pub const DEFAULT_SCENARIO: &str = "paper";

/// The scenario options of every binary's command line (flatten into a `clap` parser).
/// The default is what no option gives: [`DEFAULT_SCENARIO`], no overrides.
#[derive(Debug, Clone, PartialEq, Default, clap::Args)]
pub struct ScenarioArgs {
    /// Built-in scenario name (paper, paper-lossless, pd-baseline) or a scenario TOML file
    /// [default: paper].
    #[arg(long, value_name = "NAME|FILE.toml")]
    pub scenario: Option<String>,
    /// A partial TOML document of overrides merged on top of the scenario (tables merge,
    /// values replace; any subset of the scenario's fields), e.g. a file holding
    /// `[devices]` and `watchdog_timeout_s = 0.1`.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Time mode, overriding the scenario's `mode`: realtime (the plant follows the wall
    /// clock, the controller its own timer) or lockstep (one control period per command;
    /// deterministic).
    #[arg(long, value_name = "realtime|lockstep")]
    pub mode: Option<TimeMode>,
}

impl ScenarioArgs {
    /// A built-in scenario or scenario file, `config` its overrides, in mode `mode`.
    pub fn of(scenario: &str, config: Option<PathBuf>, mode: Option<TimeMode>) -> Self {
        Self {
            scenario: Some(scenario.to_string()),
            config,
            mode,
        }
    }

    /// The scenario asked for: `--scenario`, or [`DEFAULT_SCENARIO`].
    pub fn scenario(&self) -> &str {
        self.scenario.as_deref().unwrap_or(DEFAULT_SCENARIO)
    }

    /// The options given, by flag (`--scenario`, `--config`, `--mode`), in that order;
    /// `--scenario paper` is given, as much as `--scenario pd-baseline` is.
    pub fn given(&self) -> Vec<&'static str> {
        let mut given = Vec::new();
        for (set, flag) in [
            (self.scenario.is_some(), "--scenario"),
            (self.config.is_some(), "--config"),
            (self.mode.is_some(), "--mode"),
        ] {
            if set {
                given.push(flag);
            }
        }
        given
    }

    /// The choice these options make, without a rate or duration override.
    pub fn choice(&self) -> ScenarioChoice<'_> {
        ScenarioChoice {
            scenario: self.scenario(),
            config: self.config.as_deref(),
            mode: self.mode,
            rate_hz: None,
            duration_s: None,
        }
    }
}

/// Everything that decides the scenario of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScenarioChoice<'a> {
    /// Built-in scenario name, or a scenario file (a path ending in `.toml`, or any file).
    pub scenario: &'a str,
    /// A file of overrides (`--config`).
    pub config: Option<&'a Path>,
    /// The time mode, if overridden (`--mode`).
    pub mode: Option<TimeMode>,
    /// The control rate in Hz, if overridden (`--rate`; sets `timing.control_period_s`).
    pub rate_hz: Option<f64>,
    /// The run length in s, if overridden (`--duration`; sets `duration_s`).
    pub duration_s: Option<f64>,
}

impl ScenarioChoice<'_> {
    /// Loads the scenario, applies the overrides in the order `--config`, `--mode`,
    /// `--rate`, `--duration`, and validates the result once. The errors name the flag or
    /// field at fault and what is allowed.
    pub fn resolve(&self) -> Result<Scenario, ConfigError> {
        let mut sc = Scenario::resolve(self.scenario)?;
        if let Some(path) = self.config {
            let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
                path: format!("--config {}", path.display()),
                message: e.to_string(),
            })?;
            sc = sc.with_overrides(&text, &path.display().to_string())?;
        }
        if let Some(m) = self.mode {
            sc.mode = m;
        }
        if let Some(r) = self.rate_hz {
            let [lo, hi] = RATE_HZ_RANGE;
            if !(r.is_finite() && (lo..=hi).contains(&r)) {
                return Err(ConfigError::Invalid {
                    field: "--rate".into(),
                    value: r.to_string(),
                    allowed: format!("{lo} to {hi} Hz"),
                });
            }
            sc.timing.control_period_s = 1.0 / r;
        }
        if let Some(d) = self.duration_s {
            sc.duration_s = d;
        }
        sc.validate()?;
        Ok(sc)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn choice(scenario: &str) -> ScenarioChoice<'_> {
        ScenarioChoice {
            scenario,
            config: None,
            mode: None,
            rate_hz: None,
            duration_s: None,
        }
    }

    #[test]
    fn overrides_apply_and_bad_ones_name_the_flag() {
        let base = Scenario::builtin("paper").unwrap();
        let sc = ScenarioChoice {
            mode: Some(TimeMode::Lockstep),
            rate_hz: Some(5000.0),
            duration_s: Some(2.0),
            ..choice("paper")
        }
        .resolve()
        .unwrap();
        assert_eq!(sc.mode, TimeMode::Lockstep);
        assert_eq!(sc.timing.control_period_s, 1.0 / 5000.0);
        assert_eq!(sc.duration_s, 2.0);
        assert_eq!(sc.controller, base.controller);
        assert_eq!(choice("paper").resolve().unwrap(), base);

        for r in [5.0, 30_000.0, f64::NAN] {
            let e = ScenarioChoice {
                rate_hz: Some(r),
                ..choice("paper")
            }
            .resolve()
            .unwrap_err()
            .to_string();
            assert_eq!(
                e,
                format!("invalid value for `--rate`: {r}; allowed: 10 to 20000 Hz")
            );
        }
        let e = ScenarioChoice {
            config: Some(Path::new("/nonexistent/over.toml")),
            ..choice("paper")
        }
        .resolve()
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("cannot read --config /nonexistent/over.toml: "),
            "{e}"
        );
        let e = choice("nonesuch").resolve().unwrap_err().to_string();
        assert!(e.contains("unknown scenario \"nonesuch\""), "{e}");
    }

    /// No option given is the default scenario; each one given is named by its flag.
    #[test]
    fn the_default_gives_nothing_and_each_option_given_is_named() {
        let d = ScenarioArgs::default();
        assert!(d.given().is_empty());
        assert_eq!(d.choice(), choice(DEFAULT_SCENARIO));
        let a = ScenarioArgs::of("pd-baseline", None, Some(TimeMode::Lockstep));
        assert_eq!(a.given(), ["--scenario", "--mode"]);
        let a = ScenarioArgs {
            config: Some(PathBuf::from("o.toml")),
            ..ScenarioArgs::default()
        };
        assert_eq!(a.given(), ["--config"]);
        // The default scenario named is given too (`--attach` refuses it).
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            s: ScenarioArgs,
        }
        let given = |args: &[&str]| {
            let c = Cli::try_parse_from(std::iter::once("x").chain(args.iter().copied())).unwrap();
            (c.s.given(), c.s.scenario().to_string())
        };
        assert_eq!(given(&[]), (vec![], DEFAULT_SCENARIO.to_string()));
        assert_eq!(
            given(&["--scenario", DEFAULT_SCENARIO]),
            (vec!["--scenario"], DEFAULT_SCENARIO.to_string())
        );
    }
}
