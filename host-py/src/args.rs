//! Scalar arguments whose errors name the argument in the message itself.
//!
//! `PyO3` 0.30 reports a failed argument conversion with the conversion's own text (`can't convert
//! negative int to unsigned`) and puts the argument's name only in a note, which `str(e)` lacks. The
//! extractors here, used as `#[pyo3(from_py_with = args::k)]`, raise `TypeError` (wrong type) or
//! `ValueError` (a negative or too large count) whose message starts with the argument's name.

use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyFloat, PyInt};

/// `type value` of `obj` for messages: `float 1.5`, `str 'x'`.
fn given(obj: &Bound<'_, PyAny>) -> String {
    let kind = obj.get_type().name().map_or_else(|_| "?".to_owned(), |n| n.to_string());
    let repr = obj.repr().map_or_else(|_| "?".to_owned(), |r| r.to_string());
    format!("{kind} {repr}")
}

/// `obj` as an `int` (a bool is not one): `TypeError` naming `name` otherwise.
fn int<'py>(obj: &Bound<'py, PyAny>, name: &str, want: &str) -> PyResult<Bound<'py, PyInt>> {
    if obj.is_instance_of::<PyBool>() {
        return Err(PyTypeError::new_err(format!("{name}: expected {want}, got {}", given(obj))));
    }
    // numpy integers and other `__index__` types are ints to Python.
    let index = obj
        .call_method0("__index__")
        .map_err(|_| PyTypeError::new_err(format!("{name}: expected {want}, got {}", given(obj))))?;
    index.cast_into::<PyInt>().map_err(|e| PyTypeError::new_err(format!("{name}: expected {want} ({e})")))
}

/// `obj` as an integer `>= 0` that fits a `usize`.
///
/// # Errors
/// `TypeError` for a non-integer (a bool included), `ValueError` for a negative or too large one; both
/// name `name`.
pub fn size(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    let value = int(obj, name, "an integer >= 0")?;
    value.extract::<usize>().map_err(|_| {
        let why = if value.lt(0).unwrap_or(false) { "must not be negative" } else { "is too large" };
        PyValueError::new_err(format!("{name} {why} (got {value})"))
    })
}

/// `obj` as an `i64` (range checks are the caller's).
///
/// # Errors
/// `TypeError` for a non-integer (a bool included), `ValueError` outside `i64`; both name `name`.
pub fn integer(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<i64> {
    let value = int(obj, name, "an integer")?;
    value.extract::<i64>().map_err(|_| PyValueError::new_err(format!("{name} is out of range (got {value})")))
}

/// `obj` as a float: a Python `float` or `int` (or anything with `__float__` that is not a bool or a
/// string).
///
/// # Errors
/// `TypeError` naming `name` for anything else.
pub fn real(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    if let Ok(f) = obj.cast::<PyFloat>() {
        return Ok(f.value());
    }
    let wrong = || PyTypeError::new_err(format!("{name}: expected a number, got {}", given(obj)));
    if obj.is_instance_of::<PyBool>() {
        return Err(wrong());
    }
    obj.extract::<f64>().map_err(|_| wrong())
}

/// `obj` as a float, or `None`.
///
/// # Errors
/// As [`real`], the message saying that `None` is allowed.
pub fn optional_real(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Option<f64>> {
    if obj.is_none() {
        return Ok(None);
    }
    real(obj, name)
        .map(Some)
        .map_err(|_| PyTypeError::new_err(format!("{name}: expected a number or None, got {}", given(obj))))
}

/// `obj` as a `bool` (only `True` or `False`).
///
/// # Errors
/// `TypeError` naming `name` for anything else.
pub fn boolean(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<bool> {
    obj.cast::<PyBool>()
        .map(PyBoolMethods::is_true)
        .map_err(|_| PyTypeError::new_err(format!("{name}: expected True or False, got {}", given(obj))))
}

/// One extractor per argument name for `from_py_with`: `name: Type = how;` makes
/// `pub fn name(obj) -> PyResult<Type>` calling `how(obj, "name")`.
macro_rules! named {
    ($($name:ident: $ty:ty = $how:ident;)*) => {
        $(
            #[doc = concat!("The argument `", stringify!($name), "` (see [`", stringify!($how), "`]).")]
            #[allow(clippy::missing_errors_doc)]
            pub fn $name(obj: &Bound<'_, PyAny>) -> PyResult<$ty> {
                $how(obj, stringify!($name))
            }
        )*
    };
}

named! {
    k: usize = size;
    tokens: usize = size;
    dim: usize = size;
    action: usize = size;
    score: Option<f64> = optional_real;
    window: i64 = integer;
    min_scores: i64 = integer;
    patience: i64 = integer;
    reset_steps: i64 = integer;
    cooldown: i64 = integer;
    lambda_on: f64 = real;
    lambda_off: f64 = real;
    mad_scale: f64 = real;
    mad_min: f64 = real;
    floor: f64 = real;
    warmup_threshold: f64 = real;
    ewma_alpha: f64 = real;
    trigger_margin: f64 = real;
    jump_trigger: Option<f64> = optional_real;
    motion_floor: Option<f64> = optional_real;
    window_includes_current: bool = boolean;
    clip_history_in_alert: bool = boolean;
}
