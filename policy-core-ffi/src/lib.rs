//! policy-core for C firmware: a C ABI over [`policy_core::Policy`] and
//! [`policy_core::PolicyState`], built as a static library (`libsubsume_policy.a`) with a
//! committed cbindgen header (`include/subsume_policy.h`).
//!
//! The caller owns all memory: it asks [`subsume_policy_size`] and
//! [`subsume_policy_align`] (or uses the compile-time bounds [`SUBSUME_POLICY_MAX_SIZE`]
//! and [`SUBSUME_POLICY_MAX_ALIGN`]) for a buffer, and [`subsume_policy_init`] builds the
//! policy and its recurrent state in it, borrowing the blob in place (zero copy). Nothing
//! allocates, and every failure is a [`SubsumeStatus`] code; no path reachable from C
//! panics (no `unwrap`, no indexing that can fail, every error mapped).
//!
//! # The control step
//!
//! One call of [`subsume_policy_step`] per control period: 20 MuJoCo steps of 2 ms
//! (`timestep="0.002"` in the Fetch model, `N_SUBSTEPS = 20` in sim-harness's
//! `scene.rs`), so 0.04 s, 25 Hz. The input is the 28-float policy input of
//! `policy_core::layout` (gymnasium-robotics FetchPickAndPlace's 25-float observation,
//! then the desired goal); the output the 5-float action. Units and frames are in the
//! docs of [`subsume_policy_step`] and in the crate's README.
//!
//! # Panics
//!
//! The crate is `#![no_std]`. Host builds (the default) link std only for its panic
//! handler, which nothing reaches; bare-metal builds enable the `panic-handler` feature,
//! whose handler spins forever.
#![no_std]
#![warn(missing_docs)]
#![deny(unsafe_op_in_unsafe_fn, clippy::undocumented_unsafe_blocks)]
#![deny(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

// The host staticlib needs a panic handler too (policy-core and its dependencies are all
// `no_std`): std's, unless the `panic-handler` feature provides one for bare metal.
#[cfg(all(not(feature = "panic-handler"), not(target_os = "none")))]
extern crate std;

#[cfg(all(target_os = "none", not(feature = "panic-handler")))]
compile_error!(
    "bare-metal builds of policy-core-ffi need a panic handler: build with `--features panic-handler`"
);

use core::ffi::{c_char, c_void};
use core::mem::{align_of, size_of};
use core::ptr;

use policy_core::layout;
use policy_core::{BlobError, Policy, PolicyState, StepError};

mod status;

pub use status::SubsumeStatus;

/// Floats in a policy input (`policy_core::layout::POLICY_INPUT_LEN`): the 25-float
/// observation, then the 3-float desired goal.
pub const SUBSUME_INPUT_LEN: usize = 28;
/// Floats in an action (`policy_core::layout::POLICY_ACTION_LEN`): dx, dy, dz, dyaw,
/// gripper.
pub const SUBSUME_OUTPUT_LEN: usize = 5;

/// Input index of the gripper (grip site) position x, y, z: metres, world frame.
pub const SUBSUME_INPUT_GRIP_POS: usize = 0;
/// Input index of the block position x, y, z: metres, world frame.
pub const SUBSUME_INPUT_OBJECT_POS: usize = 3;
/// Input index of the block position minus the gripper position: metres, world axes.
pub const SUBSUME_INPUT_OBJECT_REL_POS: usize = 6;
/// Input index of the finger joint positions (right, left): metres, 0 closed to 0.05 open.
pub const SUBSUME_INPUT_GRIPPER_STATE: usize = 9;
/// Input index of the block's Euler angles (x, y, z): radians; z is the block's yaw
/// relative to the gripper's in the `rotated` task.
pub const SUBSUME_INPUT_OBJECT_ROT: usize = 11;
/// Input index of the block's linear velocity relative to the gripper, times the control
/// period: metres per control step, world axes.
pub const SUBSUME_INPUT_OBJECT_VELP: usize = 14;
/// Input index of the block's angular velocity times the control period: radians per
/// control step, world axes.
pub const SUBSUME_INPUT_OBJECT_VELR: usize = 17;
/// Input index of the gripper's linear velocity times the control period: metres per
/// control step, world axes.
pub const SUBSUME_INPUT_GRIP_VELP: usize = 20;
/// Input index of the finger joint velocities times the control period: metres per
/// control step.
pub const SUBSUME_INPUT_GRIPPER_VEL: usize = 23;
/// Input index of the desired goal (where the block should go) x, y, z: metres, world
/// frame.
pub const SUBSUME_INPUT_DESIRED_GOAL: usize = 25;

/// Output index of the gripper displacement dx, dy, dz in `[-1, 1]`, in units of 5 cm per
/// control step, world axes.
pub const SUBSUME_OUTPUT_POS: usize = 0;
/// Output index of the gripper yaw rate in `[-1, 1]`, in units of 0.25 rad per control step.
pub const SUBSUME_OUTPUT_YAW: usize = 3;
/// Output index of the finger command in `[-1, 1]`: added to each finger's position
/// (metres) to give its position target; positive opens, negative closes.
pub const SUBSUME_OUTPUT_GRIPPER: usize = 4;

/// `*behaviour` after a step of a deployed or behaviours-only model: approach.
pub const SUBSUME_BEHAVIOUR_APPROACH: u8 = 0;
/// `*behaviour` after a step: grasp.
pub const SUBSUME_BEHAVIOUR_GRASP: u8 = 1;
/// `*behaviour` after a step: retract.
pub const SUBSUME_BEHAVIOUR_RETRACT: u8 = 2;
/// `*behaviour` after a step of an end-to-end model, which has no behaviours.
pub const SUBSUME_BEHAVIOUR_NONE: u8 = 0xFF;

/// Bytes that hold a policy object on every target this crate builds for (64-bit hosts
/// included; checked at compile time): a static buffer of this size, aligned to
/// `SUBSUME_POLICY_MAX_ALIGN`, always fits. `subsume_policy_size()` gives the exact
/// figure for the target.
pub const SUBSUME_POLICY_MAX_SIZE: usize = 1024;
/// An alignment that suits a policy object on every target (checked at compile time).
pub const SUBSUME_POLICY_MAX_ALIGN: usize = 8;

// The C constants are literals (cbindgen cannot evaluate another crate's constants); here
// they are tied to the one home of the layout, so a change there fails to compile here.
const _: () = {
    assert!(SUBSUME_INPUT_LEN == layout::POLICY_INPUT_LEN);
    assert!(SUBSUME_INPUT_LEN == policy_core::OBS_DIM);
    assert!(SUBSUME_OUTPUT_LEN == layout::POLICY_ACTION_LEN);
    assert!(SUBSUME_OUTPUT_LEN == policy_core::ACTION_DIM);
    assert!(SUBSUME_INPUT_GRIP_POS == layout::GRIP_POS.start);
    assert!(SUBSUME_INPUT_OBJECT_POS == layout::OBJECT_POS.start);
    assert!(SUBSUME_INPUT_OBJECT_REL_POS == layout::OBJECT_REL_POS.start);
    assert!(SUBSUME_INPUT_GRIPPER_STATE == layout::GRIPPER_STATE.start);
    assert!(SUBSUME_INPUT_OBJECT_ROT == layout::OBJECT_ROT.start);
    assert!(SUBSUME_INPUT_OBJECT_VELP == layout::OBJECT_VELP.start);
    assert!(SUBSUME_INPUT_OBJECT_VELR == layout::OBJECT_VELR.start);
    assert!(SUBSUME_INPUT_GRIP_VELP == layout::GRIP_VELP.start);
    assert!(SUBSUME_INPUT_GRIPPER_VEL == layout::GRIPPER_VEL.start);
    assert!(SUBSUME_INPUT_DESIRED_GOAL == layout::DESIRED_GOAL.start);
    assert!(SUBSUME_OUTPUT_POS == layout::ACTION_POS.start);
    assert!(SUBSUME_OUTPUT_YAW == layout::ACTION_YAW);
    assert!(SUBSUME_OUTPUT_GRIPPER == layout::ACTION_GRIPPER);
    assert!(SUBSUME_BEHAVIOUR_APPROACH as usize == policy_core::Behaviour::Approach.index());
    assert!(SUBSUME_BEHAVIOUR_GRASP as usize == policy_core::Behaviour::Grasp.index());
    assert!(SUBSUME_BEHAVIOUR_RETRACT as usize == policy_core::Behaviour::Retract.index());
    assert!(size_of::<SubsumePolicy>() <= SUBSUME_POLICY_MAX_SIZE);
    assert!(align_of::<SubsumePolicy>() <= SUBSUME_POLICY_MAX_ALIGN);
    assert!(SUBSUME_POLICY_MAX_SIZE.is_multiple_of(SUBSUME_POLICY_MAX_ALIGN));
};

/// Marks memory that [`subsume_policy_init`] initialised ("SBPH"), so that a pointer to
/// memory it never initialised is refused rather than read as a policy.
const MAGIC: u32 = u32::from_le_bytes(*b"SBPH");

/// The opaque policy object (`subsume_policy_t` in C): the validated policy, which
/// borrows the caller's blob, and its recurrent state. It lives in caller-provided memory.
pub struct SubsumePolicy {
    magic: u32,
    policy: Policy<'static>,
    state: PolicyState,
}

/// Bytes of memory a policy object needs on this target (at most
/// `SUBSUME_POLICY_MAX_SIZE`).
#[unsafe(no_mangle)]
pub extern "C" fn subsume_policy_size() -> usize {
    size_of::<SubsumePolicy>()
}

/// Alignment, in bytes, that the memory given to `subsume_policy_init` must have on this
/// target (at most `SUBSUME_POLICY_MAX_ALIGN`).
#[unsafe(no_mangle)]
pub extern "C" fn subsume_policy_align() -> usize {
    align_of::<SubsumePolicy>()
}

/// Validates a policy blob and builds a policy object with a fresh state in `mem`.
///
/// `blob` is read in place and must stay valid and unchanged for as long as the object is
/// used (a blob in flash, or a static buffer); `mem` must hold `mem_len` writable bytes,
/// at least `subsume_policy_size()`, aligned to `subsume_policy_align()`, and must not
/// overlap the blob. Validation costs one pass over the blob (CRC, finiteness of every
/// f32) and about 4.4 KiB of stack on x86-64 (1.6 KiB on a Cortex-M4): call it at boot.
///
/// On success `*out` points into `mem` (it is `mem`, typed) and the state is as after
/// `subsume_policy_reset`. On any failure `*out` is set to NULL (when `out` itself is
/// valid) and `mem` is left as it was.
///
/// Checks, stopping at the first failure: `out` null (`SUBSUME_STATUS_NULL_POINTER`) or
/// misaligned (`SUBSUME_STATUS_MISALIGNED`); `mem` or `blob` null
/// (`SUBSUME_STATUS_NULL_POINTER`); `mem_len` below `subsume_policy_size()`
/// (`SUBSUME_STATUS_BUFFER_TOO_SMALL`); `mem` misaligned (`SUBSUME_STATUS_MISALIGNED`);
/// `blob_len` beyond the address space (`SUBSUME_STATUS_BLOB_TOO_LARGE`); `mem` overlapping
/// the blob (`SUBSUME_STATUS_OVERLAP`); then the blob itself, in policy-core's order
/// (FORMAT.md), one code per `BlobError`.
///
/// # Safety
/// `mem` must be valid for writes of `mem_len` bytes, `blob` valid for reads of
/// `blob_len` bytes, and `out` valid for one pointer write, for the whole call; the blob
/// must then outlive every use of `*out`, unchanged. Not thread-safe for the same `mem`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn subsume_policy_init(
    mem: *mut c_void,
    mem_len: usize,
    blob: *const u8,
    blob_len: usize,
    out: *mut *mut SubsumePolicy,
) -> SubsumeStatus {
    if out.is_null() {
        return SubsumeStatus::NULL_POINTER;
    }
    if !out.is_aligned() {
        return SubsumeStatus::MISALIGNED;
    }
    // SAFETY: `out` is non-null and aligned, and the caller guarantees it is valid for a
    // pointer write.
    unsafe { out.write(ptr::null_mut()) };
    // SAFETY: the caller's guarantees on `mem` and `blob` are those `init` needs.
    match unsafe { init(mem, mem_len, blob, blob_len) } {
        Ok(p) => {
            // SAFETY: as above.
            unsafe { out.write(p) };
            SubsumeStatus::OK
        }
        Err(status) => status,
    }
}

/// The checks and the build of [`subsume_policy_init`], with `out` left to the caller.
///
/// # Safety
/// As [`subsume_policy_init`] for `mem` and `blob`.
unsafe fn init(
    mem: *mut c_void,
    mem_len: usize,
    blob: *const u8,
    blob_len: usize,
) -> Result<*mut SubsumePolicy, SubsumeStatus> {
    if mem.is_null() || blob.is_null() {
        return Err(SubsumeStatus::NULL_POINTER);
    }
    let size = size_of::<SubsumePolicy>();
    if mem_len < size {
        return Err(SubsumeStatus::BUFFER_TOO_SMALL);
    }
    let mem = mem.cast::<SubsumePolicy>();
    if !mem.is_aligned() {
        return Err(SubsumeStatus::MISALIGNED);
    }
    // `slice::from_raw_parts` requires the length to fit in `isize` and the slice not to
    // wrap around the address space.
    let blob_start = blob.addr();
    let blob_end = match blob_start.checked_add(blob_len) {
        Some(end) if isize::try_from(blob_len).is_ok() => end,
        _ => return Err(SubsumeStatus::BLOB_TOO_LARGE),
    };
    let mem_start = mem.addr();
    let mem_end = mem_start.saturating_add(size);
    if mem_start < blob_end && blob_start < mem_end {
        return Err(SubsumeStatus::OVERLAP);
    }
    // SAFETY: `blob` is non-null and the caller guarantees it is valid for reads of
    // `blob_len` bytes, which fit in `isize` and do not wrap (checked above); u8 needs no
    // alignment. The caller guarantees the bytes outlive every use of the policy object
    // and do not change, which is what the `'static` borrow stands for; `mem` does not
    // overlap them, so writing the object below cannot change them.
    let bytes: &'static [u8] = unsafe { core::slice::from_raw_parts(blob, blob_len) };
    let policy = Policy::from_blob(bytes).map_err(SubsumeStatus::from)?;
    let object = SubsumePolicy {
        magic: MAGIC,
        policy,
        state: PolicyState::new(),
    };
    // SAFETY: `mem` is non-null, aligned for `SubsumePolicy` and, by the caller's
    // guarantee, valid for writes of `mem_len >= size_of::<SubsumePolicy>()` bytes.
    // `write` does not read or drop what was there (the type has no drop glue anyway).
    unsafe { mem.write(object) };
    Ok(mem)
}

/// The policy object behind `p`, after checking that it is non-null, aligned and marked
/// by [`subsume_policy_init`].
///
/// # Safety
/// `p`, when non-null and aligned, must point to `subsume_policy_size()` bytes readable
/// and writable for the lifetime `'a`, not otherwise accessed meanwhile; when they carry
/// the mark, they must be a policy object built by `subsume_policy_init` (whose blob is
/// still alive).
unsafe fn object<'a>(p: *mut SubsumePolicy) -> Result<&'a mut SubsumePolicy, SubsumeStatus> {
    if p.is_null() {
        return Err(SubsumeStatus::NULL_POINTER);
    }
    if !p.is_aligned() {
        return Err(SubsumeStatus::MISALIGNED);
    }
    // SAFETY: `p` is non-null and aligned and, by the caller's guarantee, points to
    // readable memory of the object's size; the mark is a `u32`, valid for any bits, and
    // is read through the raw pointer without forming a reference to the whole object,
    // whose other fields may not be valid if `init` never ran there.
    let magic = unsafe { ptr::addr_of!((*p).magic).read() };
    if magic != MAGIC {
        return Err(SubsumeStatus::INVALID_HANDLE);
    }
    // SAFETY: the mark says `subsume_policy_init` built a valid object here, and the
    // caller guarantees exclusive access for `'a`.
    Ok(unsafe { &mut *p })
}

/// Starts a new episode: zero LSTM state, behaviour approach, last gripper command 0
/// (the state `subsume_policy_init` leaves). Call it whenever the task restarts, so the
/// arbiter does not carry memory of the previous episode.
///
/// Returns `SUBSUME_STATUS_OK`, or `SUBSUME_STATUS_NULL_POINTER`,
/// `SUBSUME_STATUS_MISALIGNED` or `SUBSUME_STATUS_INVALID_HANDLE` for a `policy` that is
/// not an initialised object (nothing is written then).
///
/// # Safety
/// `policy` is NULL or points to at least `subsume_policy_size()` bytes of memory that
/// are readable and writable and not used by another thread during the call; if
/// `subsume_policy_init` built an object there, its blob is still alive.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn subsume_policy_reset(policy: *mut SubsumePolicy) -> SubsumeStatus {
    // SAFETY: the caller's guarantees are those of `object`, for the length of this call.
    match unsafe { object(policy) } {
        Ok(p) => {
            p.state.reset();
            SubsumeStatus::OK
        }
        Err(status) => status,
    }
}

/// One control step: reads the 28-float policy input, writes the 5-float action and, if
/// `behaviour` is not NULL, which behaviour produced it. Call once per control period,
/// 0.04 s (20 MuJoCo steps of 2 ms), with the current measurements.
///
/// Input (`input[SUBSUME_INPUT_LEN]`, metres, radians, world frame of the Fetch scene:
/// z up, table top at x 1.05–1.55 m, y 0.40–1.10 m; "per step" is per control period):
/// - `[0..3]` gripper position (grip site between the fingers), m, world frame;
/// - `[3..6]` block position, m, world frame;
/// - `[6..9]` block position minus gripper position, m, world axes;
/// - `[9..11]` finger joint positions, right then left, m (0 closed, 0.05 open);
/// - `[11..14]` block Euler angles, rad (gymnasium's `mat2euler` of the block's
///   orientation); in the `rotated` task `[13]` is the block's yaw relative to the
///   gripper's, folded to (−π/4, π/4] for the cube (the turn that aligns the fingers);
/// - `[14..17]` block linear velocity minus gripper linear velocity, m per step, world axes;
/// - `[17..20]` block angular velocity, rad per step, world axes;
/// - `[20..23]` gripper linear velocity, m per step, world axes;
/// - `[23..25]` finger joint velocities, right then left, m per step;
/// - `[25..28]` desired goal: where the block should go, m, world frame.
///
/// Output (`output[SUBSUME_OUTPUT_LEN]`, each in [−1, 1]):
/// - `[0..3]` dx, dy, dz: move the gripper's position target to its current position plus
///   0.05 m times these, world axes, this step;
/// - `[3]` dyaw: add 0.25 rad times this to the commanded gripper yaw about world z
///   (kept within ±0.75π); ignore it for the upright-only `gym-v4` task;
/// - `[4]` gripper: each finger's position target is its current position (m) plus this:
///   positive opens, negative closes.
///
/// `*behaviour` (nullable): `SUBSUME_BEHAVIOUR_APPROACH`, `_GRASP` or `_RETRACT` for
/// deployed and behaviours-only models, `SUBSUME_BEHAVIOUR_NONE` for end-to-end ones.
///
/// Returns `SUBSUME_STATUS_OK`; `SUBSUME_STATUS_NULL_POINTER` (`policy`, `input` or
/// `output` NULL), `SUBSUME_STATUS_MISALIGNED` (a pointer not aligned for its type) or
/// `SUBSUME_STATUS_INVALID_HANDLE` (`policy` not initialised), with nothing written; or,
/// when the step is refused — `SUBSUME_STATUS_NON_FINITE_INPUT` (a NaN or infinite input)
/// or `SUBSUME_STATUS_NON_FINITE_OUTPUT` (the network overflowed) — the state is left
/// unchanged, `output` receives the safe action (no motion, the last good gripper
/// command, so a grasped block is held) and `*behaviour` is not written.
///
/// # Safety
/// `policy` as for `subsume_policy_reset`; `input` NULL or valid for reads of 28 floats;
/// `output` NULL or valid for writes of 5 floats; `behaviour` NULL or valid for one byte
/// write; none of them inside the policy object.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn subsume_policy_step(
    policy: *mut SubsumePolicy,
    input: *const f32,
    output: *mut f32,
    behaviour: *mut u8,
) -> SubsumeStatus {
    if input.is_null() || output.is_null() {
        return SubsumeStatus::NULL_POINTER;
    }
    let input = input.cast::<[f32; SUBSUME_INPUT_LEN]>();
    let output = output.cast::<[f32; SUBSUME_OUTPUT_LEN]>();
    if !input.is_aligned() || !output.is_aligned() {
        return SubsumeStatus::MISALIGNED;
    }
    // SAFETY: the caller's guarantees on `policy` are those of `object`, for this call.
    let p = match unsafe { object(policy) } {
        Ok(p) => p,
        Err(status) => return status,
    };
    // SAFETY: `input` is non-null, aligned for f32 and, by the caller's guarantee, valid
    // for reads of 28 floats; every bit pattern is a valid f32. Copied before `output` is
    // written, so the two may alias.
    let obs = unsafe { input.read() };
    let (action, status) = match p.policy.step(&mut p.state, &obs) {
        Ok(out) => {
            if !behaviour.is_null() {
                let code = out.behaviour.map_or(SUBSUME_BEHAVIOUR_NONE, |b| b as u8);
                // SAFETY: non-null, and the caller guarantees one writable byte; u8 has
                // no alignment requirement.
                unsafe { behaviour.write(code) };
            }
            (out.action, SubsumeStatus::OK)
        }
        Err(e) => (p.state.safe_action(), SubsumeStatus::from(e)),
    };
    // SAFETY: `output` is non-null, aligned for f32 and, by the caller's guarantee, valid
    // for writes of 5 floats outside the policy object.
    unsafe { output.write(action) };
    status
}

/// The name of a status code, as spelled in this header (`"SUBSUME_STATUS_OK"`, …): a
/// static NUL-terminated string, never NULL. A value that is no `subsume_status_t` gives
/// `"SUBSUME_STATUS_UNKNOWN"`.
///
/// The parameter is the code's integer value (`subsume_status_t` is an `int32_t`), so any
/// value is safe to pass.
#[unsafe(no_mangle)]
pub extern "C" fn subsume_status_name(status: i32) -> *const c_char {
    SubsumeStatus::from_raw(status)
        .map_or(c"SUBSUME_STATUS_UNKNOWN", SubsumeStatus::name)
        .as_ptr()
}

impl From<BlobError> for SubsumeStatus {
    /// One code per variant; no wildcard, so a new variant fails to compile here.
    fn from(e: BlobError) -> Self {
        match e {
            BlobError::Truncated => SubsumeStatus::TRUNCATED,
            BlobError::BadMagic => SubsumeStatus::BAD_MAGIC,
            BlobError::UnsupportedVersion { .. } => SubsumeStatus::UNSUPPORTED_VERSION,
            BlobError::CrcMismatch { .. } => SubsumeStatus::CRC_MISMATCH,
            BlobError::MalformedHeader => SubsumeStatus::MALFORMED_HEADER,
            BlobError::BadClip => SubsumeStatus::BAD_CLIP,
            BlobError::MissingTensor { .. } => SubsumeStatus::MISSING_TENSOR,
            BlobError::UnexpectedTensor { .. } => SubsumeStatus::UNEXPECTED_TENSOR,
            BlobError::TensorOutOfOrder { .. } => SubsumeStatus::TENSOR_OUT_OF_ORDER,
            BlobError::ShapeMismatch { .. } => SubsumeStatus::SHAPE_MISMATCH,
            BlobError::DTypeMismatch { .. } => SubsumeStatus::DTYPE_MISMATCH,
            BlobError::BadOffset { .. } => SubsumeStatus::BAD_OFFSET,
            BlobError::BadLength { .. } => SubsumeStatus::BAD_LENGTH,
            BlobError::TrailingData => SubsumeStatus::TRAILING_DATA,
            BlobError::NonFiniteWeight { .. } => SubsumeStatus::NON_FINITE_WEIGHT,
            BlobError::BadScale { .. } => SubsumeStatus::BAD_SCALE,
            BlobError::BadNormalizer { .. } => SubsumeStatus::BAD_NORMALIZER,
            BlobError::PrecisionNotBuilt { .. } => SubsumeStatus::PRECISION_NOT_BUILT,
        }
    }
}

impl From<StepError> for SubsumeStatus {
    /// One code per variant; no wildcard, so a new variant fails to compile here.
    fn from(e: StepError) -> Self {
        match e {
            StepError::NonFiniteInput { .. } => SubsumeStatus::NON_FINITE_INPUT,
            StepError::NonFiniteNoise { .. } => SubsumeStatus::NON_FINITE_NOISE,
            StepError::NonFiniteOutput => SubsumeStatus::NON_FINITE_OUTPUT,
            StepError::HeadMissing { .. } => SubsumeStatus::HEAD_MISSING,
        }
    }
}

/// Bare metal has no std to supply a panic handler. Nothing in this crate reaches it (no
/// `unwrap`, no failing index, every error a status code); should it ever be reached, the
/// core spins here, where a watchdog or debugger finds it, rather than running on in an
/// undefined state.
#[cfg(feature = "panic-handler")]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    loop {
        core::hint::spin_loop();
    }
}
