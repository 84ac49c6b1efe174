#!/usr/bin/env python
"""Sampling throughput: RLlib env runners (1 and 2) vs ParallelSlotVecEnv + SB3, same env.

Also one runner with 8 envs, stepped by RLlib's ``SyncVectorMultiAgentEnv`` (``sync``: a Python
loop over 8 ``RFSSwarmMultiAgentEnv``) and by ``rllib_vector.RFSSwarmEnvRunner`` (``native``:
one batched step of the 8 swarms); ``--vector-only`` runs just these two.

Agent-steps/s = steps of alive agents per second of sampling with the (untrained) policy in the
loop (RLlib: ``EnvRunner.sample`` in every runner at once, after a warm-up sample that compiles
the kernels; SB3: ``PPO.predict`` + ``ParallelSlotVecEnv.step``). Also the pickled size of one
runner's sample (what travels through Ray's object store per batch), per agent step.

    python benchmarks/bench_rllib.py --n-agents 20 --steps 400
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "baselines"))


def bench_rllib(
    runners: int, env_config: dict, steps: int, envs: int = 1, vectorize: str = "sync"
) -> dict:
    import ray
    import train_rllib
    from ray import cloudpickle

    from rfs_swarm_env.envs import rllib as rllib_env

    ray.init(
        num_cpus=max(2, runners + 1),
        include_dashboard=False,
        log_to_driver=False,
        runtime_env=train_rllib.RUNTIME_ENV,
    )
    rllib_env.register()
    args = train_rllib.build_parser().parse_args(
        ["--num-env-runners", str(runners), "--train-batch-size", "200"]
        + ["--minibatch-size", "200", "--envs-per-runner", str(envs), "--vectorize", vectorize]
    )
    algo = train_rllib.build_config(args, "multi", env_config).build_algo()

    def sample(runner, n=steps):
        t0 = time.perf_counter()
        eps = runner.sample(num_timesteps=n, random_actions=False)
        dt = time.perf_counter() - t0
        agent_steps = sum(len(sa) for ep in eps for sa in ep.agent_episodes.values())
        env_steps = sum(ep.env_steps() for ep in eps)
        return dt, agent_steps, env_steps, len(cloudpickle.dumps(eps))

    group = algo.env_runner_group
    group.foreach_env_runner(lambda r: sample(r, 50), local_env_runner=False)  # warm-up
    t0 = time.perf_counter()
    res = group.foreach_env_runner(sample, local_env_runner=False)
    wall = time.perf_counter() - t0
    algo.stop()
    ray.shutdown()
    agent_steps = sum(r[1] for r in res)
    return {
        "runners": runners,
        "envs_per_runner": envs,
        "vectorize": vectorize,
        "wall_s": round(wall, 2),
        "agent_steps": agent_steps,
        "env_steps": sum(r[2] for r in res),
        "agent_steps_per_s": round(agent_steps / wall, 1),
        "per_runner_agent_steps_per_s": [round(r[1] / r[0], 1) for r in res],
        "bytes_per_agent_step": round(sum(r[3] for r in res) / agent_steps, 1),
        "bytes_per_batch": [r[3] for r in res],
    }


def bench_sb3(env_config: dict, steps: int) -> dict:
    import torch
    from stable_baselines3 import PPO

    import rfs_swarm_env
    from rfs_swarm_env.envs.sb3 import ParallelSlotVecEnv

    torch.set_num_threads(1)
    cfg = {k: v for k, v in env_config.items() if k != "infos"}
    venv = ParallelSlotVecEnv(lambda: rfs_swarm_env.parallel_env(**cfg))
    venv.seed(0)
    model = PPO("MlpPolicy", venv, n_steps=64, policy_kwargs={"net_arch": [64, 64]}, seed=0)
    obs = venv.reset()
    for _ in range(50):  # warm-up
        obs, *_ = venv.step(model.predict(obs)[0])
    agent_steps = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        agent_steps += int(venv.alive_mask.sum())
        obs, *_ = venv.step(model.predict(obs)[0])
    wall = time.perf_counter() - t0
    return {
        "setting": "ParallelSlotVecEnv + SB3 PPO.predict, 1 process",
        "slots": venv.num_envs,
        "wall_s": round(wall, 2),
        "agent_steps": agent_steps,
        "env_steps": steps,
        "agent_steps_per_s": round(agent_steps / wall, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n-agents", type=int, default=20)
    p.add_argument("--steps", type=int, default=400, help="env steps per runner")
    p.add_argument("--infos", default="full", choices=("full", "none"))
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON")
    p.add_argument("--vector-only", action="store_true", help="only the 1 runner x 8 envs rows")
    args = p.parse_args()
    env_config = {"n_agents": args.n_agents, "max_cycles": 200, "infos": args.infos}
    results = {"env_config": env_config, "steps_per_runner": args.steps}
    settings = [(1, 8, "sync"), (1, 8, "native")]
    if not args.vector_only:
        results["sb3"] = bench_sb3(env_config, args.steps)
        print(json.dumps(results["sb3"]), flush=True)
        settings = [(1, 1, "sync"), (2, 1, "sync"), *settings]
    results["rllib"] = []
    for runners, envs, vectorize in settings:
        r = bench_rllib(runners, env_config, args.steps, envs, vectorize)
        results["rllib"].append(r)
        print(json.dumps(r), flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
