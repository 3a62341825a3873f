//! Where the tests find `../shared` (beside the checkout): the paper's test
//! images (`data/`) and reference outputs of the paper's own code
//! (`reference/`). Tests that need them are marked
//! `#[ignore = "needs ../shared/..."]`, so `cargo test` lists them as ignored
//! instead of passing them in silence; `cargo test --workspace -- --ignored`
//! runs them (`.ci/run` does where `../shared` exists). The README says
//! where the images come from.

use std::path::PathBuf;

/// `../shared/SUB`; panics with a message that says what is missing and
/// where to get it when it is absent (a test that needs it was asked to run).
pub fn path(sub: &str) -> PathBuf {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared")).join(sub);
    assert!(
        p.exists(),
        "this test needs {} (../shared/{sub} beside the checkout), which is absent; see the README, \"Tests and the paper's images\"",
        p.display()
    );
    p
}
