//! A `[[faults]]` table to a [`FaultSpec`] and back: the parse checks every key against
//! the kind's catalogue entry and every value against its parameter's range, and its
//! errors name the field (`faults[2].kind`) and what is allowed.

use super::{
    CATALOGUE, FaultKind, FaultParams, FaultSpec, FaultStart, FaultTarget, LIVE_SLOTS, Param,
    ParamValue,
};
use crate::check::{ConfigError, check_range};
use crate::keys;
use std::borrow::Cow;

/// The keys every fault table may have.
const COMMON: [&str; 6] = ["kind", "name", "start", "force_n", "delay_s", "duration_s"];

/// One table being parsed: its index (for the field names) and its keys.
struct Fields<'a> {
    index: usize,
    t: &'a toml::Table,
}

impl Fields<'_> {
    fn field(&self, k: &str) -> String {
        format!("faults[{}].{k}", self.index)
    }

    fn bad(&self, k: &str, v: &dyn std::fmt::Display, allowed: &str) -> ConfigError {
        ConfigError::Invalid {
            field: self.field(k),
            value: v.to_string(),
            allowed: allowed.to_string(),
        }
    }

    /// The number at `k` (an integer or a float) within `[lo, hi]`, if given.
    fn num(&self, k: &str, lo: f64, hi: f64) -> Result<Option<f64>, ConfigError> {
        let Some(v) = self.t.get(k) else {
            return Ok(None);
        };
        let x = as_number(v).ok_or_else(|| self.bad(k, v, "a number"))?;
        check_range(&self.field(k), x, lo, hi)?;
        Ok(Some(x))
    }

    /// The number at the common key `key` (a [`keys::Allowed::Range`]), if given.
    fn key_num(&self, key: &keys::Key) -> Result<Option<f64>, ConfigError> {
        let leaf = key.path.trim_start_matches("faults[].");
        match key.allowed {
            keys::Allowed::Range(lo, hi) => self.num(leaf, lo, hi),
            _ => self.num(leaf, f64::NEG_INFINITY, f64::INFINITY),
        }
    }

    fn kind(&self) -> Result<FaultKind, ConfigError> {
        let v = self
            .t
            .get("kind")
            .ok_or_else(|| self.bad("kind", &"(missing)", "a fault kind name"))?;
        v.as_str().and_then(FaultKind::from_name).ok_or_else(|| {
            let names: Vec<&str> = CATALOGUE.iter().map(|e| e.name).collect();
            self.bad("kind", v, &names.join(", "))
        })
    }

    /// Refuses a key that is neither common nor one of `kind`'s parameters.
    fn check_keys(&self, kind: FaultKind) -> Result<(), ConfigError> {
        let known = |k: &str| COMMON.contains(&k) || kind.param_keys().any(|p| p == k);
        let Some(k) = self.t.keys().find(|k| !known(k)) else {
            return Ok(());
        };
        let keys: Vec<&str> = COMMON.iter().copied().chain(kind.param_keys()).collect();
        Err(self.bad(
            k,
            &self.t[k],
            &format!("a key of {}: {}", kind.name(), keys.join(", ")),
        ))
    }

    /// The kind's defaults, with each parameter given in the table.
    fn params(&self, kind: FaultKind) -> Result<FaultParams, ConfigError> {
        let mut p = kind.default_params();
        for (param, _) in kind.info().params {
            if let Some(v) = self.param(param)? {
                param.set(&mut p, v);
            }
        }
        Ok(p)
    }

    /// One parameter's value, if given.
    fn param(&self, param: &Param) -> Result<Option<f64>, ConfigError> {
        let k = param.key;
        match param.value {
            ParamValue::Number => self.num(k, param.lo, param.hi),
            ParamValue::Joint { min } => {
                let Some(j) = self.num(k, param.lo, param.hi)? else {
                    return Ok(None);
                };
                if j.fract() != 0.0 || j < f64::from(min) {
                    return Err(self.bad(k, &j, "1 or 2 (amplifier faults also 0 = both)"));
                }
                Ok(Some(j))
            }
            ParamValue::Rail => match self.t.get(k) {
                None => Ok(None),
                Some(v) => match v.as_str() {
                    Some("high") => Ok(Some(1.0)),
                    Some("low") => Ok(Some(0.0)),
                    _ => Err(self.bad(k, v, "\"high\" or \"low\"")),
                },
            },
        }
    }

    fn start(&self, kind: FaultKind) -> Result<FaultStart, ConfigError> {
        let start = match self.t.get("start") {
            None => FaultStart::At(0.0),
            Some(v) => match (v.as_str(), as_number(v)) {
                (Some("first-contact"), _) => FaultStart::FirstContact,
                (Some("contact-force"), _) => {
                    let f = self.key_num(&keys::FAULT_FORCE)?.ok_or_else(|| {
                        self.bad(
                            "force_n",
                            &"(missing)",
                            "a force in N for start = \"contact-force\"",
                        )
                    })?;
                    FaultStart::ContactForce(f)
                }
                (None, Some(x)) => {
                    check_range(&self.field("start"), x, 0.0, 86_400.0)?;
                    FaultStart::At(x)
                }
                _ => {
                    return Err(self.bad(
                        "start",
                        v,
                        "a time in s, \"first-contact\" or \"contact-force\"",
                    ));
                }
            },
        };
        if let Some(f) = self.t.get("force_n")
            && !matches!(start, FaultStart::ContactForce(_))
        {
            return Err(self.bad("force_n", f, "only with start = \"contact-force\""));
        }
        if !kind.target().scheduled_by_plant() && !matches!(start, FaultStart::At(_)) {
            let why = if kind.target() == FaultTarget::Network {
                "a time in s (a network fault is executed by the plant-side bridge, from the plant's first register window)"
            } else {
                "a time in s (process and CPU faults are executed by the bench on its clock)"
            };
            return Err(self.bad("start", &self.t["start"], why));
        }
        Ok(start)
    }

    fn name(&self, kind: FaultKind) -> Result<Cow<'static, str>, ConfigError> {
        match self.t.get("name") {
            None => Ok(Cow::Borrowed(kind.name())),
            Some(v) => v
                .as_str()
                .filter(|s| !s.is_empty() && s.len() <= 48)
                .map(|s| Cow::Owned(s.to_string()))
                .ok_or_else(|| self.bad("name", v, "a string of 1 to 48 characters")),
        }
    }
}

fn as_number(v: &toml::Value) -> Option<f64> {
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

impl FaultSpec {
    /// Parses and validates `faults[index]`; errors name the field, e.g. `faults[2].kind`.
    pub fn from_table(index: usize, t: &toml::Table) -> Result<Self, ConfigError> {
        let f = Fields { index, t };
        let kind = f.kind()?;
        f.check_keys(kind)?;
        let params = f.params(kind)?;
        let start = f.start(kind)?;
        Ok(Self {
            delay_s: f.key_num(&keys::FAULT_DELAY)?.unwrap_or(0.0),
            duration_s: f.key_num(&keys::FAULT_DURATION)?,
            name: f.name(kind)?,
            kind,
            params,
            start,
        })
    }

    /// The `[[faults]]` table of this spec: every key it was parsed from, with each of
    /// the kind's parameters written out (round-trips through [`FaultSpec::from_table`]).
    pub fn to_table(&self) -> toml::Table {
        let mut t = toml::Table::new();
        let mut put = |k: &str, v: toml::Value| {
            t.insert(k.to_string(), v);
        };
        put("kind", self.kind.name().into());
        if self.name != self.kind.name() {
            put("name", self.name.to_string().into());
        }
        match self.start {
            FaultStart::At(x) => put("start", x.into()),
            FaultStart::FirstContact => put("start", "first-contact".into()),
            FaultStart::ContactForce(f) => {
                put("start", "contact-force".into());
                put("force_n", f.into());
            }
        }
        if self.delay_s != 0.0 {
            put("delay_s", self.delay_s.into());
        }
        if let Some(d) = self.duration_s {
            put("duration_s", d.into());
        }
        for (param, _) in self.kind.info().params {
            let v = param.get(&self.params);
            let value = match param.value {
                ParamValue::Rail => toml::Value::from(if v != 0.0 { "high" } else { "low" }),
                ParamValue::Joint { .. } => toml::Value::from(v as i64),
                // −1: no CPU given (see params::CPU); a key left out says the same.
                ParamValue::Number if param.key == "cpu" && v < 0.0 => continue,
                ParamValue::Number if v.fract() == 0.0 && v.abs() < 1e15 => {
                    toml::Value::from(v as i64)
                }
                ParamValue::Number => toml::Value::from(v),
            };
            put(param.key, value);
        }
        t
    }
}

/// Parses and validates a scenario's `[[faults]]` list. At most
/// [`crate::wire::MAX_FAULT_SLOTS`] − [`LIVE_SLOTS`] may be declared.
pub fn parse_faults(tables: &[toml::Table]) -> Result<Vec<FaultSpec>, ConfigError> {
    let max = crate::wire::MAX_FAULT_SLOTS - LIVE_SLOTS;
    if tables.len() > max {
        return Err(ConfigError::Invalid {
            field: "faults".into(),
            value: format!("{} faults", tables.len()),
            allowed: format!("at most {max}"),
        });
    }
    tables
        .iter()
        .enumerate()
        .map(|(i, t)| FaultSpec::from_table(i, t))
        .collect()
}

/// Serde for a scenario's `faults`: a list of `[[faults]]` tables, parsed into specs
/// once, at load (`#[serde(with = "crate::faults::table::serde_faults")]`).
pub mod serde_faults {
    use super::{FaultSpec, parse_faults};

    /// Writes the specs as tables.
    pub fn serialize<S: serde::Serializer>(faults: &[FaultSpec], s: S) -> Result<S::Ok, S::Error> {
        use serde::Serialize;
        let tables: Vec<toml::Table> = faults.iter().map(FaultSpec::to_table).collect();
        tables.serialize(s)
    }

    /// Reads the tables and parses them ([`parse_faults`]: errors name the field).
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<FaultSpec>, D::Error> {
        use serde::Deserialize;
        let tables = Vec::<toml::Table>::deserialize(d)?;
        parse_faults(&tables).map_err(serde::de::Error::custom)
    }
}
