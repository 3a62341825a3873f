//! `reconstruct`, its `Result`, `evaluate` and image files: the library's
//! `pipeline::reconstruct` and `metrics::evaluate`, as `multicapture
//! reconstruct` and `multicapture evaluate` run them.

use std::path::PathBuf;

use multicapture::io::image_file;
use multicapture::metrics;
use multicapture::pipeline::{self, EstimatorKind, MotionMethod, ReconstructOptions};
use ndarray::{Array2, Ix2, Ix4};
use numpy::{PyArray, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::progress::CallbackProgress;
use crate::stack::{Stack, f32_array};
use crate::{py_err, py_msg};

/// What `reconstruct` returns: float32 C-order arrays, `(rows, cols)` unless said.
#[pyclass(module = "multicapture", frozen, get_all)]
pub struct Result {
    /// Photocurrent estimate in DV at the full exposure N*tau.
    image: Py<PyArray<f32, Ix2>>,
    /// Variance of each estimate, DV^2 (blue and liu), else None.
    variance: Option<Py<PyArray<f32, Ix2>>>,
    /// How many reads (increments) each estimate kept (the CLI's --kept
    /// file holds the same counts as uint16).
    kept: Py<PyArray<f32, Ix2>>,
    /// Goodness-of-fit chi-square of each estimate (blue), else None.
    chi2: Option<Py<PyArray<f32, Ix2>>>,
    /// Degrees of freedom of chi2 (blue), else None.
    dof: Option<Py<PyArray<f32, Ix2>>>,
    /// The motion the estimator followed, `(N, rows, cols, 2)` as (drow,
    /// dcol) relative to each pixel, NaN off the sensor; None without motion.
    motion: Option<Py<PyArray<f32, Ix4>>>,
    /// The estimator that ran.
    estimator: &'static str,
    /// The motion stage that ran.
    motion_method: &'static str,
}

fn counts(py: Python<'_>, a: &Array2<u16>) -> Py<PyArray<f32, Ix2>> {
    PyArray::from_owned_array(py, a.mapv(f32::from)).unbind()
}

#[pymethods]
impl Result {
    /// Writes the image (by extension: .exr, .tif/.tiff, .npy, .png) and each
    /// diagnostic named, as `multicapture reconstruct --out ... --variance
    /// ...` does (the same bytes); each file is written atomically, the
    /// image last (where it exists, the others are complete).
    #[pyo3(signature = (out, *, variance=None, chi2=None, kept=None, motion_field=None, preview=None))]
    #[allow(clippy::too_many_arguments)]
    fn save(
        &self,
        py: Python<'_>,
        out: PathBuf,
        variance: Option<PathBuf>,
        chi2: Option<PathBuf>,
        kept: Option<PathBuf>,
        motion_field: Option<PathBuf>,
        preview: Option<PathBuf>,
    ) -> PyResult<()> {
        let missing = |flag: &str, what: &str| {
            py_msg(format!(
                "{flag}: the {} estimator reports no {what} (blue does)",
                self.estimator
            ))
        };
        if variance.is_some() && self.variance.is_none() {
            return Err(missing("variance", "variance"));
        }
        if chi2.is_some() && self.chi2.is_none() {
            return Err(missing("chi2", "chi-square"));
        }
        if motion_field.is_some() && self.motion.is_none() {
            return Err(py_msg(
                "motion_field: no motion field with motion none or a per-pixel estimator",
            ));
        }
        // The image last: where it exists, every file asked for is complete.
        let image = self.image.bind(py).to_owned_array();
        if let (Some(p), Some(v)) = (variance, &self.variance) {
            image_file::write_npy_f32(&p, &v.bind(py).to_owned_array()).map_err(py_err)?;
        }
        if let (Some(p), Some(c)) = (chi2, &self.chi2) {
            image_file::write_npy_f32(&p, &c.bind(py).to_owned_array()).map_err(py_err)?;
        }
        if let Some(p) = kept {
            let k = self.kept.bind(py).to_owned_array().mapv(|v| v as u16);
            image_file::write_npy_u16(&p, &k).map_err(py_err)?;
        }
        if let (Some(p), Some(m)) = (motion_field, &self.motion) {
            image_file::write_npy_f32(&p, &m.bind(py).to_owned_array()).map_err(py_err)?;
        }
        if let Some(p) = preview {
            image_file::write_preview(&p, &image, None).map_err(py_err)?;
        }
        image_file::write_image(&out, &image).map_err(py_err)?;
        Ok(())
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let dims = self.image.bind(py).dims();
        format!(
            "Result({} + {} motion, {}x{})",
            self.estimator, self.motion_method, dims[0], dims[1]
        )
    }
}

/// Runs the motion stage and the estimator on `stack`, as `multicapture
/// reconstruct` does (the same bits). `motion` None: the CLI's default for
/// the estimator (auto with blue, paper with paper).
#[pyfunction]
#[pyo3(signature = (stack, motion=None, estimator="blue", progress=None))]
pub fn reconstruct(
    py: Python<'_>,
    stack: &Stack,
    motion: Option<&str>,
    estimator: &str,
    progress: Option<Py<PyAny>>,
) -> PyResult<Result> {
    let estimator = EstimatorKind::parse(estimator).map_err(py_err)?;
    let motion = match motion {
        Some(m) => MotionMethod::parse(m).map_err(py_err)?,
        None => MotionMethod::default_for(estimator),
    };
    let opts = ReconstructOptions { motion, estimator };
    let progress = CallbackProgress::new(progress);
    let out = stack.with_views(py, true, |s, _, field| {
        pipeline::reconstruct(s, field, &opts, &progress).map_err(py_err)
    });
    if let Some(e) = progress.take_error() {
        return Err(e);
    }
    let out = out?;
    let rec = out.reconstruction;
    let f32s = |a: Array2<f32>| PyArray::from_owned_array(py, a).unbind();
    Ok(Result {
        image: f32s(rec.image_dv),
        variance: rec.variance_dv2.map(f32s),
        kept: counts(py, &rec.kept_reads),
        chi2: rec.chi2.map(f32s),
        dof: rec.dof.as_ref().map(|d| counts(py, d)),
        motion: out
            .displacement
            .map(|d| PyArray::from_owned_array(py, d).unbind()),
        estimator: estimator.name(),
        motion_method: motion.name(),
    })
}

/// Scores `image` (DV at the full exposure) against the truth of a
/// simulated `stack`, as `multicapture evaluate --json` does: a dict with
/// the keys paper_std, rmse, psnr_db (None for a perfect image), ssim.
#[pyfunction]
pub fn evaluate<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    stack: &Stack,
) -> PyResult<Bound<'py, PyDict>> {
    let image = f32_array::<Ix2>(image, "image", "(rows, cols)")?;
    let image = image.try_readonly().map_err(|e| py_msg(e.to_string()))?;
    let view = image.as_array();
    let m = stack.with_views(py, true, |s, truth, _| {
        let truth = truth.ok_or_else(|| {
            py_msg(match stack.sidecar_path() {
                Some(p) => format!(
                    "{}: the stack has no truth (only simulated stacks do)",
                    p.display()
                ),
                None => "the stack has no truth (only simulated stacks do)".to_string(),
            })
        })?;
        metrics::evaluate(view, truth, s.meta(), s.captures()).map_err(py_err)
    })?;
    let text = serde_json::to_string(&m).map_err(|e| py_msg(e.to_string()))?;
    py.import("json")?
        .call_method1("loads", (text,))?
        .cast_into::<PyDict>()
        .map_err(Into::into)
}

/// Writes a float32 image atomically, format by extension (.exr, .tif/.tiff,
/// .npy, .png 16-bit clipped), the bytes `multicapture reconstruct --out` writes.
#[pyfunction]
pub fn write_image(py: Python<'_>, path: PathBuf, image: &Bound<'_, PyAny>) -> PyResult<()> {
    let image = f32_array::<Ix2>(image, "image", "(rows, cols)")?;
    let owned = image.to_owned_array();
    py.detach(|| image_file::write_image(&path, &owned))
        .map_err(py_err)
}

/// Reads an image as float32 (rows, cols): .png, .tif/.tiff, .exr, .npy.
#[pyfunction]
pub fn read_image(py: Python<'_>, path: PathBuf) -> PyResult<Py<PyArray<f32, Ix2>>> {
    let image = py
        .detach(|| image_file::read_image(&path))
        .map_err(py_err)?;
    Ok(PyArray::from_owned_array(py, image).unbind())
}
