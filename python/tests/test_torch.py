"""A PyTorch network as a project weights file (what a Stable-Baselines3 DQN's q_net is)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import crawler_gym
from conftest import REPO, SHIPPED_F32, replay


def test_a_torch_mlp_exports_to_a_weights_file_that_acts_as_torch_does(host_trainer, tmp_path):
    torch.manual_seed(2)
    module = torch.nn.Sequential(torch.nn.Linear(130, 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(), torch.nn.Linear(64, 9))
    shipped = crawler_gym.Policy.load(SHIPPED_F32).to_arrays()
    offset, scale = shipped["input_offset"], shipped["input_scale"]
    path = tmp_path / "torch.postcard"
    weights_id = crawler_gym.export_torch(module, path, offset, scale)
    policy = crawler_gym.Policy.load(path)
    assert (policy.precision, policy.symmetry, policy.weights_id) == ("f32", "none", weights_id)
    rows = replay(host_trainer, tmp_path / "replay", "--policy", str(path), "--segment", "D4", "--seed", "6")
    rust_actions = [int(r["action"]) for r in rows if r["action"] != ""]
    env = crawler_gym.CrawlerOverSphereEnv(segment="D4", scenario="default")
    stack, _ = env.reset(seed=6)
    # On to the robot: `host-trainer quantise` makes the int8 file the firmware and hil take.
    int8_path = tmp_path / "torch-int8.postcard"
    subprocess.run([str(host_trainer), "quantise", "--policy", str(path), "--out", str(int8_path)], check=True, capture_output=True)
    int8 = crawler_gym.Policy.load(int8_path)
    agree = 0
    with torch.no_grad():
        for step, rust_action in enumerate(rust_actions):
            q = module(torch.from_numpy((stack - offset) * scale)).numpy()
            assert np.allclose(policy.q_values(stack), q, rtol=1e-4, atol=1e-4), f"step {step}"
            assert int(np.argmax(q)) == rust_action, f"step {step}: torch and host-trainer chose differently"
            agree += int8.act(stack) == rust_action
            stack, _, terminated, truncated, _ = env.step(rust_action)
    assert terminated or truncated
    assert int8.precision == "int8" and agree >= 0.9 * len(rust_actions), f"int8 agreed on {agree} of {len(rust_actions)} steps"


def test_a_module_without_linear_layers_is_refused(tmp_path):
    with pytest.raises(ValueError, match="nn.Linear"):
        crawler_gym.export_torch(torch.nn.Sequential(torch.nn.ReLU()), tmp_path / "none.postcard")


def test_the_sb3_example_trains_exports_and_judges_on_a_tiny_budget(host_trainer, tmp_path):
    done = subprocess.run([sys.executable, str(REPO / "python/examples/sb3_dqn.py"), "--steps", "2500", "--eval-episodes-per-segment", "1",
                           "--out", str(tmp_path), "--host-trainer", str(host_trainer), "--compare", str(SHIPPED_F32)],
                          capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "sb3-results.json").read_text())
    assert report["env_steps"] == 2500 and [p["policy"] for p in report["policies"]] == ["SB3 DQN", str(SHIPPED_F32)]
    assert crawler_gym.Policy.load(tmp_path / "sb3-dqn.postcard").input_len == 130
    # The shipped policy is judged as `host-trainer eval` judges it on the same starts, and reaches
    # the goal from nearly all of them (it fails about 1% of nominal starts: D2's first is one).
    eval_json = tmp_path / "eval-shipped.json"
    subprocess.run([str(host_trainer), "eval", "--policy", str(SHIPPED_F32), "--episodes-per-segment", "1", "--seed", "0", "--json", str(eval_json)], check=True, capture_output=True)
    expected = {s["segment"]: s["reached"] / s["episodes"] for s in json.loads(eval_json.read_text())["segments"]}
    assert report["policies"][1]["nominal_reached"] == expected
    assert sum(expected.values()) >= 4, expected
