"""Smoke tests of ``baselines/train_ppo.py`` and ``baselines/evaluate.py`` on the real envs."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]
# a small, short task: trains and evaluates in seconds
SMALL = {"n_agents": 16, "max_episode_steps": 12}


def _load(name: str):
    path = ROOT / "baselines" / f"{name}.py"
    sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location(f"baselines_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def train_ppo():
    pytest.importorskip("rfs_swarm_env.envs.gymnasium_env")
    return _load("train_ppo")


@pytest.fixture(scope="module")
def evaluate():
    pytest.importorskip("rfs_swarm_env.envs.gymnasium_env")
    return _load("evaluate")


def _train_args(out: Path, *extra: str) -> list[str]:
    return [
        "--env-kwargs",
        json.dumps(SMALL),
        "--total-timesteps",
        "256",
        "--n-steps",
        "64",
        "--batch-size",
        "64",
        "--n-epochs",
        "2",
        "--net-arch",
        "32",
        "--eval-freq",
        "128",
        "--n-eval-episodes",
        "1",
        "--checkpoint-freq",
        "128",
        "--no-progress-bar",
        "--verbose",
        "0",
        "--out",
        str(out),
        *extra,
    ]


def _params(path: Path) -> dict[str, np.ndarray]:
    from stable_baselines3 import PPO

    model = PPO.load(path, device="cpu")
    return {k: v.numpy() for k, v in model.policy.state_dict().items()}


def _check_run(out: Path, setting: str) -> dict:
    for rel in ("model.zip", "vecnormalize.pkl", "config.json", "eval/evaluations.npz"):
        assert (out / rel).is_file(), rel
    assert (out / "best" / "best_model.zip").is_file()
    assert list((out / "checkpoints").glob("ppo_*_steps.zip"))
    assert list((out / "tb").rglob("events.out.tfevents.*"))
    with zipfile.ZipFile(out / "model.zip") as zf:
        assert "policy.pth" in zf.namelist()
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["setting"] == setting
    # stops at the budget, in the documented unit (SB3's samples: decisions or agent slots)
    assert cfg["timesteps_trained"] == cfg["timesteps_requested"] == 256
    unit = "agent-slot steps" if setting == "multi-agent" else "decisions"
    assert cfg["timesteps_unit"] == unit
    for pkg in ("torch", "stable_baselines3", "gymnasium", "rfs_swarm_env", "numpy"):
        assert cfg["versions"][pkg] not in ("", "not installed")
    assert cfg["env_config"] is not None
    ev = np.load(out / "eval" / "evaluations.npz")
    assert ev["timesteps"].size >= 1 and np.all(np.isfinite(ev["results"]))
    assert np.all(np.isfinite(ev["final_divergence"]))
    return cfg


def test_single_agent_train_evaluate(tmp_path, train_ppo, evaluate):
    run = tmp_path / "ppo"
    train_ppo.main(
        _train_args(run, "--env", "RFSSwarm-v0", "--n-envs", "2", "--action-repeat", "2")
    )
    cfg = _check_run(run, "single-agent")
    assert cfg["env_id"] == "RFSSwarm-v0" and cfg["env_kwargs"] == SMALL
    assert cfg["action_repeat"] == 2 and cfg["env_steps_trained"] == 2 * cfg["timesteps_trained"]
    assert list((run / "monitor").glob("*.monitor.csv"))

    out = tmp_path / "eval"
    summary = evaluate.main(
        [
            "--task",
            "RFSSwarm-v0@" + json.dumps(SMALL),
            "--policy",
            f"ppo=ppo:{run}",
            "--policy",
            "mpc",
            "--policy",
            "zero",
            "--policy",
            "random",
            "--episodes",
            "2",
            "--out",
            str(out),
            "--video-every",
            "4",
            "--video-size",
            "96",
        ]
    )
    rows = {r["policy"]: r for r in summary["summary"]}
    assert set(rows) == {"ppo", "mpc", "zero", "random"}
    for r in rows.values():
        assert r["episodes"] == 2
        for key in ("final", "integrated"):
            mean, std, lo, hi = r[key]
            assert all(math.isfinite(v) for v in (mean, std, lo, hi))
            assert lo <= mean <= hi
        assert 0.0 <= r["reach_rate"] <= 1.0
        assert math.isfinite(r["effort"][0]) and r["policy_ms"] > 0
    assert rows["zero"]["effort"][0] == 0.0 and rows["random"]["effort"][0] > 0.0
    for r in rows.values():  # the physical measures (rfs_swarm_env.gm.metrics)
        assert 0.0 <= r["near_target"][0] <= 1.0 and r["group_spread"][0] > 0.0
    table = (out / "results.md").read_text()
    assert "agents within 1 m of a target" in table and "group spread (m" in table
    # the learning curve's x-axis is in the unit of --total-timesteps (decisions), not x repeat
    curve = evaluate.load_learning_curve(run)
    assert curve["eval_t"].max() == cfg["timesteps_trained"] == 256
    assert curve["train_steps"].max() <= 256
    # the same seeds for every policy: identical initial divergence
    eps = summary["episodes"]["RFSSwarm-v0 " + json.dumps(SMALL, separators=(",", ":"))]
    d0 = {p: [e["divergence"][0] for e in v] for p, v in eps.items()}
    assert all(np.allclose(v, d0["zero"]) for v in d0.values())
    assert (out / "results.md").read_text().count("\n| RFSSwarm-v0") == 4
    for name in ("results.json", "results_divergence.png", "results_learning_curve.png"):
        assert (out / name).stat().st_size > 0
    videos = sorted((out / "videos").glob("*.mp4"))
    assert len(videos) == 4 and all(v.stat().st_size > 0 for v in videos)

    # a checkpoint is loaded with its own normalisation statistics (SB3's file naming) ...
    ckpt = sorted((run / "checkpoints").glob("ppo_*_steps.zip"))[-1]
    stats = evaluate.normalisation_stats(ckpt)
    assert (
        stats is not None and stats.name == ckpt.stem.replace("ppo_", "ppo_vecnormalize_") + ".pkl"
    )
    assert evaluate.PPOPolicy(str(ckpt)).obs_rms is not None
    assert evaluate.normalisation_stats(run / "model.zip") == run / "vecnormalize.pkl"
    # ... and a model trained with normalised observations never runs without them
    stats.unlink()
    with pytest.raises(SystemExit, match="normalised observations"):
        evaluate.PPOPolicy(str(ckpt))


def test_seeded_training_is_deterministic(tmp_path, train_ppo):
    # the observer-free variant keeps this fast; the env's own determinism is tested with the env
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    gt = ("--env", "RFSSwarmGroundTruth-v0", "--n-envs", "2")
    train_ppo.main(_train_args(a, *gt, "--seed", "3"))
    train_ppo.main(_train_args(b, *gt, "--seed", "3"))
    train_ppo.main(_train_args(c, *gt, "--seed", "4"))
    pa, pb, pc = _params(a / "model.zip"), _params(b / "model.zip"), _params(c / "model.zip")
    assert all(np.array_equal(pa[k], pb[k]) for k in pa)
    assert not all(np.array_equal(pa[k], pc[k]) for k in pa)


def test_multi_agent_train_evaluate(tmp_path, train_ppo, evaluate):
    rfs = pytest.importorskip("rfs_swarm_env")
    if not hasattr(rfs, "parallel_env"):
        pytest.skip("rfs_swarm_env.envs.pettingzoo_env not available")
    small = {"n_agents": 8, "max_cycles": 10}
    run = tmp_path / "ppo_ma"
    args = _train_args(
        run, "--multi-agent", "--n-envs", "2", "--n-slots", "8", "--n-steps", "16",
        "--batch-size", "64",
    )  # fmt: skip
    # trained on the per-agent difference reward (as the committed run), evaluated on the default
    args[1] = json.dumps({**small, "team_reward": "difference", "observer": {"mode": "per_agent"}})
    train_ppo.main(args)
    cfg = _check_run(run, "multi-agent")
    assert cfg["agent_slot_steps"] == 256 and cfg["num_envs"] == 16  # 2 swarms x 8 slots
    assert cfg["env_steps_trained"] == 256 // 8 and cfg["vec_env"] == "native"
    assert evaluate.load_learning_curve(run)["eval_t"].max() == 256
    assert json.loads((run / "config.json").read_text())["env_kwargs"]["team_reward"] == (
        "difference"
    )
    out = tmp_path / "eval_ma"
    policies = ["--policy", f"ppo=ppo:{run}", "--policy", "dmpc", "--policy", "zero"]
    policies += ["--policy", "random"]
    summary = evaluate.main(
        [
            "--parallel-task",
            "rfs_swarm_env:parallel_env@" + json.dumps(small),
            *policies,
            "--episodes",
            "2",
            "--out",
            str(out),
            "--no-video",
        ]
    )
    rows = {r["policy"]: r for r in summary["summary"]}
    assert set(rows) == {"ppo", "dmpc", "zero", "random"}
    for r in rows.values():
        assert all(math.isfinite(v) for v in r["final"]) and r["episodes"] == 2
    assert (out / "results.md").is_file()


def test_rollout_budget_never_exceeds_the_request(train_ppo):
    # the issue's case: 4096 env steps, 2 copies, 512-step rollouts: four whole rollouts
    assert train_ppo.rollout_budget(4096, 512, 2) == (512, 4096, [])
    n_steps, budget, notes = train_ppo.rollout_budget(100, 512, 2)  # one rollout is too long
    assert (n_steps, budget) == (50, 100) and "--n-steps 50" in notes[0]
    n_steps, budget, notes = train_ppo.rollout_budget(1000, 64, 2)
    assert (n_steps, budget) == (64, 896) and "896 of the requested 1000" in notes[0]
    with pytest.raises(SystemExit, match="less than one step"):
        train_ppo.rollout_budget(3, 64, 4)


def test_bad_command_lines(tmp_path, train_ppo, evaluate):
    with pytest.raises(SystemExit, match="--env-kwargs"):
        train_ppo.main(["--env-kwargs", "{not json", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="JSON object"):
        train_ppo.main(["--env-kwargs", "[1, 2]", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="total-timesteps"):
        train_ppo.main(["--total-timesteps", "0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="unknown kind"):
        evaluate.main(["--policy", "sac:x", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="no model"):
        evaluate.main(["--policy", f"ppo:{tmp_path / 'missing'}", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="duplicate"):
        evaluate.main(["--policy", "zero", "--policy", "zero", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="--paired"):
        evaluate.main(["--policy", "zero", "--paired", "mpc", "--out", str(tmp_path)])


def test_statistics_helpers(evaluate):
    from scipy import stats

    x = np.array([1.0, 2.0, 4.0, 7.0])
    m, s, lo, hi = evaluate.mean_std_ci(x)
    assert m == pytest.approx(3.5) and s == pytest.approx(np.std(x, ddof=1))
    ref = stats.t.interval(0.95, 3, loc=3.5, scale=s / 2.0)
    assert (lo, hi) == pytest.approx(ref)
    assert evaluate.mean_std_ci([np.nan, 2.0]) == (2.0, 0.0, 2.0, 2.0)
    assert all(math.isnan(v) for v in evaluate.mean_std_ci([]))


def test_paired_comparison(evaluate):
    from scipy import stats

    rng = np.random.default_rng(3)
    base = rng.uniform(50.0, 100.0, size=8)
    gain = rng.uniform(1.0, 3.0, size=8)

    def eps(values, seeds):
        return [
            {"seed": int(s), "final_divergence": float(v), "integrated_divergence": 2.0 * v}
            for s, v in zip(seeds, values, strict=True)
        ]

    seeds = np.arange(8)
    # "b" lists its episodes in another order and has one seed more: matched by seed
    episodes = {
        "a": eps(base - gain, seeds),
        "b": eps(np.append(base, 1e6)[::-1], np.append(seeds, 99)[::-1]),
    }
    (row,) = evaluate.paired_comparison(episodes, "a")
    assert row["other"] == "b" and row["pairs"] == 8
    fin = row["final_divergence"]
    assert fin["mean_diff"] == pytest.approx(-gain.mean())
    assert fin["better_share"] == 1.0
    assert fin["relative"] == pytest.approx(-gain.mean() / base.mean())
    assert fin["p_value"] == pytest.approx(stats.ttest_rel(base - gain, base).pvalue)
    assert row["integrated_divergence"]["mean_diff"] == pytest.approx(-2.0 * gain.mean())
    text = evaluate.paired_markdown({"task": [row]})
    assert "| task | a − b | 8 |" in text and "100%" in text


def test_budget_to_reach_extrapolates_the_log_linear_trend(evaluate, tmp_path):
    t = np.array([1e5, 2e5, 4e5, 8e5, 1.6e6, 3.2e6])
    r = -1000.0 + 100.0 * np.log(t)  # exactly log-linear
    b = evaluate.budget_to_reach(t, np.stack([r - 5.0, r + 5.0], axis=1), target=r[-1] + 100.0)
    assert b["slope"] == pytest.approx(100.0) and b["slope_se"] == pytest.approx(0.0, abs=1e-9)
    assert b["t_star"] == pytest.approx(3.2e6 * math.e)  # one more e-fold of budget
    assert b["t_star_range"] == pytest.approx([3.2e6 * math.e] * 2)
    # only the tail is fitted: an early jump does not move the fit
    r2 = r.copy()
    r2[:2] -= 500.0
    assert evaluate.budget_to_reach(t, r2, r[-1] + 100.0)["slope"] == pytest.approx(100.0)
    # reached already -> 0; a flat or falling trend never reaches it
    assert evaluate.budget_to_reach(t, r, r[-1] - 1.0)["t_star"] == 0.0
    flat = evaluate.budget_to_reach(t, 5.0 - 1e-3 * np.log(t), 10.0)
    assert flat["t_star"] == math.inf and flat["t_star_range"][1] == math.inf
    # noisy tail: the range brackets the point estimate
    rng = np.random.default_rng(0)
    noisy = evaluate.budget_to_reach(t, r + rng.normal(0, 20, t.size), r[-1] + 300.0)
    lo, hi = noisy["t_star_range"]
    assert lo <= noisy["t_star"] <= hi and noisy["slope_se"] > 0
    with pytest.raises(ValueError, match=">= 3 evaluations"):
        evaluate.budget_to_reach(t[:2], r[:2], 0.0)
    # extrapolation(): every run's evaluation curve against a policy's mean return
    run = tmp_path / "run"
    (run / "eval").mkdir(parents=True)
    np.savez(run / "eval" / "evaluations.npz", timesteps=t, results=r[:, None])
    results = {"task": {"ref": [{"return": r[-1] + 100.0}, {"return": r[-1] + 100.0}]}}
    ex = evaluate.extrapolation(results, {"run": run}, "ref")
    assert ex["runs"]["run"]["t_star"] == pytest.approx(3.2e6 * math.e)
    assert "| run |" in evaluate.extrapolation_markdown(ex)
    with pytest.raises(ValueError, match="no task"):
        evaluate.extrapolation(results, {"run": run}, "other")


def test_evaluate_extrapolate_to_writes_the_table_and_the_json(evaluate, tmp_path):
    """``--extrapolate-to zero``: each run's curve against zero control's measured mean return,
    in the results table and its ``.json`` (written once, with the rest of the summary)."""
    t = np.array([1e5, 2e5, 4e5, 8e5])
    run = tmp_path / "run"
    (run / "eval").mkdir(parents=True)
    np.savez(
        run / "eval" / "evaluations.npz", timesteps=t, results=(-1e6 + 1e4 * np.log(t))[:, None]
    )
    out = tmp_path / "eval"
    argv = ["--task", "RFSSwarmGroundTruth-v0@" + json.dumps(SMALL), "--policy", "zero",
            "--episodes", "2", "--runs", str(run), "--extrapolate-to", "zero", "--no-video",
            "--no-plots", "--out", str(out)]  # fmt: skip
    summary = evaluate.main(argv)
    target = np.mean([e["return"] for e in next(iter(summary["episodes"].values()))["zero"]])
    b = summary["extrapolation"]["runs"]["run"]
    expected = evaluate.budget_to_reach(t, -1e6 + 1e4 * np.log(t), target)
    assert b["target"] == pytest.approx(target) and b["t_star"] == pytest.approx(expected["t_star"])
    assert json.loads((out / "results.json").read_text())["extrapolation"]["runs"]["run"] == b
    assert "| run |" in (out / "results.md").read_text()
