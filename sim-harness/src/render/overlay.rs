//! Drawing on RGB frames: the per-step status bar, the end-of-episode verdict and the title
//! card that separates episodes. Frames are tightly packed RGB8, row-major, top row first.

use super::font::{GLYPH_H, GLYPH_W, glyph_of, text_width};

/// Colours the overlay uses; the GIF encoder reserves exact palette entries for them.
pub const WHITE: [u8; 3] = [255, 255, 255];
pub const GREEN: [u8; 3] = [40, 200, 70];
pub const RED: [u8; 3] = [220, 50, 40];
pub const AMBER: [u8; 3] = [250, 190, 40];
pub const BAR: [u8; 3] = [24, 24, 28];
pub const OVERLAY_COLOURS: [[u8; 3]; 5] = [WHITE, GREEN, RED, AMBER, BAR];

/// A mutable view of one RGB frame.
pub struct Canvas<'a> {
    pub rgb: &'a mut [u8],
    pub width: usize,
    pub height: usize,
}

impl Canvas<'_> {
    /// Text scale for this frame size: one font pixel per 240 image columns.
    pub fn scale(&self) -> usize {
        (self.width / 240).max(1)
    }

    /// Fills a rectangle (clipped to the frame) with `colour` blended at `alpha` (0..=255).
    pub fn fill(&mut self, x: usize, y: usize, w: usize, h: usize, colour: [u8; 3], alpha: u16) {
        let (x1, y1) = ((x + w).min(self.width), (y + h).min(self.height));
        for row in y.min(y1)..y1 {
            for col in x.min(x1)..x1 {
                let p = 3 * (row * self.width + col);
                for (dst, &c) in self.rgb[p..p + 3].iter_mut().zip(&colour) {
                    let (old, new) = (u16::from(*dst), u16::from(c));
                    *dst = ((new * alpha + old * (255 - alpha)) / 255) as u8;
                }
            }
        }
    }

    /// Draws `text` with its top-left corner at (x, y), `scale` image pixels per font pixel.
    pub fn text(&mut self, x: usize, y: usize, scale: usize, text: &str, colour: [u8; 3]) {
        for (i, c) in text.chars().enumerate() {
            let Some(rows) = glyph_of(c) else { continue };
            let gx = x + i * (GLYPH_W + 1) * scale;
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..GLYPH_W {
                    if bits & (1 << (GLYPH_W - 1 - col)) != 0 {
                        self.fill(gx + col * scale, y + r * scale, scale, scale, colour, 255);
                    }
                }
            }
        }
    }

    /// Draws `text` centred horizontally with its top at `y`.
    pub fn text_centred(&mut self, y: usize, scale: usize, text: &str, colour: [u8; 3]) {
        let w = text_width(text) * scale;
        self.text(self.width.saturating_sub(w) / 2, y, scale, text, colour);
    }

    /// A frame of `thickness` pixels around the image below row `top`.
    pub fn border(&mut self, top: usize, thickness: usize, colour: [u8; 3]) {
        let (w, h) = (self.width, self.height);
        self.fill(0, top, w, thickness, colour, 255);
        self.fill(0, h.saturating_sub(thickness), w, thickness, colour, 255);
        self.fill(0, top, thickness, h, colour, 255);
        self.fill(w.saturating_sub(thickness), top, thickness, h, colour, 255);
    }
}

/// What the status bar of one frame says.
#[derive(Clone, Debug, PartialEq)]
pub struct Status {
    /// 1-based episode number and count.
    pub episode: (usize, usize),
    /// Control step shown (0 is the reset state) and the episode length.
    pub step: (usize, usize),
    /// The active behaviour and the arbiter's probability of it, when known.
    pub behaviour: Option<(&'static str, Option<f32>)>,
    /// The block is within the success threshold of the goal in this frame.
    pub success: bool,
}

/// Height in pixels of the status bar.
pub fn bar_height(canvas: &Canvas) -> usize {
    (GLYPH_H + 4) * canvas.scale()
}

/// The status bar across the top: episode, step, behaviour (probability), success.
pub fn status_bar(canvas: &mut Canvas, status: &Status) {
    let s = canvas.scale();
    let h = bar_height(canvas);
    let width = canvas.width;
    canvas.fill(0, 0, width, h, BAR, 200);
    let left = format!(
        "EP {}/{} STEP {:02}/{}",
        status.episode.0, status.episode.1, status.step.0, status.step.1
    );
    canvas.text(2 * s, 2 * s, s, &left, WHITE);
    let behaviour = match status.behaviour {
        Some((name, Some(p))) => format!("{name} {:.0}%", 100.0 * p),
        Some((name, None)) => name.to_string(),
        None => "-".to_string(),
    };
    let x = 2 * s + (text_width(&left) + GLYPH_W + 1) * s;
    canvas.text(x, 2 * s, s, &behaviour, AMBER);
    if status.success {
        let w = text_width("SUCCESS") * s;
        canvas.text(width.saturating_sub(w + 2 * s), 2 * s, s, "SUCCESS", GREEN);
    }
}

/// The verdict held over an episode's last frame: a coloured border (below the status
/// bar) and a large word.
pub fn verdict(canvas: &mut Canvas, success: bool) {
    let s = canvas.scale();
    let (colour, word) = if success {
        (GREEN, "SUCCESS")
    } else {
        (RED, "FAILED")
    };
    let top = bar_height(canvas);
    canvas.border(top, 3 * s, colour);
    let big = (3 * s).min(canvas.width / (text_width(word) + 2)).max(1);
    let y = canvas.height.saturating_sub((GLYPH_H + 6) * big);
    let w = text_width(word) * big;
    let x = canvas.width.saturating_sub(w) / 2;
    canvas.fill(
        x.saturating_sub(big),
        y.saturating_sub(big),
        w + big,
        (GLYPH_H + 2) * big,
        BAR,
        200,
    );
    canvas.text_centred(y, big, word, colour);
}

/// The title card before an episode: the initial scene darkened, and `lines` centred.
pub fn title_card(canvas: &mut Canvas, lines: &[String]) {
    let s = canvas.scale();
    let (w, h) = (canvas.width, canvas.height);
    canvas.fill(0, 0, w, h, BAR, 170);
    let line_h = (GLYPH_H + 5) * 2 * s;
    let top = h.saturating_sub(line_h * lines.len()) / 2;
    for (i, line) in lines.iter().enumerate() {
        let wanted = if i == 0 { 3 * s } else { 2 * s };
        let scale = wanted.min(w / (text_width(line) + 2)).max(1);
        canvas.text_centred(
            top + i * line_h,
            scale,
            line,
            if i == 0 { AMBER } else { WHITE },
        );
    }
}
