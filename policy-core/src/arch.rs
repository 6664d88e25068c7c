//! The network, defined once: dimensions, behaviours, heads and the tensor table.
//!
//! Export, the trainer and the blob decoder all read these items, so a shape changes in one
//! place. Tensor names follow PyTorch `state_dict` conventions, so a checkpoint loads into
//! this module tree without renaming:
//!
//! ```text
//! normalizer: buffers mean [28], std [28]      (clip lives in the checkpoint metadata)
//! features:   nn.Sequential(Linear(28,128), ELU, Linear(128,128), ELU)  -> features.0 / features.2
//! heads:      nn.ModuleDict{approach, grasp, retract, end_to_end}, each
//!             {mean: Linear(128,5), log_std: Linear(128,5)}
//! arbiter:    {lstm: LSTMCell(128,32), actor: Linear(32,3), critic: Linear(32,1)}
//! ```

/// Length of the policy input: observation (25) ++ desired goal (3).
pub const OBS_DIM: usize = 28;
/// Width of both feature-extractor layers.
pub const FEATURE_DIM: usize = 128;
/// Action components: dx, dy, dz, dyaw, gripper.
pub const ACTION_DIM: usize = 5;
/// LSTM hidden units of the arbiter.
pub const LSTM_HIDDEN: usize = 32;
/// Rows of the LSTM input/recurrent matrices: gates i, f, g, o stacked (PyTorch order).
pub const LSTM_GATES: usize = 4 * LSTM_HIDDEN;
/// Behaviours the arbiter chooses between.
pub const N_BEHAVIOURS: usize = 3;
/// Lower clamp of a head's log-std, applied before `exp`, so `std ≥ e⁻⁵`.
pub const LOG_STD_MIN: f32 = -5.0;
/// Upper clamp of a head's log-std, so exploration noise stays bounded (`std ≤ e²`).
pub const LOG_STD_MAX: f32 = 2.0;
/// Index of the gripper command in an action.
pub const GRIPPER: usize = 4;

/// A reactive behaviour; its index is the arbiter's actor output row.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Behaviour {
    /// Move the open gripper above the object, aligned in yaw.
    Approach = 0,
    /// Descend, close the gripper.
    Grasp = 1,
    /// Lift and carry the object to the goal.
    Retract = 2,
}

impl Behaviour {
    /// All behaviours in actor-row order.
    pub const ALL: [Behaviour; N_BEHAVIOURS] =
        [Behaviour::Approach, Behaviour::Grasp, Behaviour::Retract];

    /// Row of this behaviour in the actor output and the probability vector.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The behaviour at actor row `i`, `None` when out of range.
    pub const fn from_index(i: usize) -> Option<Behaviour> {
        match i {
            0 => Some(Behaviour::Approach),
            1 => Some(Behaviour::Grasp),
            2 => Some(Behaviour::Retract),
            _ => None,
        }
    }

    /// The head that acts for this behaviour.
    pub const fn head(self) -> Head {
        match self {
            Behaviour::Approach => Head::Approach,
            Behaviour::Grasp => Head::Grasp,
            Behaviour::Retract => Head::Retract,
        }
    }

    /// Name used in tensor names and logs (`approach`, `grasp`, `retract`).
    pub const fn name(self) -> &'static str {
        self.head().name()
    }
}

/// A Gaussian action head (mean and log-std over the 128 features).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Head {
    /// Behaviour head for [`Behaviour::Approach`].
    Approach = 0,
    /// Behaviour head for [`Behaviour::Grasp`].
    Grasp = 1,
    /// Behaviour head for [`Behaviour::Retract`].
    Retract = 2,
    /// The monolithic baseline head, trained without behaviours.
    EndToEnd = 3,
}

impl Head {
    /// Number of heads defined by the architecture.
    pub const COUNT: usize = 4;
    /// All heads in tensor-table order.
    pub const ALL: [Head; Head::COUNT] =
        [Head::Approach, Head::Grasp, Head::Retract, Head::EndToEnd];

    /// Position in [`Head::ALL`].
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Name used in tensor names: `heads.<name>.mean.weight`.
    pub const fn name(self) -> &'static str {
        match self {
            Head::Approach => "approach",
            Head::Grasp => "grasp",
            Head::Retract => "retract",
            Head::EndToEnd => "end_to_end",
        }
    }

    /// Parses a name produced by [`Head::name`].
    pub fn from_name(name: &str) -> Option<Head> {
        Head::ALL.into_iter().find(|h| h.name() == name)
    }

    /// The behaviour this head serves; `None` for the end-to-end head.
    pub const fn behaviour(self) -> Option<Behaviour> {
        match self {
            Head::Approach => Some(Behaviour::Approach),
            Head::Grasp => Some(Behaviour::Grasp),
            Head::Retract => Some(Behaviour::Retract),
            Head::EndToEnd => None,
        }
    }
}

/// Which parts of the network a checkpoint or blob carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum ModelKind {
    /// Features, the three behaviour heads and the LSTM arbiter: what a robot runs.
    Deployed,
    /// Features and the end-to-end head (the baseline; no arbiter).
    EndToEnd,
    /// Features and the three behaviour heads, before the arbiter is trained; `step`
    /// runs the behaviour held in the state.
    Behaviours,
}

impl ModelKind {
    /// All kinds, in wire-discriminant order.
    pub const ALL: [ModelKind; 3] = [
        ModelKind::Deployed,
        ModelKind::EndToEnd,
        ModelKind::Behaviours,
    ];

    /// Whether tensors of `part` belong to this kind.
    pub const fn has(self, part: Part) -> bool {
        match part {
            Part::Normalizer | Part::Features => true,
            Part::Head(Head::EndToEnd) => matches!(self, ModelKind::EndToEnd),
            Part::Head(_) => !matches!(self, ModelKind::EndToEnd),
            Part::Arbiter => matches!(self, ModelKind::Deployed),
        }
    }

    /// Whether `head` is present in this kind.
    pub const fn has_head(self, head: Head) -> bool {
        self.has(Part::Head(head))
    }

    /// Lower-case name used by the CLI and metadata (`deployed`, `end_to_end`, `behaviours`).
    pub const fn name(self) -> &'static str {
        match self {
            ModelKind::Deployed => "deployed",
            ModelKind::EndToEnd => "end_to_end",
            ModelKind::Behaviours => "behaviours",
        }
    }

    /// Parses a name produced by [`ModelKind::name`].
    pub fn from_name(name: &str) -> Option<ModelKind> {
        ModelKind::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// The network part a tensor belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Part {
    /// Observation normaliser buffers.
    Normalizer,
    /// The shared feature extractor.
    Features,
    /// One action head.
    Head(Head),
    /// LSTM cell, actor and critic.
    Arbiter,
}

/// What a tensor is, which decides how int8 blobs store it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    /// A `[out, in]` matrix: int8 with one f32 scale per output row in int8 blobs, stored
    /// under `scale_name`.
    Weight {
        /// Name of the per-row scale tensor in int8 blobs (`<layer>.weight_scale`).
        scale_name: &'static str,
    },
    /// A bias vector: always f32.
    Bias,
    /// A normaliser buffer: always f32.
    Buffer,
}

/// One tensor of the architecture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    /// PyTorch `state_dict` key.
    pub name: &'static str,
    /// PyTorch shape: `[out, in]` for weights, `[len]` for vectors.
    pub shape: &'static [usize],
    /// Which part of the network it belongs to.
    pub part: Part,
    /// How int8 blobs store it.
    pub role: Role,
}

impl TensorSpec {
    /// Number of elements.
    pub const fn numel(&self) -> usize {
        let mut n = 1;
        let mut rest = self.shape;
        while let [first, tail @ ..] = rest {
            n *= *first;
            rest = tail;
        }
        n
    }

    /// Rows (output channels) of a weight, or the length of a vector.
    pub const fn rows(&self) -> usize {
        match self.shape.first() {
            Some(r) => *r,
            None => 0,
        }
    }
}

macro_rules! weight {
    ($name:literal, $rows:expr, $cols:expr, $part:expr) => {
        TensorSpec {
            name: concat!($name, ".weight"),
            shape: &[$rows, $cols],
            part: $part,
            role: Role::Weight {
                scale_name: concat!($name, ".weight_scale"),
            },
        }
    };
}

macro_rules! vector {
    ($name:expr, $len:expr, $part:expr, $role:expr) => {
        TensorSpec {
            name: $name,
            shape: &[$len],
            part: $part,
            role: $role,
        }
    };
}

macro_rules! head {
    ($h:literal, $head:expr) => {
        [
            TensorSpec {
                name: concat!("heads.", $h, ".mean.weight"),
                shape: &[ACTION_DIM, FEATURE_DIM],
                part: Part::Head($head),
                role: Role::Weight {
                    scale_name: concat!("heads.", $h, ".mean.weight_scale"),
                },
            },
            vector!(
                concat!("heads.", $h, ".mean.bias"),
                ACTION_DIM,
                Part::Head($head),
                Role::Bias
            ),
            TensorSpec {
                name: concat!("heads.", $h, ".log_std.weight"),
                shape: &[ACTION_DIM, FEATURE_DIM],
                part: Part::Head($head),
                role: Role::Weight {
                    scale_name: concat!("heads.", $h, ".log_std.weight_scale"),
                },
            },
            vector!(
                concat!("heads.", $h, ".log_std.bias"),
                ACTION_DIM,
                Part::Head($head),
                Role::Bias
            ),
        ]
    };
}

const HEAD_APPROACH: [TensorSpec; 4] = head!("approach", Head::Approach);
const HEAD_GRASP: [TensorSpec; 4] = head!("grasp", Head::Grasp);
const HEAD_RETRACT: [TensorSpec; 4] = head!("retract", Head::Retract);
const HEAD_END_TO_END: [TensorSpec; 4] = head!("end_to_end", Head::EndToEnd);

/// Every tensor of the architecture, in canonical (blob) order. A kind's tensors are the
/// entries whose [`Part`] it [`ModelKind::has`], in this order.
pub const TENSORS: [TensorSpec; 30] = [
    vector!("normalizer.mean", OBS_DIM, Part::Normalizer, Role::Buffer),
    vector!("normalizer.std", OBS_DIM, Part::Normalizer, Role::Buffer),
    weight!("features.0", FEATURE_DIM, OBS_DIM, Part::Features),
    vector!("features.0.bias", FEATURE_DIM, Part::Features, Role::Bias),
    weight!("features.2", FEATURE_DIM, FEATURE_DIM, Part::Features),
    vector!("features.2.bias", FEATURE_DIM, Part::Features, Role::Bias),
    HEAD_APPROACH[0],
    HEAD_APPROACH[1],
    HEAD_APPROACH[2],
    HEAD_APPROACH[3],
    HEAD_GRASP[0],
    HEAD_GRASP[1],
    HEAD_GRASP[2],
    HEAD_GRASP[3],
    HEAD_RETRACT[0],
    HEAD_RETRACT[1],
    HEAD_RETRACT[2],
    HEAD_RETRACT[3],
    HEAD_END_TO_END[0],
    HEAD_END_TO_END[1],
    HEAD_END_TO_END[2],
    HEAD_END_TO_END[3],
    TensorSpec {
        name: "arbiter.lstm.weight_ih",
        shape: &[LSTM_GATES, FEATURE_DIM],
        part: Part::Arbiter,
        role: Role::Weight {
            scale_name: "arbiter.lstm.weight_ih_scale",
        },
    },
    TensorSpec {
        name: "arbiter.lstm.weight_hh",
        shape: &[LSTM_GATES, LSTM_HIDDEN],
        part: Part::Arbiter,
        role: Role::Weight {
            scale_name: "arbiter.lstm.weight_hh_scale",
        },
    },
    vector!(
        "arbiter.lstm.bias_ih",
        LSTM_GATES,
        Part::Arbiter,
        Role::Bias
    ),
    vector!(
        "arbiter.lstm.bias_hh",
        LSTM_GATES,
        Part::Arbiter,
        Role::Bias
    ),
    weight!("arbiter.actor", N_BEHAVIOURS, LSTM_HIDDEN, Part::Arbiter),
    vector!(
        "arbiter.actor.bias",
        N_BEHAVIOURS,
        Part::Arbiter,
        Role::Bias
    ),
    weight!("arbiter.critic", 1, LSTM_HIDDEN, Part::Arbiter),
    vector!("arbiter.critic.bias", 1, Part::Arbiter, Role::Bias),
];

/// The tensors of `kind`, in canonical order.
pub fn tensors(kind: ModelKind) -> impl Iterator<Item = &'static TensorSpec> {
    TENSORS.iter().filter(move |t| kind.has(t.part))
}

/// Looks a tensor up by its PyTorch name.
pub fn spec(name: &str) -> Option<&'static TensorSpec> {
    TENSORS.iter().find(|t| t.name == name)
}

/// Multiply-accumulates of one deterministic [`crate::Policy::step`] of a deployed model:
/// both feature layers, the LSTM cell, actor, critic and one head's mean layer.
pub const MACS_PER_STEP: usize = OBS_DIM * FEATURE_DIM
    + FEATURE_DIM * FEATURE_DIM
    + LSTM_GATES * (FEATURE_DIM + LSTM_HIDDEN)
    + (N_BEHAVIOURS + 1) * LSTM_HIDDEN
    + ACTION_DIM * FEATURE_DIM;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lstm_tensors_use_pytorch_names() {
        // The LSTM weights are not `<layer>.weight`, so the macro cannot have named them.
        assert_eq!(TENSORS[22].name, "arbiter.lstm.weight_ih");
        assert_eq!(TENSORS[22].shape, &[128, 128]);
        assert_eq!(
            TENSORS[22].role,
            Role::Weight {
                scale_name: "arbiter.lstm.weight_ih_scale"
            }
        );
        assert_eq!(TENSORS[23].name, "arbiter.lstm.weight_hh");
        assert_eq!(TENSORS[23].shape, &[128, 32]);
    }

    #[test]
    fn names_are_unique_and_scales_follow_weights() {
        for (i, a) in TENSORS.iter().enumerate() {
            for b in &TENSORS[i + 1..] {
                assert_ne!(a.name, b.name);
            }
            if let Role::Weight { scale_name } = a.role {
                assert_eq!(a.shape.len(), 2);
                let stem = a
                    .name
                    .strip_suffix("weight")
                    .or(a.name.strip_suffix("weight_ih"));
                let stem = stem.or(a.name.strip_suffix("weight_hh")).unwrap();
                assert!(scale_name.starts_with(stem) && scale_name.ends_with("_scale"));
            } else {
                assert_eq!(a.shape.len(), 1);
            }
        }
    }

    #[test]
    fn kinds_select_expected_parameter_counts() {
        let count = |k| tensors(k).map(TensorSpec::numel).sum::<usize>();
        let features = 28 * 128 + 128 + 128 * 128 + 128;
        let head = 2 * (5 * 128 + 5);
        let arbiter = 128 * 128 + 128 * 32 + 2 * 128 + 3 * 32 + 3 + 32 + 1;
        assert_eq!(count(ModelKind::EndToEnd), 56 + features + head);
        assert_eq!(count(ModelKind::Behaviours), 56 + features + 3 * head);
        assert_eq!(
            count(ModelKind::Deployed),
            56 + features + 3 * head + arbiter
        );
        assert_eq!(tensors(ModelKind::Deployed).count(), 26);
        assert_eq!(tensors(ModelKind::EndToEnd).count(), 10);
    }

    #[test]
    fn behaviour_and_head_indices_round_trip() {
        for b in Behaviour::ALL {
            assert_eq!(Behaviour::from_index(b.index()), Some(b));
            assert_eq!(b.head().behaviour(), Some(b));
            assert_eq!(Head::from_name(b.name()), Some(b.head()));
        }
        assert_eq!(Behaviour::from_index(3), None);
        assert_eq!(Head::EndToEnd.behaviour(), None);
        for k in ModelKind::ALL {
            assert_eq!(ModelKind::from_name(k.name()), Some(k));
        }
    }

    #[test]
    fn macs_per_step_matches_layer_sum() {
        assert_eq!(MACS_PER_STEP, 3584 + 16384 + 16384 + 4096 + 96 + 32 + 640);
    }
}
