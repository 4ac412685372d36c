//! `vla_corrector._native`: Python bindings of the VLA-Corrector core (`PyO3` + `rust-numpy`).
//!
//! Bound: [`config::PyDetectorConfig`] (every option of docs/design.md section 3), [`detector::PyDetector`],
//! [`detector::deviation_score`], [`monitor::PyMonitor`] (over a corrector or a Python callable),
//! [`corrector::PyCorrector`] (forward and the OGG loss gradient) and [`report::PyReport`]. Arrays
//! are float32 C-contiguous numpy arrays, read in place, or copied once where the GIL is released
//! (monitor and corrector calls); every bad input raises `TypeError` or
//! `ValueError` naming the argument and changes no state. The package `vla_corrector`
//! (`python/vla_corrector`) re-exports all of it.
#![deny(missing_docs, unsafe_code)]
#![warn(clippy::pedantic)]

mod args;
mod arrays;
mod can;
mod config;
mod corrector;
mod detector;
mod monitor;
mod report;
mod session;

use pyo3::prelude::*;

/// The extension module `vla_corrector._native`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<config::PyDetectorConfig>()?;
    m.add_class::<report::PyReport>()?;
    m.add_class::<detector::PyDetector>()?;
    m.add_class::<corrector::PyCorrector>()?;
    m.add_class::<monitor::PyMonitor>()?;
    m.add_class::<session::PyGuidedSession>()?;
    m.add_class::<can::PyPiperLoop>()?;
    m.add_function(wrap_pyfunction!(detector::deviation_score, m)?)?;
    m.add("DETECTOR_CAPACITY", config::CAPACITY)?;
    Ok(())
}
