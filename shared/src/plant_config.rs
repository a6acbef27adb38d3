//! The physical plant's configuration (`[plant]` of a scenario, docs/model.md §1, §4):
//! below the scenario ([`crate::config`]) and its named states ([`crate::states`]), which
//! both read it.

use crate::check::ConfigError;
use crate::check::{check_range, invalid};
use crate::constants::*;
use crate::keys;
use serde::{Deserialize, Serialize};

/// The physical plant (docs/model.md §1, §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Link 1 length, m.
    pub l1: f64,
    /// Link 2 length, m.
    pub l2: f64,
    /// Link 1 mass, kg.
    pub m1: f64,
    /// Elbow motor mass, kg.
    pub ms: f64,
    /// Link 2 mass, kg.
    pub m2: f64,
    /// Mass of the mass–spring system, kg.
    pub m: f64,
    /// Spring stiffness, N/m.
    pub ks: f64,
    /// Contact stiffness KI, N/m.
    pub ki: f64,
    /// Spring rest position, m.
    pub x0: f64,
    /// Contact damping cI, N·s/m (not in the paper).
    pub contact_damping: f64,
    /// Mass damping cs, N·s/m (not in the paper).
    pub mass_damping: f64,
    /// Joint viscous friction fv, N·m·s/rad.
    pub joint_friction: [f64; 2],
    /// The paper's exact loss-free model: ignore all three dissipation terms.
    pub lossless: bool,
    /// Initial tip position, m (inverse kinematics with q2 < 0 gives q(0)).
    pub xr0: [f64; 2],
    /// Initial mass position, m.
    pub xm0: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            l1: L1_M,
            l2: L2_M,
            m1: M1_KG,
            ms: MS_KG,
            m2: M2_KG,
            m: M_KG,
            ks: KS_N_PER_M,
            ki: KI_N_PER_M,
            x0: X0_M,
            contact_damping: CI_BENCH,
            mass_damping: CS_BENCH,
            joint_friction: [0.0, 0.0],
            lossless: false,
            xr0: XR0_M,
            xm0: X0_M,
        }
    }
}

impl PlantConfig {
    /// Contact damping in force (0 when `lossless`).
    pub fn effective_contact_damping(&self) -> f64 {
        if self.lossless {
            0.0
        } else {
            self.contact_damping
        }
    }
    /// Mass damping in force (0 when `lossless`).
    pub fn effective_mass_damping(&self) -> f64 {
        if self.lossless {
            0.0
        } else {
            self.mass_damping
        }
    }
    /// Joint friction in force (0 when `lossless`).
    pub fn effective_joint_friction(&self) -> [f64; 2] {
        if self.lossless {
            [0.0, 0.0]
        } else {
            self.joint_friction
        }
    }
    /// The true θr of this plant, in the column order of docs/model.md §2.8.
    pub fn theta_r_true(&self) -> [f64; 10] {
        let (ki, ks, m) = (self.ki, self.ks, self.m);
        [
            ki * self.m1 / m,
            ks * self.m1 / m,
            self.m1,
            ki * self.ms / m,
            ks * self.ms / m,
            self.ms,
            ki * self.m2 / m,
            ks * self.m2 / m,
            self.m2,
            ki,
        ]
    }
    /// The true θdk = ks/KI of this plant.
    pub fn theta_dk_true(&self) -> f64 {
        self.ks / self.ki
    }
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        keys::PLANT_L1.check(self.l1)?;
        keys::PLANT_L2.check(self.l2)?;
        keys::PLANT_M1.check(self.m1)?;
        keys::PLANT_MS.check(self.ms)?;
        keys::PLANT_M2.check(self.m2)?;
        keys::PLANT_M.check(self.m)?;
        keys::PLANT_KS.check(self.ks)?;
        keys::PLANT_KI.check(self.ki)?;
        keys::PLANT_X0.check(self.x0)?;
        keys::CONTACT_DAMPING.check(self.contact_damping)?;
        keys::MASS_DAMPING.check(self.mass_damping)?;
        keys::JOINT_FRICTION.check_each(&self.joint_friction)?;
        keys::PLANT_XR0.check_each(&self.xr0)?;
        let r = (self.xr0[0].powi(2) + self.xr0[1].powi(2)).sqrt();
        let (lo, hi) = ((self.l1 - self.l2).abs(), self.l1 + self.l2);
        if !(r > lo + 1e-3 && r < hi - 1e-3) {
            return Err(invalid(
                keys::PLANT_XR0.path,
                format!("{:?} (|xr0| = {r:.4} m)", self.xr0),
                &format!(
                    "a point the arm reaches without being singular: {lo:.3} m < |xr0| < {hi:.3} m"
                ),
            ));
        }
        check_range(
            keys::PLANT_XM0.path,
            self.xm0,
            self.x0 - 0.05,
            self.x0 + 0.1,
        )?;
        if self.xm0 < self.xr0[0] {
            return Err(invalid(
                keys::PLANT_XM0.path,
                self.xm0,
                &format!(
                    "≥ plant.xr0[0] = {} (the tip must start on the robot's side of the mass)",
                    self.xr0[0]
                ),
            ));
        }
        Ok(())
    }
}
