#!/usr/bin/env python
"""Train a PPO baseline on the swarm envs: the commander (Gymnasium) or the agents (PettingZoo).

Single agent (the commander: one acceleration per group) with the defaults, which reproduce the
committed run ``docs/results/ppo_rfsswarm_b`` (``docs/results/README.md``: 500k decisions,
about 16 minutes on a shared 2-core CPU)::

    python baselines/train_ppo.py --out runs/ppo

The defaults train on ``RFSSwarmGroundTruth-v0`` (same dynamics, births, deaths and observation
layout as ``RFSSwarm-v0``, but the commander sees the true group statistics, which runs ~6x
faster than the central GM-PHD filter) with a denser reward (soft-min attraction weight 1 instead
of 0.05), each decision held for 5 steps; ``baselines/evaluate.py`` then evaluates on the
unmodified ``RFSSwarm-v0``. Any registered variant and config works, e.g. directly on the
observer task::

    python baselines/train_ppo.py --env RFSSwarm-v0 --env-kwargs '{}' --out runs/ppo_central

Multi-agent (parameter-shared PPO: every agent is one slot of
:class:`rfs_swarm_env.envs.sb3.ParallelSlotVecEnv` over ``rfs_swarm_env.envs.pettingzoo_env``)::

    python baselines/train_ppo.py --multi-agent --env-kwargs '{"n_agents": 20}' --out runs/ppo_ma

The shared team reward (minus the whole swarm's divergence) hardly tells one agent among 20
what its own action did; the committed run that learns (``docs/results/ppo_ma_n20_diff``)
trains on the per-agent difference reward, with fewer slots and large minibatches::

    python baselines/train_ppo.py --multi-agent --env-kwargs '{"n_agents": 20,
        "team_reward": "difference", "reward": {"attraction_weight": 1.0},
        "observer": {"mode": "per_agent"}}' --out runs/ppo_ma_diff --n-envs 1 --n-slots 64 \
        --n-steps 256 --batch-size 2048 --n-epochs 5 --learning-rate 3e-4 --gamma 0.95 \
        --time-budget-min 19

(``baselines/evaluate.py`` evaluates it on the default reward; see ``docs/results/README.md``)

Everything lands in ``--out``:

=========================  =================================================================
``model.zip``              final PPO model (``PPO.load``)
``vecnormalize.pkl``       observation/reward normalisation statistics (``VecNormalize.load``)
``config.json``            command line, resolved env config, hyper-parameters, versions,
                           wall clock, timesteps, final evaluation
``best/best_model.zip``    best model of the periodic evaluation (+ ``vecnormalize.pkl``)
``eval/evaluations.npz``   the evaluation log: ``timesteps``, ``results`` (returns),
                           ``ep_lengths``, ``final_divergence`` (per evaluation, per episode)
``checkpoints/``           periodic checkpoints (model + VecNormalize)
``monitor/``               SB3 Monitor csv files of the training envs (single agent)
``tb/``                    TensorBoard logs (``tensorboard --logdir OUT/tb``)
=========================  =================================================================

Vector envs (``--vec-env``). ``native`` (the default where it exists) steps the ``--n-envs``
swarms in one batched simulator: single agent, ``RFSSwarmVectorEnv`` through
:class:`rfs_swarm_env.envs.sb3_vector.SB3VectorEnv` (every registered id); multi-agent,
:class:`rfs_swarm_env.envs.multiagent_vector.RFSSwarmMultiAgentVectorEnv`
through :class:`rfs_swarm_env.envs.sb3_agents.AgentSlotVecEnv` (the default
``--parallel-env``). ``dummy`` (and ``subproc``, single agent) loops over single envs as
before; the committed runs of ``docs/results`` used it.

Units. ``--total-timesteps``, ``--eval-freq`` and ``--checkpoint-freq`` count SB3's samples,
summed over the ``--n-envs`` copies:

* single agent: **decisions** of the commander (each held for ``--action-repeat`` env steps, so
  env steps = decisions x action repeat);
* multi-agent: **agent-slot steps** (one env step of one swarm is ``--n-slots`` samples, the
  unit SB3's progress bar shows).

Training stops at the budget: it runs whole rollouts of ``--n-steps`` x copies, so the budget is
rounded down to a whole number of rollouts (and ``--n-steps`` shrunk when one rollout would
exceed it); both are printed and recorded in ``config.json`` (``timesteps_unit``,
``timesteps_requested``, ``timesteps_trained``, ``env_steps_trained``, ``agent_slot_steps``).
The learning curve of ``evaluate.py`` uses the same unit. ``--time-budget-min`` stops earlier on
wall clock (the model is saved as usual). Needs the ``train`` extra.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from rfs_swarm_env.envs._common import as_action_repeat, repeat_step

DEFAULT_ENV = "RFSSwarmGroundTruth-v0"
# a denser training reward: the soft-min attraction term of RFSSwarm-v0 (weight 0.05) is too weak a
# signal for PPO far from the targets (docs/results/README.md); the evaluation uses the default
DEFAULT_ENV_KWARGS = '{"reward": {"attraction_weight": 1.0}}'
DEFAULT_PARALLEL = "rfs_swarm_env:parallel_env"
RUNTIME_PACKAGES = ("torch", "gymnasium", "pettingzoo", "numpy", "scipy", "numba")
"""The packages below the trainer whose versions every training run records."""
VERSION_PACKAGES = ("rfs_swarm_env", "stable_baselines3", *RUNTIME_PACKAGES)


# ------------------------------------------------------------------------------------ helpers
def versions(packages: Sequence[str] = VERSION_PACKAGES) -> dict[str, str]:
    """Versions of Python and of ``packages`` (default: those of a PPO run)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in packages:
        try:
            mod = importlib.import_module(name)
            out[name] = str(getattr(mod, "__version__", "unknown"))
        except ImportError:
            out[name] = "not installed"
    return out


def utc_timestamp() -> str:
    """Now in UTC, ISO 8601 to the second (``config.json``'s ``started`` / ``finished``)."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def command_line(argv: Sequence[str] | None, script: str) -> list[str]:
    """The recorded command: this process' own when ``argv`` is None, else ``[script, *argv]``."""
    return [sys.executable, *sys.argv] if argv is None else [script, *argv]


def parse_json_object(text: str, option: str) -> dict[str, Any]:
    """Parse ``text`` as a JSON object (for ``--env-kwargs`` etc.), naming ``option`` on error."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SystemExit(f"{option}: not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise SystemExit(f"{option}: expected a JSON object, got {type(value).__name__}")
    return value


def load_factory(spec: str) -> Callable[..., Any]:
    """``"module:function"`` -> the function (e.g. ``rfs_swarm_env:parallel_env``)."""
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise SystemExit(f"--parallel-env: expected 'module:function', got {spec!r}")
    return getattr(importlib.import_module(module), attr)


def ensure_registered(env_id: str) -> None:
    """Import the package that registers ``env_id`` (``pkg:Id`` or the rfs_swarm_env envs)."""
    if ":" in env_id:
        return
    try:
        importlib.import_module("rfs_swarm_env.envs.registration")
    except ImportError:
        pass


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    return repr(x)


def env_config_dict(env: Any) -> dict[str, Any] | None:
    """The env's resolved configuration (``env.unwrapped.config.to_dict()``) when it has one."""
    base = getattr(env, "unwrapped", env)
    cfg = getattr(base, "config", None)
    if cfg is None:
        return None
    to_dict = getattr(cfg, "to_dict", None)
    return _jsonable(to_dict()) if callable(to_dict) else _jsonable(repr(cfg))


class ActionRepeat(gym.Wrapper):
    """Apply each action for ``repeat`` env steps (summing the rewards; stops at episode end).

    The policy then decides at ``1 / (repeat dt)`` Hz; ``info`` is the last step's.
    """

    def __init__(self, env: gym.Env, repeat: int) -> None:
        super().__init__(env)
        self.repeat = as_action_repeat(repeat, "repeat")

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        return repeat_step(self.env, action, self.repeat)


# --------------------------------------------------------------------------- CLI definition
PPO_OPTIONS: dict[str, tuple[type, float, str]] = {
    "learning_rate": (float, 2e-4, "Adam step size"),
    "n_epochs": (int, 10, "passes over each rollout"),
    "gamma": (float, 0.99, "discount per decision"),
    "gae_lambda": (float, 0.95, "GAE lambda"),
    "clip_range": (float, 0.2, "clip range of the probability ratio"),
    "ent_coef": (float, 0.0, "entropy bonus coefficient"),
    "vf_coef": (float, 0.5, "value loss coefficient"),
    "max_grad_norm": (float, 0.5, "gradient norm clip"),
    "sde_sample_freq": (int, -1, "gSDE noise resampling period in steps (-1: per rollout)"),
}
"""The SB3 ``PPO`` keywords this script passes through unchanged: ``(type, default, help)``
of the option ``--learning-rate`` etc. (``n_steps``, ``batch_size`` and the policy's are
adjusted to the run and declared one by one)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    g = p.add_argument_group("task")
    g.add_argument("--env", default=DEFAULT_ENV, help="Gymnasium env id (single agent)")
    g.add_argument("--env-kwargs", default=DEFAULT_ENV_KWARGS, help="JSON object of env kwargs")
    g.add_argument(
        "--multi-agent",
        action="store_true",
        help="parameter-shared PPO on the PettingZoo parallel env (through ParallelSlotVecEnv)",
    )
    g.add_argument(
        "--parallel-env", default=DEFAULT_PARALLEL, help="'module:function' of the parallel env"
    )
    g.add_argument(
        "--n-slots", type=int, help="agent slots per env (default: all its possible agents)"
    )
    g = p.add_argument_group("training")
    g.add_argument(
        "--total-timesteps",
        type=int,
        default=500_000,
        help="training budget, summed over the env copies: single agent, commander decisions "
        "(x --action-repeat = env steps); multi-agent, parallel-env steps",
    )
    g.add_argument(
        "--n-envs", type=int, default=2, help="parallel env copies (make_vec_env / slot copies)"
    )
    g.add_argument(
        "--vec-env",
        choices=("auto", "native", "dummy", "subproc"),
        default="auto",
        help="single agent: 'native' steps the --n-envs swarms in one batched simulator "
        "(RFSSwarmVectorEnv through SB3VectorEnv); 'dummy'/'subproc' loop over single envs "
        "(SB3's DummyVecEnv / SubprocVecEnv); 'auto': native where the env id has a "
        "vector_entry_point",
    )
    g.add_argument("--subproc", action="store_true", help="same as --vec-env subproc")
    g.add_argument("--seed", type=int, default=0, help="seed of PPO and of the envs")
    g.add_argument("--device", default="cpu", help="torch device")
    g.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads")
    g.add_argument("--out", type=Path, default=Path("runs/ppo"), help="output folder")
    g = p.add_argument_group("PPO hyper-parameters")
    g.add_argument(
        "--n-steps", type=int, default=512, help="rollout length per env copy (vec-env steps)"
    )
    g.add_argument("--batch-size", type=int, default=128, help="minibatch size (samples)")
    for name, (kind, default, text) in PPO_OPTIONS.items():
        g.add_argument("--" + name.replace("_", "-"), type=kind, default=default, help=text)
    g.add_argument("--net-arch", default="64,64", help="hidden layer sizes, comma separated")
    g.add_argument("--log-std-init", type=float, default=-0.5)
    g.add_argument(
        "--use-sde", action="store_true", help="generalized state-dependent exploration (gSDE)"
    )
    g.add_argument(
        "--action-repeat",
        type=int,
        default=None,
        help="hold each action for this many env steps (single agent only; default 5; "
        "evaluate.py holds them too)",
    )
    g.add_argument(
        "--norm-obs", action=argparse.BooleanOptionalAction, default=True, help="VecNormalize obs"
    )
    g.add_argument(
        "--norm-reward",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="VecNormalize rewards",
    )
    g = p.add_argument_group("evaluation, checkpoints, logging")
    g.add_argument(
        "--eval-freq",
        type=int,
        default=20_000,
        help="evaluate every this many timesteps (the unit of --total-timesteps)",
    )
    g.add_argument("--n-eval-episodes", type=int, default=5, help="episodes per evaluation")
    g.add_argument(
        "--checkpoint-freq",
        type=int,
        default=50_000,
        help="checkpoint every this many timesteps (the unit of --total-timesteps)",
    )
    g.add_argument(
        "--time-budget-min",
        type=float,
        default=None,
        help="stop training (and save as usual) after this many minutes of wall clock",
    )
    g.add_argument("--no-progress-bar", action="store_true", help="hide the progress bar")
    g.add_argument("--verbose", type=int, default=1, help="SB3 verbosity (0, 1, 2)")
    return p


# --------------------------------------------------------------------------- budget
TIMESTEP_UNITS = {"single": "decisions", "multi": "agent-slot steps"}
"""The unit of ``--total-timesteps``, ``--eval-freq`` and ``--checkpoint-freq`` per setting."""


def rollout_budget(total: int, n_steps: int, n_envs: int) -> tuple[int, int, list[str]]:
    """``(n_steps, budget, notes)``: a rollout length and a budget <= ``total`` timesteps.

    PPO trains on whole rollouts of ``n_steps x n_envs`` timesteps; the budget is rounded down to
    a whole number of them, and ``n_steps`` shrunk when a single rollout would exceed ``total``.
    ``notes`` say what changed.
    """
    if total < n_envs:
        raise SystemExit(
            f"--total-timesteps {total} is less than one step of each of the {n_envs} env copies"
        )
    notes = []
    if n_steps * n_envs > total:
        notes.append(
            f"--n-steps {n_steps} x {n_envs} copies exceeds --total-timesteps {total}: "
            f"--n-steps {total // n_envs} instead"
        )
        n_steps = total // n_envs
    rollout = n_steps * n_envs
    budget = (total // rollout) * rollout
    if budget < total:
        notes.append(
            f"training {budget} of the requested {total} timesteps (whole rollouts of {rollout})"
        )
    return n_steps, budget, notes


# --------------------------------------------------------------------------- environments
def vec_env_kind(args: argparse.Namespace) -> str:
    """The single-agent vector env of ``--vec-env`` (``auto``: native if the id has one)."""
    kind = "subproc" if args.subproc else args.vec_env
    if kind == "auto":
        ensure_registered(args.env)
        spec = gym.spec(args.env)
        kind = "native" if spec.vector_entry_point is not None else "dummy"
    return kind


def make_single_env(args: argparse.Namespace, n_envs: int, seed: int, monitor_dir: str | None):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    ensure_registered(args.env)
    repeat = args.action_repeat
    if vec_env_kind(args) == "native":
        from rfs_swarm_env.envs.sb3_vector import SB3VectorEnv

        native = gym.make_vec(
            args.env,
            num_envs=n_envs,
            vectorization_mode="vector_entry_point",
            **args.env_kwargs_dict,
        )
        venv = SB3VectorEnv(native, action_repeat=repeat)
        venv.seed(seed)
        filename = None  # training and evaluation envs wrapped alike (VecNormalize syncing)
        if monitor_dir is not None:
            os.makedirs(monitor_dir, exist_ok=True)
            filename = os.path.join(monitor_dir, "train")  # -> train.monitor.csv
        return VecMonitor(venv, filename=filename)
    cls = SubprocVecEnv if (vec_env_kind(args) == "subproc" and n_envs > 1) else DummyVecEnv
    kwargs = {"start_method": "forkserver"} if cls is SubprocVecEnv else None
    return make_vec_env(
        args.env,
        n_envs=n_envs,
        seed=seed,
        env_kwargs=dict(args.env_kwargs_dict),
        monitor_dir=monitor_dir,
        vec_env_cls=cls,
        vec_env_kwargs=kwargs,
        wrapper_class=(lambda env: ActionRepeat(env, repeat)) if repeat > 1 else None,
    )


def parallel_env_fn(args: argparse.Namespace) -> Callable[[], Any]:
    factory = load_factory(args.parallel_env)
    kwargs = dict(args.env_kwargs_dict)

    def make() -> Any:
        return factory(**kwargs)

    return make


def multi_vec_env_kind(args: argparse.Namespace) -> str:
    """The multi-agent vector env: ``native`` (the batched env) or ``dummy`` (slots over
    parallel envs); ``auto``: native with the default parallel env."""
    kind = args.vec_env
    if kind == "subproc" or args.subproc:
        raise SystemExit("--vec-env subproc is for the single-agent setting")
    if kind == "auto":
        kind = "native" if args.parallel_env == DEFAULT_PARALLEL else "dummy"
    if kind == "native" and args.parallel_env != DEFAULT_PARALLEL:
        raise SystemExit("--vec-env native needs the default --parallel-env")
    return kind


def make_multi_env(args: argparse.Namespace, n_copies: int, seed: int):
    if multi_vec_env_kind(args) == "native":
        from rfs_swarm_env.envs.multiagent_vector import RFSSwarmMultiAgentVectorEnv
        from rfs_swarm_env.envs.sb3_agents import AgentSlotVecEnv

        native = RFSSwarmMultiAgentVectorEnv(n_copies, **args.env_kwargs_dict)
        venv = AgentSlotVecEnv(native, n_slots=args.n_slots)
    else:
        from rfs_swarm_env.envs.sb3 import ParallelSlotVecEnv

        venv = ParallelSlotVecEnv([parallel_env_fn(args)] * n_copies, n_slots=args.n_slots)
    venv.seed(seed)
    return venv


# --------------------------------------------------------------------------- multi-agent rollout
def rollout_parallel(
    predict: Callable[[np.ndarray], np.ndarray],
    env: Any,
    seed: int,
    *,
    max_steps: int | None = None,
    on_step: Callable[[Any, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """One episode of a PettingZoo parallel env with a shared policy.

    ``predict`` maps stacked observations ``(n_alive, obs_dim)`` to actions ``(n_alive, ...)``.
    Returns the team return (sum over steps of the mean reward of the agents acting in that
    step), the length, and the per-step team info (the first agent's info of each step).
    """
    obs, infos = env.reset(seed=seed)
    ret, length, step_infos = 0.0, 0, []
    while env.agents and (max_steps is None or length < max_steps):
        names = list(env.agents)
        actions = predict(np.stack([obs[a] for a in names]))
        obs, rew, _term, _trunc, infos = env.step(dict(zip(names, actions, strict=True)))
        ret += float(np.mean([rew[a] for a in names if a in rew])) if rew else 0.0
        length += 1
        info = next(iter(infos.values()), {}) if infos else {}
        step_infos.append(info)
        if on_step is not None:
            on_step(env, info)
    return {"return": ret, "length": length, "infos": step_infos}


def ppo_predictor(model: Any, obs_rms: Any | None, clip_obs: float, epsilon: float):
    """Deterministic ``predict`` on raw stacked observations, normalised as in training."""

    def predict(obs: np.ndarray) -> np.ndarray:
        if obs_rms is not None:
            obs = np.clip(
                (obs - obs_rms.mean) / np.sqrt(obs_rms.var + epsilon), -clip_obs, clip_obs
            ).astype(np.float32)
        action, _ = model.predict(obs, deterministic=True)
        return action

    return predict


def nanmean(values: Sequence[float]) -> float:
    """Mean of the finite entries (NaN, without a warning, when there are none)."""
    arr = np.asarray(values, dtype=float)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else float("nan")


def divergence_of(info: dict[str, Any]) -> float:
    """The true divergence the env reports in ``info`` (NaN if it reports none)."""
    for key in ("divergence_truth", "divergence"):
        if key in info:
            return float(info[key])
    return float("nan")


# --------------------------------------------------------------------------- callbacks
def make_callbacks(args: argparse.Namespace, out: Path, eval_env: Any, per_step: int = 1):
    """Evaluation, checkpoint and time-budget callbacks.

    ``--eval-freq`` / ``--checkpoint-freq`` are in the unit of ``--total-timesteps`` (SB3
    samples: decisions, or agent-slot steps); a callback call is one vec-env step, i.e.
    ``per_step`` samples (the vec env's ``num_envs``).
    """
    slots = 1  # evaluation logs count SB3's samples, the unit of --total-timesteps
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback

    class DivergenceEvalCallback(EvalCallback):
        """EvalCallback that also records the true divergence at the end of each episode."""

        def __init__(self, *a: Any, **kw: Any) -> None:
            super().__init__(*a, **kw)
            self._final_div: list[float] = []
            self.evaluations_divergence: list[list[float]] = []

        def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
            super()._log_success_callback(locals_, globals_)
            if locals_["done"]:
                self._final_div.append(divergence_of(locals_["info"]))

        def _on_step(self) -> bool:
            evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
            self._final_div = []
            cont = super()._on_step()
            if evaluating:
                self.evaluations_divergence.append(list(self._final_div))
                self.logger.record("eval/final_divergence", nanmean(self._final_div))
                _save_eval_npz(self)
            return cont

    class TeamEvalCallback(EvalCallback):
        """Periodic evaluation of the shared policy on whole episodes of the parallel env."""

        def __init__(self, env_fn: Callable[[], Any], *a: Any, **kw: Any) -> None:
            super().__init__(*a, **kw)
            self.env_fn = env_fn
            self.evaluations_divergence: list[list[float]] = []

        def _init_callback(self) -> None:
            if self.best_model_save_path is not None:
                os.makedirs(self.best_model_save_path, exist_ok=True)

        def _on_step(self) -> bool:
            if not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
                return True
            vn = self.model.get_vec_normalize_env()
            predict = ppo_predictor(
                self.model,
                vn.obs_rms if vn is not None and vn.norm_obs else None,
                vn.clip_obs if vn is not None else 10.0,
                vn.epsilon if vn is not None else 1e-8,
            )
            env = self.env_fn()
            results = [
                rollout_parallel(predict, env, seed=args.seed + 10_000 + k)
                for k in range(self.n_eval_episodes)
            ]
            env.close()
            returns = [r["return"] for r in results]
            divs = [divergence_of(r["infos"][-1]) if r["infos"] else np.nan for r in results]
            self.evaluations_timesteps.append(self.num_timesteps // slots)  # samples
            self.evaluations_results.append(returns)
            self.evaluations_length.append([r["length"] for r in results])
            self.evaluations_divergence.append(divs)
            _save_eval_npz(self)
            mean_reward = float(np.mean(returns))
            self.last_mean_reward = mean_reward
            self.logger.record("eval/mean_reward", mean_reward)
            self.logger.record("eval/final_divergence", nanmean(divs))
            self.logger.record("eval/mean_ep_length", float(np.mean(self.evaluations_length[-1])))
            if self.verbose >= 1:
                print(
                    f"Eval agent-slot steps={self.num_timesteps // slots}, "
                    f"team return={mean_reward:.2f}, "
                    f"final divergence={nanmean(divs):.4g}"
                )
            if mean_reward > self.best_mean_reward:
                self.best_mean_reward = mean_reward
                if self.best_model_save_path is not None:
                    self.model.save(os.path.join(self.best_model_save_path, "best_model"))
                    if vn is not None:
                        vn.save(os.path.join(self.best_model_save_path, "vecnormalize.pkl"))
            return True

    def _save_eval_npz(cb: Any) -> None:
        np.savez(
            out / "eval" / "evaluations.npz",
            timesteps=np.asarray(cb.evaluations_timesteps),
            results=np.asarray(cb.evaluations_results),
            ep_lengths=np.asarray(cb.evaluations_length),
            final_divergence=np.asarray(cb.evaluations_divergence, dtype=float),
        )

    from stable_baselines3.common.callbacks import BaseCallback

    class BestVecNormalize(BaseCallback):
        """Saves the VecNormalize statistics next to ``best_model.zip`` (single agent)."""

        def _on_step(self) -> bool:
            vn = self.model.get_vec_normalize_env()
            if vn is not None:
                vn.save(str(out / "best" / "vecnormalize.pkl"))
            return True

    class WallClockBudget(BaseCallback):
        """Stops training once ``minutes`` of wall clock have passed (checked every step)."""

        def __init__(self, minutes: float) -> None:
            super().__init__()
            self.deadline = time.perf_counter() + 60.0 * minutes
            self.stopped_early = False

        def _on_step(self) -> bool:
            if time.perf_counter() > self.deadline:
                self.stopped_early = True
                return False
            return True

    eval_calls = max(1, args.eval_freq // per_step)
    ckpt_calls = max(1, args.checkpoint_freq // per_step)
    (out / "eval").mkdir(parents=True, exist_ok=True)
    if args.multi_agent:
        eval_cb: EvalCallback = TeamEvalCallback(
            parallel_env_fn(args),
            eval_env,
            n_eval_episodes=args.n_eval_episodes,
            eval_freq=eval_calls,
            log_path=None,
            best_model_save_path=str(out / "best"),
            deterministic=True,
            verbose=args.verbose,
        )
    else:
        eval_cb = DivergenceEvalCallback(
            eval_env,
            callback_on_new_best=BestVecNormalize(),
            n_eval_episodes=args.n_eval_episodes,
            eval_freq=eval_calls,
            log_path=str(out / "eval"),
            best_model_save_path=str(out / "best"),
            deterministic=True,
            verbose=args.verbose,
        )
    ckpt_cb = CheckpointCallback(
        save_freq=ckpt_calls,
        save_path=str(out / "checkpoints"),
        name_prefix="ppo",
        save_vecnormalize=True,
    )
    callbacks: list[BaseCallback] = [eval_cb, ckpt_cb]
    if args.time_budget_min is not None:
        callbacks.append(WallClockBudget(args.time_budget_min))
    return callbacks


# --------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> Path:
    """Train; returns the output folder."""
    args = build_parser().parse_args(argv)
    from rfs_swarm_env.utils.extras import missing_extra

    message = missing_extra("train", "train_ppo.py")
    if message is not None:
        raise SystemExit(message)
    args.env_kwargs_dict = parse_json_object(args.env_kwargs, "--env-kwargs")
    if args.action_repeat is None:
        args.action_repeat = 1 if args.multi_agent else 5
    elif args.multi_agent and args.action_repeat != 1:
        raise SystemExit("--action-repeat is for the single-agent setting only")
    for name in ("total_timesteps", "n_envs", "n_steps", "batch_size", "n_epochs", "action_repeat"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1")
    try:
        net_arch = [int(v) for v in args.net_arch.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(
            f"--net-arch: expected comma-separated ints, got {args.net_arch!r}"
        ) from None

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(max(1, args.torch_threads))
    set_random_seed(args.seed)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)

    if args.multi_agent:
        venv = make_multi_env(args, args.n_envs, args.seed)
        eval_venv = None
        probe = parallel_env_fn(args)()
        env_config = env_config_dict(probe)
        probe.close()
    else:
        venv = make_single_env(args, args.n_envs, args.seed, str(out / "monitor"))
        eval_venv = make_single_env(args, 1, args.seed + 10_000, None)
        probe = gym.make(args.env, **args.env_kwargs_dict)
        env_config = env_config_dict(probe)
        spec_kwargs = _jsonable(dict(probe.spec.kwargs)) if probe.spec is not None else {}
        probe.close()
    n_total = venv.num_envs  # SB3 samples per vec-env step (decisions or agent slots)
    slots = n_total // args.n_envs  # agent slots per swarm (1: single agent)
    n_steps, budget, notes = rollout_budget(args.total_timesteps, args.n_steps, n_total)
    for note in notes:
        print(f"note: {note}", flush=True)
    if args.eval_freq > budget:
        print(
            f"note: --eval-freq {args.eval_freq} > the budget {budget}: no periodic evaluation "
            "runs (best/ stays empty)",
            flush=True,
        )
    if args.norm_obs or args.norm_reward:
        venv = VecNormalize(
            venv, norm_obs=args.norm_obs, norm_reward=args.norm_reward, gamma=args.gamma
        )
        if eval_venv is not None:
            eval_venv = VecNormalize(
                eval_venv, training=False, norm_obs=args.norm_obs, norm_reward=False
            )
    if eval_venv is None:
        # the multi-agent evaluation runs whole parallel-env episodes itself (TeamEvalCallback)
        eval_venv = make_multi_env(args, 1, args.seed + 10_000)
    batch_size = min(args.batch_size, n_steps * n_total)
    hyper = {
        **{name: getattr(args, name) for name in PPO_OPTIONS},
        "n_steps": n_steps,
        "batch_size": batch_size,
        "use_sde": args.use_sde,
        "policy_kwargs": {
            "net_arch": {"pi": net_arch, "vf": net_arch},
            "log_std_init": args.log_std_init,
        },
    }
    model = PPO(
        "MlpPolicy",
        venv,
        seed=args.seed,
        device=args.device,
        tensorboard_log=str(out / "tb"),
        verbose=args.verbose,
        **hyper,
    )
    callbacks = make_callbacks(args, out, eval_venv, n_total)
    unit = TIMESTEP_UNITS["multi" if args.multi_agent else "single"]
    record: dict[str, Any] = {
        "command": command_line(argv, "train_ppo.py"),
        "args": _jsonable({k: v for k, v in vars(args).items() if k != "env_kwargs_dict"}),
        "setting": "multi-agent" if args.multi_agent else "single-agent",
        "env_id": None if args.multi_agent else args.env,
        "parallel_env": args.parallel_env if args.multi_agent else None,
        "env_kwargs": args.env_kwargs_dict,
        "env_config": env_config,
        "num_envs": n_total,
        "timesteps_unit": unit,
        "timesteps_requested": args.total_timesteps,
        "timesteps_budget": budget,
        "episode_steps": (env_config or {}).get("max_steps"),
        "ppo": _jsonable(hyper),
        "vecnormalize": {"norm_obs": args.norm_obs, "norm_reward": args.norm_reward},
        "action_repeat": args.action_repeat,
        "vec_env": multi_vec_env_kind(args) if args.multi_agent else vec_env_kind(args),
        "versions": versions(),
        "started": utc_timestamp(),
    }
    if not args.multi_agent:
        record["spec_kwargs"] = spec_kwargs
    (out / "config.json").write_text(json.dumps(record, indent=2))
    if args.verbose and slots > 1:
        print(
            f"training {budget} {unit} = {budget // n_total} steps of {args.n_envs} swarms x "
            f"{slots} agent slots",
            flush=True,
        )
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=budget,
        callback=callbacks,
        progress_bar=not args.no_progress_bar,
        tb_log_name="PPO",
    )
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    vn = model.get_vec_normalize_env()
    if vn is not None:
        vn.save(str(out / "vecnormalize.pkl"))
    eval_cb = callbacks[0]
    trained = int(model.num_timesteps)  # SB3 samples: the unit of --total-timesteps
    record.update(
        {
            "finished": utc_timestamp(),
            "wall_clock_s": round(wall, 1),
            "timesteps_trained": trained,
            # single agent: at most (an episode's last decision may be cut by its end)
            # single agent: env steps = decisions x action repeat (at most: an episode's last
            # decision may be cut by its end); multi-agent: steps of every swarm
            "env_steps_trained": trained * args.action_repeat if slots == 1 else trained // slots,
            "agent_slot_steps": int(model.num_timesteps),
            "stopped_by_time_budget": bool(getattr(callbacks[-1], "stopped_early", False)),
            "timesteps_per_s": round(trained / max(wall, 1e-9), 1),
            "last_eval": {
                "timesteps": int(eval_cb.evaluations_timesteps[-1])
                if eval_cb.evaluations_timesteps
                else None,
                "mean_return": float(np.mean(eval_cb.evaluations_results[-1]))
                if eval_cb.evaluations_results
                else None,
                "final_divergence": nanmean(eval_cb.evaluations_divergence[-1])
                if getattr(eval_cb, "evaluations_divergence", None)
                else None,
            },
        }
    )
    (out / "config.json").write_text(json.dumps(_jsonable(record), indent=2))
    venv.close()
    eval_venv.close()
    if args.verbose:
        print(f"saved {out / 'model.zip'} ({trained} {unit} in {wall:.0f} s)")
    return out


if __name__ == "__main__":
    main()
