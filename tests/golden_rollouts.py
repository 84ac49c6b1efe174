"""Seeded reference rollouts of the public API (the redesign's golden fixtures).

Every rollout here goes through public names only (``gymnasium.make``, ``rfs_swarm_v0``, the
policies, ``paper.reproduce``), so it survives any reorganisation of the package. Each returns a
flat ``{name: ndarray}``; :mod:`tests.test_golden` compares it with the recorded
``tests/golden/<rollout>.npz``.

Record (only when a change of behaviour is intended, and say why in the commit)::

    python tests/golden_rollouts.py            # all
    python tests/golden_rollouts.py gym_RFSSwarm-v0 paper_case4_l2_quadratic

The rollouts that run LAPACK / BLAS or numpy's SIMD loops (the MPC optimizer, the paper's
filters) round differently on another kind of CPU (OpenBLAS and numpy pick their kernels by
the CPU's instruction sets); their recording on a second machine kind goes into
``tests/golden/machines/<kind>/`` with that machine's :func:`machine_fingerprint`::

    python tests/golden_rollouts.py --machine mpc_RFSSwarm-v0 paper_feedback
"""

from __future__ import annotations

import json
import platform
import sys
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
MACHINES_DIR = GOLDEN_DIR / "machines"
SEED = 7

GYM_STEPS = {"RFSSwarmLarge-v0": 15, "RFSSwarmPerAgent-v0": 30}  # else 50


def _flatten_info(out: dict[str, list], info: dict[str, Any]) -> None:
    for key, value in info.items():
        arr = np.asarray(value)
        if arr.dtype == object:
            continue
        if arr.ndim == 0:
            out.setdefault(f"info.{key}", []).append(arr)
        else:  # variable length (born_ids, dead_ids, ...): concatenated, plus the lengths
            out.setdefault(f"info.{key}", []).append(arr.reshape(-1))
            out.setdefault(f"info.{key}.len", []).append(np.asarray(arr.size))


def _stack(out: dict[str, list]) -> dict[str, np.ndarray]:
    res = {}
    for key, values in out.items():
        if values and np.ndim(values[0]) == 1 and not key.endswith(".len"):
            res[key] = np.concatenate(values) if values else np.zeros(0)
        else:
            res[key] = np.stack(values) if values else np.zeros(0)
    return res


def gym_rollout(env_id: str) -> dict[str, np.ndarray]:
    """``env_id``: seeded reset, then seeded random actions."""
    import gymnasium as gym

    import rfs_swarm_env  # noqa: F401

    env = gym.make(env_id)
    out: dict[str, list] = {}
    obs, info = env.reset(seed=SEED)
    env.action_space.seed(SEED)
    out["obs"] = [obs]
    _flatten_info(out, info)
    for _ in range(GYM_STEPS.get(env_id, 50)):
        action = env.action_space.sample()
        obs, reward, terminated, truncated, info = env.step(action)
        out["obs"].append(obs)
        out.setdefault("reward", []).append(np.asarray(reward))
        out.setdefault("done", []).append(np.asarray([terminated, truncated]))
        _flatten_info(out, info)
        if terminated or truncated:
            break
    env.close()
    return _stack(out)


def _policy_gym(env_id: str, steps: int, make_policy: Callable[[Any], Any]):
    import gymnasium as gym

    import rfs_swarm_env  # noqa: F401

    env = gym.make(env_id)
    policy = make_policy(env)
    out: dict[str, list] = {}
    obs, info = env.reset(seed=SEED)
    for _ in range(steps):
        action, _ = policy.predict(obs)
        out.setdefault("action", []).append(np.asarray(action))
        obs, reward, terminated, truncated, info = env.step(action)
        out.setdefault("obs", []).append(obs)
        out.setdefault("reward", []).append(np.asarray(reward))
        _flatten_info(out, info)
        if terminated or truncated:
            break
    env.close()
    return _stack(out)


def mpc_rollout(env_id: str) -> dict[str, np.ndarray]:
    from rfs_swarm_env import RFSMPCPolicy

    return _policy_gym(env_id, 25, RFSMPCPolicy)


def _parallel_record(out: dict[str, list], step: tuple, with_obs: bool) -> None:
    obs, rewards, terms, truncs, infos = step
    names = sorted(obs, key=lambda a: int(a.split("_")[-1]))
    out.setdefault("agents", []).append(np.array([int(a.split("_")[-1]) for a in names]))
    out.setdefault("agents.len", []).append(np.asarray(len(names)))
    if with_obs:
        out.setdefault("obs", []).append(np.concatenate([np.ravel(obs[a]) for a in names]))
    for a in sorted(rewards, key=lambda a: int(a.split("_")[-1])):
        out.setdefault("reward", []).append(np.asarray([rewards[a]]))
        out.setdefault("done", []).append(np.asarray([terms[a], truncs[a]]))
        info = infos.get(a, {})
        for key in sorted(info):
            arr = np.asarray(info[key])
            if arr.dtype != object and arr.ndim <= 1:
                out.setdefault(f"info.{key}", []).append(arr.reshape(-1).astype(np.float64))


def parallel_rollout(policy: str) -> dict[str, np.ndarray]:
    """The PettingZoo env: seeded random actions (``"random"``), ``"dmpc"`` or ``"dgrad"``."""
    from rfs_swarm_env.envs import rfs_swarm_v0

    env = rfs_swarm_v0.parallel_env(max_cycles=20 if policy == "random" else 15)
    obs, infos = env.reset(seed=SEED)
    out: dict[str, list] = {}
    with_obs = policy == "random"  # a policy's actions (recorded) are a function of its obs
    _parallel_record(out, (obs, {}, {}, {}, infos), with_obs)
    rng = np.random.default_rng(SEED)
    pol = None
    if policy == "dmpc":
        from rfs_swarm_env import DecentralizedRFSMPCPolicy

        pol = DecentralizedRFSMPCPolicy(env)
    elif policy == "dgrad":
        from rfs_swarm_env import DensityGradientPolicy

        pol = DensityGradientPolicy(env)
    while env.agents:
        if pol is None:
            names = sorted(env.agents, key=lambda a: int(a.split("_")[-1]))
            actions = {
                a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in names
            }
        else:
            actions, _ = pol.predict(obs)
        names = sorted(actions, key=lambda a: int(a.split("_")[-1]))
        out.setdefault("action", []).append(np.concatenate([actions[a] for a in names]))
        step = env.step(actions)
        obs = step[0]
        _parallel_record(out, step, with_obs)
    env.close()
    return _stack(out)


def paper_rollout(case: str, distance: str, start: float, **kw: Any) -> dict[str, np.ndarray]:
    from rfs_swarm_env.experiments import paper

    r = paper.reproduce(case, distance, start=start, **kw)
    return {
        "states": r.states,
        "controls": r.controls,
        "targets.weights": r.targets.weights,
        "targets.means": r.targets.means,
        "targets.covs": r.targets.covs,
        "agent_positions": r.agent_positions[::10],  # every 10th frame (fixture size)
        "agent_groups": np.asarray(r.agent_groups),
        "objectives": np.asarray(r.objectives),
    }


def paper_feedback_rollout() -> dict[str, np.ndarray]:
    from rfs_swarm_env.experiments.feedback import simulate_feedback
    from rfs_swarm_env.experiments.paper import PaperSetup

    r = simulate_feedback(PaperSetup(case="case2", distance="l2_quadratic", steps=12, n_agents=150))
    return {
        "states": r.states,
        "controls": r.controls,
        "objectives": np.asarray(r.objectives),
        "agent_positions": r.agent_positions,
        "group_counts": np.asarray(r.group_counts),
        "estimated_counts": np.asarray(r.estimated_counts),
    }


def _gym_ids() -> list[str]:
    from rfs_swarm_env.envs.registration import ENV_IDS

    return list(ENV_IDS)


def rollouts() -> dict[str, Callable[[], dict[str, np.ndarray]]]:
    """``{fixture name: rollout}`` of every golden rollout."""
    res: dict[str, Callable[[], dict[str, np.ndarray]]] = {}
    for env_id in _gym_ids():
        res[f"gym_{env_id}"] = lambda e=env_id: gym_rollout(e)
    res["mpc_RFSSwarm-v0"] = lambda: mpc_rollout("RFSSwarm-v0")
    res["mpc_RFSSwarmMeanOnly-v0"] = lambda: mpc_rollout("RFSSwarmMeanOnly-v0")
    res["mpc_RFSSwarmPaperCase2-v0"] = lambda: mpc_rollout("RFSSwarmPaperCase2-v0")
    res["pettingzoo_random"] = lambda: parallel_rollout("random")
    res["pettingzoo_dmpc"] = lambda: parallel_rollout("dmpc")
    res["pettingzoo_dgrad"] = lambda: parallel_rollout("dgrad")
    for case, distance, start in [
        ("case2", "l2", 3.0),
        ("case2", "l2", 1.5),
        ("case2", "l2_quadratic", 3.0),
        ("case3", "l2_quadratic", 3.0),
        ("case4", "l2_quadratic", 3.0),
        ("case2", "cauchy_schwarz", 3.0),
        ("case2", "l2_softmin", 3.0),
    ]:
        res[f"paper_{case}_{distance}_{start:g}"] = lambda c=case, d=distance, s=start: (
            paper_rollout(c, d, s)
        )
    res["paper_case2_l2_softmin_3_h10"] = lambda: paper_rollout(
        "case2", "l2_softmin", 3.0, horizon=10, warm_start=True, attraction_weight=4.0
    )
    res["paper_feedback"] = paper_feedback_rollout
    return res


def machine_fingerprint() -> dict[str, Any]:
    """What decides the rounding of a rollout on this machine: the CPU model that numba
    compiles for (llvmlite's host CPU name), the instruction sets numpy dispatches on, and the
    machine architecture."""
    import llvmlite.binding as llvm
    from numpy._core._multiarray_umath import __cpu_features__

    return {
        "machine": platform.machine(),
        "llvm_cpu": llvm.get_host_cpu_name(),
        "numpy_cpu_features": sorted(k for k, v in __cpu_features__.items() if v),
    }


def machine_recordings(name: str) -> list[Path]:
    """The recordings of fixture ``name`` made on this kind of machine (same fingerprint)."""
    here = machine_fingerprint()
    out = []
    for folder in sorted(MACHINES_DIR.glob("*")) if MACHINES_DIR.is_dir() else []:
        spec = folder / "machine.json"
        if spec.is_file() and json.loads(spec.read_text()) == here:
            if (folder / f"{name}.npz").is_file():
                out.append(folder / f"{name}.npz")
    return out


def record(names: list[str] | None = None, *, machine: bool = False) -> None:
    """Record ``names`` (all by default) into ``tests/golden`` or, with ``machine``, into this
    machine kind's folder ``tests/golden/machines/<llvm cpu>-<hash>/``."""
    target = GOLDEN_DIR
    if machine:
        fp = machine_fingerprint()
        digest = format(zlib.crc32(json.dumps(fp, sort_keys=True).encode()), "08x")
        target = MACHINES_DIR / f"{fp['llvm_cpu']}-{digest}"
        target.mkdir(parents=True, exist_ok=True)
        (target / "machine.json").write_text(json.dumps(fp, indent=1, sort_keys=True) + "\n")
    target.mkdir(exist_ok=True)
    for name, fn in rollouts().items():
        if names and name not in names:
            continue
        data = fn()
        np.savez_compressed(target / f"{name}.npz", **data)
        size = (target / f"{name}.npz").stat().st_size
        print(f"{target.name}/{name}: {len(data)} arrays, {size / 1024:.0f} KiB")


if __name__ == "__main__":
    args = sys.argv[1:]
    on_machine = "--machine" in args
    record([a for a in args if a != "--machine"] or None, machine=on_machine)
