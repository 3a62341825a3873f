//! `multicapture.Stack`: a capture stack held as a numpy array plus its
//! sidecar, and `load` / `Stack.save` / `stacks_in` over the library's
//! `io::stack_file` (so files, validation and messages are the CLI's).

use std::path::{Path, PathBuf};

use multicapture::io::stack_file;
use multicapture::stack::AdcRounding;
use multicapture::{CaptureStack, ReadMode, StackMeta, Units};
use ndarray::{ArrayView2, ArrayView4, Ix2, Ix3, Ix4};
use numpy::{PyArray, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

use crate::{py_err, py_msg};

/// Dtypes converted to float32 (with a copy), as the CLI reads `.npy` files.
const CONVERTED: [&str; 4] = ["float32", "float64", "uint16", "uint8"];

/// A capture stack: `data` of shape `(N+1, rows, cols)` (frame 0 the reset
/// read, axis order (capture, row, col)) and its sidecar fields.
#[pyclass(module = "multicapture", frozen)]
pub struct Stack {
    data: Py<PyArray<f32, Ix3>>,
    meta: StackMeta,
    truth: Option<Py<PyArray<f32, Ix2>>>,
    motion_field: Option<Py<PyArray<f32, Ix4>>>,
    /// The sidecar it was loaded from, for messages.
    sidecar: Option<PathBuf>,
}

/// `value` as a float32 numpy array of `D` dimensions: float32 arrays as
/// they are (no copy, any layout), the other dtypes the CLI reads converted;
/// `what` and `shape` name it in messages.
pub(crate) fn f32_array<'py, D: ndarray::Dimension>(
    value: &Bound<'py, PyAny>,
    what: &str,
    shape: &str,
) -> PyResult<Bound<'py, PyArray<f32, D>>> {
    let py = value.py();
    let np = py.import("numpy")?;
    let mut array = value.clone();
    if !array.is_instance(&np.getattr("ndarray")?)? {
        array = np.call_method1("asarray", (value,))?;
    }
    let dyn_f32 = match array.cast::<PyArrayDyn<f32>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let dtype = array.getattr("dtype")?;
            let name: String = dtype.getattr("name")?.extract()?;
            if !CONVERTED.contains(&name.as_str()) {
                return Err(py_msg(format!(
                    "{what}: dtype {name} is not supported; valid: {}",
                    CONVERTED.join(", ")
                )));
            }
            // other byte order or dtype: a native float32 copy
            np.call_method1("asarray", (&array, np.getattr("float32")?))?
                .cast_into::<PyArrayDyn<f32>>()?
        }
    };
    let dims = dyn_f32.shape().to_vec();
    dyn_f32.cast_into::<PyArray<f32, D>>().map_err(|_| {
        py_msg(format!(
            "{what}: array has shape {dims:?} ({} dimensions); valid: {} dimensions, {shape}",
            dims.len(),
            D::NDIM.unwrap_or(0)
        ))
    })
}

/// The sidecar from a dict (or a JSON string) with the CLI's checks and
/// messages; errors name it `meta`.
fn parse_meta(meta: &Bound<'_, PyAny>) -> PyResult<StackMeta> {
    let text: String = if meta.is_instance_of::<PyString>() {
        meta.extract()?
    } else {
        let json = meta.py().import("json")?;
        json.call_method1("dumps", (meta,))?.extract()?
    };
    stack_file::parse_sidecar(Path::new("meta"), &text).map_err(py_err)
}

impl Stack {
    /// Checks the arrays against each other and the sidecar (the checks of
    /// `CaptureStack::new` and of the CLI's reader for truth and motion).
    fn checked(
        py: Python<'_>,
        data: Bound<'_, PyArray<f32, Ix3>>,
        meta: StackMeta,
        truth: Option<Bound<'_, PyArray<f32, Ix2>>>,
        motion_field: Option<Bound<'_, PyArray<f32, Ix4>>>,
        sidecar: Option<PathBuf>,
    ) -> PyResult<Self> {
        let dims = data.dims();
        let (n, rows, cols) = (dims[0].saturating_sub(1), dims[1], dims[2]);
        if let Some(t) = &truth {
            let dim = t.dims();
            if (dim[0], dim[1]) != (rows, cols) {
                return Err(py_msg(format!(
                    "truth image is {}x{} but the frames are {rows}x{cols}; they must be the same size",
                    dim[0], dim[1]
                )));
            }
        }
        if let Some(f) = &motion_field {
            let shape = f.shape().to_vec();
            if shape != [n, rows, cols, 2] {
                return Err(py_msg(format!(
                    "motion field has shape {shape:?}; valid: (N, rows, cols, 2) = ({n}, {rows}, {cols}, 2)"
                )));
            }
        }
        let stack = Stack {
            data: data.unbind(),
            meta,
            truth: truth.map(Bound::unbind),
            motion_field: motion_field.map(Bound::unbind),
            sidecar,
        };
        // the library's checks of the frames and the sidecar together
        stack.with_stack(py, false, |_| Ok(()))?;
        Ok(stack)
    }

    /// A stack that owns `stack`'s frames handed to numpy without a copy.
    pub fn from_owned(
        py: Python<'_>,
        stack: CaptureStack<'static>,
        truth: Option<ndarray::Array2<f32>>,
        motion_field: Option<ndarray::Array4<f32>>,
        sidecar: Option<PathBuf>,
    ) -> Self {
        let (data, meta) = stack.into_parts();
        Stack {
            data: PyArray::from_owned_array(py, data).unbind(),
            meta,
            truth: truth.map(|t| PyArray::from_owned_array(py, t).unbind()),
            motion_field: motion_field.map(|f| PyArray::from_owned_array(py, f).unbind()),
            sidecar,
        }
    }

    /// Runs `f` on a library stack that borrows this one's numpy memory (no
    /// copy) with the truth image and motion field as views, the GIL
    /// released when `release_gil`. The frames are checked again first
    /// (finite values), since Python code may have changed them.
    pub fn with_stack<R: Send>(
        &self,
        py: Python<'_>,
        release_gil: bool,
        f: impl FnOnce(&CaptureStack<'_>) -> PyResult<R> + Send,
    ) -> PyResult<R> {
        self.with_views(py, release_gil, |s, _, _| f(s))
    }

    /// [`Stack::with_stack`] that also passes the truth image and motion field.
    pub fn with_views<R: Send>(
        &self,
        py: Python<'_>,
        release_gil: bool,
        f: impl FnOnce(
            &CaptureStack<'_>,
            Option<ArrayView2<'_, f32>>,
            Option<ArrayView4<'_, f32>>,
        ) -> PyResult<R>
        + Send,
    ) -> PyResult<R> {
        let data = self.data.bind(py).try_readonly().map_err(borrow_err)?;
        let truth = self
            .truth
            .as_ref()
            .map(|t| t.bind(py).try_readonly().map_err(borrow_err))
            .transpose()?;
        let field = self
            .motion_field
            .as_ref()
            .map(|t| t.bind(py).try_readonly().map_err(borrow_err))
            .transpose()?;
        let (view, meta) = (data.as_array(), self.meta.clone());
        let truth_view = truth.as_ref().map(|t| t.as_array());
        let field_view = field.as_ref().map(|t| t.as_array());
        let work = move || {
            let stack = CaptureStack::from_view(view, meta).map_err(|e| {
                py_err(match (e, &self.sidecar) {
                    (multicapture::Error::InvalidStack(msg), Some(p)) => {
                        multicapture::Error::InvalidStack(format!(
                            "{}: {msg}",
                            p.with_extension("npy").display()
                        ))
                    }
                    (other, _) => other,
                })
            })?;
            f(&stack, truth_view, field_view)
        };
        if release_gil { py.detach(work) } else { work() }
    }

    /// The sidecar.
    pub fn meta_ref(&self) -> &StackMeta {
        &self.meta
    }

    /// The sidecar's path, when loaded from a file.
    pub fn sidecar_path(&self) -> Option<&Path> {
        self.sidecar.as_deref()
    }
}

fn borrow_err(e: numpy::BorrowError) -> PyErr {
    py_msg(format!("the stack's array is in use elsewhere: {e}"))
}

fn mode_name(m: ReadMode) -> &'static str {
    match m {
        ReadMode::Nondestructive => "nondestructive",
        ReadMode::Destructive => "destructive",
    }
}

#[pymethods]
impl Stack {
    #[new]
    #[pyo3(signature = (data, meta, truth=None, motion_field=None))]
    fn new(
        py: Python<'_>,
        data: &Bound<'_, PyAny>,
        meta: &Bound<'_, PyAny>,
        truth: Option<&Bound<'_, PyAny>>,
        motion_field: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let data = f32_array::<Ix3>(data, "data", "(N+1, rows, cols)")?;
        let meta = parse_meta(meta)?;
        let truth = truth
            .map(|t| f32_array::<Ix2>(t, "truth", "(rows, cols)"))
            .transpose()?;
        let field = motion_field
            .map(|f| f32_array::<Ix4>(f, "motion_field", "(N, rows, cols, 2)"))
            .transpose()?;
        Stack::checked(py, data, meta, truth, field, None)
    }

    /// The frames, float32 `(N+1, rows, cols)`: the array given (not a copy).
    #[getter]
    fn data(&self, py: Python<'_>) -> Py<PyArray<f32, Ix3>> {
        self.data.clone_ref(py)
    }

    /// The truth image of a simulated stack (scene levels), or None.
    #[getter]
    fn truth(&self, py: Python<'_>) -> Option<Py<PyArray<f32, Ix2>>> {
        self.truth.as_ref().map(|t| t.clone_ref(py))
    }

    /// The dense truth motion `(N, rows, cols, 2)` of a simulated stack, or None.
    #[getter]
    fn motion_field(&self, py: Python<'_>) -> Option<Py<PyArray<f32, Ix4>>> {
        self.motion_field.as_ref().map(|t| t.clone_ref(py))
    }

    /// The sidecar as a dict (the JSON the CLI reads and writes).
    #[getter]
    fn meta<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let text = serde_json::to_string(&self.meta).map_err(|e| py_msg(e.to_string()))?;
        py.import("json")?
            .call_method1("loads", (text,))?
            .cast_into::<PyDict>()
            .map_err(Into::into)
    }

    /// Number of captures N.
    #[getter]
    fn captures(&self, py: Python<'_>) -> usize {
        self.data.bind(py).dims()[0] - 1
    }

    /// Rows of the sensor.
    #[getter]
    fn rows(&self, py: Python<'_>) -> usize {
        self.data.bind(py).dims()[1]
    }

    /// Columns of the sensor.
    #[getter]
    fn cols(&self, py: Python<'_>) -> usize {
        self.data.bind(py).dims()[2]
    }

    /// "nondestructive" or "destructive".
    #[getter]
    fn mode(&self) -> &'static str {
        mode_name(self.meta.mode)
    }

    /// "dv" or "electrons".
    #[getter]
    fn units(&self) -> &'static str {
        match self.meta.units {
            Units::Dv => "dv",
            Units::Electrons => "electrons",
        }
    }

    /// Duration of one capture, seconds.
    #[getter]
    fn tau_s(&self) -> f64 {
        self.meta.tau_s
    }

    /// Read noise of one read, electrons rms.
    #[getter]
    fn read_noise_e(&self) -> f64 {
        self.meta.read_noise_e
    }

    /// Conversion gain, electrons per DV.
    #[getter]
    fn gain_e_per_dv(&self) -> f64 {
        self.meta.gain_e_per_dv
    }

    /// ADC bit depth, or None when not digitized.
    #[getter]
    fn adc_bits(&self) -> Option<u32> {
        self.meta.adc_bits
    }

    /// Full well, electrons, or None (no clipping).
    #[getter]
    fn full_well_e(&self) -> Option<f64> {
        self.meta.full_well_e
    }

    /// Whether frame 0 has already been subtracted.
    #[getter]
    fn cds_applied(&self) -> bool {
        self.meta.cds_applied
    }

    /// "floor" or "round".
    #[getter]
    fn adc_rounding(&self) -> &'static str {
        match self.meta.adc_rounding {
            AdcRounding::Floor => "floor",
            AdcRounding::Round => "round",
        }
    }

    /// Whether the top ADC code means clipped.
    #[getter]
    fn adc_clips(&self) -> bool {
        self.meta.adc_clips
    }

    /// Dark current, electrons per second.
    #[getter]
    fn dark_current_e_per_s(&self) -> f64 {
        self.meta.dark_current_e_per_s
    }

    /// Writes NAME.npy, NAME.json and, with a truth image, NAME.truth.npy
    /// (and NAME.motion.npy with a motion field), atomically, as `multicapture
    /// simulate` does.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        self.with_views(py, true, |s, truth, field| {
            let truth = truth.map(|t| t.to_owned());
            let field = field.map(|f| f.to_owned());
            stack_file::write_stack_with_motion(&path, s, truth.as_ref(), field.as_ref())
                .map_err(py_err)
        })
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "Stack({} captures of {}x{}, {}, {}, tau_s={}, read_noise_e={}{})",
            self.captures(py),
            self.rows(py),
            self.cols(py),
            self.mode(),
            self.units(),
            self.meta.tau_s,
            self.meta.read_noise_e,
            if self.meta.truth.is_some() {
                ", simulated"
            } else {
                ""
            }
        )
    }
}

/// Reads a stack as `multicapture reconstruct` does: NAME.npy (sidecar
/// NAME.json beside it), NAME.json, a multi-page TIFF or a folder of frames
/// (these two need `meta`).
#[pyfunction]
#[pyo3(signature = (path, meta=None))]
pub fn load(py: Python<'_>, path: PathBuf, meta: Option<PathBuf>) -> PyResult<Stack> {
    let loaded = py
        .detach(|| stack_file::read_stack(&path, meta.as_deref()))
        .map_err(py_err)?;
    Ok(Stack::from_owned(
        py,
        loaded.stack,
        loaded.truth,
        loaded.motion_field,
        loaded.sidecar_path,
    ))
}

/// The stacks of a folder, as `multicapture reconstruct --out-dir` takes a
/// folder: every NAME.npy with a sidecar NAME.json beside it, in natural order.
#[pyfunction]
pub fn stacks_in(folder: PathBuf) -> PyResult<Vec<PathBuf>> {
    stack_file::stacks_in_folder(&folder).map_err(py_err)
}
