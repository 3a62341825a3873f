//! Typed errors of the library.
//!
//! Every error says what was wrong and, where there is a finite set of valid
//! choices or a valid range, what is valid. The CLI prints them on one line.

use std::path::PathBuf;

/// Everything that can go wrong in the library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A file was readable but its content is not what the format requires.
    #[error("{path}: {msg}")]
    Format {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong and what is valid.
        msg: String,
    },
    /// A stack's sidecar is not where it was looked for (beside the data).
    #[error(
        "{path}: stack sidecar not found (looked for it beside {data}); a stack needs its sidecar NAME.json beside NAME.npy"
    )]
    MissingSidecar {
        /// Where the sidecar was looked for.
        path: PathBuf,
        /// The data file it belongs to.
        data: PathBuf,
    },
    /// A sidecar leaves numbers null that only a calibration can fill.
    #[error(
        "{path}: the sidecar leaves {} null; measure them from the data with `multicapture calibrate STACK` (which fills them in) or reconstruct with --calibrate",
        .fields.join(" and ")
    )]
    Uncalibrated {
        /// The sidecar.
        path: PathBuf,
        /// The null fields.
        fields: Vec<&'static str>,
    },
    /// A stack (data plus metadata) is inconsistent or unusable.
    #[error("invalid stack: {0}")]
    InvalidStack(String),
    /// A parameter is out of its valid range.
    #[error("invalid {name}: {msg}")]
    InvalidParameter {
        /// The parameter (as the CLI flag or sidecar field names it).
        name: &'static str,
        /// What is wrong and what is valid.
        msg: String,
    },
    /// An input or a request needs more memory than the limit in force
    /// ([`crate::limits`]).
    #[error(
        "{what} needs {needed} of memory, over the limit of {limit}; if the machine has the memory, raise the limit with --max-memory SIZE or {env}=SIZE",
        env = crate::limits::MAX_MEMORY_ENV
    )]
    MemoryLimit {
        /// What was to be allocated (names the file where there is one).
        what: String,
        /// The size it needs, for people.
        needed: String,
        /// The limit, for people.
        limit: String,
    },
    /// A camera raw file, in a build without the `raw` cargo feature
    /// ([`crate::io::raw`]).
    #[error(
        "{path}: a camera raw file; this build of multicapture reads raw files only with the `raw` cargo feature: rebuild with `--features raw` (see docs/raw.md)"
    )]
    RawFeatureOff {
        /// The raw file.
        path: PathBuf,
    },
    /// A DNG output asked of a build without the `raw` cargo feature
    /// ([`crate::io::raw::write_linear_dng`]).
    #[error(
        "{path}: this build of multicapture writes DNG only with the `raw` cargo feature: rebuild with `--features raw` (see docs/raw.md), or write .exr or .tif"
    )]
    DngFeatureOff {
        /// The DNG asked for.
        path: PathBuf,
    },
    /// The files of a raw burst differ in something one stack must share
    /// ([`crate::io::raw::read_raw_burst`]).
    #[error(
        "{path}: {what} is {found}, but {first} has {expected}; every file of a raw burst must have the same {what} ({why})",
        why = crate::io::raw::burst_mismatch_reason(what)
    )]
    BurstMismatch {
        /// The file that differs.
        path: PathBuf,
        /// The burst's first file.
        first: PathBuf,
        /// What differs (`size`, `layout`, `black level`, ...).
        what: &'static str,
        /// Its value in `path`.
        found: String,
        /// Its value in `first`.
        expected: String,
    },
    /// A name (chart, estimator, motion model, ...) is not one we know.
    #[error("unknown {what} '{name}'; valid: {valid}")]
    Unknown {
        /// What kind of name it is.
        what: &'static str,
        /// The name given.
        name: String,
        /// The valid names, comma separated.
        valid: String,
    },
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// An [`Error::Format`] for `path`.
    pub fn format(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            msg: msg.into(),
        }
    }

    /// An [`Error::InvalidParameter`].
    pub fn param(name: &'static str, msg: impl Into<String>) -> Self {
        Error::InvalidParameter {
            name,
            msg: msg.into(),
        }
    }
}

/// An error and its causes on one line, joined with ": ", white space
/// collapsed: what `multicapture` prints after `error: ` and what the Python
/// package raises. A cause whose text the line already ends with (a library
/// error that shows its source, e.g. "FILE: No such file" over "No such
/// file") is not repeated.
pub fn message_line(err: &(dyn std::error::Error + 'static)) -> String {
    let mut line = String::new();
    let mut cause = Some(err);
    while let Some(c) = cause {
        let msg = c.to_string();
        if !line.ends_with(&msg) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(&msg);
        }
        cause = c.source();
    }
    line.split_whitespace().collect::<Vec<_>>().join(" ")
}
