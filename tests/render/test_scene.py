"""Tests of rfs_swarm_env.render.scene: validation of what a frame shows."""

from __future__ import annotations

import numpy as np
import pytest

from rfs_swarm_env.gm.mixture import GaussianMixture
from rfs_swarm_env.render.renderer import SwarmRenderer
from rfs_swarm_env.render.scene import Scene

BOUNDS = (0.0, 10.0, 0.0, 10.0)


def scene(positions: object = (), labels: object = (), **kw: object) -> Scene:
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    grp = np.asarray(labels, dtype=np.int64).reshape(-1)
    return Scene(BOUNDS, pos, grp, kw.pop("n_groups", 2), **kw)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"bounds": (0, 0, 0, 1)}, "bounds"),
        ({"bounds": (0, 1, 0, float("nan"))}, "bounds"),
        ({"agent_positions": np.array([[np.nan, 0.0]])}, "agent_positions"),
        ({"agent_positions": np.zeros((2, 3))}, "agent_positions"),
        ({"agent_groups": np.zeros(3, dtype=int)}, "agent_groups"),
        ({"n_groups": -1}, "n_groups"),
        ({"time": float("inf")}, "time"),
        ({"divergence": float("nan")}, "divergence"),
        ({"targets": GaussianMixture.empty(2, (3,))}, "targets"),
        ({"estimate": GaussianMixture.empty(1)}, "estimate"),
    ],
)
def test_scene_rejects_bad_input(kwargs: dict[str, object], match: str) -> None:
    base: dict[str, object] = {
        "bounds": BOUNDS,
        "agent_positions": np.zeros((1, 2)),
        "agent_groups": np.zeros(1, dtype=int),
        "n_groups": 1,
    }
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        Scene(**base)  # type: ignore[arg-type]


def test_scene_type_errors() -> None:
    with pytest.raises(TypeError, match="agent_groups"):
        Scene(BOUNDS, np.zeros((1, 2)), np.zeros(1), 1)
    with pytest.raises(TypeError, match="groups"):
        Scene(BOUNDS, np.zeros((0, 2)), np.zeros(0, int), 1, groups=np.zeros(3))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="Scene"):
        SwarmRenderer("rgb_array").render("not a scene")  # type: ignore[arg-type]
