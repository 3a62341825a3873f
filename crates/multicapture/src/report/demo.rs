//! The `multicapture demo` report: a built-in chart moving over the sensor,
//! every method of the Table 1 rows ([`crate::reproduce::TABLE1_ROWS`]) on
//! the same stack, and a self-contained HTML page with the images beside it.
//!
//! What the page shows (the paper's section III on a scene that needs no
//! data file):
//!
//! - the truth, the short (10 ms, scaled to the full exposure) and long (160
//!   ms) captures and every reconstruction, all in scene levels with one
//!   display mapping ([`super::figures::levels_to_gray`]), enlarged 3x;
//! - per method an error map `|image - truth|` in levels on a fixed colour
//!   scale of [`ERROR_SCALE_LEVELS`] levels (written on the page);
//! - the paper's estimated and perfect motion fields as quiver plots
//!   (Figure 6) at the first interval in which the scene moves;
//! - the paper's Figure 4 for two tracked scene points: the cumulative charge
//!   `Q_k` (electrons) against capture `k` at every pixel the point visits,
//!   the captures it spends at each pixel drawn thick, and the charge the
//!   point itself delivered along its track;
//! - the metrics table: [`crate::metrics::evaluate`] of each output image,
//!   the numbers `multicapture evaluate` prints for `<slug>.npy` against
//!   `stack.json` (also in `metrics.json`).
//!
//! Beside `index.html` it writes `stack.npy` + `stack.json` +
//! `stack.truth.npy` (the simulated stack) and `<slug>.npy` (each output
//! image in DV, [`super::slug`] of the row name), so anyone can rerun
//! `evaluate` on them.

use std::fmt::Write;
use std::path::Path;

use ndarray::{Array2, ArrayView3, Axis};
use serde::Serialize;

use super::figures::{QuiverStyle, error_map, levels_to_gray, quiver, upscale_gray, upscale_rgb};
use super::svg::{LinePlot, Series};
use super::{OutputSet, commit_all, escape, slug};
use crate::error::Result;
use crate::io::stack_file;
use crate::metrics::ImageMetrics;
use crate::motion::MotionField;
use crate::pipeline::{EstimatorKind, MotionMethod, stack_in_dv, truth_displacement};
use crate::progress::{NoProgress, Progress};
use crate::reproduce::{RowResult, TABLE1_ROWS, TableRow, run_row};
use crate::simulate::{Chart, MotionSpec, SensorConfig, Window, sample_motion, simulate_motion};
use crate::stack::CaptureStack;

/// Full scale of the error maps, scene levels (errors at or above it are
/// pale yellow).
pub const ERROR_SCALE_LEVELS: f64 = 25.0;
/// Enlargement of the image panels.
pub const PANEL_SCALE: usize = 3;

/// What the demo simulates and runs.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoConfig {
    /// The scene.
    pub chart: Chart,
    /// The sensor window on the chart.
    pub window: Window,
    /// The paper's black border, pixels.
    pub border_px: usize,
    /// Total shift over the exposure, `(drow, dcol)` pixels.
    pub shift_px: [f64; 2],
    /// The sensor (its seed included).
    pub sensor: SensorConfig,
    /// The methods.
    pub rows: Vec<TableRow>,
}

impl Default for DemoConfig {
    /// `chart:dead-leaves`, window 1,1,128,128, border 16, linear 4,4, the
    /// paper's sensor with seed 1, every Table 1 row.
    fn default() -> Self {
        DemoConfig {
            chart: Chart::DeadLeaves,
            window: Window {
                row: 1,
                col: 1,
                rows: 128,
                cols: 128,
            },
            border_px: 16,
            shift_px: [4.0, 4.0],
            sensor: SensorConfig {
                seed: 1,
                ..SensorConfig::default()
            },
            rows: TABLE1_ROWS.to_vec(),
        }
    }
}

/// One method's entry of `metrics.json`.
#[derive(Debug, Clone, Serialize)]
struct MetricsEntry<'a> {
    name: &'a str,
    slug: String,
    file: String,
    estimator: &'static str,
    motion: &'static str,
    #[serde(flatten)]
    metrics: ImageMetrics,
}

/// The demo's results, ready to write.
#[derive(Debug, Clone)]
pub struct Demo {
    /// What ran.
    pub config: DemoConfig,
    /// The simulated stack.
    pub stack: CaptureStack<'static>,
    /// Its truth, scene levels.
    pub truth: Array2<f32>,
    /// Each row's result, in row order.
    pub results: Vec<RowResult>,
}

/// Simulates the scene and runs every row. `progress` counts rows.
pub fn run_demo(cfg: &DemoConfig, progress: &dyn Progress) -> Result<Demo> {
    let scene = cfg.chart.render();
    let spec = MotionSpec::Linear {
        drow: cfg.shift_px[0],
        dcol: cfg.shift_px[1],
    };
    let motion = sample_motion(&spec, cfg.sensor.captures, cfg.sensor.substeps)?;
    let sim = simulate_motion(
        &scene,
        cfg.window,
        Some(cfg.border_px),
        &motion,
        &cfg.sensor,
        &NoProgress,
    )?;
    progress.start("demo", cfg.rows.len() as u64);
    let mut results = Vec::with_capacity(cfg.rows.len());
    for row in &cfg.rows {
        results.push(run_row(
            &sim.stack,
            sim.truth.view(),
            sim.motion_field.as_ref().map(|f| f.view()),
            row,
            &NoProgress,
        )?);
        progress.inc(1);
    }
    progress.finish();
    Ok(Demo {
        config: cfg.clone(),
        stack: sim.stack,
        truth: sim.truth,
        results,
    })
}

/// Distinct line colours of the charge plots.
const COLORS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf",
];

impl Demo {
    /// The `metrics.json` text: a list of `{name, slug, file, estimator,
    /// motion, paper_std, rmse, psnr_db, ssim}` in row order.
    pub fn metrics_json(&self) -> Result<String> {
        let entries: Vec<MetricsEntry> = self
            .config
            .rows
            .iter()
            .zip(&self.results)
            .map(|(row, r)| MetricsEntry {
                name: row.name,
                slug: slug(row.name),
                file: format!("{}.npy", slug(row.name)),
                estimator: row.estimator.name(),
                motion: row.motion.name(),
                metrics: r.metrics,
            })
            .collect();
        serde_json::to_string_pretty(&entries)
            .map_err(|e| crate::Error::format("metrics.json", format!("serializing: {e}")))
    }

    /// The estimated and perfect paper fields (rows paper + paper and oracle
    /// + paper), when they ran.
    fn paper_fields(&self) -> (Option<&MotionField>, Option<&MotionField>) {
        let find = |motion| {
            self.config
                .rows
                .iter()
                .position(|r| r.estimator == EstimatorKind::Paper && r.motion == motion)
                .and_then(|i| self.results[i].output.paper_field.as_ref())
        };
        (find(MotionMethod::Paper), find(MotionMethod::Oracle))
    }

    /// The first interval in which the perfect field moves (0 if none).
    fn moving_interval(&self) -> usize {
        match self.paper_fields().1 {
            Some(f) => (0..f.intervals())
                .find(|&t| f.vectors().index_axis(Axis(0), t).iter().any(|&x| x != 0.0))
                .unwrap_or(0),
            None => 0,
        }
    }

    /// Two scene points for the charge plots: on a grid of every 8th pixel
    /// whose truth track stays inside the lit part of the sensor, the two whose visited pixels'
    /// truth levels spread most (so the charge slopes differ visibly).
    fn tracked_points(&self, disp: &ndarray::Array4<f32>) -> Vec<(usize, usize)> {
        let (n, rows, cols, _) = disp.dim();
        let mut scored: Vec<(f64, (usize, usize))> = Vec::new();
        for r in (4..rows).step_by(8) {
            for c in (4..cols).step_by(8) {
                let Some(path) = visited(disp, r, c, rows, cols) else {
                    continue;
                };
                // Inside the lit part (away from the black border), so
                // the plot shows the scene's own contrast.
                let b = self.config.border_px;
                let lit = |&(pr, pc, _, _): &(usize, usize, usize, usize)| {
                    pr >= b && pc >= b && pr + b < rows && pc + b < cols
                };
                if path.len() < 2 || n == 0 || !path.iter().all(lit) {
                    continue;
                }
                let lv: Vec<f64> = path
                    .iter()
                    .map(|&(pr, pc, _, _)| f64::from(self.truth[[pr, pc]]))
                    .collect();
                let m = lv.iter().sum::<f64>() / lv.len() as f64;
                let v = lv.iter().map(|x| (x - m).powi(2)).sum::<f64>();
                scored.push((v, (r, c)));
            }
        }
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        scored.into_iter().take(2).map(|(_, p)| p).collect()
    }

    /// The Figure 4 plot of the point first seen at `(r, c)`.
    fn charge_plot(
        &self,
        q_e: ArrayView3<f64>,
        disp: &ndarray::Array4<f32>,
        r: usize,
        c: usize,
    ) -> String {
        let (_, rows, cols) = q_e.dim();
        let path = visited(disp, r, c, rows, cols).unwrap_or_default();
        let n = q_e.dim().0 - 1;
        let mut series = Vec::new();
        for (i, &(pr, pc, k0, k1)) in path.iter().enumerate() {
            let color = COLORS[i % COLORS.len()].to_string();
            let all: Vec<(f64, f64)> = (0..=n).map(|k| (k as f64, q_e[[k, pr, pc]])).collect();
            series.push(Series {
                label: format!("pixel ({pr}, {pc})"),
                color: color.clone(),
                width: 1.0,
                dash: None,
                points: all.clone(),
                markers: false,
            });
            // The captures k0..=k1 the point spends here: reads k0 - 1 ..= k1.
            series.push(Series {
                label: String::new(),
                color,
                width: 4.0,
                dash: None,
                points: all[k0 - 1..=k1].to_vec(),
                markers: true,
            });
        }
        // The charge the point itself delivered: the sum of its increments.
        let mut acc = 0.0;
        let mut own = vec![(0.0, 0.0)];
        for k in 1..=n {
            if let Some(&(pr, pc, _, _)) = path.iter().find(|p| p.2 <= k && k <= p.3) {
                acc += q_e[[k, pr, pc]] - q_e[[k - 1, pr, pc]];
                own.push((k as f64, acc));
            }
        }
        series.push(Series {
            label: "along the track".to_string(),
            color: "black".to_string(),
            width: 2.0,
            dash: Some("6 4".to_string()),
            points: own,
            markers: false,
        });
        if let Some(t) = self.stack.meta().truth.as_ref() {
            let mu = f64::from(self.truth[[r, c]]) * t.electrons_per_level_per_capture;
            series.push(Series {
                label: "truth (mean)".to_string(),
                color: "#888".to_string(),
                width: 1.5,
                dash: Some("2 3".to_string()),
                points: vec![(0.0, 0.0), (n as f64, mu * n as f64)],
                markers: false,
            });
        }
        LinePlot {
            title: format!("Scene point first seen at pixel ({r}, {c})"),
            x_label: "capture k".to_string(),
            y_label: "Q_k (electrons)".to_string(),
            series,
        }
        .to_svg(720.0, 340.0)
    }

    /// Every file except the stack: `index.html`, `metrics.json`, `<slug>.npy`
    /// and the PNGs.
    pub fn outputs(&self) -> Result<OutputSet> {
        let mut out = OutputSet::new();
        let truth_gray = levels_to_gray(self.truth.view());
        out.add_png_gray("truth.png", &upscale_gray(&truth_gray, PANEL_SCALE))?;
        for (row, r) in self.config.rows.iter().zip(&self.results) {
            let s = slug(row.name);
            out.add_npy_f32(format!("{s}.npy"), &r.output.reconstruction.image_dv)?;
            out.add_png_gray(
                format!("{s}.png"),
                &upscale_gray(&levels_to_gray(r.levels.view()), PANEL_SCALE),
            )?;
            let err = error_map(r.levels.view(), self.truth.view(), ERROR_SCALE_LEVELS)?;
            out.add_png_rgb(format!("{s}_error.png"), &upscale_rgb(&err, PANEL_SCALE))?;
        }
        let t = self.moving_interval();
        let (est, perfect) = self.paper_fields();
        let style = QuiverStyle {
            px_per_motion_px: Some(0.6 * 24.0),
            ..QuiverStyle::default()
        };
        for (name, field) in [
            ("motion_estimated.png", est),
            ("motion_perfect.png", perfect),
        ] {
            if let Some(f) = field {
                out.add_png_gray(name, &quiver(f, t, &style, Some(truth_gray.view()))?)?;
            }
        }
        out.add("metrics.json", self.metrics_json()?.into_bytes())?;
        out.add("index.html", self.html()?.into_bytes())?;
        Ok(out)
    }

    /// The HTML page (self-contained apart from the PNGs beside it).
    pub fn html(&self) -> Result<String> {
        let cfg = &self.config;
        let n = self.stack.captures();
        let mut h = String::new();
        h.push_str(&super::html_head("multicapture demo", 384));
        let _ = write!(
            h,
            "<h1>multicapture demo</h1><p>A built-in <code>chart:{chart}</code> scene, sensor \
             window {r},{c} of {rows}x{cols} pixels with the paper's black border of {b} px, \
             moving {dr},{dc} pixels (down, right) over the exposure; {n} captures of {tau} ms \
             (plus the reset read), read noise {rn} e-, {ph} photons per level per capture, QE \
             {qe}, {bits}-bit ADC with automatic gain, seed {seed}. Every method runs on the same \
             stack (<code>stack.npy</code> + <code>stack.json</code>).</p>",
            chart = cfg.chart.name(),
            r = cfg.window.row,
            c = cfg.window.col,
            rows = cfg.window.rows,
            cols = cfg.window.cols,
            b = cfg.border_px,
            dr = cfg.shift_px[0],
            dc = cfg.shift_px[1],
            tau = cfg.sensor.tau_s * 1e3,
            rn = cfg.sensor.read_noise_e,
            ph = cfg.sensor.photons_per_level,
            qe = cfg.sensor.qe,
            bits = cfg
                .sensor
                .adc_bits
                .map(|b| b.to_string())
                .unwrap_or_else(|| "no".into()),
            seed = cfg.sensor.seed,
        );
        h.push('\n');
        h.push_str(
            "<h2>Metrics</h2><p>From <code>metrics::evaluate</code> of each output image \
             (<code>multicapture evaluate SLUG.npy --truth stack.json</code> prints the same; \
             also in <code>metrics.json</code>): <b>paper_std</b> is the paper's Table 1 \
             figure, std of (image in DV - truth in levels); RMSE, PSNR (peak 255) and SSIM \
             compare the image converted to scene levels with the truth.</p>\n<table><tr>\
             <th>method</th><th>estimator</th><th>motion</th><th>file</th><th>paper_std</th>\
             <th>rmse (levels)</th><th>psnr (dB)</th><th>ssim</th></tr>\n",
        );
        for (row, r) in cfg.rows.iter().zip(&self.results) {
            let m = &r.metrics;
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td><code>{}.npy</code></td>\
                 <td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td>\
                 <td class=\"n\">{}</td></tr>",
                escape(row.name),
                row.estimator.name(),
                row.motion.name(),
                slug(row.name),
                fmt_metric(m.paper_std),
                fmt_metric(m.rmse),
                fmt_metric(m.psnr_db),
                fmt_metric(m.ssim)
            );
        }
        h.push_str("</table>\n");
        let side = cfg.window.cols * PANEL_SCALE;
        let _ = write!(
            h,
            "<h2>Images</h2><p>Every panel in scene levels, <code>round(clamp(level, 0, \
             255))</code>, the same mapping for all (the 10 ms capture scaled to the full \
             exposure), enlarged {PANEL_SCALE}x. Under each image its error map \
             |image - truth| in levels: {}</p>\n<div class=\"grid\">\
             <figure><img src=\"truth.png\" width=\"{side}\" alt=\"truth\">\
             <figcaption>truth</figcaption></figure>\n",
            error_scale_svg()
        );
        for (row, r) in cfg.rows.iter().zip(&self.results) {
            let s = slug(row.name);
            let _ = writeln!(
                h,
                "<figure><img src=\"{s}.png\" width=\"{side}\" alt=\"{name}\">\
                 <img src=\"{s}_error.png\" width=\"{side}\" alt=\"{name} error\">\
                 <figcaption><b>{name}</b> ({est}, motion {mot}): rmse {rmse} levels</figcaption></figure>",
                name = escape(row.name),
                est = row.estimator.name(),
                mot = row.motion.name(),
                rmse = fmt_metric(r.metrics.rmse),
            );
        }
        h.push_str("</div>\n");
        let (est, perfect) = self.paper_fields();
        if est.is_some() || perfect.is_some() {
            let t = self.moving_interval();
            let _ = write!(
                h,
                "<h2>Motion fields (the paper's Figure 6)</h2><p>Interval t = {t} (between \
                 captures {} and {}, the first in which the scene moves), every 4th vector, 6 px \
                 per sensor pixel, over the faded truth; an arrow points where the scene content \
                 moves; gray dots are zero vectors.</p><div class=\"grid\">",
                t + 1,
                t + 2
            );
            for (file, what, f) in [
                (
                    "motion_estimated.png",
                    "estimated (the paper's 3x3 block matcher)",
                    est,
                ),
                (
                    "motion_perfect.png",
                    "perfect (the paper's realMVF from the true motion)",
                    perfect,
                ),
            ] {
                if let Some(f) = f {
                    let _ = write!(
                        h,
                        "<figure><img src=\"{file}\" width=\"{}\" alt=\"{what}\">\
                         <figcaption>{what}</figcaption></figure>",
                        f.cols() * 6 * 2 / 3
                    );
                }
            }
            h.push_str("</div>\n");
        }
        // Figure 4 plots from the true motion.
        if let Ok(disp) = truth_displacement(&self.stack, None) {
            let gain = self.stack.meta().gain_e_per_dv;
            let q_e = stack_in_dv(&self.stack).mapv(|v| v * gain);
            h.push_str(
                "<h2>Charge against time (the paper's Figure 4)</h2><p>The cumulative charge \
                 Q_k (electrons, after CDS) of every pixel a scene point visits under the true \
                 motion, against capture k; thick with dots: the reads of the captures the \
                 point spends at that pixel. Dashed: the charge the point itself delivered, \
                 the sum of its increments along the track (what a motion-compensated estimator \
                 fits a line to); dotted: its true mean.</p>\n",
            );
            for (r, c) in self.tracked_points(&disp) {
                h.push_str(&self.charge_plot(q_e.view(), &disp, r, c));
                h.push('\n');
            }
        }
        let _ = writeln!(
            h,
            "<p>Written by <code>multicapture demo</code> ({n} captures).</p></body></html>"
        );
        Ok(h)
    }

    /// Writes everything into `dir` (created if missing): the report's files
    /// are staged first, then the stack is written (itself all or nothing),
    /// then the report is committed; an error leaves no file of the report.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let staged = self.outputs()?.stage_in(dir)?;
        stack_file::write_stack(&dir.join("stack.npy"), &self.stack, Some(&self.truth))?;
        commit_all(staged)
    }
}

/// A metric as the HTML shows it: 4 decimals; `inf` for an infinite PSNR.
pub fn fmt_metric(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.4}")
    } else {
        "inf".to_string()
    }
}

/// The pixels the point first seen at `(r, c)` visits under `disp` (whole
/// pixels), as `(row, col, first capture, last capture)` (1-based captures);
/// `None` if it leaves the sensor or a position is not finite.
fn visited(
    disp: &ndarray::Array4<f32>,
    r: usize,
    c: usize,
    rows: usize,
    cols: usize,
) -> Option<Vec<(usize, usize, usize, usize)>> {
    let n = disp.dim().0;
    let mut out: Vec<(usize, usize, usize, usize)> = Vec::new();
    for k in 1..=n {
        let (dr, dc) = (disp[[k - 1, r, c, 0]], disp[[k - 1, r, c, 1]]);
        if !(dr.is_finite() && dc.is_finite()) {
            return None;
        }
        let pr = r as f64 + f64::from(dr).round();
        let pc = c as f64 + f64::from(dc).round();
        if pr < 0.0 || pc < 0.0 || pr >= rows as f64 || pc >= cols as f64 {
            return None;
        }
        let (pr, pc) = (pr as usize, pc as usize);
        match out.last_mut() {
            Some(last) if last.0 == pr && last.1 == pc => last.3 = k,
            _ => out.push((pr, pc, k, k)),
        }
    }
    Some(out)
}

/// An inline SVG colour bar of the error maps with its scale in levels.
fn error_scale_svg() -> String {
    let mut s = String::from(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"330\" height=\"34\" \
         font-family=\"sans-serif\" font-size=\"11\" style=\"vertical-align:middle\">",
    );
    let steps = 50;
    for i in 0..steps {
        let rgb = super::figures::heat_color(i as f64 / (steps - 1) as f64);
        let _ = write!(
            s,
            "<rect x=\"{}\" y=\"0\" width=\"5.2\" height=\"16\" fill=\"rgb({},{},{})\"/>",
            10 + i * 5,
            rgb[0],
            rgb[1],
            rgb[2]
        );
    }
    for (f, label) in [
        (0.0, "0".to_string()),
        (0.5, format!("{}", ERROR_SCALE_LEVELS / 2.0)),
        (1.0, format!("≥ {ERROR_SCALE_LEVELS} levels")),
    ] {
        let x = 10.0 + f * 250.0;
        let _ = write!(
            s,
            "<text x=\"{x:.0}\" y=\"30\" text-anchor=\"{}\">{label}</text>",
            if f == 1.0 { "start" } else { "middle" }
        );
    }
    s.push_str("</svg>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::image_file;

    #[test]
    fn demo_report_numbers_match_evaluate_on_the_written_files() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("demo");
        let demo = run_demo(&DemoConfig::default(), &NoProgress).unwrap();
        demo.write(&out).unwrap();
        let html = std::fs::read_to_string(out.join("index.html")).unwrap();
        // Self-contained: no external resources.
        assert!(!html.contains("<script") && !html.contains("<link") && !html.contains("url("));
        assert_eq!(
            html.matches("<svg").count(),
            3,
            "colour bar + two charge plots"
        );
        for f in ["truth.png", "motion_estimated.png", "motion_perfect.png"] {
            assert!(image::open(out.join(f)).is_ok(), "{f}");
            assert!(html.contains(&format!("src=\"{f}\"")), "{f}");
        }
        let loaded = stack_file::read_stack(&out.join("stack.json"), None).unwrap();
        let truth = loaded.truth.unwrap();
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap())
                .unwrap();
        let entries = json.as_array().unwrap();
        assert_eq!(entries.len(), TABLE1_ROWS.len());
        for (e, row) in entries.iter().zip(TABLE1_ROWS) {
            assert_eq!(e["name"], row.name);
            let file = e["file"].as_str().unwrap();
            let image = image_file::read_image(&out.join(file)).unwrap();
            let m = crate::metrics::evaluate(
                image.view(),
                truth.view(),
                loaded.stack.meta(),
                loaded.stack.captures(),
            )
            .unwrap();
            for (key, v) in [
                ("paper_std", m.paper_std),
                ("rmse", m.rmse),
                ("psnr_db", m.psnr_db),
                ("ssim", m.ssim),
            ] {
                // serde_json's parser may be off in the last bit (no
                // float_roundtrip feature): compare to 1e-13 relative.
                let back = e[key].as_f64().unwrap();
                assert!(
                    (back - v).abs() <= 1e-13 * v.abs(),
                    "{file} {key}: {back} vs {v}"
                );
                assert!(html.contains(&fmt_metric(v)), "{file} {key} {v}");
            }
            let s = slug(row.name);
            for png in [format!("{s}.png"), format!("{s}_error.png")] {
                assert!(image::open(out.join(&png)).is_ok(), "{png}");
                assert!(html.contains(&png), "{png}");
            }
        }
        // The method works on the demo scene: oracle + blue beats both captures.
        let rmse = |name: &str| {
            entries.iter().find(|e| e["name"] == name).unwrap()["rmse"]
                .as_f64()
                .unwrap()
        };
        assert!(rmse("oracle motion + blue") < 0.5 * rmse("10 ms"));
        assert!(rmse("oracle motion + blue") < 0.5 * rmse("160 ms"));
    }

    #[test]
    fn visited_pixels_follow_the_displacement() {
        let mut d = ndarray::Array4::<f32>::zeros((4, 5, 5, 2));
        for k in 2..4 {
            d[[k, 1, 1, 0]] = 1.0;
            d[[k, 1, 1, 1]] = 2.0;
        }
        assert_eq!(
            visited(&d, 1, 1, 5, 5).unwrap(),
            vec![(1, 1, 1, 2), (2, 3, 3, 4)]
        );
        d[[3, 1, 1, 1]] = 9.0;
        assert!(visited(&d, 1, 1, 5, 5).is_none());
    }
}
