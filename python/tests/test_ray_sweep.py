import json
import subprocess
import sys

import crawler_gym
from conftest import REPO

SWEEP = REPO / "python/sweep/ray_sweep.py"
TINY = ["--episodes", "12", "--eval-episodes-per-segment", "1", "--num-cpus", "2", "--cpus-per-run", "1"]


def sweep(out, *args):
    return subprocess.run([sys.executable, str(SWEEP), "--out", str(out), *TINY, *args], capture_output=True, text=True, timeout=600)


def test_a_tiny_sweep_on_a_local_ray_collects_every_run_and_picks_the_best(host_trainer, tmp_path):
    done = sweep(tmp_path, "--seeds", "1,2", "--grid", "learning_rate=0.001,0.0005", "--host-trainer", str(host_trainer))
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "sweep.json").read_text())
    runs = report["runs"]
    assert sorted((r["seed"], r["params"]["learning_rate"]) for r in runs) == [(1, "0.0005"), (1, "0.001"), (2, "0.0005"), (2, "0.001")]
    best = max(runs, key=lambda r: (r["score_worst_segment"], r["score_mean"], -r["run"]))
    assert report["best_run"] == best["run"]
    assert (tmp_path / "best/policy.postcard").read_bytes() == (tmp_path / f"runs/run-{best['run']}/policy.postcard").read_bytes()
    for run in runs:
        run_dir = tmp_path / f"runs/run-{run['run']}"
        assert run["env_steps"] == json.loads((run_dir / "summary.json").read_text())["env_steps"] > 0
        assert crawler_gym.Policy.load(run_dir / "policy-int8.postcard").precision == "int8"
        # The held-out figures are what `host-trainer eval` says of the returned policy file here.
        again = tmp_path / f"again-{run['run']}.json"
        subprocess.run([str(host_trainer), "eval", "--policy", str(run_dir / "policy.postcard"), "--scenario", report["held_out"]["scenario"],
                        "--episodes-per-segment", "1", "--seed", str(report["held_out"]["seed"]), "--json", str(again)], check=True, capture_output=True)
        assert json.loads(again.read_text())["segments"] == json.loads((run_dir / "eval.json").read_text())["segments"]
        assert run["held_out_reached"] == {s["segment"]: s["reached"] / s["episodes"] for s in json.loads(again.read_text())["segments"]}


def test_a_bad_grid_key_fails_the_sweep_naming_it(host_trainer, tmp_path):
    done = sweep(tmp_path, "--grid", "learning_rat=0.001", "--host-trainer", str(host_trainer))
    assert done.returncode != 0 and "learning_rat" in done.stderr, done.stderr
    done = sweep(tmp_path, "--grid", "learning_rate")
    assert done.returncode != 0 and "KEY=VALUE" in done.stderr, done.stderr
