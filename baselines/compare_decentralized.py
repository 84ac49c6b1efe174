#!/usr/bin/env python
"""What decentralization costs: decentralized vs centralized vs ground-truth RFS-MPC.

All controllers run in the same PettingZoo env (:func:`rfs_swarm_env.envs.pettingzoo_env`, default
``RFSSwarm-v0`` parameters: 100 agents in 4 groups, births 0.2/step, survival 0.998/step,
noisy detection with clutter; observer ``"both"`` so that the central filter and every agent's
filter run in every episode) and episode ``i`` uses seed ``--seed + i`` for every controller:

* ``density gradient``: :class:`rfs_swarm_env.control.density_policy.DensityGradientPolicy`, every
  agent descends the gradient of the divergence between its own GM-PHD estimate (plus itself)
  and the formation with respect to its own position (damped, speed-limited; no MPC);
* ``decentralized``: :class:`rfs_swarm_env.DecentralizedRFSMPCPolicy`, every agent
  solves the MPC on its own GM-PHD estimate (range-limited sensing) and applies the control of
  its Mahalanobis-nearest component;
* ``decentralized (observed group)``: the same, but each agent applies the control of the group
  in its observation (the simulator's label);
* ``centralized``: one :class:`rfs_swarm_env.RFSMPCPolicy` solve per step on the
  commander's group statistics estimated by the central GM-PHD filter (global sensor), every
  agent applying the control of its group (as in ``RFSSwarm-v0``);
* ``ground truth``: the same solve on the true group statistics;
* ``zero``: no control (reference).

Metrics (over the seeds: mean +- std) of the divergence ``D_t`` of the true swarm from the
formation (the team reward's divergence, ``info["divergence_truth"]``): the final divergence
(mean of the last 20 steps), the time-averaged divergence, and the convergence time: the first
time at which ``D_t <= D_0 - 0.9 (D_0 - D*)``, with ``D*`` the best final divergence of any
controller on that seed (90 % of the best achievable reduction; "n/r" if not reached, and the
count of seeds that reached it); the lowest divergence of the episode and when it occurred.
Also, independent of how ``D`` weighs it, the physical state: the share of alive agents within
1 m of their nearest target and the mean group spread (``sqrt(trace)`` of each true group's
position covariance), both averaged over the last 20 steps; the error of the commander's group
estimate (largest distance between an estimated and the true group mean, median over the steps;
the central filter runs in every episode, so it is reported for every controller, but only the
centralized controller acts on it); and the controller's wall time per step (median over the
steps, mean over the seeds; the machine is shared, so these are indicative).

Usage (the table in ``docs/decentralization.md``)::

    python baselines/compare_decentralized.py --seeds 5 --steps 200

and the density-gradient table (30 seeds)::

    python baselines/compare_decentralized.py --seeds 30 --steps 200 \\
        --controllers "density gradient" decentralized zero
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rfs_swarm_env.control.decentralized import DecentralizedRFSMPCPolicy
from rfs_swarm_env.control.density_policy import DensityGradientPolicy
from rfs_swarm_env.control.policies import RFSMPCPolicy
from rfs_swarm_env.envs.observation import DecodedObservation
from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv
from rfs_swarm_env.gm.metrics import fraction_within, group_spread


class _Direct:
    """A 'layout' for RFSMPCPolicy whose observation is already ``(groups, targets)``."""

    @staticmethod
    def decode(obs: tuple[Any, Any]) -> DecodedObservation:
        return DecodedObservation(obs[0], obs[1], 0.0)


class GroupMPC:
    """Centralized (central filter) or ground-truth group MPC; agents apply their group's u."""

    def __init__(self, env: RFSSwarmParallelEnv, source: str) -> None:
        cfg = env.config
        self.env, self.source = env, source
        self.policy = RFSMPCPolicy(
            _Direct(),
            max_accel=cfg.max_accel,
            dt=cfg.dt,
            **_reward_options(cfg),
        )

    def reset(self) -> None:
        self.policy.reset()

    def predict(self, obs: dict) -> dict:
        sim = self.env.simulator
        groups = sim.group_truth if self.source == "truth" else sim.group_estimate
        act = self.policy.action_for((groups, sim.targets))  # (K, 2) in [-1, 1]
        ids = sim.alive_ids()
        return dict(zip(self.env.agents, act[sim.groups[ids]], strict=True))


def _reward_options(cfg: Any) -> dict[str, Any]:
    from rfs_swarm_env.control.policies import env_defaults

    out = env_defaults(cfg, steering=False)  # the commanders here send accelerations only
    out.pop("max_accel", None)
    out.pop("dt", None)
    out["component_var"] = cfg.reward.component_var
    out["weight_mode"] = cfg.reward.weight_mode
    return out


class PerAgent:
    """A per-agent policy (``DecentralizedRFSMPCPolicy``, ``DensityGradientPolicy``)."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def reset(self) -> None:
        self.policy.reset()

    def predict(self, obs: dict) -> dict:
        return self.policy.predict(obs)[0]


class Zero:
    def __init__(self, env: RFSSwarmParallelEnv) -> None:
        self.env = env

    def reset(self) -> None:
        pass

    def predict(self, obs: dict) -> dict:
        return {a: np.zeros(2, dtype=np.float32) for a in self.env.agents}


CONTROLLERS: dict[str, Callable[[RFSSwarmParallelEnv], Any]] = {
    # every agent descends the gradient of its own divergence (one batched evaluation)
    "density gradient": lambda e: PerAgent(DensityGradientPolicy(e)),
    "decentralized": lambda e: PerAgent(DecentralizedRFSMPCPolicy(e, membership="mahalanobis")),
    "decentralized (observed group)": lambda e: PerAgent(
        DecentralizedRFSMPCPolicy(e, membership="observed")
    ),
    "centralized (central GM-PHD)": lambda e: GroupMPC(e, "estimate"),
    "ground truth": lambda e: GroupMPC(e, "truth"),
    "zero": Zero,
}


def episode(name: str, seed: int, steps: int, env_kwargs: dict) -> dict[str, Any]:
    env = RFSSwarmParallelEnv(observer="both", max_cycles=steps, **env_kwargs)
    ctl = CONTROLLERS[name](env)
    obs, infos = env.reset(seed=seed)
    ctl.reset()
    sim = env.simulator
    d = [next(iter(infos.values()))["divergence_truth"]]
    t_ctl: list[float] = []
    near, spread, est_err = [], [], []
    births = deaths = 0
    while env.agents:
        t = time.perf_counter()
        act = ctl.predict(obs)
        t_ctl.append(time.perf_counter() - t)
        obs, _, _, _, infos = env.step(act)
        info = next(iter(infos.values()))
        d.append(info["divergence_truth"])
        births += info["births"]
        deaths += info["deaths"]
        # physical state, independent of how D weighs it (evaluation only)
        near.append(fraction_within(sim.states[sim.alive_ids(), :2], sim.targets.means, 1.0))
        gt, ge = sim.group_truth, sim.group_estimate
        spread.append(group_spread(gt))
        est_err.append(float(np.max(np.linalg.norm(ge.means[:, :2] - gt.means[:, :2], axis=1))))
    return {
        "d": np.array(d),
        "near": float(np.mean(near[-20:])) if near else 0.0,
        "spread": float(np.mean(spread[-20:])) if spread else 0.0,
        "est_err": float(np.median(est_err)) if est_err else 0.0,
        "ms": 1000 * float(np.median(t_ctl)) if t_ctl else 0.0,
        "births": births,
        "deaths": deaths,
        "dt": env.config.dt,
    }


def main(argv: list[str] | None = None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--n-agents", type=int, default=100)
    p.add_argument("--controllers", nargs="+", default=list(CONTROLLERS))
    args = p.parse_args(argv)
    for c in args.controllers:
        if c not in CONTROLLERS:
            raise SystemExit(f"unknown controller {c!r}; choose from {list(CONTROLLERS)}")
    kwargs = {"n_agents": args.n_agents}
    runs: dict[str, list[dict]] = {c: [] for c in args.controllers}
    seeds = [args.seed + i for i in range(args.seeds)]
    for s in seeds:
        for c in args.controllers:
            runs[c].append(episode(c, s, args.steps, kwargs))
    # per-seed threshold from the best final divergence of any controller
    final = {c: np.array([r["d"][-20:].mean() for r in runs[c]]) for c in runs}
    best = np.min(np.stack(list(final.values())), axis=0)
    lines = [
        f"{args.seeds} seeds ({seeds[0]}..{seeds[-1]}), {args.steps} steps of "
        f"{runs[args.controllers[0]][0]['dt']} s, {args.n_agents} initial agents; "
        "divergence D of the true swarm from the formation (team reward's D); mean +- std.",
        "",
        "| controller | D_0 | final D (last 20 steps) | time-averaged D | lowest D (at s) "
        "| convergence time (s), reached | agents within 1 m of a target (last 20 steps) "
        "| group spread (m, last 20 steps) | commander's group-estimate error (m, median) "
        "| controller ms/step (median) | births / deaths per episode |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in args.controllers:
        d0 = np.array([r["d"][0] for r in runs[c]])
        avg = np.array([r["d"].mean() for r in runs[c]])
        times = []
        for i, r in enumerate(runs[c]):
            thr = r["d"][0] - 0.9 * (r["d"][0] - best[i])
            hit = np.flatnonzero(r["d"] <= thr)
            times.append(hit[0] * r["dt"] if hit.size else np.nan)
        times = np.array(times)
        ok = np.isfinite(times)
        conv = (
            f"{np.mean(times[ok]):.1f} +- {np.std(times[ok]):.1f}, {ok.sum()}/{ok.size}"
            if ok.any()
            else f"n/r, 0/{ok.size}"
        )
        ms = np.mean([r["ms"] for r in runs[c]])
        low = np.array([r["d"].min() for r in runs[c]])
        at = np.array([np.argmin(r["d"]) * r["dt"] for r in runs[c]])
        bd = np.mean([r["births"] for r in runs[c]]), np.mean([r["deaths"] for r in runs[c]])
        near = np.array([r["near"] for r in runs[c]])
        spread = np.array([r["spread"] for r in runs[c]])
        err = np.array([r["est_err"] for r in runs[c]])
        lines.append(
            f"| {c} | {d0.mean():.0f} | {final[c].mean():.0f} +- {final[c].std():.0f} | "
            f"{avg.mean():.0f} +- {avg.std():.0f} | {low.mean():.0f} ({at.mean():.1f}) | "
            f"{conv} | {100 * near.mean():.0f} % +- {100 * near.std():.0f} | "
            f"{spread.mean():.1f} +- {spread.std():.1f} | {err.mean():.1f} | {ms:.1f} | "
            f"{bd[0]:.0f} / {bd[1]:.0f} |"
        )
    table = "\n".join(lines)
    print(table, flush=True)
    return table


if __name__ == "__main__":
    main()
