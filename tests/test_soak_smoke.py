"""Keep ``benchmarks/soak.py`` runnable: a 1-second soak of every env, and its checks fire."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOAK = ROOT / "benchmarks" / "soak.py"


def _load_soak():
    spec = importlib.util.spec_from_file_location("soak", SOAK)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("soak", module)  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_soak_script_runs_every_env_without_defects(tmp_path):
    out = tmp_path / "soak.json"
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, str(SOAK), "--seconds", "1", "--max-steps", "20", "--num-envs", "2",
         "--json", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    reports = json.loads(out.read_text())
    assert [r["env"] for r in reports] == ["gym", "pettingzoo", "vector(num_envs=2)"]
    for r in reports:
        assert r["steps"] > 0 and r["defects"] == 0
        assert r["rss_end_mb"] > 0
    assert "0 defects" in proc.stdout and "RSS start" in proc.stdout


def test_soak_checks_report_inconsistent_info():
    soak = _load_soak()
    rep = soak.Report("unit")
    ledger = soak._Ledger(range(3), 3)
    ok = {"born_ids": (3,), "dead_ids": (0,), "births": 1, "deaths": 1, "n_alive": 3}
    ledger.check(rep, "ok", ok)
    assert rep.defects == 0 and ledger.alive == {1, 2, 3}
    ledger.check(rep, "count", {**ok, "born_ids": (4,), "dead_ids": (1,), "n_alive": 4})
    assert rep.defects == 2  # n_alive != 3 + 1 - 1, and 4 ids alive by the lists vs n_alive
    ledger.check(rep, "reuse", {**ok, "born_ids": (0,), "dead_ids": (2,), "n_alive": 4})
    assert any("already used" in line for line in rep.defect_log)
    ledger.check(rep, "ghost", {**ok, "born_ids": (9,), "dead_ids": (7,), "n_alive": 4})
    assert any("were not alive" in line for line in rep.defect_log)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_soak_checks_report_non_finite_observations(value):
    import numpy as np
    from gymnasium import spaces

    soak = _load_soak()
    rep = soak.Report("unit")
    space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    soak.check_obs(rep, "obs", np.array([0.0, value, 0.0], np.float32), space)
    soak.check_obs(rep, "obs", np.array([0.0, 2.0, 0.0], np.float32), space)
    soak.check_info_numbers(rep, "info", {"ospa": value, "n_alive": 3})
    assert rep.defects == 3
