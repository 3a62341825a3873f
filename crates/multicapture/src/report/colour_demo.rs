//! The colour version of the demo report (`multicapture demo --colour`,
//! [`crate::colour`]): the built-in colour chart (`chart:colour-checker`,
//! no data file) moving over an RGGB sensor, the per-pixel estimators and
//! blue along tracks reconstructed in colour, and an HTML page with the
//! sRGB previews, error maps and the per-channel metrics and z spreads.
//!
//! Beside `index.html` it writes the stack (`stack.npy`, `stack.json`,
//! `stack.truth.npy` the luma truth, `stack.truth_rgb.npy` the RGB truth)
//! and each method's RGB image `<slug>.npy` `(rows, cols, 3)`, so that
//! `multicapture evaluate <slug>.npy --truth stack.json` prints the same
//! numbers.

use std::fmt::Write;
use std::path::Path;

use ndarray::{Array2, Array3, ArrayView3};
use serde::Serialize;

use super::figures::{error_map, upscale_rgb};
use super::{OutputSet, commit_all, escape, slug};
use crate::colour::metrics::{
    ColourMetrics, evaluate_colour, level_scales, standardized_errors_colour, to_levels,
};
use crate::colour::{Cfa, ColourReconstruction, DEFAULT_QE_RGB, reconstruct_colour};
use crate::error::Result;
use crate::io::image_file::preview_code;
use crate::io::stack_file;
use crate::pipeline::{EstimatorKind, MotionMethod, ReconstructOptions};
use crate::progress::{NoProgress, Progress};
use crate::simulate::{MotionSpec, SensorConfig, Simulation, Window, sample_motion};

/// Enlargement of the image panels.
const PANEL_SCALE: usize = 2;
/// Full scale of the error maps, scene levels.
const ERROR_SCALE_LEVELS: f64 = 25.0;
/// Margin left out of the z spreads, pixels.
const Z_MARGIN: usize = 4;

/// The methods of the colour demo: name, estimator, motion.
pub const COLOUR_ROWS: [(&str, EstimatorKind, MotionMethod); 6] = [
    (
        "10 ms (first capture)",
        EstimatorKind::First,
        MotionMethod::None,
    ),
    (
        "160 ms (last capture)",
        EstimatorKind::Last,
        MotionMethod::None,
    ),
    ("liu (per pixel)", EstimatorKind::Liu, MotionMethod::None),
    ("blue, no motion", EstimatorKind::Blue, MotionMethod::None),
    ("auto + blue", EstimatorKind::Blue, MotionMethod::Auto),
    ("oracle + blue", EstimatorKind::Blue, MotionMethod::Oracle),
];

/// One method's result.
#[derive(Debug, Clone)]
pub struct ColourRow {
    /// The method's name.
    pub name: &'static str,
    /// What ran.
    pub opts: ReconstructOptions,
    /// The reconstruction.
    pub output: ColourReconstruction,
    /// Its metrics against the RGB truth.
    pub metrics: ColourMetrics,
    /// Per channel (R, G, B) the z spread of the measured and of the
    /// interpolated values, where the estimator has a variance.
    pub z_std: Option<[[f64; 2]; 3]>,
}

/// The colour demo's results, ready to write.
#[derive(Debug, Clone)]
pub struct ColourDemo {
    /// The simulation (stack and truths).
    pub sim: Simulation,
    /// The sensor window on the chart.
    pub window: Window,
    /// Total shift over the exposure, pixels.
    pub shift_px: [f64; 2],
    /// Every method, in [`COLOUR_ROWS`] order.
    pub rows: Vec<ColourRow>,
}

/// The colour demo's setup: a 120x180 window of the colour chart, linear
/// motion 4,4, the paper's sensor under an RGGB mosaic with
/// [`DEFAULT_QE_RGB`], noise seed `seed`.
pub fn run_colour_demo(seed: u64, progress: &dyn Progress) -> Result<ColourDemo> {
    let sensor = SensorConfig {
        seed,
        ..SensorConfig::default()
    };
    let window = Window {
        row: 31,
        col: 45,
        rows: 120,
        cols: 180,
    };
    let shift_px = [4.0, 4.0];
    let spec = MotionSpec::Linear {
        drow: shift_px[0],
        dcol: shift_px[1],
    };
    let motion = sample_motion(&spec, sensor.captures, sensor.substeps)?;
    let sim = crate::simulate::simulate_colour_motion(
        &crate::colour::chart::colour_checker(),
        window,
        None,
        &motion,
        &sensor,
        Cfa::Rggb,
        DEFAULT_QE_RGB,
        &NoProgress,
    )?;
    progress.start("colour demo", COLOUR_ROWS.len() as u64);
    let mut rows = Vec::with_capacity(COLOUR_ROWS.len());
    for (name, estimator, motion) in COLOUR_ROWS {
        let opts = ReconstructOptions { motion, estimator };
        rows.push(score(&sim, name, opts)?);
        progress.inc(1);
    }
    progress.finish();
    Ok(ColourDemo {
        sim,
        window,
        shift_px,
        rows,
    })
}

/// Runs one method and scores it.
fn score(sim: &Simulation, name: &'static str, opts: ReconstructOptions) -> Result<ColourRow> {
    let output = reconstruct_colour(&sim.stack, None, &opts, &NoProgress)?;
    let truth = sim.truth_rgb.as_ref().expect("a colour simulation");
    let (meta, n) = (sim.stack.meta(), sim.stack.captures());
    let metrics = evaluate_colour(output.rgb_dv.view(), truth.view(), meta, n)?;
    let z_std = match &output.variance_dv2 {
        Some(v) => Some(
            standardized_errors_colour(
                output.rgb_dv.view(),
                v.view(),
                output.source.view(),
                truth.view(),
                meta,
                n,
                Z_MARGIN,
            )?
            .map(|c| c.map(|z| z.std)),
        ),
        None => None,
    };
    Ok(ColourRow {
        name,
        opts,
        output,
        metrics,
        z_std,
    })
}

/// One method's entry of `metrics.json`.
#[derive(Serialize)]
struct Entry<'a> {
    name: &'a str,
    file: String,
    estimator: &'static str,
    motion: &'static str,
    #[serde(flatten)]
    metrics: ColourMetrics,
    /// `[[measured, interpolated]; 3]`, R G B.
    z_std: Option<[[f64; 2]; 3]>,
}

impl ColourDemo {
    /// An RGB image in DV as scene levels per channel.
    fn levels(&self, rgb_dv: ArrayView3<f32>) -> Result<Array3<f32>> {
        let scales = level_scales(self.sim.stack.meta(), self.sim.stack.captures())?;
        Ok(to_levels(rgb_dv, scales))
    }

    /// An sRGB panel of a levels image (255 levels white).
    fn panel(levels: &Array3<f32>) -> Array3<u8> {
        upscale_rgb(&levels.mapv(|v| preview_code(v, 255.0)), PANEL_SCALE)
    }

    /// The error map of a levels image: the RMS over channels of `image -
    /// truth` per pixel.
    fn error_panel(&self, levels: &Array3<f32>) -> Result<Array3<u8>> {
        let truth = self.sim.truth_rgb.as_ref().expect("colour");
        let (rows, cols, _) = levels.dim();
        let rms = Array2::from_shape_fn((rows, cols), |(r, c)| {
            let s: f64 = (0..3)
                .map(|ch| (f64::from(levels[[r, c, ch]]) - f64::from(truth[[r, c, ch]])).powi(2))
                .sum();
            (s / 3.0).sqrt() as f32
        });
        let zero = Array2::<f32>::zeros((rows, cols));
        Ok(upscale_rgb(
            &error_map(rms.view(), zero.view(), ERROR_SCALE_LEVELS)?,
            PANEL_SCALE,
        ))
    }

    /// `metrics.json`: one entry per method.
    pub fn metrics_json(&self) -> Result<String> {
        let entries: Vec<Entry> = self
            .rows
            .iter()
            .map(|r| Entry {
                name: r.name,
                file: format!("{}.npy", slug(r.name)),
                estimator: r.opts.estimator.name(),
                motion: r.opts.motion.name(),
                metrics: r.metrics,
                z_std: r.z_std,
            })
            .collect();
        serde_json::to_string_pretty(&entries)
            .map_err(|e| crate::Error::format("metrics.json", format!("serializing: {e}")))
    }

    /// Every file except the stack.
    pub fn outputs(&self) -> Result<OutputSet> {
        let mut out = OutputSet::new();
        let truth = self.sim.truth_rgb.as_ref().expect("colour");
        out.add_png_rgb("truth.png", &Self::panel(truth))?;
        for r in &self.rows {
            let s = slug(r.name);
            out.add_npy_f32(format!("{s}.npy"), &r.output.rgb_dv)?;
            let levels = self.levels(r.output.rgb_dv.view())?;
            out.add_png_rgb(format!("{s}.png"), &Self::panel(&levels))?;
            out.add_png_rgb(format!("{s}_error.png"), &self.error_panel(&levels)?)?;
        }
        out.add("metrics.json", self.metrics_json()?.into_bytes())?;
        out.add("index.html", self.html().into_bytes())?;
        Ok(out)
    }

    /// The HTML page.
    pub fn html(&self) -> String {
        let mut h = String::new();
        h.push_str(&super::html_head("multicapture colour demo", 360));
        self.intro(&mut h);
        self.metrics_table(&mut h);
        self.images(&mut h);
        h.push_str("<p>Written by <code>multicapture demo --colour</code>.</p></body></html>\n");
        h
    }

    fn intro(&self, h: &mut String) {
        let s = &self.sim.stack;
        let w = self.window;
        let _ = write!(
            h,
            "<h1>multicapture colour demo</h1><p>The built-in <code>chart:colour-checker</code> \
             (the 24 ColorChecker patches on a dead-leaves texture), sensor window {},{} of \
             {}x{} pixels under an RGGB Bayer mosaic with quantum efficiencies R {} G {} B {}, \
             moving {},{} pixels (down, right) over {} captures of {} ms; read noise {} e-, \
             8-bit ADC with automatic gain. Motion is estimated on the 2x2-binned luminance; \
             each channel is estimated from the samples of its own colour along the tracks and \
             the rest demosaicked bilinearly from the estimates (<code>docs/colour.md</code>).</p>",
            w.row,
            w.col,
            w.rows,
            w.cols,
            DEFAULT_QE_RGB[0],
            DEFAULT_QE_RGB[1],
            DEFAULT_QE_RGB[2],
            self.shift_px[0],
            self.shift_px[1],
            s.captures(),
            s.meta().tau_s * 1e3,
            s.meta().read_noise_e,
        );
        h.push('\n');
    }

    fn metrics_table(&self, h: &mut String) {
        h.push_str(
            "<h2>Metrics</h2><p>PSNR (peak 255 levels) of each channel and of all three \
             against the RGB truth, each channel converted to scene levels with its own \
             electrons per level (<code>multicapture evaluate SLUG.npy --truth stack.json</code> \
             prints the same; also <code>metrics.json</code>); z std: the spread of (estimate - \
             truth) / sigma per channel, over the values measured along the tracks / the \
             interpolated ones (1 is honest; the interpolated values' variance leaves out the \
             interpolation error).</p>\n<table><tr><th>method</th><th>psnr</th><th>R</th>\
             <th>G</th><th>B</th><th>luma</th><th>z std R</th><th>z std G</th><th>z std B</th></tr>\n",
        );
        let f = super::demo::fmt_metric;
        for r in &self.rows {
            let m = &r.metrics;
            let z = |ch: usize| match r.z_std {
                Some(z) => format!("{:.3} / {:.3}", z[ch][0], z[ch][1]),
                None => "-".to_string(),
            };
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td>\
                 <td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td>\
                 <td class=\"n\">{}</td><td class=\"n\">{}</td></tr>",
                escape(r.name),
                f(m.psnr_db),
                f(m.psnr_db_r),
                f(m.psnr_db_g),
                f(m.psnr_db_b),
                f(m.psnr_db_luma),
                z(0),
                z(1),
                z(2)
            );
        }
        h.push_str("</table>\n");
    }

    fn images(&self, h: &mut String) {
        let side = self.window.cols * PANEL_SCALE;
        let _ = write!(
            h,
            "<h2>Images</h2><p>sRGB previews of the scene levels (255 white, no tone \
             mapping), enlarged {PANEL_SCALE}x; under each, the per-pixel RMS error over the \
             channels, black 0 to pale yellow {ERROR_SCALE_LEVELS} levels.</p>\n\
             <div class=\"grid\"><figure><img src=\"truth.png\" width=\"{side}\" alt=\"truth\">\
             <figcaption>truth</figcaption></figure>\n"
        );
        for r in &self.rows {
            let s = slug(r.name);
            let _ = writeln!(
                h,
                "<figure><img src=\"{s}.png\" width=\"{side}\" alt=\"{n}\">\
                 <img src=\"{s}_error.png\" width=\"{side}\" alt=\"{n} error\">\
                 <figcaption><b>{n}</b>: psnr {p} dB</figcaption></figure>",
                n = escape(r.name),
                p = super::demo::fmt_metric(r.metrics.psnr_db),
            );
        }
        h.push_str("</div>\n");
    }

    /// Writes everything into `dir` (created if missing): the report is
    /// staged, the RGB truth and the stack are written, then the report is
    /// committed.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let staged = self.outputs()?.stage_in(dir)?;
        let stack_path = dir.join("stack.npy");
        let mut stack = self.sim.stack.clone();
        let mut meta = stack.meta().clone();
        let rgb = self.sim.truth_rgb.as_ref().expect("colour");
        let name = crate::colour::image::write_truth_rgb(&stack_path, rgb)?;
        if let Some(c) = meta.truth.as_mut().and_then(|t| t.colour.as_mut()) {
            c.image = name;
        }
        stack.set_meta(meta)?;
        stack_file::write_stack(&stack_path, &stack, Some(&self.sim.truth))?;
        commit_all(staged)
    }
}
