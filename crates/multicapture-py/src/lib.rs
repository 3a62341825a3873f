//! The native half of the `multicapture` Python package (`multicapture._native`).
//!
//! A thin layer over the Rust library: numpy arrays in and out (read without
//! a copy where their layout allows, results handed to numpy without a copy),
//! the GIL released while the library works, library errors raised as
//! `multicapture.MulticaptureError` with the CLI's one-line message. The
//! Python half (`python/multicapture/__init__.py`) adds the documented
//! signatures, `tqdm` progress and docstrings; `_native.pyi` types this module.

mod progress;
mod recon;
mod sim;
mod stack;

use pyo3::prelude::*;

pyo3::create_exception!(
    _native,
    MulticaptureError,
    pyo3::exceptions::PyValueError,
    "Bad input or a failed step: the message is the line `multicapture` prints after `error: `."
);

/// A library error as a Python exception with the CLI's message.
pub(crate) fn py_err(err: multicapture::Error) -> PyErr {
    MulticaptureError::new_err(multicapture::error::message_line(&err))
}

/// A message of our own (same wording rules as the library's) as the exception.
pub(crate) fn py_msg(msg: impl Into<String>) -> PyErr {
    MulticaptureError::new_err(msg.into())
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("MulticaptureError", m.py().get_type::<MulticaptureError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<stack::Stack>()?;
    m.add_class::<recon::Result>()?;
    m.add_function(wrap_pyfunction!(stack::load, m)?)?;
    m.add_function(wrap_pyfunction!(stack::stacks_in, m)?)?;
    m.add_function(wrap_pyfunction!(recon::reconstruct, m)?)?;
    m.add_function(wrap_pyfunction!(recon::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(recon::write_image, m)?)?;
    m.add_function(wrap_pyfunction!(recon::read_image, m)?)?;
    m.add_function(wrap_pyfunction!(sim::simulate, m)?)?;
    Ok(())
}
