"""RLlib over the batched core: RFSSwarmVectorMultiAgentEnv and RFSSwarmEnvRunner.

Needs the ``rllib`` extra (skipped without it). The native vector env must give, swarm for
swarm, the dicts that RLlib's ``SyncVectorMultiAgentEnv`` over ``RFSSwarmMultiAgentEnv``
adapters gives (same seeds, same actions, across births, deaths and autoresets). The test that
starts Ray is marked ``rllib`` (``.ci/run`` runs ``pytest -m rllib``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BASELINES = Path(__file__).resolve().parents[2] / "baselines"
# births and deaths from the first steps, an episode short enough to autoreset
TURNOVER = {"birth": {"rate": 1.0}, "survival": {"survival_prob": 0.9}}
SHORT = {"n_agents": 10, "max_cycles": 12, **TURNOVER}


def _modules():
    pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    from rfs_swarm_env.envs import rllib as rllib_env
    from rfs_swarm_env.envs import rllib_vector

    return rllib_env, rllib_vector


def _context(cfg, worker=0, vector=0):
    from ray.rllib.env.env_context import EnvContext

    return EnvContext(dict(cfg), worker_index=worker, vector_index=vector)


def _assert_dict_equal(a: dict, b: dict, what: str) -> None:
    assert list(a) == list(b) or set(a) == set(b), f"{what}: keys {sorted(a)} != {sorted(b)}"
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), f"{what}[{k}]"
        else:
            assert a[k] == b[k], f"{what}[{k}]: {a[k]!r} != {b[k]!r}"


def _sync_step(env, action, ended):
    """``SyncVectorMultiAgentEnv``'s ``next_step`` autoreset of one adapter."""
    if ended:
        obs, infos = env.reset()
        rew = dict.fromkeys(env.possible_agents, 0.0)
        done = {**dict.fromkeys(env.possible_agents, False), "__all__": False}
        return obs, rew, done, dict(done), infos
    return env.step(action)


# ------------------------------------------------------------------ without Ray
def test_missing_rllib_extra_is_one_line():
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "try:\n"
        "    import rfs_swarm_env.envs.rllib_vector\n"
        "except ImportError as e:\n"
        "    print(type(e).__name__, e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    line = out.stdout.strip()
    assert line.startswith("MissingExtraError rfs_swarm_env.envs.rllib_vector needs the 'rllib'")
    assert "\n" not in line


@pytest.mark.parametrize("worker", [0, 2])
def test_rows_equal_separate_adapters(worker):
    """Each row equals an ``RFSSwarmMultiAgentEnv`` of its vector index under the runner's
    ``next_step`` autoreset, dict for dict, through births, deaths and autoresets."""
    rllib_env, rllib_vector = _modules()
    n = 3
    vec = rllib_vector.RFSSwarmVectorMultiAgentEnv(n, _context(SHORT, worker))
    singles = [rllib_env.RFSSwarmMultiAgentEnv(_context(SHORT, worker, i)) for i in range(n)]
    assert vec.possible_agents == singles[0].possible_agents
    obs, infos = vec.reset(seed=7)
    for i, env in enumerate(singles):
        o, f = env.reset(seed=7 + i)  # SyncVectorMultiAgentEnv's seeds
        _assert_dict_equal(obs[i], o, f"reset obs {i}")
        _assert_dict_equal(infos[i], f, f"reset infos {i}")
        assert set(vec.envs[i].agents) == set(env.agents)
    rng = np.random.default_rng(0)
    ended = np.zeros(n, dtype=bool)
    to_act = [list(o) for o in obs]
    births = deaths = resets = 0
    for t in range(40):
        actions = [
            {a: rng.uniform(-1.2, 1.2, 2).astype(np.float32) for a in names} for names in to_act
        ]
        out = vec.step(actions)
        assert isinstance(out[0], list) and all(isinstance(x, np.ndarray) for x in out[1:])
        for i, env in enumerate(singles):
            ref = _sync_step(env, actions[i], ended[i])
            for j, what in enumerate(("obs", "rewards", "terminateds", "truncateds", "infos")):
                _assert_dict_equal(out[j][i], ref[j], f"step {t} env {i} {what}")
            assert set(vec.envs[i].agents) == set(env.agents)
            if ended[i]:
                resets += 1
                to_act[i] = list(ref[0])
                ended[i] = False
                continue
            births += sum(a not in actions[i] for a in ref[0])
            deaths += sum(v for a, v in ref[2].items() if a != "__all__")
            to_act[i] = [a for a in ref[0] if not (ref[2][a] or ref[3][a])]
            ended[i] = ref[2]["__all__"] or ref[3]["__all__"]
    assert births > 0 and deaths > 0 and resets >= n


def test_infos_none_difference_reward_and_base_seed():
    rllib_env, rllib_vector = _modules()
    cfg = {**SHORT, "infos": "none", "seed": 11, "team_reward": "difference"}
    vec = rllib_vector.RFSSwarmVectorMultiAgentEnv(2, _context(cfg))
    singles = [rllib_env.RFSSwarmMultiAgentEnv(_context(cfg, 0, i)) for i in range(2)]
    obs, infos = vec.reset()  # no RLlib seed: env_config["seed"] + vector index
    refs = [env.reset() for env in singles]
    for i in range(2):
        _assert_dict_equal(obs[i], refs[i][0], "obs")
        assert infos[i] == {a: {} for a in obs[i]}
    actions = [dict.fromkeys(o, np.zeros(2, np.float32)) for o in obs]
    out = vec.step(actions)
    for i, env in enumerate(singles):
        ref = env.step(actions[i])
        for j in range(5):
            _assert_dict_equal(out[j][i], ref[j], f"step {j}")


def test_spaces_and_slots_as_the_runner_reads_them():
    rllib_env, rllib_vector = _modules()
    from gymnasium import spaces
    from ray.rllib.env.multi_agent_env import MultiAgentEnv

    vec = rllib_vector.RFSSwarmVectorMultiAgentEnv(2, {"n_agents": 5, "max_cycles": 10})
    single = rllib_env.RFSSwarmMultiAgentEnv({"n_agents": 5, "max_cycles": 10})
    assert set(vec.single_observation_spaces) == set(single.possible_agents)
    assert isinstance(vec.single_observation_space, spaces.Dict)
    assert isinstance(vec.single_action_space, spaces.Dict)
    a = single.possible_agents[-1]
    assert vec.single_observation_spaces[a] == single.get_observation_space(a)
    assert vec.single_action_spaces[a] == single.get_action_space(a)
    slot = vec.envs[1].unwrapped
    assert isinstance(slot, MultiAgentEnv) and slot.possible_agents == single.possible_agents
    assert slot.get_observation_space(a) == single.get_observation_space(a)
    assert slot.get_action_space(a) == single.get_action_space(a)
    with pytest.raises(RuntimeError, match="row of a batched env"):
        slot.reset(seed=0)


def test_bad_input_raises():
    _, rllib_vector = _modules()
    with pytest.raises(ValueError, match="render"):
        rllib_vector.RFSSwarmVectorMultiAgentEnv(2, {"render_mode": "rgb_array"})
    with pytest.raises(ValueError, match="infos"):
        rllib_vector.RFSSwarmVectorMultiAgentEnv(2, {"infos": "some"})
    with pytest.raises(ValueError, match="num_envs"):
        rllib_vector.RFSSwarmVectorMultiAgentEnv(0, {})
    vec = rllib_vector.RFSSwarmVectorMultiAgentEnv(2, {"n_agents": 4, "max_cycles": 10})
    obs, _ = vec.reset(seed=0)
    zero = np.zeros(2, np.float32)
    good = [dict.fromkeys(o, zero) for o in obs]
    with pytest.raises(ValueError, match="one dict per env"):
        vec.step(good[:1])
    missing = [dict(good[0]), {}]
    with pytest.raises(ValueError, match=r"env 1: .*missing"):
        vec.step(missing)
    unknown = [dict(good[0]), {**good[1], "agent_x": zero}]
    with pytest.raises(ValueError, match="unknown agents"):
        vec.step(unknown)
    nan = [dict(good[0]), {**good[1], "agent_0": np.array([np.nan, 0.0])}]
    with pytest.raises(ValueError, match="NaN"):
        vec.step(nan)
    shape = [dict(good[0]), {**good[1], "agent_0": np.zeros(3)}]
    with pytest.raises(ValueError, match="shape"):
        vec.step(shape)
    vec.step(good)  # still usable after rejected input


def test_train_rllib_vectorize_option():
    _modules()
    train = _train_rllib()
    parse = train.build_parser().parse_args
    assert train.vectorize_mode(parse([]), "multi") == "native"
    assert train.vectorize_mode(parse(["--vectorize", "sync"]), "multi") == "sync"
    assert train.vectorize_mode(parse([]), "single") == "sync"
    with pytest.raises(SystemExit, match="multi-agent task only"):
        train.vectorize_mode(parse(["--vectorize", "native"]), "single")
    from rfs_swarm_env.envs.rllib_vector import RFSSwarmEnvRunner

    config = train.build_config(parse(["--envs-per-runner", "3"]), "multi", dict(SHORT))
    assert config.env_runner_cls is RFSSwarmEnvRunner and config.num_envs_per_env_runner == 3
    sync = train.build_config(parse(["--vectorize", "sync"]), "multi", dict(SHORT))
    assert sync.env_runner_cls is None


# ------------------------------------------------------------------ in-process Ray instance
@pytest.fixture(scope="module")
def ray_local():
    _modules()
    import ray

    train = _train_rllib()
    ray.init(
        num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env=train.RUNTIME_ENV
    )
    from rfs_swarm_env.envs import rllib as rllib_env

    rllib_env.register()
    yield ray
    ray.shutdown()


def _train_rllib():
    if str(BASELINES) not in sys.path:
        sys.path.insert(0, str(BASELINES))
    import train_rllib

    return train_rllib


@pytest.mark.rllib
def test_native_runner_ppo_iteration_births_and_deaths(ray_local):
    train = _train_rllib()
    args = train.build_parser().parse_args(
        ["--num-env-runners", "1", "--envs-per-runner", "4", "--vectorize", "native"]
        + ["--num-epochs", "1", "--train-batch-size", "200", "--minibatch-size", "200"]
    )
    cfg = {"n_agents": 10, "max_cycles": 25, "birth": {"rate": 3.0}}
    cfg["survival"] = {"survival_prob": 0.9}
    algo = train.build_config(args, "multi", cfg).build_algo()
    try:
        result = algo.train()
        row = train.progress_row(result, 1, 0.0)
        assert row["env_steps_sampled"] >= 200 and row["agent_steps_sampled"] > 200
        assert row["num_episodes"] >= 1

        def summarize(runner):  # a closure: pickled by value to the runner actor
            from rfs_swarm_env._kernels import threads

            assert threads.PARALLEL_MIN_WORK is None  # a 1-CPU runner: serial kernels
            eps = runner.sample(num_timesteps=120, random_actions=False)
            born = died = 0
            for ep in eps:
                for aid, sa in ep.agent_episodes.items():
                    born += int(aid.split("_")[1]) >= 10
                    died += bool(sa.is_terminated)
            return type(runner).__name__, type(runner.env).__name__, runner.num_envs, born, died

        (name, env, n_envs, born, died), *_ = algo.env_runner_group.foreach_env_runner(
            summarize, local_env_runner=False
        )
        assert (name, env, n_envs) == ("RFSSwarmEnvRunner", "RFSSwarmVectorMultiAgentEnv", 4)
        assert born > 0 and died > 0
    finally:
        algo.stop()
