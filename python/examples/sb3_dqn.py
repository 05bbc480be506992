"""Stable-Baselines3's DQN on CrawlerOverSphere-v0, exported as a project weights file and judged
by `host-trainer eval`, beside the Rust trainer at the same budget of environment steps.

    pip install stable-baselines3            # brings PyTorch
    OMP_NUM_THREADS=1 python3 python/examples/sb3_dqn.py --steps 151764 --out target/sb3 --compare target/rust-800/policy.postcard

The network is the paper's (4 hidden layers of 128, ReLU, 9 outputs) and the settings are the
Rust trainer's defaults where SB3 has them (configs/dqn.toml): learning rate 0.001, gamma 0.98,
batch 64, Huber loss, replay of 200,000, 2,000 warm-up steps, epsilon 0.3 -> 0.05 (the Rust default
when the records were made; it now gives each of its 16 worlds its own, which one world cannot), the target
synchronised about every 20 episodes, the reward scaled by 0.1 with going around the sphere paid
as a failure (`went_around_reward = -1`, the Rust default when the records were made; it is now
0.25). SB3 has no double DQN, n-step returns, mirror symmetry or parallel worlds: it trains one network over D1-D5 on one world at a time. The input is scaled as
the shipped policy's (its file's input normalisation), so the exported file needs nothing else.
"""
import argparse
import json
import pathlib
import subprocess
import time

import gymnasium
import numpy as np
from stable_baselines3 import DQN

import crawler_gym

REPO = pathlib.Path(__file__).resolve().parents[2]


class PaperInput(gymnasium.ObservationWrapper):
    """(raw stack - offset) * scale, the normalisation stored in the shipped weights file."""

    def __init__(self, env, offset, scale):
        super().__init__(env)
        self.offset, self.scale = offset, scale
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, env.observation_space.shape, np.float32)

    def observation(self, observation):
        return ((observation - self.offset) * self.scale).astype(np.float32)


class LearnedReward(gymnasium.Wrapper):
    """The Rust trainer's learned reward: x reward_scale, and reaching the goal by going around
    the sphere costs twice the terminal reward (DqnConfig::learned_reward)."""

    def __init__(self, env, reward_scale=0.1):
        super().__init__(env)
        self.reward_scale = reward_scale
        self.terminal_reward = json.loads(env.unwrapped.scenario.to_json())["reward"]["terminal_reward"]

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        if terminated and info["reached"] and not info["went_over"]:
            reward -= 2.0 * self.terminal_reward
        return observation, reward * self.reward_scale, terminated, truncated, info


def evaluate(host_trainer, policy, scenario, episodes_per_segment, out):
    args = [host_trainer, "eval", "--policy", str(policy), "--episodes-per-segment", str(episodes_per_segment), "--seed", "0", "--json", str(out)]
    if scenario:
        args += ["--scenario", str(scenario)]
    subprocess.run(args, check=True, capture_output=True)
    return {s["segment"]: s["reached"] / s["episodes"] for s in json.loads(out.read_text())["segments"]}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=151_764, help="environment steps of training")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "target/sb3")
    parser.add_argument("--eval-episodes-per-segment", type=int, default=100)
    parser.add_argument("--host-trainer", default=str(REPO / "target/release/host-trainer"))
    parser.add_argument("--compare", type=pathlib.Path, action="append", default=[], help="another policy file to evaluate the same way (e.g. the Rust trainer's at the same budget)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    shipped = crawler_gym.Policy.load(REPO / "host-trainer/policies/default.postcard").to_arrays()
    offset, scale = shipped["input_offset"], shipped["input_scale"]
    env = LearnedReward(PaperInput(crawler_gym.CrawlerOverSphereEnv(segment="all", scenario="randomized"), offset, scale))
    model = DQN(
        "MlpPolicy", env, seed=args.seed, learning_rate=1e-3, gamma=0.98, batch_size=64, buffer_size=200_000,
        learning_starts=2_000, train_freq=4, gradient_steps=1, target_update_interval=4_000,
        exploration_initial_eps=0.3, exploration_final_eps=0.05, exploration_fraction=0.3,
        policy_kwargs={"net_arch": [128, 128, 128, 128]}, device="cpu", verbose=0,
    )
    started = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    train_s = time.perf_counter() - started
    policy_path = args.out / "sb3-dqn.postcard"
    crawler_gym.export_torch(model.q_net.q_net, policy_path, offset, scale)

    rows = []
    for name, path in [("SB3 DQN", policy_path), *[(str(p), p) for p in args.compare]]:
        rows.append({
            "policy": name, "file": str(path),
            "randomised_reached": evaluate(args.host_trainer, path, REPO / "host-trainer/scenarios/randomized.toml", args.eval_episodes_per_segment, args.out / f"eval-randomised-{len(rows)}.json"),
            "nominal_reached": evaluate(args.host_trainer, path, None, args.eval_episodes_per_segment, args.out / f"eval-nominal-{len(rows)}.json"),
        })
    report = {"env_steps": args.steps, "seed": args.seed, "sb3_train_wall_s": round(train_s, 1), "sb3_env_steps_per_s": round(args.steps / train_s, 1),
              "eval": {"episodes_per_segment": args.eval_episodes_per_segment, "seed": 0}, "policies": rows}
    (args.out / "sb3-results.json").write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
