//! The memory guard: how much one input or one piece of work may allocate.
//!
//! Bad input must never abort the process. A file's header can declare any
//! size (a `.npy` of shape `(17, 100000, 100000)` fits in a kilobyte), and a
//! simulation can be asked for any number of captures, so every reader and
//! every command checks the size it is about to allocate *before* it
//! allocates: first against the file's own length where the format stores
//! the data uncompressed (a declared size the file cannot hold is a
//! malformed file), then against a limit the user can raise.
//!
//! The limit is [`DEFAULT_MAX_MEMORY_BYTES`] unless the environment variable
//! [`MAX_MEMORY_ENV`] (`MULTICAPTURE_MAX_MEMORY`) or a call of
//! [`set_max_memory_bytes`] (the CLI's `--max-memory`) says otherwise. Sizes
//! are written as bytes or with a suffix: `512M`, `8G`, `1.5GiB`, `64k`
//! (powers of 1024; see [`parse_size`]).
//!
//! This is not part of the paper; it is the part of DESIGN.md's "bad input
//! never panics" that concerns memory.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// The environment variable that sets the limit (a size as [`parse_size`]
/// reads it).
pub const MAX_MEMORY_ENV: &str = "MULTICAPTURE_MAX_MEMORY";

/// The limit when neither [`MAX_MEMORY_ENV`] nor [`set_max_memory_bytes`]
/// gives one: 8 GiB.
pub const DEFAULT_MAX_MEMORY_BYTES: u64 = 8 << 30;

/// The limit set by [`set_max_memory_bytes`]; 0 = not set.
static OVERRIDE_BYTES: AtomicU64 = AtomicU64::new(0);

/// Sets the limit for this process (it takes precedence over
/// [`MAX_MEMORY_ENV`]). A value of 0 removes the setting again.
pub fn set_max_memory_bytes(bytes: u64) {
    OVERRIDE_BYTES.store(bytes, Ordering::Relaxed);
}

/// The limit in force: the value of [`set_max_memory_bytes`], else
/// [`MAX_MEMORY_ENV`], else [`DEFAULT_MAX_MEMORY_BYTES`]. A variable that is
/// set but is not a size is an error naming it.
pub fn max_memory_bytes() -> Result<u64> {
    match OVERRIDE_BYTES.load(Ordering::Relaxed) {
        0 => {}
        b => return Ok(b),
    }
    match std::env::var(MAX_MEMORY_ENV) {
        Ok(s) => parse_size(&s).map_err(|e| match e {
            Error::InvalidParameter { msg, .. } => Error::param(MAX_MEMORY_ENV, msg),
            other => other,
        }),
        Err(std::env::VarError::NotPresent) => Ok(DEFAULT_MAX_MEMORY_BYTES),
        Err(std::env::VarError::NotUnicode(_)) => Err(Error::param(
            MAX_MEMORY_ENV,
            "is not valid UTF-8; valid: a size such as 16G",
        )),
    }
}

/// Parses a size: a positive number of bytes, optionally with a suffix `k`,
/// `M`, `G` or `T` (any case, optionally followed by `B` or `iB`), all powers
/// of 1024: `16G`, `512MiB`, `1.5g`, `1000000`.
pub fn parse_size(s: &str) -> Result<u64> {
    let bad = || {
        Error::param(
            "--max-memory",
            format!(
                "'{s}' is not a size; valid: a positive number of bytes with an optional suffix k, M, G or T (powers of 1024), e.g. 16G"
            ),
        )
    };
    let t = s.trim();
    let lower = t.to_ascii_lowercase();
    let body = lower
        .strip_suffix("ib")
        .or_else(|| lower.strip_suffix('b'))
        .unwrap_or(&lower);
    let (number, scale) = match body.chars().last() {
        Some('k') => (&body[..body.len() - 1], 1u64 << 10),
        Some('m') => (&body[..body.len() - 1], 1 << 20),
        Some('g') => (&body[..body.len() - 1], 1 << 30),
        Some('t') => (&body[..body.len() - 1], 1 << 40),
        _ => (body, 1),
    };
    let value: f64 = number.trim().parse().map_err(|_| bad())?;
    let bytes = value * scale as f64;
    if !(bytes.is_finite() && bytes >= 1.0 && bytes < u64::MAX as f64) {
        return Err(bad());
    }
    Ok(bytes as u64)
}

/// A size for people: `633.3 GiB`, `12.5 MiB`, `512 bytes` (powers of 1024).
pub fn format_size(bytes: u128) -> String {
    const UNITS: [(&str, u128); 4] = [
        ("TiB", 1 << 40),
        ("GiB", 1 << 30),
        ("MiB", 1 << 20),
        ("KiB", 1 << 10),
    ];
    for (name, scale) in UNITS {
        if bytes >= scale {
            return format!("{:.1} {name}", bytes as f64 / scale as f64);
        }
    }
    format!("{bytes} bytes")
}

/// The number of elements of `shape` times `bytes_per_element`, or `None`
/// when that overflows.
pub fn array_bytes(shape: &[usize], bytes_per_element: usize) -> Option<u128> {
    shape.iter().try_fold(bytes_per_element as u128, |acc, &d| {
        acc.checked_mul(d as u128)
    })
}

/// Refuses `bytes` (what `what` is about to allocate, e.g. "s.npy: a float32
/// array of shape (17, 100000, 100000)") when it is over the limit in force,
/// with an [`Error::MemoryLimit`] that says how to raise the limit. `None`
/// (a size that overflows) is always refused.
pub fn check_memory(what: impl Into<String>, bytes: Option<u128>) -> Result<()> {
    refuse_over(what, bytes, max_memory_bytes()?)
}

/// [`check_memory`] against a given limit.
fn refuse_over(what: impl Into<String>, bytes: Option<u128>, limit: u64) -> Result<()> {
    match bytes {
        Some(b) if b <= u128::from(limit) => Ok(()),
        _ => Err(Error::MemoryLimit {
            what: what.into(),
            needed: bytes.map_or_else(|| "more than 2^128 bytes".to_string(), format_size),
            limit: format_size(u128::from(limit)),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_suffixes() {
        assert_eq!(parse_size("1000000").unwrap(), 1_000_000);
        assert_eq!(parse_size("64k").unwrap(), 64 << 10);
        assert_eq!(parse_size("512MiB").unwrap(), 512 << 20);
        assert_eq!(parse_size(" 16G ").unwrap(), 16 << 30);
        assert_eq!(parse_size("1.5gb").unwrap(), 3 << 29);
        assert_eq!(parse_size("2T").unwrap(), 2 << 40);
        for bad in [
            "",
            "G",
            "-1G",
            "0",
            "0.5",
            "1e30T",
            "nan",
            "inf",
            "12 potatoes",
            "1GG",
        ] {
            let e = parse_size(bad).unwrap_err();
            assert!(e.to_string().contains("16G"), "{bad}: {e}");
        }
    }

    #[test]
    fn sizes_print_in_binary_units() {
        assert_eq!(format_size(680_000_000_000), "633.3 GiB");
        assert_eq!(format_size(1536), "1.5 KiB");
        assert_eq!(format_size(12), "12 bytes");
    }

    #[test]
    fn array_bytes_detects_overflow() {
        assert_eq!(
            array_bytes(&[17, 100_000, 100_000], 4),
            Some(680_000_000_000)
        );
        assert_eq!(array_bytes(&[], 4), Some(4));
        assert_eq!(array_bytes(&[usize::MAX, usize::MAX, usize::MAX], 8), None);
    }

    /// Over the limit is refused with a message that says how to raise it.
    /// (The process-wide setting itself is tested through the CLI, in its own
    /// processes: setting it here would change the limit of the tests that
    /// run beside this one.)
    #[test]
    fn the_limit_refuses_and_says_how_to_raise_it() {
        assert!(refuse_over("a small array", Some(1 << 20), 1 << 20).is_ok());
        let e = refuse_over("a big array", Some((1 << 20) + 1), 1 << 20).unwrap_err();
        assert!(matches!(e, Error::MemoryLimit { .. }), "{e}");
        let msg = e.to_string();
        assert!(
            msg.contains("a big array")
                && msg.contains("1.0 MiB")
                && msg.contains("--max-memory")
                && msg.contains(MAX_MEMORY_ENV),
            "{msg}"
        );
        assert!(refuse_over("an overflow", None, u64::MAX).is_err());
    }
}
