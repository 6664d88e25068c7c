//! Loading the Fetch pick-and-place scene and computing its post-setup initial state.
//!
//! The expensive part (XML and mesh parsing, and the gymnasium setup that settles the arm)
//! happens once per [`Scene`]; every environment then shares the model through an `Arc` and
//! owns only its `MjData`, so one environment per thread is cheap.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::error::SimError;

/// The object on the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Object {
    /// The upstream 5 cm cube.
    Cube,
    /// A 12 × 5 × 5 cm bar: it fits between the open fingers (10 cm) only across its short
    /// side, so the gripper must be turned to the bar's yaw before it can close.
    Bar,
}

impl Object {
    pub const ALL: [Object; 2] = [Object::Cube, Object::Bar];

    /// Half-extents of the object's box geom, metres.
    pub fn half_size(self) -> [f64; 3] {
        match self {
            Object::Cube => [0.025, 0.025, 0.025],
            Object::Bar => [0.06, 0.025, 0.025],
        }
    }

    /// Rotational symmetry about the vertical axis: a grasp at yaw θ equals one at θ + period.
    pub fn yaw_period(self) -> f64 {
        match self {
            Object::Cube => std::f64::consts::FRAC_PI_2,
            Object::Bar => std::f64::consts::PI,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Object::Cube => "cube",
            Object::Bar => "bar",
        }
    }
}

impl std::str::FromStr for Object {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        let known = Object::ALL.into_iter().find(|o| o.name() == s);
        known.ok_or_else(|| SimError::UnknownObject(s.to_string()))
    }
}

/// gymnasium-robotics FetchPickAndPlace's `initial_qpos`.
const INITIAL_QPOS: [(&str, &[f64]); 4] = [
    ("robot0:slide0", &[0.405]),
    ("robot0:slide1", &[0.48]),
    ("robot0:slide2", &[0.0]),
    ("object0:joint", &[1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0]),
];
/// Offset of the setup's mocap target from the grip site (gripper_extra_height = 0.2).
const SETUP_GRIPPER_OFFSET: [f64; 3] = [-0.498, 0.005, -0.431 + 0.2];
/// The fixed gripper orientation of the Fetch tasks (w, x, y, z), not normalised.
pub const GRIPPER_QUAT: [f64; 4] = [1.0, 0.0, 1.0, 0.0];
/// MuJoCo substeps per control step.
pub const N_SUBSTEPS: usize = 20;

/// Indices into the model that the environment needs every step.
#[derive(Clone, Debug)]
pub struct Ids {
    pub grip_site: usize,
    pub object_site: usize,
    pub gripper_body: usize,
    pub mocap: usize,
    pub object_qpos: usize,
    /// First velocity address of the block's free joint.
    pub object_dof: usize,
    /// (qpos address, qvel address) of the right then the left finger joint.
    pub fingers: [(usize, usize); 2],
    /// For each actuator, the qpos address of the joint it drives.
    pub actuator_qpos: Vec<usize>,
}

/// State after gymnasium's `_env_setup`, restored by every reset.
#[derive(Clone, Debug)]
pub struct InitialState {
    pub time: f64,
    pub qpos: Vec<f64>,
    pub qvel: Vec<f64>,
    pub gripper_xpos: [f64; 3],
    /// Height of the object's centre resting on the table (goals on the table use it).
    pub height_offset: f64,
}

/// A loaded, set-up scene shared by any number of environments.
#[derive(Clone)]
pub struct Scene {
    pub(crate) model: Arc<MjModel>,
    pub(crate) ids: Ids,
    pub(crate) initial: InitialState,
    pub(crate) object: Object,
}

impl std::fmt::Debug for Scene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scene")
            .field("object", &self.object)
            .finish()
    }
}

/// Directory holding the provisioned Fetch model (`fetch/`, `stls/`, `textures/`).
///
/// `SUBSUME_ASSETS_DIR` at run time wins; otherwise the path cargo configured at build time.
pub fn assets_dir() -> Result<PathBuf, SimError> {
    let dir = std::env::var_os("SUBSUME_ASSETS_DIR")
        .map(PathBuf::from)
        .or_else(|| option_env!("SUBSUME_ASSETS_DIR").map(PathBuf::from))
        .ok_or(SimError::AssetsMissing(PathBuf::from(
            "<unset SUBSUME_ASSETS_DIR>",
        )))?;
    if dir.join("fetch").join("pick_and_place.xml").is_file() {
        Ok(dir)
    } else {
        Err(SimError::AssetsMissing(dir))
    }
}

impl Scene {
    /// Loads the scene for `object` from the provisioned assets and runs the gymnasium setup.
    ///
    /// # Errors
    /// [`SimError::AssetsMissing`] when `cargo xtask setup` has not run, [`SimError::Model`]
    /// when MuJoCo rejects the model.
    pub fn load(object: Object) -> Result<Scene, SimError> {
        let assets = assets_dir()?;
        let model = match object {
            Object::Cube => MjModel::from_xml(assets.join("fetch").join("pick_and_place.xml")),
            Object::Bar => MjModel::from_xml_string(&derived_scene_xml(&assets, object)?),
        }
        .map_err(|e| SimError::Model(e.to_string()))?;
        Self::from_model(model, object)
    }

    fn from_model(mut model: MjModel, object: Object) -> Result<Scene, SimError> {
        reset_mocap_welds(&mut model);
        let ids = Ids::find(&model)?;
        let model = Arc::new(model);
        let mut data =
            MjData::try_new(model.clone()).map_err(|e| SimError::Model(e.to_string()))?;
        for (name, values) in INITIAL_QPOS {
            let adr = joint_qpos_adr(&model, name)?;
            data.qpos_mut()[adr..adr + values.len()].copy_from_slice(values);
        }
        data.forward();
        data.forward();
        let grip = data.site_xpos()[ids.grip_site];
        data.mocap_pos_mut()[ids.mocap] =
            std::array::from_fn(|k| SETUP_GRIPPER_OFFSET[k] + grip[k]);
        data.mocap_quat_mut()[ids.mocap] = GRIPPER_QUAT;
        for _ in 0..10 * N_SUBSTEPS {
            data.step();
        }
        let initial = InitialState {
            time: data.time(),
            qpos: data.qpos().to_vec(),
            qvel: data.qvel().to_vec(),
            gripper_xpos: data.site_xpos()[ids.grip_site],
            height_offset: data.site_xpos()[ids.object_site][2],
        };
        Ok(Scene {
            model,
            ids,
            initial,
            object,
        })
    }

    pub fn object(&self) -> Object {
        self.object
    }

    /// The post-setup state every reset restores.
    pub fn initial(&self) -> &InitialState {
        &self.initial
    }

    pub fn model(&self) -> &MjModel {
        &self.model
    }
}

/// The pick-and-place scene with `object`'s geom resized, built from the upstream XML text
/// with absolute asset paths; the upstream files are not modified.
fn derived_scene_xml(assets: &Path, object: Object) -> Result<String, SimError> {
    let fetch = assets.join("fetch");
    let xml_path = fetch.join("pick_and_place.xml");
    let xml = std::fs::read_to_string(&xml_path)
        .map_err(|e| SimError::Model(format!("{}: {e}", xml_path.display())))?;
    let abs = |p: PathBuf| p.to_string_lossy().into_owned();
    let [hx, hy, hz] = object.half_size();
    let replacements = [
        (
            r#"meshdir="../stls/fetch" texturedir="../textures""#.to_string(),
            format!(
                r#"meshdir="{}" texturedir="{}""#,
                abs(assets.join("stls").join("fetch")),
                abs(assets.join("textures"))
            ),
        ),
        (
            r#"<include file="shared.xml">"#.to_string(),
            format!(r#"<include file="{}">"#, abs(fetch.join("shared.xml"))),
        ),
        (
            r#"<include file="robot.xml">"#.to_string(),
            format!(r#"<include file="{}">"#, abs(fetch.join("robot.xml"))),
        ),
        (
            r#"<geom size="0.025 0.025 0.025" type="box" condim="3" name="object0""#.to_string(),
            format!(r#"<geom size="{hx} {hy} {hz}" type="box" condim="3" name="object0""#),
        ),
    ];
    let mut derived = xml;
    for (from, to) in replacements {
        if !derived.contains(&from) {
            return Err(SimError::Model(format!(
                "{} does not contain `{from}`; is it the gymnasium-robotics 1.4.2 file?",
                xml_path.display()
            )));
        }
        derived = derived.replacen(&from, &to, 1);
    }
    Ok(derived)
}

/// gymnasium's `reset_mocap_welds`: weld data[0..7] = (0, 0, 0, 0, 0, 0, 1).
fn reset_mocap_welds(model: &mut MjModel) {
    if model.nmocap() == 0 {
        return;
    }
    let welds: Vec<usize> = model
        .eq_type()
        .iter()
        .enumerate()
        .filter(|(_, t)| **t == MjtEq::mjEQ_WELD)
        .map(|(i, _)| i)
        .collect();
    // SAFETY: eq_data's mutable accessor is unsafe because MuJoCo reads some equality data as
    // indices; weld data are only anchor, relative pose and torque scale (plain numbers), and
    // no MjData exists yet that could observe the change mid-step.
    let eq_data = unsafe { model.eq_data_mut() };
    for i in welds {
        eq_data[i][..7].copy_from_slice(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }
}

fn joint_dof_adr(model: &MjModel, name: &str) -> Result<usize, SimError> {
    let id = model
        .name_to_id(MjtObjBase::mjOBJ_JOINT, name)
        .ok_or_else(|| SimError::Model(format!("joint `{name}` not found")))?;
    usize::try_from(model.jnt_dofadr()[id])
        .map_err(|_| SimError::Model(format!("joint `{name}` has no velocity")))
}

fn joint_qpos_adr(model: &MjModel, name: &str) -> Result<usize, SimError> {
    let id = model
        .name_to_id(MjtObjBase::mjOBJ_JOINT, name)
        .ok_or_else(|| SimError::Model(format!("joint `{name}` not found")))?;
    Ok(model.jnt_qposadr()[id] as usize)
}

impl Ids {
    fn find(model: &MjModel) -> Result<Ids, SimError> {
        let id = |kind: MjtObjBase, name: &str| {
            model
                .name_to_id(kind, name)
                .ok_or_else(|| SimError::Model(format!("`{name}` not found in the model")))
        };
        let mocap_body = id(MjtObjBase::mjOBJ_BODY, "robot0:mocap")?;
        let mocap = usize::try_from(model.body_mocapid()[mocap_body])
            .map_err(|_| SimError::Model("robot0:mocap is not a mocap body".into()))?;
        let finger = |name: &str| -> Result<(usize, usize), SimError> {
            let j = id(MjtObjBase::mjOBJ_JOINT, name)?;
            Ok((
                model.jnt_qposadr()[j] as usize,
                model.jnt_dofadr()[j] as usize,
            ))
        };
        let actuator_qpos = model
            .actuator_trnid()
            .iter()
            .map(|trn| model.jnt_qposadr()[trn[0] as usize] as usize)
            .collect();
        Ok(Ids {
            grip_site: id(MjtObjBase::mjOBJ_SITE, "robot0:grip")?,
            object_site: id(MjtObjBase::mjOBJ_SITE, "object0")?,
            gripper_body: id(MjtObjBase::mjOBJ_BODY, "robot0:gripper_link")?,
            mocap,
            object_qpos: joint_qpos_adr(model, "object0:joint")?,
            object_dof: joint_dof_adr(model, "object0:joint")?,
            fingers: [
                finger("robot0:r_gripper_finger_joint")?,
                finger("robot0:l_gripper_finger_joint")?,
            ],
            actuator_qpos,
        })
    }
}
