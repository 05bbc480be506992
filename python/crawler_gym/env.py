"""Gymnasium's `Env` and `VectorEnv` over the Rust simulation (`crawler_gym._native`)."""
import json
import os

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native

SEGMENTS = ("D1", "D2", "D3", "D4", "D5")
RESET_OPTIONS = ("entry_p_m",)


def load_scenario(scenario=None):
    """A `Scenario` from None (the built-in randomised worlds), "default" or "randomized", a TOML
    file's path, a dict of its tables (keys left out keep their defaults), or a `Scenario`."""
    if scenario is None:
        return _native.Scenario.builtin("randomized")
    if isinstance(scenario, _native.Scenario):
        return scenario
    if isinstance(scenario, dict):
        return _native.Scenario.from_json(json.dumps(scenario))
    if scenario in ("default", "randomized"):
        return _native.Scenario.builtin(scenario)
    if isinstance(scenario, (str, os.PathLike)):
        return _native.Scenario.from_file(os.fspath(scenario))
    raise TypeError(f"scenario must be None, \"default\", \"randomized\", a TOML path, a dict or a Scenario, not {type(scenario).__name__}")


def _segments(segment):
    """The segments p is drawn from: one name, "all", or a list of names."""
    names = SEGMENTS if segment == "all" else [segment] if isinstance(segment, str) else list(segment)
    unknown = [name for name in names if name not in SEGMENTS]
    if unknown or not names:
        raise ValueError(f"unknown segment {unknown or segment!r}: expected D1-D5, \"all\" or a list of them")
    return tuple(names)


def _spaces(observation_len):
    observation_space = spaces.Box(-np.inf, np.inf, shape=(observation_len,), dtype=np.float32)
    return observation_space, spaces.Discrete(_native.N_ACTIONS)


def _next_start(rng, segments, seed):
    """The Rust seed and segment of the next episode: `seed` itself when given, so that
    reset(seed=N) is the episode `host-trainer` plays with seed N; else drawn from `rng`."""
    rust_seed = int(seed) if seed is not None else int(rng.integers(2**63))
    segment = segments[0] if len(segments) == 1 else segments[int(rng.integers(len(segments)))]
    return rust_seed, segment


class CrawlerOverSphereEnv(gymnasium.Env):
    """A tracked robot drives over a loose sphere to a goal line (the paper's task).

    Actions: Discrete(9), the project's action table (`crawler_gym.ACTION_TABLE_RAD_S`, right and
    left track speeds). Observations: the last 10 states stacked, oldest first (130 float32,
    `observation="stack"`, the network's input) or the latest state (13, `observation="state"`);
    `crawler_gym.FIELD_NAMES` names a state's fields. Reward and termination are the Rust env's:
    reaching the goal line, backing off, leaving the corridor or turning too far terminates; the
    scenario's step limit truncates. `info` holds reached, went_over, end, entry_p_m and, at an
    episode's first and last step, `scenario_values`: the values drawn for this episode's world.

    `segment`: "D1".."D5", "all" (drawn per episode) or a list; `scenario`: see `load_scenario`.
    `scenario={"sensors": {"observation": "estimated"}}` (or a TOML file saying so) observes what
    the robot itself can know: the modelled IMU and drive feedback through the state estimator.
    `reset(options={"entry_p_m": p})` starts the sphere at p metres across the belly instead.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, segment="all", scenario=None, observation="stack", render_mode=None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}: expected None or \"rgb_array\"")
        self._segments = _segments(segment)
        self.scenario = load_scenario(scenario)
        self._native = _native.Env(self.scenario, observation)
        self.observation_space, self.action_space = _spaces(self._native.observation_len)
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset options {unknown}: expected {list(RESET_OPTIONS)}")
        rust_seed, segment = _next_start(self.np_random, self._segments, seed)
        entry_p_m = options.get("entry_p_m")
        if entry_p_m is not None:
            return self._native.reset(rust_seed, entry_p_m=float(entry_p_m))
        return self._native.reset(rust_seed, segment=segment)

    def step(self, action):
        return self._native.step(int(action))

    def render(self):
        if self.render_mode == "rgb_array":
            return self._native.render()
        return None


class CrawlerOverSphereVectorEnv(VectorEnv):
    """`num_envs` worlds stepped in parallel in Rust (all cores, the GIL released).

    Each sub-environment plays exactly what a `CrawlerOverSphereEnv` with the same arguments
    plays: `reset(seed=s)` seeds sub-environment i with s + i. Episodes that end are reset on the
    next step (Gymnasium's next-step autoreset): that step's action for them is ignored and they
    return their first observation with reward 0.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs=8, segment="all", scenario=None, observation="stack", render_mode=None):
        if render_mode is not None:
            raise ValueError("the vector environment does not render: use CrawlerOverSphereEnv")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, not {num_envs!r}")
        self._segments = _segments(segment)
        self.scenario = load_scenario(scenario)
        self._native = _native.VecEnv(self.scenario, num_envs, observation)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self._native.observation_len)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = None
        self._rngs = [np.random.default_rng() for _ in range(num_envs)]
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._started = False

    def reset(self, *, seed=None, options=None):
        if options:
            raise ValueError(f"the vector environment takes no reset options, got {sorted(options)}")
        seeds = self._seeds(seed)
        for i, s in enumerate(seeds):
            if s is not None:
                self._rngs[i], _ = gymnasium.utils.seeding.np_random(s)
        indices = np.arange(self.num_envs)
        observations, info_list = self._reset(indices, seeds)
        infos = self._infos({}, indices, info_list)
        self._autoreset[:] = False
        self._started = True
        return observations, infos

    def _seeds(self, seed):
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, int):
            return [seed + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"{len(seeds)} seeds for {self.num_envs} environments")
        return seeds

    def _reset(self, indices, seeds):
        starts = [_next_start(self._rngs[i], self._segments, s) for i, s in zip(indices, seeds)]
        return self._native.reset([int(i) for i in indices], [s for s, _ in starts], [g for _, g in starts])

    def _infos(self, infos, indices, info_list):
        """Adds each sub-environment's info dict in Gymnasium's vector form (arrays and masks)."""
        for k, info in zip(indices, info_list):
            infos = self._add_info(infos, info, int(k))
        return infos

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step() before reset(): call reset() first")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be {self.num_envs} integers, got an array of shape {actions.shape} and dtype {actions.dtype}")
        observations = np.empty((self.num_envs, *self.single_observation_space.shape), dtype=np.float32)
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        infos = {}
        resetting = np.flatnonzero(self._autoreset)
        stepping = np.flatnonzero(~self._autoreset)
        if resetting.size:
            observations[resetting], info_list = self._reset(resetting, [None] * resetting.size)
            infos = self._infos(infos, resetting, info_list)
        if stepping.size:
            obs, rew, term, trunc, info_list = self._native.step(stepping.tolist(), actions[stepping].astype(np.int64).tolist())
            observations[stepping], rewards[stepping], terminated[stepping], truncated[stepping] = obs, rew, term, trunc
            infos = self._infos(infos, stepping, info_list)
        self._autoreset = terminated | truncated
        return observations, rewards, terminated, truncated, infos
