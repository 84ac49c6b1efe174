"""Ray RLlib scale-out: the MultiAgentEnv adapter, train_rllib.py, a local cluster, evaluate.py.

Everything but the first two tests needs the ``rllib`` extra and is skipped without it. The
tests that start Ray are marked ``rllib``; ``.ci/run`` runs them explicitly after the default
suite (``python -m pytest -q -m rllib``).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
BASELINES = ROOT / "baselines"
# births and deaths within the first steps (the env checker runs a single step)
TURNOVER = {"birth": {"rate": 3.0}, "survival": {"survival_prob": 0.9}}
SMALL = {"n_agents": 10, "max_cycles": 25}


def _rllib():
    pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    from rfs_swarm_env.envs import rllib as rllib_env

    return rllib_env


def _baseline(name: str):
    if str(BASELINES) not in sys.path:
        sys.path.insert(0, str(BASELINES))
    import importlib

    return importlib.import_module(name)


def _ppo_args(runners: int, batch: int, *extra: str) -> list[str]:
    """train_rllib.py arguments: one PPO epoch over one ``batch``-step minibatch."""
    return [
        *("--num-env-runners", str(runners), "--num-epochs", "1"),
        *("--train-batch-size", str(batch), "--minibatch-size", str(batch)),
        *extra,
    ]


def _one_iteration(runners: int, *extra: str) -> list[str]:
    """train_rllib.py arguments: one 100-step iteration on the ``SMALL`` env."""
    return _ppo_args(runners, 100, "--iterations", "1", "--env-config", json.dumps(SMALL), *extra)


# ------------------------------------------------------------------ core install, extras
def test_package_import_does_not_import_ray():
    code = "import sys, rfs_swarm_env; print('ray' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_missing_rllib_extra_is_one_line():
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "from rfs_swarm_env.utils.extras import missing_extra\n"
        "print(missing_extra('rllib', 'train_rllib.py'))\n"
        "try:\n"
        "    import rfs_swarm_env.envs.rllib\n"
        "except ImportError as e:\n"
        "    print(type(e).__name__, e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    lines = out.stdout.strip().splitlines()
    assert lines[0] == (
        "train_rllib.py needs the 'rllib' extra (ray is not installed): pip install -e \".[rllib]\""
    )
    assert lines[1].startswith("MissingExtraError rfs_swarm_env.envs.rllib needs the 'rllib'")


# ------------------------------------------------------------------ the adapter, no Ray instance
def test_env_checker_with_births_and_deaths():
    rllib_env = _rllib()
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    env = rllib_env.RFSSwarmMultiAgentEnv({**SMALL, **TURNOVER})
    obs, _ = env.reset(seed=42)
    initial = set(obs)
    check_multiagent_environments(env)  # reset(seed=42) and one step
    # the checked step had both (same seed, same step)
    obs2, _ = env.reset(seed=42)
    assert set(obs2) == initial
    acts = {a: env.get_action_space(a).sample() for a in env.alive_agents()}
    env.reset(seed=42)
    _, _, term, _, _ = env.step(acts)
    assert any(term[a] for a in term if a != "__all__"), "no death in the checked step"
    assert set(env.agents) - initial, "no birth in the checked step"


def test_rollout_semantics():
    rllib_env = _rllib()
    env = rllib_env.RFSSwarmMultiAgentEnv({**SMALL, **TURNOVER, "max_cycles": 40})
    pool = set(env.possible_agents)
    assert set(env.observation_spaces) == pool == set(env.action_spaces)
    assert len(pool) > 10
    obs, infos = env.reset(seed=3)
    initial, done, born, died = set(obs), set(), set(), set()
    assert initial == {f"agent_{i}" for i in range(10)}
    for _ in range(100):
        acts = {a: env.get_action_space(a).sample() for a in env.alive_agents()}
        obs, rew, term, trunc, infos = env.step(acts)
        assert "__all__" in term and "__all__" in trunc
        keys = set(obs)
        assert keys <= pool and not keys & done, "a done agent reappeared"
        assert set(rew) == keys == set(infos) == set(term) - {"__all__"}
        for a, o in obs.items():
            assert env.observation_spaces[a].contains(o), a
        born |= keys - set(acts)  # newborns: first observation, no action yet
        died |= {a for a in keys if term[a]}
        done |= {a for a in keys if term[a] or trunc[a]}
        assert set(env.alive_agents()) == keys - done
        assert set(env.agents) == set(env.alive_agents()) | {a for a in keys if a in done}
        if term["__all__"] or trunc["__all__"]:
            break
    assert trunc["__all__"] and not term["__all__"]
    assert born and died and not born & initial
    assert env.simulator.step_count == 40


def test_seeding_matches_parallel_env_and_mixes_per_worker():
    rllib_env = _rllib()
    from ray.rllib.env.env_context import EnvContext

    import rfs_swarm_env

    par = rfs_swarm_env.parallel_env(**SMALL)
    ref, _ = par.reset(seed=5)
    env = rllib_env.env_creator(dict(SMALL))
    obs, _ = env.reset(seed=5)
    assert all(np.array_equal(obs[a], ref[a]) for a in ref)  # worker 0: the seed as given
    w1 = rllib_env.env_creator(EnvContext(dict(SMALL), worker_index=1))
    w2 = rllib_env.env_creator(EnvContext(dict(SMALL), worker_index=2))
    o1, _ = w1.reset(seed=5)
    o2, _ = w2.reset(seed=5)
    assert not np.array_equal(o1["agent_0"], ref["agent_0"])
    assert not np.array_equal(o1["agent_0"], o2["agent_0"])
    again = rllib_env.env_creator(EnvContext(dict(SMALL), worker_index=1))
    assert np.array_equal(again.reset(seed=5)[0]["agent_0"], o1["agent_0"])
    # no seed from RLlib: env_config["seed"] + vector_index seeds the first reset
    v0 = rllib_env.env_creator(EnvContext({**SMALL, "seed": 9}, worker_index=1, vector_index=0))
    v1 = rllib_env.env_creator(EnvContext({**SMALL, "seed": 9}, worker_index=1, vector_index=1))
    v0b = rllib_env.env_creator(EnvContext({**SMALL, "seed": 9}, worker_index=1, vector_index=0))
    a0, b0 = v0.reset()[0]["agent_0"], v0b.reset()[0]["agent_0"]
    assert np.array_equal(a0, b0) and not np.array_equal(a0, v1.reset()[0]["agent_0"])


def test_creator_cloudpickles_by_reference():
    rllib_env = _rllib()
    from ray import cloudpickle

    blob = cloudpickle.dumps((rllib_env.env_creator, rllib_env.shared_policy_mapping))
    assert len(blob) < 400  # by reference: module + name, no captured state
    code = (
        "import sys, pickle\n"
        "creator, mapping = pickle.loads(sys.stdin.buffer.read())\n"
        "env = creator({'n_agents': 5, 'max_cycles': 3})\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(len(obs), mapping('agent_3'))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], input=blob, capture_output=True, check=True, timeout=120
    )
    assert out.stdout.decode().split() == ["5", "shared"]


def test_commander_creator_flattens_action():
    rllib_env = _rllib()
    env = rllib_env.single_env_creator({"env_id": "RFSSwarm-v0", "action_repeat": 2})
    inner = env.env.action_space
    assert env.action_space.shape == (int(np.prod(inner.shape)),)
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert env.unwrapped.simulator.step_count == 2 and "divergence" in info


def test_bad_env_config_raises_the_envs_message():
    rllib_env = _rllib()
    with pytest.raises((ValueError, TypeError), match="n_agnets"):
        rllib_env.env_creator({"n_agnets": 5})
    with pytest.raises(ValueError, match="infos"):
        rllib_env.env_creator({"infos": "some"})


# ------------------------------------------------------------------ train_rllib.py: bad input
def test_train_rllib_bad_input(tmp_path):
    _rllib()
    train = _baseline("train_rllib")
    with pytest.raises(SystemExit, match="unknown env id 'NoSuchSwarm-v0'"):
        train.main(["--env", "NoSuchSwarm-v0", "--checkpoint-dir", str(tmp_path)])
    with pytest.raises(SystemExit) as exc:
        train.main(["--env-config", '{"n_agnets": 5}', "--checkpoint-dir", str(tmp_path)])
    # the env's own message (its config validation), in the driver, before any actor starts
    assert "rejected by the env" in str(exc.value) and "n_agnets" in str(exc.value)
    with pytest.raises(SystemExit, match="no RLlib checkpoint"):
        train.main(["--resume", str(tmp_path / "missing"), "--checkpoint-dir", str(tmp_path)])
    evaluate = _baseline("evaluate")
    with pytest.raises(SystemExit, match="no RLlib checkpoint"):
        evaluate.main(["--policy", f"rllib:{tmp_path / 'missing'}", "--no-plots", "--no-video"])


# ------------------------------------------------------------------ a real local cluster
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout: float, head: subprocess.Popen, log: Path) -> None:
    """Wait for the head's GCS port; fail early, with the head's output, if it exits."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        if head.poll() is not None:
            raise RuntimeError(f"ray start exited ({head.returncode}):\n{log.read_text()[-3000:]}")
        time.sleep(0.5)
    raise TimeoutError(
        f"ray head did not open port {port} in {timeout} s:\n{log.read_text()[-3000:]}"
    )


@pytest.mark.rllib
def test_local_cluster_train_checkpoint_evaluate(tmp_path):
    _rllib()
    ray_exe = Path(sys.executable).with_name("ray")
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # short: ray's socket paths are limited
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    log = tmp_path / "ray_head.log"
    with open(log, "w") as out:
        head = subprocess.Popen(
            [
                str(ray_exe),
                "start",
                "--head",
                "--block",
                f"--port={port}",
                "--node-ip-address=127.0.0.1",
                "--num-cpus=3",
                "--include-dashboard=false",
                "--disable-usage-stats",
                f"--temp-dir={temp}",
            ],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: stopped below, and only it
        )
    run = tmp_path / "run"
    try:
        _wait_port(port, 240, head, log)  # a first start on a fresh 2-core machine: slow
        cmd = [
            sys.executable,
            str(BASELINES / "train_rllib.py"),
            *("--address", f"127.0.0.1:{port}", "--checkpoint-dir", str(run)),
            *_one_iteration(2),
        ]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
        assert "iter    1" in out.stdout
    finally:
        try:
            os.killpg(head.pid, signal.SIGTERM)  # ray start --block stops its processes
            head.wait(timeout=30)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
        try:
            os.killpg(head.pid, signal.SIGKILL)  # anything of that group still there
        except ProcessLookupError:
            pass
        shutil.rmtree(temp, ignore_errors=True)
    record = json.loads((run / "config.json").read_text())
    assert record["ray_address"] == f"127.0.0.1:{port}"
    assert record["cluster_resources"]["CPU"] == 3
    assert record["iterations_trained"] == 1 and record["versions"]["ray"] != "not installed"
    assert (run / "checkpoint" / "rllib_checkpoint.json").exists()
    # restorable: the shared module loads, and evaluate.py runs it on the same table
    evaluate = _baseline("evaluate")
    summary = evaluate.main(
        ["--parallel-task", "rfs_swarm_env:parallel_env@" + json.dumps(SMALL), "--episodes", "1"]
        + ["--policy", f"rllib:{run}", "--policy", "zero", "--no-plots", "--no-video"]
        + ["--out", str(tmp_path / "eval")]
    )
    rows = {r["policy"]: r for r in summary["summary"]}
    assert set(rows) == {"rllib:run", "zero"}
    assert np.isfinite(rows["rllib:run"]["final"][0])


# ------------------------------------------------------------------ in-process Ray instance
@pytest.fixture(scope="module")
def ray_local():
    _rllib()
    import ray

    train = _baseline("train_rllib")
    ray.init(
        num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env=train.RUNTIME_ENV
    )
    from rfs_swarm_env.envs import rllib as rllib_env

    rllib_env.register()
    yield ray
    ray.shutdown()


def _args(*extra: str):
    train = _baseline("train_rllib")
    return train, train.build_parser().parse_args(_ppo_args(1, 200, *extra))


@pytest.mark.rllib
def test_ppo_iteration_samples_births_and_deaths(ray_local):
    train, args = _args()
    cfg = {**SMALL, **TURNOVER}
    algo = train.build_config(args, "multi", cfg).build_algo()
    try:
        result = algo.train()
        row = train.progress_row(result, 1, 0.0)
        assert row["env_steps_sampled"] >= 200 and row["agent_steps_sampled"] > 200

        def summarize(runner):
            n0 = 10
            eps = runner.sample(num_timesteps=120, random_actions=False)
            born, died, ids = 0, 0, set()
            for ep in eps:
                for aid, sa in ep.agent_episodes.items():
                    ids.add(aid)
                    born += int(aid.split("_")[1]) >= n0
                    died += bool(sa.is_terminated)
            return born, died, len(ids)

        (born, died, n_ids), *_ = algo.env_runner_group.foreach_env_runner(
            summarize, local_env_runner=False
        )
        assert born > 0 and died > 0 and n_ids > 10
    finally:
        algo.stop()


@pytest.mark.rllib
def test_seeded_runs_repeat_and_resume(ray_local, tmp_path):
    train = _baseline("train_rllib")
    common = _one_iteration(1, "--quiet")

    def progress(out: Path) -> list[dict]:
        return json.loads((out / "config.json").read_text())["progress"]

    a = train.main([*common, "--seed", "3", "--checkpoint-dir", str(tmp_path / "a")])
    b = train.main([*common, "--seed", "3", "--checkpoint-dir", str(tmp_path / "b")])
    c = train.main([*common, "--seed", "4", "--checkpoint-dir", str(tmp_path / "c")])
    ra, rb, rc = (progress(x)[0]["episode_return_mean"] for x in (a, b, c))
    assert ra == rb and ra != rc
    assert progress(a)[0]["agent_steps_sampled"] == progress(b)[0]["agent_steps_sampled"]
    d = train.main(
        [*common, "--seed", "3", "--resume", str(a / "checkpoint")]
        + ["--checkpoint-dir", str(tmp_path / "d")]
    )
    assert (
        progress(d)[0]["env_steps_sampled_lifetime"] > progress(a)[0]["env_steps_sampled_lifetime"]
    )
