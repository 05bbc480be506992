//! numpy arrays in and out through numpy's own Python API (`frombuffer`, `ascontiguousarray`),
//! not the numpy crate: its ndarray dependency would turn on features in crates the simulation
//! shares with host-trainer (num-traits, matrixmultiply) and rebuild rapier and burn for the wheel.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyByteArray;

/// A writable numpy array of `shape` and `dtype` over `bytes` (copied).
pub fn to_numpy<'py>(py: Python<'py>, bytes: &[u8], dtype: &str, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    let buffer = PyByteArray::new(py, bytes);
    let numpy = py.import("numpy")?;
    numpy.call_method1("frombuffer", (buffer, dtype))?.call_method1("reshape", (shape.to_vec(),))
}

pub fn f32_array<'py>(py: Python<'py>, values: &[f32], shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    to_numpy(py, &bytes, "<f4", shape)
}

/// Any array-like (numpy array of any float dtype, list, tuple) as f32 values and its shape.
pub fn f32_values(value: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<f32>, Vec<usize>)> {
    let numpy = value.py().import("numpy")?;
    let array = numpy
        .call_method1("ascontiguousarray", (value, "<f4"))
        .map_err(|e| PyValueError::new_err(format!("{name} is not an array of numbers: {e}")))?;
    let shape: Vec<usize> = array.getattr("shape")?.extract()?;
    let bytes: Vec<u8> = array.call_method0("tobytes")?.extract()?;
    let values = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    Ok((values, shape))
}
