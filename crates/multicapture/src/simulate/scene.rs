//! Scenes: loading images and charts, the sensor window, the black border
//! (the mask of the paper's `main.m`) and sampling the scene at a (possibly
//! fractional) position (the `scene(pos(1):pos(1)+R-1, ...)` of the appendix
//! function `createChargeDistribution`).
//!
//! # Scene levels
//!
//! A scene is an array of *levels*, full scale 255: 8-bit images as they are,
//! 16-bit images divided by 257 (so 65535 maps to 255 and `photons_per_level`
//! means the same for both), color images converted to luma the way MATLAB's
//! `rgb2gray` does (Rec. 601 weights `0.298936, 0.587043, 0.114021`, the first
//! row of the inverse NTSC matrix, rounded back to the image's integer type),
//! so `lena_color_512` gives exactly the gray `lena.png`. Alpha is ignored.
//! A colour scene ([`load_image_rgb`], for the colour simulator) keeps R, G
//! and B at the same levels (a gray image replicated).
//!
//! # Sampling
//!
//! The window seen at a capture with scene position `p = (drow, dcol)` is the
//! one at `pos0 - p` (the paper's `pos = support - positions(tp,:)`): sensor
//! pixel `(i, j)` (0-based) sees scene coordinate `(row0 + i - drow, col0 + j -
//! dcol)`, where `(row0, col0)` is the window's 0-based top-left. So a positive
//! position moves scene content down / right on the sensor. Outside the image
//! the scene is black (0).
//!
//! Integer positions take pixels exactly. Fractional positions interpolate
//! bilinearly: this is exactly what a sensor pixel (a unit square) collects
//! from a scene that is piecewise constant over the image's pixel squares, so
//! it conserves the flux. Its price is smoothing that depends on the
//! sub-pixel phase: at a half-pixel shift it averages two neighbours (a
//! `[1/2, 1/2]` filter, response `cos(pi f)` at `f` cycles per pixel, zero at
//! Nyquist), at integer shifts none. A 2x2 checker at a half-pixel shift loses
//! half its contrast.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayView2};

use super::charts::Chart;
use crate::error::{Error, Result};

/// Where the scene comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum SceneSpec {
    /// An image file: PNG, JPEG or TIFF (8/16-bit gray or RGB).
    File(PathBuf),
    /// A built-in chart.
    Chart(Chart),
    /// A scene that changes over time: a folder of frames (PNG or TIFF, same
    /// size, natural order), frame `k` seen during capture `k` (see
    /// [`load_scene_frames`] and [`super::simulate_frames`]).
    Frames(PathBuf),
    /// A chart or image at another size, `SCENE@ROWSxCOLS`: a chart is
    /// rendered at that size ([`Chart::render_at`]), an image resampled to
    /// it ([`resample`]).
    Sized {
        /// The chart or image.
        scene: Box<SceneSpec>,
        /// Rows of the scene.
        rows: usize,
        /// Columns of the scene.
        cols: usize,
    },
}

/// The `ROWSxCOLS` of a `SCENE@ROWSxCOLS`, if `s` ends in one.
fn split_size(s: &str) -> Option<(&str, usize, usize)> {
    let (scene, size) = s.rsplit_once('@')?;
    let (r, c) = size.split_once('x')?;
    Some((scene, r.parse().ok()?, c.parse().ok()?))
}

impl SceneSpec {
    /// Parses `chart:NAME` (see [`Chart`]) or an image path, either
    /// optionally followed by `@ROWSxCOLS` for another size (see
    /// [`SceneSpec::Sized`]; a file whose own name ends so is taken as it is).
    pub fn parse(s: &str) -> Result<Self> {
        if let Some((scene, rows, cols)) = split_size(s)
            && !Path::new(s).exists()
        {
            if rows == 0 || cols == 0 {
                return Err(Error::param(
                    "scene",
                    format!("{s}: a size of {rows}x{cols}; valid: ROWSxCOLS of at least 1x1"),
                ));
            }
            return Ok(SceneSpec::Sized {
                scene: Box::new(SceneSpec::parse(scene)?),
                rows,
                cols,
            });
        }
        if let Some(name) = s.strip_prefix("chart:") {
            Ok(SceneSpec::Chart(name.parse()?))
        } else if s.is_empty() {
            Err(Error::param(
                "scene",
                format!(
                    "empty; give an image path (PNG, JPEG, TIFF) or chart:NAME with NAME one of {}",
                    Chart::valid_names()
                ),
            ))
        } else {
            Ok(SceneSpec::File(PathBuf::from(s)))
        }
    }
}

/// Loads the scene in scene levels (full scale 255), axis order (row, col).
pub fn load_scene(spec: &SceneSpec) -> Result<Array2<f64>> {
    match spec {
        SceneSpec::File(path) => load_image(path),
        SceneSpec::Chart(chart) => Ok(chart.render()),
        SceneSpec::Sized { scene, rows, cols } => {
            crate::limits::check_memory(
                format!("a scene of {rows}x{cols} pixels"),
                crate::limits::array_bytes(&[*rows, *cols], 2 * std::mem::size_of::<f64>()),
            )?;
            match scene.as_ref() {
                SceneSpec::Chart(chart) => Ok(chart.render_at(*rows, *cols)),
                SceneSpec::File(path) => Ok(resample(&load_image(path)?, *rows, *cols)),
                other => Err(Error::param(
                    "scene",
                    format!("{other:?}: valid with @ROWSxCOLS: an image or chart:NAME"),
                )),
            }
        }
        SceneSpec::Frames(dir) => Err(Error::param(
            "scene",
            format!(
                "{} is a folder of frames, a scene that changes over time; valid here: one image or chart (load frames with load_scene_frames)",
                dir.display()
            ),
        )),
    }
}

/// Loads a folder of scene frames in natural file order (`frame2` before
/// `frame10`; `.png`, `.tif`, `.tiff`, hidden files skipped), each in scene
/// levels like [`load_image`]. Errors when the folder holds no frame or the
/// frames differ in size (naming the first that differs).
pub fn load_scene_frames(dir: &Path) -> Result<Vec<Array2<f64>>> {
    load_frames(dir, load_image, |f| f.dim())
}

/// [`load_scene_frames`] in colour: each frame's R, G, B levels
/// ([`load_image_rgb`]).
pub fn load_scene_frames_rgb(dir: &Path) -> Result<Vec<[Array2<f64>; 3]>> {
    load_frames(dir, load_image_rgb, |f| f[0].dim())
}

/// The frames of `dir` through `load`, checked to be of one size (`dim`).
fn load_frames<T>(
    dir: &Path,
    load: impl Fn(&Path) -> Result<T>,
    dim: impl Fn(&T) -> (usize, usize),
) -> Result<Vec<T>> {
    let files = crate::io::stack_file::frame_files(dir)?;
    if files.is_empty() {
        return Err(Error::format(
            dir,
            "no scene frames: the folder holds no .png, .tif or .tiff file (one image per capture)",
        ));
    }
    let frames: Vec<T> = files.iter().map(|f| load(f)).collect::<Result<_>>()?;
    let first = dim(&frames[0]);
    for (f, frame) in files.iter().zip(&frames) {
        let d = dim(frame);
        if d != first {
            return Err(Error::format(
                f,
                format!(
                    "is {}x{} but the first frame ({}) is {}x{}; valid: every frame the same size",
                    d.0,
                    d.1,
                    files[0].display(),
                    first.0,
                    first.1
                ),
            ));
        }
    }
    Ok(frames)
}

/// MATLAB `rgb2gray` weights: the first row of `inv([1 0.956 0.621; 1 -0.272
/// -0.647; 1 -1.106 1.703])`.
pub(crate) const LUMA: [f64; 3] = [
    0.298_936_021_293_775,
    0.587_043_074_451_121,
    0.114_020_904_255_103,
];

/// Luma of an RGB triple in the image's integer type, rounded and clipped
/// to `[0, max]` like MATLAB's `imlincomb` for integer classes.
fn luma(rgb: [f64; 3], max: f64) -> f64 {
    let y = LUMA[0] * rgb[0] + LUMA[1] * rgb[1] + LUMA[2] * rgb[2];
    y.round().clamp(0.0, max)
}

/// An image file's samples: `channels` interleaved per pixel (1 gray, 2
/// gray + alpha, 3 RGB, 4 RGBA), unsigned integers of full scale `max`.
struct Samples<T> {
    width: usize,
    height: usize,
    channels: usize,
    max: f64,
    data: Vec<T>,
}

/// 8- or 16-bit samples.
enum AnySamples {
    U8(Samples<u8>),
    U16(Samples<u16>),
}

impl<T: Copy + Into<f64>> Samples<T> {
    /// Checks the sample count and the memory for `planes` planes of f64.
    fn check(&self, path: &Path, planes: usize) -> Result<()> {
        let (width, height, channels) = (self.width, self.height, self.channels);
        crate::limits::check_memory(
            format!("{}: a scene of {width}x{height} pixels", path.display()),
            crate::limits::array_bytes(&[width, height, planes], std::mem::size_of::<f64>()),
        )?;
        let want = width
            .checked_mul(height)
            .and_then(|p| p.checked_mul(channels));
        if want != Some(self.data.len()) {
            return Err(Error::format(
                path,
                format!(
                    "{} samples for a {width}x{height} image with {channels} channels",
                    self.data.len()
                ),
            ));
        }
        Ok(())
    }

    /// The pixel at `(r, c)`.
    fn px(&self, r: usize, c: usize) -> &[T] {
        &self.data[(r * self.width + c) * self.channels..][..self.channels]
    }

    /// 8-bit images are used as they are; 16-bit ones are divided by 257.
    fn divisor(&self) -> f64 {
        if self.max > 255.0 { 257.0 } else { 1.0 }
    }

    /// Scene levels: gray as it is, colour as its luma ([`luma`]).
    fn levels(&self, path: &Path) -> Result<Array2<f64>> {
        self.check(path, 1)?;
        let divisor = self.divisor();
        Ok(Array2::from_shape_fn(
            (self.height, self.width),
            |(r, c)| {
                let px = self.px(r, c);
                let v = if self.channels >= 3 {
                    luma([px[0].into(), px[1].into(), px[2].into()], self.max)
                } else {
                    px[0].into()
                };
                if divisor == 1.0 { v } else { v / divisor }
            },
        ))
    }

    /// R, G, B scene levels (gray replicated, alpha dropped).
    fn rgb_levels(&self, path: &Path) -> Result<[Array2<f64>; 3]> {
        self.check(path, 3)?;
        let divisor = self.divisor();
        let colour = self.channels >= 3;
        Ok(std::array::from_fn(|ch| {
            Array2::from_shape_fn((self.height, self.width), |(r, c)| {
                let v: f64 = self.px(r, c)[if colour { ch } else { 0 }].into();
                v / divisor
            })
        }))
    }
}

/// Decodes an image file's samples. The format is found from the content
/// (TIFF by its magic number, everything else through the `image` crate).
fn decode_samples(path: &Path) -> Result<AnySamples> {
    let bytes = crate::io::read_capped(
        path,
        crate::limits::max_memory_bytes()?,
        "an image file (the memory limit bounds it)",
    )?;
    let is_tiff = bytes.len() >= 4
        && matches!(
            &bytes[..4],
            [b'I', b'I', 42, 0] | [b'M', b'M', 0, 42] | [b'I', b'I', 43, 0] | [b'M', b'M', 0, 43]
        );
    if is_tiff {
        decode_tiff(path, &bytes)
    } else {
        decode_other(path, &bytes)
    }
}

/// Loads an image file as scene levels (PNG, JPEG or TIFF; 8- or 16-bit
/// gray or RGB, with or without alpha; colour as its luma).
pub fn load_image(path: &Path) -> Result<Array2<f64>> {
    match decode_samples(path)? {
        AnySamples::U8(s) => s.levels(path),
        AnySamples::U16(s) => s.levels(path),
    }
}

/// Loads an image file as R, G, B scene levels, each `(rows, cols)`: the
/// formats of [`load_image`], a gray image replicated into the three
/// channels, 16-bit values divided by 257 as for gray.
pub fn load_image_rgb(path: &Path) -> Result<[Array2<f64>; 3]> {
    match decode_samples(path)? {
        AnySamples::U8(s) => s.rgb_levels(path),
        AnySamples::U16(s) => s.rgb_levels(path),
    }
}

fn decode_tiff(path: &Path, bytes: &[u8]) -> Result<AnySamples> {
    use tiff::ColorType;
    use tiff::decoder::{Decoder, DecodingResult};
    let err = |e: tiff::TiffError| Error::format(path, format!("TIFF: {e}"));
    let mut dec = Decoder::new(Cursor::new(bytes)).map_err(err)?;
    let (w, h) = dec.dimensions().map_err(err)?;
    let color = dec.colortype().map_err(err)?;
    let channels = match color {
        ColorType::Gray(8 | 16) => 1,
        ColorType::GrayA(8 | 16) => 2,
        ColorType::RGB(8 | 16) => 3,
        ColorType::RGBA(8 | 16) => 4,
        other => {
            return Err(Error::format(
                path,
                format!(
                    "TIFF pixel type {other:?} is not supported (valid: 8- or 16-bit gray or RGB, with or without alpha)"
                ),
            ));
        }
    };
    let (width, height) = (w as usize, h as usize);
    match dec.read_image().map_err(err)? {
        DecodingResult::U8(data) => Ok(AnySamples::U8(Samples {
            width,
            height,
            channels,
            max: 255.0,
            data,
        })),
        DecodingResult::U16(data) => Ok(AnySamples::U16(Samples {
            width,
            height,
            channels,
            max: 65535.0,
            data,
        })),
        _ => Err(Error::format(
            path,
            "TIFF sample format is not unsigned 8 or 16 bit (valid: 8- or 16-bit unsigned integers)",
        )),
    }
}

fn decode_other(path: &Path, bytes: &[u8]) -> Result<AnySamples> {
    use image::DynamicImage as D;
    let img = image::load_from_memory(bytes).map_err(|e| {
        Error::format(
            path,
            format!("cannot decode as an image ({e}); valid: PNG, JPEG or TIFF"),
        )
    })?;
    let (width, height) = (img.width() as usize, img.height() as usize);
    let eight = |channels, data: Vec<u8>| {
        AnySamples::U8(Samples {
            width,
            height,
            channels,
            max: 255.0,
            data,
        })
    };
    let sixteen = |channels, data: Vec<u16>| {
        AnySamples::U16(Samples {
            width,
            height,
            channels,
            max: 65535.0,
            data,
        })
    };
    match img {
        D::ImageLuma8(b) => Ok(eight(1, b.into_raw())),
        D::ImageLumaA8(b) => Ok(eight(2, b.into_raw())),
        D::ImageRgb8(b) => Ok(eight(3, b.into_raw())),
        D::ImageRgba8(b) => Ok(eight(4, b.into_raw())),
        D::ImageLuma16(b) => Ok(sixteen(1, b.into_raw())),
        D::ImageLumaA16(b) => Ok(sixteen(2, b.into_raw())),
        D::ImageRgb16(b) => Ok(sixteen(3, b.into_raw())),
        D::ImageRgba16(b) => Ok(sixteen(4, b.into_raw())),
        other => Err(Error::format(
            path,
            format!(
                "pixel type {:?} is not supported (valid: 8- or 16-bit gray or RGB, with or without alpha)",
                other.color()
            ),
        )),
    }
}

/// The sensor's window on the scene: 1-based top-left `(row, col)` like the
/// paper's `pos0`, and its size, which is the sensor's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// 1-based top row.
    pub row: usize,
    /// 1-based left column.
    pub col: usize,
    /// Sensor rows.
    pub rows: usize,
    /// Sensor columns.
    pub cols: usize,
}

impl Window {
    /// Parses `ROW,COL,ROWS,COLS` (1-based top-left, then the size).
    pub fn parse(s: &str) -> Result<Self> {
        let bad = |why: &str| {
            Error::param(
                "window",
                format!(
                    "'{s}': {why}; valid: ROW,COL,ROWS,COLS with a 1-based top-left ROW, COL >= 1 and a size ROWS, COLS >= 1"
                ),
            )
        };
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 4 {
            return Err(bad(&format!("{} numbers", parts.len())));
        }
        let mut v = [0usize; 4];
        for (slot, p) in v.iter_mut().zip(&parts) {
            *slot = p
                .parse()
                .map_err(|_| bad(&format!("'{p}' is not a whole number")))?;
            if *slot == 0 {
                return Err(bad("0 is not valid"));
            }
        }
        Ok(Window {
            row: v[0],
            col: v[1],
            rows: v[2],
            cols: v[3],
        })
    }

    /// The window covering a whole `rows x cols` scene.
    pub fn whole(rows: usize, cols: usize) -> Self {
        Window {
            row: 1,
            col: 1,
            rows,
            cols,
        }
    }

    /// Checks that the window is non-empty and inside a `height x width` image.
    pub fn check_inside(&self, height: usize, width: usize) -> Result<()> {
        let end = |start: usize, len: usize| (start - 1).checked_add(len);
        let inside = self.row >= 1
            && self.col >= 1
            && self.rows >= 1
            && self.cols >= 1
            && end(self.row, self.rows).is_some_and(|e| e <= height)
            && end(self.col, self.cols).is_some_and(|e| e <= width);
        if inside {
            Ok(())
        } else {
            Err(Error::param(
                "window",
                format!(
                    "top-left ({}, {}) size {}x{} is not inside the {height}x{width} (rows x cols) image; valid: ROW >= 1, COL >= 1, ROW+ROWS-1 <= {height}, COL+COLS-1 <= {width}",
                    self.row, self.col, self.rows, self.cols
                ),
            ))
        }
    }

    /// The window's 0-based top-left as coordinates.
    pub(crate) fn origin(&self) -> [f64; 2] {
        [(self.row - 1) as f64, (self.col - 1) as f64]
    }
}

/// The paper's mask (`main.m`, `off`): a copy of `scene` that is 0 except in
/// the window's central part, 1-based rows `row+border ..= row+rows-border-1`
/// and the same for columns. Everything else, the rest of the image included,
/// is black. `border` must leave at least one pixel: `2 * border < rows` and
/// `2 * border < cols`.
pub fn apply_border(scene: &Array2<f64>, window: Window, border: usize) -> Result<Array2<f64>> {
    let (h, w) = scene.dim();
    window.check_inside(h, w)?;
    if border.saturating_mul(2) >= window.rows || border.saturating_mul(2) >= window.cols {
        return Err(Error::param(
            "border",
            format!(
                "{border} leaves nothing of the {}x{} window; valid: 0 to {}",
                window.rows,
                window.cols,
                (window.rows.min(window.cols) - 1) / 2
            ),
        ));
    }
    let r0 = window.row - 1 + border;
    let r1 = window.row - 1 + window.rows - border; // exclusive
    let c0 = window.col - 1 + border;
    let c1 = window.col - 1 + window.cols - border;
    Ok(Array2::from_shape_fn((h, w), |(r, c)| {
        if (r0..r1).contains(&r) && (c0..c1).contains(&c) {
            scene[[r, c]]
        } else {
            0.0
        }
    }))
}

/// `v.floor()`, to the bit (signed zeros, infinities and NaN included),
/// inlined: without SSE4.1 the standard library's floor is a call into
/// libm, a tenth of the simulator's time when it was.
#[inline]
fn floor(v: f64) -> f64 {
    // every f64 of magnitude 2^52 or more is an integer
    const INTEGRAL: f64 = 4_503_599_627_370_496.0;
    if v.is_nan() || v.abs() >= INTEGRAL || v == 0.0 {
        return v.floor();
    }
    let t = v as i64 as f64;
    if t > v { t - 1.0 } else { t }
}

/// The scene at real coordinates `(y, x)` (0-based pixel indices), bilinear
/// between pixels, 0 outside the image. Integer coordinates take the pixel
/// exactly.
#[inline]
pub(crate) fn sample_bilinear(scene: &ArrayView2<'_, f64>, y: f64, x: f64) -> f64 {
    let (h, w) = scene.dim();
    let y0 = floor(y);
    let x0 = floor(x);
    let fy = y - y0;
    let fx = x - x0;
    let at = |r: f64, c: f64| -> f64 {
        if r >= 0.0 && c >= 0.0 && r < h as f64 && c < w as f64 {
            scene[[r as usize, c as usize]]
        } else {
            0.0
        }
    };
    if fy == 0.0 && fx == 0.0 {
        return at(y0, x0);
    }
    let top = if fx == 0.0 {
        at(y0, x0)
    } else {
        (1.0 - fx) * at(y0, x0) + fx * at(y0, x0 + 1.0)
    };
    if fy == 0.0 {
        return top;
    }
    let bottom = if fx == 0.0 {
        at(y0 + 1.0, x0)
    } else {
        (1.0 - fx) * at(y0 + 1.0, x0) + fx * at(y0 + 1.0, x0 + 1.0)
    };
    (1.0 - fy) * top + fy * bottom
}

/// `image` resampled to `rows x cols` (a photograph at a sensor's size,
/// `IMAGE@ROWSxCOLS`): bilinear between the source pixels at each output
/// pixel's centre (`y = (i + 0.5) h / rows - 0.5`, clamped to the image), so
/// enlarging interpolates and shrinking by less than 2x keeps the detail;
/// shrinking by more aliases, which a box filter would avoid, but scenes
/// are made at or above the photograph's size.
pub fn resample(image: &Array2<f64>, rows: usize, cols: usize) -> Array2<f64> {
    use rayon::prelude::*;
    let (h, w) = image.dim();
    let source = |i: usize, n: usize, len: usize| -> (usize, usize, f64) {
        let y = ((i as f64 + 0.5) * len as f64 / n as f64 - 0.5).clamp(0.0, (len - 1) as f64);
        let y0 = (y.floor() as usize).min(len - 1);
        let y1 = (y0 + 1).min(len - 1);
        (y0, y1, y - y0 as f64)
    };
    let xs: Vec<(usize, usize, f64)> = (0..cols).map(|j| source(j, cols, w)).collect();
    let mut out = Array2::<f64>::zeros((rows, cols));
    out.axis_iter_mut(ndarray::Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(i, mut row)| {
            let (y0, y1, fy) = source(i, rows, h);
            for (o, &(x0, x1, fx)) in row.iter_mut().zip(&xs) {
                let top = (1.0 - fx) * image[[y0, x0]] + fx * image[[y0, x1]];
                let bottom = (1.0 - fx) * image[[y1, x0]] + fx * image[[y1, x1]];
                *o = (1.0 - fy) * top + fy * bottom;
            }
        });
    out
}

/// [`sample_bilinear`] along a row: `out[j]` is `sample_bilinear(scene, y,
/// x(j))`, to the bit (the same arithmetic, with `y`'s floor, fraction and
/// rows taken once for the row).
pub(crate) fn sample_bilinear_row(
    scene: &ArrayView2<'_, f64>,
    y: f64,
    x: impl Fn(usize) -> f64,
    out: &mut [f64],
) {
    let (h, w) = scene.dim();
    let y0 = floor(y);
    let fy = y - y0;
    let row = |r: f64| (r >= 0.0 && r < h as f64).then(|| scene.row(r as usize));
    let (top_row, bottom_row) = (row(y0), row(y0 + 1.0));
    let at = |line: &Option<ndarray::ArrayView1<'_, f64>>, c: f64| -> f64 {
        match line {
            Some(line) if c >= 0.0 && c < w as f64 => line[c as usize],
            _ => 0.0,
        }
    };
    for (j, o) in out.iter_mut().enumerate() {
        let x = x(j);
        let x0 = floor(x);
        let fx = x - x0;
        let top = if fx == 0.0 {
            at(&top_row, x0)
        } else {
            (1.0 - fx) * at(&top_row, x0) + fx * at(&top_row, x0 + 1.0)
        };
        *o = if fy == 0.0 {
            top
        } else {
            let bottom = if fx == 0.0 {
                at(&bottom_row, x0)
            } else {
                (1.0 - fx) * at(&bottom_row, x0) + fx * at(&bottom_row, x0 + 1.0)
            };
            (1.0 - fy) * top + fy * bottom
        };
    }
}

/// What the sensor window sees with the scene at `position` (`(drow, dcol)`,
/// see the module docs): a `window.rows x window.cols` array of levels.
pub fn sample_window(scene: &Array2<f64>, window: Window, position: [f64; 2]) -> Array2<f64> {
    let view = scene.view();
    let [oy, ox] = window.origin();
    Array2::from_shape_fn((window.rows, window.cols), |(i, j)| {
        sample_bilinear(
            &view,
            oy + i as f64 - position[0],
            ox + j as f64 - position[1],
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    /// `../shared` (the tests that use it are ignored when it is absent).
    fn shared() -> PathBuf {
        crate::shared_data::path("data").join("..")
    }

    #[test]
    fn scene_spec_parses_charts_and_paths() {
        assert_eq!(
            SceneSpec::parse("chart:checker").unwrap(),
            SceneSpec::Chart(Chart::Checker)
        );
        assert_eq!(
            SceneSpec::parse("a/b.png").unwrap(),
            SceneSpec::File(PathBuf::from("a/b.png"))
        );
        assert!(matches!(
            SceneSpec::parse("chart:zebra"),
            Err(Error::Unknown { what: "chart", .. })
        ));
        assert!(SceneSpec::parse("").is_err());
        assert_eq!(
            SceneSpec::parse("chart:dead-leaves@300x400").unwrap(),
            SceneSpec::Sized {
                scene: Box::new(SceneSpec::Chart(Chart::DeadLeaves)),
                rows: 300,
                cols: 400
            }
        );
        assert_eq!(
            SceneSpec::parse("a/b.png@30x40").unwrap(),
            SceneSpec::Sized {
                scene: Box::new(SceneSpec::File(PathBuf::from("a/b.png"))),
                rows: 30,
                cols: 40
            }
        );
        assert!(SceneSpec::parse("chart:checker@0x40").is_err());
        assert!(SceneSpec::parse("chart:zebra@10x10").is_err());
        // not a size: a file name with an @ in it
        assert_eq!(
            SceneSpec::parse("me@home.png").unwrap(),
            SceneSpec::File(PathBuf::from("me@home.png"))
        );
    }

    #[test]
    fn inlined_floor_is_f64_floor() {
        let cases = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.5,
            -2.5,
            1e-300,
            -1e-300,
            4503599627370495.5,
            -4503599627370495.5,
            4503599627370496.0,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            12345.999999,
            -12345.000001,
        ];
        for v in cases {
            assert_eq!(floor(v).to_bits(), v.floor().to_bits(), "{v}");
        }
    }

    #[test]
    fn resample_keeps_a_constant_and_a_ramp() {
        let img = Array2::from_shape_fn((4, 6), |(_, c)| c as f64 * 10.0);
        let same = resample(&img, 4, 6);
        assert_eq!(same, img);
        let big = resample(&img, 8, 12);
        assert_eq!(big.dim(), (8, 12));
        // the ramp stays a ramp (monotone along rows), within the source range
        for r in big.rows() {
            assert!(r.windows(2).into_iter().all(|w| w[1] >= w[0]));
        }
        assert!(big.iter().all(|&v| (0.0..=50.0).contains(&v)));
        let flat = Array2::from_elem((3, 3), 7.0);
        assert!(resample(&flat, 10, 20).iter().all(|&v| v == 7.0));
    }

    #[test]
    fn window_parse_and_bounds() {
        let w = Window::parse("210,200,100,100").unwrap();
        assert_eq!(
            w,
            Window {
                row: 210,
                col: 200,
                rows: 100,
                cols: 100
            }
        );
        for bad in [
            "1,2,3",
            "0,1,10,10",
            "1,1,0,10",
            "a,1,1,1",
            "1,1,1,1,1",
            "-1,1,2,2",
        ] {
            assert!(
                matches!(
                    Window::parse(bad),
                    Err(Error::InvalidParameter { name: "window", .. })
                ),
                "{bad}"
            );
        }
        assert!(w.check_inside(512, 512).is_ok());
        assert!(w.check_inside(309, 512).is_ok());
        let e = w.check_inside(308, 512).unwrap_err().to_string();
        assert!(e.contains("308x512"), "{e}");
        assert!(Window::whole(5, 7).check_inside(5, 7).is_ok());
        let huge = Window::parse(&format!("2,1,{},1", usize::MAX)).unwrap();
        assert!(huge.check_inside(10, 10).is_err());
    }

    #[test]
    fn border_masks_outside_the_central_part() {
        let scene = Array2::from_elem((20, 30), 7.0);
        let win = Window {
            row: 3,
            col: 5,
            rows: 10,
            cols: 12,
        };
        let m = apply_border(&scene, win, 2).unwrap();
        // 1-based rows 5..=10, cols 7..=14 are kept: 0-based rows 4..10, cols 6..14.
        for ((r, c), &v) in m.indexed_iter() {
            let inside = (4..10).contains(&r) && (6..14).contains(&c);
            assert_eq!(v, if inside { 7.0 } else { 0.0 }, "({r}, {c})");
        }
        assert_eq!(apply_border(&scene, win, 0).unwrap().sum(), 7.0 * 120.0);
        assert!(apply_border(&scene, win, usize::MAX).is_err());
        let e = apply_border(&scene, win, 5).unwrap_err().to_string();
        assert!(e.contains("valid: 0 to 4"), "{e}");
        let outside = Window { row: 15, ..win };
        assert!(apply_border(&scene, outside, 1).is_err());
    }

    #[test]
    fn bilinear_is_exact_at_integers_and_area_weighted_between() {
        let s = array![[0.0, 10.0], [20.0, 30.0]];
        let v = s.view();
        assert_eq!(sample_bilinear(&v, 1.0, 1.0), 30.0);
        assert_eq!(sample_bilinear(&v, 0.5, 0.5), 15.0);
        assert_eq!(sample_bilinear(&v, 0.0, 0.25), 2.5);
        assert_eq!(sample_bilinear(&v, -1.0, 0.0), 0.0);
        // Half a pixel off the edge: half the pixel's value (black outside).
        assert_eq!(sample_bilinear(&v, 1.5, 1.0), 15.0);
        let w = sample_window(&s, Window::whole(2, 2), [1.0, 0.0]);
        assert_eq!(w, array![[0.0, 0.0], [0.0, 10.0]]);
    }

    #[test]
    #[ignore = "needs ../shared/data"]
    fn image_formats_load_to_the_same_levels() {
        let shared = shared();
        let d = shared.join("data");
        let png = load_image(&d.join("cameraman.png")).unwrap();
        let tif = load_image(&d.join("cameraman.tif")).unwrap(); // PackBits
        assert_eq!(png.dim(), (256, 256));
        assert_eq!(png, tif);
        assert_eq!(png[[0, 0]], 156.0);
        // rgb2gray of the color Lena is the default gray Lena, to the bit.
        let gray = load_image(&d.join("lena.png")).unwrap();
        let color_png = load_image(&d.join("lena_color_512.png")).unwrap();
        let color_tif = load_image(&d.join("lena_color_512.tif")).unwrap();
        assert_eq!(color_png, color_tif);
        let differ = gray
            .iter()
            .zip(color_png.iter())
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(differ, 0, "{differ} pixels differ from MATLAB rgb2gray");
        // in colour, too, the PNG and the TIFF are the same scene
        assert_eq!(
            load_image_rgb(&d.join("lena_color_512.png")).unwrap(),
            load_image_rgb(&d.join("lena_color_512.tif")).unwrap()
        );
    }

    /// Colour scenes: an 8-bit RGB PNG, the same at 16 bits in a TIFF
    /// (x257) and a 16-bit RGBA PNG give the same R, G, B levels; a gray
    /// image is replicated.
    #[test]
    fn rgb_scenes_load_alike_from_png_and_tiff() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (5u32, 3u32);
        let rgb8: Vec<u8> = (0..w * h * 3).map(|v| (v * 17 % 256) as u8).collect();
        let png = dir.path().join("c.png");
        image::RgbImage::from_raw(w, h, rgb8.clone())
            .unwrap()
            .save(&png)
            .unwrap();
        let rgb16: Vec<u16> = rgb8.iter().map(|&v| u16::from(v) * 257).collect();
        let tif = dir.path().join("c.tif");
        {
            let f = std::fs::File::create(&tif).unwrap();
            let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
            enc.write_image::<tiff::encoder::colortype::RGB16>(w, h, &rgb16)
                .unwrap();
        }
        let rgba16: Vec<u16> = rgb16
            .chunks(3)
            .flat_map(|px| [px[0], px[1], px[2], 7])
            .collect();
        let png16 = dir.path().join("c16.png");
        image::ImageBuffer::<image::Rgba<u16>, _>::from_raw(w, h, rgba16)
            .unwrap()
            .save(&png16)
            .unwrap();
        for p in [&png, &tif, &png16] {
            let c = load_image_rgb(p).unwrap();
            for (ch, plane) in c.iter().enumerate() {
                assert_eq!(plane.dim(), (h as usize, w as usize));
                for ((r, col), &v) in plane.indexed_iter() {
                    let want = f64::from(rgb8[(r * w as usize + col) * 3 + ch]);
                    assert_eq!(v, want, "{} ch {ch} at ({r}, {col})", p.display());
                }
            }
        }
        let gray = dir.path().join("g.png");
        image::GrayImage::from_raw(w, h, rgb8[..(w * h) as usize].to_vec())
            .unwrap()
            .save(&gray)
            .unwrap();
        let g = load_image_rgb(&gray).unwrap();
        assert!(g[0] == g[1] && g[1] == g[2] && g[0] == load_image(&gray).unwrap());
    }

    #[test]
    fn sixteen_bit_images_are_divided_by_257() {
        let dir = tempfile::tempdir().unwrap();
        let levels: Vec<u16> = (0..12u16).map(|v| v * 20).collect();
        let raw: Vec<u16> = levels.iter().map(|v| v * 257).collect();
        let png = dir.path().join("a.png");
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(4, 3, raw.clone())
            .unwrap()
            .save(&png)
            .unwrap();
        let tif = dir.path().join("a.tif");
        {
            let f = std::fs::File::create(&tif).unwrap();
            let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
            enc.write_image::<tiff::encoder::colortype::Gray16>(4, 3, &raw)
                .unwrap();
        }
        for p in [png, tif] {
            let s = load_image(&p).unwrap();
            assert_eq!(s.dim(), (3, 4));
            for (a, b) in s.iter().zip(&levels) {
                assert!(
                    (a - f64::from(*b)).abs() < 1e-12,
                    "{}: {a} vs {b}",
                    p.display()
                );
            }
        }
        let junk = dir.path().join("junk.png");
        std::fs::write(&junk, b"not an image").unwrap();
        assert!(matches!(load_image(&junk), Err(Error::Format { .. })));
        assert!(matches!(
            load_image(&dir.path().join("missing.png")),
            Err(Error::Io { .. })
        ));
    }
}
