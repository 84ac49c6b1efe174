"""Issue 13, classes 1, 4, 5 and 6: bounded memory, clear errors, no silent acceptance, no
overflow. Every example of the issue and the rule of each class.

The memory cases run in a subprocess under an address-space limit (``RLIMIT_AS``), so that a
regression fails the test instead of taking the machine down.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import warnings

import gymnasium as gym
import numpy as np
import pytest

import rfs_swarm_env  # noqa: F401  (registers the environments)
from rfs_swarm_env import GaussianMixture
from rfs_swarm_env.envs.gymnasium_env import RFSSwarmEnv
from rfs_swarm_env.envs.pettingzoo_env import RFSSwarmParallelEnv
from rfs_swarm_env.gm.divergence import DIVERGENCES, DivergenceOverflowError, divergence
from rfs_swarm_env.gm.phd import extract
from rfs_swarm_env.swarm.config import PLAUSIBLE, SwarmConfig, estimate_memory, make_config
from rfs_swarm_env.swarm.simulator import SwarmSimulator
from rfs_swarm_env.utils.memory import DEFAULT_LIMIT_GB, MemoryLimitError, format_bytes

LIMIT_AS_GB = 4.0  # address space of the memory subprocesses (a step of the default env: ~1 GB)


def _limited(body: str, timeout: float = 120.0) -> list[dict]:
    """Run ``body`` in a fresh interpreter under ``RLIMIT_AS``; it appends JSON-able dicts to
    ``out``, which come back."""
    code = textwrap.dedent(
        f"""
        import json, resource
        lim = int({LIMIT_AS_GB} * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
        import numpy as np, gymnasium as gym, rfs_swarm_env
        out = []

        def peak_rss():
            # this process image's peak RSS in bytes (VmHWM is reset by exec; ru_maxrss keeps
            # the forking parent's peak, e.g. pytest's)
            try:
                with open("/proc/self/status") as fh:
                    for line in fh:
                        if line.startswith("VmHWM:"):
                            return int(line.split()[1]) * 1024
            except OSError:
                pass
            return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        """
    )
    code += textwrap.dedent(body) + "\nprint('RESULT' + json.dumps(out))\n"
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT") :])


# --------------------------------------------------------------------------- class 1: memory
REJECTED = {
    # the issue's examples
    "max_steps": ("lambda: gym.make('RFSSwarm-v0', max_steps=10**9)", ["capacity 200,084,961"]),
    "birth_rate": ("lambda: gym.make('RFSSwarm-v0', birth_rate=1e6)", ["birth.rate"]),
    "max_components": (
        "lambda: gym.make('RFSSwarm-v0', observer={'max_components': 10**8})",
        ["observer.max_components"],
    ),
    "pettingzoo_pool": ("lambda: rfs_swarm_env.parallel_env(max_cycles=10**8)", ["max_cycles"]),
    "extract": (
        "lambda: rfs_swarm_env.gm.phd.extract(rfs_swarm_env.GaussianMixture("
        "np.array([1e12]), np.zeros((1, 4)), np.eye(4)[None]))",
        ["phd.extract", "1e+12"],
    ),
    # beyond them
    "capacity": ("lambda: gym.make('RFSSwarm-v0', capacity=10**9)", ["capacity 1,000,000,000"]),
    "n_agents": ("lambda: gym.make('RFSSwarm-v0', n_agents=10**6)", ["n_agents"]),
    "per_agent": (
        "lambda: gym.make('RFSSwarm-v0', observer='per_agent', n_agents=20000)",
        ["per-agent", "per_agent_max_components"],
    ),
    "global_clutter": (
        "lambda: gym.make('RFSSwarm-v0', sensing={'global_clutter_rate': 1e8})",
        ["clutter"],
    ),
    "agent_clutter": (
        "lambda: gym.make('RFSSwarm-v0', observer='per_agent', sensing={'clutter_rate': 1e6})",
        ["clutter_rate"],
    ),
    "per_agent_components": (
        "lambda: gym.make('RFSSwarmPerAgent-v0', observer={'per_agent_max_components': 10**6})",
        ["per_agent_max_components"],
    ),
    "extract_batch": (
        "lambda: rfs_swarm_env.gm.phd.extract(rfs_swarm_env.GaussianMixture("
        "np.full((10**4, 2), 1e6), np.zeros((10**4, 2, 4)), np.broadcast_to(np.eye(4), "
        "(10**4, 2, 4, 4)).copy(), validate=False))",
        ["phd.extract"],
    ),
}


def test_memory_rejected_at_construction_with_estimate_and_parameter():
    """Each configuration too big for the default limit raises a MemoryLimitError (a
    ValueError) naming the parameter and the estimate, before allocating (RSS stays small)."""
    body = "import resource\nimport rfs_swarm_env.gm.phd\n"
    body += "from rfs_swarm_env.utils.memory import MemoryLimitError\n"
    for name, (make, _) in REJECTED.items():
        body += textwrap.dedent(
            f"""
            try:
                ({make})()
                out.append({{"name": {name!r}, "error": None}})
            except MemoryLimitError as e:
                out.append({{"name": {name!r}, "error": str(e), "value_error":
                            isinstance(e, ValueError)}})
            """
        )
    body += "out.append({'rss_mb': peak_rss() / 2**20})\n"
    results = _limited(body)
    rss = results.pop()["rss_mb"]
    assert rss < 1000, f"rejection allocated memory: peak RSS {rss:.0f} MB"
    for res in results:
        _, must = REJECTED[res["name"]]
        msg = res["error"]
        assert msg is not None, f"{res['name']} was not rejected"
        assert res["value_error"]
        assert "would need ~" in msg and "B (limit 8 GB)" in msg, msg
        assert "memory_limit_gb" in msg, msg  # the override is named
        for word in must:
            assert word in msg, (res["name"], msg)


def test_memory_issue_message_names_the_fix():
    with pytest.raises(ValueError) as info:
        SwarmConfig().replace(max_steps=10**9)
    msg = str(info.value)
    assert msg.startswith("capacity 200,084,961 agents")
    assert "lower max_steps or birth.rate, or set capacity" in msg
    assert "TB" in msg


RUNS = [  # (label, gym.make kwargs), sorted by the estimate below
    ("default", {}),
    ("capacity_1e6_no_observer", {"capacity": 10**6, "observer": "none"}),
    ("per_agent_300", {"observer": "per_agent", "n_agents": 300}),
    ("max_steps_1e9_capacity_500", {"max_steps": 10**9, "capacity": 500}),
    ("large_swarm", {"preset": "large_swarm"}),
    ("n_agents_20000_central", {"n_agents": 20000}),
]


def test_memory_runs_within_estimate():
    """The rule: a configuration that is accepted runs (reset and steps) within its estimate.

    Peak RSS is a high-water mark, so the configurations run in increasing order of their
    estimates: the growth over the baseline after each must stay within its estimate (plus
    64 MB for transient Python objects)."""
    ordered = sorted(RUNS, key=lambda r: estimate_memory(make_config(**_preset(r[1])))["total"])
    body = textwrap.dedent(
        """
        rss = peak_rss
        warm = gym.make("RFSSwarm-v0", n_agents=8)  # compile / load every kernel first
        warm.reset(seed=0)
        for _ in range(2):
            warm.step(warm.action_space.sample())
        base = rss()
        """
    )
    for label, kwargs in ordered:
        body += textwrap.dedent(
            f"""
            env = gym.make("RFSSwarm-v0", **{kwargs!r})
            est = env.unwrapped.config.memory_estimate()["total"]
            env.reset(seed=0)
            for _ in range(3):
                env.step(env.action_space.sample())
            out.append({{"label": {label!r}, "est": est, "grown": rss() - base}})
            del env
            """
        )
    for res in _limited(body, timeout=240):
        assert res["grown"] <= res["est"] + 64e6, (
            f"{res['label']}: grew {format_bytes(res['grown'])}, estimate "
            f"{format_bytes(res['est'])}"
        )


def _preset(kwargs: dict) -> dict:
    kw = dict(kwargs)
    return {"preset": kw.pop("preset", None), **kw}


def test_memory_override():
    """memory_limit_gb raises or removes the limit; an explicit capacity bounds the births."""
    big = {"max_steps": 10**9}
    with pytest.raises(MemoryLimitError):
        SwarmConfig().replace(**big)
    assert SwarmConfig().replace(**big, memory_limit_gb=None).memory_limit_gb is None
    cfg = SwarmConfig().replace(**big, memory_limit_gb=1e5)  # 100 TB allowed: accepted
    assert cfg.memory_estimate()["total"] > DEFAULT_LIMIT_GB * 1e9
    assert SwarmConfig().replace(**big, capacity=500).max_agents == 500
    with pytest.raises(MemoryLimitError):  # a lower limit rejects the default
        SwarmConfig(memory_limit_gb=1e-3)
    for bad in (0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="memory_limit_gb"):
            SwarmConfig(memory_limit_gb=bad)
    with pytest.raises(TypeError, match="memory_limit_gb"):
        SwarmConfig(memory_limit_gb="8")
    assert gym.make("RFSSwarm-v0", memory_limit_gb=None).unwrapped.config.memory_limit_gb is None


def test_memory_estimate_parts():
    """One documented formula, its parts by observer mode, additive and monotone in sizes."""
    for mode, parts in (
        ("none", {"agents"}),
        ("central", {"agents", "central_observer"}),
        ("per_agent", {"agents", "per_agent_observers"}),
        ("both", {"agents", "central_observer", "per_agent_observers"}),
    ):
        est = SwarmConfig().replace(observer=mode).memory_estimate()
        assert set(est) == parts | {"total"}
        assert est["total"] == pytest.approx(sum(v for k, v in est.items() if k != "total"))
    sizes = [SwarmConfig().replace(n_agents=n).memory_estimate()["total"] for n in (10, 100, 1000)]
    assert sizes == sorted(sizes)
    assert estimate_memory(SwarmConfig())["total"] < 50e6  # the default env: ~13 MB
    assert format_bytes(19.2e9) == "19.2 GB" and format_bytes(512) == "512 B"


def test_extract_bounded_but_unchanged_for_normal_weights():
    mix = GaussianMixture(
        np.array([2.4, 0.7, 0.3]), np.arange(12.0).reshape(3, 4), np.stack([np.eye(4)] * 3)
    )
    states, mask = extract(mix, 0.5)
    assert states.shape == (3, 4) and mask.all()  # 2 + 1 estimates, padded to 3 rows
    np.testing.assert_array_equal(states[:2], mix.means[[0, 0]])
    with pytest.raises(MemoryLimitError, match="heaviest weight 1e\\+06"):
        extract(
            GaussianMixture(np.array([1e6]), np.zeros((1, 4)), np.eye(4)[None]),
            0.5,
            memory_limit_gb=1e-3,
        )
    states, _ = extract(GaussianMixture(np.array([1e5]), np.zeros((1, 4)), np.eye(4)[None]))
    assert states.shape == (100000, 4)


# --------------------------------------------------------------------------- class 4: errors
@pytest.mark.parametrize("make", ["gym", "config", "parallel"])
def test_max_components_below_n_groups_rejected_at_construction(make):
    kw = {"observer": {"max_components": 3}}
    with pytest.raises(ValueError, match=r"observer\.max_components = 3 .* groups\.n_groups = 4"):
        if make == "gym":
            gym.make("RFSSwarm-v0", **kw)
        elif make == "config":
            SwarmConfig().replace(**kw)
        else:
            RFSSwarmParallelEnv(**kw)
    # enough components, or no central filter: accepted and runs
    env = gym.make("RFSSwarm-v0", observer={"max_components": 4})
    env.reset(seed=0)
    env.step(env.unwrapped.zero_action())
    SwarmConfig().replace(observer={"mode": "per_agent", "max_components": 3})


@pytest.mark.parametrize("mode", ["rgb_array", "human"])
@pytest.mark.parametrize("kind", ["gym", "parallel"])
def test_render_before_reset_says_reset_first(kind, mode):
    env = RFSSwarmEnv(render_mode=mode) if kind == "gym" else RFSSwarmParallelEnv(render_mode=mode)
    with pytest.raises(RuntimeError, match="reset"):
        env.render()
    with pytest.raises(RuntimeError, match="reset"):
        env.scene()
    env.close()


def test_simulator_queries_before_reset_say_reset_first():
    sim = SwarmSimulator(SwarmConfig().replace(observer="per_agent"))
    for call in (
        lambda: sim.alive_ids(),
        lambda: sim.n_alive,
        lambda: sim.positions(),
        lambda: sim.commander_view(),
        lambda: sim.reward_targets(),
        lambda: sim.agent_estimate(0),
        lambda: sim.step(np.zeros((4, 2))),
    ):
        with pytest.raises(RuntimeError, match="reset"):
            call()
    assert not sim.is_reset
    sim.reset(np.random.default_rng(0))
    assert sim.is_reset and sim.n_alive == 100


BAD_CONFIG = [  # (override, error type, text the message must contain): the class rule
    ({"observer": {"max_components": 1}}, ValueError, "observer.max_components"),
    ({"n_groups": 0}, ValueError, "groups.n_groups"),
    ({"capacity": 0}, ValueError, "capacity"),
    ({"capacity": 50}, ValueError, "capacity"),
    ({"max_steps": 0}, ValueError, "max_steps"),
    ({"max_steps": 1.5}, TypeError, "max_steps"),
    ({"dt": float("inf")}, ValueError, "dynamics.dt"),
    ({"dt": 1e4}, ValueError, "dynamics.dt"),
    ({"dynamics.max_speed": 1e7}, ValueError, "dynamics.max_speed"),
    ({"dynamics": {"arena": (-1e7, 1e7, -1, 1)}}, ValueError, "dynamics.arena"),
    ({"dynamics": {"actuation_noise_std": 1e7}}, ValueError, "dynamics.actuation_noise_std"),
    ({"birth_rate": 1e10, "capacity": 200}, ValueError, "birth.rate"),
    ({"initial": {"means": ((1e7, 0.0),) * 4}}, ValueError, "initial.means[0]"),
    ({"birth": {"means": ((0.0, 0.0, 1e7, 0.0),)}}, ValueError, "birth.means[0] velocity"),
    ({"formation": {"scale": 1e300}}, ValueError, "formation.scale"),
    ({"formation": {"center": (0.0, 1e300)}}, ValueError, "formation.center"),
    ({"formation": {"rotation_rate": 1e6}}, ValueError, "formation.rotation_rate"),
    ({"sensing": {"noise_std": 1e300}}, ValueError, "sensing.noise_std"),
    ({"observer": {"sigma_accel": 1e300}}, ValueError, "observer.sigma_accel"),
    ({"reward.control_cost": 1e7}, ValueError, "reward.control_cost"),
    ({"reward.attraction_weight": 1e300}, ValueError, "reward.attraction_weight"),
    ({"reward.quadratic_weight": 1e300}, ValueError, "reward.quadratic_weight"),
    ({"reward.extinction_divergence": 1e300}, ValueError, "reward.extinction_divergence"),
    ({"max_steps": 10**17, "birth.enabled": False}, ValueError, "max_steps * dynamics.dt"),
    ({"memory_limit_gb": 0.0}, ValueError, "memory_limit_gb"),
]


@pytest.mark.parametrize(("override", "kind", "text"), BAD_CONFIG)
def test_bad_configuration_raises_naming_the_parameter(override, kind, text):
    with pytest.raises(kind) as info:
        gym.make("RFSSwarm-v0", **override)
    assert text in str(info.value)


# --------------------------------------------------------------------------- class 5: silent
@pytest.mark.parametrize("env_id", ["RFSSwarm-v0", "RFSSwarmMeanOnly-v0"])
def test_gym_rejects_non_real_actions(env_id):
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    zero = env.zero_action()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not even a ComplexWarning: an error
        for bad in (
            zero.astype(np.complex128),
            zero + 1e-3j,
            zero.astype(str),
            np.array(zero.tolist(), dtype=object) + 1j,
            np.zeros(zero.shape, dtype="datetime64[s]"),
        ):
            with pytest.raises(TypeError, match="real-valued"):
                env.step(bad)
        with pytest.raises(ValueError, match="NaN"):  # None in an object array reads as NaN
            env.step(np.full(zero.shape, None, dtype=object))
        # SB3's predict() returns (action, state): a ragged nesting, named, not numpy's message
        with pytest.raises(ValueError, match="action must be a rectangular array"):
            env.step((zero, None))
    # real dtypes are accepted: bool, int, float32, float64, objects holding numbers
    for ok in (zero, zero.astype(np.float32), np.zeros(zero.shape, int), zero.astype(object)):
        env.step(ok)


def test_parallel_rejects_non_real_actions_naming_the_agent():
    env = RFSSwarmParallelEnv(n_agents=8, observer={"mode": "per_agent"})
    env.reset(seed=0)
    acts = {a: np.zeros(2) for a in env.agents}
    acts[env.agents[3]] = np.array([0.1 + 0.5j, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(TypeError, match=f"action of {env.agents[3]} must be real-valued"):
            env.step(acts)
        acts[env.agents[3]] = np.array(["a", "b"])
        with pytest.raises(TypeError, match=env.agents[3]):
            env.step(acts)
    acts[env.agents[3]] = np.array([0, 1])  # ints are real
    env.step(acts)


def test_simulator_rejects_non_real_inputs():
    sim = SwarmSimulator(SwarmConfig())
    sim.reset(np.random.default_rng(0))
    for kw in (
        {"group_accel": np.zeros((4, 2), complex)},
        {"group_command": np.zeros((4, 4), complex)},
        {"agent_accel": np.zeros((sim.n_alive, 2), complex)},
    ):
        with pytest.raises(TypeError, match="real-valued"):
            sim.step(**kw)


@pytest.mark.parametrize(("env_id", "width"), [("RFSSwarm-v0", 4), ("RFSSwarmMeanOnly-v0", 2)])
def test_flat_action_is_documented_and_read_row_major(env_id, width):
    doc = RFSSwarmEnv.step.__doc__ + RFSSwarmEnv.__doc__
    assert "flat" in doc and "row-major" in doc
    outs = []
    for action in ("shaped", "flat"):
        env = gym.make(env_id)
        env.reset(seed=3)
        a = np.random.default_rng(1).uniform(-1, 1, (4, width))
        obs, *_ = env.step(a if action == "shaped" else a.ravel())
        outs.append(obs)
    np.testing.assert_array_equal(outs[0], outs[1])
    env = gym.make(env_id)
    env.reset(seed=0)
    for bad in (np.zeros(4 * width - 1), np.zeros((width, 4)) if width != 4 else np.zeros((2, 8))):
        with pytest.raises(ValueError, match="shape"):
            env.step(bad)


@pytest.mark.parametrize("name", sorted(DIVERGENCES))
@pytest.mark.parametrize("part", ["weights", "means", "covs"])
@pytest.mark.parametrize("which", ["f", "g"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_divergence_rejects_nan_in_unvalidated_mixture(name, part, which, bad):
    f = GaussianMixture(np.ones(2), np.array([[0.0, 0.0], [1.0, 0.0]]), np.stack([np.eye(2)] * 2))
    g = GaussianMixture(np.ones(2), np.array([[0.5, 0.0], [2.0, 1.0]]), np.stack([np.eye(2)] * 2))
    arrays = {"weights": f.weights.copy(), "means": f.means.copy(), "covs": f.covs.copy()}
    arrays[part].flat[1] = bad
    broken = GaussianMixture(arrays["weights"], arrays["means"], arrays["covs"], validate=False)
    args = (broken, g) if which == "f" else (f, broken)
    with pytest.raises(ValueError, match=f"{which}.{part} contains NaN or inf"):
        divergence(name, *args)
    with pytest.raises(ValueError, match=f"{part} must be finite"):  # validated: at construction
        GaussianMixture(arrays["weights"], arrays["means"], arrays["covs"])


# --------------------------------------------------------------------------- class 6: overflow
@pytest.mark.parametrize(
    ("override", "path"),
    [
        ({"max_accel": 1e300}, "dynamics.max_accel"),
        ({"reward.scale": 1e308}, "reward.scale"),
        ({"max_accel": float("inf")}, "dynamics.max_accel"),
        ({"reward": {"scale": 1e7}}, "reward.scale"),
    ],
)
def test_overflowing_physical_parameters_rejected(override, path):
    with pytest.raises(ValueError, match=path.replace(".", r"\.")):
        gym.make("RFSSwarm-v0", **override)


@pytest.mark.parametrize("env_id", ["RFSSwarm-v0", "RFSSwarmMeanOnly-v0"])
@pytest.mark.parametrize("divergence_name", sorted(DIVERGENCES))
def test_rewards_finite_at_the_bounds(env_id, divergence_name):
    """The rule: with every bounded parameter at its bound the rewards stay finite."""
    b = PLAUSIBLE
    env = gym.make(
        env_id,
        max_accel=b["accel"],
        **{"dynamics.max_speed": b["speed"]},
        divergence=divergence_name,
        dynamics={"arena": (-b["length"], b["length"], -b["length"], b["length"])},
        reward={
            "scale": b["reward_weight"],
            "control_cost": b["reward_weight"],
            "quadratic_weight": b["reward_weight"],
            "attraction_weight": b["reward_weight"],
        },
        formation={"scale": b["length"] / 2},
        n_agents=40,
    )
    obs, info = env.reset(seed=0)
    ones = np.ones(env.action_space.shape, dtype=np.float32)
    for a in (ones, -ones, ones, env.action_space.sample()):
        obs, reward, _, _, info = env.step(a)
        assert np.isfinite(reward) and np.isfinite(info["divergence"])
        assert np.all(np.isfinite(obs))


def _far(sep: float, d: int = 2) -> tuple[GaussianMixture, GaussianMixture]:
    f = GaussianMixture(
        np.array([1.0, 2.0]),
        np.array([[0.0] * d, [1.0] + [0.0] * (d - 1)]),
        np.stack([np.eye(d)] * 2),
    )
    g = GaussianMixture(np.ones(1), np.array([[sep] + [0.0] * (d - 1)]), np.eye(d)[None])
    return f, g


@pytest.mark.parametrize("name", sorted(DIVERGENCES))
def test_divergence_at_1e155_apart_is_never_silently_non_finite(name):
    """The issue's example: ~1e155 apart. L2 stays finite; the others exceed float64 there
    (D_CS ~ |d|^2 / 4 = 2.5e309) and raise a clear error instead of inf / NaN gradients."""
    f, g = _far(1e155)
    if name == "l2":
        value, grad = divergence(name, f, g, return_grad=True)
        assert np.isfinite(value) and np.isfinite(grad.means).all()
        assert np.isfinite(grad.weights).all()
        return
    with pytest.raises(DivergenceOverflowError, match="overflows float64"):
        divergence(name, f, g, return_grad=True)
    with pytest.raises(ValueError):  # a ValueError too
        divergence(name, f, g)


@pytest.mark.parametrize("name", sorted(DIVERGENCES))
@pytest.mark.parametrize("d", [2, 4])
def test_divergence_finite_or_clear_error_at_every_separation(name, d):
    """The rule: over separations 1 .. 1e300 (and both dimensions of the kernels), values and
    gradients are finite, or DivergenceOverflowError is raised; they are finite up to 1e154."""
    for sep in np.logspace(0, 300, 41):
        f, g = _far(float(sep), d)
        try:
            value, grad = divergence(name, f, g, return_grad=True)
        except DivergenceOverflowError:
            assert sep > 1e154 and name != "l2"
            continue
        assert (np.isfinite(value) and value >= -1e-12) or name == "l2_quadratic"
        assert np.isfinite(grad.means).all() and np.isfinite(grad.weights).all()


def test_cauchy_schwarz_far_apart_value_and_gradient():
    """Finite and right far apart: D_CS -> |d|^2 / 4 + const, dD/dm of the near component of
    g -> responsibility-weighted C^-1 d (C = 2 I)."""
    f = GaussianMixture(np.ones(1), np.zeros((1, 2)), np.eye(2)[None])
    for sep in (1e3, 1e100, 1e150):
        g = GaussianMixture(np.ones(1), np.array([[sep, 0.0]]), np.eye(2)[None])
        value, grad = divergence("cauchy_schwarz", f, g, return_grad=True)
        assert value == pytest.approx(sep**2 / 4, rel=1e-9)
        np.testing.assert_allclose(grad.means[0], [-sep / 2, 0.0], rtol=1e-9)
        assert np.isfinite(grad.weights).all()


def test_cauchy_schwarz_weight_gradient_overflow_is_named():
    """A zero-weight slot of f next to g while f's mass is 60 sigma away: dD/dw of the slot is
    ~exp(900), beyond float64: a clear error about the weight gradient, not -inf / NaN; the
    value alone stays finite and equals the value without the slot."""
    f = GaussianMixture(
        np.array([1.0, 0.0]), np.array([[60.0, 0.0], [0.0, 0.0]]), np.stack([np.eye(2)] * 2)
    )
    g = GaussianMixture(np.ones(1), np.zeros((1, 2)), np.eye(2)[None])
    with pytest.raises(DivergenceOverflowError, match="derivative by a weight"):
        divergence("cauchy_schwarz", f, g, return_grad=True)
    alone = GaussianMixture(np.ones(1), np.array([[60.0, 0.0]]), np.eye(2)[None])
    assert divergence("cauchy_schwarz", f, g) == divergence("cauchy_schwarz", alone, g)
