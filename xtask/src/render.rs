//! Offscreen rendering support: the Debian packages MuJoCo's EGL renderer needs at run time
//! (checked, and installed when running as root), and the demo's GIF. Rendering is optional:
//! everything else works without it, so a failure here is a warning, never an error.

use std::path::Path;
use std::process::Command;

/// The run-time libraries of offscreen rendering: EGL (glvnd), Mesa's EGL vendor library,
/// its DRI/llvmpipe software driver, and GBM.
pub const PACKAGES: [&str; 4] = ["libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libgbm1"];

/// Checks the packages (installing missing ones when running as root on Debian, printing
/// the exact command otherwise), then that an OpenGL context on an EGL pbuffer really opens.
/// Never fails: rendering is optional.
pub fn ensure_offscreen() {
    install_missing_packages();
    match probe() {
        Ok(renderer) => println!("xtask: setup: offscreen rendering works ({renderer})"),
        Err(why) => println!(
            "xtask: setup: warning: offscreen rendering does not work here: {why}\n  \
             (everything but `sim-harness render` and `trainer eval --render` works without it)"
        ),
    }
}

fn install_missing_packages() {
    let Some(missing) = missing_packages() else {
        println!(
            "xtask: setup: not a dpkg system; offscreen rendering needs EGL and Mesa \
             (Debian: {})",
            PACKAGES.join(" ")
        );
        return;
    };
    if missing.is_empty() {
        return;
    }
    let install = format!(
        "apt-get update && apt-get install -y --no-install-recommends {}",
        missing.join(" ")
    );
    if !crate::is_root() {
        println!(
            "xtask: setup: warning: offscreen rendering needs {}; install them with\n  sudo sh -c '{install}'",
            missing.join(" ")
        );
        return;
    }
    println!(
        "xtask: setup: installing {} for offscreen rendering",
        missing.join(" ")
    );
    let ok = Command::new("sh")
        .args(["-c", &install])
        .env("DEBIAN_FRONTEND", "noninteractive")
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        println!("xtask: setup: warning: `{install}` failed");
    }
}

/// Opens an OpenGL context on an EGL pbuffer of an EGL device, as MuJoCo's renderer does
/// (through Python's ctypes: Python is required by setup anyway, and nothing needs to be
/// built); returns the GL renderer's name.
fn probe() -> Result<String, String> {
    let output = Command::new("python3")
        .args(["-c", EGL_PROBE])
        .output()
        .map_err(|e| format!("cannot run python3: {e}"))?;
    if output.status.success() {
        Ok(String::from_utf8_lossy(&output.stdout).trim().to_string())
    } else {
        Err(String::from_utf8_lossy(&output.stderr).trim().to_string())
    }
}

/// The probe: EGL devices, a pbuffer config with OpenGL, a context made current, and the
/// renderer string (`llvmpipe ...` on CPU-only machines).
const EGL_PROBE: &str = r#"import ctypes as C, sys
try:
    egl = C.CDLL("libEGL.so.1")
except OSError as e:
    sys.exit("libEGL.so.1 cannot be loaded: %s" % e)
egl.eglGetProcAddress.restype = C.c_void_p
egl.eglGetProcAddress.argtypes = [C.c_char_p]
def fn(name, res, *args):
    p = egl.eglGetProcAddress(name.encode())
    if not p:
        sys.exit("EGL lacks %s" % name)
    return C.CFUNCTYPE(res, *args)(p)
V = C.c_void_p
query = fn("eglQueryDevicesEXT", C.c_uint, C.c_int, C.POINTER(V), C.POINTER(C.c_int))
display = fn("eglGetPlatformDisplayEXT", V, C.c_uint, V, V)
init = fn("eglInitialize", C.c_uint, V, V, V)
choose = fn("eglChooseConfig", C.c_uint, V, C.POINTER(C.c_int), C.POINTER(V), C.c_int, C.POINTER(C.c_int))
bind = fn("eglBindAPI", C.c_uint, C.c_uint)
context = fn("eglCreateContext", V, V, V, V, V)
pbuffer = fn("eglCreatePbufferSurface", V, V, V, C.POINTER(C.c_int))
current = fn("eglMakeCurrent", C.c_uint, V, V, V, V)
devices, n = (V * 16)(), C.c_int(0)
if not query(16, devices, C.byref(n)) or n.value == 0:
    sys.exit("EGL reports no device")
attrs = (C.c_int * 7)(0x3033, 0x1, 0x3040, 0x8, 0x3025, 24, 0x3038)  # PBUFFER, OPENGL, depth 24
size = (C.c_int * 5)(0x3057, 64, 0x3056, 48, 0x3038)
for i in range(n.value):
    d = display(0x313F, devices[i], None)
    cfg, found = V(), C.c_int(0)
    if not d or not init(d, None, None):
        continue
    if not choose(d, attrs, C.byref(cfg), 1, C.byref(found)) or found.value == 0:
        continue
    if not bind(0x30A2):
        continue
    ctx = context(d, cfg, None, None)
    surf = pbuffer(d, cfg, size)
    if ctx and surf and current(d, surf, surf, ctx):
        gl_string = fn("glGetString", C.c_char_p, C.c_uint)
        print((gl_string(0x1F01) or b"unknown renderer").decode())
        sys.exit(0)
sys.exit("no EGL device opened an OpenGL pbuffer context")
"#;

/// The packages of [`PACKAGES`] that dpkg does not report installed, or `None` without dpkg.
fn missing_packages() -> Option<Vec<&'static str>> {
    let output = Command::new("dpkg-query")
        .args(["-W", "-f=${Package} ${db:Status-Status}\\n"])
        .args(PACKAGES)
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&output.stdout);
    let installed = |p: &str| {
        text.lines().any(|l| {
            let mut parts = l.split_whitespace();
            let name = parts.next().unwrap_or("");
            (name == p || name.starts_with(&format!("{p}:"))) && parts.next() == Some("installed")
        })
    };
    Some(PACKAGES.into_iter().filter(|p| !installed(p)).collect())
}

/// The demo's GIF: three episodes of the demo's int8 blob at 480 × 360. A failure (no EGL
/// here) is reported and the demo goes on.
pub fn demo_gif(harness: &Path, blob: &str, out: &str, root: &Path) {
    let args = [
        "render",
        "--blob",
        blob,
        "--episodes",
        "3",
        "--seed",
        "7",
        "--width",
        "480",
        "--height",
        "360",
        "--out",
        out,
    ];
    println!("xtask: {} {}", harness.display(), args.join(" "));
    let ok = Command::new(harness)
        .args(args)
        .current_dir(root)
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        println!(
            "xtask: demo: warning: rendering failed (see above); the demo goes on without {out}"
        );
    }
}
