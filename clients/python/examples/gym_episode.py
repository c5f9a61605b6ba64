#!/usr/bin/env python3
"""One Gymnasium episode driven through a running offdyn-server.

    offdyn-server --model default=models/bundles/default &      # from the repository root
    python clients/python/examples/gym_episode.py --address 127.0.0.1:50051

The default model plans for halfcheetah-total-mass: HalfCheetah with its total mass set to 7
(from 14), so the example applies that shift to Gymnasium's HalfCheetah-v4 (--total-mass 0 keeps
the original dynamics). Prints the episode's return and its D4RL normalized score.
"""

import argparse
import time

import gymnasium
import mujoco
import numpy as np

from offdyn_client import GymPolicy, PlannerClient, normalized_score


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--address", default="127.0.0.1:50051", help="offdyn-server's gRPC address")
    p.add_argument("--model", default="default", help="name of the model on the server")
    p.add_argument("--env", default="HalfCheetah-v4", help="Gymnasium environment id")
    p.add_argument("--total-mass", type=float, default=7.0, help="set the model's total mass (0: keep)")
    p.add_argument("--seed", type=int, default=0, help="episode and planning seed")
    p.add_argument("--token", default=None, help="the server's --auth-token, if any")
    a = p.parse_args()

    env = gymnasium.make(a.env)
    if a.total_mass > 0:
        m, d = env.unwrapped.model, env.unwrapped.data
        mujoco.mj_setTotalmass(m, a.total_mass)
        mujoco.mj_setConst(m, d)
    with PlannerClient(a.address, token=a.token) as client:
        info = client.get_model(a.model)
        print(f"model {info.name}: {info.kind} for {info.env}, horizon {info.horizon}, "
              f"{info.default_steps} denoising steps, guidance {info.default_guidance:.2g}")
        policy = GymPolicy(client, a.model, action_space=env.action_space, seed=a.seed)
        obs, _ = env.reset(seed=a.seed)
        total, steps, t0, lat = 0.0, 0, time.perf_counter(), []
        done = False
        with policy:
            while not done:
                action = policy(obs)
                lat.append(policy.last_plan.timings["total_us"] / 1000.0)
                obs, r, term, trunc, _ = env.step(action)
                total += float(r)
                steps += 1
                done = term or trunc
        wall = time.perf_counter() - t0
    print(f"{a.env} (total mass {a.total_mass or 'unchanged'}): {steps} steps, return {total:.1f}, "
          f"normalized score {normalized_score(a.env, total):.1f}")
    print(f"plan latency at the server: median {np.median(lat):.2f} ms; episode wall time {wall:.1f} s")


if __name__ == "__main__":
    main()
