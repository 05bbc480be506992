"""Networks trained in Python as the project's weights files (then `host-trainer quantise`,
`firmware/build.sh` and `hil` take them like any trained policy)."""
import numpy as np

from . import _native

def write_weights(path, layers, input_offset=None, input_scale=None, stack_len=_native.STACK_LEN, symmetry="none"):
    """Writes an f32 weights file. `layers`: [(weights (d_out, d_in), bias (d_out,)), ...] with
    ReLU between them and 9 outputs. The network sees (raw stack - input_offset) * input_scale
    (default: the raw stack). Returns the file's weights id (what the firmware reports)."""
    input_len = stack_len * _native.OBS_LEN
    offset = np.zeros(input_len, np.float32) if input_offset is None else np.asarray(input_offset, np.float32)
    scale = np.ones(input_len, np.float32) if input_scale is None else np.asarray(input_scale, np.float32)
    arrays = [(np.ascontiguousarray(w, np.float32), np.ascontiguousarray(b, np.float32)) for w, b in layers]
    return _native.write_weights(str(path), arrays, offset.tolist(), scale.tolist(), stack_len, symmetry)


def export_torch(module, path, input_offset=None, input_scale=None, symmetry="none"):
    """Writes a PyTorch MLP (its `nn.Linear` layers in order, ReLU between them), such as an
    SB3 DQN's `model.q_net.q_net`, as a weights file."""
    import torch

    linear = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
    if not linear:
        raise ValueError("the module has no nn.Linear layers")
    layers = [(m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy()) for m in linear]
    return write_weights(path, layers, input_offset, input_scale, symmetry=symmetry)
