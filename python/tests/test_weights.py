import numpy as np
import pytest

import crawler_gym
from conftest import SHIPPED_F32, SHIPPED_INT8, replay


def numpy_q_values(network, stack):
    """The forward pass written out in numpy: normalisation, ReLU between the layers."""
    x = (stack - network["offset"]) * network["scale"]
    for i, (weights, bias) in enumerate(network["layers"]):
        x = weights @ x + bias
        if i + 1 < len(network["layers"]):
            x = np.maximum(x, 0.0)
    return x


def python_trained_network(seed):
    """A network as Python would train one: random weights over the physical input scaling of
    the shipped file, symmetry none."""
    rng = np.random.default_rng(seed)
    shipped = crawler_gym.Policy.load(SHIPPED_F32).to_arrays()
    sizes = [130, 64, 64, 9]
    layers = [(rng.normal(0, 1 / np.sqrt(d_in), (d_out, d_in)).astype(np.float32), rng.normal(0, 0.1, d_out).astype(np.float32)) for d_in, d_out in zip(sizes, sizes[1:])]
    return {"layers": layers, "offset": shipped["input_offset"], "scale": shipped["input_scale"]}


def test_the_shipped_file_round_trips_through_arrays_byte_for_byte(tmp_path):
    shipped = crawler_gym.Policy.load(SHIPPED_F32)
    arrays = shipped.to_arrays()
    assert [w.shape for w, _ in arrays["layers"]] == [(128, 130), (128, 128), (128, 128), (128, 128), (9, 128)]
    weights_id = crawler_gym.write_weights(tmp_path / "copy.postcard", arrays["layers"], arrays["input_offset"], arrays["input_scale"], arrays["stack_len"], arrays["symmetry"])
    assert (tmp_path / "copy.postcard").read_bytes() == SHIPPED_F32.read_bytes()
    assert weights_id == shipped.weights_id


def test_a_python_network_acts_the_same_in_python_and_in_rust(host_trainer, tmp_path):
    """numpy network -> weights file -> `host-trainer replay --policy`: the Rust episode's
    actions are the numpy forward pass's argmax on the Python env's stacks."""
    network = python_trained_network(seed=4)
    path = tmp_path / "python.postcard"
    crawler_gym.write_weights(path, network["layers"], network["offset"], network["scale"])
    policy = crawler_gym.Policy.load(path)
    rows = replay(host_trainer, tmp_path / "replay", "--policy", str(path), "--segment", "D2", "--seed", "3")
    rust_actions = [int(r["action"]) for r in rows if r["action"] != ""]
    env = crawler_gym.CrawlerOverSphereEnv(segment="D2", scenario="default")
    stack, _ = env.reset(seed=3)
    for step, rust_action in enumerate(rust_actions):
        q = numpy_q_values(network, stack)
        assert np.allclose(policy.q_values(stack), q, rtol=1e-4, atol=1e-4)
        assert int(np.argmax(q)) == rust_action == policy.act(stack), f"step {step}"
        stack, _, terminated, truncated, _ = env.step(rust_action)
    assert terminated or truncated
    assert len(set(rust_actions)) > 1, "a network that always picks one action tests little"


def test_int8_files_act_and_report_their_precision():
    int8 = crawler_gym.Policy.load(SHIPPED_INT8)
    f32 = crawler_gym.Policy.load(SHIPPED_F32)
    assert (int8.precision, f32.precision, int8.symmetry) == ("int8", "f32", "mirror")
    env = crawler_gym.CrawlerOverSphereEnv(segment="D3", scenario="default")
    stack, _ = env.reset(seed=1)
    agree = 0
    for _ in range(60):
        agree += int8.act(stack) == f32.act(stack)
        stack, _, terminated, truncated, _ = env.step(f32.act(stack))
        if terminated or truncated:
            break
    assert agree >= 0.9 * 60
    with pytest.raises(ValueError, match="int8 file holds no f32 weights"):
        int8.to_arrays()


def test_bad_weights_and_stacks_raise_an_exception_naming_the_problem(tmp_path):
    policy = crawler_gym.Policy.load(SHIPPED_F32)
    with pytest.raises(ValueError, match=r"a stack of shape \[13\]: this policy takes 130 values"):
        policy.act(np.zeros(13, np.float32))
    with pytest.raises(ValueError, match="not a valid weights file"):
        crawler_gym.Policy(b"CRWL not really")
    with pytest.raises(OSError, match="missing.postcard"):
        crawler_gym.Policy.load(tmp_path / "missing.postcard")
    network = python_trained_network(seed=1)
    with pytest.raises(ValueError, match="layer 1"):
        crawler_gym.write_weights(tmp_path / "bad.postcard", [network["layers"][0], network["layers"][0]])
    with pytest.raises(ValueError, match="9, one per action"):
        crawler_gym.write_weights(tmp_path / "bad.postcard", network["layers"][:2])
    with pytest.raises(ValueError, match="symmetry"):
        crawler_gym.write_weights(tmp_path / "bad.postcard", network["layers"], symmetry="left")
    assert not (tmp_path / "bad.postcard").exists()
