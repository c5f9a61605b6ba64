"""Record Gymnasium v4 runs as the test oracle for offdyn-envs.

Runs Gymnasium's own Hopper-v4, Walker2d-v4 and HalfCheetah-v4 (PyPI `gymnasium` 1.x with
`mujoco==3.17.0`) on fixed seeds and fixed action sequences and writes what they return to
envs/tests/fixtures/gymnasium_v4.json, which envs/tests/oracle.rs replays:

- `episodes`: per env, several episodes. Each records the state right after
  `env.reset(seed=...)` (qpos, qvel), the actions sent, and per step the observation, reward,
  terminated and truncated. Hopper and Walker2d episodes run until the robot falls
  (terminated), with actions that include values outside the control range (MuJoCo clamps
  them, the control cost does not).
- `long`: one HalfCheetah episode to the 1000-step time limit with actions given by an exact
  formula (so they need not be stored): a[t][i] = float32(((7 t + 3 i) mod 11) / 5 - 1). It records
  every reward, observations every 50 steps, and the step flags.
- `reference`: Gymnasium's reference check: state after reset(seed=0), and the reward of one step
  with every action component 0.5.

Actions are float32, the dtype of Gymnasium's action spaces: the control cost is then
computed in float32 (NumPy 2 promotion rules), which is what the `REFERENCE_REWARD` values assume.

Usage (from the repo root):
  python3 -m venv .venv && .venv/bin/pip install "gymnasium==1.*" mujoco==3.17.0 imageio packaging
  .venv/bin/python scripts/oracle/make_fixtures.py
"""

import json
import os
import sys
import tempfile
import warnings

import gymnasium as gym
import mujoco
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
OUT = os.path.join(ROOT, "envs", "tests", "fixtures", "gymnasium_v4.json")

ENVS = {"hopper": "Hopper-v4", "walker2d": "Walker2d-v4", "halfcheetah": "HalfCheetah-v4"}
REFERENCE_REWARD = {
    "hopper": 1.026081300718969,
    "walker2d": 1.07146848828332,
    "halfcheetah": 0.36456283752209606,
}
MIN_STEPS = 200


def floats(x):
    return [float(v) for v in np.asarray(x, dtype=np.float64).ravel()]


def run_episode(env, seed, actions_fn, max_steps):
    env.reset(seed=seed)
    base = env.unwrapped
    ep = {
        "seed": seed,
        "qpos": floats(base.data.qpos),
        "qvel": floats(base.data.qvel),
        "actions": [],
        "obs": [],
        "rewards": [],
        "terminated": [],
        "truncated": [],
    }
    for t in range(max_steps):
        # float32, the dtype of Gymnasium's action spaces (offdyn's Env rounds to f32 too).
        action = np.asarray(actions_fn(t), dtype=np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        ep["actions"].append(floats(action))
        ep["obs"].append(floats(obs))
        ep["rewards"].append(float(reward))
        ep["terminated"].append(bool(terminated))
        ep["truncated"].append(bool(truncated))
        if terminated or truncated:
            break
    return ep


def episodes_for(name, env):
    nu = env.action_space.shape[0]
    rng = np.random.default_rng({"hopper": 11, "walker2d": 12, "halfcheetah": 13}[name])
    eps = []
    total = 0
    seed = 100
    if name != "halfcheetah":
        # A gentle episode first: small actions, the robot stays up (in contact) for long.
        acts = np.round(rng.normal(0.0, 0.05, size=(150, nu)), 4)
        eps.append(run_episode(env, seed, lambda t, acts=acts: acts[t], 150))
        seed += 1
    while total < MIN_STEPS or len(eps) < 2:
        # Alternate: wide random actions (beyond the control range), and a smoother
        # policy (a random constant plus small noise) that lasts longer before a fall.
        if len(eps) % 2 == 0:
            acts = np.round(rng.uniform(-1.3, 1.3, size=(400, nu)), 4)
        else:
            bias = rng.uniform(-0.6, 0.6, size=nu)
            acts = np.round(bias + rng.normal(0.0, 0.3, size=(400, nu)), 4)
        max_steps = 250 if name == "halfcheetah" else 400
        ep = run_episode(env, seed, lambda t, acts=acts: acts[t], max_steps)
        seed += 1
        if name != "halfcheetah" and not ep["terminated"][-1]:
            continue  # keep only episodes that end in a fall
        eps.append(ep)
        total += len(ep["rewards"])
        if name == "halfcheetah" and total >= MIN_STEPS:
            break
    return eps


def formula_action(t, nu):
    return np.array([((7 * t + 3 * i) % 11) / 5.0 - 1.0 for i in range(nu)], dtype=np.float64)


def long_episode(env):
    nu = env.action_space.shape[0]
    env.reset(seed=5)
    base = env.unwrapped
    out = {"seed": 5, "qpos": floats(base.data.qpos), "qvel": floats(base.data.qvel),
           "rewards": [], "obs_every": 50, "obs": [], "terminated_at": None, "truncated_at": None}
    for t in range(1000):
        obs, reward, terminated, truncated, _ = env.step(formula_action(t, nu).astype(np.float32))
        out["rewards"].append(float(reward))
        if (t + 1) % 50 == 0:
            out["obs"].append(floats(obs))
        if terminated and out["terminated_at"] is None:
            out["terminated_at"] = t
        if truncated and out["truncated_at"] is None:
            out["truncated_at"] = t
        if terminated or truncated:
            break
    return out


def main():
    # MuJoCo appends its warnings (settotalmass is deprecated) to MUJOCO_LOG.TXT in the
    # working directory; keep that out of the repo.
    os.chdir(tempfile.mkdtemp(prefix="offdyn-oracle-"))
    warnings.simplefilter("ignore")
    fixture = {
        "about": "Written by scripts/oracle/make_fixtures.py; do not edit by hand.",
        "gymnasium": gym.__version__,
        "mujoco": mujoco.__version__,
        "episodes": {},
        "reference": {},
        "long": {},
    }
    for name, gym_id in ENVS.items():
        env = gym.make(gym_id)
        fixture["episodes"][name] = episodes_for(name, env)
        env.reset(seed=0)
        base = env.unwrapped
        qpos, qvel = floats(base.data.qpos), floats(base.data.qvel)
        nu = env.action_space.shape[0]
        _, reward, _, _, _ = env.step(np.full(nu, 0.5, dtype=np.float32))
        if reward != REFERENCE_REWARD[name]:
            sys.exit(f"{gym_id}: one-step reward {reward!r} != expected {REFERENCE_REWARD[name]!r}")
        fixture["reference"][name] = {"qpos": qpos, "qvel": qvel, "action": 0.5, "reward": float(reward)}
        n = sum(len(e["rewards"]) for e in fixture["episodes"][name])
        print(f"{gym_id}: {len(fixture['episodes'][name])} episodes, {n} steps")
        env.close()
    env = gym.make("HalfCheetah-v4")
    fixture["long"]["halfcheetah"] = long_episode(env)
    env.close()
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    tmp = OUT + ".partial"
    with open(tmp, "w") as f:
        json.dump(fixture, f, separators=(",", ":"))
        f.write("\n")
    os.replace(tmp, OUT)
    print(f"wrote {OUT} ({os.path.getsize(OUT)} bytes)")


if __name__ == "__main__":
    main()
