"""Steps per second of the vector environment from Python against `host-trainer eval` in Rust,
in one run on this machine: both drive forward on the randomised worlds on every core, in
alternating rounds; the round with the median ratio is reported.

    python3 python/bench/steps_per_s.py [--episodes-per-segment N] [--json target/reports/python.json]
"""
import argparse
import json
import os
import pathlib
import subprocess
import tempfile
import time

import numpy as np

import crawler_gym

REPO = pathlib.Path(__file__).resolve().parents[2]
FORWARD = crawler_gym.ACTION_TABLE_RAD_S.index((2.0, 2.0))


def rust_steps_per_s(host_trainer, episodes_per_segment):
    with tempfile.TemporaryDirectory() as tmp:
        report = pathlib.Path(tmp) / "eval.json"
        started = time.perf_counter()
        subprocess.run([host_trainer, "eval", "--baseline", "forward", "--scenario", str(REPO / "host-trainer/scenarios/randomized.toml"),
                        "--episodes-per-segment", str(episodes_per_segment), "--seed", "1", "--json", str(report)], check=True, capture_output=True)
        elapsed_s = time.perf_counter() - started
        steps = sum(e["steps"] for e in json.loads(report.read_text())["episodes"])
    return steps, elapsed_s


def python_steps_per_s(num_envs, total_steps):
    env = crawler_gym.CrawlerOverSphereVectorEnv(num_envs=num_envs, scenario="randomized")
    env.reset(seed=1)
    actions = np.full(num_envs, FORWARD)
    steps = 0
    started = time.perf_counter()
    while steps < total_steps:
        env.step(actions)
        steps += num_envs
    return steps, time.perf_counter() - started


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes-per-segment", type=int, default=12)
    parser.add_argument("--num-envs", type=int, default=8 * (os.cpu_count() or 1))
    parser.add_argument("--rounds", type=int, default=3, help="alternating measurements of each; the median round is reported")
    parser.add_argument("--host-trainer", default=str(REPO / "target/release/host-trainer"))
    parser.add_argument("--json", type=pathlib.Path)
    args = parser.parse_args()
    # Rounds alternate the two, so that a busy spell of a shared machine hits both alike.
    rounds = []
    for _ in range(args.rounds):
        rust_steps, rust_s = rust_steps_per_s(args.host_trainer, args.episodes_per_segment)
        python_steps, python_s = python_steps_per_s(args.num_envs, rust_steps)
        rounds.append({"rust_env_steps_per_s": round(rust_steps / rust_s, 1), "python_env_steps_per_s": round(python_steps / python_s, 1)})
    ratios = sorted(r["python_env_steps_per_s"] / r["rust_env_steps_per_s"] for r in rounds)
    median = rounds[[r["python_env_steps_per_s"] / r["rust_env_steps_per_s"] for r in rounds].index(ratios[len(ratios) // 2])]
    report = {
        "cores": os.cpu_count(),
        "rust_eval": {"env_steps_per_round": rust_steps, "env_steps_per_s": median["rust_env_steps_per_s"]},
        "python_vector_env": {"num_envs": args.num_envs, "env_steps_per_s": median["python_env_steps_per_s"]},
        "python_over_rust": round(ratios[len(ratios) // 2], 3),
        "python_over_rust_range": [round(ratios[0], 3), round(ratios[-1], 3)],
        "rounds": rounds,
        "target_python_over_rust": 0.8,
    }
    print(json.dumps(report, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
