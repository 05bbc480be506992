"""The crawler-over-sphere simulation as a Gymnasium environment, and the project's policy files.

    import gymnasium as gym
    import crawler_gym  # registers the environment with Gymnasium

    env = gym.make("CrawlerOverSphere-v0", segment="D3")
    observation, info = env.reset(seed=1)
    observation, reward, terminated, truncated, info = env.step(0)

The physics, the observation and the reward are the Rust code the CLI runs (`host-trainer`):
`env.reset(seed=N)` starts the episode `host-trainer replay --seed N` plays.
"""
import gymnasium

from ._native import ACTION_TABLE_RAD_S, FIELD_NAMES, N_ACTIONS, OBS_LEN, STACK_LEN, Policy, Scenario, episode_seed
from .env import SEGMENTS, CrawlerOverSphereEnv, CrawlerOverSphereVectorEnv, load_scenario
from .weights import export_torch, write_weights

ENV_ID = "CrawlerOverSphere-v0"

__all__ = [
    "ACTION_TABLE_RAD_S", "ENV_ID", "FIELD_NAMES", "N_ACTIONS", "OBS_LEN", "SEGMENTS", "STACK_LEN",
    "CrawlerOverSphereEnv", "CrawlerOverSphereVectorEnv", "Policy", "Scenario",
    "episode_seed", "export_torch", "load_scenario", "register_envs", "write_weights",
]


def register_envs():
    """Registers CrawlerOverSphere-v0 and its vector form (done on import)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="crawler_gym.env:CrawlerOverSphereEnv",
            vector_entry_point="crawler_gym.env:CrawlerOverSphereVectorEnv",
            # The scenario's task.max_steps ends the episode (truncated) inside the Rust env.
            max_episode_steps=None,
        )


register_envs()
