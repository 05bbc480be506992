//! The project's weights files: load one and act on a stack; write one from arrays.

use std::path::PathBuf;

use policy_core::{DenseLayer, FloatNetwork, N_ACTIONS, Network, OBS_LEN, Precision, Symmetry};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{f32_array, f32_values};

/// A weights file (f32 or int8), as the firmware and `host-trainer --policy` read it.
#[pyclass(module = "crawler_gym._native", frozen)]
pub struct Policy {
    /// The file's bytes: the network borrows them, so each call decodes them again (tens of
    /// microseconds, checked by the file's CRC).
    bytes: Vec<u8>,
}

impl Policy {
    fn network(&self) -> Network<'_> {
        Network::from_bytes(&self.bytes).expect("checked when the policy was loaded")
    }

    /// The stack as `network`'s input, or an error naming the expected shape.
    fn input(network: &Network<'_>, stack: &Bound<'_, PyAny>) -> PyResult<Vec<f32>> {
        let input_len = network.input_len();
        let (values, shape) = f32_values(stack, "the stack")?;
        if shape != [input_len] {
            return Err(PyValueError::new_err(format!("a stack of shape {shape:?}: this policy takes {input_len} values ({} states of {OBS_LEN})", input_len / OBS_LEN)));
        }
        Ok(values)
    }
}

#[pymethods]
impl Policy {
    #[new]
    fn new(bytes: Vec<u8>) -> PyResult<Policy> {
        Network::from_bytes(&bytes).map_err(|e| PyValueError::new_err(format!("not a valid weights file: {e}")))?;
        Ok(Policy { bytes })
    }

    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Policy> {
        let bytes = std::fs::read(&path).map_err(|e| PyOSError::new_err(format!("cannot read weights file {}: {e}", path.display())))?;
        Network::from_bytes(&bytes).map_err(|e| PyValueError::new_err(format!("{} is not a valid weights file: {e}", path.display())))?;
        Ok(Policy { bytes })
    }

    /// The greedy action for a stack (oldest state first), as the firmware chooses it.
    fn act(&self, stack: &Bound<'_, PyAny>) -> PyResult<usize> {
        let network = self.network();
        let input = Self::input(&network, stack)?;
        let action = network.act(&input).map_err(|e| PyValueError::new_err(format!("{e:?}")))?;
        Ok(action.index())
    }

    /// The 9 Q-values for a stack (int8 files: their exact integers times the output scale).
    fn q_values<'py>(&self, py: Python<'py>, stack: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let network = self.network();
        let input = Self::input(&network, stack)?;
        let q = network.q_values(&input).map_err(|e| PyValueError::new_err(format!("{e:?}")))?;
        f32_array(py, &q, &[q.len()])
    }

    /// An f32 file's network as arrays: `layers` [(weights (d_out, d_in), bias)], `input_offset`,
    /// `input_scale` (network input = (raw - offset) * scale), `stack_len`, `symmetry`.
    fn to_arrays<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let network = self.network();
        let float = FloatNetwork::from_network(&network).ok_or_else(|| PyValueError::new_err("an int8 file holds no f32 weights: export its f32 original"))?;
        let dict = PyDict::new(py);
        let layers = float
            .layers
            .into_iter()
            .map(|l| Ok((f32_array(py, &l.weights, &[l.d_out, l.d_in])?, f32_array(py, &l.bias, &[l.d_out])?)))
            .collect::<PyResult<Vec<_>>>()?;
        dict.set_item("layers", layers)?;
        dict.set_item("input_offset", f32_array(py, &float.input_offset, &[float.input_offset.len()])?)?;
        dict.set_item("input_scale", f32_array(py, &float.input_scale, &[float.input_scale.len()])?)?;
        dict.set_item("stack_len", float.stack_len)?;
        dict.set_item("symmetry", symmetry_name(float.symmetry))?;
        Ok(dict)
    }

    #[getter]
    fn precision(&self) -> &'static str {
        self.network().precision().name()
    }

    #[getter]
    fn symmetry(&self) -> &'static str {
        symmetry_name(self.network().symmetry())
    }

    #[getter]
    fn input_len(&self) -> usize {
        self.network().input_len()
    }

    #[getter]
    fn stack_len(&self) -> usize {
        self.network().stack_len()
    }

    /// The id the firmware reports at hello (the file's CRC), as `hil` compares it.
    #[getter]
    fn weights_id(&self) -> u32 {
        policy_core::weights::weights_id(&self.bytes)
    }

    fn to_bytes(&self) -> Vec<u8> {
        self.bytes.clone()
    }
}

fn symmetry_name(symmetry: Symmetry) -> &'static str {
    match symmetry {
        Symmetry::None => "none",
        Symmetry::Mirror => "mirror",
    }
}

/// Writes an f32 weights file from a network trained anywhere (PyTorch, SB3, numpy): dense
/// layers with ReLU between them, (weights (d_out, d_in), bias) each, 9 outputs. `symmetry`
/// "mirror" marks a network that learned p <= 0 only and answers p > 0 in the mirror. Returns
/// the file's weights id.
#[pyfunction]
#[pyo3(signature = (path, layers, input_offset, input_scale, stack_len = policy_core::STACK_LEN, symmetry = "none"))]
pub fn write_weights(
    path: PathBuf,
    layers: Vec<(Bound<'_, PyAny>, Bound<'_, PyAny>)>,
    input_offset: Vec<f32>,
    input_scale: Vec<f32>,
    stack_len: usize,
    symmetry: &str,
) -> PyResult<u32> {
    let symmetry = match symmetry {
        "none" => Symmetry::None,
        "mirror" => Symmetry::Mirror,
        other => return Err(PyValueError::new_err(format!("unknown symmetry {other:?}: expected \"none\" or \"mirror\""))),
    };
    let input_len = stack_len * OBS_LEN;
    for (name, values) in [("input_offset", &input_offset), ("input_scale", &input_scale)] {
        if values.len() != input_len {
            return Err(PyValueError::new_err(format!("{name} has {} values: a stack of {stack_len} states takes {input_len}", values.len())));
        }
    }
    let mut dense = Vec::with_capacity(layers.len());
    let mut d_in = input_len;
    for (i, (weights, bias)) in layers.iter().enumerate() {
        let ((weights, weights_shape), (bias, bias_shape)) = (f32_values(weights, &format!("layer {i}'s weights"))?, f32_values(bias, &format!("layer {i}'s bias"))?);
        let d_out = weights_shape.first().copied().unwrap_or(0);
        if weights_shape != [d_out, d_in] || bias_shape != [d_out] {
            return Err(PyValueError::new_err(format!(
                "layer {i}: weights {weights_shape:?} and bias {bias_shape:?} do not follow a layer of {d_in} outputs (weights must be (d_out, {d_in}), bias (d_out,))"
            )));
        }
        dense.push(DenseLayer { d_in, d_out, weights, bias });
        d_in = d_out;
    }
    if d_in != N_ACTIONS {
        return Err(PyValueError::new_err(format!("the last layer has {d_in} outputs: a policy has {N_ACTIONS}, one per action")));
    }
    let network = FloatNetwork { stack_len, symmetry, input_offset, input_scale, layers: dense };
    let bytes = network.encode().map_err(|e| PyValueError::new_err(format!("not a valid network: {e}")))?;
    std::fs::write(&path, &bytes).map_err(|e| PyOSError::new_err(format!("cannot write weights file {}: {e}", path.display())))?;
    debug_assert_eq!(Network::from_bytes(&bytes).map(|n| n.precision()), Ok(Precision::F32));
    Ok(policy_core::weights::weights_id(&bytes))
}
