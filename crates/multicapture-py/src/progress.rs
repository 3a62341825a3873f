//! The library's [`multicapture::Progress`] reported to a Python callable
//! `callback(phase: str, done: int, total: int)`.
//!
//! The library calls `inc` from rayon threads while the GIL is released; the
//! callback is called (taking the GIL) at the start and end of each phase and
//! at most every [`EVERY`] in between, so a slow callback costs little. The
//! first exception a callback raises is kept and raised when the work is
//! done (the work itself cannot be interrupted half-way).

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use pyo3::prelude::*;

/// The least time between two calls of the callback within a phase.
const EVERY: Duration = Duration::from_millis(100);

/// Progress for a Python callback, or none.
pub struct CallbackProgress {
    callback: Option<Py<PyAny>>,
    phase: Mutex<Phase>,
    done: AtomicU64,
    error: Mutex<Option<PyErr>>,
}

struct Phase {
    what: String,
    total: u64,
    last_call: Instant,
}

impl CallbackProgress {
    /// Reports to `callback` (None: reports nothing).
    pub fn new(callback: Option<Py<PyAny>>) -> Self {
        CallbackProgress {
            callback,
            phase: Mutex::new(Phase {
                what: String::new(),
                total: 0,
                last_call: Instant::now(),
            }),
            done: AtomicU64::new(0),
            error: Mutex::new(None),
        }
    }

    /// The first exception the callback raised, if any.
    pub fn take_error(&self) -> Option<PyErr> {
        self.error.lock().unwrap_or_else(|e| e.into_inner()).take()
    }

    fn call(&self, what: &str, done: u64, total: u64) {
        let Some(cb) = &self.callback else { return };
        Python::attach(|py| {
            let mut error = self.error.lock().unwrap_or_else(|e| e.into_inner());
            if error.is_some() {
                return;
            }
            let outcome = cb.call1(py, (what, done.min(total), total)).and_then(|_| {
                // Ctrl-C while we work: remember it like a callback's exception.
                py.check_signals()
            });
            if let Err(e) = outcome {
                *error = Some(e);
            }
        });
    }
}

impl multicapture::Progress for CallbackProgress {
    fn start(&self, what: &str, total: u64) {
        if self.callback.is_none() {
            return;
        }
        self.done.store(0, Ordering::Relaxed);
        {
            let mut phase = self.phase.lock().unwrap_or_else(|e| e.into_inner());
            phase.what = what.to_string();
            phase.total = total;
            phase.last_call = Instant::now();
        }
        self.call(what, 0, total);
    }

    fn inc(&self, n: u64) {
        if self.callback.is_none() {
            return;
        }
        let done = self.done.fetch_add(n, Ordering::Relaxed) + n;
        // Another thread reporting right now is as good as this one.
        let Ok(mut phase) = self.phase.try_lock() else {
            return;
        };
        if phase.last_call.elapsed() < EVERY {
            return;
        }
        phase.last_call = Instant::now();
        let (what, total) = (phase.what.clone(), phase.total);
        drop(phase);
        self.call(&what, done, total);
    }

    fn finish(&self) {
        if self.callback.is_none() {
            return;
        }
        let (what, total) = {
            let phase = self.phase.lock().unwrap_or_else(|e| e.into_inner());
            (phase.what.clone(), phase.total)
        };
        self.call(&what, total, total);
    }
}
