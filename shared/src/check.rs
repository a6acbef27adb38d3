//! The configuration error and the range checks every validated value goes through: a
//! leaf module (it uses nothing else of the crate), so that the configuration, the fault
//! catalogue and the services can all report errors the same way without depending on
//! each other.

/// A configuration error: which field, what was wrong, what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A field has a value outside its allowed range.
    #[error("invalid value for `{field}`: {value}; allowed: {allowed}")]
    Invalid {
        /// Dotted path of the field, e.g. `plant.ks`.
        field: String,
        /// The value found.
        value: String,
        /// The allowed range or set.
        allowed: String,
    },
    /// The TOML does not parse or does not match the schema.
    #[error("{origin}: {message}")]
    Parse {
        /// File name or "<scenario>".
        origin: String,
        /// The parser's message, which names the line and key.
        message: String,
    },
    /// The file cannot be read.
    #[error("cannot read {path}: {message}")]
    Io {
        /// Path.
        path: String,
        /// OS error.
        message: String,
    },
    /// No built-in scenario of that name.
    #[error(
        "unknown scenario {name:?}; built-in scenarios: {known}; or give a path to a .toml file"
    )]
    UnknownScenario {
        /// Name asked for.
        name: String,
        /// Names that exist.
        known: String,
    },
}

/// A [`ConfigError::Invalid`] for `field`.
pub(crate) fn invalid(field: &str, value: impl std::fmt::Display, allowed: &str) -> ConfigError {
    ConfigError::Invalid {
        field: field.to_string(),
        value: value.to_string(),
        allowed: allowed.to_string(),
    }
}

/// Checks that `v` is finite and within `[lo, hi]`.
pub fn check_range(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid(
            field,
            v,
            &format!("a finite number in [{lo}, {hi}]"),
        ))
    }
}

/// Checks that `v` is finite and within `(lo, hi]`.
pub fn check_pos(field: &str, v: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 && v <= hi {
        Ok(())
    } else {
        Err(invalid(field, v, &format!("a finite number in (0, {hi}]")))
    }
}
