//! Frame sinks: a looping GIF, a directory of PNG frames, or an MP4 through an `ffmpeg`
//! binary. Nothing appears at the output path until every frame is encoded: the GIF and
//! the MP4 are built in memory and written with [`atomic_file::write`]; PNG frames go to a
//! hidden sibling directory that is renamed into place. A sink dropped unfinished leaves
//! nothing behind.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use super::RenderError;
use super::overlay::OVERLAY_COLOURS;

/// Frames per second of every output: one frame per 25 Hz control step.
pub const FPS: u16 = 25;

/// The output format, chosen by the path: `.gif`, `.mp4`, anything else a directory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Gif,
    Mp4,
    PngDir,
}

impl Format {
    pub fn of(path: &Path) -> Format {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("gif") => Format::Gif,
            Some(e) if e.eq_ignore_ascii_case("mp4") => Format::Mp4,
            _ => Format::PngDir,
        }
    }
}

/// Receives RGB8 frames of one fixed size.
pub trait FrameSink {
    /// Encodes one frame (`3 · width · height` bytes, top row first).
    ///
    /// # Errors
    /// An encoder or I/O failure, naming the output path.
    fn push(&mut self, rgb: &[u8]) -> Result<(), RenderError>;
    /// Completes the output and moves it into place.
    ///
    /// # Errors
    /// An encoder or I/O failure, naming the output path.
    fn finish(self: Box<Self>) -> Result<(), RenderError>;
    /// A hint before the first frame: frames whose colours the output should represent
    /// well (the GIF learns its palette from them). Ignored by true-colour outputs.
    fn learn_palette(&mut self, _frames: &[&[u8]]) {}
}

/// Opens the sink for `path`'s format; checks up front what can be checked (an `ffmpeg`
/// on PATH, a PNG directory that is absent or empty) so a run fails before it renders.
///
/// # Errors
/// [`RenderError::FfmpegMissing`], [`RenderError::OutputExists`],
/// [`RenderError::NoDirectoryName`], [`RenderError::GifTooLarge`], or an I/O error.
pub fn open(path: &Path, width: usize, height: usize) -> Result<Box<dyn FrameSink>, RenderError> {
    Ok(match Format::of(path) {
        Format::Gif => Box::new(GifSink::new(path, width, height)?),
        Format::Mp4 => Box::new(Mp4Sink::new(path, width, height)?),
        Format::PngDir => Box::new(PngDirSink::new(path, width, height)?),
    })
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> RenderError + '_ {
    move |source| RenderError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), RenderError> {
    atomic_file::write(path, bytes).map_err(|e| RenderError::Io {
        path: e.path,
        source: e.source,
    })
}

/// Palette entries from the first frame (the rest: overlay colours and transparency).
const SCENE_COLOURS: usize = 256 - OVERLAY_COLOURS.len() - 1;
const TRANSPARENT: u8 = 255;

/// A GIF with one global palette learnt from the first frame (NeuQuant) plus exact overlay
/// colours; each later frame stores only the rectangle that changed, with unchanged pixels
/// transparent, which keeps a mostly static scene small and fast to encode.
pub struct GifSink {
    path: PathBuf,
    width: usize,
    height: usize,
    encoder: Option<gif::Encoder<Vec<u8>>>,
    /// Palette index of every 5-bit-per-channel colour.
    lut: Vec<u8>,
    previous: Vec<u8>,
    indices: Vec<u8>,
}

impl GifSink {
    fn new(path: &Path, width: usize, height: usize) -> Result<GifSink, RenderError> {
        if width > usize::from(u16::MAX) || height > usize::from(u16::MAX) {
            return Err(RenderError::GifTooLarge { width, height });
        }
        Ok(GifSink {
            path: path.to_path_buf(),
            width,
            height,
            encoder: None,
            lut: Vec::new(),
            previous: Vec::new(),
            indices: vec![0; width * height],
        })
    }

    fn gif_err(&self, e: gif::EncodingError) -> RenderError {
        RenderError::Encode {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    /// Learns the palette from `frames` and opens the encoder.
    fn start(&mut self, frames: &[&[u8]]) -> Result<(), RenderError> {
        let rgba: Vec<u8> = frames
            .iter()
            .flat_map(|f| f.chunks_exact(3))
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
        let quant = color_quant::NeuQuant::new(10, SCENE_COLOURS, &rgba);
        let mut palette = quant.color_map_rgb();
        palette.resize(3 * SCENE_COLOURS, 0);
        for c in OVERLAY_COLOURS {
            palette.extend_from_slice(&c);
        }
        palette.extend_from_slice(&[0, 0, 0]);
        self.lut = (0..32 * 32 * 32)
            .map(|i| nearest(&palette[..3 * (256 - 1)], lut_colour(i)))
            .collect();
        let (w, h) = (self.width as u16, self.height as u16);
        let mut encoder =
            gif::Encoder::new(Vec::new(), w, h, &palette).map_err(|e| self.gif_err(e))?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| self.gif_err(e))?;
        self.encoder = Some(encoder);
        Ok(())
    }
}

/// The centre of 5-bit LUT cell `i` as RGB8.
fn lut_colour(i: usize) -> [u8; 3] {
    let c = |v: usize| ((v << 3) | 4) as u8;
    [c(i >> 10), c((i >> 5) & 31), c(i & 31)]
}

fn lut_index(p: &[u8]) -> usize {
    (usize::from(p[0] >> 3) << 10) | (usize::from(p[1] >> 3) << 5) | usize::from(p[2] >> 3)
}

/// Index of the palette colour nearest to `c` (squared RGB distance).
fn nearest(palette: &[u8], c: [u8; 3]) -> u8 {
    let d = |p: &[u8]| -> i32 {
        (0..3)
            .map(|k| (i32::from(p[k]) - i32::from(c[k])).pow(2))
            .sum()
    };
    let best = palette
        .chunks_exact(3)
        .enumerate()
        .min_by_key(|(_, p)| d(p))
        .map_or(0, |(i, _)| i);
    best as u8
}

impl FrameSink for GifSink {
    fn learn_palette(&mut self, frames: &[&[u8]]) {
        if self.encoder.is_none() {
            // An error here recurs, and is reported, at the first push.
            let _ = self.start(frames);
        }
    }

    fn push(&mut self, rgb: &[u8]) -> Result<(), RenderError> {
        if self.encoder.is_none() {
            self.start(&[rgb])?;
        }
        for (dst, p) in self.indices.iter_mut().zip(rgb.chunks_exact(3)) {
            *dst = self.lut[lut_index(p)];
        }
        let frame = if self.previous.is_empty() {
            gif::Frame {
                width: self.width as u16,
                height: self.height as u16,
                buffer: std::borrow::Cow::Borrowed(&self.indices),
                delay: 100 / FPS,
                ..gif::Frame::default()
            }
        } else {
            delta_frame(&self.previous, &self.indices, self.width, self.height)
        };
        let result = match self.encoder.as_mut() {
            Some(encoder) => encoder.write_frame(&frame),
            None => Ok(()),
        };
        drop(frame);
        result.map_err(|e| self.gif_err(e))?;
        std::mem::swap(&mut self.previous, &mut self.indices);
        if self.indices.len() != self.previous.len() {
            self.indices = vec![0; self.previous.len()];
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), RenderError> {
        let encoder = self.encoder.take().ok_or_else(|| RenderError::Encode {
            path: self.path.clone(),
            reason: "no frames".into(),
        })?;
        let bytes = encoder.into_inner().map_err(|e| self.gif_err(e))?;
        write_atomically(&self.path, &bytes)
    }
}

/// The smallest rectangle holding every pixel that changed from `previous` to `current`,
/// unchanged pixels transparent.
fn delta_frame<'a>(previous: &[u8], current: &[u8], width: usize, height: usize) -> gif::Frame<'a> {
    let (mut x0, mut y0, mut x1, mut y1) = (width, height, 0, 0);
    for y in 0..height {
        let row = y * width..(y + 1) * width;
        let (a, b) = (&previous[row.clone()], &current[row]);
        if a == b {
            continue;
        }
        let first = a.iter().zip(b).position(|(p, q)| p != q).unwrap_or(0);
        let last = width
            - 1
            - a.iter()
                .rev()
                .zip(b.iter().rev())
                .position(|(p, q)| p != q)
                .unwrap_or(0);
        (x0, x1, y0, y1) = (x0.min(first), x1.max(last), y0.min(y), y);
    }
    if x0 > x1 {
        (x0, y0, x1, y1) = (0, 0, 0, 0);
    }
    let mut buffer = Vec::with_capacity((x1 - x0 + 1) * (y1 - y0 + 1));
    for y in y0..=y1 {
        for x in x0..=x1 {
            let i = y * width + x;
            buffer.push(if previous[i] == current[i] {
                TRANSPARENT
            } else {
                current[i]
            });
        }
    }
    gif::Frame {
        left: x0 as u16,
        top: y0 as u16,
        width: (x1 - x0 + 1) as u16,
        height: (y1 - y0 + 1) as u16,
        buffer: std::borrow::Cow::Owned(buffer),
        transparent: Some(TRANSPARENT),
        delay: 100 / FPS,
        ..gif::Frame::default()
    }
}

/// PNG frames `frame-00000.png`, ... in a hidden sibling directory, renamed into place.
pub struct PngDirSink {
    path: PathBuf,
    partial: PathBuf,
    width: usize,
    height: usize,
    count: usize,
    done: bool,
}

impl PngDirSink {
    fn new(path: &Path, width: usize, height: usize) -> Result<PngDirSink, RenderError> {
        if let Ok(mut entries) = std::fs::read_dir(path) {
            if entries.next().is_some() {
                return Err(RenderError::OutputExists(path.to_path_buf()));
            }
        } else if path.exists() {
            return Err(RenderError::OutputExists(path.to_path_buf()));
        }
        let name = path
            .file_name()
            .ok_or_else(|| RenderError::NoDirectoryName(path.to_path_buf()))?;
        let partial = path.with_file_name(format!(
            ".{}.partial-{}",
            name.to_string_lossy(),
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&partial);
        std::fs::create_dir_all(&partial).map_err(io(&partial))?;
        Ok(PngDirSink {
            path: path.to_path_buf(),
            partial,
            width,
            height,
            count: 0,
            done: false,
        })
    }
}

/// Encodes one RGB8 frame as PNG (fast compression: frames are numerous and short-lived).
pub fn encode_png(rgb: &[u8], width: usize, height: usize) -> Result<Vec<u8>, png::EncodingError> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width as u32, height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(bytes)
}

impl FrameSink for PngDirSink {
    fn push(&mut self, rgb: &[u8]) -> Result<(), RenderError> {
        let file = self.partial.join(format!("frame-{:05}.png", self.count));
        let bytes = encode_png(rgb, self.width, self.height).map_err(|e| RenderError::Encode {
            path: file.clone(),
            reason: e.to_string(),
        })?;
        std::fs::write(&file, bytes).map_err(io(&file))?;
        self.count += 1;
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), RenderError> {
        if self.path.is_dir() {
            // Checked empty when the sink opened; rename(2) replaces an empty directory.
            std::fs::remove_dir(&self.path).map_err(io(&self.path))?;
        }
        std::fs::rename(&self.partial, &self.path).map_err(io(&self.path))?;
        self.done = true;
        Ok(())
    }
}

impl Drop for PngDirSink {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_dir_all(&self.partial);
        }
    }
}

/// The first `ffmpeg` executable on PATH.
pub fn find_ffmpeg() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join("ffmpeg"))
        .find(|p| p.is_file())
}

/// Raw RGB frames piped to `ffmpeg` (H.264 or its default MP4 codec), whose fragmented MP4
/// output is collected from its stdout and written atomically.
pub struct Mp4Sink {
    path: PathBuf,
    child: Child,
    reader: Option<std::thread::JoinHandle<std::io::Result<Vec<u8>>>>,
}

impl Mp4Sink {
    fn new(path: &Path, width: usize, height: usize) -> Result<Mp4Sink, RenderError> {
        let ffmpeg = find_ffmpeg().ok_or(RenderError::FfmpegMissing)?;
        let mut child = Command::new(&ffmpeg)
            .args(["-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-video_size", &format!("{width}x{height}")])
            .args(["-framerate", &FPS.to_string(), "-i", "-"])
            .args([
                "-vf",
                "pad=ceil(iw/2)*2:ceil(ih/2)*2",
                "-pix_fmt",
                "yuv420p",
            ])
            .args(["-movflags", "frag_keyframe+empty_moov", "-f", "mp4", "-"])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .map_err(io(&ffmpeg))?;
        let mut stdout = child.stdout.take().ok_or(RenderError::FfmpegMissing)?;
        let reader = std::thread::spawn(move || {
            let mut bytes = Vec::new();
            stdout.read_to_end(&mut bytes).map(|_| bytes)
        });
        Ok(Mp4Sink {
            path: path.to_path_buf(),
            child,
            reader: Some(reader),
        })
    }

    fn failed(&self, reason: String) -> RenderError {
        RenderError::Encode {
            path: self.path.clone(),
            reason: format!("ffmpeg: {reason}"),
        }
    }
}

impl FrameSink for Mp4Sink {
    fn push(&mut self, rgb: &[u8]) -> Result<(), RenderError> {
        let written = match self.child.stdin.as_mut() {
            Some(stdin) => stdin.write_all(rgb).map_err(|e| e.to_string()),
            None => Err("stdin closed".to_string()),
        };
        written.map_err(|reason| self.failed(reason))
    }

    fn finish(mut self: Box<Self>) -> Result<(), RenderError> {
        drop(self.child.stdin.take());
        let status = self.child.wait().map_err(|e| self.failed(e.to_string()))?;
        let bytes = match self.reader.take().map(|r| r.join()) {
            Some(Ok(Ok(bytes))) => bytes,
            _ => return Err(self.failed("reading its output failed".into())),
        };
        if !status.success() || bytes.is_empty() {
            return Err(self.failed(format!("exited with {status}")));
        }
        write_atomically(&self.path, &bytes)
    }
}

impl Drop for Mp4Sink {
    fn drop(&mut self) {
        if self.reader.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gif_side_beyond_16_bits_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("a.gif");
        let err = open(&path, 70_000, 1).err();
        assert!(
            matches!(
                err,
                Some(RenderError::GifTooLarge {
                    width: 70_000,
                    height: 1
                })
            ),
            "{err:?}"
        );
        assert!(!path.exists());
    }

    #[test]
    fn a_path_without_a_file_name_names_no_directory() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("missing").join("..");
        let err = open(&path, 8, 8).err();
        assert!(
            matches!(&err, Some(RenderError::NoDirectoryName(p)) if *p == path),
            "{err:?}"
        );
        let message = err.map(|e| e.to_string()).unwrap_or_default();
        assert!(
            message.ends_with(
                "names no directory; give a new directory for the PNG frames (or F.gif, F.mp4)"
            ),
            "{message}"
        );
    }
}
