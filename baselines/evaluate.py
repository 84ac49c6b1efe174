#!/usr/bin/env python
"""Evaluate policies on the same fixed seeds and write a table, plots and videos.

Example (the single-agent part of the committed results; ``docs/results/README.md`` has the
exact commands)::

    python baselines/evaluate.py --task RFSSwarm-v0 --task RFSSwarmGroundTruth-v0 \\
        --policy ppo_b=ppo:docs/results/ppo_rfsswarm_b --policy mpc --policy zero \\
        --policy random --episodes 30 --name single_agent --out docs/results

Policies (``--policy [LABEL=]KIND[:ARG]``, repeatable):

==============  ===========================================================================
``ppo:RUN``     a model trained by ``train_ppo.py``: ``RUN`` is its output folder (reads
                ``model.zip``, ``vecnormalize.pkl`` and ``config.json``; ``RUN/best`` works
                too) or a ``.zip``; single- or multi-agent as trained
``mpc[:JSON]``  ``rfs_swarm_env.RFSMPCPolicy(env, **JSON)`` (single agent)
``rllib:DIR``   an RLlib module trained by ``train_rllib.py``: ``DIR`` is its
                ``--checkpoint-dir`` (or the ``checkpoint`` folder in it); deterministic
                actions (the Gaussian's mean, clipped), multi- or single-agent as trained
``dmpc[:JSON]`` ``DecentralizedRFSMPCPolicy(env, **JSON)`` (multi-agent, when it exists)
``dgrad[:JSON]`` ``rfs_swarm_env.control.density_policy.DensityGradientPolicy(env, **JSON)``
                (multi-agent: every agent descends its own divergence gradient)
``zero``        zero control (both settings): ``env.unwrapped.zero_action()`` when the env
                defines it (zero acceleration and zero gains in every action space), else
                the all-zero action
``random``      uniform random actions from the action space, seeded per episode
==============  ===========================================================================

Tasks: ``--task ID[@JSON]`` (Gymnasium id and kwargs; single-agent policies run there) and
``--parallel-task MODULE:FUNCTION[@JSON]`` (multi-agent policies). Every policy of a setting
runs on every task of that setting, episode ``i`` with seed ``--seed + i``.

Per policy and task the table reports mean +- std and the 95% confidence interval (Student t)
of the final divergence and of the time-integrated divergence ``sum_t D_t dt``; the rate of
reaching the divergence threshold (``D_t <= threshold`` at some step; the threshold is
``--threshold`` or ``--threshold-rel`` times the median initial divergence of the task);
the control effort ``mean_t mean_k |u_k|^2`` in (m/s^2)^2 (``u`` the physical acceleration of
each group, or each agent); the physical state, independent of how D weighs it, over the last 20
steps: the share of alive agents within 1 m of their nearest target
(:func:`rfs_swarm_env.gm.metrics.fraction_within`) and the mean group spread, ``sqrt(trace)`` of
each true group's position covariance (:func:`rfs_swarm_env.gm.metrics.group_spread`); the
observer's OSPA (``info``, mean over steps); wall time per step of the policy and of the env,
ms. ``--paired LABEL`` adds a table of the same-seed differences of LABEL against every other
policy (mean difference and its CI, share of seeds where LABEL is
better, paired t-test).

Extras: plots need ``plot`` (``--no-plots`` skips them), videos ``video`` (``--no-video``),
``ppo:`` policies ``train``, ``rllib:`` policies ``rllib``; they are checked before any
episode runs.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_ppo import (
    ensure_registered,
    load_factory,
    nanmean,
    parse_json_object,
    versions,
)

from rfs_swarm_env.cli import zero_action
from rfs_swarm_env.gm.metrics import fraction_within, group_spread
from rfs_swarm_env.utils.extras import missing_extra

POLICY_KINDS = ("ppo", "rllib", "mpc", "dmpc", "dgrad", "zero", "random")
NEAR_RADIUS = 1.0  # m: "within 1 m of a target"
LAST_STEPS = 20  # the physical measures average over the last 20 steps


# ------------------------------------------------------------------------------------ specs
@dataclass
class Task:
    """An environment to evaluate on: ``setting`` is ``"single"`` or ``"multi"``."""

    label: str
    setting: str
    target: str  # Gymnasium id, or "module:function" of a parallel env
    kwargs: dict[str, Any] = field(default_factory=dict)

    def make(self, render_mode: str | None = None, render_size: int | None = None) -> Any:
        kwargs = dict(self.kwargs)
        if render_mode is not None:
            kwargs["render_mode"] = render_mode
        if render_size is not None:
            kwargs.setdefault("render_width", render_size)
            kwargs.setdefault("render_height", render_size)
        if self.setting == "single":
            ensure_registered(self.target)
            return gym.make(self.target, **kwargs)
        return load_factory(self.target)(**kwargs)


def parse_task(text: str, setting: str) -> Task:
    target, _, js = text.partition("@")
    kwargs = parse_json_object(js, "--task") if js else {}
    label = target if not kwargs else f"{target} {json.dumps(kwargs, separators=(',', ':'))}"
    return Task(label=label, setting=setting, target=target, kwargs=kwargs)


@dataclass
class PolicySpec:
    label: str
    kind: str
    arg: str | None


def parse_policy(text: str) -> PolicySpec:
    label, eq, rest = text.partition("=")
    if not eq:
        rest, label = text, ""
    kind, _, arg = rest.partition(":")
    if kind not in POLICY_KINDS:
        raise SystemExit(f"--policy: unknown kind {kind!r} in {text!r}")
    if kind == "ppo" and not arg:
        raise SystemExit("--policy ppo needs a run folder or model: ppo:PATH")
    if kind == "rllib" and not arg:
        raise SystemExit("--policy rllib needs a train_rllib.py checkpoint folder: rllib:PATH")
    return PolicySpec(
        label=label or (kind if kind not in ("ppo", "rllib") else f"{kind}:{Path(arg).name}"),
        kind=kind,
        arg=arg or None,
    )


# ------------------------------------------------------------------------------------ policies
class Policy:
    """An evaluation policy: ``settings`` it supports, ``reset`` per episode, ``act``."""

    settings: tuple[str, ...] = ("single", "multi")

    def reset(self, env: Any, seed: int) -> None:
        """Called after each ``env.reset``."""

    def act(self, obs: Any, env: Any) -> Any:
        raise NotImplementedError


class ZeroPolicy(Policy):
    """Zero control: :func:`rfs_swarm_env.cli.zero_action` (the env's own when it has one)."""

    def act(self, obs: Any, env: Any) -> Any:
        if isinstance(obs, dict):
            return {a: zero_action(env, a) for a in obs}
        return zero_action(env)


class RandomPolicy(Policy):
    def reset(self, env: Any, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, obs: Any, env: Any) -> Any:
        if isinstance(obs, dict):
            out = {}
            for a in obs:
                sp = env.action_space(a)
                out[a] = self.rng.uniform(sp.low, sp.high).astype(sp.dtype)
            return out
        sp = env.action_space
        return self.rng.uniform(sp.low, sp.high).astype(sp.dtype)


class MPCPolicy(Policy):
    settings = ("single",)

    def __init__(self, options: dict[str, Any]) -> None:
        self.options = options
        self.policy: Any = None

    def reset(self, env: Any, seed: int) -> None:
        from rfs_swarm_env.control.policies import RFSMPCPolicy

        self.policy = RFSMPCPolicy(env, **self.options)
        self.first = True

    def act(self, obs: Any, env: Any) -> Any:
        action, _ = self.policy.predict(
            obs, episode_start=np.array([self.first]), deterministic=True
        )
        self.first = False
        return action


class PettingZooPolicy(Policy):
    """A per-agent policy of :mod:`rfs_swarm_env.control` (built by ``make`` each episode)."""

    settings = ("multi",)

    def __init__(self, options: dict[str, Any]) -> None:
        self.options = options

    def make(self, env: Any) -> Any:
        raise NotImplementedError

    def reset(self, env: Any, seed: int) -> None:
        self.policy = self.make(env)

    def act(self, obs: Any, env: Any) -> Any:
        action, _ = self.policy.predict(obs, deterministic=True)
        return action


class DecentralizedMPCPolicy(PettingZooPolicy):
    def make(self, env: Any) -> Any:
        try:
            from rfs_swarm_env.control.decentralized import DecentralizedRFSMPCPolicy
        except ImportError:
            raise SystemExit("--policy dmpc: DecentralizedRFSMPCPolicy is not available") from None
        return DecentralizedRFSMPCPolicy(env, **self.options)


class DensityGradient(PettingZooPolicy):
    def make(self, env: Any) -> Any:
        from rfs_swarm_env.control.density_policy import DensityGradientPolicy

        return DensityGradientPolicy(env, **self.options)


class TrainedPolicy(Policy):
    """A trained network (``decide``: observations ``(n, D)`` -> actions ``(n, A)``).

    Multi-agent, every agent's observation is decided in one batch; the commander's action
    (``commander_action`` of the network's) is held for the run's ``action_repeat`` steps, as
    in training.
    """

    def _hold_for(self, config: dict[str, Any]) -> None:
        self.repeat = int(config.get("action_repeat", 1) or 1)
        self._held: Any = None
        self._age = 0

    def reset(self, env: Any, seed: int) -> None:
        self._held, self._age = None, 0

    def decide(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def commander_action(self, action: np.ndarray, env: Any) -> Any:
        return action

    def act(self, obs: Any, env: Any) -> Any:
        if isinstance(obs, dict):
            names = list(obs)
            if not names:
                return {}
            actions = self.decide(np.stack([obs[a] for a in names]))
            return dict(zip(names, actions, strict=True))
        if self._held is None or self._age % self.repeat == 0:
            self._held = self.commander_action(self.decide(np.asarray(obs)[None])[0], env)
        self._age += 1
        return self._held


def normalisation_stats(model_path: Path) -> Path | None:
    """The VecNormalize statistics saved with a ``train_ppo.py`` model, or None.

    ``model.zip`` and ``best_model.zip`` have ``vecnormalize.pkl`` beside them; a checkpoint
    ``ppo_N_steps.zip`` has ``ppo_vecnormalize_N_steps.pkl`` (SB3's ``CheckpointCallback``).
    """
    m = re.fullmatch(r"(.*)_(\d+)_steps", model_path.stem)
    name = f"{m.group(1)}_vecnormalize_{m.group(2)}_steps.pkl" if m else "vecnormalize.pkl"
    path = model_path.parent / name
    return path if path.exists() else None


class PPOPolicy(TrainedPolicy):
    """A ``train_ppo.py`` model with its VecNormalize observation statistics (if any)."""

    def __init__(self, path: str) -> None:
        import pickle

        from stable_baselines3 import PPO

        p = Path(path)
        model_path = p if p.suffix == ".zip" else (p / "model.zip")
        if p.suffix != ".zip" and not model_path.exists() and (p / "best_model.zip").exists():
            model_path = p / "best_model.zip"
        if not model_path.exists():
            raise SystemExit(f"--policy ppo: no model at {model_path}")
        folder = model_path.parent
        cfg_path = next(
            (f / "config.json" for f in (folder, folder.parent) if (f / "config.json").exists()),
            None,
        )
        self.config = json.loads(cfg_path.read_text()) if cfg_path else {}
        self.settings = ("multi",) if self.config.get("setting") == "multi-agent" else ("single",)
        self.model = PPO.load(model_path, device="cpu")
        vn_path = normalisation_stats(model_path)
        self.obs_rms = None
        if vn_path is None and self.config.get("vecnormalize", {}).get("norm_obs"):
            raise SystemExit(
                f"--policy ppo: {model_path} was trained with normalised observations, but no "
                f"vecnormalize.pkl (or the checkpoint's ppo_vecnormalize_N_steps.pkl) is beside it"
            )
        if vn_path is not None:
            with vn_path.open("rb") as fh:
                vn = pickle.load(fh)  # a VecNormalize saved without its venv
            if vn.norm_obs:
                self.obs_rms, self.clip_obs, self.epsilon = vn.obs_rms, vn.clip_obs, vn.epsilon
        self.model_path = model_path
        self._hold_for(self.config)

    def _normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_rms is None:
            return obs
        z = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def decide(self, obs: np.ndarray) -> np.ndarray:
        actions, _ = self.model.predict(self._normalize(obs), deterministic=True)
        return actions


class RLlibPolicy(TrainedPolicy):
    """A ``train_rllib.py`` result: its RLModule (the shared one, multi-agent), deterministic.

    ``path``: the ``--checkpoint-dir`` of the run (with ``checkpoint/`` and ``config.json``) or
    the checkpoint folder itself. The commander's flat action is reshaped to the env's action
    shape and held for the run's ``action_repeat`` steps, as in training.
    """

    def __init__(self, path: str) -> None:
        p = Path(path)
        ckpt = p / "checkpoint" if (p / "checkpoint" / "rllib_checkpoint.json").exists() else p
        if not (ckpt / "rllib_checkpoint.json").exists():
            raise SystemExit(
                f"--policy rllib: no RLlib checkpoint at {p} (no rllib_checkpoint.json)"
            )
        cfg_path = next(
            (f / "config.json" for f in (ckpt, ckpt.parent) if (f / "config.json").exists()), None
        )
        self.config = json.loads(cfg_path.read_text()) if cfg_path else {}
        multi = self.config.get("setting", "multi-agent") == "multi-agent"
        self.settings = ("multi",) if multi else ("single",)
        module_id = self.config.get("module_id", "shared" if multi else "default_policy")
        module_dir = ckpt / "learner_group" / "learner" / "rl_module" / module_id
        if not module_dir.exists():
            raise SystemExit(f"--policy rllib: no module {module_id!r} in {ckpt}")
        import torch
        from ray.rllib.core.rl_module.rl_module import RLModule

        self.torch = torch
        self.module = RLModule.from_checkpoint(str(module_dir.resolve()))  # pyarrow needs a URI
        self.module.eval()
        self._hold_for(self.config)

    def _mean(self, obs: np.ndarray) -> np.ndarray:
        with self.torch.no_grad():
            out = self.module.forward_inference({"obs": self.torch.as_tensor(obs)})
        dist = out["action_dist_inputs"].numpy()
        return np.clip(dist[:, : dist.shape[1] // 2], -1.0, 1.0)  # [mean, log_std] -> mean

    def decide(self, obs: np.ndarray) -> np.ndarray:
        return self._mean(obs.astype(np.float32)).astype(np.float32)

    def commander_action(self, action: np.ndarray, env: Any) -> Any:
        return action.reshape(env.action_space.shape).astype(env.action_space.dtype)


def build_policy(spec: PolicySpec) -> Policy:
    if spec.kind == "ppo":
        return PPOPolicy(spec.arg or "")
    if spec.kind == "rllib":
        return RLlibPolicy(spec.arg or "")
    opts = parse_json_object(spec.arg, "--policy") if spec.arg else {}
    if spec.kind == "mpc":
        return MPCPolicy(opts)
    if spec.kind == "dgrad":
        return DensityGradient(parse_json_object(spec.arg, "--policy dgrad") if spec.arg else {})
    if spec.kind == "dmpc":
        return DecentralizedMPCPolicy(opts)
    return ZeroPolicy() if spec.kind == "zero" else RandomPolicy()


# ------------------------------------------------------------------------------------ rollouts
def divergence_of(info: dict[str, Any]) -> float:
    for key in ("divergence_truth", "divergence"):
        if key in info:
            return float(info[key])
    return float("nan")


def ospa_key(env: Any, setting: str) -> str | None:
    """The ``info`` key of the observer's OSPA: the central filter's (single agent) or the
    agents' own filters' (multi-agent); ``None`` when that observer is off."""
    cfg = getattr(getattr(env, "unwrapped", env), "config", None)
    obs = getattr(cfg, "observer", None)
    if obs is None:
        return "ospa"
    if setting == "single":
        return "ospa" if getattr(obs, "central", True) else None
    return "ospa_agents" if getattr(obs, "per_agent", True) else None


def ospa_of(info: dict[str, Any], key: str | None) -> float:
    if key is None or info.get(key) is None:
        return float("nan")
    return float(info[key])


def _max_accel(env: Any) -> float:
    cfg = getattr(getattr(env, "unwrapped", env), "config", None)
    return float(getattr(cfg, "max_accel", 1.0)) if cfg is not None else 1.0


def _dt(env: Any) -> float:
    cfg = getattr(getattr(env, "unwrapped", env), "config", None)
    return float(getattr(cfg, "dt", 1.0)) if cfg is not None else 1.0


def _team_info(infos: dict[str, Any]) -> dict[str, Any]:
    return next(iter(infos.values()), {}) if infos else {}


def physical_state(env: Any) -> tuple[float, float]:
    """(share of alive agents within ``NEAR_RADIUS`` of a target, mean group spread in m) of
    the env's simulator now; NaN for an env without a simulator."""
    sim = getattr(getattr(env, "unwrapped", env), "simulator", None)
    if sim is None:
        return math.nan, math.nan
    near = fraction_within(sim.states[sim.alive_ids(), :2], sim.targets.means, NEAR_RADIUS)
    return near, group_spread(sim.group_truth)


def _acceleration(action: Any, scale: float) -> np.ndarray:
    """Physical accelerations ``(n, 2)`` of an action: its first two entries per group/agent
    (an action space with gains appends them after the acceleration)."""
    a = np.asarray(action, dtype=float)
    width = a.shape[-1] if a.ndim else 1
    return a.reshape(-1, width)[:, :2] * scale


def run_episode(
    policy: Policy,
    env: Any,
    setting: str,
    seed: int,
    frame_sink: Callable[[np.ndarray], None] | None = None,
    frame_every: int = 1,
) -> dict[str, Any]:
    """One seeded episode; returns the per-step divergence and the summary numbers."""
    if setting == "single":
        env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    team = info if setting == "single" else _team_info(info)
    policy.reset(env, seed)
    scale = _max_accel(env)
    okey = ospa_key(env, setting)
    divs = [divergence_of(team)]
    ospas, efforts, t_pol, t_env = [], [], 0.0, 0.0
    near, spread = [], []
    ret, steps = 0.0, 0
    if frame_sink is not None:
        frame_sink(env.render())
    while True:
        if setting == "multi" and not env.agents:
            break
        if setting == "multi":
            # agents reported terminated in the last step leave: act for the alive ones only
            obs = {a: obs[a] for a in env.agents if a in obs}
        t0 = time.perf_counter()
        action = policy.act(obs, env)
        t1 = time.perf_counter()
        if setting == "single":
            obs, reward, term, trunc, info = env.step(action)
            team, ret = info, ret + float(reward)
            u = _acceleration(action, scale)
            done = term or trunc
        else:
            obs, rewards, _terms, _truncs, infos = env.step(action)
            team = _team_info(infos)
            ret += float(np.mean(list(rewards.values()))) if rewards else 0.0
            u = _acceleration(np.stack(list(action.values())), scale) if action else np.zeros(0)
            done = not env.agents
        t2 = time.perf_counter()
        t_pol += t1 - t0
        t_env += t2 - t1
        steps += 1
        efforts.append(float(np.mean(np.sum(u**2, axis=1))) if u.size else 0.0)
        divs.append(divergence_of(team))
        ospas.append(ospa_of(team, okey))
        n_m, s_m = physical_state(env)
        near.append(n_m)
        spread.append(s_m)
        if frame_sink is not None and steps % frame_every == 0:
            frame_sink(env.render())
        if done:
            break
    divs_arr = np.asarray(divs)
    return {
        "seed": seed,
        "steps": steps,
        "return": ret,
        "divergence": divs_arr.tolist(),
        "final_divergence": float(divs_arr[-1]),
        "integrated_divergence": float(np.nansum(divs_arr[1:]) * _dt(env)),
        "effort": float(np.mean(efforts)) if efforts else 0.0,
        "near_target": nanmean(near[-LAST_STEPS:]),
        "group_spread": nanmean(spread[-LAST_STEPS:]),
        "ospa": nanmean(ospas),
        "policy_ms": 1e3 * t_pol / max(steps, 1),
        "env_ms": 1e3 * t_env / max(steps, 1),
    }


# ------------------------------------------------------------------------------------ statistics
def mean_std_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float, float]:
    """Mean, sample std and the Student-t confidence interval of the mean of finite values."""
    from scipy import stats

    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return (math.nan,) * 4  # type: ignore[return-value]
    m = float(x.mean())
    if x.size == 1:
        return m, 0.0, m, m
    s = float(x.std(ddof=1))
    h = float(stats.t.ppf(0.5 + level / 2, x.size - 1)) * s / math.sqrt(x.size)
    return m, s, m - h, m + h


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return "n/a"
    if x == 0:
        return "0"
    if abs(x) >= 1e4 or abs(x) < 1e-3:
        return f"{x:.3e}"
    return f"{x:.4g}"


def _pct(mean_std: tuple[float, float]) -> str:
    m, sd = mean_std
    return "n/a" if not np.isfinite(m) else f"{100 * m:.0f}% ± {100 * sd:.0f}%"


def summarize(episodes: list[dict[str, Any]], threshold: float) -> dict[str, Any]:
    fin = mean_std_ci([e["final_divergence"] for e in episodes])
    integ = mean_std_ci([e["integrated_divergence"] for e in episodes])
    reached = [bool(np.nanmin(e["divergence"]) <= threshold) for e in episodes]
    return {
        "episodes": len(episodes),
        "final": fin,
        "integrated": integ,
        "reach_rate": float(np.mean(reached)),
        "effort": mean_std_ci([e["effort"] for e in episodes])[:2],
        "near_target": mean_std_ci([e.get("near_target", math.nan) for e in episodes])[:2],
        "group_spread": mean_std_ci([e.get("group_spread", math.nan) for e in episodes])[:2],
        "ospa": nanmean([e["ospa"] for e in episodes]),
        "policy_ms": float(np.mean([e["policy_ms"] for e in episodes])),
        "env_ms": float(np.mean([e["env_ms"] for e in episodes])),
        "return": mean_std_ci([e["return"] for e in episodes])[:2],
    }


def markdown_table(
    rows: list[tuple[str, str, dict[str, Any]]], thresholds: dict[str, float]
) -> str:
    head = (
        "| task | policy | episodes | final divergence (mean ± std) | 95% CI | "
        "integrated divergence (mean ± std) | 95% CI | reached threshold | "
        "effort (m/s²)² | agents within 1 m of a target (last 20 steps) | "
        "group spread (m, last 20 steps) | OSPA (m) | policy ms/step | env ms/step | return |\n"
        "| --- | --- |" + " ---: |" * 13 + "\n"
    )
    lines = []
    for task, pol, s in rows:
        f, i = s["final"], s["integrated"]
        lines.append(
            f"| {task} | {pol} | {s['episodes']} | {_fmt(f[0])} ± {_fmt(f[1])} | "
            f"[{_fmt(f[2])}, {_fmt(f[3])}] | {_fmt(i[0])} ± {_fmt(i[1])} | "
            f"[{_fmt(i[2])}, {_fmt(i[3])}] | {100 * s['reach_rate']:.0f}% | "
            f"{_fmt(s['effort'][0])} | {_pct(s['near_target'])} | "
            f"{_fmt(s['group_spread'][0])} ± {_fmt(s['group_spread'][1])} | "
            f"{_fmt(s['ospa'])} | {s['policy_ms']:.2f} | "
            f"{s['env_ms']:.2f} | {_fmt(s['return'][0])} ± {_fmt(s['return'][1])} |"
        )
    notes = "\n".join(f"- threshold for {task}: D <= {_fmt(th)}" for task, th in thresholds.items())
    return head + "\n".join(lines) + "\n\n" + notes + "\n"


def paired_comparison(
    episodes: dict[str, list[dict[str, Any]]], reference: str
) -> list[dict[str, Any]]:
    """Paired (same-seed) differences ``reference - other`` of the final and integrated
    divergence, for every other policy of one task.

    Per metric: the mean difference, its 95% Student-t interval, the relative difference (to
    the other policy's mean), the share of seeds where ``reference`` is lower (better) and the
    two-sided paired t-test p-value. Episodes are matched by seed (the seeds both ran).
    """
    from scipy import stats

    ref = {e["seed"]: e for e in episodes[reference]}
    out = []
    for other, eps in episodes.items():
        if other == reference:
            continue
        pairs = [(ref[e["seed"]], e) for e in eps if e["seed"] in ref]
        row: dict[str, Any] = {"reference": reference, "other": other, "pairs": len(pairs)}
        for key in ("final_divergence", "integrated_divergence"):
            a = np.array([p[0][key] for p in pairs], dtype=float)
            b = np.array([p[1][key] for p in pairs], dtype=float)
            ok = np.isfinite(a) & np.isfinite(b)
            a, b = a[ok], b[ok]
            d = a - b
            m, _, lo, hi = mean_std_ci(d)
            p_value = (
                float(stats.ttest_rel(a, b).pvalue)
                if d.size > 1 and np.any(d != d[0])
                else math.nan
            )
            row[key] = {
                "mean_diff": m,
                "ci": (lo, hi),
                "relative": m / float(np.mean(b)) if b.size and np.mean(b) != 0 else math.nan,
                "better_share": float(np.mean(d < 0)) if d.size else math.nan,
                "p_value": p_value,
            }
        out.append(row)
    return out


def paired_markdown(paired: dict[str, list[dict[str, Any]]]) -> str:
    """The paired comparisons as a Markdown table."""
    lines = [
        "| task | reference − other | seeds | final: mean diff [95% CI] | rel. | ref. better | p | "
        "integrated: mean diff [95% CI] | rel. | ref. better | p |",
        "| --- | --- |" + " ---: |" * 9,
    ]
    for task, rows in paired.items():
        for r in rows:
            cells = []
            for key in ("final_divergence", "integrated_divergence"):
                c = r[key]
                cells.append(
                    f"{_fmt(c['mean_diff'])} [{_fmt(c['ci'][0])}, {_fmt(c['ci'][1])}] | "
                    f"{100 * c['relative']:+.1f}% | {100 * c['better_share']:.0f}% | "
                    f"{c['p_value']:.2g}"
                )
            lines.append(
                f"| {task} | {r['reference']} − {r['other']} | {r['pairs']} | "
                + " | ".join(cells)
                + " |"
            )
    return (
        "\n".join(lines)
        + "\n\nPaired over the same seeds; negative differences: the reference has the lower "
        "(better) divergence; p: two-sided paired t-test.\n"
    )


# ------------------------------------------------------------------------------------ plots
def mean_band(eps: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-step mean and 10th / 90th percentiles of the episodes' divergence (NaN-padded)."""
    n = max(len(e["divergence"]) for e in eps)
    arr = np.full((len(eps), n), np.nan)
    for k, e in enumerate(eps):
        d = np.asarray(e["divergence"], dtype=float)
        arr[k, : d.size] = d
    mean, lo, hi = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    for j in range(n):
        col = arr[:, j][np.isfinite(arr[:, j])]
        if col.size:
            mean[j], lo[j], hi[j] = col.mean(), *np.percentile(col, [10, 90])
    return mean, lo, hi


def _save_figure(fig: Any, path: Path, title: str | None = None) -> None:
    """Title (optional), lay out, write ``path`` at 110 dpi and close ``fig``."""
    import matplotlib.pyplot as plt

    if title is not None:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _y_scale(ax: Any, values: Sequence[float]) -> None:
    finite = [v for v in values if np.isfinite(v)]
    if finite and min(finite) > 0:
        ax.set_yscale("log")
    elif finite:
        ax.set_yscale("symlog", linthresh=10.0)


def plot_divergence(
    results: dict[str, dict[str, list[dict[str, Any]]]], dts: dict[str, float], path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(results)
    fig, axes = plt.subplots(1, len(tasks), figsize=(6.5 * len(tasks), 4.2), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for pol, eps in results[task].items():
            mean, lo, hi = mean_band(eps)
            t = np.arange(mean.size) * dts[task]
            (line,) = ax.plot(t, mean, label=f"{pol} (n={len(eps)})")
            ax.fill_between(t, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("true divergence D_t")
        ax.set_title(task, fontsize=9)
        _y_scale(ax, [v for eps in results[task].values() for e in eps for v in e["divergence"]])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save_figure(fig, path, "divergence vs time: mean over episodes, shaded 10th-90th percentile")


def plot_overlay(
    results: dict[str, dict[str, list[dict[str, Any]]]], dts: dict[str, float], path: Path
) -> None:
    """Every (task, policy) mean divergence curve in one panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.0, 4.6))
    means = []
    for task, pols in results.items():
        for pol, eps in pols.items():
            mean, _, _ = mean_band(eps)
            means.extend(mean.tolist())
            ax.plot(np.arange(mean.size) * dts[task], mean, label=f"{pol} on {task} (n={len(eps)})")
    _y_scale(ax, means)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("true divergence D_t (mean over episodes)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    _save_figure(fig, path)


def load_learning_curve(run: Path) -> dict[str, np.ndarray]:
    """Eval returns (``eval/evaluations.npz``) and training-episode returns (monitor csv).

    Both on one axis in the unit of ``train_ppo.py --total-timesteps`` (``config.json``'s
    ``timesteps_unit``): commander decisions (single agent; the monitor files of single envs
    count env steps, so they are divided by the run's ``action_repeat``; those of the native
    batched env count decisions) or, multi-agent, the run's unit (agent-slot steps; parallel-env
    steps for runs recorded before the batched envs; runs written before ``timesteps_unit``
    existed logged agent-slot samples, divided by the slots).
    """
    out: dict[str, np.ndarray] = {}
    cfg_path = run / "config.json"
    cfg = json.loads(cfg_path.read_text()) if cfg_path.exists() else {}
    repeat = int(cfg.get("action_repeat", 1) or 1)
    if cfg.get("vec_env") == "native":  # VecMonitor of the batched env counts decisions
        repeat = 1
    per_eval = 1
    if cfg.get("setting") == "multi-agent" and "timesteps_unit" not in cfg:
        copies = int((cfg.get("args") or {}).get("n_envs", 1) or 1)
        per_eval = max(1, int(cfg.get("num_envs", copies)) // copies)  # slots per env step
    npz = run / "eval" / "evaluations.npz"
    if npz.exists():
        d = np.load(npz)
        if d["timesteps"].size:
            out["eval_t"] = d["timesteps"] / per_eval
            out["eval_r"] = d["results"]
            if "final_divergence" in d and d["final_divergence"].size:
                out["eval_div"] = d["final_divergence"]
    mon = sorted((run / "monitor").glob("*.monitor.csv")) if (run / "monitor").exists() else []
    if mon:
        rs, ls, ts = [], [], []
        for f in mon:
            a = np.genfromtxt(f, delimiter=",", skip_header=2, ndmin=2)
            if a.size:
                rs.append(a[:, 0])
                ls.append(a[:, 1])
                ts.append(a[:, 2])
        if rs:
            r, length, t = (np.concatenate(v) for v in (rs, ls, ts))
            order = np.argsort(t)
            out["train_steps"] = np.cumsum(length[order]) / repeat  # env steps -> decisions
            out["train_r"] = r[order]
    return out


def budget_to_reach(
    timesteps: np.ndarray, returns: np.ndarray, target: float, *, tail: float = 0.5
) -> dict[str, float]:
    """Extrapolate a learning curve to the budget at which it would reach ``target``.

    Fits ``R(t) = a + b ln t`` by least squares to the mean evaluation return of the last
    ``tail`` fraction of the evaluations (at least 3 points) and solves ``R(t*) = target``:
    ``t* = exp((target - a) / b)``. The log-linear form is optimistic for a curve that
    flattens (it never saturates), so ``t*`` is a lower bound of what the trend asks for;
    ``t*_range`` uses the slope ``b +- 1`` standard error.

    Parameters
    ----------
    timesteps : (E,) evaluation times, in the run's unit; returns : (E,) or (E, n) their returns
    target : the return to reach (e.g. the reference controller's mean return)

    Returns
    -------
    dict with ``slope`` (return per e-fold of budget), ``slope_se``, ``last_t``, ``last_r``
    (the fit's value at the last evaluation), ``t_star`` and ``t_star_range`` (``inf`` where
    the fitted slope is not positive, 0 where the target is already reached).
    """
    t = np.asarray(timesteps, dtype=np.float64)
    r = np.asarray(returns, dtype=np.float64)
    r = r.mean(axis=1) if r.ndim == 2 else r
    if t.shape != r.shape or t.size < 3 or np.any(t <= 0):
        raise ValueError("need >= 3 evaluations at positive timesteps, one return (row) each")
    n = max(3, int(np.ceil(tail * t.size)))
    x, y = np.log(t[-n:]), r[-n:]
    A = np.stack([np.ones_like(x), x], axis=1)
    (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - A @ np.array([a, b])
    dof = max(n - 2, 1)
    se = float(np.sqrt(resid @ resid / dof / np.sum((x - x.mean()) ** 2)))
    last = float(a + b * x[-1])

    def solve(slope: float) -> float:
        if last >= target:
            return 0.0
        if slope <= 0:
            return float("inf")
        return float(t[-1] * np.exp((target - last) / slope))

    return {
        "slope": float(b),
        "slope_se": se,
        "last_t": float(t[-1]),
        "last_r": last,
        "target": float(target),
        "t_star": solve(float(b)),
        "t_star_range": [solve(float(b) + se), solve(float(b) - se)],
    }


def extrapolation(
    results: dict[str, dict[str, list[dict[str, Any]]]], runs: dict[str, Path], label: str
) -> dict[str, Any]:
    """:func:`budget_to_reach` of every run's evaluation curve to the mean return of policy
    ``label`` on the first task that has it (``ValueError`` if none does)."""
    tasks = [t for t, d in results.items() if label in d]
    if not tasks:
        raise ValueError(f"--extrapolate-to {label!r}: no task was evaluated with that policy")
    target = float(np.mean([e["return"] for e in results[tasks[0]][label]]))
    out: dict[str, Any] = {"reference": label, "task": tasks[0], "runs": {}}
    for name, run in runs.items():
        c = load_learning_curve(run)
        if "eval_t" in c and c["eval_t"].size >= 3:
            out["runs"][name] = budget_to_reach(c["eval_t"], c["eval_r"], target)
    return out


def extrapolation_markdown(ex: dict[str, Any]) -> str:
    """The :func:`extrapolation` as a Markdown table."""
    lines = [
        f"Budget at which each learning curve would reach {ex['reference']}'s mean return on "
        f"{ex['task']}: ``R = a + b ln t`` fitted to the last half of its evaluations "
        "(``budget_to_reach``; optimistic for a flattening curve).",
        "",
        "| run | last evaluation at | fitted return there | target return | slope per e-fold "
        "(± s.e.) | budget to reach it [slope ± s.e.] |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]

    def budget(t: float) -> str:
        return "never (no rising trend)" if np.isinf(t) else _fmt(t)

    for name, b in ex["runs"].items():
        lo, hi = b["t_star_range"]
        lines.append(
            f"| {name} | {_fmt(b['last_t'])} | {_fmt(b['last_r'])} | {_fmt(b['target'])} | "
            f"{_fmt(b['slope'])} ± {_fmt(b['slope_se'])} | {budget(b['t_star'])} "
            f"[{budget(lo)}, {budget(hi)}] |"
        )
    return "\n".join(lines) + "\n"


CURVE_X_LABEL = "training timesteps (single agent: decisions; multi-agent: each run's unit)"


def plot_learning_curves(runs: dict[str, Path], path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = {k: load_learning_curve(v) for k, v in runs.items()}
    curves = {k: v for k, v in curves.items() if v}
    if not curves:
        return False
    has_div = any("eval_div" in c for c in curves.values())
    fig, axes = plt.subplots(
        1, 2 if has_div else 1, figsize=(11 if has_div else 6, 4), squeeze=False
    )
    ax = axes[0, 0]
    for name, c in curves.items():
        if "train_r" in c:
            r = c["train_r"]
            w = max(1, min(20, r.size // 5))
            smooth = np.convolve(r, np.ones(w) / w, mode="valid")
            ax.plot(
                c["train_steps"][w - 1 :], smooth, alpha=0.6, label=f"{name}: training episodes"
            )
        if "eval_t" in c:
            m, s = c["eval_r"].mean(1), c["eval_r"].std(1)
            (ln,) = ax.plot(c["eval_t"], m, marker="o", ms=3, label=f"{name}: evaluation")
            ax.fill_between(c["eval_t"], m - s, m + s, color=ln.get_color(), alpha=0.2)
    ax.set_xlabel(CURVE_X_LABEL)
    ax.set_ylabel("episode return (training reward)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if has_div:
        ax = axes[0, 1]
        for name, c in curves.items():
            if "eval_div" in c:
                d = c["eval_div"]
                ax.plot(c["eval_t"], np.nanmean(d, 1), marker="o", ms=3, label=name)
        ax.set_xlabel(CURVE_X_LABEL)
        ax.set_ylabel("final divergence (evaluation)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save_figure(fig, path, "PPO learning curve")
    return True


# ------------------------------------------------------------------------------------ video
def _downscale(frame: np.ndarray, max_side: int) -> np.ndarray:
    h, w = frame.shape[:2]
    k = max(1, math.ceil(max(h, w) / max_side))
    return np.ascontiguousarray(frame[::k, ::k])


def record_video(
    policy: Policy,
    task: Task,
    seed: int,
    path: Path,
    *,
    max_side: int,
    fps: int,
    frame_every: int,
) -> Path | None:
    from rfs_swarm_env.render.video import VideoWriter

    try:
        env = task.make(render_mode="rgb_array", render_size=max_side)
    except TypeError:  # an env without render_width / render_height
        env = task.make(render_mode="rgb_array")
    try:
        with VideoWriter(path, fps=fps, quality=5) as video:
            run_episode(
                policy,
                env,
                task.setting,
                seed,
                frame_sink=lambda f: video.append(_downscale(np.asarray(f), max_side)),
                frame_every=frame_every,
            )
    finally:
        env.close()
    return path


# ------------------------------------------------------------------------------------ main
POLICY_HELP = """\
policy kinds (--policy [LABEL=]KIND[:ARG], repeatable; default: mpc, zero, random):
  ppo:RUN       a train_ppo.py model: RUN is its output folder (model.zip, vecnormalize.pkl,
                config.json; RUN/best works too) or a .zip; single- or multi-agent as trained
  rllib:DIR     a train_rllib.py result: DIR is its --checkpoint-dir (checkpoint/ and
                config.json) or the checkpoint folder; multi- or single-agent as trained
  mpc[:JSON]    rfs_swarm_env.RFSMPCPolicy(env, **JSON) (single agent)
  dmpc[:JSON]   DecentralizedRFSMPCPolicy(env, **JSON) (multi-agent)
  dgrad[:JSON]  DensityGradientPolicy(env, **JSON) (multi-agent: each agent descends the
                gradient of its own divergence)
  zero          zero control: env.unwrapped.zero_action() when the env defines it (zero
                acceleration and zero gains in every action space), else all zeros
  random        uniform random actions from the action space, seeded per episode

extras: plots need the 'plot' extra (--no-plots skips them), videos 'video' (--no-video),
ppo: policies 'train', rllib: policies 'rllib'; all are checked before the first episode.
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=POLICY_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", action="append", default=[], help="ID[@JSON] (single agent)")
    p.add_argument(
        "--parallel-task", action="append", default=[], help="MODULE:FUNCTION[@JSON] (multi-agent)"
    )
    p.add_argument(
        "--policy",
        action="append",
        default=[],
        help="[LABEL=]KIND[:ARG] with KIND one of ppo:RUN, rllib:DIR, mpc, dmpc, dgrad, zero, "
        "random (see below)",
    )
    p.add_argument("--episodes", type=int, default=20, help="episodes per policy and task")
    p.add_argument(
        "--policy-episodes",
        action="append",
        default=[],
        help="LABEL=N: fewer episodes for a slow policy (stated in the table)",
    )
    p.add_argument("--seed", type=int, default=1000, help="episode i uses seed SEED + i")
    p.add_argument("--threshold", type=float, default=None, help="absolute divergence threshold")
    p.add_argument(
        "--threshold-rel",
        type=float,
        default=0.65,
        help="threshold = this x median initial divergence (when --threshold is not given)",
    )
    p.add_argument("--out", type=Path, default=Path("eval_out"))
    p.add_argument("--runs", nargs="*", default=None, help="run folders for the learning curve")
    p.add_argument(
        "--extrapolate-to",
        default=None,
        metavar="LABEL",
        help="fit each learning curve's tail (return vs ln budget, budget_to_reach) and report "
        "the budget at which it would reach LABEL's mean return on the first task",
    )
    p.add_argument("--no-video", action="store_true", help="skip the videos")
    p.add_argument(
        "--no-plots", action="store_true", help="skip the divergence and learning-curve plots"
    )
    p.add_argument("--video-size", type=int, default=320, help="max video side, px")
    p.add_argument("--video-fps", type=int, default=15)
    p.add_argument("--video-every", type=int, default=2, help="record every n-th step")
    p.add_argument("--name", default="results", help="basename of the table/json/plots")
    p.add_argument(
        "--overlay",
        action="store_true",
        help="also plot every task's and policy's mean divergence in one panel (NAME_overlay.png)",
    )
    p.add_argument(
        "--paired",
        default=None,
        metavar="LABEL",
        help="also tabulate same-seed differences of LABEL against every other policy",
    )
    return p


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        raise SystemExit("--episodes must be >= 1")
    tasks = [parse_task(t, "single") for t in args.task] + [
        parse_task(t, "multi") for t in args.parallel_task
    ]
    if not tasks:
        tasks = [parse_task("RFSSwarm-v0", "single")]
    specs = [parse_policy(s) for s in (args.policy or ["mpc", "zero", "random"])]
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise SystemExit(f"--policy: duplicate labels {labels}; name them LABEL=KIND")
    n_eps: dict[str, int] = {}
    for item in args.policy_episodes:
        lab, _, n = item.partition("=")
        if lab not in labels or not n.isdigit() or int(n) < 1:
            raise SystemExit(
                f"--policy-episodes: expected LABEL=N with a known label, got {item!r}"
            )
        n_eps[lab] = int(n)
    if args.paired is not None and args.paired not in labels:
        raise SystemExit(f"--paired: unknown policy label {args.paired!r} (labels: {labels})")
    needed = []  # the extras this command line needs, checked before any episode runs
    if any(s.kind == "ppo" for s in specs):
        needed.append(("train", "evaluate.py --policy ppo:..."))
    if any(s.kind == "rllib" for s in specs):
        needed.append(("rllib", "evaluate.py --policy rllib:..."))
    if not args.no_plots:
        needed.append(("plot", "evaluate.py's plots (--no-plots skips them)"))
    if not args.no_video:
        needed.append(("video", "evaluate.py's videos (--no-video skips them)"))
    for extra, purpose in needed:
        message = missing_extra(extra, purpose)
        if message is not None:
            raise SystemExit(message)
    policies = {s.label: build_policy(s) for s in specs}
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)

    results: dict[str, dict[str, list[dict[str, Any]]]] = {}
    thresholds: dict[str, float] = {}
    dts: dict[str, float] = {}
    rows: list[tuple[str, str, dict[str, Any]]] = []
    timings: dict[str, float] = {}
    for task in tasks:
        env = task.make()
        dts[task.label] = _dt(env)
        results[task.label] = {}
        for label, pol in policies.items():
            if task.setting not in pol.settings:
                continue
            n = n_eps.get(label, args.episodes)
            t0 = time.perf_counter()
            eps = [run_episode(pol, env, task.setting, args.seed + i) for i in range(n)]
            timings[f"{task.label} / {label}"] = time.perf_counter() - t0
            results[task.label][label] = eps
            print(
                f"{task.label} / {label}: {n} episodes in {timings[f'{task.label} / {label}']:.1f}"
                f" s, final divergence {nanmean([e['final_divergence'] for e in eps]):.4g}",
                flush=True,
            )
        env.close()
        if not results[task.label]:
            del results[task.label]
            continue
        if args.threshold is not None:
            thresholds[task.label] = args.threshold
        else:
            init = [e["divergence"][0] for eps in results[task.label].values() for e in eps]
            thresholds[task.label] = args.threshold_rel * float(np.nanmedian(init))
        for label, eps in results[task.label].items():
            rows.append((task.label, label, summarize(eps, thresholds[task.label])))

    table = markdown_table(rows, thresholds)
    paired: dict[str, list[dict[str, Any]]] = {}
    if args.paired is not None:
        paired = {
            t: paired_comparison(d, args.paired) for t, d in results.items() if args.paired in d
        }
        table += "\n" + paired_markdown(paired)
    runs = {}
    if args.runs is not None:
        runs = {Path(r).name: Path(r) for r in args.runs}
    else:
        for spec in specs:
            if spec.kind == "ppo" and spec.arg:
                p = Path(spec.arg)
                runs[spec.label] = p.parent if p.suffix == ".zip" else p
    extra: dict[str, Any] = {}
    if args.extrapolate_to is not None:
        extra["extrapolation"] = extrapolation(results, runs, args.extrapolate_to)
        table += "\n" + extrapolation_markdown(extra["extrapolation"])
    (out / f"{args.name}.md").write_text(table)
    summary = {
        "command": ["evaluate.py", *(argv if argv is not None else sys.argv[1:])],
        "seeds": [args.seed, args.seed + args.episodes - 1],
        "thresholds": thresholds,
        "timings_s": timings,
        "versions": versions(),
        "summary": [{"task": t, "policy": p, **s} for t, p, s in rows],
        "paired": paired,
        "episodes": {t: dict(d.items()) for t, d in results.items()},
        **extra,
    }
    (out / f"{args.name}.json").write_text(json.dumps(summary, indent=1, default=float))
    if results and not args.no_plots:
        plot_divergence(results, dts, out / f"{args.name}_divergence.png")
        if args.overlay:
            plot_overlay(results, dts, out / f"{args.name}_overlay.png")
    if runs and not args.no_plots:
        plot_learning_curves(runs, out / f"{args.name}_learning_curve.png")
    if not args.no_video:
        # one video per policy: on the first task of its setting
        firsts = {t.setting: t for t in reversed(tasks)}
        for task in firsts.values():
            for label, pol in policies.items():
                if task.setting not in pol.settings:
                    continue
                safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in label)
                tsafe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in task.target)
                record_video(
                    pol,
                    task,
                    args.seed,
                    out / "videos" / f"{tsafe}_{safe}.mp4",
                    max_side=args.video_size,
                    fps=args.video_fps,
                    frame_every=args.video_every,
                )
    print(table)
    return summary


if __name__ == "__main__":
    main()
