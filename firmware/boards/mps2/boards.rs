// The emulated boards of the board crate, in one place: `xtask` (builds and measures
// images) and `sim-harness` (`--controller qemu:<board>`) both `include!` this file, so a
// board is added here once. Plain data, no dependencies; not part of the board crate.

/// One emulated board: how to build for it and how QEMU runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Board {
    /// Name on the command line (`qemu:<name>`) and in image file names.
    pub name: &'static str,
    /// QEMU's `-machine`.
    pub machine: &'static str,
    /// QEMU's `-cpu`, and the build's `-C target-cpu`.
    pub cpu: &'static str,
    /// Rust target triple.
    pub triple: &'static str,
    /// Whether the board has the CMSDK UART the link image drives (otherwise only the
    /// measurement image is built for it).
    pub link: bool,
}

/// Every board, link boards first.
pub const BOARDS: [Board; 4] = [
    Board {
        name: "mps2-an386",
        machine: "mps2-an386",
        cpu: "cortex-m4",
        triple: "thumbv7em-none-eabihf",
        link: true,
    },
    Board {
        name: "mps2-an500",
        machine: "mps2-an500",
        cpu: "cortex-m7",
        triple: "thumbv7em-none-eabihf",
        link: true,
    },
    Board {
        name: "mps2-an385",
        machine: "mps2-an385",
        cpu: "cortex-m3",
        triple: "thumbv7m-none-eabi",
        link: true,
    },
    Board {
        name: "microbit",
        machine: "microbit",
        cpu: "cortex-m0",
        triple: "thumbv6m-none-eabi",
        link: false,
    },
];
