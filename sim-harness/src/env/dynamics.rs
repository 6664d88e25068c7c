//! What condition profiles change in an environment: the block's mass and the table's
//! friction (on a private copy of the model), the episode length, and knocks that move the
//! block. A child of `env`, so it reaches the environment's state directly.

use std::sync::Arc;

use mujoco_rs::prelude::*;

use super::FetchEnv;
use crate::conditions::Dynamics;
use crate::error::SimError;

impl FetchEnv {
    /// Sets the episode length (control steps before truncation), for tasks that need
    /// room to recover, such as a knock. Takes effect at once.
    pub fn set_episode_steps(&mut self, steps: usize) {
        self.max_steps = steps.max(1);
    }

    pub fn episode_steps(&self) -> usize {
        self.max_steps
    }

    /// The dynamics factors in force.
    pub fn dynamics(&self) -> Dynamics {
        self.dynamics
    }

    /// Scales the block's mass (and inertia) and the block-on-table sliding friction of
    /// this environment's model; call before a reset. The shared scene is untouched: the
    /// first non-nominal call gives this environment a private copy of the model.
    ///
    /// Contact friction in MuJoCo is the larger of the two geoms' coefficients, so both the
    /// table's and the block's are scaled (the fingers' coefficient of 1 still wins against
    /// a lighter block, so grasping friction is unchanged below nominal).
    ///
    /// # Errors
    /// [`SimError::Model`] when the model lacks the block or table, or a factor is not a
    /// positive finite number.
    pub fn set_dynamics(&mut self, dynamics: &Dynamics) -> Result<(), SimError> {
        if *dynamics == self.dynamics {
            return Ok(());
        }
        for (name, k) in [
            ("object mass", dynamics.object_mass),
            ("table friction", dynamics.table_friction),
        ] {
            if !(k.is_finite() && k > 0.0) {
                return Err(SimError::Model(format!(
                    "{name} factor {k} is not positive"
                )));
            }
        }
        let base = self.scene.model.clone();
        let swap_err = |e: MjDataError| SimError::Model(e.to_string());
        let mut own = self.data.try_swap_model(base.clone()).map_err(swap_err)?;
        self.dynamics = Dynamics::NOMINAL;
        if *dynamics == Dynamics::NOMINAL {
            return Ok(());
        }
        if Arc::get_mut(&mut own).is_none() {
            own = Arc::new(MjModel::clone(&base));
        }
        let model = Arc::get_mut(&mut own)
            .ok_or_else(|| SimError::Model("the private model copy is shared".into()))?;
        scale_dynamics(model, &base, dynamics)?;
        self.data.try_swap_model(own).map_err(swap_err)?;
        self.dynamics = *dynamics;
        Ok(())
    }

    /// The block's mass in the model in force, kg.
    pub fn object_mass(&self) -> f64 {
        let model = self.data.model();
        model
            .name_to_id(MjtObjBase::mjOBJ_BODY, "object0")
            .map_or(f64::NAN, |b| model.body_mass()[b])
    }

    /// The sliding friction coefficient of the block on the table in the model in force
    /// (MuJoCo takes the larger of the two geoms').
    pub fn block_table_friction(&self) -> f64 {
        let model = self.data.model();
        let friction = model.geom_friction();
        let object = model.name_to_id(MjtObjBase::mjOBJ_GEOM, "object0");
        let table = model.name_to_id(MjtObjBase::mjOBJ_BODY, "table0");
        match (object, table) {
            (Some(o), Some(t)) => {
                let first = usize::try_from(model.body_geomadr()[t]).unwrap_or(usize::MAX);
                friction
                    .get(first)
                    .map_or(f64::NAN, |g| g[0].max(friction[o][0]))
            }
            _ => f64::NAN,
        }
    }

    /// Moves the block to `xy` on the table with yaw `yaw`, at rest: the knock a real
    /// block gets when it is bumped out of the gripper.
    pub fn knock_object(&mut self, xy: [f64; 2], yaw: f64) {
        let adr = self.scene.ids.object_qpos;
        let z = self.scene.initial.height_offset;
        let half = yaw / 2.0;
        self.data.qpos_mut()[adr..adr + 7].copy_from_slice(&[
            xy[0],
            xy[1],
            z,
            half.cos(),
            0.0,
            0.0,
            half.sin(),
        ]);
        let dof = self.scene.ids.object_dof;
        self.data.qvel_mut()[dof..dof + 6].fill(0.0);
        self.data.forward();
    }

    /// The initial position of the grip site (the centre of the object and goal ranges).
    pub fn gripper_home(&self) -> [f64; 3] {
        self.scene.initial.gripper_xpos
    }

    /// Height of the block's centre when it rests on the table.
    pub fn table_height(&self) -> f64 {
        self.scene.initial.height_offset
    }
}

/// Writes `dynamics` into `model`, relative to `base` (the model as loaded).
fn scale_dynamics(
    model: &mut MjModel,
    base: &MjModel,
    dynamics: &Dynamics,
) -> Result<(), SimError> {
    let id = |kind, name: &str| {
        model
            .name_to_id(kind, name)
            .ok_or_else(|| SimError::Model(format!("`{name}` not found")))
    };
    let object = id(MjtObjBase::mjOBJ_BODY, "object0")?;
    let table = id(MjtObjBase::mjOBJ_BODY, "table0")?;
    let object_geom = id(MjtObjBase::mjOBJ_GEOM, "object0")?;
    let delta = base.body_mass()[object] * (dynamics.object_mass - 1.0);
    model.body_mass_mut()[object] = base.body_mass()[object] * dynamics.object_mass;
    model.body_inertia_mut()[object] =
        base.body_inertia()[object].map(|i| i * dynamics.object_mass);
    // The block hangs off the world body: both subtrees gain the same mass.
    for body in [object, 0] {
        model.body_subtreemass_mut()[body] = base.body_subtreemass()[body] + delta;
    }
    let start = usize::try_from(base.body_geomadr()[table]).unwrap_or(usize::MAX);
    let count = usize::try_from(base.body_geomnum()[table]).unwrap_or(0);
    let table_geoms =
        (start..start.saturating_add(count)).filter(|&g| g < base.geom_friction().len());
    for geom in table_geoms.chain([object_geom]) {
        model.geom_friction_mut()[geom][0] =
            base.geom_friction()[geom][0] * dynamics.table_friction;
    }
    Ok(())
}
