//! Readers at the library's default memory limit (8 GiB), where a campaign
//! runs at 256 MiB: what a TIFF tag declares may not make the decoder
//! allocate beyond the larger of its own defaults and the file's length.
//! This binary has the harness's allocator, so an allocation over its 1 GiB
//! cap aborts the test process (and fails the test run).
//!
//! Its own test binary: the memory limit is a process-wide setting, and the
//! other tests run at the campaign's.

use multicapture::io::stack_file;
use multicapture_fuzz::targets::PLAIN_SIDECAR;

/// The entries of a 1x1 8-bit page whose strip holds `strip_offsets`
/// offsets (one is true: the file's first byte is the pixel).
fn page(strip_offsets: u32) -> [(u16, u16, u32, u32); 9] {
    // (tag, type, count, value): type 3 = SHORT, 4 = LONG.
    [
        (256, 3, 1, 1),             // ImageWidth
        (257, 3, 1, 1),             // ImageLength
        (258, 3, 1, 8),             // BitsPerSample
        (259, 3, 1, 1),             // Compression: none
        (262, 3, 1, 1),             // PhotometricInterpretation: BlackIsZero
        (273, 4, strip_offsets, 0), // StripOffsets, stored at offset 0
        (277, 3, 1, 1),             // SamplesPerPixel
        (278, 4, 1, 1),             // RowsPerStrip
        (279, 4, 1, 1),             // StripByteCounts
    ]
}

/// A little-endian TIFF of two 1x1 pages, under 250 bytes, whose second
/// page's `StripOffsets` tag declares `2^27` LONG values: trusted, the count
/// asks for 4 GiB of tag values. (The decoder reads the first page's tags
/// with its own default limits, so a lie there was always caught; the
/// second page's are read with the limits the reader sets.)
fn tiff_with_a_huge_tag_count() -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(b"II");
    b.extend_from_slice(&42u16.to_le_bytes());
    b.extend_from_slice(&8u32.to_le_bytes());
    let pages = [page(1), page(1 << 27)];
    for (k, entries) in pages.iter().enumerate() {
        b.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        for (tag, ty, count, value) in entries {
            b.extend_from_slice(&tag.to_le_bytes());
            b.extend_from_slice(&ty.to_le_bytes());
            b.extend_from_slice(&count.to_le_bytes());
            b.extend_from_slice(&value.to_le_bytes());
        }
        // The next page's offset (0: none): it follows this one.
        let next = if k + 1 < pages.len() { b.len() + 4 } else { 0 };
        b.extend_from_slice(&(next as u32).to_le_bytes());
    }
    b
}

#[test]
fn a_tiff_tag_count_is_not_trusted_at_the_default_memory_limit() {
    multicapture::limits::set_max_memory_bytes(multicapture::limits::DEFAULT_MAX_MEMORY_BYTES);
    let work = multicapture_fuzz::work_dir("default-limit");
    let frames = work.join("frames");
    std::fs::create_dir(&frames).unwrap();
    let image = frames.join("huge-tag.tif");
    std::fs::write(&image, tiff_with_a_huge_tag_count()).unwrap();
    let meta = work.join("plain.json");
    std::fs::write(&meta, PLAIN_SIDECAR).unwrap();
    // As a TIFF stack, and as a frame of a folder (both read every page).
    let errors = [
        stack_file::read_stack(&image, Some(&meta)).map(|_| ()),
        stack_file::read_stack(&frames, Some(&meta)).map(|_| ()),
    ];
    let _ = std::fs::remove_dir_all(&work);
    for e in errors {
        let msg = e.expect_err("a TIFF whose tag lies is refused").to_string();
        assert!(msg.contains("huge-tag.tif"), "{msg}");
    }
}
