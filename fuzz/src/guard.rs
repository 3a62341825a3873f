//! What makes a crash visible: an allocator that treats any single
//! allocation over a cap as a crash, a watchdog for executions that hang, and
//! a quiet panic hook.
//!
//! An allocation the system refuses aborts the process, and a reader that
//! trusts a declared size asks for far more than the memory guard allows;
//! [`CappedAlloc`] aborts on such a request even where the system would
//! grant it (with overcommit it often does), so the campaign catches it on
//! any machine. The campaign sets the library's memory limit well below the
//! cap, so a reader that checks first never comes near it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// The largest single allocation the harness allows: 1 GiB.
pub const ALLOCATION_CAP_BYTES: usize = 1 << 30;

/// The library's memory limit during a campaign: 256 MiB.
pub const CAMPAIGN_MEMORY_LIMIT_BYTES: u64 = 256 << 20;

/// How long one execution may run before it counts as a hang.
pub const HANG_AFTER: Duration = Duration::from_secs(20);

/// The system allocator, with [`ALLOCATION_CAP_BYTES`] as a crash.
pub struct CappedAlloc;

unsafe impl GlobalAlloc for CappedAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        check(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        check(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        check(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn check(size: usize) {
    if size > ALLOCATION_CAP_BYTES {
        // No allocation from here on: write the fixed message and abort.
        let msg = b"\nmulticapture-fuzz: CRASH: an allocation over the 1 GiB cap (a size taken from the input without a check)\n";
        use std::io::Write;
        let _ = std::io::stderr().write_all(msg);
        std::process::abort();
    }
}

/// Milliseconds since [`START`] at which the running execution began; 0
/// while none runs.
static RUNNING_SINCE_MS: AtomicU64 = AtomicU64::new(0);
/// The index of the running target in [`crate::targets::TARGETS`].
static RUNNING_TARGET: AtomicUsize = AtomicUsize::new(0);
static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();

fn now_ms() -> u64 {
    START.get_or_init(Instant::now).elapsed().as_millis() as u64 + 1
}

/// Marks the start (`Some(target index)`) or the end (`None`) of an execution.
pub fn running(target: Option<usize>) {
    match target {
        Some(t) => {
            RUNNING_TARGET.store(t, Ordering::Relaxed);
            RUNNING_SINCE_MS.store(now_ms(), Ordering::Release);
        }
        None => RUNNING_SINCE_MS.store(0, Ordering::Release),
    }
}

/// Starts the watchdog thread (once): an execution that runs longer than
/// [`HANG_AFTER`] aborts the process with a message naming its target.
pub fn start_watchdog() {
    static STARTED: std::sync::Once = std::sync::Once::new();
    STARTED.call_once(|| {
        now_ms();
        std::thread::spawn(|| {
            loop {
                std::thread::sleep(Duration::from_millis(500));
                let since = RUNNING_SINCE_MS.load(Ordering::Acquire);
                if since != 0 && now_ms().saturating_sub(since) > HANG_AFTER.as_millis() as u64 {
                    let t = &crate::targets::TARGETS[RUNNING_TARGET.load(Ordering::Relaxed)];
                    eprintln!(
                        "\nmulticapture-fuzz: CRASH: target {} ran longer than {:?} (a hang)",
                        t.name, HANG_AFTER
                    );
                    std::process::abort();
                }
            }
        });
    });
}

/// Replaces the panic hook with one that prints one line (the campaign
/// counts panics as crashes and saves their inputs itself).
pub fn quiet_panics() {
    std::panic::set_hook(Box::new(|info| {
        eprintln!("multicapture-fuzz: CRASH: panic: {info}");
    }));
}
