//! Read-only memory maps of stack files: a `.npy` stack of f32 in the
//! machine's byte order is used where it lies in the page cache, with no
//! copy into fresh memory (issue 18's "load at the speed of the disk"; the
//! paper keeps its `Q` array in memory, which at sensor scale costs more
//! than the estimators: see `docs/performance.md`).
//!
//! A mapping is shared ([`std::sync::Arc`]) by every clone of the stack
//! over it and unmapped when the last one goes. The file must not be
//! changed while a stack maps it: the values were checked when the file
//! was read, and a file truncated under the mapping ends the process with
//! `SIGBUS` (as any memory-mapped reader does). [`super::stack_file::ReadOptions::map`]
//! reads into memory instead.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use crate::error::{Error, Result};

/// `len` f32 values at byte `offset` of a read-only mapping of a file.
#[derive(Clone)]
pub(crate) struct MappedF32 {
    map: Arc<memmap2::Mmap>,
    offset: usize,
    len: usize,
}

impl std::fmt::Debug for MappedF32 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MappedF32")
            .field("offset", &self.offset)
            .field("len", &self.len)
            .finish_non_exhaustive()
    }
}

impl MappedF32 {
    /// Maps `file` (at `path`, for messages) and takes `len` f32 values at
    /// byte `offset`, or `None` where the values cannot be used in place:
    /// `offset` not a multiple of the f32 alignment, or the values not all
    /// in the file.
    pub(crate) fn new(path: &Path, file: &File, offset: u64, len: usize) -> Result<Option<Self>> {
        let Ok(offset) = usize::try_from(offset) else {
            return Ok(None);
        };
        let Some(end) = len
            .checked_mul(size_of::<f32>())
            .and_then(|b| b.checked_add(offset))
        else {
            return Ok(None);
        };
        if offset % align_of::<f32>() != 0 {
            return Ok(None);
        }
        // SAFETY: the mapping is read-only and private to this process;
        // the module's documentation states the condition on the file (not
        // changed while mapped) that memmap2 leaves to the caller.
        let map =
            unsafe { memmap2::MmapOptions::new().map(file) }.map_err(|e| Error::io(path, e))?;
        // a mapping is page-aligned, so the values at `offset` are aligned
        if end > map.len() || (map.as_ptr() as usize) % align_of::<f32>() != 0 {
            return Ok(None);
        }
        Ok(Some(MappedF32 {
            map: Arc::new(map),
            offset,
            len,
        }))
    }

    /// The values.
    pub(crate) fn as_slice(&self) -> &[f32] {
        let bytes = &self.map[self.offset..self.offset + self.len * size_of::<f32>()];
        // SAFETY: `bytes` is `len` f32s long and f32-aligned (checked in
        // `new`); every bit pattern is a valid f32; the slice borrows `self`,
        // which keeps the mapping alive.
        unsafe { std::slice::from_raw_parts(bytes.as_ptr().cast::<f32>(), self.len) }
    }
}
