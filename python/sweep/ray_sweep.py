"""Many `host-trainer train` runs as Ray tasks: seeds x hyperparameters x scenarios, each run's
policy judged on held-out randomised starts by `host-trainer eval`, the best one picked.

    python3 python/sweep/ray_sweep.py --out target/sweep --seeds 1,2,3 \\
        --grid learning_rate=0.001,0.0005 --grid n_step=1,3 --episodes 6000

On one machine it starts a local Ray. On a cluster, start Ray there (`ray start --head` on one
machine, `ray start --address HEAD:6379` on the others), put `host-trainer` on every node at the
same path (`cargo install --path host-trainer` puts it in ~/.cargo/bin), and run this script on
the head with `--address auto --host-trainer ~/.cargo/bin/host-trainer`. Scenario and config
files are read here and sent with each task; each task returns its policy files and reports, so
everything lands in --out on the machine that runs this script:

    OUT/sweep.json               every run: its parameters, training summary, held-out rates, score
    OUT/runs/run-K/              policy.postcard, policy-int8.postcard, eval.json, summary.json
    OUT/best/                    the best run's files (highest worst-segment reached rate)
"""
import argparse
import itertools
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

import ray

REPO = pathlib.Path(__file__).resolve().parents[2]
RANDOMIZED = REPO / "host-trainer/scenarios/randomized.toml"
POLICY_FILES = ("policy.postcard", "policy-int8.postcard")


def parse_grid(items):
    """`key=v1,v2` -> {key: [v1, v2]}; values are TOML values (numbers, true/false, "strings")."""
    grid = {}
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not key.strip() or not values.strip():
            raise SystemExit(f"ray_sweep: --grid {item!r}: expected KEY=VALUE[,VALUE...], e.g. learning_rate=0.001,0.0005")
        grid[key.strip()] = [v.strip() for v in values.split(",")]
    return grid


def runs_of(seeds, grid, scenarios):
    """Every combination: (seed, {key: toml value}, scenario path)."""
    keys = sorted(grid)
    for values in itertools.product(*(grid[k] for k in keys)):
        for scenario in scenarios:
            for seed in seeds:
                yield seed, dict(zip(keys, values)), scenario


def host_trainer_cmd(host_trainer, *args):
    completed = subprocess.run([host_trainer, *args], capture_output=True, text=True)
    if completed.returncode != 0:
        raise RuntimeError(f"host-trainer {args[0]} failed ({completed.returncode}): {completed.stderr.strip()}")
    return completed.stdout


@ray.remote
def train_and_evaluate(host_trainer, seed, params, scenario_toml, held_out_toml, episodes, eval_episodes_per_segment, eval_seed):
    """One run on whichever node Ray picks: train, then evaluate on held-out randomised starts."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        (tmp / "config.toml").write_text("".join(f"{key} = {value}\n" for key, value in params.items()))
        (tmp / "scenario.toml").write_text(scenario_toml)
        (tmp / "held-out.toml").write_text(held_out_toml)
        out = tmp / "run"
        train = ["train", "--config", str(tmp / "config.toml"), "--scenario", str(tmp / "scenario.toml"), "--segments", "all", "--seed", str(seed), "--out", str(out), "--quiet"]
        if episodes is not None:
            train += ["--episodes", str(episodes)]
        host_trainer_cmd(host_trainer, *train)
        host_trainer_cmd(host_trainer, "eval", "--policy", str(out / "policy.postcard"), "--scenario", str(tmp / "held-out.toml"),
                         "--episodes-per-segment", str(eval_episodes_per_segment), "--seed", str(eval_seed), "--json", str(tmp / "eval.json"))
        return {
            "summary": json.loads((out / "summary.json").read_text()),
            "eval": json.loads((tmp / "eval.json").read_text()),
            "files": {name: (out / name).read_bytes() for name in POLICY_FILES},
        }


def score(eval_report):
    """The worst segment's reached rate on the held-out starts, then the mean over segments."""
    rates = [s["reached"] / s["episodes"] for s in eval_report["segments"]]
    return min(rates), sum(rates) / len(rates)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=pathlib.Path, required=True)
    parser.add_argument("--seeds", default="1", help="comma-separated training seeds")
    parser.add_argument("--grid", action="append", default=[], help="KEY=V1,V2: a DQN config key (configs/dqn.toml) and its values (one value sets it for every run); repeatable")
    parser.add_argument("--scenarios", default=str(RANDOMIZED), help="comma-separated scenario TOML files to train on (randomisation ranges)")
    parser.add_argument("--held-out-scenario", type=pathlib.Path, default=RANDOMIZED, help="the worlds each run is judged on")
    parser.add_argument("--episodes", type=int, help="training episodes per run (default: the config's)")
    parser.add_argument("--eval-episodes-per-segment", type=int, default=100)
    parser.add_argument("--eval-seed", type=int, default=1000, help="base seed of the held-out starts (not a training seed)")
    parser.add_argument("--address", help="a running Ray cluster (auto, or ray://HOST:10001); default: start a local Ray")
    parser.add_argument("--num-cpus", type=int, help="with a local Ray: the CPUs it may use (default: all)")
    parser.add_argument("--cpus-per-run", type=float, default=2, help="CPUs Ray reserves for each run (training steps 16 worlds in parallel)")
    parser.add_argument("--host-trainer", default=str(REPO / "target/release/host-trainer"), help="the binary, at this path on every node")
    args = parser.parse_args(argv)

    seeds = [int(s) for s in args.seeds.split(",")]
    grid = parse_grid(args.grid)
    scenarios = [pathlib.Path(s) for s in args.scenarios.split(",")]
    texts = {path: path.read_text() for path in [*scenarios, args.held_out_scenario]}
    runs = list(runs_of(seeds, grid, scenarios))
    ray.init(address=args.address, num_cpus=args.num_cpus if args.address is None else None, include_dashboard=False, log_to_driver=False)
    task = train_and_evaluate.options(num_cpus=args.cpus_per_run)
    futures = [task.remote(args.host_trainer, seed, params, texts[scenario], texts[args.held_out_scenario], args.episodes, args.eval_episodes_per_segment, args.eval_seed)
               for seed, params, scenario in runs]
    table = []
    for k, ((seed, params, scenario), future) in enumerate(zip(runs, futures)):
        try:
            result = ray.get(future)
        except ray.exceptions.RayTaskError as error:
            raise SystemExit(f"ray_sweep: run {k} (seed {seed}, {params}, {scenario}) failed: {error.cause}") from None
        run_dir = args.out / "runs" / f"run-{k}"
        run_dir.mkdir(parents=True, exist_ok=True)
        for name, data in result["files"].items():
            (run_dir / name).write_bytes(data)
        (run_dir / "eval.json").write_text(json.dumps(result["eval"], indent=2))
        (run_dir / "summary.json").write_text(json.dumps(result["summary"], indent=2))
        worst, mean = score(result["eval"])
        table.append({
            "run": k, "seed": seed, "params": params, "scenario": str(scenario), "dir": str(run_dir),
            "held_out_reached": {s["segment"]: s["reached"] / s["episodes"] for s in result["eval"]["segments"]},
            "score_worst_segment": worst, "score_mean": mean,
            "train_wall_s": result["summary"]["wall_s"], "env_steps": result["summary"]["env_steps"],
        })
        print(f"run {k}: seed {seed} {params} {scenario.name}: worst segment {worst:.2f}, mean {mean:.2f}", flush=True)
    best = max(table, key=lambda row: (row["score_worst_segment"], row["score_mean"], -row["run"]))
    best_dir = args.out / "best"
    best_dir.mkdir(parents=True, exist_ok=True)
    for name in (*POLICY_FILES, "eval.json", "summary.json"):
        shutil.copyfile(pathlib.Path(best["dir"]) / name, best_dir / name)
    held_out = {"scenario": str(args.held_out_scenario), "episodes_per_segment": args.eval_episodes_per_segment, "seed": args.eval_seed}
    (args.out / "sweep.json").write_text(json.dumps({"held_out": held_out, "best_run": best["run"], "runs": table}, indent=2) + "\n")
    print(f"best: run {best['run']} (seed {best['seed']}, {best['params']}): {best_dir}")
    ray.shutdown()


if __name__ == "__main__":
    sys.exit(main())
