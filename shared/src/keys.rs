//! The one declaration of every scenario key's unit and allowed values.
//!
//! Validation ([`crate::config`], [`crate::states`], [`crate::faults::table`]) checks each
//! value against its key's [`Allowed`] here, and the scenario's JSON Schema
//! ([`crate::schema`]) and the configuration reference page are made from the same table,
//! so the three cannot disagree. A key whose allowed values depend on other keys says so in
//! words ([`Allowed::Rule`]) and is checked by its own code, which names the key from here.
//! A test checks that this table names every key of the configuration types, and nothing
//! else.

use crate::check::{ConfigError, check_pos, check_range, invalid};
use crate::constants::MOTOR_TORQUE_LIMIT_NM;

/// What a key allows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Allowed {
    /// A finite number in `[lo, hi]` (each element, for an array).
    Range(f64, f64),
    /// A finite number in `(0, hi]` (each element, for an array).
    Positive(f64),
    /// A finite number in `(0, hi[i]]` for element `i` of an array.
    PositiveEach(&'static [f64]),
    /// An integer in `[lo, hi]`.
    Int(u64, u64),
    /// An integer in `[lo, hi]`, described by the text.
    IntSaid(u64, u64, &'static str),
    /// Values described by the text: a choice, or a range that depends on other keys
    /// (checked by the key's own code). `min` is a fixed lower bound, where there is one.
    Rule {
        /// A lower bound that holds whatever the other keys are.
        min: Option<f64>,
        /// What is allowed, in words.
        text: &'static str,
    },
    /// Any value of the key's type (a seed, a count, a flag, free text).
    Any,
}

/// One scenario key: its dotted path, unit and allowed values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Key {
    /// Dotted path, e.g. `plant.ks`; `states.<name>.q` and `faults[].start` for the keys
    /// of each named state and each fault table.
    pub path: &'static str,
    /// Unit (`m`, `N·m`, `s`, ...), or "" for a dimensionless or non-numeric key.
    pub unit: &'static str,
    /// What it allows.
    pub allowed: Allowed,
    /// A further rule on the key, checked by its own code ("" for none).
    pub also: &'static str,
}

impl Key {
    const fn new(path: &'static str, unit: &'static str, allowed: Allowed) -> Self {
        Self {
            path,
            unit,
            allowed,
            also: "",
        }
    }

    const fn also(self, also: &'static str) -> Self {
        Self { also, ..self }
    }

    /// Checks a number against [`Key::allowed`] under the name `field` (the path, or the
    /// path with an index or a state's name).
    fn check_named(&self, field: &str, i: usize, v: f64) -> Result<(), ConfigError> {
        match self.allowed {
            Allowed::Range(lo, hi) => check_range(field, v, lo, hi),
            Allowed::Positive(hi) => check_pos(field, v, hi),
            Allowed::PositiveEach(hi) => check_pos(field, v, hi[i]),
            Allowed::Int(..) | Allowed::IntSaid(..) | Allowed::Rule { .. } | Allowed::Any => Ok(()),
        }
    }

    /// Checks a scalar number.
    pub fn check(&self, v: f64) -> Result<(), ConfigError> {
        self.check_named(self.path, 0, v)
    }

    /// Checks each element of an array, naming it `path[i]`.
    pub fn check_each(&self, v: &[f64]) -> Result<(), ConfigError> {
        for (i, x) in v.iter().enumerate() {
            self.check_at(i, *x)?;
        }
        Ok(())
    }

    /// Checks element `i` of an array, naming it `path[i]`.
    pub fn check_at(&self, i: usize, v: f64) -> Result<(), ConfigError> {
        self.check_named(&format!("{}[{i}]", self.path), i, v)
    }

    /// Checks each element of an array of a named state (`states.NAME.KEY[i]`).
    pub fn check_state_each(&self, name: &str, v: &[f64]) -> Result<(), ConfigError> {
        for (i, x) in v.iter().enumerate() {
            self.check_named(&format!("{}[{i}]", self.state_path(name)), i, *x)?;
        }
        Ok(())
    }

    /// Checks a scalar of a named state (`states.NAME.KEY`).
    pub fn check_state(&self, name: &str, v: f64) -> Result<(), ConfigError> {
        self.check_named(&self.state_path(name), 0, v)
    }

    /// The key's path in the state `name` (`states.<name>.xm` → `states.contact.xm`).
    pub fn state_path(&self, name: &str) -> String {
        self.path.replace("<name>", name)
    }

    /// The key's path under another table: `rt.plant.priority` → `rt.controller.priority`
    /// with `section` = `rt.controller` (the keys of a table used twice are declared
    /// under each).
    pub fn in_section(&self, section: &str) -> String {
        let leaf = self.path.rsplit('.').next().unwrap_or(self.path);
        format!("{section}.{leaf}")
    }

    /// Checks an integer against [`Allowed::Int`] or [`Allowed::IntSaid`].
    pub fn check_int(&self, v: u64) -> Result<(), ConfigError> {
        self.check_int_named(self.path, v)
    }

    /// [`Key::check_int`] under the name `field`.
    pub fn check_int_named(&self, field: &str, v: u64) -> Result<(), ConfigError> {
        let (lo, hi, text) = match self.allowed {
            Allowed::Int(lo, hi) => (lo, hi, None),
            Allowed::IntSaid(lo, hi, text) => (lo, hi, Some(text)),
            _ => return Ok(()),
        };
        if (lo..=hi).contains(&v) {
            return Ok(());
        }
        let allowed = match text {
            Some(t) => t.to_string(),
            None => format!("an integer in [{lo}, {hi}]"),
        };
        Err(invalid(field, v, &allowed))
    }

    /// What the key allows, in the words of the validation messages.
    pub fn allowed_text(&self) -> String {
        let mut s = match self.allowed {
            Allowed::Range(lo, hi) => format!("a finite number in [{lo}, {hi}]"),
            Allowed::Positive(hi) => format!("a finite number in (0, {hi}]"),
            Allowed::PositiveEach(hi) => {
                let each: Vec<String> = hi.iter().map(|h| format!("(0, {h}]")).collect();
                format!("finite numbers in {}", each.join(", "))
            }
            Allowed::Int(lo, hi) => format!("an integer in [{lo}, {hi}]"),
            Allowed::IntSaid(_, _, text) => text.to_string(),
            Allowed::Rule { text, .. } => text.to_string(),
            Allowed::Any => String::new(),
        };
        if !self.also.is_empty() {
            if !s.is_empty() {
                s.push_str("; ");
            }
            s.push_str(self.also);
        }
        s
    }
}

use Allowed::{Any, Int, IntSaid, Positive, PositiveEach, Range};

/// A [`Allowed::Rule`] without a fixed bound.
const fn rule(text: &'static str) -> Allowed {
    Allowed::Rule { min: None, text }
}

/// A [`Allowed::Rule`] with a fixed lower bound.
const fn rule_min(min: f64, text: &'static str) -> Allowed {
    Allowed::Rule {
        min: Some(min),
        text,
    }
}

const FLAG: Allowed = rule("true or false");
const CPU_INDEX: Allowed = IntSaid(0, 1023, "a CPU index below 1024");
const PRIORITY: Allowed = IntSaid(0, 99, "0 (SCHED_OTHER) or 1..=99 (SCHED_FIFO)");
const LENGTH: Allowed = Range(0.05, 2.0);
const POSITION: Allowed = Range(-2.0, 2.0);
const QUANTILES: &str = "quantiles [min, p50, p99, p99.9, max] in s, each at least the one before";
const TIME: Allowed = Range(0.0, 86_400.0);

macro_rules! keys {
    ($( $(#[doc = $doc:literal])* $name:ident = $key:expr; )*) => {
        $( $(#[doc = $doc])* pub const $name: Key = $key; )*
        /// Every key, in the order of the configuration types' fields.
        pub const ALL: &[Key] = &[$($name),*];
    };
}

keys! {
    /// `name`.
    NAME = Key::new("name", "", rule("1 to 64 characters from [A-Za-z0-9._-]"));
    /// `description`.
    DESCRIPTION = Key::new("description", "", Any);
    /// `mode`.
    MODE = Key::new("mode", "", rule("\"realtime\" or \"lockstep\""));
    /// `duration_s`.
    DURATION = Key::new("duration_s", "s", Range(0.001, 86_400.0));

    /// `timing.control_period_s`.
    CONTROL_PERIOD = Key::new("timing.control_period_s", "s", Range(50e-6, 0.1));
    /// `timing.substep_s`.
    SUBSTEP = Key::new("timing.substep_s", "s", Range(1e-6, 1e-3))
        .also("a divisor of timing.control_period_s (a whole number of substeps per period)");
    /// `timing.plant_period_s`.
    PLANT_PERIOD = Key::new("timing.plant_period_s", "s", Range(50e-6, 0.1));
    /// `timing.read_delay_s`.
    READ_DELAY = Key::new("timing.read_delay_s", "s",
        rule_min(0.0, "a finite number in [0, timing.control_period_s]"));
    /// `timing.compute_delay_s`.
    COMPUTE_DELAY = Key::new("timing.compute_delay_s", "s",
        rule_min(0.0, "a finite number in [0, timing.control_period_s]"))
        .also("< timing.control_period_s − timing.read_delay_s (the command must act within its period)");
    /// `timing.delay_model.seed`.
    DELAY_SEED = Key::new("timing.delay_model.seed", "", Any);
    /// `timing.delay_model.read_delay_s`.
    DELAY_READ = Key::new("timing.delay_model.read_delay_s", "s", Range(0.0, 1.0)).also(QUANTILES);
    /// `timing.delay_model.compute_delay_s`.
    DELAY_COMPUTE = Key::new("timing.delay_model.compute_delay_s", "s", Range(0.0, 1.0))
        .also(QUANTILES);

    /// `plant.l1`.
    PLANT_L1 = Key::new("plant.l1", "m", LENGTH);
    /// `plant.l2`.
    PLANT_L2 = Key::new("plant.l2", "m", LENGTH);
    /// `plant.m1`.
    PLANT_M1 = Key::new("plant.m1", "kg", Positive(1000.0));
    /// `plant.ms`.
    PLANT_MS = Key::new("plant.ms", "kg", Range(0.0, 1000.0));
    /// `plant.m2`.
    PLANT_M2 = Key::new("plant.m2", "kg", Positive(1000.0));
    /// `plant.m`.
    PLANT_M = Key::new("plant.m", "kg", Positive(1000.0));
    /// `plant.ks`.
    PLANT_KS = Key::new("plant.ks", "N/m", Range(0.0, 1e7));
    /// `plant.ki`.
    PLANT_KI = Key::new("plant.ki", "N/m", Positive(1e8));
    /// `plant.x0`.
    PLANT_X0 = Key::new("plant.x0", "m", POSITION);
    /// `plant.contact_damping`.
    CONTACT_DAMPING = Key::new("plant.contact_damping", "N·s/m", Range(0.0, 1e5));
    /// `plant.mass_damping`.
    MASS_DAMPING = Key::new("plant.mass_damping", "N·s/m", Range(0.0, 1e5));
    /// `plant.joint_friction`.
    JOINT_FRICTION = Key::new("plant.joint_friction", "N·m·s/rad", Range(0.0, 1e3));
    /// `plant.lossless`.
    LOSSLESS = Key::new("plant.lossless", "", FLAG);
    /// `plant.xr0`.
    PLANT_XR0 = Key::new("plant.xr0", "m", POSITION)
        .also("a point the arm reaches without being singular: |l1 − l2| + 1 mm < |xr0| < l1 + l2 − 1 mm");
    /// `plant.xm0`.
    PLANT_XM0 = Key::new("plant.xm0", "m", rule("a finite number in [plant.x0 − 0.05, plant.x0 + 0.1]"))
        .also("≥ plant.xr0[0] (the tip must start on the robot's side of the mass)");

    /// `devices.torque_limit_nm`.
    DEV_TORQUE_LIMIT = Key::new("devices.torque_limit_nm", "N·m", Positive(1000.0));
    /// `devices.amp_bandwidth_hz`.
    AMP_BANDWIDTH = Key::new("devices.amp_bandwidth_hz", "Hz", Range(0.0, 1e5));
    /// `devices.lvdt_noise_m`.
    LVDT_NOISE = Key::new("devices.lvdt_noise_m", "m", Range(0.0, 0.01));
    /// `devices.noise_seed`.
    NOISE_SEED = Key::new("devices.noise_seed", "", Any);
    /// `devices.watchdog_timeout_s`.
    WATCHDOG = Key::new("devices.watchdog_timeout_s", "s", Range(1e-3, 60.0));
    /// `devices.amp_delay_s`.
    AMP_DELAY = Key::new("devices.amp_delay_s", "s", Range(0.0, 0.01));

    /// `controller.law`.
    LAW = Key::new("controller.law", "", rule("\"adaptive\" or \"pd\""));
    /// `controller.gains.k1`.
    GAIN_K1 = Key::new("controller.gains.k1", "", Range(0.0, 100.0));
    /// `controller.gains.k2`.
    GAIN_K2 = Key::new("controller.gains.k2", "", Range(0.0, 100.0));
    /// `controller.gains.k3`.
    GAIN_K3 = Key::new("controller.gains.k3", "", Range(0.0, 1e5));
    /// `controller.gains.alpha1`.
    GAIN_ALPHA1 = Key::new("controller.gains.alpha1", "", Range(0.0, 1e4));
    /// `controller.gains.alpha2`.
    GAIN_ALPHA2 = Key::new("controller.gains.alpha2", "", Range(0.0, 1e4));
    /// `controller.gains.alpha3`.
    GAIN_ALPHA3 = Key::new("controller.gains.alpha3", "", Range(0.0, 1e4));
    /// `controller.gains.alpha`.
    GAIN_ALPHA = Key::new("controller.gains.alpha", "", Range(0.0, 1e4));
    /// `controller.gains.gamma`.
    GAIN_GAMMA = Key::new("controller.gains.gamma", "", Range(0.0, 1e6));
    /// `controller.gains.gamma_r`.
    GAIN_GAMMA_R = Key::new("controller.gains.gamma_r", "", Range(0.0, 1e15));
    /// `controller.pd.kp`.
    PD_KP = Key::new("controller.pd.kp", "N/m", Range(0.0, 1e9));
    /// `controller.pd.kd`.
    PD_KD = Key::new("controller.pd.kd", "N·s/m", Positive(1e5));
    /// `controller.xmd`.
    XMD = Key::new("controller.xmd", "m", POSITION);
    /// `controller.xrd2`.
    XRD2 = Key::new("controller.xrd2", "m", POSITION);
    /// `controller.x0`.
    CTRL_X0 = Key::new("controller.x0", "m", POSITION);
    /// `controller.l1`.
    CTRL_L1 = Key::new("controller.l1", "m", LENGTH);
    /// `controller.l2`.
    CTRL_L2 = Key::new("controller.l2", "m", LENGTH);
    /// `controller.theta_dk0`.
    THETA_DK0 = Key::new("controller.theta_dk0", "", rule("a finite number in controller.theta_dk_bounds"));
    /// `controller.theta_dk_bounds`.
    THETA_DK_BOUNDS = Key::new("controller.theta_dk_bounds", "", rule("[lo, hi] with lo < hi, finite"));
    /// `controller.theta_dk_layer`.
    THETA_DK_LAYER = Key::new("controller.theta_dk_layer", "",
        rule_min(0.0, "a finite number in [0, (hi − lo)/2] of controller.theta_dk_bounds"));
    /// `controller.theta_r0`.
    THETA_R0 = Key::new("controller.theta_r0", "",
        rule("each a finite number in [controller.theta_r_lo[i], controller.theta_r_hi[i]]"));
    /// `controller.theta_r_lo`.
    THETA_R_LO = Key::new("controller.theta_r_lo", "", rule("finite bounds with lo ≤ hi"));
    /// `controller.theta_r_hi`.
    THETA_R_HI = Key::new("controller.theta_r_hi", "", rule("finite bounds with lo ≤ hi"));
    /// `controller.ef0`.
    EF0 = Key::new("controller.ef0", "", Range(-10.0, 10.0));
    /// `controller.use_projection_derivative`.
    PROJECTION_DERIVATIVE = Key::new("controller.use_projection_derivative", "", FLAG);
    /// `controller.adapt`.
    ADAPT = Key::new("controller.adapt", "", FLAG);
    /// `controller.torque_limit_nm`.
    CTRL_TORQUE_LIMIT = Key::new("controller.torque_limit_nm", "N·m", PositiveEach(&MOTOR_TORQUE_LIMIT_NM));
    /// `controller.artificial_limit_nm`.
    ARTIFICIAL_LIMIT = Key::new("controller.artificial_limit_nm", "N·m", PositiveEach(&MOTOR_TORQUE_LIMIT_NM));
    /// `controller.safety.stale_cycles`.
    STALE_CYCLES = Key::new("controller.safety.stale_cycles", "cycles", Int(1, 1_000_000));
    /// `controller.safety.lockstep_timeout_s`.
    LOCKSTEP_TIMEOUT = Key::new("controller.safety.lockstep_timeout_s", "s", Range(0.01, 600.0));
    /// `controller.safety.max_joint_speed_rad_s`.
    MAX_JOINT_SPEED = Key::new("controller.safety.max_joint_speed_rad_s", "rad/s", Positive(1e4));
    /// `controller.safety.max_mass_speed_m_s`.
    MAX_MASS_SPEED = Key::new("controller.safety.max_mass_speed_m_s", "m/s", Positive(1e4));
    /// `controller.safety.min_abs_sin_q2`.
    MIN_ABS_SIN_Q2 = Key::new("controller.safety.min_abs_sin_q2", "", Range(0.0, 0.9));
    /// `controller.safety.lvdt_rail_max_cycles`.
    LVDT_RAIL_CYCLES = Key::new("controller.safety.lvdt_rail_max_cycles", "cycles", Int(0, 10_000_000));
    /// `controller.safety.overrun_policy`.
    OVERRUN_POLICY = Key::new("controller.safety.overrun_policy", "", rule("\"count\" or \"safe-stop\""));
    /// `controller.safety.max_overruns`.
    MAX_OVERRUNS = Key::new("controller.safety.max_overruns", "overruns", Any);
    /// `controller.safety.cross_check.enabled`.
    CROSS_CHECK_ENABLED = Key::new("controller.safety.cross_check.enabled", "", FLAG);
    /// `controller.safety.cross_check.mass_kg`.
    CROSS_CHECK_MASS = Key::new("controller.safety.cross_check.mass_kg", "kg", Range(1e-3, 1e3));
    /// `controller.safety.cross_check.spring_n_per_m`.
    CROSS_CHECK_SPRING = Key::new("controller.safety.cross_check.spring_n_per_m", "N/m", Range(0.0, 1e7));
    /// `controller.safety.cross_check.push_force_n`.
    CROSS_CHECK_PUSH = Key::new("controller.safety.cross_check.push_force_n", "N", Range(0.1, 1e5));
    /// `controller.safety.cross_check.max_gap_m`.
    CROSS_CHECK_GAP = Key::new("controller.safety.cross_check.max_gap_m", "m", Range(1e-6, 1.0));
    /// `controller.safety.cross_check.max_penetration_m`.
    CROSS_CHECK_PENETRATION = Key::new("controller.safety.cross_check.max_penetration_m", "m", Range(1e-6, 1.0));
    /// `controller.safety.cross_check.cycles`.
    CROSS_CHECK_CYCLES = Key::new("controller.safety.cross_check.cycles", "frames", Int(1, 100_000));

    /// `rt.plant.priority`.
    RT_PLANT_PRIORITY = Key::new("rt.plant.priority", "", PRIORITY);
    /// `rt.plant.cpu`.
    RT_PLANT_CPU = Key::new("rt.plant.cpu", "", CPU_INDEX);
    /// `rt.plant.lock_memory`.
    RT_PLANT_LOCK = Key::new("rt.plant.lock_memory", "", FLAG);
    /// `rt.plant.dma_latency`.
    RT_PLANT_DMA = Key::new("rt.plant.dma_latency", "", FLAG);
    /// `rt.controller.priority`.
    RT_CONTROLLER_PRIORITY = Key::new("rt.controller.priority", "", PRIORITY);
    /// `rt.controller.cpu`.
    RT_CONTROLLER_CPU = Key::new("rt.controller.cpu", "", CPU_INDEX);
    /// `rt.controller.lock_memory`.
    RT_CONTROLLER_LOCK = Key::new("rt.controller.lock_memory", "", FLAG);
    /// `rt.controller.dma_latency`.
    RT_CONTROLLER_DMA = Key::new("rt.controller.dma_latency", "", FLAG);

    /// `states.<name>.description`.
    STATE_DESCRIPTION = Key::new("states.<name>.description", "", Any);
    /// `states.<name>.q`.
    STATE_Q = Key::new("states.<name>.q", "rad", Range(-7.0, 7.0))
        .also("exactly one of q or xr");
    /// `states.<name>.xr`.
    STATE_XR = Key::new("states.<name>.xr", "m", POSITION)
        .also("a point the arm reaches without being singular: |l1 − l2| + 1 mm < |xr| < l1 + l2 − 1 mm");
    /// `states.<name>.dq`.
    STATE_DQ = Key::new("states.<name>.dq", "rad/s", Range(-100.0, 100.0));
    /// `states.<name>.xm`.
    STATE_XM = Key::new("states.<name>.xm", "m", rule("a finite number in [plant.x0 − 0.05, plant.x0 + 0.1]"))
        .also("the tip at most 10 mm into the mass (tip x − xm ≤ 0.01 m)");
    /// `states.<name>.dxm`.
    STATE_DXM = Key::new("states.<name>.dxm", "m/s", Range(-10.0, 10.0));

    /// `faults[].kind`.
    FAULT_KIND = Key::new("faults[].kind", "", rule("a fault kind of the catalogue"));
    /// `faults[].name`.
    FAULT_NAME = Key::new("faults[].name", "", rule("a string of 1 to 48 characters"));
    /// `faults[].start`.
    FAULT_START = Key::new("faults[].start", "s", rule_min(0.0,
        "a time in s in [0, 86400], \"first-contact\" or \"contact-force\" (process, CPU and network faults: a time only)"));
    /// `faults[].force_n`.
    FAULT_FORCE = Key::new("faults[].force_n", "N", Range(0.0, 1e6))
        .also("only with start = \"contact-force\"");
    /// `faults[].delay_s`.
    FAULT_DELAY = Key::new("faults[].delay_s", "s", TIME);
    /// `faults[].duration_s`.
    FAULT_DURATION = Key::new("faults[].duration_s", "s", TIME);
}

/// The key at `path` (as in [`Key::path`]), if declared.
pub fn find(path: &str) -> Option<&'static Key> {
    ALL.iter().find(|k| k.path == path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    /// Every leaf key of the configuration types' schema: a scalar, or an array of scalars.
    fn leaves(node: &Value, path: String, out: &mut Vec<String>) {
        let node = match node.get("anyOf").and_then(Value::as_array) {
            Some(b) => b
                .iter()
                .find(|b| b.get("type") != Some(&Value::from("null")))
                .unwrap_or(node),
            None => node,
        };
        let join = |p: &str, k: &str| {
            if p.is_empty() {
                k.to_string()
            } else {
                format!("{p}.{k}")
            }
        };
        if let Some(props) = node.get("properties").and_then(Value::as_object) {
            for (k, v) in props {
                let p = join(&path, k);
                if k == "faults" && path.is_empty() {
                    leaves(&v["items"], "faults[]".into(), out);
                } else {
                    leaves(v, p, out);
                }
            }
        } else if path == "states" {
            leaves(&node["additionalProperties"], "states.<name>".into(), out);
        } else {
            out.push(path);
        }
    }

    /// The table names every key of the configuration types (so the reference page and the
    /// schema miss none), and nothing they do not have.
    #[test]
    fn the_table_names_every_key_of_the_configuration_types_and_no_other() {
        let schema = crate::schema::types_schema();
        let mut found = Vec::new();
        leaves(&schema, String::new(), &mut found);
        // The fault tables' kind-specific parameters are the catalogue's, not keys here.
        let params: Vec<String> = crate::faults::PARAMS
            .iter()
            .map(|p| format!("faults[].{}", p.key))
            .collect();
        found.retain(|p| !params.contains(p));
        let declared: Vec<String> = ALL.iter().map(|k| k.path.to_string()).collect();
        let mut missing: Vec<&String> = found.iter().filter(|p| !declared.contains(p)).collect();
        missing.sort();
        let mut extra: Vec<&String> = declared.iter().filter(|p| !found.contains(p)).collect();
        extra.sort();
        assert!(
            missing.is_empty() && extra.is_empty(),
            "keys of the types not declared in keys.rs: {missing:?}; declared but not in the types: {extra:?}"
        );
        let mut unique = declared.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), declared.len(), "a key declared twice");
    }

    /// Validation names the key, and its message is the declaration's allowed text.
    #[test]
    fn validation_reports_the_declared_range() {
        let e = crate::Scenario::from_toml_str("[controller.gains]\nk2 = -3\n", "t")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            format!(
                "invalid value for `controller.gains.k2`: -3; allowed: {}",
                GAIN_K2.allowed_text()
            )
        );
        let e =
            crate::Scenario::from_toml_str("[controller]\ntorque_limit_nm = [240.0, 25.0]\n", "t")
                .unwrap_err()
                .to_string();
        assert_eq!(
            e,
            "invalid value for `controller.torque_limit_nm[1]`: 25; allowed: a finite number in (0, 20]"
        );
        let e = crate::Scenario::from_toml_str("[rt.controller]\npriority = 120\n", "t")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "invalid value for `rt.controller.priority`: 120; allowed: 0 (SCHED_OTHER) or 1..=99 (SCHED_FIFO)"
        );
        let e = crate::Scenario::from_toml_str("[controller.safety]\nstale_cycles = 0\n", "t")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "invalid value for `controller.safety.stale_cycles`: 0; allowed: an integer in [1, 1000000]"
        );
    }
}
