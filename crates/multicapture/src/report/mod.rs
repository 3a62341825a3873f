//! Figures and reports: what `multicapture reproduce` and `multicapture demo`
//! write (the paper's section III: Figure 4's charge-versus-time plot, Figure
//! 6's motion-vector fields, Figure 7's image panels, Table 1).
//!
//! - [`figures`]: rasters drawn by hand (no fonts): 8-bit gray panels in
//!   scene levels, quiver plots of a [`crate::motion::MotionField`], error maps
//!   with a colour scale;
//! - [`svg`]: small hand-written SVG line plots (Figure 4: cumulative charge
//!   `Q_k` against capture `k`);
//! - [`demo`]: the `demo` command's self-contained HTML report on a built-in
//!   chart; [`colour_demo`] its colour version (`demo --colour`);
//! - [`OutputSet`]: a set of output files written all or nothing.
//!
//! Every output set is first built in memory, then staged file by file
//! beside its target and only committed when every file is staged
//! ([`crate::io::atomic`]), so a failed run leaves no partial report.

pub mod colour_demo;
pub mod demo;
pub mod figures;
pub mod svg;

use std::io::Cursor;
use std::path::Path;

use ndarray::{Array2, Array3, ArrayBase, Data, Dimension};

use crate::error::{Error, Result};
use crate::io::atomic::{StagedFile, stage};

/// A set of files for one folder, built in memory and written all or nothing.
#[derive(Debug, Default, Clone)]
pub struct OutputSet {
    files: Vec<(String, Vec<u8>)>,
}

impl OutputSet {
    /// An empty set.
    pub fn new() -> Self {
        OutputSet::default()
    }

    /// Adds a file `name` (a plain file name: no folder part, not `.` or
    /// `..`) with its content. A later file of the same name replaces it.
    pub fn add(&mut self, name: impl Into<String>, bytes: Vec<u8>) -> Result<()> {
        let name = name.into();
        let plain = !name.is_empty()
            && name != "."
            && name != ".."
            && !name.contains(['/', '\\'])
            && !name.starts_with('.');
        if !plain {
            return Err(Error::param(
                "output file name",
                format!(
                    "'{name}'; valid: a plain file name without a folder, not starting with '.'"
                ),
            ));
        }
        self.files.retain(|(n, _)| *n != name);
        self.files.push((name, bytes));
        Ok(())
    }

    /// Adds an 8-bit gray PNG.
    pub fn add_png_gray(&mut self, name: impl Into<String>, image: &Array2<u8>) -> Result<()> {
        let name = name.into();
        let bytes = encode_png_gray(&name, image)?;
        self.add(name, bytes)
    }

    /// Adds an 8-bit RGB PNG from `(rows, cols, 3)`.
    pub fn add_png_rgb(&mut self, name: impl Into<String>, image: &Array3<u8>) -> Result<()> {
        let name = name.into();
        let bytes = encode_png_rgb(&name, image)?;
        self.add(name, bytes)
    }

    /// Adds an f32 `.npy` (C order).
    pub fn add_npy_f32<S: Data<Elem = f32>, D: Dimension>(
        &mut self,
        name: impl Into<String>,
        array: &ArrayBase<S, D>,
    ) -> Result<()> {
        use ndarray_npy::WriteNpyExt;
        let name = name.into();
        let mut buf = Cursor::new(Vec::new());
        array
            .as_standard_layout()
            .write_npy(&mut buf)
            .map_err(|e| Error::format(&name, format!("encoding .npy: {e}")))?;
        self.add(name, buf.into_inner())
    }

    /// The file names, in the order they were added.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.files.iter().map(|(n, _)| n.as_str())
    }

    /// The content of file `name`, if in the set.
    pub fn get(&self, name: &str) -> Option<&[u8]> {
        self.files
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, b)| b.as_slice())
    }

    /// Stages every file in `dir` (created with its parents if missing) and
    /// returns them uncommitted; dropping the result removes the temporaries.
    pub fn stage_in(&self, dir: &Path) -> Result<Vec<StagedFile>> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let mut staged = Vec::with_capacity(self.files.len());
        for (name, bytes) in &self.files {
            let path = dir.join(name);
            staged.push(stage(&path, |w| {
                std::io::Write::write_all(w, bytes).map_err(|e| Error::io(&path, e))
            })?);
        }
        Ok(staged)
    }

    /// Writes every file into `dir` (created if missing): all are staged
    /// first, then renamed into place, so an error leaves none of them.
    pub fn write_to(&self, dir: &Path) -> Result<()> {
        commit_all(self.stage_in(dir)?)
    }
}

/// Commits staged files in order.
pub fn commit_all(staged: Vec<StagedFile>) -> Result<()> {
    for f in staged {
        f.commit()?;
    }
    Ok(())
}

fn png_dims(name: &str, rows: usize, cols: usize) -> Result<(u32, u32)> {
    match (u32::try_from(cols), u32::try_from(rows)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(Error::format(
            name,
            format!("cannot encode a {rows}x{cols} image; valid: 1 to 2^32-1 rows and columns"),
        )),
    }
}

fn encode<P>(name: &str, buf: image::ImageBuffer<P, Vec<P::Subpixel>>) -> Result<Vec<u8>>
where
    P: image::Pixel + image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    let mut out = Cursor::new(Vec::new());
    buf.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| Error::format(name, format!("encoding PNG: {e}")))?;
    Ok(out.into_inner())
}

/// Encodes an 8-bit gray PNG (`name` only labels errors).
pub fn encode_png_gray(name: &str, image: &Array2<u8>) -> Result<Vec<u8>> {
    let (w, h) = png_dims(name, image.nrows(), image.ncols())?;
    let data: Vec<u8> = image.iter().copied().collect();
    let buf = image::GrayImage::from_raw(w, h, data)
        .ok_or_else(|| Error::format(name, "internal: buffer size mismatch"))?;
    encode(name, buf)
}

/// Encodes an 8-bit RGB PNG from `(rows, cols, 3)` (`name` only labels errors).
pub fn encode_png_rgb(name: &str, image: &Array3<u8>) -> Result<Vec<u8>> {
    let (rows, cols, ch) = image.dim();
    if ch != 3 {
        return Err(Error::format(
            name,
            format!("{ch} channels; valid: 3 (RGB)"),
        ));
    }
    let (w, h) = png_dims(name, rows, cols)?;
    let data: Vec<u8> = image.iter().copied().collect();
    let buf = image::RgbImage::from_raw(w, h, data)
        .ok_or_else(|| Error::format(name, "internal: buffer size mismatch"))?;
    encode(name, buf)
}

/// A file-name slug of a row name: lower-case ASCII letters and digits, every
/// other run of characters one `-`, none at the ends (`"paper motion + blue"`
/// -> `"paper-motion-blue"`).
pub fn slug(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    for ch in name.chars() {
        if ch.is_ascii_alphanumeric() {
            out.push(ch.to_ascii_lowercase());
        } else if !out.is_empty() && !out.ends_with('-') {
            out.push('-');
        }
    }
    while out.ends_with('-') {
        out.pop();
    }
    out
}

/// Escapes text for HTML and SVG (`&`, `<`, `>`, `"`, `'`).
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for ch in text.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// The start of a report page up to its `<body>`: the title and the
/// reports' shared style, figure captions at most `caption_px` wide.
pub(crate) fn html_head(title: &str, caption_px: u32) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>{title}</title><style>\
         body{{font-family:sans-serif;max-width:1250px;margin:1em auto;padding:0 1em;color:#222}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 8px}}\
         td.n{{text-align:right;font-variant-numeric:tabular-nums}}\
         .grid{{display:flex;flex-wrap:wrap;gap:14px}}figure{{margin:0}}\
         figcaption{{font-size:13px;max-width:{caption_px}px}}img{{image-rendering:pixelated;display:block}}\
         code{{background:#f4f4f4;padding:0 3px}}</style></head><body>\n"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slugs() {
        assert_eq!(slug("10 ms"), "10-ms");
        assert_eq!(
            slug("paper motion + paper estimator"),
            "paper-motion-paper-estimator"
        );
        assert_eq!(
            slug("liu (no motion compensation)"),
            "liu-no-motion-compensation"
        );
    }

    #[test]
    fn output_set_is_all_or_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let mut set = OutputSet::new();
        assert!(set.add("a/b.txt", vec![]).is_err());
        assert!(set.add("..", vec![]).is_err());
        set.add("a.txt", b"x".to_vec()).unwrap();
        set.add_png_gray("p.png", &Array2::from_elem((2, 3), 7u8))
            .unwrap();
        set.write_to(&dir.path().join("sub")).unwrap();
        let back = image::open(dir.path().join("sub/p.png"))
            .unwrap()
            .to_luma8();
        assert_eq!((back.width(), back.height()), (3, 2));
        assert_eq!(std::fs::read(dir.path().join("sub/a.txt")).unwrap(), b"x");
        // A folder that cannot be created (a file is in the way): nothing written.
        std::fs::write(dir.path().join("file"), b"").unwrap();
        assert!(set.write_to(&dir.path().join("file/x")).is_err());
        let n = std::fs::read_dir(dir.path().join("sub")).unwrap().count();
        assert_eq!(n, 2, "no temporaries left");
    }
}
