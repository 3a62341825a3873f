//! # multicapture
//!
//! Turns many fast captures of one exposure into one still image free of motion
//! blur, low in noise and high in dynamic range, after "Motion Compensated SNR
//! and Dynamic Range Enhancement with Motion Blur Prevention using
//! Multicapture" (the paper; see `DESIGN.md`).
//!
//! The modules follow the data flow of the paper's Figure 5:
//!
//! ```text
//! scene(t) --simulate--> CaptureStack --motion--> MotionField --tracks--> Tracks
//!                              \_____________________________________________/
//!                                                  |
//!                                       estimate --> HDR image --> metrics / report
//! ```
//!
//! - [`stack`]: the capture stack and its sidecar (the interchange format);
//! - [`io`]: reading and writing stacks, scenes and output images;
//! - [`simulate`]: the paper's camera simulator (section II.1, appendix
//!   `createChargeDistribution`);
//! - [`motion`]: motion estimation (section II, appendix `calculateMVFpix`);
//! - [`tracks`]: trajectories from motion fields (appendix `convert`, `qModifier`);
//! - [`estimate`]: photocurrent estimators (section II.2);
//! - [`pipeline`]: the motion stage and the estimator together, what
//!   `multicapture reconstruct` runs;
//! - [`colour`]: Bayer mosaic stacks: motion on the binned luminance, each
//!   channel along the tracks, demosaic on the estimates;
//! - [`calibrate`]: gain, read noise, dark current and full well from the
//!   stacks themselves (EMVA 1288 photon transfer);
//! - [`metrics`]: image-quality measures against ground truth (section III);
//! - [`reproduce`]: the paper's Table 1 and Figures 6-7, end to end;
//! - [`report`]: figures and the demo's HTML report;
//! - [`pixel_maps`]: per-pixel fixed-pattern maps (EMVA 1288's PRNU and
//!   DSNU) that the simulator draws and the estimators use;
//! - [`limits`]: the memory guard every reader and command checks before it
//!   allocates.
#![deny(missing_docs)]

pub mod calibrate;
pub mod colour;
pub mod error;
pub mod estimate;
pub mod io;
pub mod limits;
pub mod metrics;
pub mod motion;
pub mod pipeline;
pub mod pixel_maps;
pub mod progress;
pub mod report;
pub mod reproduce;
pub mod simulate;
pub mod stack;
pub mod tracks;

#[cfg(test)]
mod shared_data;

pub use error::{Error, Result};
pub use pixel_maps::PixelMaps;
pub use progress::{NoProgress, Progress};
pub use stack::{CaptureStack, MotionTruth, ReadMode, StackMeta, Truth, Units};
