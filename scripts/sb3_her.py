"""stable-baselines3's DDPG + HerReplayBuffer on our world (hwr-gym), at our quick settings, then
our evaluator's test episodes. Run it through `scripts/sb3-her` (which makes the virtualenv):

    scripts/sb3-her --seed 0                      # the real run: 200k updates, 1000 episodes/level
    scripts/sb3-her --seed 0 --updates 2000 --episodes 50 --out /tmp/sb3-tiny   # a smoke test

Writes OUT/seed<N>.json (default OUT = results/sb3-her): success per level (easy, medium, hard)
split by both straight-line tests as our `LevelResult` is (results/quick/*/summary.json,
`evaluation.levels`), the versions, wall times, updates and environment steps, and every
setting. Checkpoints (model + replay buffer + progress) go to OUT/seed<N>.ckpt/ every
--checkpoint-every environment steps, at an episode boundary; running the same command again
resumes from the newest one (a finished run only re-evaluates if its JSON is missing).

Settings: ours (configs/medium-ct-short.toml with campaigns/quick.toml, as
results/quick/her-future-seed0/config.toml has them), as far as SB3 exposes them:
  networks 64-64 ReLU (actor and critic), actor lr 5e-5, critic lr 5e-4 (SB3 has one learning
  rate; `_update_learning_rate` is overridden to keep the two), gamma 0.95, tau 0.004, batch 256,
  replay 200 000 transitions, warm-up 2000 steps, Gaussian exploration N(0, 0.1) per action
  component, AdamW with decoupled weight decay 1e-3 (ours: `weight_decay_mode = "decoupled"`),
  train level medium (the seed-0 training buffer of 100 workspaces, `world.buffer_seed = 0`),
  unit steps, 200 000 updates; HER: goal_selection_strategy "future", n_sampled_goal 4.
  Evaluation: the deterministic policy on the evaluator's 1000 test episodes per level
  (`hwr_gym.make_eval_env`: held-out bases of buffer seed 0, evaluation seed 12345, easy's goal
  cap), an action shorter than 1e-6 replaced by [1, 0] as our evaluator does.

Where SB3 and our system differ (what this comparison does NOT hold equal):
- One process, strictly alternating: one environment step, then one gradient step (train_freq 1,
  gradient_steps 1), so updates = environment steps - warm-up. Ours is distributed: 2 actor
  processes with 8 environments each stream transitions to a replay server whose rate limiter
  (256 samples per insert, batch 256) holds about one update per inserted transition, hindsight
  copies included; over the quick runs that came to ~1 update per real environment step too
  (her-future seed 0: 203 172 env steps for 200 000 updates), but actors act with weights up to
  `publish_every` = 100 updates old.
- HER: SB3 relabels at sampling time: 80% of each batch (n_sampled_goal 4) gets a goal drawn from
  the same episode's later achieved goals; the stored transitions are the real ones only, so its
  200k replay holds 200k real steps. Our `her-future` is our implementation of the same idea at
  insertion time: 4 relabeled copies per transition stored beside the real one (goal from the
  positions after it, its own next one included; draws the state already reaches are dropped,
  so her-future seed 0 inserted 3.4 copies per real step), so our 200k replay holds ~45k real
  steps and their copies. Both relabel only the goal, in the workspace as flown (the latent unchanged).
  Rewards of relabeled goals follow the world's rules in both (+8 reached, checked first; else
  -7 on the step that collided, from `info["collision"]`; else -0.06), but SB3 keeps the
  original episode's done flag: a relabeled goal reached mid-episode is not terminal, and a draw
  whose goal the state already reaches is kept; ours makes the first terminal and drops the
  second.
- Actions: our actor's output is normalised to unit length inside the network (the critic sees
  unit actions), and the replay stores the unit step taken. SB3's actor ends in tanh (a point
  of the box [-1, 1]^2), exploration noise is added and the sum clipped to the box, and that is
  stored; the world then makes it a unit step. Warm-up actions: SB3 samples the box uniformly
  (our default warm-up draws uniform directions).
- Critic loss: SB3's DDPG uses the squared error without gradient clipping; ours a Huber loss
  (delta 1) and gradient-norm clipping at 1.0. Initialisation: SB3's (PyTorch defaults); ours
  scales the output layers to 3e-3.
- Observation: SB3 feeds [achieved_goal, desired_goal, latent] = our 20 numbers
  [position, goal, latent] (same values, float32), through its CombinedExtractor.
- Resuming: a resumed run continues from the checkpoint's model, replay buffer, step counts and
  episode stream position, but not bit for bit (random states are not all saved);
  `train_wall_s` sums the training time up to each checkpoint (the time a stopped session spent
  after its last checkpoint is not counted, and its steps are done again).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

QUICK = dict(
    hidden=[64, 64],
    actor_lr=5e-5,
    critic_lr=5e-4,
    gamma=0.95,
    tau=0.004,
    batch_size=256,
    buffer_size=200_000,
    learning_starts=2000,
    sigma=0.1,
    weight_decay=1e-3,
    updates=200_000,
    train_level="medium",
    buffer_seed=0,
    workspaces=100,
    n_sampled_goal=4,
    goal_selection_strategy="future",
    train_freq=1,
    gradient_steps=1,
)


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, required=True, help="the run's seed (SB3's and the training episode stream's)")
    p.add_argument("--updates", type=int, default=QUICK["updates"], help="gradient steps (default: our quick budget, 200000)")
    p.add_argument("--episodes", type=int, default=1000, help="test episodes per level (default 1000, the evaluator's)")
    p.add_argument("--out", default=None, help="output folder (default: results/sb3-her of the checkout)")
    p.add_argument("--checkpoint-every", type=int, default=20_000, help="environment steps between checkpoints")
    p.add_argument("--threads", type=int, default=1, help="torch threads (ours: learner.threads = 1)")
    p.add_argument("--log-every", type=int, default=5000, help="environment steps between progress lines")
    a = p.parse_args()
    if a.seed < 0 or a.updates < 1 or a.episodes < 1 or a.checkpoint_every < 1:
        p.error("--seed must be >= 0 and --updates, --episodes, --checkpoint-every >= 1")
    return a


def git_commit(root: pathlib.Path) -> str | None:
    try:
        return subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except Exception:
        return None


def main():
    a = parse()
    import gymnasium as gym
    import stable_baselines3
    import torch
    from stable_baselines3 import DDPG, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    import hwr_gym

    torch.set_num_threads(a.threads)
    root = pathlib.Path(__file__).resolve().parent.parent
    out = pathlib.Path(a.out) if a.out else root / "results" / "sb3-her"
    out.mkdir(parents=True, exist_ok=True)
    result_path = out / f"seed{a.seed}.json"
    ckpt = out / f"seed{a.seed}.ckpt"
    ckpt.mkdir(exist_ok=True)
    s = dict(QUICK, updates=a.updates)
    total_steps = s["learning_starts"] + s["updates"]

    class Slim(gym.Wrapper):
        """Keeps only what HER's compute_reward and SB3's success log read from each step's
        info (SB3 deep-copies the stored infos of every relabeled sample)."""

        def step(self, action):
            obs, r, term, trunc, info = self.env.step(action)
            return obs, r, term, trunc, {"collision": info["collision"], "is_success": info["is_success"]}

        def compute_reward(self, achieved_goal, desired_goal, info):
            return self.env.unwrapped.compute_reward(achieved_goal, desired_goal, info)

    def make_train_env(skip_episodes: int = 0):
        env = hwr_gym.PointRobotEnv(s["train_level"], a.seed, buffer_seed=s["buffer_seed"], workspaces=s["workspaces"])
        for _ in range(skip_episodes):  # continue the episode stream where the checkpoint left it
            env.reset()
        return Slim(env)

    class TwoRates(DDPG):
        """DDPG with our two learning rates (SB3 gives actor and critic one)."""

        def _update_learning_rate(self, optimizers):
            self.logger.record("train/learning_rate", s["critic_lr"])
            for g in self.actor.optimizer.param_groups:
                g["lr"] = s["actor_lr"]
            for g in self.critic.optimizer.param_groups:
                g["lr"] = s["critic_lr"]

    progress_path = ckpt / "progress.json"
    progress = json.loads(progress_path.read_text()) if progress_path.exists() else {"episodes": 0, "train_wall_s": 0.0, "resumes": 0}
    model_path, buffer_path = ckpt / "model.zip", ckpt / "replay.pkl"
    t_start = time.time()

    if model_path.exists() and buffer_path.exists():
        env = make_train_env(progress["episodes"])
        model = TwoRates.load(model_path, env=env, custom_objects={"learning_rate": s["actor_lr"]})
        model.load_replay_buffer(buffer_path)
        progress["resumes"] += 1
        print(f"sb3-her: resumed from {ckpt} at {model.num_timesteps} steps, {model._n_updates} updates", flush=True)
    else:
        env = make_train_env()
        model = TwoRates(
            "MultiInputPolicy",
            env,
            learning_rate=s["actor_lr"],
            buffer_size=s["buffer_size"],
            learning_starts=s["learning_starts"],
            batch_size=s["batch_size"],
            tau=s["tau"],
            gamma=s["gamma"],
            train_freq=s["train_freq"],
            gradient_steps=s["gradient_steps"],
            action_noise=NormalActionNoise(np.zeros(2), s["sigma"] * np.ones(2)),
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs=dict(
                n_sampled_goal=s["n_sampled_goal"],
                goal_selection_strategy=s["goal_selection_strategy"],
                copy_info_dict=True,  # compute_reward needs each step's info["collision"]
            ),
            policy_kwargs=dict(
                net_arch=dict(pi=s["hidden"], qf=s["hidden"]),
                optimizer_class=torch.optim.AdamW,
                optimizer_kwargs=dict(weight_decay=s["weight_decay"]),
            ),
            seed=a.seed,
            device="cpu",
            verbose=0,
        )

    class Every(BaseCallback):
        def __init__(self):
            super().__init__()
            self.t0 = time.time()
            self.n0 = None
            self.next_ckpt = (model.num_timesteps // a.checkpoint_every + 1) * a.checkpoint_every
            self.next_log = (model.num_timesteps // a.log_every + 1) * a.log_every
            self.wins: list[bool] = []
            self.pending = False

        def _on_step(self) -> bool:
            if self.n0 is None:
                self.n0 = self.num_timesteps - 1
            done = bool(self.locals["dones"][0])
            if done:
                progress["episodes"] += 1
                self.wins.append(bool(self.locals["infos"][0].get("is_success")))
            n = self.num_timesteps
            if n >= self.next_log:
                self.next_log += a.log_every
                rate = (n - self.n0) / max(time.time() - self.t0, 1e-9)
                recent = self.wins[-500:]
                print(
                    f"sb3-her: seed {a.seed} step {n}/{total_steps} updates {self.model._n_updates} "
                    f"episodes {progress['episodes']} train success (last {len(recent)}) "
                    f"{np.mean(recent) if recent else float('nan'):.3f} {rate:.0f} steps/s",
                    flush=True,
                )
            if done and n >= self.next_ckpt:
                self.next_ckpt += a.checkpoint_every
                self.pending = True
            return True

        def _on_rollout_start(self) -> None:
            # SB3 calls on_step before it stores the step's transition: saving there would cut
            # the episode's last transition. Here (train_freq 1: before the next step) the
            # episode is stored whole and the buffer ends at its end.
            if self.pending:
                self.pending = False
                save()

    def save():
        progress["train_wall_s"] += time.time() - save.t
        save.t = time.time()
        model.save(ckpt / "model.tmp.zip")
        model.save_replay_buffer(ckpt / "replay.tmp.pkl")
        os.replace(ckpt / "model.tmp.zip", model_path)
        os.replace(ckpt / "replay.tmp.pkl", buffer_path)
        tmp = ckpt / "progress.tmp.json"
        tmp.write_text(json.dumps(dict(progress, steps=model.num_timesteps, updates=model._n_updates)))
        os.replace(tmp, progress_path)
        print(f"sb3-her: checkpoint at {model.num_timesteps} steps ({ckpt})", flush=True)

    save.t = time.time()
    remaining = total_steps - model.num_timesteps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Every(), reset_num_timesteps=False)
        save()
    train_wall = progress["train_wall_s"]
    print(f"sb3-her: trained: {model.num_timesteps} steps, {model._n_updates} updates, {train_wall:.0f} s", flush=True)

    # The evaluator's test episodes.
    t_eval = time.time()
    levels = [evaluate(model, hwr_gym, level, a.episodes) for level in hwr_gym.EVAL_LEVELS]
    eval_wall = time.time() - t_eval
    doc = {
        "system": "stable-baselines3 DDPG + HerReplayBuffer on hwr-gym (scripts/sb3-her)",
        "seed": a.seed,
        "evaluation": {"final": True, "levels": levels, "episodes_per_level": a.episodes, "test_seed": hwr_gym.EVAL_SEED},
        "table": table(levels),
        "updates": int(model._n_updates),
        "env_steps": int(model.num_timesteps),
        "train_episodes": progress["episodes"],
        "train_wall_s": train_wall,
        "eval_wall_s": eval_wall,
        "wall_s": train_wall + eval_wall,
        "resumes": progress["resumes"],
        "settings": dict(
            s,
            total_timesteps=total_steps,
            replay_buffer="HerReplayBuffer(copy_info_dict=True)",
            optimizer="AdamW (decoupled weight decay)",
            action_noise="NormalActionNoise(0, sigma) per component, then clipped to [-1, 1] (SB3)",
            policy="MultiInputPolicy (CombinedExtractor: achieved_goal, desired_goal, observation = 20 floats)",
            critic_loss="mse (SB3 DDPG)",
            torch_threads=a.threads,
            unit_steps=True,
            workspace="latent (assets/cae.safetensors, numpy)",
            eval="hwr_gym.make_eval_env: held-out bases of buffer seed 0, test seed 12345, deterministic, unit steps",
        ),
        "versions": {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "gymnasium": gym.__version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "git_commit": git_commit(root),
        "differences": "see scripts/sb3_her.py's docstring",
    }
    tmp = result_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, result_path)
    print(doc["table"], end="")
    print(f"sb3-her: wrote {result_path}", flush=True)


def evaluate(model, hwr_gym, level: str, episodes: int) -> dict:
    env = hwr_gym.make_eval_env(level)
    ok = steps = 0
    outcomes: dict[str, int] = {}
    rows = []  # (success, sl_box, sl_physical)
    for _ in range(episodes):
        obs, info = env.reset()
        while True:
            act, _ = model.predict(obs, deterministic=True)
            act = np.asarray(act, dtype=np.float64)
            if act[0] * act[0] + act[1] * act[1] < 1e-12:  # the evaluator's rule
                act = np.array([1.0, 0.0])
            obs, _, term, trunc, inf = env.step(act)
            steps += 1
            if term or trunc:
                break
        win = inf["outcome"] == "goal"
        ok += win
        outcomes[inf["outcome"]] = outcomes.get(inf["outcome"], 0) + 1
        rows.append((win, info["sl_box"], info["sl_physical"]))

    def split(k):
        n = len(rows)
        sl = sum(r[k] for r in rows)
        ok_sl = sum(r[0] and r[k] for r in rows)
        ok_no = sum(r[0] and not r[k] for r in rows)
        return {
            "feasible_episodes": sl,
            "feasible": sl / n,
            "success_sl": ok_sl / sl if sl else None,
            "success_no_sl": ok_no / (n - sl) if n - sl else None,
        }

    return {
        "level": level,
        "episodes": episodes,
        "success": ok / episodes,
        "sl_box": split(1),
        "sl_physical": split(2),
        "mean_length": steps / episodes,
        "outcomes": dict(sorted(outcomes.items())),
        "stale_position": False,
    }


def table(levels) -> str:
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}%"  # noqa: E731
    s = f"{'level':<8} {'episodes':>8} {'total':>8} {'box SL':>8} {'SL':>7} {'no SL':>7} {'phys SL':>8} {'SL':>7} {'no SL':>7} {'steps':>6}\n"
    for l in levels:
        b, p = l["sl_box"], l["sl_physical"]
        s += (
            f"{l['level']:<8} {l['episodes']:>8} {pct(l['success']):>8} {pct(b['feasible']):>8} {pct(b['success_sl']):>7} "
            f"{pct(b['success_no_sl']):>7} {pct(p['feasible']):>8} {pct(p['success_sl']):>7} {pct(p['success_no_sl']):>7} {l['mean_length']:>6.1f}\n"
        )
    return s


if __name__ == "__main__":
    sys.exit(main())
