//! `Policy` (weights borrowed from a blob), `PolicyState` and the control step.

use core::fmt;

use crate::arch::{
    ACTION_DIM, Behaviour, FEATURE_DIM, GRIPPER, Head, LOG_STD_MAX, LOG_STD_MIN, LSTM_GATES,
    LSTM_HIDDEN, ModelKind, N_BEHAVIOURS, OBS_DIM, TENSORS,
};
use crate::blob::{self, BlobError, Precision};
use crate::kernels::{self, Le32, QuantAct, elu, le, sigmoid, tanh};

/// The hold-position action before any command is known: no motion, gripper command 0.
pub const SAFE_ACTION: [f32; ACTION_DIM] = [0.0; ACTION_DIM];

/// Hold position and keep the gripper where it was commanded last, so a grasped object is
/// not dropped. A non-finite `last_gripper` becomes 0; others are clamped to `[-1, 1]`.
pub fn safe_action(last_gripper: f32) -> [f32; ACTION_DIM] {
    let g = if last_gripper.is_finite() {
        last_gripper.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let mut a = SAFE_ACTION;
    a[GRIPPER] = g;
    a
}

/// Everything that persists between control steps. Fixed size, `Copy`, no heap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolicyState {
    /// LSTM hidden state.
    pub h: [f32; LSTM_HIDDEN],
    /// LSTM cell state.
    pub c: [f32; LSTM_HIDDEN],
    /// Behaviour chosen at the last step (deployed), or the one to run (behaviours-only).
    pub behaviour: Behaviour,
    /// Gripper command of the last successful step, for [`PolicyState::safe_action`].
    pub last_gripper: f32,
}

impl PolicyState {
    /// Zero LSTM state, behaviour [`Behaviour::Approach`], gripper command 0.
    pub const fn new() -> Self {
        PolicyState {
            h: [0.0; LSTM_HIDDEN],
            c: [0.0; LSTM_HIDDEN],
            behaviour: Behaviour::Approach,
            last_gripper: 0.0,
        }
    }

    /// Back to [`PolicyState::new`], at the start of an episode.
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// [`safe_action`] with this state's last gripper command.
    pub fn safe_action(&self) -> [f32; ACTION_DIM] {
        safe_action(self.last_gripper)
    }
}

impl Default for PolicyState {
    fn default() -> Self {
        Self::new()
    }
}

/// Result of one control step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOut {
    /// Action in `[-1, 1]⁵`: dx, dy, dz, dyaw, gripper.
    pub action: [f32; ACTION_DIM],
    /// Behaviour whose head produced the action; `None` for an end-to-end model.
    pub behaviour: Option<Behaviour>,
    /// Arbiter softmax over behaviours; one-hot for behaviours-only models, zeros for
    /// end-to-end models.
    pub probabilities: [f32; N_BEHAVIOURS],
    /// Critic value estimate; only deployed models have one.
    pub value: Option<f32>,
}

/// One head's outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadOut {
    /// Pre-tanh mean.
    pub mean: [f32; ACTION_DIM],
    /// Log-std, clamped to `[LOG_STD_MIN, LOG_STD_MAX]`.
    pub log_std: [f32; ACTION_DIM],
    /// `tanh(mean)`, or `tanh(mean + exp(log_std)·ε)` with noise ε.
    pub action: [f32; ACTION_DIM],
}

/// Why a step was refused. The state is unchanged whenever one is returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepError {
    /// Input component `index` is NaN or infinite.
    NonFiniteInput {
        /// Component index.
        index: usize,
    },
    /// Noise component `index` is NaN or infinite.
    NonFiniteNoise {
        /// Component index.
        index: usize,
    },
    /// The network produced a NaN or infinity (extreme weights or state).
    NonFiniteOutput,
    /// The blob has no such head.
    HeadMissing {
        /// The head asked for.
        head: Head,
    },
}

impl fmt::Display for StepError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            StepError::NonFiniteInput { index } => {
                write!(f, "input component {index} is not finite")
            }
            StepError::NonFiniteNoise { index } => {
                write!(f, "noise component {index} is not finite")
            }
            StepError::NonFiniteOutput => f.write_str("network output is not finite"),
            StepError::HeadMissing { head } => write!(f, "model has no {} head", head.name()),
        }
    }
}

impl core::error::Error for StepError {}

#[derive(Clone, Copy, Debug)]
enum Weights<'a> {
    F32(&'a [Le32]),
    I8 { w: &'a [u8], scale: &'a [Le32] },
}

#[derive(Clone, Copy, Debug)]
struct Linear<'a> {
    w: Weights<'a>,
    b: &'a [Le32],
}

impl<'a> Linear<'a> {
    /// Rows `start..start + count` of a layer with `cols` inputs (empty if out of range,
    /// which validation rules out).
    fn rows(&self, start: usize, count: usize, cols: usize) -> Linear<'a> {
        let (r0, r1) = (start, start + count);
        let w = match self.w {
            Weights::F32(w) => Weights::F32(w.get(r0 * cols..r1 * cols).unwrap_or(&[])),
            Weights::I8 { w, scale } => Weights::I8 {
                w: w.get(r0 * cols..r1 * cols).unwrap_or(&[]),
                scale: scale.get(r0..r1).unwrap_or(&[]),
            },
        };
        Linear {
            w,
            b: self.b.get(r0..r1).unwrap_or(&[]),
        }
    }
}

/// The arithmetic of one precision: what a layer input looks like (f32 values, or values
/// quantised once and shared by every layer that reads them) and how a layer applies.
/// Monomorphising the step over it keeps int8 scratch out of f32 steps and vice versa.
trait Kern {
    type Act<const C: usize>;
    /// Whether the LSTM's gates g and o are computed one after the other (32 values of
    /// scratch) rather than in one product (64 values): f32 takes the smaller stack (its
    /// features alone are 512 bytes), int8 the fewer products (on a Cortex-M4 each call
    /// also packs its activations).
    const GATES_APART: bool;
    fn act<const C: usize>(x: &[f32; C]) -> Self::Act<C>;
    fn act_into<const C: usize>(x: &[f32; C], out: &mut Self::Act<C>);
    fn zero<const C: usize>() -> Self::Act<C>;
    /// `x` as a layer reads it: `x` itself (f32), or quantised into `tmp` (int8); `x`
    /// must not change while the view is used.
    fn view<'x, const C: usize>(x: &'x [f32; C], tmp: &'x mut Self::Act<C>) -> &'x Self::Act<C>;
    fn apply<const C: usize, const ADD: bool>(l: &Linear<'_>, x: &Self::Act<C>, y: &mut [f32]);
}

#[cfg(feature = "f32")]
struct F32K;
/// Without the `f32` feature `from_blob` refuses f32 blobs, so the dispatch's f32 arms are
/// never taken; naming the int8 arithmetic there keeps one dispatch and links no f32 code.
#[cfg(not(feature = "f32"))]
type F32K = I8K;
struct I8K;

#[cfg(feature = "f32")]
impl Kern for F32K {
    type Act<const C: usize> = [f32; C];
    const GATES_APART: bool = true;
    #[inline(always)]
    fn act<const C: usize>(x: &[f32; C]) -> [f32; C] {
        *x
    }
    #[inline(always)]
    fn act_into<const C: usize>(x: &[f32; C], out: &mut [f32; C]) {
        *out = *x;
    }
    #[inline(always)]
    fn zero<const C: usize>() -> [f32; C] {
        [0.0; C]
    }
    #[inline(always)]
    fn view<'x, const C: usize>(x: &'x [f32; C], _: &'x mut [f32; C]) -> &'x [f32; C] {
        x
    }
    #[inline(always)]
    fn apply<const C: usize, const ADD: bool>(l: &Linear<'_>, x: &[f32; C], y: &mut [f32]) {
        // The other variant cannot occur: `from_blob` builds every layer of one precision.
        if let Weights::F32(w) = l.w {
            kernels::matvec_f32::<C, ADD>(w, l.b, x, y);
        }
    }
}

impl Kern for I8K {
    type Act<const C: usize> = QuantAct<C>;
    const GATES_APART: bool = false;
    #[inline(always)]
    fn act<const C: usize>(x: &[f32; C]) -> QuantAct<C> {
        QuantAct::new(x)
    }
    #[inline(always)]
    fn act_into<const C: usize>(x: &[f32; C], out: &mut QuantAct<C>) {
        out.set(x);
    }
    #[inline(always)]
    fn zero<const C: usize>() -> QuantAct<C> {
        QuantAct::ZERO
    }
    #[inline(always)]
    fn view<'x, const C: usize>(x: &'x [f32; C], tmp: &'x mut QuantAct<C>) -> &'x QuantAct<C> {
        tmp.set(x);
        tmp
    }
    #[inline(always)]
    fn apply<const C: usize, const ADD: bool>(l: &Linear<'_>, x: &QuantAct<C>, y: &mut [f32]) {
        if let Weights::I8 { w, scale } = l.w {
            kernels::matvec_i8::<C, ADD>(w, scale, l.b, x, y);
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct GaussHead<'a> {
    mean: Linear<'a>,
    log_std: Linear<'a>,
}

#[derive(Clone, Copy, Debug)]
struct Arbiter<'a> {
    ih: Linear<'a>,
    hh: Linear<'a>,
    actor: Linear<'a>,
    critic: Linear<'a>,
}

/// A policy whose weights are borrowed, zero copy, from a validated blob.
#[derive(Clone, Copy, Debug)]
pub struct Policy<'a> {
    kind: ModelKind,
    precision: Precision,
    crc: u32,
    obs_clip: f32,
    norm_mean: &'a [Le32],
    norm_std: &'a [Le32],
    features: [Linear<'a>; 2],
    heads: [Option<GaussHead<'a>>; Head::COUNT],
    arbiter: Option<Arbiter<'a>>,
}

// Positions in `arch::TENSORS`; a test below pins them to names.
const NORM_MEAN: usize = 0;
const NORM_STD: usize = 1;
const FEATURES: [usize; 2] = [2, 4];
const HEADS: usize = 6;
const LSTM_IH: usize = 22;
const LSTM_HH: usize = 23;
const LSTM_B_IH: usize = 24;
const LSTM_B_HH: usize = 25;
const ACTOR: usize = 26;
const CRITIC: usize = 28;

impl<'a> Policy<'a> {
    /// Validates `blob` and borrows its weights.
    ///
    /// Checks, in order: magic, version, CRC, header, that the tensor table is exactly the
    /// layout of the header's kind and precision (names, order, shapes, dtypes, offsets,
    /// lengths), and that every f32 is finite, every int8 scale positive and every
    /// normaliser std positive. Cost is one pass over the blob; nothing is copied.
    ///
    /// # Errors
    /// A [`BlobError`] naming the first problem found.
    ///
    /// # Examples
    ///
    /// A shipped blob loads; the same bytes with one flipped bit are refused by name.
    ///
    /// ```
    /// use policy_core::{BlobError, ModelKind, Policy, Precision};
    ///
    /// let blob = include_bytes!("../../models/cube-default-int8.blob");
    /// let policy = Policy::from_blob(blob).expect("a valid blob");
    /// assert_eq!(policy.kind(), ModelKind::Deployed);
    /// assert_eq!(policy.precision(), Precision::Int8);
    ///
    /// let mut damaged = blob.to_vec();
    /// damaged[200] ^= 0x10;
    /// assert!(matches!(
    ///     Policy::from_blob(&damaged),
    ///     Err(BlobError::CrcMismatch { .. })
    /// ));
    /// ```
    pub fn from_blob(blob: &'a [u8]) -> Result<Policy<'a>, BlobError> {
        let mut tensors: [&'a [u8]; TENSORS.len()] = [&[]; TENSORS.len()];
        let mut scales: [&'a [u8]; TENSORS.len()] = [&[]; TENSORS.len()];
        let header = blob::table::check(blob, |entry, bytes| {
            let slot = TENSORS.iter().position(|t| t.name == entry.spec.name);
            let table = if entry.is_scale {
                &mut scales
            } else {
                &mut tensors
            };
            if let Some(s) = slot.and_then(|i| table.get_mut(i)) {
                *s = bytes;
            }
        })?;
        let precision = header.precision;
        #[cfg(not(feature = "f32"))]
        if precision == Precision::F32 {
            return Err(BlobError::PrecisionNotBuilt { precision });
        }
        let f32s = |i: usize| tensors.get(i).map_or(&[][..], |b| b.as_chunks::<4>().0);
        let linear = |i: usize| {
            let w = match precision {
                Precision::F32 => Weights::F32(f32s(i)),
                Precision::Int8 => Weights::I8 {
                    w: tensors.get(i).copied().unwrap_or(&[]),
                    scale: scales.get(i).map_or(&[][..], |b| b.as_chunks::<4>().0),
                },
            };
            Linear { w, b: f32s(i + 1) }
        };
        let kind = header.kind;
        let mut heads = [None; Head::COUNT];
        for (slot, head) in heads.iter_mut().zip(Head::ALL) {
            if kind.has_head(head) {
                let base = HEADS + 4 * head.index();
                *slot = Some(GaussHead {
                    mean: linear(base),
                    log_std: linear(base + 2),
                });
            }
        }
        let arbiter = (kind == ModelKind::Deployed).then(|| Arbiter {
            ih: Linear {
                b: f32s(LSTM_B_IH),
                ..linear(LSTM_IH)
            },
            hh: Linear {
                b: f32s(LSTM_B_HH),
                ..linear(LSTM_HH)
            },
            actor: linear(ACTOR),
            critic: linear(CRITIC),
        });
        Ok(Policy {
            kind,
            precision,
            crc: header.stored_crc,
            obs_clip: header.obs_clip,
            norm_mean: f32s(NORM_MEAN),
            norm_std: f32s(NORM_STD),
            features: [linear(FEATURES[0]), linear(FEATURES[1])],
            heads,
            arbiter,
        })
    }

    /// Which parts the blob carries.
    pub fn kind(&self) -> ModelKind {
        self.kind
    }

    /// Weight precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The blob's CRC-32, a convenient identity for logs.
    pub fn crc(&self) -> u32 {
        self.crc
    }

    /// Clamp applied to normalised observations.
    pub fn obs_clip(&self) -> f32 {
        self.obs_clip
    }

    /// Whether `head` is present.
    pub fn has_head(&self, head: Head) -> bool {
        self.heads.get(head.index()).is_some_and(Option::is_some)
    }

    /// Runs one control step: features, arbiter (deployed models), the chosen head.
    ///
    /// Deployed models pick the behaviour by argmax of the actor (ties to the lower index);
    /// behaviours-only models run `state.behaviour`; end-to-end models run their one head.
    /// The action is `tanh(mean)`.
    ///
    /// # Errors
    /// [`StepError::NonFiniteInput`] or [`StepError::NonFiniteOutput`]; `state` is then
    /// unchanged and [`PolicyState::safe_action`] is the action to send.
    ///
    /// # Examples
    ///
    /// One control period, and what to send when the sensor reads NaN.
    ///
    /// ```
    /// use policy_core::{OBS_DIM, Policy, PolicyState, StepError};
    ///
    /// let policy = Policy::from_blob(include_bytes!("../../models/cube-default-int8.blob"))
    ///     .expect("a valid blob");
    /// let mut state = PolicyState::new();
    /// let out = policy.step(&mut state, &[0.1; OBS_DIM]).expect("finite input");
    /// assert!(out.action.iter().all(|a| a.abs() <= 1.0));
    /// let chosen = out.behaviour.expect("a deployed policy chooses a behaviour");
    /// assert!(out.probabilities[chosen.index()] >= 1.0 / 3.0);
    ///
    /// let mut obs = [0.1; OBS_DIM];
    /// obs[5] = f32::NAN;
    /// let before = state;
    /// assert!(matches!(
    ///     policy.step(&mut state, &obs),
    ///     Err(StepError::NonFiniteInput { index: 5 })
    /// ));
    /// assert_eq!(state, before, "a refused step leaves the state alone");
    /// let _hold = state.safe_action();
    /// ```
    pub fn step(
        &self,
        state: &mut PolicyState,
        obs: &[f32; OBS_DIM],
    ) -> Result<StepOut, StepError> {
        match self.precision {
            Precision::F32 => self.step_k::<F32K>(state, obs, None),
            Precision::Int8 => self.step_k::<I8K>(state, obs, None),
        }
    }

    /// [`Policy::step`] with exploration: the action is `tanh(mean + exp(log_std)·noise)`.
    ///
    /// # Errors
    /// As [`Policy::step`], plus [`StepError::NonFiniteNoise`].
    pub fn step_with_noise(
        &self,
        state: &mut PolicyState,
        obs: &[f32; OBS_DIM],
        noise: &[f32; ACTION_DIM],
    ) -> Result<StepOut, StepError> {
        match self.precision {
            Precision::F32 => self.step_k::<F32K>(state, obs, Some(noise)),
            Precision::Int8 => self.step_k::<I8K>(state, obs, Some(noise)),
        }
    }

    /// The 128 features of `obs` (normalised, clipped, two ELU layers).
    ///
    /// # Errors
    /// [`StepError::NonFiniteInput`] or [`StepError::NonFiniteOutput`].
    pub fn features(&self, obs: &[f32; OBS_DIM]) -> Result<[f32; FEATURE_DIM], StepError> {
        check_finite(obs).map_err(|index| StepError::NonFiniteInput { index })?;
        let mut f = [0.0f32; FEATURE_DIM];
        match self.precision {
            Precision::F32 => self.features_into::<F32K>(obs, &mut f, &mut F32K::zero()),
            Precision::Int8 => self.features_into::<I8K>(obs, &mut f, &mut I8K::zero()),
        }
        check_finite(&f).map_err(|_| StepError::NonFiniteOutput)?;
        Ok(f)
    }

    /// Runs one head on `obs` without the arbiter (for parity tests, and for driving a
    /// behaviour directly).
    ///
    /// # Errors
    /// [`StepError::HeadMissing`], non-finite input, noise or output.
    pub fn head_action(
        &self,
        head: Head,
        obs: &[f32; OBS_DIM],
        noise: Option<&[f32; ACTION_DIM]>,
    ) -> Result<HeadOut, StepError> {
        let f = self.features(obs)?;
        self.head_action_from_features(head, &f, noise)
    }

    /// Runs one head on precomputed features.
    ///
    /// # Errors
    /// [`StepError::HeadMissing`], non-finite features, noise or output.
    pub fn head_action_from_features(
        &self,
        head: Head,
        features: &[f32; FEATURE_DIM],
        noise: Option<&[f32; ACTION_DIM]>,
    ) -> Result<HeadOut, StepError> {
        check_finite(features).map_err(|index| StepError::NonFiniteInput { index })?;
        if let Some(n) = noise {
            check_finite(n).map_err(|index| StepError::NonFiniteNoise { index })?;
        }
        let h = self.head(head)?;
        let out = match self.precision {
            Precision::F32 => run_head::<F32K>(h, &F32K::act(features), noise, true),
            Precision::Int8 => run_head::<I8K>(h, &I8K::act(features), noise, true),
        };
        check_finite(&out.action).map_err(|_| StepError::NonFiniteOutput)?;
        check_finite(&out.mean).map_err(|_| StepError::NonFiniteOutput)?;
        Ok(out)
    }

    fn head(&self, head: Head) -> Result<&GaussHead<'a>, StepError> {
        self.heads
            .get(head.index())
            .and_then(Option::as_ref)
            .ok_or(StepError::HeadMissing { head })
    }

    /// Normalise, clip, two ELU layers. `f` receives the f32 features; `act` is scratch for
    /// the hidden layer's input and ends holding the features as the next layers read them.
    #[inline(always)]
    fn features_into<K: Kern>(
        &self,
        obs: &[f32; OBS_DIM],
        f: &mut [f32; FEATURE_DIM],
        act: &mut K::Act<FEATURE_DIM>,
    ) {
        let [l0, l2] = &self.features;
        // The normalised observation waits in the first entries of `f`, which the first
        // layer then overwrites: no buffer of its own on the stack.
        const { assert!(OBS_DIM <= FEATURE_DIM) };
        if let Some(n) = f.first_chunk_mut::<OBS_DIM>() {
            let clip = self.obs_clip;
            for (((d, &o), m), s) in n.iter_mut().zip(obs).zip(self.norm_mean).zip(self.norm_std) {
                *d = clamp_clip((o - le(m)) / le(s), clip);
            }
            let x = K::act(n);
            K::apply::<OBS_DIM, false>(l0, &x, f);
        }
        elu_all(f);
        K::act_into(f, act);
        K::apply::<FEATURE_DIM, false>(l2, act, f);
        elu_all(f);
        K::act_into(f, act);
    }

    /// Features as the next layers read them, written to `out`; the f32 features die here.
    /// Returns whether they are finite.
    #[inline(never)]
    fn features_act<K: Kern>(&self, obs: &[f32; OBS_DIM], out: &mut K::Act<FEATURE_DIM>) -> bool {
        let mut f = [0.0f32; FEATURE_DIM];
        self.features_into::<K>(obs, &mut f, out);
        check_finite(&f).is_ok()
    }

    /// One instance per precision, each with its own (small) frame: the features as the
    /// later layers read them, and no more, while [`Policy::features_act`] runs.
    #[inline(never)]
    fn step_k<K: Kern>(
        &self,
        state: &mut PolicyState,
        obs: &[f32; OBS_DIM],
        noise: Option<&[f32; ACTION_DIM]>,
    ) -> Result<StepOut, StepError> {
        check_finite(obs).map_err(|index| StepError::NonFiniteInput { index })?;
        if let Some(n) = noise {
            check_finite(n).map_err(|index| StepError::NonFiniteNoise { index })?;
        }
        let mut fa = K::zero::<FEATURE_DIM>();
        if !self.features_act::<K>(obs, &mut fa) {
            return Err(StepError::NonFiniteOutput);
        }
        self.step_from_features::<K>(state, &fa, noise)
    }

    /// The rest of the step on the features: arbiter, head, checks, and the state's update.
    /// Out of line so that its copies of the recurrent state (taken so that an error leaves
    /// `state` unchanged) are not on the stack while the features are computed.
    #[inline(never)]
    fn step_from_features<K: Kern>(
        &self,
        state: &mut PolicyState,
        fa: &K::Act<FEATURE_DIM>,
        noise: Option<&[f32; ACTION_DIM]>,
    ) -> Result<StepOut, StepError> {
        let mut hc = [state.h, state.c];
        let (behaviour, probabilities, value) = match (&self.arbiter, self.kind) {
            (Some(arb), _) => {
                let (b, p, v) = arbitrate::<K>(arb, fa, (&state.h, &state.c), &mut hc);
                (Some(b), p, Some(v))
            }
            (None, ModelKind::EndToEnd) => (None, [0.0; N_BEHAVIOURS], None),
            (None, _) => {
                let mut p = [0.0; N_BEHAVIOURS];
                if let Some(x) = p.get_mut(state.behaviour.index()) {
                    *x = 1.0;
                }
                (Some(state.behaviour), p, None)
            }
        };
        let head = behaviour.map_or(Head::EndToEnd, Behaviour::head);
        let out = run_head::<K>(self.head(head)?, fa, noise, noise.is_some());
        let action = out.action;
        let finite = check_finite(&action).is_ok()
            && check_finite(&probabilities).is_ok()
            && value.is_none_or(f32::is_finite)
            && check_finite(hc.as_flattened()).is_ok();
        if !finite {
            return Err(StepError::NonFiniteOutput);
        }
        [state.h, state.c] = hc;
        if let Some(b) = behaviour {
            state.behaviour = b;
        }
        state.last_gripper = action[GRIPPER];
        Ok(StepOut {
            action,
            behaviour,
            probabilities,
            value,
        })
    }
}

/// Mean (and, when asked, log-std) of one head, and the squashed action.
#[inline(always)]
fn run_head<K: Kern>(
    h: &GaussHead<'_>,
    fa: &K::Act<FEATURE_DIM>,
    noise: Option<&[f32; ACTION_DIM]>,
    with_log_std: bool,
) -> HeadOut {
    let mut mean = [0.0f32; ACTION_DIM];
    K::apply::<FEATURE_DIM, false>(&h.mean, fa, &mut mean);
    let mut log_std = [0.0f32; ACTION_DIM];
    if with_log_std {
        K::apply::<FEATURE_DIM, false>(&h.log_std, fa, &mut log_std);
        for l in &mut log_std {
            *l = l.clamp(LOG_STD_MIN, LOG_STD_MAX);
        }
    }
    let action = squash(&mean, &log_std, noise);
    HeadOut {
        mean,
        log_std,
        action,
    }
}

/// LSTM cell update from the state `(h0, c0)` into `hc` (`[h, c]`), then actor and critic
/// on the new `h`.
///
/// The gates i and f are computed straight into `h` and `c` (one product over their
/// contiguous rows); g and o into a scratch of 64 values, or one after the other into 32
/// ([`Kern::GATES_APART`]). `hc` is the caller's and only reaches the state if the whole
/// step succeeds. The layers read the state itself where they can (f32: `h0` is not
/// copied; int8: it is quantised once). Each gate row is its own dot product and each
/// element update its own, so how the products are split by rows changes no value.
#[inline(always)]
fn arbitrate<K: Kern>(
    arb: &Arbiter<'_>,
    fa: &K::Act<FEATURE_DIM>,
    (h0, c0): (&[f32; LSTM_HIDDEN], &[f32; LSTM_HIDDEN]),
    hc: &mut [[f32; LSTM_HIDDEN]; 2],
) -> (Behaviour, [f32; N_BEHAVIOURS], f32) {
    const H: usize = LSTM_HIDDEN;
    // The old `h` as the layers read it; later the new one, in the same scratch.
    let mut scratch = K::zero::<H>();
    let ha = K::view(h0, &mut scratch);
    // i, f: h ← σ(i), c ← c0·σ(f)
    K::apply::<FEATURE_DIM, false>(
        &arb.ih.rows(0, 2 * H, FEATURE_DIM),
        fa,
        hc.as_flattened_mut(),
    );
    K::apply::<H, true>(&arb.hh.rows(0, 2 * H, H), ha, hc.as_flattened_mut());
    let [h, c] = hc;
    for k in 0..H {
        c[k] = c0[k] * sigmoid(c[k]);
        h[k] = sigmoid(h[k]);
    }
    if K::GATES_APART {
        // g: c ← c + σ(i)·tanh(g)
        let mut g = [0.0f32; H];
        K::apply::<FEATURE_DIM, false>(&arb.ih.rows(2 * H, H, FEATURE_DIM), fa, &mut g);
        K::apply::<H, true>(&arb.hh.rows(2 * H, H, H), ha, &mut g);
        for k in 0..H {
            c[k] += h[k] * tanh(g[k]);
        }
        // o: h ← σ(o)·tanh(c)
        K::apply::<FEATURE_DIM, false>(&arb.ih.rows(3 * H, H, FEATURE_DIM), fa, &mut g);
        K::apply::<H, true>(&arb.hh.rows(3 * H, H, H), ha, &mut g);
        for k in 0..H {
            h[k] = sigmoid(g[k]) * tanh(c[k]);
        }
    } else {
        // g, o: c ← c + σ(i)·tanh(g), h ← σ(o)·tanh(c)
        let mut g = [[0.0f32; H]; 2];
        K::apply::<FEATURE_DIM, false>(
            &arb.ih.rows(2 * H, 2 * H, FEATURE_DIM),
            fa,
            g.as_flattened_mut(),
        );
        K::apply::<H, true>(&arb.hh.rows(2 * H, 2 * H, H), ha, g.as_flattened_mut());
        let [gg, go] = &g;
        for k in 0..H {
            c[k] += h[k] * tanh(gg[k]);
            h[k] = sigmoid(go[k]) * tanh(c[k]);
        }
    }
    let hq = K::view(h, &mut scratch);
    let mut logits = [0.0f32; N_BEHAVIOURS];
    K::apply::<H, false>(&arb.actor, hq, &mut logits);
    let mut value = [0.0f32; 1];
    K::apply::<H, false>(&arb.critic, hq, &mut value);
    let (mut best, mut best_logit) = (Behaviour::Approach, logits[0]);
    for (b, &l) in Behaviour::ALL.iter().zip(&logits) {
        if l > best_logit {
            (best, best_logit) = (*b, l);
        }
    }
    let mut p = [0.0f32; N_BEHAVIOURS];
    let mut sum = 0.0f32;
    for (p, &l) in p.iter_mut().zip(&logits) {
        *p = libm::expf(l - best_logit);
        sum += *p;
    }
    p.iter_mut().for_each(|p| *p /= sum);
    (best, p, value[0])
}

// Keep `LSTM_GATES` tied to the gate split above.
const _: () = assert!(LSTM_GATES == 4 * LSTM_HIDDEN);

#[inline(always)]
fn squash(
    mean: &[f32; ACTION_DIM],
    log_std: &[f32; ACTION_DIM],
    noise: Option<&[f32; ACTION_DIM]>,
) -> [f32; ACTION_DIM] {
    let mut a = [0.0f32; ACTION_DIM];
    for (i, a) in a.iter_mut().enumerate() {
        let eps = noise.map_or(0.0, |n| n[i]);
        let m = mean[i];
        *a = tanh(if noise.is_some() {
            m + libm::expf(log_std[i]) * eps
        } else {
            m
        });
    }
    a
}

/// `v.max(-clip).min(clip)` for a finite `clip > 0` (`from_blob` refuses any other), with
/// compares instead of `max`/`min`, whose NaN handling costs a Cortex-M4 (no `VMAXNM`)
/// some twenty instructions. The same value for every `v`: above `clip`, `clip`; below
/// `-clip`, or NaN (which `max` replaces by `-clip`), `-clip`; otherwise `v` itself (no
/// tie can pick a differently signed zero, since `±clip` are not zero).
#[inline(always)]
fn clamp_clip(v: f32, clip: f32) -> f32 {
    let v = if v >= -clip { v } else { -clip };
    if v > clip { clip } else { v }
}

/// [`elu`] on every element, four per iteration (`opt-level = "s"` unrolls nothing).
#[inline(always)]
fn elu_all<const C: usize>(f: &mut [f32; C]) {
    let (fq, fr) = f.as_chunks_mut::<4>();
    for [a, b, c, d] in fq {
        (*a, *b, *c, *d) = (elu(*a), elu(*b), elu(*c), elu(*d));
    }
    for v in fr {
        *v = elu(*v);
    }
}

/// Index of the first non-finite element. [`kernels::all_finite`] first (cheaper on a
/// Cortex-M), the search for the index only when it fails. Out of line: one copy for its
/// eight callers.
#[inline(never)]
fn check_finite(x: &[f32]) -> Result<(), usize> {
    if kernels::all_finite(x) {
        return Ok(());
    }
    match x.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(i),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tensor_positions_match_names() {
        assert_eq!(TENSORS[NORM_MEAN].name, "normalizer.mean");
        assert_eq!(TENSORS[NORM_STD].name, "normalizer.std");
        assert_eq!(TENSORS[FEATURES[0]].name, "features.0.weight");
        assert_eq!(TENSORS[FEATURES[1]].name, "features.2.weight");
        for head in Head::ALL {
            let base = HEADS + 4 * head.index();
            assert_eq!(
                TENSORS[base].name,
                format_args_name(head, "mean.weight").as_str()
            );
            assert_eq!(
                TENSORS[base + 1].name,
                format_args_name(head, "mean.bias").as_str()
            );
            assert_eq!(
                TENSORS[base + 2].name,
                format_args_name(head, "log_std.weight").as_str()
            );
        }
        assert_eq!(TENSORS[LSTM_IH].name, "arbiter.lstm.weight_ih");
        assert_eq!(TENSORS[LSTM_HH].name, "arbiter.lstm.weight_hh");
        assert_eq!(TENSORS[LSTM_B_IH].name, "arbiter.lstm.bias_ih");
        assert_eq!(TENSORS[LSTM_B_HH].name, "arbiter.lstm.bias_hh");
        assert_eq!(TENSORS[ACTOR].name, "arbiter.actor.weight");
        assert_eq!(TENSORS[ACTOR + 1].name, "arbiter.actor.bias");
        assert_eq!(TENSORS[CRITIC].name, "arbiter.critic.weight");
        assert_eq!(TENSORS[CRITIC + 1].name, "arbiter.critic.bias");
    }

    fn format_args_name(head: Head, suffix: &str) -> heapless::String<64> {
        let mut s = heapless::String::new();
        for part in ["heads.", head.name(), ".", suffix] {
            s.push_str(part).unwrap();
        }
        s
    }

    #[test]
    fn clamp_clip_is_max_then_min() {
        // Every kind of value against clips of different sizes, and the neighbours of each
        // clip: the same bits as `max(-clip).min(clip)`.
        let tiny = f32::from_bits(1);
        for clip in [tiny, 1e-30, 0.5, 1.0, 5.0, 10.0, 3.4e38, f32::MAX] {
            let near = [
                clip,
                -clip,
                f32::from_bits(clip.to_bits() + 1),
                f32::from_bits(clip.to_bits() - 1),
                -f32::from_bits(clip.to_bits() + 1),
                -f32::from_bits(clip.to_bits() - 1),
            ];
            let others = [
                0.0,
                -0.0,
                tiny,
                -tiny,
                1.0,
                -1.0,
                7.25,
                -7.25,
                f32::MAX,
                f32::MIN,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::NAN,
                -f32::NAN,
            ];
            for v in near.into_iter().chain(others) {
                let want = v.max(-clip).min(clip);
                assert_eq!(clamp_clip(v, clip).to_bits(), want.to_bits(), "{v} {clip}");
            }
            for i in 0..100_000u32 {
                let v = f32::from_bits(i.wrapping_mul(0x9e37_79b9));
                let want = v.max(-clip).min(clip);
                assert_eq!(clamp_clip(v, clip).to_bits(), want.to_bits(), "{v} {clip}");
            }
        }
    }

    #[test]
    fn safe_action_holds_position_and_keeps_gripper() {
        assert_eq!(safe_action(-0.7), [0.0, 0.0, 0.0, 0.0, -0.7]);
        assert_eq!(safe_action(3.0), [0.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(safe_action(f32::NAN), SAFE_ACTION);
        let mut s = PolicyState::new();
        s.last_gripper = 0.25;
        assert_eq!(s.safe_action()[GRIPPER], 0.25);
        s.reset();
        assert_eq!(s, PolicyState::new());
    }
}
