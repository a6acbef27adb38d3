//! Named plant states of a scenario (`[states.NAME]`): states a standing plant daemon can be
//! reset to (`msr-hil reset --instance I --state NAME`), besides the scenario's initial
//! state (`initial`, always there).
//!
//! ```toml
//! [states.contact]
//! description = "in contact at the set point"
//! xr = [0.2501, 0.2]   # tip position, m (or q = [q1, q2] in rad)
//! xm = 0.25            # mass position, m
//! ```
//!
//! A state gives the robot's posture as joint angles `q` (rad) or as a tip position `xr`
//! (m, inverse kinematics with the elbow on the q2 < 0 side, as `plant.xr0`), never both,
//! and optionally joint rates `dq` (rad/s, default 0), the mass position `xm` (m, default
//! `plant.xm0`) and rate `dxm` (m/s, default 0). Validated on load: every field finite and in
//! range, the tip reachable, and at most [`MAX_PENETRATION_M`] into the mass.

use crate::check::{ConfigError, check_range};
use crate::keys;
use crate::kinematics::{inverse_elbow_negative, tip_position};
use crate::plant_config::PlantConfig;
use serde::{Deserialize, Serialize};

/// The name of the scenario's initial state (reserved: a scenario cannot redefine it).
pub const INITIAL: &str = "initial";
/// Longest state name, bytes (it travels in a fixed-size request).
pub const MAX_STATE_NAME: usize = 32;
/// Most named states in one scenario.
pub const MAX_STATES: usize = 16;
/// Deepest a named state may put the tip into the mass, m (10 mm: ~3 kN at the paper's KI).
pub const MAX_PENETRATION_M: f64 = 0.01;

/// One named state (`[states.NAME]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NamedState {
    /// What the state is, in words.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub description: String,
    /// Joint angles, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q: Option<[f64; 2]>,
    /// Tip position, m (instead of `q`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xr: Option<[f64; 2]>,
    /// Joint rates, rad/s (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dq: Option<[f64; 2]>,
    /// Mass position, m (default `plant.xm0`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xm: Option<f64>,
    /// Mass rate, m/s (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dxm: Option<f64>,
}

fn invalid(field: String, value: impl std::fmt::Display, allowed: &str) -> ConfigError {
    ConfigError::Invalid {
        field,
        value: value.to_string(),
        allowed: allowed.to_string(),
    }
}

/// Checks a state name: 1 to [`MAX_STATE_NAME`] characters from `[A-Za-z0-9_-]`.
pub fn validate_name(name: &str) -> Result<(), ConfigError> {
    if name.is_empty()
        || name.len() > MAX_STATE_NAME
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(invalid(
            "states".into(),
            format!("{name:?}"),
            &format!("a state name of 1 to {MAX_STATE_NAME} characters from [A-Za-z0-9_-]"),
        ));
    }
    Ok(())
}

impl NamedState {
    /// The plant state `[q1, q2, q̇1, q̇2, xm, ẋm]` of this named state on `plant`, checked
    /// (`name` is the state's name, for the errors: `states.NAME.FIELD`).
    pub fn resolve(&self, name: &str, plant: &PlantConfig) -> Result<[f64; 6], ConfigError> {
        let q = match (self.q, self.xr) {
            (Some(_), Some(_)) | (None, None) => {
                return Err(invalid(
                    format!("states.{name}"),
                    if self.q.is_some() {
                        "both q and xr"
                    } else {
                        "neither q nor xr"
                    },
                    "exactly one of q = [q1, q2] (rad) or xr = [x, y] (tip position, m)",
                ));
            }
            (Some(q), None) => {
                keys::STATE_Q.check_state_each(name, &q)?;
                q
            }
            (None, Some(xr)) => {
                keys::STATE_XR.check_state_each(name, &xr)?;
                let r = (xr[0].powi(2) + xr[1].powi(2)).sqrt();
                let (lo, hi) = ((plant.l1 - plant.l2).abs(), plant.l1 + plant.l2);
                let q = inverse_elbow_negative(xr, plant.l1, plant.l2)
                    .filter(|_| r > lo + 1e-3 && r < hi - 1e-3);
                q.ok_or_else(|| {
                    invalid(
                        keys::STATE_XR.state_path(name),
                        format!("{xr:?} (|xr| = {r:.4} m)"),
                        &format!(
                            "a point the arm reaches without being singular: {lo:.3} m < |xr| < {hi:.3} m"
                        ),
                    )
                })?
            }
        };
        let dq = self.dq.unwrap_or([0.0; 2]);
        keys::STATE_DQ.check_state_each(name, &dq)?;
        let xm = self.xm.unwrap_or(plant.xm0);
        check_range(
            &keys::STATE_XM.state_path(name),
            xm,
            plant.x0 - 0.05,
            plant.x0 + 0.1,
        )?;
        let dxm = self.dxm.unwrap_or(0.0);
        keys::STATE_DXM.check_state(name, dxm)?;
        let tip = tip_position(q, plant.l1, plant.l2);
        let depth = tip[0] - xm;
        if depth > MAX_PENETRATION_M {
            return Err(invalid(
                format!("states.{name}"),
                format!(
                    "tip at x = {:.4} m, {:.1} mm into the mass at xm = {xm} m",
                    tip[0],
                    depth * 1e3
                ),
                &format!(
                    "the tip at most {} mm into the mass (tip x − xm ≤ {MAX_PENETRATION_M} m)",
                    MAX_PENETRATION_M * 1e3
                ),
            ));
        }
        Ok([q[0], q[1], dq[0], dq[1], xm, dxm])
    }
}

/// Validates every named state of a scenario (names, count, each state on `plant`).
pub fn validate_states(
    states: &std::collections::BTreeMap<String, NamedState>,
    plant: &PlantConfig,
) -> Result<(), ConfigError> {
    if states.len() > MAX_STATES {
        return Err(invalid(
            "states".into(),
            format!("{} states", states.len()),
            &format!("at most {MAX_STATES} named states"),
        ));
    }
    for (name, s) in states {
        validate_name(name)?;
        if name == INITIAL {
            return Err(invalid(
                format!("states.{name}"),
                "a state named \"initial\"",
                "any other name: \"initial\" is the scenario's initial state (plant.xr0, plant.xm0, at rest)",
            ));
        }
        s.resolve(name, plant)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;

    #[test]
    fn a_state_resolves_from_a_tip_position_or_joint_angles() {
        let p = PlantConfig::default();
        let by_tip = NamedState {
            xr: Some(p.xr0),
            ..Default::default()
        };
        let x = by_tip.resolve("a", &p).unwrap();
        let q = inverse_elbow_negative(p.xr0, p.l1, p.l2).unwrap();
        assert_eq!(x, [q[0], q[1], 0.0, 0.0, p.xm0, 0.0]);
        let by_q = NamedState {
            q: Some(q),
            dq: Some([0.1, -0.2]),
            xm: Some(p.x0 + 0.01),
            dxm: Some(0.5),
            ..Default::default()
        };
        assert_eq!(
            by_q.resolve("b", &p).unwrap(),
            [q[0], q[1], 0.1, -0.2, p.x0 + 0.01, 0.5]
        );
    }

    #[test]
    fn bad_states_are_refused_naming_the_field() {
        let err = |toml: &str| {
            Scenario::from_toml_str(toml, "s.toml")
                .unwrap_err()
                .to_string()
        };
        let e = err("[states.contact]\nxm = 0.25\n");
        assert!(
            e.contains("states.contact") && e.contains("exactly one of q"),
            "{e}"
        );
        let e = err("[states.contact]\nq = [0.1, -0.5]\nxr = [0.2, 0.2]\n");
        assert!(e.contains("both q and xr"), "{e}");
        let e = err("[states.far]\nxr = [1.9, 0.0]\n");
        assert!(e.contains("states.far.xr") && e.contains("reaches"), "{e}");
        let e = err("[states.fast]\nxr = [0.2, 0.2]\ndq = [500.0, 0.0]\n");
        assert!(
            e.contains("states.fast.dq[0]") && e.contains("[-100, 100]"),
            "{e}"
        );
        let e = err("[states.initial]\nxr = [0.2, 0.2]\n");
        assert!(
            e.contains("states.initial") && e.contains("any other name"),
            "{e}"
        );
        let e = err("[states.\"a b\"]\nxr = [0.2, 0.2]\n");
        assert!(e.contains("[A-Za-z0-9_-]"), "{e}");
        let e = err("[states.deep]\nxr = [0.3, 0.2]\nxm = 0.25\n");
        assert!(e.contains("into the mass") && e.contains("10 mm"), "{e}");
        let e = err("[states.x]\nxr = [0.2, 0.2]\nvelocity = 1.0\n");
        assert!(e.contains("velocity"), "{e}");
    }

    #[test]
    fn named_states_round_trip_through_the_scenario_toml() {
        let s = Scenario::from_toml_str(
            "[states.contact]\ndescription = \"in contact\"\nxr = [0.2501, 0.2]\nxm = 0.25\n",
            "s.toml",
        )
        .unwrap();
        assert_eq!(s.states["contact"].description, "in contact");
        let back = Scenario::from_toml_str(&s.to_toml(), "back").unwrap();
        assert_eq!(back, s);
        assert!(Scenario::default().to_toml().find("states").is_none());
    }
}
