//! The camera and the offscreen renderer (MuJoCo over EGL, Mesa's llvmpipe on CPU-only
//! machines), and the probe that tries it in a child process first: MuJoCo ends the whole
//! process on some GL failures, so a failure must happen somewhere we can survive it.

use std::sync::OnceLock;

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::{MjRenderer, RendererError};

use super::RenderError;
use crate::env::{FetchEnv, RewardKind, Task};
use crate::scene::Scene;

/// The fixed camera: it looks at the table's centre, slightly above it, from the front
/// left of the robot, so the gripper, the block and the goal (up to 45 cm above the table)
/// are all in view at every reachable position.
pub const CAMERA_LOOKAT: [f64; 3] = [1.30, 0.75, 0.60];
pub const CAMERA_DISTANCE: f64 = 1.45;
pub const CAMERA_AZIMUTH_DEG: f64 = 150.0;
pub const CAMERA_ELEVATION_DEG: f64 = -22.0;

/// The goal marker: a translucent green sphere of the success threshold's radius.
const GOAL_RGBA: [f32; 4] = [0.15, 0.85, 0.25, 0.45];

/// The Fetch model's offscreen buffer (MuJoCo's default `offwidth`/`offheight`).
pub const MAX_WIDTH: usize = 640;
pub const MAX_HEIGHT: usize = 480;

/// An offscreen renderer of one scene at one frame size.
pub struct View {
    renderer: MjRenderer,
    pub width: usize,
    pub height: usize,
}

impl View {
    /// Opens the renderer, after [`probe`] has shown that this is safe.
    ///
    /// # Errors
    /// [`RenderError::Unavailable`] when the probe failed, [`RenderError::FrameSize`] for a
    /// size beyond the offscreen buffer.
    pub fn new(scene: &Scene, width: usize, height: usize) -> Result<View, RenderError> {
        check_size(width, height)?;
        probe(scene)?;
        open(scene, width, height)
    }

    /// Renders `env`'s current state (with its goal) and returns the RGB8 frame.
    ///
    /// # Errors
    /// [`RenderError::Gl`] when MuJoCo's renderer reports a failure.
    pub fn frame(&mut self, env: &mut FetchEnv) -> Result<&[u8], RenderError> {
        let goal = env.goal();
        let gl = |e: RendererError| RenderError::Gl(describe(&e));
        self.renderer.sync_data(env.mj_data_mut()).map_err(gl)?;
        let user = self.renderer.user_scene_mut();
        user.clear_geom();
        let r = crate::env::DISTANCE_THRESHOLD;
        // SAFETY: the decoration geom keeps mjv_initGeom's material, texture and object
        // ids (-1), so rendering indexes no model or context array through it.
        unsafe {
            user.try_create_geom(
                MjtGeom::mjGEOM_SPHERE,
                Some([r, r, r]),
                Some(goal),
                None,
                Some(GOAL_RGBA),
            )
        }
        .map_err(|e| RenderError::Gl(e.to_string()))?;
        self.renderer.render().map_err(gl)?;
        self.renderer
            .rgb_flat()
            .ok_or_else(|| RenderError::Gl("RGB rendering is disabled".into()))
    }
}

/// A renderer error with its cause (glutin's errors name what EGL lacked).
fn describe(e: &RendererError) -> String {
    match std::error::Error::source(e) {
        Some(cause) => format!("{e}: {cause}"),
        None => e.to_string(),
    }
}

fn check_size(width: usize, height: usize) -> Result<(), RenderError> {
    if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
        return Err(RenderError::FrameSize { width, height });
    }
    Ok(())
}

fn open(scene: &Scene, width: usize, height: usize) -> Result<View, RenderError> {
    let model = scene.model();
    let mut camera = MjvCamera::new_free(model);
    camera.lookat = CAMERA_LOOKAT;
    camera.distance = CAMERA_DISTANCE;
    camera.azimuth = CAMERA_AZIMUTH_DEG;
    camera.elevation = CAMERA_ELEVATION_DEG;
    // Only the geometry, textured: no site markers (the upstream model's fixed target and
    // the block's centre; `frame` draws the goal instead), and no joint, constraint,
    // contact or light decorations.
    let mut flags = [0; 31];
    for flag in [
        MjtVisFlag::mjVIS_TEXTURE,
        MjtVisFlag::mjVIS_STATIC,
        MjtVisFlag::mjVIS_SKIN,
    ] {
        flags[flag as usize] = 1;
    }
    let options = MjvOption {
        sitegroup: [0; 6],
        flags,
        ..MjvOption::default()
    };
    let renderer = MjRenderer::builder()
        .width(width as u32)
        .height(height as u32)
        .num_visual_user_geom(1)
        .camera(camera)
        .opts(options)
        .build(model)
        .map_err(|e| RenderError::Unavailable(describe(&e)))?;
    Ok(View {
        renderer,
        width,
        height,
    })
}

/// The probe's outcome, once per process (success or the reason for failure).
static PROBE: OnceLock<Result<(), String>> = OnceLock::new();

/// Checks in a child process that offscreen rendering works: it opens the renderer and
/// renders one frame of `scene`, so a missing EGL, a missing Mesa driver or a MuJoCo GL
/// error that would end the process becomes [`RenderError::Unavailable`].
///
/// # Errors
/// [`RenderError::Unavailable`] with the child's reason (its stderr or the signal).
pub fn probe(scene: &Scene) -> Result<(), RenderError> {
    PROBE
        .get_or_init(|| probe_in_child(scene))
        .clone()
        .map_err(RenderError::Unavailable)
}

/// Exit status of a child whose probe failed with a typed error (reason on its stderr).
const PROBE_FAILED: i32 = 3;

fn probe_in_child(scene: &Scene) -> Result<(), String> {
    let mut fds = [0i32; 2];
    // SAFETY: FFI; `fds` has room for the two descriptors pipe(2) writes.
    if unsafe { libc::pipe(fds.as_mut_ptr()) } != 0 {
        return Err(format!("pipe: {}", std::io::Error::last_os_error()));
    }
    let [read_fd, write_fd] = fds;
    // SAFETY: FFI. The child only runs the probe (no locks of other threads are taken: the
    // probe allocates and talks to EGL/MuJoCo, whose state the parent has not touched yet)
    // and leaves with _exit, running no destructors or atexit handlers of the parent.
    let pid = unsafe { libc::fork() };
    if pid < 0 {
        return Err(format!("fork: {}", std::io::Error::last_os_error()));
    }
    if pid == 0 {
        // SAFETY: FFI in the child: route stderr into the pipe, then end without unwinding.
        unsafe {
            libc::dup2(write_fd, 2);
            libc::close(read_fd);
        }
        let code = match render_one(scene) {
            Ok(()) => 0,
            Err(reason) => {
                eprintln!("{reason}");
                PROBE_FAILED
            }
        };
        // SAFETY: FFI; ends the child immediately.
        unsafe { libc::_exit(code) }
    }
    // SAFETY: FFI; the parent keeps only the read end.
    unsafe { libc::close(write_fd) };
    let output = read_all(read_fd);
    let mut status = 0;
    // SAFETY: FFI; waits for the child forked above.
    unsafe { libc::waitpid(pid, &mut status, 0) };
    let said = output.trim();
    if libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0 {
        Ok(())
    } else if libc::WIFSIGNALED(status) {
        Err(format!(
            "the probe was killed by signal {}: {said}",
            libc::WTERMSIG(status)
        ))
    } else {
        Err(if said.is_empty() {
            format!("the probe exited with status {}", libc::WEXITSTATUS(status))
        } else {
            said.to_string()
        })
    }
}

/// Reads `fd` to its end and closes it.
fn read_all(fd: i32) -> String {
    use std::io::Read;
    use std::os::fd::FromRawFd;
    // SAFETY: `fd` is the pipe's read end, owned here and closed when the file drops.
    let mut file = unsafe { std::fs::File::from_raw_fd(fd) };
    let mut text = String::new();
    let _ = file.read_to_string(&mut text);
    text
}

/// What the probe child does: a small renderer and one frame that is not uniform.
fn render_one(scene: &Scene) -> Result<(), String> {
    let mut view = open(scene, 64, 48).map_err(|e| match e {
        RenderError::Unavailable(reason) => reason,
        other => other.to_string(),
    })?;
    let mut env =
        FetchEnv::new(scene, Task::Rotated, RewardKind::Sparse).map_err(|e| e.to_string())?;
    env.reset_seeded(0);
    let rgb = view.frame(&mut env).map_err(|e| e.to_string())?;
    if rgb.chunks_exact(3).all(|p| p == &rgb[..3]) {
        return Err("the renderer produced a blank frame".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_sizes_outside_the_offscreen_buffer_are_refused() {
        for (width, height) in [(0, 10), (10, 0), (MAX_WIDTH + 1, 10), (4000, 10)] {
            let err = check_size(width, height).err();
            assert!(
                matches!(err, Some(RenderError::FrameSize { width: w, height: h })
                    if (w, h) == (width, height)),
                "{width}x{height}: {err:?}"
            );
        }
        let message = check_size(4000, 10).err().map(|e| e.to_string());
        assert!(
            message
                .as_deref()
                .is_some_and(|m| m.starts_with("frame size 4000x10: each side must be 1..=640")),
            "{message:?}"
        );
        assert!(check_size(MAX_WIDTH, MAX_HEIGHT).is_ok());
    }
}
