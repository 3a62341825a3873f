//! Reading and writing stacks and output images (DESIGN.md section 4, "real
//! data in: stacks from files, with the sensor's numbers in a sidecar").
//!
//! The paper's MATLAB code keeps its charge array `Q` in memory; this module
//! is the on-disk side of [`crate::CaptureStack`]:
//!
//! - [`stack_file`]: a stack as `NAME.npy` (shape `(N+1, rows, cols)`, axis
//!   order (capture, row, col), frame 0 = reset read) plus its JSON sidecar
//!   `NAME.json` (a serialized [`crate::StackMeta`]); also multi-page TIFFs and
//!   folders of single-frame PNG/TIFF files with an explicit sidecar;
//! - [`image_file`]: output images (EXR, TIFF, NPY, 16-bit PNG), 8-bit previews
//!   and raw arrays (`.npy`) for the CLI's diagnostic outputs;
//! - [`fits`]: a small FITS reader and writer (primary and image HDUs), and
//!   [`ramp_fits`]: up-the-ramp stacks in FITS (JWST-style 4-D ramps in, the
//!   rate image and its variance out);
//! - [`raw`]: camera raw files (DNG and vendor formats) as destructive
//!   stacks, with the `raw` cargo feature (`docs/raw.md`);
//! - [`atomic`]: every write goes to a temporary file in the target's folder,
//!   is synced, and is renamed into place, so a failed write never leaves a
//!   partial file.
//!
//! Scene images for the simulator are loaded by [`crate::simulate`].

pub mod atomic;
pub mod fits;
pub mod image_file;
pub(crate) mod mapped;
pub mod ramp_fits;
pub mod raw;
pub mod stack_file;

use std::cmp::Ordering;
use std::io::Read;
use std::path::Path;

use crate::error::{Error, Result};

/// Reads a whole file of at most `max_bytes` (`what` names the kind of file
/// for the message). A longer file, or one that never ends (a device such as
/// `/dev/zero`, whose length the file system does not know), is an error
/// once `max_bytes` are read, not an endless read.
pub fn read_capped(path: &Path, max_bytes: u64, what: &str) -> Result<Vec<u8>> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::new();
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > max_bytes {
        return Err(Error::format(
            path,
            format!(
                "longer than {} bytes; valid: {what} of at most that size",
                max_bytes
            ),
        ));
    }
    Ok(bytes)
}

/// [`read_capped`] as UTF-8 text.
pub fn read_capped_text(path: &Path, max_bytes: u64, what: &str) -> Result<String> {
    String::from_utf8(read_capped(path, max_bytes, what)?)
        .map_err(|_| Error::format(path, format!("not UTF-8 text; valid: {what} in UTF-8")))
}

/// Compares two file names in "natural" order: runs of ASCII digits compare
/// by their numeric value, everything else character by character, so
/// `frame2 < frame10`. Names that compare equal this way (`f01` and `f1`) are
/// ordered by plain string comparison, so the order is total and stable.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (ab, bb) = (a.as_bytes(), b.as_bytes());
    let (mut i, mut j) = (0, 0);
    while i < ab.len() && j < bb.len() {
        if ab[i].is_ascii_digit() && bb[j].is_ascii_digit() {
            let si = i;
            while i < ab.len() && ab[i].is_ascii_digit() {
                i += 1;
            }
            let sj = j;
            while j < bb.len() && bb[j].is_ascii_digit() {
                j += 1;
            }
            // Compare the digit runs as numbers of any length: strip leading
            // zeros, then the longer run is larger, then lexicographic.
            let da = strip_zeros(&ab[si..i]);
            let db = strip_zeros(&bb[sj..j]);
            let ord = da.len().cmp(&db.len()).then_with(|| da.cmp(db));
            if ord != Ordering::Equal {
                return ord;
            }
        } else {
            // Compare one character (UTF-8 bytes preserve code point order).
            let ord = ab[i].cmp(&bb[j]);
            if ord != Ordering::Equal {
                return ord;
            }
            i += 1;
            j += 1;
        }
    }
    (ab.len() - i).cmp(&(bb.len() - j)).then_with(|| a.cmp(b))
}

fn strip_zeros(digits: &[u8]) -> &[u8] {
    let first = digits
        .iter()
        .position(|&d| d != b'0')
        .unwrap_or(digits.len());
    &digits[first..]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_sort_orders_numbers_by_value() {
        let mut names = vec![
            "frame10.png",
            "frame2.png",
            "frame1.png",
            "frame02.png",
            "frame100.png",
            "frame9.png",
            "a.png",
            "frame.png",
        ];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            vec![
                "a.png",
                "frame.png",
                "frame1.png",
                "frame02.png",
                "frame2.png",
                "frame9.png",
                "frame10.png",
                "frame100.png",
            ]
        );
    }

    #[test]
    fn natural_sort_handles_long_digit_runs_and_prefixes() {
        // Longer than u64: must not overflow.
        let big = "x123456789012345678901234567890";
        let bigger = "x123456789012345678901234567891";
        assert_eq!(natural_cmp(big, bigger), Ordering::Less);
        assert_eq!(natural_cmp("x9", big), Ordering::Less);
        assert_eq!(natural_cmp("abc", "abcd"), Ordering::Less);
        assert_eq!(natural_cmp("abc1", "abc1"), Ordering::Equal);
        assert_eq!(natural_cmp("f1_b", "f1_a"), Ordering::Greater);
    }
}

/// Helpers shared by the io modules' tests.
#[cfg(test)]
pub(crate) mod test_support {
    use std::path::Path;

    /// The names of the files in `dir`, sorted.
    pub fn files_in(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }
}
