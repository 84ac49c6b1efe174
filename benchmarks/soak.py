"""Soak test: run the environments for a fixed time with random actions and check every step.

Runs ``RFSSwarm-v0`` (Gymnasium), ``rfs_swarm_env.parallel_env()`` (PettingZoo) and
``gym.make_vec("RFSSwarm-v0", num_envs=B)`` (vector env) for ``--minutes`` each, with random
actions and auto-reset, and checks at every step:

* every observation, reward and numeric ``info`` value is finite;
* every observation lies in its space (shape, dtype, bounds);
* ``info`` is consistent: ``n_alive = previous + births - deaths``, ``births = len(born_ids)``,
  ``deaths = len(dead_ids)``, every dead id was alive, no id is reused within an episode (a
  born id was never seen before in the episode), and the alive ids match the simulator's
  (Gymnasium env); for PettingZoo the dict keys are the previous agents plus the newborns,
  every agent's ``info`` agrees, ``id`` matches the name, a dead agent is reported once with
  ``terminations[a] = True`` and never comes back;
* no exception escapes ``reset`` or ``step``.

It prints steps, episodes, defects and the resident set size (RSS) at start, after the first
episode and at the end, per env. Exit status 1 if any defect was found, 2 if the memory growth
after the first episode exceeds ``--max-growth-mb`` (only checked when given).

Not part of the test suite (``tests/test_soak_smoke.py`` runs it for two seconds)::

    python benchmarks/soak.py --minutes 10                  # all three envs, 10 min each
    python benchmarks/soak.py --env pettingzoo --seconds 30 --max-growth-mb 5
    python benchmarks/soak.py --env gym --minutes 10 --json soak_gym.json
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any, TypeVar

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import numpy as np

import rfs_swarm_env

ENVS = ("gym", "pettingzoo", "vector")
_MAX_LOGGED = 20  # defect descriptions kept per env (all are counted)
_T = TypeVar("_T")


def rss_mb() -> float:
    """Current resident set size of this process in MiB (``/proc``; peak RSS elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / 2**20 if sys.platform == "darwin" else peak / 2**10


@dataclass
class Report:
    """What one env's soak found."""

    env: str
    seconds: float = 0.0
    steps: int = 0  # env steps (vector: sub-env steps; PettingZoo: parallel steps)
    agent_steps: int = 0  # PettingZoo: sum over steps of the agents acting
    episodes: int = 0  # completed episodes
    births: int = 0  # births seen in info (checks exercised)
    deaths: int = 0
    defects: int = 0
    defect_log: list[str] = field(default_factory=list)
    rss_start_mb: float = 0.0
    rss_first_episode_mb: float | None = None
    rss_end_mb: float = 0.0

    @property
    def growth_mb(self) -> float | None:
        """RSS growth from the end of the first episode to the end of the soak."""
        if self.rss_first_episode_mb is None:
            return None
        return self.rss_end_mb - self.rss_first_episode_mb

    def defect(self, where: str, msg: str) -> None:
        self.defects += 1
        if len(self.defect_log) < _MAX_LOGGED:
            self.defect_log.append(f"[step {self.steps}, episode {self.episodes}] {where}: {msg}")

    def episode_done(self) -> None:
        self.episodes += 1
        if self.episodes == 1:
            gc.collect()
            self.rss_first_episode_mb = rss_mb()

    def summary(self) -> str:
        first = "n/a" if self.rss_first_episode_mb is None else f"{self.rss_first_episode_mb:.1f}"
        growth = "n/a" if self.growth_mb is None else f"{self.growth_mb:+.1f}"
        extra = f", {self.agent_steps} agent-steps" if self.agent_steps else ""
        return (
            f"{self.env}: {self.seconds:.0f} s, {self.steps} steps{extra}, {self.episodes} "
            f"episodes ({self.births} births, {self.deaths} deaths), {self.defects} defects; "
            f"RSS start {self.rss_start_mb:.1f} MiB, after "
            f"first episode {first} MiB, end {self.rss_end_mb:.1f} MiB (growth after first "
            f"episode {growth} MiB)"
        )


# ----------------------------------------------------------------------------- checks
def _finite_numbers(info: dict[str, Any]) -> Iterable[tuple[str, float]]:
    for key, value in info.items():
        if isinstance(value, (bool, np.bool_)):
            continue
        if isinstance(value, (int, float, np.integer, np.floating)):
            yield key, float(value)


def check_obs(rep: Report, where: str, obs: np.ndarray, space: gym.spaces.Box) -> None:
    obs = np.asarray(obs)
    if obs.shape != space.shape or obs.dtype != space.dtype:
        rep.defect(where, f"observation shape/dtype {obs.shape}/{obs.dtype}, space {space}")
        return
    if not np.all(np.isfinite(obs)):
        rep.defect(where, f"non-finite observation at {np.argwhere(~np.isfinite(obs))[:5]}")
        return
    if not space.contains(obs):
        lo, hi = obs < space.low, obs > space.high
        bad = np.argwhere(lo | hi)[:5].tolist()
        rep.defect(where, f"observation outside its space at entries {bad}")


def check_info_numbers(rep: Report, where: str, info: dict[str, Any]) -> None:
    for key, value in _finite_numbers(info):
        if not math.isfinite(value):
            rep.defect(where, f"info[{key!r}] = {value}")


class _Ledger:
    """Alive / ever-seen ids of one episode, and the ``n_alive`` bookkeeping."""

    def __init__(self, alive: Iterable[int], n_alive: int) -> None:
        self.alive = {int(i) for i in alive}
        self.seen = set(self.alive)
        self.n_alive = int(n_alive)

    def check(self, rep: Report, where: str, info: dict[str, Any]) -> None:
        births, deaths, n_alive = int(info["births"]), int(info["deaths"]), int(info["n_alive"])
        rep.births += births
        rep.deaths += deaths
        if n_alive != self.n_alive + births - deaths:
            rep.defect(
                where,
                f"n_alive {n_alive} != previous {self.n_alive} + births {births} - deaths {deaths}",
            )
        self.n_alive = n_alive
        if "born_ids" not in info:  # the native vector env reports counts, not ids
            return
        born = [int(i) for i in info["born_ids"]]
        dead = [int(i) for i in info["dead_ids"]]
        if births != len(born):
            rep.defect(where, f"births {births} but {len(born)} born_ids")
        if deaths != len(dead):
            rep.defect(where, f"deaths {deaths} but {len(dead)} dead_ids")
        if len(set(born)) != len(born) or len(set(dead)) != len(dead):
            rep.defect(where, f"duplicate ids in born_ids {born} or dead_ids {dead}")
        reused = sorted(set(born) & self.seen)
        if reused:
            rep.defect(where, f"born ids {reused} were already used in this episode")
        # An agent born and dying in the same step may be in both lists.
        ghost = sorted(set(dead) - self.alive - set(born))
        if ghost:
            rep.defect(where, f"dead ids {ghost} were not alive")
        self.alive = (self.alive | set(born)) - set(dead)
        self.seen |= set(born)
        self.n_alive = n_alive
        if len(self.alive) != n_alive:
            rep.defect(where, f"{len(self.alive)} ids alive by born/dead_ids, n_alive {n_alive}")


def _sim_alive(env: gym.Env) -> list[int] | None:
    sim = getattr(env.unwrapped, "simulator", None)
    alive_ids = getattr(sim, "alive_ids", None)
    return None if alive_ids is None else [int(i) for i in alive_ids()]


def _timed_steps(rep: Report, seconds: float, step: Callable[[], _T]) -> Iterator[_T | None]:
    """Call ``step()`` until ``seconds`` have passed and yield what it returns; a step that
    raises is a defect and yields ``None`` (the caller resets). Sets ``rep.seconds``."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        try:
            out = step()
        except Exception as exc:
            rep.defect("step", f"{type(exc).__name__}: {exc}")
            out = None
        yield out
    rep.seconds = time.perf_counter() - t0


def _close(rep: Report, env: Any) -> Report:
    """Close ``env`` and record the resident set size at the end of the soak."""
    env.close()
    gc.collect()
    rep.rss_end_mb = rss_mb()
    return rep


# ----------------------------------------------------------------------------- Gymnasium
def soak_gym(seconds: float, seed: int, env_id: str, **kwargs: Any) -> Report:
    """Single Gymnasium env: random actions, reset on termination or truncation."""
    rep = Report("gym", rss_start_mb=rss_mb())
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(seed)
    rng_seed = seed

    def reset() -> _Ledger:
        nonlocal rng_seed
        obs, info = env.reset(seed=rng_seed)
        rng_seed += 1
        check_obs(rep, "reset", obs, env.observation_space)
        check_info_numbers(rep, "reset", info)
        alive = _sim_alive(env)
        return _Ledger(range(info["n_alive"]) if alive is None else alive, info["n_alive"])

    ledger = reset()
    for out in _timed_steps(rep, seconds, lambda: env.step(env.action_space.sample())):
        if out is None:
            ledger = reset()
            continue
        obs, reward, terminated, truncated, info = out
        rep.steps += 1
        check_obs(rep, "step", obs, env.observation_space)
        if not math.isfinite(float(reward)):
            rep.defect("step", f"reward {reward}")
        check_info_numbers(rep, "step", info)
        ledger.check(rep, "step", info)
        alive = _sim_alive(env)
        if alive is not None and set(alive) != ledger.alive:
            rep.defect("step", "simulator's alive ids differ from those of born/dead_ids")
        if terminated != (info["n_alive"] == 0):
            rep.defect("step", f"terminated={terminated} with n_alive={info['n_alive']}")
        if terminated or truncated:
            rep.episode_done()
            ledger = reset()
    return _close(rep, env)


# ----------------------------------------------------------------------------- vector env
def soak_vector(seconds: float, seed: int, env_id: str, num_envs: int, **kwargs: Any) -> Report:
    """``gym.make_vec``: random batched actions; the vector env auto-resets (next-step mode)."""
    rep = Report(f"vector(num_envs={num_envs})", rss_start_mb=rss_mb())
    venv = gym.make_vec(env_id, num_envs=num_envs, **kwargs)
    mode = getattr(venv, "metadata", {}).get("autoreset_mode")
    mode_name = getattr(mode, "name", str(mode))
    if mode_name not in ("NEXT_STEP", "None"):
        raise SystemExit(f"soak_vector handles next-step autoreset only, not {mode_name}")
    venv.action_space.seed(seed)
    single = venv.single_observation_space
    obs, info = venv.reset(seed=seed)

    def sub(info: dict[str, Any], b: int) -> dict[str, Any]:
        return {k: v[b] for k, v in info.items() if not k.startswith("_")}

    def check_all_obs(where: str, obs: np.ndarray) -> None:
        if obs.shape != (num_envs,) + single.shape:
            rep.defect(where, f"batched observation shape {obs.shape}")
            return
        for b in range(num_envs):
            check_obs(rep, f"{where}[{b}]", obs[b], single)

    check_all_obs("reset", obs)
    ledgers = [
        _Ledger(range(int(info["n_alive"][b])), int(info["n_alive"][b])) for b in range(num_envs)
    ]
    resetting = np.zeros(num_envs, dtype=bool)  # this step's result is a reset of sub-env b
    for out in _timed_steps(rep, seconds, lambda: venv.step(venv.action_space.sample())):
        if out is None:
            obs, info = venv.reset()
            ledgers = [_Ledger(range(int(n)), int(n)) for n in info["n_alive"]]
            resetting[:] = False
            continue
        obs, reward, terminated, truncated, info = out
        check_all_obs("step", obs)
        for b in range(num_envs):
            where = f"step[{b}]"
            ib = sub(info, b)
            check_info_numbers(rep, where, ib)
            if not math.isfinite(float(reward[b])):
                rep.defect(where, f"reward {reward[b]}")
            if resetting[b]:
                # Next-step autoreset: this is sub-env b's reset (reward 0, not done).
                if reward[b] != 0 or terminated[b] or truncated[b] or int(ib["step"]) != 0:
                    rep.defect(where, "autoreset step is not a clean reset")
                ledgers[b] = _Ledger(range(int(ib["n_alive"])), int(ib["n_alive"]))
                continue
            rep.steps += 1
            ledgers[b].check(rep, where, ib)
            if bool(terminated[b]) != (int(ib["n_alive"]) == 0):
                rep.defect(where, f"terminated={terminated[b]} with n_alive={ib['n_alive']}")
            if terminated[b] or truncated[b]:
                rep.episode_done()
        resetting = np.logical_or(terminated, truncated)
    return _close(rep, venv)


# ----------------------------------------------------------------------------- PettingZoo
def soak_pettingzoo(seconds: float, seed: int, **kwargs: Any) -> Report:
    """PettingZoo ``ParallelEnv``: every alive agent acts at random; reset when none is left."""
    rep = Report("pettingzoo", rss_start_mb=rss_mb())
    env = rfs_swarm_env.parallel_env(**kwargs)
    possible = set(env.possible_agents)
    episode_seed = seed

    def reset() -> tuple[set[str], set[str], int]:
        nonlocal episode_seed
        observations, infos = env.reset(seed=episode_seed)
        episode_seed += 1
        agents = set(env.agents)
        if set(observations) != agents or set(infos) != agents:
            rep.defect("reset", "observation/info keys differ from agents")
        for a in agents:
            check_obs(rep, f"reset {a}", observations[a], env.observation_space(a))
        n = next(iter(infos.values()))["n_alive"] if infos else 0
        if n != len(agents):
            rep.defect("reset", f"n_alive {n} but {len(agents)} agents")
        return agents, set(agents), int(n)

    def step() -> tuple[dict[str, Any], tuple[dict[str, Any], ...]]:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        return actions, env.step(actions)

    agents, seen, n_alive = reset()
    for out in _timed_steps(rep, seconds, step):
        if out is None:
            agents, seen, n_alive = reset()
            continue
        actions, (observations, rewards, terms, truncs, infos) = out
        rep.steps += 1
        rep.agent_steps += len(actions)
        keys = set(observations)
        for name, d in (("rewards", rewards), ("terminations", terms), ("truncations", truncs)):
            if set(d) != keys:
                rep.defect("step", f"{name} keys differ from observation keys")
        if set(infos) != keys:
            rep.defect("step", "infos keys differ from observation keys")
        missing = agents - keys
        if missing:
            rep.defect("step", f"agents {sorted(missing)[:5]} not reported")
        newborn = keys - agents
        if newborn - possible:
            rep.defect("step", f"names outside possible_agents: {sorted(newborn - possible)[:5]}")
        reused = newborn & seen
        if reused:
            rep.defect("step", f"names {sorted(reused)[:5]} reused within the episode")
        seen |= newborn
        for a in keys:
            check_obs(rep, f"step {a}", observations[a], env.observation_space(a))
            if not math.isfinite(float(rewards[a])):
                rep.defect(f"step {a}", f"reward {rewards[a]}")
            if a in newborn and rewards[a] != 0:
                rep.defect(f"step {a}", f"newborn reward {rewards[a]} != 0")
            if infos[a].get("id") is not None and f"agent_{infos[a]['id']}" != a:
                rep.defect(f"step {a}", f"info id {infos[a]['id']} for agent {a}")
            check_info_numbers(rep, f"step {a}", infos[a])
        shared = {
            k: {infos[a][k] for a in keys}
            for k in ("n_alive", "births", "deaths", "births_dropped")
        }
        for k, vals in shared.items():
            if len(vals) > 1:
                rep.defect("step", f"agents disagree on {k}: {sorted(vals)[:5]}")
        any_truncated = any(truncs.values())
        dead = {a for a in keys if terms[a]}
        if keys:
            births = infos[next(iter(keys))]["births"]
            deaths = infos[next(iter(keys))]["deaths"]
            new_n = infos[next(iter(keys))]["n_alive"]
            if new_n != n_alive + births - deaths:
                rep.defect(
                    "step",
                    f"n_alive {new_n} != previous {n_alive} + births {births} - deaths {deaths}",
                )
            rep.births += births
            rep.deaths += deaths
            if len(dead) != deaths:
                rep.defect("step", f"{len(dead)} terminations but deaths = {deaths}")
            # A newborn of the final, truncating step is not reported (documented).
            if not any_truncated and len(newborn) != births:
                rep.defect("step", f"{len(newborn)} newborn names but births = {births}")
            if not any_truncated and new_n != len(env.agents):
                rep.defect("step", f"n_alive {new_n} but {len(env.agents)} agents")
            n_alive = int(new_n)
        expected_agents = sorted(a for a in keys if not terms[a] and not truncs[a])
        if sorted(env.agents) != expected_agents:
            rep.defect("step", "agents after step != reported agents that neither ended")
        if list(env.agents) != sorted(env.agents, key=lambda a: int(a.split("_")[1])):
            rep.defect("step", "agents not in increasing id order")
        agents = set(env.agents)
        if not env.agents:
            rep.episode_done()
            agents, seen, n_alive = reset()
    return _close(rep, env)


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", choices=(*ENVS, "all"), default="all")
    parser.add_argument("--minutes", type=float, default=10.0, help="time per env (default 10)")
    parser.add_argument("--seconds", type=float, default=None, help="time per env, overrides")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env-id", default="RFSSwarm-v0", help="Gymnasium id (gym and vector)")
    parser.add_argument("--num-envs", type=int, default=4, help="vector env size (default 4)")
    parser.add_argument("--max-steps", type=int, default=None, help="episode length override")
    parser.add_argument(
        "--max-growth-mb",
        type=float,
        default=None,
        help="exit 2 if RSS grows more than this after the first episode",
    )
    parser.add_argument("--json", default=None, help="write the reports to this JSON file")
    args = parser.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else 60.0 * args.minutes
    kwargs = {} if args.max_steps is None else {"max_steps": args.max_steps}
    names = ENVS if args.env == "all" else (args.env,)
    reports = []
    for name in names:
        print(f"soaking {name} for {seconds:.0f} s ...", flush=True)
        if name == "gym":
            rep = soak_gym(seconds, args.seed, args.env_id, **kwargs)
        elif name == "vector":
            rep = soak_vector(seconds, args.seed, args.env_id, args.num_envs, **kwargs)
        else:
            rep = soak_pettingzoo(seconds, args.seed, **kwargs)
        reports.append(rep)
        print(rep.summary(), flush=True)
        for line in rep.defect_log:
            print("  " + line)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([{**asdict(r), "growth_mb": r.growth_mb} for r in reports], fh, indent=2)
    if any(r.defects for r in reports):
        return 1
    if args.max_growth_mb is not None:
        over = [r for r in reports if r.growth_mb is not None and r.growth_mb > args.max_growth_mb]
        if over:
            print(f"memory growth over {args.max_growth_mb} MiB: {[r.env for r in over]}")
            return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
