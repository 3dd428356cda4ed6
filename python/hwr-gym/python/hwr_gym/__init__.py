"""The hwr point-robot world (Rust, `env` crate) as a goal-conditioned Gymnasium environment.

    import gymnasium as gym
    import hwr_gym  # registers hwr/PointRobot-v0
    env = gym.make("hwr/PointRobot-v0", level="medium", seed=0)

See `hwr_gym.env.PointRobotEnv` for the options and `make_eval_env` for the evaluator's episodes.
"""

import gymnasium

from . import _core
from .cae import Encoder
from .env import (
    EVAL_EPISODES,
    EVAL_LEVELS,
    EVAL_SEED,
    LEVELS,
    MAX_STEPS,
    PointRobotEnv,
    flat_observation,
    make_eval_env,
    scale,
    unscale,
)

ENV_ID = "hwr/PointRobot-v0"

__all__ = [
    "ENV_ID",
    "EVAL_EPISODES",
    "EVAL_LEVELS",
    "EVAL_SEED",
    "Encoder",
    "LEVELS",
    "MAX_STEPS",
    "PointRobotEnv",
    "flat_observation",
    "make_eval_env",
    "register_envs",
    "scale",
    "sl_box",
    "sl_physical",
    "unscale",
    "validate_episode",
]

sl_box = _core.sl_box
sl_physical = _core.sl_physical
validate_episode = _core.validate_episode


def register_envs():
    """Registers hwr/PointRobot-v0 (done on import). The world truncates at step 50 itself, so
    no TimeLimit wrapper is added."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="hwr_gym.env:PointRobotEnv")


register_envs()
