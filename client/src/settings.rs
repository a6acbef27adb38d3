//! What a controller is told when the bench starts it (`msr-hil run --controller CMD`):
//! the environment ([`ENV_INSTANCE`], [`ENV_MODE`], [`ENV_SCENARIO`], [`ENV_NO_RT`]) and
//! the run's resolved scenario file, read as a TOML table so that a controller's own
//! configuration (any table under `[controller]`) reaches it untouched. [`Settings`] are
//! the few values the client itself needs from it.

use crate::ClientError;
use msr_shared::config::{ControllerConfig, Scenario, TimeMode};
use std::path::{Path, PathBuf};

/// The bench instance the controller serves.
pub const ENV_INSTANCE: &str = "MSR_HIL_INSTANCE";
/// The time mode of the run: `lockstep` or `realtime`.
pub const ENV_MODE: &str = "MSR_HIL_MODE";
/// The run's resolved scenario file (`scenario.toml` in the run folder).
pub const ENV_SCENARIO: &str = "MSR_HIL_SCENARIO";
/// Set to `1` when the run is without real-time settings (`msr-hil run --no-rt`): the
/// controller should not ask for SCHED_FIFO or lock its memory.
pub const ENV_NO_RT: &str = "MSR_HIL_NO_RT";

/// What the client needs from the run's scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Bench instance.
    pub instance: String,
    /// Time mode.
    pub mode: TimeMode,
    /// Control period, s.
    pub period_s: f64,
    /// Cycles in a row without a new frame that are a stale sensor.
    pub stale_cycles: u32,
    /// Lockstep: longest wait for the next frame, s.
    pub lockstep_timeout_s: f64,
    /// The torque limits the controller must respect, N·m (min of the motor and the
    /// artificial limit).
    pub torque_limit_nm: [f64; 2],
    /// Real-time settings wanted (not `--no-rt`).
    pub realtime_settings: bool,
    /// The scenario file these came from, if any.
    pub scenario_path: Option<PathBuf>,
    /// The scenario as a TOML table (empty without a file).
    pub table: toml::Table,
}

impl Settings {
    /// The settings of a controller of our own build on `sc` (the values the scenario
    /// resolves to).
    pub fn of_scenario(sc: &Scenario, instance: &str) -> Self {
        let c = &sc.controller;
        Self {
            instance: instance.to_string(),
            mode: sc.mode,
            period_s: sc.timing.control_period_s,
            stale_cycles: c.safety.stale_cycles,
            lockstep_timeout_s: c.safety.lockstep_timeout_s,
            torque_limit_nm: c.saturation_nm(),
            realtime_settings: true,
            scenario_path: None,
            table: toml::Table::new(),
        }
    }

    /// The settings from the environment the bench sets: [`ENV_INSTANCE`] (required),
    /// [`ENV_SCENARIO`] (optional; without it the `paper` scenario's values), [`ENV_MODE`]
    /// (optional; overrides the scenario's `mode`), [`ENV_NO_RT`].
    pub fn from_env() -> Result<Self, ClientError> {
        let instance = std::env::var(ENV_INSTANCE).map_err(|_| ClientError::Setting {
            what: ENV_INSTANCE.into(),
            why: "not set: the bench sets it when it starts the controller (`msr-hil run --controller CMD`); by hand, set it to the plant daemon's --instance".into(),
        })?;
        let scenario = std::env::var_os(ENV_SCENARIO).map(PathBuf::from);
        let mode = std::env::var(ENV_MODE).ok();
        let mut s = Self::from_file(&instance, scenario.as_deref(), mode.as_deref())?;
        s.realtime_settings = std::env::var(ENV_NO_RT).map_or(true, |v| v != "1");
        Ok(s)
    }

    /// The settings of `instance` from the scenario file `path` (none: the `paper`
    /// scenario's defaults), `mode` overriding its `mode` (`lockstep` or `realtime`).
    pub fn from_file(
        instance: &str,
        path: Option<&Path>,
        mode: Option<&str>,
    ) -> Result<Self, ClientError> {
        let table = match path {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| ClientError::Setting {
                    what: format!("{ENV_SCENARIO}={}", p.display()),
                    why: format!("cannot read it: {e}"),
                })?;
                toml::from_str::<toml::Table>(&text).map_err(|e| ClientError::Setting {
                    what: p.display().to_string(),
                    why: format!("not a TOML scenario: {}", e.to_string().trim_end()),
                })?
            }
            None => toml::Table::new(),
        };
        let d = Scenario::default();
        let dc = ControllerConfig::default();
        let look = Lookup(&table);
        let mode_name = match mode {
            Some(m) => m.to_string(),
            None => look.str("mode").unwrap_or(d.mode.name()).to_string(),
        };
        let mode = match mode_name.as_str() {
            "lockstep" => TimeMode::Lockstep,
            "realtime" => TimeMode::Realtime,
            other => {
                return Err(ClientError::Setting {
                    what: format!("mode {other:?}"),
                    why: "allowed: lockstep or realtime".into(),
                });
            }
        };
        let period_s = look.f64("timing.control_period_s", d.timing.control_period_s)?;
        if !(period_s.is_finite() && (50e-6..=0.1).contains(&period_s)) {
            return Err(ClientError::Setting {
                what: format!("timing.control_period_s = {period_s}"),
                why: "allowed: 5e-5 to 0.1 s".into(),
            });
        }
        let motor = [
            look.f64("controller.torque_limit_nm[0]", dc.torque_limit_nm[0])?,
            look.f64("controller.torque_limit_nm[1]", dc.torque_limit_nm[1])?,
        ];
        // The artificial limit: absent from a file that says nothing of it (the default
        // limit then), absent from a resolved scenario that has none.
        let artificial = match look.get("controller.artificial_limit_nm") {
            Some(_) => Some([
                look.f64("controller.artificial_limit_nm[0]", f64::INFINITY)?,
                look.f64("controller.artificial_limit_nm[1]", f64::INFINITY)?,
            ]),
            None if path.is_some() && look.get("controller").is_some() => None,
            None => dc.artificial_limit_nm,
        };
        let torque_limit_nm = match artificial {
            Some(a) => [motor[0].min(a[0]), motor[1].min(a[1])],
            None => motor,
        };
        Ok(Self {
            instance: instance.to_string(),
            mode,
            period_s,
            stale_cycles: look.f64(
                "controller.safety.stale_cycles",
                f64::from(dc.safety.stale_cycles),
            )? as u32,
            lockstep_timeout_s: look.f64(
                "controller.safety.lockstep_timeout_s",
                dc.safety.lockstep_timeout_s,
            )?,
            torque_limit_nm,
            realtime_settings: true,
            scenario_path: path.map(Path::to_path_buf),
            table,
        })
    }

    /// The value at `path` of the scenario ([`Lookup::get`]).
    pub fn get(&self, path: &str) -> Option<&toml::Value> {
        Lookup(&self.table).get(path)
    }
}

/// Dotted-path lookups in a TOML table: `controller.pd.kp[0]`.
#[derive(Debug, Clone, Copy)]
pub struct Lookup<'a>(pub &'a toml::Table);

impl<'a> Lookup<'a> {
    /// The value at `path`: table keys separated by `.`, an array index as `[i]` after a
    /// key (`controller.pd.kp[1]`). `None` where nothing is there.
    pub fn get(&self, path: &str) -> Option<&'a toml::Value> {
        let mut table = self.0;
        let mut value: Option<&'a toml::Value> = None;
        for part in path.split('.') {
            if let Some(v) = value {
                table = v.as_table()?;
            }
            let (key, index) = match part.find('[') {
                Some(i) => (&part[..i], Some(&part[i..])),
                None => (part, None),
            };
            let mut v = table.get(key)?;
            if let Some(mut idx) = index {
                while let Some(rest) = idx.strip_prefix('[') {
                    let end = rest.find(']')?;
                    let i: usize = rest[..end].parse().ok()?;
                    v = v.as_array()?.get(i)?;
                    idx = &rest[end + 1..];
                }
                if !idx.is_empty() {
                    return None;
                }
            }
            value = Some(v);
        }
        value
    }

    /// The number at `path` (an integer or a float), `default` where nothing is there; an
    /// error where something else is.
    pub fn f64(&self, path: &str, default: f64) -> Result<f64, ClientError> {
        match self.get(path) {
            None => Ok(default),
            Some(v) => number(v).ok_or_else(|| ClientError::Setting {
                what: path.into(),
                why: format!("{v} is not a number"),
            }),
        }
    }

    /// The string at `path`, if one is there.
    pub fn str(&self, path: &str) -> Option<&'a str> {
        self.get(path)?.as_str()
    }
}

/// A TOML integer or float as f64.
pub fn number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resolved_scenario_gives_the_values_our_controller_uses() {
        let mut sc = Scenario::builtin("pd-baseline").unwrap();
        sc.mode = TimeMode::Lockstep;
        sc.timing.control_period_s = 1e-3;
        let dir = msr_testkit::temp_dir::TempDir::new("client-settings").unwrap();
        let path = dir.path().join("scenario.toml");
        std::fs::write(&path, sc.to_toml()).unwrap();
        let s = Settings::from_file("i1", Some(&path), None).unwrap();
        let want = Settings::of_scenario(&sc, "i1");
        assert_eq!(
            (
                s.mode,
                s.period_s,
                s.stale_cycles,
                s.lockstep_timeout_s,
                s.torque_limit_nm
            ),
            (
                want.mode,
                want.period_s,
                want.stale_cycles,
                want.lockstep_timeout_s,
                want.torque_limit_nm
            )
        );
        assert_eq!(
            number(s.get("controller.pd.kp[1]").unwrap()),
            Some(sc.controller.pd.kp[1])
        );
        assert!(s.get("controller.pd.kp[2]").is_none());
        assert!(s.get("controller.nothing").is_none());
        let s = Settings::from_file("i1", Some(&path), Some("realtime")).unwrap();
        assert_eq!(s.mode, TimeMode::Realtime);
        let e = Settings::from_file("i1", Some(&path), Some("fast")).unwrap_err();
        assert!(e.to_string().contains("lockstep or realtime"), "{e}");
    }

    #[test]
    fn no_file_is_the_paper_scenario() {
        let s = Settings::from_file("i1", None, Some("lockstep")).unwrap();
        let want = Settings::of_scenario(&Scenario::default(), "i1");
        assert_eq!(s.torque_limit_nm, want.torque_limit_nm);
        assert_eq!(s.period_s, want.period_s);
    }
}
