"""Tests of hwr-gym against the Rust world: recorded episodes (tests/fixtures, made by the `hwr`
commands and tools/record-fixtures; `tests/fixtures/regenerate` has the exact commands), the
CAE latents of `model::Cae::encode`, Gymnasium's checker, and bad input."""

import json
import pathlib
import struct

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hwr_gym
from hwr_gym import PointRobotEnv, make_eval_env, scale
from hwr_gym.cae import Encoder

FIXTURES = pathlib.Path(__file__).parent / "fixtures"
ROOT = pathlib.Path(__file__).resolve().parents[3]


def lines(name):
    with open(FIXTURES / name) as f:
        return [json.loads(line) for line in f if line.strip()]


def grid_of(ep):
    return np.array([[c == "1" for c in row] for row in ep["grid"]], dtype=np.uint8)


def replay(env, ep, *, check_reset=True, obs=None, info=None):
    """Resets `env` (unless `obs`, `info` are given), checks the episode's start, goal, grid
    and workspace seed, then steps the recorded actions and checks every position, reward and
    ending against the recording, bit for bit."""
    if obs is None:
        obs, info = env.reset()
    assert info["start"] == tuple(ep["start"])
    assert info["goal"] == tuple(ep["goal"])
    assert info["workspace_seed"] == ep["seed"]
    assert (env.grid == grid_of(ep)).all()
    np.testing.assert_array_equal(obs["achieved_goal"], scale(ep["start"]))
    np.testing.assert_array_equal(obs["desired_goal"], scale(ep["goal"]))
    n = len(ep["actions"])
    for i, a in enumerate(ep["actions"]):
        obs, r, term, trunc, inf = env.step(np.asarray(a))
        assert inf["position"] == tuple(ep["positions"][i + 1]), f"step {i + 1}"
        assert inf["step"] == tuple(a), f"step {i + 1}"
        assert np.float32(r) == np.float32(ep["rewards"][i]), f"step {i + 1}"
        np.testing.assert_array_equal(obs["achieved_goal"], scale(ep["positions"][i + 1]))
        # compute_reward on the real transition gives the world's reward.
        assert env.compute_reward(obs["achieved_goal"], obs["desired_goal"], inf) == np.float32(r)
        last = i + 1 == n
        if not last:
            assert inf["outcome"] is None and not term and not trunc, f"step {i + 1}"
        else:
            assert inf["outcome"] == ep["outcome"]
            assert term == (ep["outcome"] != "timeout")
            assert trunc == (ep["outcome"] == "timeout")
            assert inf["is_success"] == (ep["outcome"] == "goal")
            assert inf["collision"] == (ep["outcome"] in ("collision", "wall"))
    return obs


TRAINING = [
    ("episodes-medium-random-seed5.jsonl", "medium", 5, 100),
    ("episodes-train-random-seed1.jsonl", "train", 1, 100),
    ("episodes-easy-straight-seed2.jsonl", "easy", 2, 100),
    ("episodes-hard-random-seed3.jsonl", "hard", 3, 100),
    ("episodes-empty-random-seed4.jsonl", "empty", 4, 100),
    ("episodes-medium-straight-seed6-ws7.jsonl", "medium", 6, 7),
]
TEST_RULES = [
    ("test-episodes-easy-random-seed7.jsonl", "easy", 7),
    ("test-episodes-medium-straight-seed8.jsonl", "medium", 8),
    ("test-episodes-hard-random-seed9.jsonl", "hard", 9),
]


@pytest.mark.parametrize("name,level,seed,ws", TRAINING)
def test_training_episodes_match_hwr_episodes(name, level, seed, ws):
    env = PointRobotEnv(level, seed, workspaces=ws)
    eps = lines(name)
    outcomes = set()
    for ep in eps:
        replay(env, ep)
        outcomes.add(ep["outcome"])
    if level == "medium" and ws == 100:
        assert {"goal", "collision"} <= outcomes, outcomes


@pytest.mark.parametrize("name,level,seed", TEST_RULES)
def test_test_rule_episodes_match_hwr_episodes_test(name, level, seed):
    env = PointRobotEnv(level, seed, test_rules=True)
    for ep in lines(name):
        replay(env, ep)


def test_all_four_outcomes_are_covered():
    seen = set()
    for name, *_ in TRAINING:
        seen |= {ep["outcome"] for ep in lines(name)}
    assert seen == {"goal", "collision", "wall", "timeout"}, seen


@pytest.mark.parametrize("level", ["easy", "medium", "hard"])
def test_evaluator_episodes_and_sl_splits_match_hwr_evaluate(level):
    env = make_eval_env(level)
    for ep in lines(f"evaluator-{level}.jsonl"):
        obs, info = env.reset()
        assert info["sl_box"] == ep["sl_box"]
        assert info["sl_physical"] == ep["sl_physical"]
        assert hwr_gym.sl_box(env.grid.tobytes(), info["start"], info["goal"]) == ep["sl_box"]
        replay(env, ep, obs=obs, info=info)


def read_policy(path):
    data = open(path, "rb").read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    header.pop("__metadata__")
    body = data[8 + n :]
    out = {}
    for k, t in header.items():
        a, b = t["data_offsets"]
        out[k] = np.frombuffer(body[a:b], dtype=np.float32).reshape(t["shape"]).astype(np.float64)
    return out


@pytest.mark.parametrize("level", ["easy", "medium", "hard"])
def test_a_trained_policy_on_our_observations_flies_the_evaluators_episodes(level):
    """The evaluator's recorded actions are a trained policy's on the Rust observation
    [position, goal, latent]. The same network (numpy) on this package's observation (its numpy
    latent) gives the same directions, step after step: the observation is the Rust one."""
    policy = ROOT / "results/quick/her-future-seed0/policy.safetensors"
    if not policy.exists():
        pytest.skip(f"{policy} is missing")
    w = read_policy(policy)

    def act(x):
        for i in range(2):
            x = np.maximum(x @ w[f"actor.l{i}.weight"] + w[f"actor.l{i}.bias"], 0.0)
        a = np.tanh(x @ w["actor.l2.weight"] + w["actor.l2.bias"])
        return a / np.linalg.norm(a)

    env = make_eval_env(level)
    worst = 0.0
    for ep in lines(f"evaluator-{level}.jsonl"):
        obs, _ = env.reset()
        for a in ep["actions"]:
            mine = act(hwr_gym.flat_observation(obs).astype(np.float64))
            worst = max(worst, float(np.abs(mine - np.asarray(a)).max()))
            obs, *_ = env.step(np.asarray(a))
    assert worst < 1e-4, worst


def test_latents_match_rust():
    doc = json.loads((FIXTURES / "latents.json").read_text())
    enc = Encoder.shipped()
    grids = np.stack([grid_of(e) for e in doc["entries"]])
    want = np.array([e["latent"] for e in doc["entries"]], dtype=np.float32)
    got = enc.encode(grids)
    assert got.dtype == np.float32 and got.shape == want.shape
    err = np.abs(got.astype(np.float64) - want).max()
    assert err < 1e-5, err
    # One grid at a time gives the same, and the file in the checkout is the built-in one.
    np.testing.assert_array_equal(enc.encode(grids[3]), got[3])
    shipped = ROOT / "assets/cae.safetensors"
    if shipped.exists():
        np.testing.assert_array_equal(Encoder.from_file(shipped).encode(grids), got)
    # The env's observation is that latent: workspace 0 of the seed-0 medium buffer.
    env = PointRobotEnv("medium", 0)
    name = "medium buffer seed 0, workspace 0"
    entry = next(e for e in doc["entries"] if e["name"] == name)
    for _ in range(3000):
        obs, info = env.reset()
        if info["workspace_index"] == 0:
            assert np.abs(obs["observation"] - np.float32(entry["latent"])).max() < 1e-5
            break
    else:
        pytest.fail("workspace 0 not drawn in 3000 episodes")


@pytest.mark.parametrize("name,level,seed", [("raw-steps-medium-seed3.jsonl", "medium", 3), ("raw-steps-train-seed4.jsonl", "train", 4)])
def test_raw_steps_match_rust(name, level, seed):
    eps = lines(name)
    assert all(ep.get("raw_steps") for ep in eps)
    env = PointRobotEnv(level, seed, raw_steps=True)
    assert env.raw_steps
    clipped = 0
    for ep in eps:
        obs, info = env.reset()
        for i, a in enumerate(ep["actions"]):
            # Feed a larger action where the recorded one was clipped: the world clips it again.
            big = [2.0 * v if abs(v) == 1.0 else v for v in a]
            clipped += big != a
            obs, r, term, trunc, inf = env.step(np.asarray(big))
            assert inf["position"] == tuple(ep["positions"][i + 1])
            assert np.float32(r) == np.float32(ep["rewards"][i])
        assert inf["outcome"] == ep["outcome"]
    assert clipped > 0


def test_python_flown_episodes_validate_in_rust():
    """Episodes flown through the package, written as episode JSONL, replay exactly in the Rust
    world (`Episode::validate`), with unit and raw steps, training and test rules."""
    rng = np.random.default_rng(0)
    for kw in [dict(level="medium"), dict(level="hard", test_rules=True), dict(level="easy", raw_steps=True)]:
        env = PointRobotEnv(seed=11, **kw)
        for _ in range(20):
            obs, info = env.reset()
            ep = dict(level=kw["level"], seed=info["workspace_seed"], grid=["".join(map(str, r)) for r in env.grid],
                      start=list(info["start"]), goal=list(info["goal"]), positions=[list(info["start"])],
                      actions=[], rewards=[])
            while True:
                obs, r, term, trunc, inf = env.step(rng.uniform(-1, 1, 2))
                ep["positions"].append(list(inf["position"]))
                ep["actions"].append(list(inf["step"]))
                ep["rewards"].append(r)
                if term or trunc:
                    break
            ep["outcome"] = inf["outcome"]
            if env.raw_steps:
                ep["raw_steps"] = True
            hwr_gym.validate_episode(json.dumps(ep))
            bad = dict(ep, rewards=ep["rewards"][:-1] + [1.0])
            with pytest.raises(ValueError, match="reward"):
                hwr_gym.validate_episode(json.dumps(bad))


@pytest.mark.parametrize(
    "kw",
    [
        dict(),
        dict(workspace="grid"),
        dict(level="hard", test_rules=True),
        dict(level="easy", test_rules=True, held_out=True, buffer_seed=0),
        dict(level="train", raw_steps=True),
        dict(level="empty"),
    ],
)
def test_gymnasium_check_env(kw):
    env = PointRobotEnv(**kw)
    check_env(env, skip_render_check=True)
    env = gym.make(hwr_gym.ENV_ID, **kw)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)


def test_make_via_module_prefix_and_render():
    env = gym.make("hwr_gym:hwr/PointRobot-v0", level="easy", seed=1, render_mode="ansi")
    env.reset()
    text = env.render()
    assert text.count("\n") == 32 and "R" in text and "G" in text


def test_reset_seed_restarts_the_stream():
    a = PointRobotEnv("medium", 5)
    first = [a.reset()[1]["start"] for _ in range(3)]
    b = PointRobotEnv("medium", 0)
    b.reset()
    assert [b.reset(seed=5)[1]["start"]] + [b.reset()[1]["start"] for _ in range(2)] == first
    # hwr episodes consumes one number per episode for its random policy: reported.
    assert "policy_seed" in a.reset()[1]
    # A fixed buffer_seed keeps the workspaces across reseeding.
    c = PointRobotEnv("medium", 1, buffer_seed=5)
    seeds = {c.reset(seed=s)[1]["workspace_seed"] for s in range(30)}
    d = PointRobotEnv("medium", 5)
    pool = {d.reset()[1]["workspace_seed"] for _ in range(2000)}
    assert seeds <= pool


def test_eval_env_is_the_evaluators():
    env = make_eval_env("easy")
    assert env.test_rules and env.unwrapped._world.held_out and env.unwrapped._world.goal_cap == 15.0
    env.reset()
    assert not env.raw_steps


def test_compute_reward_is_vectorised_and_relabels():
    env = PointRobotEnv("empty", 0)
    p = np.array([[10.0, 10.0], [10.0, 10.0], [20.0, 20.0], [3.0, 4.0]])
    g = np.array([[10.5, 10.5], [11.0, 10.0], [25.0, 25.0], [3.0, 5.0 + 1e-4]])
    ag, dg = np.stack([scale(x) for x in p]), np.stack([scale(x) for x in g])
    infos = np.array([{"collision": c} for c in [False, True, True, False]], dtype=object)
    r = env.compute_reward(ag, dg, infos)
    assert r.dtype == np.float32 and r.shape == (4,)
    # Reached beats a collision (the world checks the goal first); a collision not at the goal
    # costs -7; the radius is 1 cell (at float32's resolution of the scaled goals, ~1e-6 cells).
    np.testing.assert_array_equal(r, np.float32([8, 8, -7, -0.06]))
    # Leading axes and no infos.
    r2 = env.compute_reward(ag.reshape(2, 2, 2), dg.reshape(2, 2, 2), None)
    assert r2.shape == (2, 2)
    np.testing.assert_array_equal(r2.ravel(), np.float32([8, 8, -0.06, -0.06]))
    # A list of dicts as SB3 passes them, and a single pair.
    assert env.compute_reward(ag[2], dg[2], {"collision": True}) == np.float32(-7)
    assert env.compute_reward(ag[:2], dg[:2], [{}, {}]).tolist() == [8.0, 8.0]
    with pytest.raises(ValueError):
        env.compute_reward(ag, dg, [{}])


def test_bad_input_raises_clear_errors():
    with pytest.raises(ValueError, match="unknown level 'Medium'; valid levels: empty, train, medium, easy, hard"):
        PointRobotEnv("Medium")
    with pytest.raises(TypeError, match="level must be a str"):
        PointRobotEnv(3)
    for bad in (1.5, "0", None, True):
        with pytest.raises(TypeError, match="seed must be an int"):
            PointRobotEnv("medium", bad)
    for bad in (-1, 2**64):
        with pytest.raises(ValueError, match="seed must be in"):
            PointRobotEnv("medium", bad)
    with pytest.raises(ValueError, match="workspace must be"):
        PointRobotEnv(workspace="image")
    with pytest.raises(ValueError, match="workspaces must be"):
        PointRobotEnv(workspaces=0)
    with pytest.raises(ValueError, match="held_out"):
        PointRobotEnv(held_out=True)
    with pytest.raises(ValueError, match="unknown level"):
        gym.make(hwr_gym.ENV_ID, level="nightmare")
    env = PointRobotEnv("medium", 0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step([1.0, 0.0])
    with pytest.raises(TypeError, match="seed must be an int"):
        env.reset(seed=2.0)
    with pytest.raises(ValueError, match="seed must be in"):
        env.reset(seed=-3)
    env.reset()
    for bad in ([1.0], [1.0, 0.0, 0.0], [[1.0, 0.0]], 1.0):
        with pytest.raises(ValueError, match=r"shape \(2,\)"):
            env.step(bad)
    with pytest.raises(TypeError, match="2 numbers"):
        env.step(["a", "b"])
    for bad in ([np.nan, 0.0], [0.0, np.inf]):
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)
    with pytest.raises(ValueError, match="norm below 1e-6"):
        env.step([0.0, 0.0])
    # None of these moved the robot or counted as a step.
    assert env.unwrapped._world.steps == 0
    while True:
        *_, term, trunc, _ = env.step([1.0, 0.3])
        if term or trunc:
            break
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step([1.0, 0.0])
    # Explicit episodes: checked by the Rust world.
    grid = np.zeros((32, 32), dtype=np.uint8)
    grid[10, 10] = 1
    with pytest.raises(ValueError, match="in collision"):
        env.reset(options={"episode": {"grid": grid, "start": [10.5, 10.0], "goal": [20, 20]}})
    with pytest.raises(ValueError, match="already reached"):
        env.reset(options={"episode": {"grid": grid, "start": [20, 20], "goal": [20.5, 20.5]}})
    with pytest.raises(ValueError, match="32x32"):
        env.reset(options={"episode": {"grid": grid[:5], "start": [20, 20], "goal": [5, 5]}})
    with pytest.raises(ValueError, match="must be a dict"):
        env.reset(options={"episode": {"grid": grid}})
    obs, info = env.reset(options={"episode": {"grid": grid, "start": [20, 20], "goal": [25, 20]}})
    assert info["sl_box"] and info["sl_physical"] and info["workspace_index"] is None
    for _ in range(4):
        *_, term, _, inf = env.step([1, 0])
    assert term and inf["is_success"]


def test_grid_observation_is_the_episodes_grid():
    env = PointRobotEnv("hard", 3, workspace="grid")
    for ep in lines("episodes-hard-random-seed3.jsonl")[:5]:
        obs, info = env.reset()
        assert obs["observation"].dtype == np.float32 and obs["observation"].shape == (32, 32)
        np.testing.assert_array_equal(obs["observation"], grid_of(ep))
        obs = replay(env, ep, obs=obs, info=info)
        np.testing.assert_array_equal(obs["observation"], grid_of(ep))
