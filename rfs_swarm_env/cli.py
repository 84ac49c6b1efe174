"""The ``rfs-swarm`` command line: run a demo episode and write its video, list environments.

Usage::

    rfs-swarm demo                                  # RFSSwarm-v0, best policy, swarm.mp4
    rfs-swarm demo --env-id RFSSwarmPaperCase2-v0 --policy zero --steps 30 --video out/case2.mp4
    rfs-swarm demo --set n_agents=300 --set observer=per_agent --heatmap
    rfs-swarm demo --no-video --episodes 3 --seed 1
    rfs-swarm info                                  # registered ids and key parameters
    rfs-swarm info RFSSwarm-v0                      # one environment's full configuration

``demo`` runs whole episodes (until termination, truncation or ``--steps``) with the best
available policy: :class:`rfs_swarm_env.RFSMPCPolicy` (receding-horizon RFS control) if it
can be imported, else the zero action; ``--policy`` picks one explicitly. Frames are rendered
with ``render_mode="rgb_array"`` and streamed to an mp4
(:class:`~rfs_swarm_env.render.renderer.VideoWriter`, the ``video`` extra), so memory does not grow
with the episode length; without a display this runs headless. The first run on a fresh install
also compiles the package's numba kernels (cached on disk afterwards); the demo says so when
that made the first step slow. Each episode prints one summary line; the exit status is 0 on
success, 2 for bad arguments (unknown id, configuration key or value), 1 if the requested
policy is unavailable.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["build_parser", "main", "make_policy", "run_demo", "zero_action"]

DEFAULT_ENV_ID = "RFSSwarm-v0"
POLICIES = ("auto", "mpc", "zero", "random")
PolicyFn = Callable[[np.ndarray], np.ndarray]

# Config attributes shown by ``rfs-swarm info``: (dotted path into SwarmConfig, label).
_KEY_PARAMETERS = (
    ("initial.n_agents", "n_agents"),
    ("groups.n_groups", "n_groups"),
    ("observer.mode", "observer"),
    ("reward.divergence", "divergence"),
    ("formation.preset", "formation"),
    ("dynamics.dt", "dt"),
    ("dynamics.max_accel", "max_accel"),
    ("dynamics.arena", "arena"),
    ("birth.enabled", "births"),
    ("birth.rate", "birth_rate"),
    ("survival.enabled", "deaths"),
    ("survival.survival_prob", "p_s"),
    ("sensing.detection_prob", "p_d"),
    ("sensing.sensing_range", "sensing_range"),
)


# ----------------------------------------------------------------------------- helpers
def _parse_value(text: str) -> Any:
    """JSON if it parses (numbers, booleans, lists, null), else the string itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        out[key.strip()] = _parse_value(value)
    return out


def _gymnasium() -> Any:
    """gymnasium, with this package's environments registered (idempotent)."""
    import gymnasium

    from rfs_swarm_env.envs.registration import register_envs

    register_envs()
    return gymnasium


def _registered_ids(gymnasium: Any) -> list[str]:
    ids = []
    for env_id, spec in gymnasium.registry.items():
        entry = spec.entry_point
        name = entry if isinstance(entry, str) else getattr(entry, "__module__", "")
        if str(name).startswith("rfs_swarm_env"):
            ids.append(env_id)
    return sorted(ids)


def _lookup(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def _describe_space(space: Any) -> str:
    """A one-line summary of a Box (shape, dtype, bounds) or the space's repr."""
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is None or high is None:
        return str(space)
    return (
        f"{type(space).__name__}(shape={space.shape}, dtype={space.dtype}, "
        f"low in [{np.min(low):g}, {np.max(low):g}], high in [{np.min(high):g}, {np.max(high):g}])"
    )


def zero_action(env: Any, agent: str | None = None) -> np.ndarray:
    """The "do nothing" action of ``env`` (or of ``agent`` of a PettingZoo env).

    ``env.unwrapped.zero_action()`` (``zero_action(agent)`` for an agent) when the env defines
    it: with gains in the action, zero control need not be the all-zero array. Otherwise the
    all-zero action (zero acceleration).
    """
    space = env.action_space if agent is None else env.action_space(agent)
    fn = getattr(getattr(env, "unwrapped", env), "zero_action", None)
    if callable(fn):
        if agent is None:
            value = fn()
        else:
            try:
                value = fn(agent)
            except TypeError:  # one zero action for every agent
                value = fn()
        return np.asarray(value, dtype=space.dtype).reshape(space.shape)
    return np.zeros(space.shape, dtype=space.dtype)


def make_policy(name: str, env: Any, seed: int | None = None) -> tuple[str, PolicyFn]:
    """The policy ``name`` for ``env`` as ``(resolved name, observation -> action)``.

    ``"auto"`` resolves to ``"mpc"`` when :class:`rfs_swarm_env.RFSMPCPolicy` can be
    imported and built for this environment, else to ``"zero"`` (:func:`zero_action`).
    ``"random"`` samples the action space (seeded with ``seed``).
    """
    if name not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {name!r}")
    space = env.action_space
    if name in ("auto", "mpc"):
        try:
            from rfs_swarm_env.control.policies import RFSMPCPolicy
        except ImportError as exc:
            if name == "mpc":
                raise RuntimeError(f"the MPC policy is not available: {exc}") from exc
        else:
            try:
                policy = RFSMPCPolicy(env)
            except Exception as exc:  # an env the MPC cannot drive: fall back to zero for auto
                if name == "mpc":
                    raise
                print(
                    f"note: RFSMPCPolicy unavailable for this env ({exc}); using zero action",
                    file=sys.stderr,
                )
            else:

                def mpc(obs: np.ndarray) -> np.ndarray:
                    action, _ = policy.predict(obs, deterministic=True)
                    return np.asarray(action, dtype=space.dtype)

                return "mpc", mpc
    if name == "random":
        space.seed(seed)
        return "random", lambda obs: space.sample()
    zero = zero_action(env)
    return "zero", lambda obs: zero


# ----------------------------------------------------------------------------- demo
def _zero_control_divergence(
    env_id: str, kwargs: dict[str, Any], seed: int | None, steps: int
) -> float | None:
    """Final divergence of ``steps`` steps of zero control (:func:`zero_action`) on ``seed``."""
    env = _gymnasium().make(env_id, **kwargs)
    try:
        zero = zero_action(env)
        env.reset(seed=seed)
        info: dict[str, Any] = {}
        for _ in range(steps):
            _, _, terminated, truncated, info = env.step(zero)
            if terminated or truncated:
                break
        value = info.get("divergence")
        return None if value is None else float(value)
    finally:
        env.close()


def run_demo(
    env_id: str = DEFAULT_ENV_ID,
    *,
    steps: int | None = None,
    episodes: int = 1,
    seed: int | None = 0,
    policy: str = "auto",
    video: str | Path | None = "swarm.mp4",
    fps: float | None = None,
    env_kwargs: dict[str, Any] | None = None,
    compare_zero: bool = True,
    out: Any = None,
) -> list[dict[str, Any]]:
    """Run ``episodes`` episodes and optionally write one mp4 of all of them.

    Parameters
    ----------
    env_id : str
        A registered id (``rfs-swarm info`` lists them).
    steps : int or None
        Cap on the steps per episode (None: until the episode ends).
    episodes : int
        Number of episodes; episode ``e`` is reset with ``seed + e``.
    seed : int or None
        Seed of the first episode (and of the random policy).
    policy : {"auto", "mpc", "zero", "random"}
    video : path or None
        Where to write the mp4 (None: no video, no rendering). Needs the ``video`` extra,
        checked before anything runs (:class:`rfs_swarm_env.utils.extras.MissingExtraError`).
    fps : float or None
        Video frame rate (None: the env's ``metadata["render_fps"]``, else 1 / dt, else 30).
    env_kwargs : dict or None
        Extra keyword arguments for ``gymnasium.make`` (configuration overrides).
    compare_zero : bool
        Also run each episode's seed with zero control (:func:`zero_action`, no rendering) for
        as many steps and report its final divergence next to the policy's, as a yardstick.
    out : file-like or None
        Where summaries go (default ``sys.stdout``).

    Returns
    -------
    list of dict
        One summary per episode (:func:`_run_episode`'s keys, plus ``episode, policy`` and
        ``zero_divergence``: zero control on the same seed, None when not compared).
    """
    out = sys.stdout if out is None else out
    _check_demo_args(steps, episodes, video)
    gym = _gymnasium()
    kwargs = dict(env_kwargs or {})
    plain_kwargs = {k: v for k, v in kwargs.items() if k != "show_heatmap"}
    if video is not None:
        kwargs["render_mode"] = "rgb_array"
    env = gym.make(env_id, **kwargs)
    writer = None
    summaries: list[dict[str, Any]] = []
    try:
        name, act = make_policy(policy, env, seed)
        if video is not None:
            from rfs_swarm_env.render.video import VideoWriter

            writer = VideoWriter(video, fps=_video_fps(env, fps))
        zero_kw = plain_kwargs if compare_zero and name != "zero" else None
        for episode in range(episodes):
            summaries.append(
                _demo_episode(env, env_id, act, name, episode, seed, steps, writer, zero_kw, out)
            )
        if writer is not None:
            path = writer.close()
            writer = None
            for s in summaries:
                s["video"] = str(path)
    finally:
        if writer is not None and writer.n_frames:
            writer.close()
        env.close()
    for s in summaries:
        print(_summary_line(s), file=out)
    return summaries


def _check_demo_args(steps: int | None, episodes: int, video: str | Path | None) -> None:
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if video is not None:
        from rfs_swarm_env.utils.extras import require_extra

        require_extra("video", f"rfs-swarm demo (writing {video}; --no-video skips it)")


def _demo_episode(
    env: Any,
    env_id: str,
    act: Any,
    name: str,
    episode: int,
    seed: int | None,
    steps: int | None,
    writer: Any,
    zero_kwargs: dict[str, Any] | None,
    out: Any,
) -> dict[str, Any]:
    """Episode ``episode`` of the demo (seed ``seed + episode``), with the zero-control yardstick
    on the same seed when ``zero_kwargs`` (the env's keywords without rendering) is given."""
    episode_seed = None if seed is None else seed + episode
    summary = _run_episode(env, act, episode_seed, steps, writer)
    summary.update(episode=episode, policy=name)
    if episode == 0 and summary["first_step_s"] > 5.0:
        print(
            f"note: reset and the first step took {summary['first_step_s']:.1f} s: numba "
            "compiles the package's kernels on first use (cached on disk afterwards)",
            file=out,
        )
    n = summary["steps"]
    summary["zero_divergence"] = (
        _zero_control_divergence(env_id, zero_kwargs, episode_seed, n)
        if zero_kwargs is not None and n > 0
        else None
    )
    return summary


def _video_fps(env: Any, fps: float | None) -> float:
    """The video's frame rate: ``fps``, else the env's ``render_fps``, else 1 / dt, else 30."""
    if fps is None:
        fps = env.metadata.get("render_fps")
    if fps is None:
        dt = getattr(getattr(env.unwrapped, "config", None), "dt", None)
        fps = 1.0 / dt if dt else 30.0
    return float(fps)


def _run_episode(
    env: Any, act: Any, seed: int | None, steps: int | None, writer: Any
) -> dict[str, Any]:
    """One episode of ``act`` (frames appended to ``writer`` if given): its summary.

    Keys: ``steps, return, divergence, n_alive, terminated, truncated, wall_s, first_step_s``
    (reset + first step, s: includes numba's compilation on a fresh install), ``steps_per_s``
    (the steps after the first, so without the compilation), ``video`` (path or None).
    """
    start = time.perf_counter()
    obs, info = env.reset(seed=seed)
    if writer is not None:
        writer.append(env.render())
    total, n, terminated, truncated = 0.0, 0, False, False
    first_step = 0.0
    while not (terminated or truncated) and (steps is None or n < steps):
        obs, reward, terminated, truncated, info = env.step(act(obs))
        total += float(reward)
        n += 1
        if writer is not None:
            writer.append(env.render())
        if n == 1:
            first_step = time.perf_counter() - start
    wall = time.perf_counter() - start
    rest = wall - first_step
    return {
        "steps": n,
        "return": total,
        "divergence": info.get("divergence"),
        "n_alive": info.get("n_alive"),
        "terminated": bool(terminated),
        "truncated": bool(truncated),
        "wall_s": wall,
        "first_step_s": first_step,
        "steps_per_s": (n - 1) / rest if n > 1 and rest > 0 else float("nan"),
        "video": None,
    }


def _summary_line(s: dict[str, Any]) -> str:
    div = "n/a" if s["divergence"] is None else f"{float(s['divergence']):.4g}"
    zero_div = s["zero_divergence"]
    zero = "" if zero_div is None else f" (zero control, same seed: {zero_div:.4g})"
    end = "terminated" if s["terminated"] else "truncated" if s["truncated"] else "stopped"
    speed = (
        f"then {s['steps_per_s']:.0f} steps/s"
        if math.isfinite(s["steps_per_s"])
        else "no further steps"
    )
    return (
        f"episode {s['episode']}: policy={s['policy']} steps={s['steps']} ({end}) "
        f"return={s['return']:.4g} final divergence={div}{zero} agents alive={s['n_alive']}\n"
        f"  wall {s['wall_s']:.2f} s: reset + first step {s['first_step_s']:.2f} s "
        f"(numba compiles its kernels here on a first run), {speed}"
        + (f"; video={s['video']}" if s["video"] else "")
    )


# ----------------------------------------------------------------------------- info
def run_info(env_id: str | None = None, *, out: Any = None) -> list[str]:
    """Print the registered environment ids with their key parameters; return the ids.

    With ``env_id``, print that environment's full configuration instead.
    """
    out = sys.stdout if out is None else out
    gym = _gymnasium()
    ids = _registered_ids(gym)
    if env_id is not None:
        spec = gym.spec(env_id)
        env = gym.make(env_id)
        try:
            config = getattr(env.unwrapped, "config", None)
            steps = getattr(config, "max_steps", spec.max_episode_steps)
            print(f"{env_id}  (entry point {spec.entry_point}, steps {steps})", file=out)
            print(f"  kwargs: {spec.kwargs}", file=out)
            print(f"  observation space: {_describe_space(env.observation_space)}", file=out)
            print(f"  action space: {_describe_space(env.action_space)}", file=out)
            if dataclasses.is_dataclass(config):
                print("  configuration:", file=out)
                for f in dataclasses.fields(config):
                    print(f"    {f.name}: {getattr(config, f.name)}", file=out)
        finally:
            env.close()
        return [env_id]
    if not ids:
        print("no rfs_swarm_env environments are registered", file=out)
        return ids
    for i in ids:
        try:
            env = gym.make(i)
        except Exception as exc:  # keep listing the others
            print(f"{i}  (cannot be built: {exc})", file=out)
            continue
        try:
            config = getattr(env.unwrapped, "config", None)
            steps = getattr(config, "max_steps", gym.spec(i).max_episode_steps)
            line = f"{i}  steps={steps}"
            params = []
            for path, label in _KEY_PARAMETERS:
                try:
                    value = _lookup(config, path)
                except AttributeError:
                    continue
                params.append(f"{label}={value}")
            print(f"{line}  " + " ".join(params), file=out)
        finally:
            env.close()
    return ids


# ----------------------------------------------------------------------------- entry point
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``rfs-swarm``."""
    parser = argparse.ArgumentParser(
        prog="rfs-swarm",
        description="Swarm density control with random finite sets (Doerr & Linares, ACC 2018).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run an episode with the best policy and write a video")
    demo.add_argument("--env-id", default=DEFAULT_ENV_ID, help="registered environment id")
    demo.add_argument("--steps", type=int, default=None, help="max steps per episode")
    demo.add_argument("--episodes", type=int, default=1, help="number of episodes")
    demo.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    demo.add_argument(
        "--policy",
        choices=POLICIES,
        default="auto",
        help="auto: the MPC policy when available, else zero",
    )
    demo.add_argument("--video", default="swarm.mp4", help="mp4 path (default swarm.mp4)")
    demo.add_argument("--no-video", action="store_true", help="do not render or write a video")
    demo.add_argument("--fps", type=float, default=None, help="video frame rate")
    demo.add_argument(
        "--no-zero-baseline",
        action="store_true",
        help="do not rerun each seed with zero control to print its final divergence",
    )
    demo.add_argument(
        "--heatmap", action="store_true", help="draw the intensity as a heat map (show_heatmap)"
    )
    demo.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="environment keyword argument (repeatable), e.g. --set n_agents=200",
    )
    info = sub.add_parser("info", help="list registered environments and their parameters")
    info.add_argument("env_id", nargs="?", default=None, help="show one env's full config")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rfs-swarm``; returns the exit status."""
    from gymnasium.error import Error as GymnasiumError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "demo":
            run_demo(
                args.env_id,
                steps=args.steps,
                episodes=args.episodes,
                seed=args.seed,
                policy=args.policy,
                video=None if args.no_video else args.video,
                fps=args.fps,
                env_kwargs={
                    **_parse_overrides(args.set),
                    **({"show_heatmap": True} if args.heatmap else {}),
                },
                compare_zero=not args.no_zero_baseline,
            )
        else:
            run_info(args.env_id)
    except (ValueError, TypeError, GymnasiumError) as exc:  # bad ids, keys or values
        print(f"rfs-swarm: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:  # a missing extra (MissingExtraError: one line naming it)
        print(f"rfs-swarm: error: {exc}", file=sys.stderr)
        return 1
    except RuntimeError as exc:  # e.g. --policy mpc without a usable MPC
        print(f"rfs-swarm: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
