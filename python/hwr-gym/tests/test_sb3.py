"""stable-baselines3's HerReplayBuffer on the environment, unchanged (skipped where SB3 is not
installed: scripts/test-gym's venv has no SB3). In scripts/sb3-her's venv:

    ~/.cache/hwr/sb3-venv/bin/pip install pytest==9.2.0
    cd python/hwr-gym/tests && ~/.cache/hwr/sb3-venv/bin/python -m pytest -q test_sb3.py
"""

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")

from hwr_gym import PointRobotEnv, unscale  # noqa: E402


def test_her_relabels_with_the_worlds_rewards():
    from stable_baselines3 import DDPG, HerReplayBuffer

    model = DDPG(
        "MultiInputPolicy",
        PointRobotEnv("medium", 0),
        learning_starts=1000,  # no gradient step: only the buffer is tested
        buffer_size=5000,
        batch_size=32,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future", copy_info_dict=True),
        policy_kwargs=dict(net_arch=[8, 8]),
        seed=0,
        device="cpu",
    )
    model.learn(500)
    rb = model.replay_buffer
    # Transitions of finished episodes (the one under way has no length yet).
    done_ep = rb.ep_length[: rb.pos, 0] > 0
    infos = rb.infos[: rb.pos, 0]
    collided = np.array([bool(i.get("collision")) for i in infos]) & done_ep
    assert collided.sum() > 5, "random warm-up actions collide"
    # Relabel the collision steps: each gets the world's reward for its new goal, +8 where the
    # position reaches it (goal first), else -7, never the step cost.
    idx = np.flatnonzero(collided)
    s = rb._get_virtual_samples(idx, np.zeros_like(idx))
    r = s.rewards.numpy().ravel()
    d = unscale(s.next_observations["achieved_goal"].numpy()) - unscale(s.observations["desired_goal"].numpy())
    reached = (d * d).sum(-1) <= 1.0
    np.testing.assert_array_equal(r, np.where(reached, 8.0, -7.0).astype(np.float32))
    assert (s.dones.numpy().ravel() == 1).all(), "collisions are terminal"
    # Other steps: +8 or -0.06 by the distance alone.
    idx = np.flatnonzero(~collided & done_ep)[:500]
    s = rb._get_virtual_samples(idx, np.zeros_like(idx))
    d = unscale(s.next_observations["achieved_goal"].numpy()) - unscale(s.observations["desired_goal"].numpy())
    reached = (d * d).sum(-1) <= 1.0
    np.testing.assert_array_equal(s.rewards.numpy().ravel(), np.where(reached, 8.0, -0.06).astype(np.float32))
    assert reached.any() and (~reached).any()
