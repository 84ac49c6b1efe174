"""Registered configurations: override dictionaries applied to ``SwarmConfig()``.

:data:`PRESETS` maps a name to the overrides of :meth:`rfs_swarm_env.swarm.config.SwarmConfig.
replace`; :func:`rfs_swarm_env.swarm.config.make_config` builds one and
:func:`rfs_swarm_env.swarm.config.register_preset` adds one (validated).
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["PRESETS", "paper_overrides"]


_CORNERS3 = (
    (3.0, 3.0, 2.0, 2.0),
    (-3.0, 3.0, -2.0, 2.0),
    (-3.0, -3.0, -2.0, -2.0),
    (3.0, -3.0, 2.0, -2.0),
)
_CORNERS15 = (
    (1.5, 1.5, 2.0, 2.0),
    (-1.5, 1.5, -2.0, 2.0),
    (-1.5, -1.5, -2.0, -2.0),
    (1.5, -1.5, 2.0, -2.0),
)


def paper_overrides(
    divergence: str, targets: str, start: tuple[tuple[float, ...], ...]
) -> dict[str, Any]:
    """The authors' MATLAB setup (MATH.md §7): open loop, no births/deaths, perfect truth."""
    return {
        "dynamics": {
            "dt": 0.008,
            "max_accel": 2.0e4,
            "max_speed": 1.0e3,
            "actuation_noise_std": 0.0,
            "arena": (-50.0, 50.0, -50.0, 50.0),
        },
        "initial": {
            "n_agents": 400,
            "means": start,
            "position_std": math.sqrt(0.5),
            "velocity_std": 0.0,
        },
        "birth": {"enabled": False},
        "survival": {"enabled": False},
        "observer": {"mode": "none"},
        # the authors assign agents to components once, at t = 0 (re-assigning every step mixes
        # agents of different velocities into one component and MPC then diverges)
        "groups": {"n_groups": 4, "reassign": False, "assignment_var": 0.25},
        "steering": {"mode": "mean"},
        "formation": {"preset": targets, "scale": 1.0, "position_var": 0.25},
        "reward": {
            "divergence": divergence,
            "scale": 600.0,
            # 600 * (L2 + Q / 600) = 600 L2 + Q: the quadratic term is not scaled by 600
            "quadratic_weight": 1.0 / 600.0,
            "control_cost": 8e-7,
            "weight_mode": "unit",
            "component_var": 0.25,
        },
        "max_steps": 50,
    }


PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper_case1": paper_overrides("l2", "square", _CORNERS3),
    "paper_case1_close": paper_overrides("l2", "square", _CORNERS15),
    "paper_case2": paper_overrides("l2_quadratic", "square", _CORNERS3),
    "paper_case3": paper_overrides("l2_quadratic", "triangle", _CORNERS3),
    "paper_case4": paper_overrides("l2_quadratic", "square_center", _CORNERS3),
    "per_agent": {"observer": {"mode": "per_agent"}},
    "ground_truth": {"observer": {"mode": "none"}},
    "mean_only": {"steering": {"mode": "mean"}},
    "no_birth_death": {"birth": {"enabled": False}, "survival": {"enabled": False}},
    "ring": {"formation": {"preset": "ring", "n_targets": 6, "scale": 4.0}},
    "rotating": {"formation": {"preset": "square", "scale": 3.0, "rotation_rate": 0.2}},
    "large_swarm": {
        "initial": {"n_agents": 1000, "position_std": 1.5},
        "birth": {"rate": 2.0},
        "observer": {"mode": "central", "max_components": 1500},
        "dynamics": {"arena": (-20.0, 20.0, -20.0, 20.0)},
        "formation": {"scale": 5.0},
    },
}
"""Registered configurations: override dictionaries applied to ``SwarmConfig()``."""
