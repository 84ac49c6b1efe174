#!/usr/bin/env python
"""Train PPO with Ray RLlib (new API stack): every agent with one shared policy, or the commander.

Multi-agent (default): :class:`rfs_swarm_env.envs.rllib.RFSSwarmMultiAgentEnv` over
``rfs_swarm_env.parallel_env`` (births and deaths mid-episode), one RLModule ``"shared"`` that
every agent maps to (parameter sharing)::

    python baselines/train_rllib.py --env-config '{"n_agents": 20}' --iterations 20

The commander's task (``RFSSwarm-v0``, one agent, its ``(K, 4)`` action flattened)::

    python baselines/train_rllib.py --env RFSSwarm-v0 --action-repeat 5 --iterations 20

On a cluster (``ray start --head`` on one machine, ``ray start --address=HEAD:6379`` on the
others; README, "Training on a cluster")::

    python baselines/train_rllib.py --address auto --num-env-runners 64 --time-budget-min 60

Without ``--address`` a local Ray instance is started (``--num-cpus``, default: the runners + 1).
Env runners sample in parallel (one process each, ``--envs-per-runner`` envs in each); one local
learner (in this process) updates the shared module. ``--vectorize native`` (the multi-agent
default) steps a runner's envs as the rows of one batched env
(:class:`rfs_swarm_env.envs.rllib_vector.RFSSwarmEnvRunner`, the same episodes as ``sync``,
RLlib's loop over one ``RFSSwarmMultiAgentEnv`` per env); the commander's task is always
``sync``.

Each iteration prints the mean episode return (summed over the agents of an episode, RLlib's
``episode_return_mean``), the env and agent steps sampled, agent steps per second of sampling,
sampling and learner time. Everything lands in ``--checkpoint-dir``:

=====================  =======================================================================
``checkpoint/``        the final RLlib checkpoint (``Algorithm.from_checkpoint``; the shared
                       module alone: ``checkpoint/learner_group/learner/rl_module/shared``)
``config.json``        command line, setting, env config (resolved), PPO settings, versions,
                       wall clock, per-iteration progress (the learning curve)
``progress.jsonl``     one JSON line per iteration (the same numbers as the print)
``tb/``                TensorBoard scalars (``tensorboard --logdir DIR/tb``)
=====================  =======================================================================

``--resume CHECKPOINT`` restores an RLlib checkpoint (this script's ``DIR/checkpoint``) and
trains on. ``baselines/evaluate.py --policy rllib:DIR`` evaluates the result on the same seeds
and table as the other policies. Needs the ``rllib`` extra.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_ppo import (
    RUNTIME_PACKAGES,
    _jsonable,
    command_line,
    parse_json_object,
    utc_timestamp,
)
from train_ppo import versions as ppo_versions

MULTI = "parallel"
VECTORIZE = ("sync", "native")
# RLlib batches the agents of a step in set order, which follows Python's per-process string
# hashing: without a fixed hash seed in the env runners a seeded run does not repeat
RUNTIME_ENV = {"env_vars": {"PYTHONHASHSEED": "0"}}
VERSION_PACKAGES = ("rfs_swarm_env", "ray", *RUNTIME_PACKAGES)


def versions() -> dict[str, str]:
    """Versions of Python and of the packages an RLlib run used."""
    return ppo_versions(VERSION_PACKAGES)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    g = p.add_argument_group("task")
    g.add_argument(
        "--env",
        default=MULTI,
        help=f"'{MULTI}' (the multi-agent env, shared policy) or a Gymnasium swarm id for the "
        "commander (RFSSwarm-v0, RFSSwarmGroundTruth-v0, ...)",
    )
    g.add_argument(
        "--env-config",
        default="{}",
        help="JSON object: keywords of rfs_swarm_env.parallel_env (multi-agent; plus 'infos': "
        "'full' | 'none') or of gym.make (commander)",
    )
    g.add_argument(
        "--action-repeat", type=int, default=1, help="commander only: env steps per decision"
    )
    g = p.add_argument_group("cluster")
    g.add_argument(
        "--address",
        default=None,
        help="Ray cluster to connect to ('auto', 'HOST:PORT'); none: start a local instance",
    )
    g.add_argument("--num-cpus", type=int, default=None, help="local instance only")
    g.add_argument("--num-env-runners", type=int, default=2, help="sampling processes")
    g.add_argument("--envs-per-runner", type=int, default=1, help="envs in each runner")
    g.add_argument(
        "--vectorize",
        choices=VECTORIZE,
        default=None,
        help="how a runner steps its envs (multi-agent task): 'native' (default) one batched "
        "step of all its swarms (rllib_vector.RFSSwarmEnvRunner), 'sync' RLlib's Python loop "
        "over one RFSSwarmMultiAgentEnv per env (needed to render); the commander: sync only",
    )
    g = p.add_argument_group("training")
    g.add_argument("--iterations", type=int, default=10, help="training iterations")
    g.add_argument(
        "--time-budget-min",
        type=float,
        default=None,
        help="stop after the iteration that passes this many minutes of wall clock",
    )
    g.add_argument("--checkpoint-dir", type=Path, default=Path("runs/rllib"))
    g.add_argument("--checkpoint-every", type=int, default=0, help="also every N iterations")
    g.add_argument("--resume", type=Path, default=None, help="RLlib checkpoint to restore")
    g.add_argument("--seed", type=int, default=0, help="seed of RLlib, torch and the envs")
    g.add_argument(
        "--train-batch-size",
        type=int,
        default=2000,
        help="env steps per iteration (multi-agent: x alive agents = agent steps)",
    )
    g.add_argument("--minibatch-size", type=int, default=1024, help="agent steps per SGD step")
    g.add_argument("--num-epochs", type=int, default=5)
    g.add_argument("--lr", type=float, default=3e-4)
    g.add_argument("--gamma", type=float, default=0.95)
    g.add_argument("--lambda", dest="lambda_", type=float, default=0.95)
    g.add_argument("--clip-param", type=float, default=0.2)
    g.add_argument("--entropy-coeff", type=float, default=0.0)
    g.add_argument("--net-arch", default="64,64", help="hidden layer sizes")
    g.add_argument("--quiet", action="store_true", help="no per-iteration print")
    return p


def _fail(message: str) -> None:
    raise SystemExit(f"train_rllib.py: {message}")


def check_task(args: argparse.Namespace) -> tuple[str, dict[str, Any], Any]:
    """``(setting, env_config, probe env)``; an unknown id or a rejected key exits in one line.

    The env is built once here in the driver (no reset: nothing compiles) so that a bad
    configuration is reported with the env's own message before any actor starts.
    """
    from rfs_swarm_env.envs import rllib as rllib_env

    cfg = parse_json_object(args.env_config, "--env-config")
    if args.env == MULTI:
        setting = "multi"
        if args.action_repeat != 1:
            _fail("--action-repeat is for the commander task only")
    else:
        import gymnasium as gym

        import rfs_swarm_env  # noqa: F401  (registers the ids)

        if args.env not in gym.registry:
            known = sorted(k for k in gym.registry if k.startswith("RFSSwarm"))
            _fail(f"unknown env id {args.env!r}; use '{MULTI}' or one of {known}")
        setting = "single"
        cfg = {**cfg, "env_id": args.env, "action_repeat": args.action_repeat}
    try:
        probe = rllib_env.make_env(setting, cfg)
    except (ValueError, TypeError, KeyError) as exc:
        _fail(f"--env-config rejected by the env: {exc}")
    return setting, cfg, probe


def vectorize_mode(args: argparse.Namespace, setting: str) -> str:
    """``--vectorize`` resolved: ``"native"`` for the multi-agent task unless ``"sync"`` is
    asked for; the commander's task is always ``"sync"`` (``"native"`` exits in one line)."""
    if setting != "multi":
        if args.vectorize == "native":
            _fail("--vectorize native is for the multi-agent task only")
        return "sync"
    return args.vectorize or "native"


def build_config(args: argparse.Namespace, setting: str, env_config: dict[str, Any]) -> Any:
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    from rfs_swarm_env.envs import rllib as rllib_env

    hidden = [int(v) for v in args.net_arch.split(",") if v.strip()]
    config = (
        PPOConfig()
        .api_stack(enable_rl_module_and_learner=True, enable_env_runner_and_connector_v2=True)
        .framework("torch")
        .environment(
            rllib_env.ENV_NAME if setting == "multi" else rllib_env.SINGLE_ENV_NAME,
            env_config=env_config,
        )
        .env_runners(
            num_env_runners=args.num_env_runners,
            num_envs_per_env_runner=args.envs_per_runner,
            rollout_fragment_length="auto",
        )
        .learners(num_learners=0)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=hidden))
        .training(
            train_batch_size_per_learner=args.train_batch_size,
            minibatch_size=args.minibatch_size,
            num_epochs=args.num_epochs,
            lr=args.lr,
            gamma=args.gamma,
            lambda_=args.lambda_,
            clip_param=args.clip_param,
            entropy_coeff=args.entropy_coeff,
        )
        .debugging(seed=args.seed, log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=20)
    )
    if vectorize_mode(args, setting) == "native":
        from rfs_swarm_env.envs.rllib_vector import RFSSwarmEnvRunner

        config = config.env_runners(env_runner_cls=RFSSwarmEnvRunner)
    if setting == "multi":
        config = config.multi_agent(
            policies={rllib_env.SHARED_MODULE},
            policy_mapping_fn=rllib_env.shared_policy_mapping,
        )
    return config


def _total(x: Any) -> float:
    """A metric that RLlib reports as a number or as a per-agent/module dict, summed."""
    if isinstance(x, dict):
        return float(sum(_total(v) for v in x.values()))
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def progress_row(result: dict[str, Any], it: int, wall: float) -> dict[str, Any]:
    """The numbers printed per iteration, from an ``Algorithm.train()`` result."""
    er = result.get("env_runners", {})
    timers = result.get("timers", {})
    sample_s = _total(timers.get("env_runner_sampling_timer", float("nan")))
    learn_s = _total(timers.get("learner_update_timer", float("nan")))
    agent_steps = _total(er.get("num_module_steps_sampled", er.get("num_env_steps_sampled", 0)))
    return {
        "iteration": it,
        "episode_return_mean": _total(er.get("episode_return_mean", float("nan"))),
        "episode_len_mean": _total(er.get("episode_len_mean", float("nan"))),
        "num_episodes": int(_total(er.get("num_episodes", 0))),
        "env_steps_sampled": int(_total(er.get("num_env_steps_sampled", 0))),
        "agent_steps_sampled": int(agent_steps),
        "env_steps_sampled_lifetime": int(_total(er.get("num_env_steps_sampled_lifetime", 0))),
        "sample_s": round(sample_s, 3),
        "learner_s": round(learn_s, 3),
        "agent_steps_per_s": round(agent_steps / sample_s, 1) if sample_s > 0 else None,
        "wall_s": round(wall, 1),
    }


def main(argv: Sequence[str] | None = None) -> Path:
    """Train; returns the checkpoint folder's parent (``--checkpoint-dir``)."""
    args = build_parser().parse_args(argv)
    from rfs_swarm_env.utils.extras import missing_extra

    message = missing_extra("rllib", "train_rllib.py")
    if message is not None:
        raise SystemExit(message)
    for name in ("num_env_runners", "iterations"):
        if getattr(args, name) < 0 or (name == "iterations" and args.iterations < 1):
            _fail(f"--{name.replace('_', '-')} must be >= {1 if name == 'iterations' else 0}")
    if args.envs_per_runner < 1:
        _fail("--envs-per-runner must be >= 1")
    if args.resume is not None and not (args.resume / "rllib_checkpoint.json").exists():
        _fail(f"--resume: no RLlib checkpoint at {args.resume} (no rllib_checkpoint.json)")
    setting, env_config, probe = check_task(args)
    resolved = probe.unwrapped.config.to_dict() if hasattr(probe.unwrapped, "config") else None
    probe.close()

    import ray

    from rfs_swarm_env.envs import rllib as rllib_env

    config = build_config(args, setting, env_config)
    try:
        config.validate()
    except ValueError as exc:
        _fail(f"invalid PPO settings: {str(exc).splitlines()[0]}")
    t_start = time.perf_counter()
    own_ray = not ray.is_initialized()  # a caller's running instance (tests) is used as is
    if not own_ray:
        pass
    elif args.address is None:
        ray.init(
            num_cpus=args.num_cpus or args.num_env_runners + 1,
            include_dashboard=False,
            runtime_env=RUNTIME_ENV,
        )
    else:
        ray.init(address=args.address, runtime_env=RUNTIME_ENV)
    rllib_env.register()
    out: Path = args.checkpoint_dir
    out.mkdir(parents=True, exist_ok=True)
    from ray.rllib.utils.debug import update_global_seed_if_necessary

    # the learner's module is initialised in this process: seed it too (reruns repeat)
    update_global_seed_if_necessary("torch", args.seed)
    algo = config.build_algo()
    if args.resume is not None:
        algo.restore_from_path(str(args.resume.resolve()))
    record: dict[str, Any] = {
        "command": command_line(argv, "train_rllib.py"),
        "args": _jsonable(vars(args)),
        "setting": "multi-agent" if setting == "multi" else "single-agent",
        "env": args.env,
        "env_name": rllib_env.ENV_NAME if setting == "multi" else rllib_env.SINGLE_ENV_NAME,
        "env_config": env_config,
        "env_config_resolved": _jsonable(resolved),
        "action_repeat": args.action_repeat,
        "vectorize": vectorize_mode(args, setting),
        "module_id": rllib_env.SHARED_MODULE if setting == "multi" else "default_policy",
        "ray_address": args.address,
        "cluster_resources": _jsonable(ray.cluster_resources()),
        "versions": versions(),
        "started": utc_timestamp(),
    }
    (out / "config.json").write_text(json.dumps(_jsonable(record), indent=2))
    try:
        from tensorboardX import SummaryWriter

        writer = SummaryWriter(str(out / "tb"))
    except ImportError:  # pragma: no cover - tensorboardX comes with ray[rllib]
        writer = None
    rows: list[dict[str, Any]] = []
    deadline = None if args.time_budget_min is None else t_start + 60.0 * args.time_budget_min
    progress = (out / "progress.jsonl").open("a")
    t_train = time.perf_counter()
    for it in range(1, args.iterations + 1):
        result = algo.train()
        row = progress_row(result, it, time.perf_counter() - t_train)
        rows.append(row)
        progress.write(json.dumps(row) + "\n")
        progress.flush()
        if writer is not None:
            for key, value in row.items():
                if key != "iteration" and isinstance(value, (int, float)) and np.isfinite(value):
                    writer.add_scalar(f"rllib/{key}", value, row["env_steps_sampled_lifetime"])
        if not args.quiet:
            print(
                f"iter {it:4d}  return {row['episode_return_mean']:.4g}  "
                f"(episodes {row['num_episodes']}, len {row['episode_len_mean']:.0f})  "
                f"env steps {row['env_steps_sampled']}  agent steps {row['agent_steps_sampled']}  "
                f"{row['agent_steps_per_s']} agent-steps/s  sample {row['sample_s']:.1f} s  "
                f"learner {row['learner_s']:.1f} s  wall {row['wall_s']:.0f} s",
                flush=True,
            )
        if args.checkpoint_every and it % args.checkpoint_every == 0:
            algo.save_to_path(str((out / f"checkpoint_{it:05d}").resolve()))
        if deadline is not None and time.perf_counter() > deadline:
            break
    progress.close()
    ckpt = (out / "checkpoint").resolve()
    algo.save_to_path(str(ckpt))
    record.update(
        {
            "finished": utc_timestamp(),
            "iterations_trained": len(rows),
            "wall_clock_s": round(time.perf_counter() - t_start, 1),
            "checkpoint": str(ckpt),
            "progress": rows,
        }
    )
    (out / "config.json").write_text(json.dumps(_jsonable(record), indent=2))
    if writer is not None:
        writer.close()
    algo.stop()
    if own_ray:
        ray.shutdown()
    if not args.quiet:
        print(f"saved {ckpt} ({len(rows)} iterations)", flush=True)
    return out


if __name__ == "__main__":
    os.environ.setdefault("RAY_DEDUP_LOGS", "1")
    main()
