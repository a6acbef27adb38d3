//! What a scenario records of the overrides it was made with ([`Overridden`], a field of
//! the scenario), and the rules of a scenario's name: below the scenario ([`crate::config`])
//! and the overriding itself ([`crate::overrides`]).

use serde::{Deserialize, Serialize};

/// The longest a changed value is shown in [`Overridden::changes`] (longer ones are cut
/// with `…`).
pub const MAX_VALUE_CHARS: usize = 120;

/// What an overridden scenario was made from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Overridden {
    /// The name of the scenario the overrides were applied to (the first base when
    /// several files were applied in turn).
    pub base: String,
    /// The overrides files, in the order they were applied (as given on the command
    /// line).
    pub files: Vec<String>,
    /// Each field the files changed, as `dotted.path = value` (TOML), sorted by path;
    /// a field changed twice is listed once, with its last value.
    pub changes: Vec<String>,
}

impl Overridden {
    /// `paper overridden by k2.toml: controller.gains.k2 = 0.5`.
    pub fn text(&self) -> String {
        let changes = if self.changes.is_empty() {
            "nothing changed".to_string()
        } else {
            self.changes.join(", ")
        };
        format!(
            "{} overridden by {}: {changes}",
            self.base,
            self.files.join(" then ")
        )
    }
}

/// The characters a scenario name may hold besides ASCII letters and digits.
pub const NAME_PUNCTUATION: &str = "-_.+";

/// The longest scenario name.
pub const MAX_NAME_LEN: usize = 64;
