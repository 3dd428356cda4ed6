"""The stable-baselines3 peer of `hwr bench learner` and `hwr bench system`.

SB3's DDPG with the networks, batch and update rule of the report's learner (400-300 ReLU nets,
batch 256, obs 20, action 2, one gradient step per environment step), measured on this machine:

  learner  updates/s of `DDPG.train` on a filled replay buffer (no environment), median of rounds;
  system   updates/s of `DDPG.learn` end to end on a cheap 20-dimensional environment (a point
           moving toward a goal, 18 constant latent numbers), one update per step, counted only
           after `learning_starts` (the warm-up), for a fixed time.

`hwr` runs this file with a Python that has stable-baselines3 (see `hwr bench system --help`):
`python3 - --mode learner ... < sb3_peer.py`. It prints exactly one JSON object on stdout:
{"available": true, "updates_per_s": ...} or {"available": false, "reason": "..."} (exit 0 in
both cases; a crash exits non-zero).
"""

import argparse
import json
import sys
import time


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--mode", choices=["learner", "system"], required=True)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--threads", type=int, default=0, help="torch threads; 0 = torch's default")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--hidden", default="400,300")
    p.add_argument("--obs-dim", type=int, default=20)
    p.add_argument("--act-dim", type=int, default=2)
    p.add_argument("--learning-starts", type=int, default=2000)
    p.add_argument("--rounds", type=int, default=7)
    a = p.parse_args()
    try:
        import numpy as np
        import torch
        import gymnasium as gym
        import stable_baselines3
        from stable_baselines3 import DDPG
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.logger import configure
        from stable_baselines3.common.noise import NormalActionNoise
    except Exception as e:  # any import failure means "no peer here"
        print(json.dumps({"available": False, "reason": f"{type(e).__name__}: {e}"}))
        return 0
    if a.threads > 0:
        torch.set_num_threads(a.threads)
    hidden = [int(h) for h in a.hidden.split(",") if h]

    class Point(gym.Env):
        """A point in [-1, 1]^2 moving toward a goal; 16 constant numbers stand in for the
        CAE latent. Reward -0.06 per step, 8 at the goal, episodes of at most 50 steps."""

        def __init__(self):
            self.observation_space = gym.spaces.Box(-2.0, 2.0, (a.obs_dim,), np.float32)
            self.action_space = gym.spaces.Box(-1.0, 1.0, (a.act_dim,), np.float32)
            self.rng = np.random.default_rng(0)
            self.latent = self.rng.uniform(-1, 1, a.obs_dim - 4).astype(np.float32)

        def obs(self):
            return np.concatenate([self.pos, self.goal, self.latent]).astype(np.float32)

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            self.pos = self.rng.uniform(-1, 1, 2)
            self.goal = self.rng.uniform(-1, 1, 2)
            self.t = 0
            return self.obs(), {}

        def step(self, action):
            act = np.asarray(action, dtype=np.float64)[:2]
            act = act / max(np.linalg.norm(act), 1e-6)
            self.pos = np.clip(self.pos + 0.1 * act, -1, 1)
            self.t += 1
            reached = np.linalg.norm(self.pos - self.goal) < 0.1
            reward = 8.0 if reached else -0.06
            return self.obs(), reward, bool(reached), self.t >= 50, {}

    env = Point()
    model = DDPG(
        "MlpPolicy",
        env,
        learning_rate=1e-5,
        buffer_size=1_000_000 if a.mode == "system" else 20_000,
        learning_starts=a.learning_starts,
        batch_size=a.batch,
        tau=0.004,
        gamma=0.99,
        train_freq=(1, "step"),
        gradient_steps=1,
        action_noise=NormalActionNoise(np.zeros(a.act_dim), 0.1 * np.ones(a.act_dim)),
        policy_kwargs=dict(net_arch=hidden),
        device="cpu",
        verbose=0,
        seed=0,
    )
    out = {
        "available": True,
        "mode": a.mode,
        "sb3_version": stable_baselines3.__version__,
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "batch": a.batch,
        "hidden": hidden,
    }
    if a.mode == "learner":
        model.set_logger(configure(None, [""]))
        rng = np.random.default_rng(1)
        for _ in range(10_000):
            o = rng.uniform(-1, 1, a.obs_dim).astype(np.float32)
            o2 = rng.uniform(-1, 1, a.obs_dim).astype(np.float32)
            act = rng.uniform(-1, 1, a.act_dim).astype(np.float32)
            model.replay_buffer.add(
                o[None], o2[None], act[None], np.array([-0.06]), np.array([False]), [{}]
            )
        model.train(gradient_steps=50, batch_size=a.batch)
        per_round = max(20, int(a.seconds / max(a.rounds, 1) * 100))
        rates = []
        for _ in range(a.rounds):
            t0 = time.perf_counter()
            model.train(gradient_steps=per_round, batch_size=a.batch)
            rates.append(per_round / (time.perf_counter() - t0))
        rates.sort()
        out.update(
            updates_per_s=rates[len(rates) // 2],
            updates_per_s_min=rates[0],
            updates_per_s_max=rates[-1],
            rounds=a.rounds,
            updates_per_round=per_round,
        )
    else:

        class Window(BaseCallback):
            """Counts updates and steps over `seconds` after the warm-up, then stops learn()."""

            def __init__(self):
                super().__init__()
                self.start = None

            def _on_step(self):
                if self.start is None:
                    if self.model.num_timesteps > a.learning_starts:
                        self.start = (time.perf_counter(), self.model._n_updates, self.num_timesteps)
                    return True
                t0, u0, s0 = self.start
                dt = time.perf_counter() - t0
                if dt < a.seconds:
                    return True
                self.result = (dt, self.model._n_updates - u0, self.num_timesteps - s0)
                return False

        cb = Window()
        model.learn(total_timesteps=10**9, callback=cb)
        dt, updates, steps = cb.result
        out.update(
            updates_per_s=updates / dt,
            env_steps_per_s=steps / dt,
            seconds=dt,
            learning_starts=a.learning_starts,
        )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
