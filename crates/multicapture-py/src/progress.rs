//! The library's [`multicapture::Progress`] reported to a Python callable
//! `callback(phase: str, done: int, total: int)`.
//!
//! The library calls `inc` from rayon threads while the GIL is released; the
//! callback is called (taking the GIL) at the start and end of each phase and
//! at most every [`EVERY`] in between, so a slow callback costs little. The
//! first exception a callback raises is kept and raised when the work is
//! done (the work itself cannot be interrupted half-way).

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use pyo3::prelude::*;

/// The least time between two calls of the callback within a phase.
const EVERY: Duration = Duration::from_millis(100);

/// Progress for a Python callback, or none.
pub struct CallbackProgress {
    callback: Option<Py<PyAny>>,
    phase: Mutex<Phase>,
    done: AtomicU64,
    /// A call of the callback is running.
    calling: AtomicBool,
    /// The callback raised (its exception is in `error`).
    failed: AtomicBool,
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
            calling: AtomicBool::new(false),
            failed: AtomicBool::new(false),
            error: Mutex::new(None),
        }
    }

    /// The first exception the callback raised, if any.
    pub fn take_error(&self) -> Option<PyErr> {
        self.error.lock().unwrap_or_else(|e| e.into_inner()).take()
    }

    /// Calls the callback (taking the GIL) unless it failed before. No lock
    /// of ours is held meanwhile: the callback may release the GIL, and
    /// another thread of ours may then take it. `optional` calls (progress
    /// within a phase) are skipped while another is running.
    fn call(&self, what: &str, done: u64, total: u64, optional: bool) {
        let Some(cb) = &self.callback else { return };
        if self.failed.load(Ordering::Acquire) {
            return;
        }
        if optional && self.calling.swap(true, Ordering::AcqRel) {
            return;
        }
        let outcome = Python::attach(|py| {
            cb.call1(py, (what, done.min(total), total))
                // Ctrl-C while we work: remembered like a callback's exception.
                .and_then(|_| py.check_signals())
        });
        if optional {
            self.calling.store(false, Ordering::Release);
        }
        if let Err(e) = outcome {
            let mut slot = self.error.lock().unwrap_or_else(|e| e.into_inner());
            if slot.is_none() {
                *slot = Some(e);
            }
            self.failed.store(true, Ordering::Release);
        }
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
        self.call(what, 0, total, false);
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
        self.call(&what, done, total, true);
    }

    fn finish(&self) {
        if self.callback.is_none() {
            return;
        }
        let (what, total) = {
            let phase = self.phase.lock().unwrap_or_else(|e| e.into_inner());
            (phase.what.clone(), phase.total)
        };
        self.call(&what, total, total, false);
    }
}
