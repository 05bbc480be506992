import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import crawler_gym
from conftest import RANDOMIZED_TOML, SHIPPED_F32, replay


def rollout(env, seed, actions):
    observation, _ = env.reset(seed=seed)
    observations, rewards = [observation], []
    for action in actions:
        observation, reward, terminated, truncated, info = env.step(action)
        observations.append(observation)
        rewards.append(reward)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), info


@pytest.mark.parametrize("observation", ["stack", "state"])
def test_passes_gymnasiums_env_checker_without_warnings(observation):
    env = gymnasium.make(crawler_gym.ENV_ID, segment="D2", observation=observation, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # The one warning let through: a state (velocities, rates) has no physical bound, so the
        # Box is unbounded; the env never returns a non-finite value (it ends the episode).
        warnings.filterwarnings("ignore", message=".*Box observation space (minimum|maximum) value is (-)?infinity")
        check_env(env.unwrapped)
    assert env.observation_space.shape == ({"stack": 130, "state": 13}[observation],)
    assert env.action_space == gymnasium.spaces.Discrete(9)


def test_the_same_seed_plays_the_same_trajectory_bit_for_bit():
    actions = np.random.default_rng(7).integers(0, 9, size=200)
    first = rollout(crawler_gym.CrawlerOverSphereEnv(segment="all"), 11, actions)
    second = rollout(crawler_gym.CrawlerOverSphereEnv(segment="all"), 11, actions)
    other = rollout(crawler_gym.CrawlerOverSphereEnv(segment="all"), 12, actions)
    assert np.array_equal(first[0], second[0]) and np.array_equal(first[1], second[1])
    assert not np.array_equal(first[0][:5], other[0][:5]), "another seed draws another world"


def test_equals_the_rust_replay_for_the_same_seed_and_actions(host_trainer, tmp_path):
    """`host-trainer replay` (the shipped policy, randomised worlds) against the Python env fed
    the replay's actions, and the Python-loaded shipped policy choosing them itself."""
    rows = replay(host_trainer, tmp_path, "--scenario", str(RANDOMIZED_TOML), "--segment", "D2", "--seed", "5")
    actions = [int(r["action"]) for r in rows if r["action"] != ""]
    env = crawler_gym.CrawlerOverSphereEnv(segment="D2", scenario=RANDOMIZED_TOML)
    policy = crawler_gym.Policy.load(SHIPPED_F32)
    stack, info = env.reset(seed=5)
    fields = crawler_gym.FIELD_NAMES[:12]
    for step, row in enumerate(rows):
        expected = np.array([float(row[name]) for name in fields])
        assert np.allclose(stack[-13:-1], expected, atol=1.5e-6), f"step {step}: {stack[-13:-1]} != {expected}"
        if step == len(actions):
            break
        assert policy.act(stack) == actions[step], f"step {step}: the Python-loaded policy chose another action"
        stack, reward, terminated, truncated, info = env.step(actions[step])
        assert abs(reward - float(rows[step + 1]["reward"])) < 1e-5
    assert terminated or truncated
    assert info["went_over"] == (rows[-1]["went_over"] == "true")
    assert info["step"] == len(actions) and info["scenario_values"]["sphere.radius_m"] > 0


def test_vector_env_equals_one_env_per_world_across_autoresets():
    n, steps = 3, 260
    actions = np.random.default_rng(3).integers(0, 9, size=(steps, n))
    vector = gymnasium.make_vec(crawler_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", segment="all")
    assert isinstance(vector.unwrapped, crawler_gym.CrawlerOverSphereVectorEnv)
    singles = [crawler_gym.CrawlerOverSphereEnv(segment="all") for _ in range(n)]
    observations, _ = vector.reset(seed=40)
    expected = [env.reset(seed=40 + i)[0] for i, env in enumerate(singles)]
    assert np.array_equal(observations, np.array(expected))
    done = [False] * n
    episodes_ended = 0
    for t in range(steps):
        observations, rewards, terminated, truncated, _ = vector.step(actions[t])
        for i, env in enumerate(singles):
            if done[i]:
                observation, reward, term, trunc = env.reset()[0], 0.0, False, False
            else:
                observation, reward, term, trunc, _ = env.step(actions[t][i])
            assert np.array_equal(observations[i], observation), f"step {t}, world {i}"
            assert (rewards[i], terminated[i], truncated[i]) == (np.float32(reward), term, trunc)
            done[i] = term or trunc
            episodes_ended += done[i]
    assert episodes_ended >= n, "the run must cross autoresets to test them"


def test_renders_a_top_view():
    env = crawler_gym.CrawlerOverSphereEnv(segment="D3", render_mode="rgb_array")
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (360, 480, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3, "robot, sphere and goal line are drawn"


def test_bad_input_raises_an_exception_naming_the_problem(tmp_path):
    with pytest.raises(ValueError, match="D7"):
        crawler_gym.CrawlerOverSphereEnv(segment="D7")
    with pytest.raises(ValueError, match="mass"):
        crawler_gym.CrawlerOverSphereEnv(scenario={"robot": {"mass": 3.0}})
    with pytest.raises(ValueError, match="sphere.radius_m"):
        crawler_gym.CrawlerOverSphereEnv(scenario={"sphere": {"radius_m": -1.0}})
    broken = tmp_path / "broken.toml"
    broken.write_text("[robot\nmass_kg = 3\n")
    with pytest.raises(ValueError, match="broken.toml"):
        crawler_gym.CrawlerOverSphereEnv(scenario=broken)
    with pytest.raises(ValueError, match="cannot read scenario file"):
        crawler_gym.CrawlerOverSphereEnv(scenario=tmp_path / "missing.toml")
    with pytest.raises(ValueError, match="observation"):
        crawler_gym.CrawlerOverSphereEnv(observation="pixels")
    env = crawler_gym.CrawlerOverSphereEnv(segment="D1")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action 9"):
        env.step(9)
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"entry_p": 0.01})
    vector = crawler_gym.CrawlerOverSphereVectorEnv(num_envs=2)
    vector.reset(seed=0)
    with pytest.raises(ValueError, match="2 integers"):
        vector.step(np.array([0, 0, 0]))


def test_the_robots_own_estimate_is_observed_when_the_scenario_asks_for_it():
    """`scenario={"sensors": {"observation": "estimated"}}`: the modelled IMU and drive feedback
    through the state estimator. The world and its rewards are the true state's; what the policy
    sees is not."""
    actions = [4] * 10 + [3] * 40
    truth = rollout(crawler_gym.CrawlerOverSphereEnv(segment="D3", scenario="default", observation="state"), 4, actions)
    estimated = crawler_gym.CrawlerOverSphereEnv(segment="D3", scenario={"sensors": {"observation": "estimated"}}, observation="state")
    estimate = rollout(estimated, 4, actions)
    assert np.array_equal(truth[1], estimate[1]), "the same drive, the same world, the same rewards"
    assert np.isfinite(estimate[0]).all()
    assert not np.array_equal(truth[0][1:], estimate[0][1:]), "the estimate is not the simulator's state"
    assert np.abs(truth[0] - estimate[0]).max() < 0.5, "but it follows it"
    with pytest.raises(ValueError, match="perfect"):
        crawler_gym.CrawlerOverSphereEnv(scenario={"sensors": {"observation": "perfect"}})
