"""`PointRobotEnv`: the hwr world (the Rust `env` crate, through `hwr_gym._core`) as a
goal-conditioned Gymnasium environment.

Everything that decides an episode is the Rust world's own code, called per step: the levels'
generators, the start and goal draws, the step (a unit step a/|a|, or with `raw_steps` the action
clipped to [-1, 1]), the goal test (|p - g| <= 1, checked first, +8, terminal), the collision
rule (closer than 1.5 to an obstacle cell or to a cell outside the grid, -7, terminal), -0.06 for
every other step, and the time limit (the 50th step without goal or collision truncates; not
terminal). Only the observation's CAE latent is computed here, in numpy (`hwr_gym.cae`), from the
same weights.

Observation (a `Dict`, the layout stable-baselines3's `HerReplayBuffer` and other goal-conditioned
code expect):
- `achieved_goal`: the robot's position, scaled to [-1, 1] as the Rust observation scales it
  (p * 2/31 - 1, float32).
- `desired_goal`: the goal, scaled the same way.
- `observation`: the workspace: its 16-number CAE latent (`workspace="latent"`, the default) or
  the raw 32x32 grid (`workspace="grid"`, float32, `grid[y][x]`, 1 = obstacle). The position is
  not repeated here: `[achieved_goal, desired_goal, observation]` is the Rust system's 20-float
  observation [position, goal, latent] (`flat_observation`).

`compute_reward(achieved_goal, desired_goal, info)` is vectorised over leading axes. A collision
is not a function of the goal, so each step's `info` carries `collision` (obstacle or wall), and
the reward of a relabeled goal is +8 if reached (the goal test comes first, as in the world),
else -7 if that step collided, else -0.06.
"""

from __future__ import annotations

import numbers
from typing import Any

import gymnasium as gym
import numpy as np

from . import _core
from .cae import Encoder

GRID = _core.GRID_SIZE
RADIUS = _core.RADIUS
MAX_STEPS = _core.MAX_STEPS
REWARD_GOAL = np.float32(_core.REWARD_GOAL)
REWARD_COLLISION = np.float32(_core.REWARD_COLLISION)
REWARD_STEP = np.float32(_core.REWARD_STEP)
LEVELS = tuple(_core.levels())

# The evaluator's test episodes (actor/src/evaluate.rs, actor/src/config.rs defaults):
# `TestLevel::held_out(level, 100, world.buffer_seed = 0, cap)` episodes `(1000, eval.seed = 12345)`,
# easy with its goal cap of 15.
EVAL_SEED = 12_345
EVAL_BUFFER_SEED = 0
EVAL_WORKSPACES = 100
EVAL_EPISODES = 1000
EVAL_LEVELS = ("easy", "medium", "hard")

_SEED_LIMIT = 2**64
_LATENT_CACHE_MAX = 20_000
_shipped_encoder: Encoder | None = None


def _check_seed(seed: Any, what: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"{what} must be an int in [0, 2**64), got {type(seed).__name__} {seed!r}")
    seed = int(seed)
    if not 0 <= seed < _SEED_LIMIT:
        raise ValueError(f"{what} must be in [0, 2**64), got {seed}")
    return seed


def _check_level(level: Any) -> str:
    if not isinstance(level, str):
        raise TypeError(f"level must be a str, one of {', '.join(LEVELS)}; got {type(level).__name__}")
    if level not in LEVELS:
        raise ValueError(f"unknown level {level!r}; valid levels: {', '.join(LEVELS)}")
    return level


def scale(p) -> np.ndarray:
    """Cells to the observation's [-1, 1] scale, as `env::world::scale_position`: float32."""
    return np.asarray([np.float32(v * 2.0 / 31.0 - 1.0) for v in p], dtype=np.float32)


def unscale(s) -> np.ndarray:
    """The observation's scale back to cells (float64), as `env::world::unscale_position`."""
    return (np.asarray(s, dtype=np.float64) + 1.0) * 31.0 / 2.0


def flat_observation(obs: dict) -> np.ndarray:
    """The Rust system's observation [position, goal, workspace] from a `Dict` observation (20
    floats with the latent: what hwr's networks take)."""
    return np.concatenate(
        [obs["achieved_goal"], obs["desired_goal"], np.ravel(obs["observation"])]
    ).astype(np.float32)


def _collisions(info, shape) -> np.ndarray:
    if info is None:
        return np.zeros(shape, dtype=bool)
    if isinstance(info, dict):
        return np.full(shape, bool(info.get("collision", False)))
    flat = [bool(i.get("collision", False)) if isinstance(i, dict) else False for i in np.ravel(np.asarray(info, dtype=object))]
    got = np.asarray(flat, dtype=bool)
    if got.size != int(np.prod(shape)):
        raise ValueError(f"{got.size} infos for {int(np.prod(shape))} goals")
    return got.reshape(shape)


class PointRobotEnv(gym.Env):
    """The hwr point-robot world. See the module docs; arguments:

    level: "empty", "train", "medium", "easy" or "hard".
    seed: the episode stream's seed (and the workspaces', unless `buffer_seed` is given). Reset i
        of a fresh env gives episode i of `hwr episodes --level L --seed S` (with `test_rules`,
        of `hwr episodes --test`). `reset(seed=s)` restarts the stream from s.
    test_rules: draw test episodes as the evaluator does (easy: goal within +-15 of the start;
        hard: a new passage per episode on 3-4-rectangle bases) instead of training episodes
        (the level's generator, then the common start and goal rule).
    held_out: with `test_rules`, the bases are the test buffer of `buffer_seed` (the evaluator's,
        unseen by the training buffer of that seed) instead of `TestLevel::generate`'s
        (`hwr episodes --test`, `hwr workspaces stats`). `make_eval_env` sets everything as the
        evaluator has it.
    workspaces: workspaces in the buffer (100 in every config).
    buffer_seed: seed of the workspace buffer, fixed across `reset(seed=...)`; default the seed.
    workspace: "latent" (the CAE's 16 numbers) or "grid" (the raw 32x32 grid).
    raw_steps: the authors' step (the action clipped to [-1, 1], taken as it is) instead of the
        default unit step (`Env::with_raw_steps`, `[world] unit_steps = false`).
    cae_weights: path of another hwr-cae-v1 safetensors file; default the shipped encoder.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 10}

    def __init__(
        self,
        level: str = "medium",
        seed: int = 0,
        *,
        test_rules: bool = False,
        held_out: bool = False,
        workspaces: int = 100,
        buffer_seed: int | None = None,
        workspace: str = "latent",
        raw_steps: bool = False,
        cae_weights: str | None = None,
        render_mode: str | None = None,
    ):
        level = _check_level(level)
        seed = _check_seed(seed)
        if buffer_seed is not None:
            buffer_seed = _check_seed(buffer_seed, "buffer_seed")
        if isinstance(workspaces, bool) or not isinstance(workspaces, numbers.Integral) or workspaces < 1:
            raise ValueError(f"workspaces must be an int >= 1, got {workspaces!r}")
        if workspace not in ("latent", "grid"):
            raise ValueError(f"workspace must be 'latent' or 'grid', got {workspace!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        for name, v in (("test_rules", test_rules), ("held_out", held_out), ("raw_steps", raw_steps)):
            if not isinstance(v, (bool, np.bool_)):
                raise TypeError(f"{name} must be a bool, got {type(v).__name__}")
        self.level = level
        self.workspace = workspace
        self.render_mode = render_mode
        self.max_episode_steps = MAX_STEPS
        self._world = _core.World(
            level,
            seed,
            workspaces=int(workspaces),
            buffer_seed=buffer_seed,
            test_rules=bool(test_rules),
            held_out=bool(held_out),
            raw_steps=bool(raw_steps),
        )
        self._encoder = None
        if workspace == "latent":
            global _shipped_encoder
            if cae_weights is None:
                if _shipped_encoder is None:
                    _shipped_encoder = Encoder.shipped()
                self._encoder = _shipped_encoder
            else:
                self._encoder = Encoder.from_file(cae_weights)
        self._latents: dict[bytes, np.ndarray] = {}
        self._grid_bytes: bytes | None = None
        self._grid: np.ndarray | None = None
        self._ws_obs: np.ndarray | None = None
        self._goal: np.ndarray | None = None
        self._done = True

        goal_box = gym.spaces.Box(-1.1, 1.1, (2,), np.float32)
        if workspace == "latent":
            ws_box = gym.spaces.Box(-1.0, 1.0, (16,), np.float32)
        else:
            ws_box = gym.spaces.Box(0.0, 1.0, (GRID, GRID), np.float32)
        self.observation_space = gym.spaces.Dict(
            {"observation": ws_box, "achieved_goal": goal_box, "desired_goal": goal_box}
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    # -- properties ------------------------------------------------------------------------
    @property
    def raw_steps(self) -> bool:
        return self._world.raw_steps

    @property
    def test_rules(self) -> bool:
        return self._world.test_rules

    @property
    def grid(self) -> np.ndarray:
        """The current episode's grid, uint8 [32, 32], `grid[y][x]`, 1 = obstacle."""
        if self._grid is None:
            raise RuntimeError("call reset first")
        return self._grid.copy()

    @property
    def position(self) -> np.ndarray:
        return np.asarray(self._world.position, dtype=np.float64)

    @property
    def goal(self) -> np.ndarray:
        if self._goal is None:
            raise RuntimeError("call reset first")
        return self._goal.copy()

    def latent_of(self, grid) -> np.ndarray:
        """The CAE latent of a [32, 32] 0/1 grid (cached per grid)."""
        g = np.asarray(grid, dtype=np.uint8)
        key = g.tobytes()
        z = self._latents.get(key)
        if z is None:
            if self._encoder is None:
                self._encoder = Encoder.shipped()
            z = self._encoder.encode(g)
            if len(self._latents) >= _LATENT_CACHE_MAX:
                self._latents.clear()
            self._latents[key] = z
        return z

    # -- gymnasium API ----------------------------------------------------------------------
    def _obs(self, pos) -> dict:
        return {
            "observation": self._ws_obs.copy(),
            "achieved_goal": scale(pos),
            "desired_goal": scale(self._goal),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            seed = _check_seed(seed)
        super().reset(seed=seed)
        episode = (options or {}).get("episode")
        if episode is not None:
            if not isinstance(episode, dict) or not {"grid", "start", "goal"} <= set(episode):
                raise ValueError('options["episode"] must be a dict with "grid", "start" and "goal"')
            grid = _grid_array(episode["grid"])
            start = _point(episode["start"], "start")
            goal = _point(episode["goal"], "goal")
            out = self._world.reset_to(grid.tobytes(), start, goal)
        else:
            out = self._world.reset(seed)
        start, goal, grid_bytes, index, ws_seed, sl_box, sl_physical, policy_seed = out
        self._grid_bytes = bytes(grid_bytes)
        self._grid = np.frombuffer(self._grid_bytes, dtype=np.uint8).reshape(GRID, GRID)
        self._goal = np.asarray(goal, dtype=np.float64)
        if self.workspace == "latent":
            self._ws_obs = self.latent_of(self._grid)
        else:
            self._ws_obs = self._grid.astype(np.float32)
        self._done = False
        info = {
            "level": self.level,
            "start": tuple(start),
            "goal": tuple(goal),
            "workspace_index": index,
            "workspace_seed": ws_seed,
            "sl_box": bool(sl_box),
            "sl_physical": bool(sl_physical),
        }
        if policy_seed is not None:
            info["policy_seed"] = policy_seed
        return self._obs(start), info

    def step(self, action):
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise TypeError(f"action must be 2 numbers, got {action!r}") from e
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        if self._grid is None:
            raise RuntimeError("call reset before step")
        x, y, reward, terminal, truncated, outcome, t, ux, uy = self._world.step(float(a[0]), float(a[1]))
        self._done = terminal or truncated
        info = {
            "outcome": outcome,
            "collision": outcome in ("collision", "wall"),
            "wall": outcome == "wall",
            "is_success": outcome == "goal",
            "t": t,
            "position": (x, y),
            "step": (ux, uy),
        }
        return self._obs((x, y)), float(reward), bool(terminal), bool(truncated), info

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The world's reward for reaching `achieved_goal` when the goal is `desired_goal`
        (scaled positions, [..., 2]): +8 within 1 cell, else -7 where `info` says the step
        collided, else -0.06. float32 array of the leading shape (a float for one pair)."""
        ag = np.asarray(achieved_goal, dtype=np.float64)
        dg = np.asarray(desired_goal, dtype=np.float64)
        if ag.shape[-1:] != (2,) or dg.shape[-1:] != (2,):
            raise ValueError(f"goals must have a last axis of 2, got {ag.shape} and {dg.shape}")
        d = unscale(ag) - unscale(dg)
        reached = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) <= RADIUS * RADIUS
        collided = _collisions(info, reached.shape)
        r = np.where(reached, REWARD_GOAL, np.where(collided, REWARD_COLLISION, REWARD_STEP)).astype(np.float32)
        return r if r.ndim else float(r)

    def render(self):
        if self.render_mode != "ansi":
            return None
        if self._grid is None:
            return ""
        rows = [["#" if v else "." for v in row] for row in self._grid]
        for (px, py), ch in ((self._goal, "G"), (self._world.position, "R")):
            cx, cy = int(np.floor(px + 0.5)), int(np.floor(py + 0.5))
            if 0 <= cx < GRID and 0 <= cy < GRID:
                rows[cy][cx] = ch
        return "\n".join("".join(r) for r in rows) + "\n"


def _grid_array(grid) -> np.ndarray:
    if isinstance(grid, (list, tuple)) and grid and isinstance(grid[0], str):
        g = np.array([[c == "1" for c in row] for row in grid], dtype=np.uint8)
    else:
        g = np.asarray(grid)
    if g.shape != (GRID, GRID):
        raise ValueError(f"grid must be 32x32, got shape {g.shape}")
    if not np.isin(g, (0, 1)).all():
        raise ValueError("grid cells must be 0 or 1")
    return g.astype(np.uint8)


def _point(p, what) -> tuple[float, float]:
    a = np.asarray(p, dtype=np.float64)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be 2 finite numbers, got {p!r}")
    return float(a[0]), float(a[1])


def make_eval_env(level: str, **kwargs) -> PointRobotEnv:
    """The evaluator's test episodes of `level`, in its order: `hwr evaluate` / the evaluator
    role's (held-out bases of buffer seed 0, 100 of them, evaluation seed 12345, easy's goal cap;
    unit steps). Its first 1000 resets are the 1000 episodes of a final evaluation."""
    kw = dict(seed=EVAL_SEED, test_rules=True, held_out=True, buffer_seed=EVAL_BUFFER_SEED, workspaces=EVAL_WORKSPACES)
    kw.update(kwargs)
    return PointRobotEnv(level, **kw)
