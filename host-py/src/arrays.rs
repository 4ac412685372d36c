//! Checking numpy arguments: float32, C-contiguous, the expected shape; borrowed without a copy.

use std::fmt::Write as _;

use numpy::{
    PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyReadwriteArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

/// One axis of an expected shape: its symbol in messages (`"L"`, `"D"`) and its length, if fixed.
#[derive(Clone, Copy, Debug)]
pub struct Axis {
    /// The axis's name in the documentation (`L`, `D`, `A`).
    pub symbol: &'static str,
    /// The required length; `None` accepts any positive length.
    pub len: Option<usize>,
}

impl Axis {
    /// An axis of exactly `len`.
    pub const fn fixed(symbol: &'static str, len: usize) -> Self {
        Self { symbol, len: Some(len) }
    }

    /// An axis of any positive length.
    pub const fn any(symbol: &'static str) -> Self {
        Self { symbol, len: None }
    }
}

/// `(L, D) = (3, 12)`, or `(L, D) = (L, 12)` when `L` is free; just `(3, 12)` when the axes have no
/// symbols.
fn describe(axes: &[Axis]) -> String {
    if axes.iter().all(|a| a.symbol.is_empty()) {
        return shape_str(&axes.iter().map(|a| a.len.unwrap_or(0)).collect::<Vec<_>>());
    }
    let symbols: Vec<&str> = axes.iter().map(|a| a.symbol).collect();
    let lens: Vec<String> = axes.iter().map(|a| a.len.map_or_else(|| a.symbol.to_owned(), |n| n.to_string())).collect();
    let mut out = String::new();
    // Writing to a String cannot fail.
    let _ = write!(out, "({}{}) = ({}{})", symbols.join(", "), comma(axes.len()), lens.join(", "), comma(axes.len()));
    out
}

/// The trailing comma of a one-element Python tuple.
const fn comma(n: usize) -> &'static str {
    if n == 1 { "," } else { "" }
}

/// A Python shape tuple: `(3, 12)`, `(4,)`.
pub fn shape_str(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(ToString::to_string).collect();
    format!("({}{})", parts.join(", "), comma(shape.len()))
}

/// Borrows `obj` (the argument `name`) as a float32 C-contiguous array of shape `axes`, without a copy.
/// A torch CPU tensor is taken as the numpy array that shares its memory (`tensor.detach().numpy()`).
///
/// # Errors
/// `TypeError` when `obj` is not a numpy array (or a CPU tensor) or not float32; `ValueError` for a wrong shape or a
/// non-C-contiguous layout. Every message names the argument, the expected shape and what was given.
pub fn borrow_f32<'py>(obj: &Bound<'py, PyAny>, name: &str, axes: &[Axis]) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    let typed = checked_f32(obj, name, axes)?;
    typed.try_readonly().map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
}

/// As [`borrow_f32`], writable: for the arrays that guidance updates in place.
///
/// # Errors
/// As [`borrow_f32`], and `ValueError` for a read-only array.
pub fn borrow_f32_mut<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    axes: &[Axis],
) -> PyResult<PyReadwriteArrayDyn<'py, f32>> {
    let typed = checked_f32(obj, name, axes)?;
    typed.try_readwrite().map_err(|e| PyValueError::new_err(format!("{name}: expected a writable array ({e})")))
}

/// The latent axes for `obj`: `(L, D)`, or `(L*D,)` for a flat array (`L` = `tokens`, or any
/// multiple of `D` when `tokens` is `None`). What a wrong shape is checked against afterwards.
pub fn latent_axes(obj: &Bound<'_, PyAny>, tokens: Option<usize>, dim: usize) -> Vec<Axis> {
    let ndim = obj.getattr("ndim").and_then(|n| n.extract::<usize>()).unwrap_or(2);
    let len = obj.getattr("size").and_then(|n| n.extract::<usize>()).unwrap_or(0);
    match (ndim, tokens) {
        (1, Some(l)) => vec![Axis::fixed("L*D", l * dim)],
        // Any whole number of tokens; otherwise the message asks for the next multiple of `D`.
        (1, None) => {
            vec![Axis::fixed("L*D", if len > 0 && len.is_multiple_of(dim) { len } else { dim * (len / dim + 1) })]
        }
        (_, Some(l)) => vec![Axis::fixed("L", l), Axis::fixed("D", dim)],
        (_, None) => vec![Axis::any("L"), Axis::fixed("D", dim)],
    }
}

/// The axes of an argument that must have the latent's shape `shape` (`(L, D)` or `(L*D,)`).
pub fn same_latent_shape(shape: &[usize]) -> Vec<Axis> {
    match shape {
        [l, d] => vec![Axis::fixed("L", *l), Axis::fixed("D", *d)],
        other => other.iter().map(|&n| Axis::fixed("L*D", n)).collect(),
    }
}

/// `obj` as a float32 C-contiguous array of shape `axes` (see [`borrow_f32`]).
fn checked_f32<'py>(obj: &Bound<'py, PyAny>, name: &str, axes: &[Axis]) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let want = describe(axes);
    let array = torch_as_numpy(obj, name, &want)?;
    let obj = array.as_ref().unwrap_or(obj);
    let untyped = obj.cast::<PyUntypedArray>().map_err(|_| {
        let given = obj.get_type().name().map_or_else(|_| "?".to_owned(), |n| n.to_string());
        PyTypeError::new_err(format!("{name}: expected a numpy float32 array of shape {want}, got {given}"))
    })?;
    let dtype = untyped.dtype();
    if !dtype.is_equiv_to(&numpy::dtype::<f32>(obj.py())) {
        return Err(PyTypeError::new_err(format!(
            "{name}: expected a numpy float32 array of shape {want}, got dtype {dtype} (use .astype(numpy.float32))"
        )));
    }
    let shape = untyped.shape();
    let fits = shape.len() == axes.len()
        && shape.iter().zip(axes).all(|(&got, axis)| got > 0 && axis.len.is_none_or(|n| n == got));
    if !fits {
        return Err(PyValueError::new_err(format!("{name}: expected shape {want}, got shape {}", shape_str(shape))));
    }
    if !untyped.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{name}: expected a C-contiguous array of shape {want}, got a strided view (use numpy.ascontiguousarray)"
        )));
    }
    untyped.cast::<PyArrayDyn<f32>>().map_err(|e| PyTypeError::new_err(format!("{name}: {e}"))).cloned()
}

/// For a torch tensor, the numpy array sharing its memory (`tensor.detach().numpy()`, no copy); `None`
/// for anything else, which the caller checks as a numpy array.
///
/// # Errors
/// `TypeError` for a tensor that is not on the CPU (naming its device).
fn torch_as_numpy<'py>(obj: &Bound<'py, PyAny>, name: &str, want: &str) -> PyResult<Option<Bound<'py, PyAny>>> {
    let is_tensor =
        obj.get_type().fully_qualified_name().is_ok_and(|n| n.to_cow().is_ok_and(|n| n.starts_with("torch.")))
            && obj.hasattr("detach")?
            && obj.hasattr("device")?;
    if !is_tensor {
        return Ok(None);
    }
    let device = obj.getattr("device")?.getattr("type")?.extract::<String>()?;
    if device != "cpu" {
        return Err(PyTypeError::new_err(format!(
            "{name}: expected a float32 array or CPU tensor of shape {want}, got a tensor on {device} (use .cpu())"
        )));
    }
    obj.call_method0("detach")?.call_method0("numpy").map(Some)
}

/// The C-order index tuple of the flat index `flat` in `shape`: `[1, 3]` for 15 in `(L, 12)`.
pub fn unravel(flat: usize, shape: &[usize]) -> String {
    let mut rest = flat;
    let mut index = vec![0; shape.len()];
    for (slot, &n) in index.iter_mut().zip(shape).rev() {
        let n = n.max(1);
        *slot = rest % n;
        rest /= n;
    }
    let parts: Vec<String> = index.iter().map(ToString::to_string).collect();
    format!("[{}]", parts.join(", "))
}

/// The `ValueError` for a non-finite value at `flat` of the argument `name` whose shape is `shape`.
pub fn non_finite(name: &str, flat: usize, value: Option<f32>, shape: &[usize]) -> PyErr {
    // Python's spelling of the value: nan, inf, -inf.
    let value = value.map_or_else(String::new, |v| format!(" = {}", format!("{v}").to_lowercase()));
    PyValueError::new_err(format!(
        "{name}{}{value} is not finite: {name} must hold finite values",
        unravel(flat, shape)
    ))
}
