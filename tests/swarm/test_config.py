"""Tests of rfs_swarm_env.swarm.config: defaults, validation, overrides, presets."""

from __future__ import annotations

import dataclasses
import inspect
import math
import pickle

import pytest

from rfs_swarm_env.swarm.config import (
    PRESETS,
    SHORTCUTS,
    SensingConfig,
    SwarmConfig,
    make_config,
    register_preset,
)


def test_defaults_are_valid_and_roundtrip() -> None:
    cfg = SwarmConfig()
    assert cfg.n_agents == 100 and cfg.n_groups == 4
    assert cfg.max_accel == cfg.dynamics.max_accel and cfg.dt == cfg.dynamics.dt
    assert SwarmConfig.from_dict(cfg.to_dict()) == cfg
    # automatic capacity: initial agents + expected births + 6 sigma + 8
    m = cfg.birth.rate * cfg.max_steps
    assert cfg.max_agents == cfg.n_agents + math.ceil(m + 6 * math.sqrt(m) + 8)


def test_frozen() -> None:
    cfg = SwarmConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.max_steps = 3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.sensing.detection_prob = 0.1  # type: ignore[misc]


def test_shortcut_attributes_read_the_fields_replace_sets() -> None:
    cfg = SwarmConfig().replace(dt=0.2, max_accel=1.5, n_agents=30, n_groups=3)
    for name in ("dt", "max_accel", "n_agents", "n_groups"):
        section, _, key = SHORTCUTS[name].partition(".")
        assert getattr(cfg, name) == getattr(getattr(cfg, section), key)
        assert inspect.getdoc(getattr(SwarmConfig, name))  # documented (help(), getdoc)
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(cfg, name, 1)
    assert (cfg.dt, cfg.max_accel, cfg.n_agents, cfg.n_groups) == (0.2, 1.5, 30, 3)
    assert "dt" not in {f.name for f in dataclasses.fields(SwarmConfig)}  # not a field
    assert pickle.loads(pickle.dumps(cfg)) == cfg


def test_replace_forms() -> None:
    cfg = SwarmConfig()
    a = cfg.replace(n_agents=50, sensing={"detection_prob": 0.5}, **{"reward.scale": 2.0})
    assert a.n_agents == 50 and a.sensing.detection_prob == 0.5 and a.reward.scale == 2.0
    assert a.sensing.noise_std == cfg.sensing.noise_std  # nested dicts merge, not replace
    assert cfg.replace(observer="none").observer.mode == "none"
    assert cfg.replace(observer={"mode": "per_agent"}).observer.mode == "per_agent"
    assert cfg.replace(sensing=SensingConfig(detection_prob=0.3)).sensing.detection_prob == 0.3
    lists = cfg.replace(initial={"means": [[1, 2], [3, 4], [5, 6], [7, 8]]})
    assert lists.initial.means[0] == (1.0, 2.0, 0.0, 0.0)
    assert hash(lists) is not None  # tuples, hashable


def test_changing_n_groups_regenerates_initial_means() -> None:
    cfg = SwarmConfig().replace(n_groups=3)
    assert len(cfg.initial.means) == 3
    radius = [math.hypot(m[0], m[1]) for m in cfg.initial.means]
    assert radius == pytest.approx([math.hypot(6, 6)] * 3)


@pytest.mark.parametrize(
    ("overrides", "name"),
    [
        ({"foo": 1}, "foo"),
        ({"sensing": {"bar": 1}}, "sensing.bar"),
        ({"sensing.bar": 1}, "sensing.bar"),
        ({"nosection.x": 1}, "nosection.x"),
    ],
)
def test_unknown_keys_raise_type_error_naming_them(overrides: dict, name: str) -> None:
    with pytest.raises(TypeError, match=name.replace(".", r"\.")):
        SwarmConfig().replace(**overrides)
    with pytest.raises(TypeError, match=name.replace(".", r"\.")):
        SwarmConfig.from_dict(overrides)


@pytest.mark.parametrize(
    ("overrides", "name"),
    [
        ({"sensing": {"detection_prob": 1.5}}, "sensing.detection_prob"),
        ({"sensing": {"detection_prob": -0.1}}, "sensing.detection_prob"),
        ({"sensing": {"global_detection_prob": 2.0}}, "sensing.global_detection_prob"),
        ({"survival_prob": 1.01}, "survival.survival_prob"),
        ({"survival_prob": -0.5}, "survival.survival_prob"),
        ({"birth_rate": -1.0}, "birth.rate"),
        ({"sensing": {"clutter_rate": -2.0}}, "sensing.clutter_rate"),
        ({"sensing": {"noise_std": 0.0}}, "sensing.noise_std"),
        ({"dt": 0.0}, "dynamics.dt"),
        ({"max_accel": float("nan")}, "dynamics.max_accel"),
        ({"n_groups": 200}, "n_groups"),
        ({"n_agents": -1}, "initial.n_agents"),
        ({"capacity": 10}, "capacity"),
        ({"observer": "fancy"}, "observer.mode"),
        ({"divergence": "kl"}, "reward.divergence"),
        ({"dynamics": {"arena": (1, 0, 0, 1)}}, "dynamics.arena"),
        ({"formation": {"preset": "custom"}}, "formation.means"),
        ({"max_steps": 0}, "max_steps"),
    ],
)
def test_invalid_values_raise_value_error_naming_them(overrides: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        SwarmConfig().replace(**overrides)


def test_bad_types() -> None:
    with pytest.raises(TypeError, match=r"sensing\.detection_prob"):
        SwarmConfig().replace(sensing={"detection_prob": "high"})
    with pytest.raises(TypeError, match=r"initial\.n_agents"):
        SwarmConfig().replace(n_agents=2.5)
    with pytest.raises(TypeError, match=r"birth\.enabled"):
        SwarmConfig().replace(birth={"enabled": 1})
    with pytest.raises(TypeError, match="dynamics"):
        SwarmConfig(dynamics=3)  # type: ignore[arg-type]


def test_initial_means_must_match_groups() -> None:
    with pytest.raises(ValueError, match=r"initial\.means"):
        SwarmConfig().replace(n_groups=2, initial={"means": [(0, 0)]})


def test_all_presets_build() -> None:
    for name in PRESETS:
        cfg = make_config(name)
        assert isinstance(cfg, SwarmConfig)
        assert SwarmConfig.preset(name) == cfg
    with pytest.raises(ValueError, match="unknown preset"):
        make_config("nope")
    assert make_config("per_agent", n_agents=20).n_agents == 20
    assert SwarmConfig.from_dict({"preset": "per_agent"}).observer.mode == "per_agent"


def test_paper_presets_use_the_authors_parameters() -> None:
    """MATH.md §7: dt = 0.008 s, 50 steps, 400 agents (0.5 I), 600 L2 + Q + 8e-7 |u|^2."""
    for case in ("paper_case1", "paper_case2", "paper_case3", "paper_case4"):
        cfg = make_config(case)
        assert cfg.dt == 0.008 and cfg.max_steps == 50
        assert cfg.n_agents == 400 and cfg.n_groups == 4
        assert cfg.initial.position_std**2 == pytest.approx(0.5)
        assert cfg.reward.scale == 600.0 and cfg.reward.control_cost == 8e-7
        assert cfg.reward.component_var == 0.25 and cfg.reward.weight_mode == "unit"
        assert not cfg.birth.enabled and not cfg.survival.enabled
        assert cfg.initial.means[0] == (3.0, 3.0, 2.0, 2.0)  # moving away from the origin
    assert make_config("paper_case1").reward.divergence == "l2"
    assert make_config("paper_case1_close").initial.means[1] == (-1.5, 1.5, -2.0, 2.0)
    q = make_config("paper_case2").reward
    assert q.divergence == "l2_quadratic" and q.scale * q.quadratic_weight == pytest.approx(1.0)
    assert make_config("paper_case3").formation.preset == "triangle"
    assert make_config("paper_case4").formation.preset == "square_center"


def test_register_preset() -> None:
    register_preset("_test_tiny", {"n_agents": 8, "n_groups": 2}, force=True)
    assert make_config("_test_tiny").n_agents == 8
    with pytest.raises(ValueError, match="already exists"):
        register_preset("_test_tiny", {})
    with pytest.raises(TypeError, match="zzz"):
        register_preset("_test_bad", {"zzz": 1})
    PRESETS.pop("_test_tiny")


def test_switches() -> None:
    cfg = SwarmConfig().replace(birth={"enabled": False}, survival={"enabled": False})
    assert cfg.birth.active_rate == 0.0 and cfg.survival.active_prob == 1.0
    assert cfg.max_agents == cfg.n_agents
    assert SwarmConfig().replace(observer="both").observer.central
    assert SwarmConfig().replace(observer="both").observer.per_agent


def test_formation_target_count_is_derived_or_raises() -> None:
    from rfs_swarm_env.swarm.config_world import FIXED_TARGET_COUNTS
    from rfs_swarm_env.swarm.formation import formation_means

    for preset, n in FIXED_TARGET_COUNTS.items():  # the table agrees with the shapes
        assert len(formation_means(preset)) == n
        assert SwarmConfig().replace(formation_preset=preset).formation.n_targets == n
    assert SwarmConfig().formation.n_targets == 4
    assert make_config("paper_case3").formation.n_targets == 3
    assert make_config("ring").formation.n_targets == 6
    assert make_config("ring").replace(formation_preset="line").formation.n_targets == 6
    assert make_config("paper_case3").replace(formation_preset="ring").formation.n_targets == 4
    custom = SwarmConfig().replace(formation={"means": [(0, 0), (1, 1)]}).formation
    assert (custom.preset, custom.n_targets) == ("custom", 2)
    assert custom.replace(preset="triangle").means is None
    with pytest.raises(ValueError, match=r"formation\.n_targets = 6, but preset 'square' has 4"):
        SwarmConfig().replace(**{"formation.n_targets": 6})
    with pytest.raises(ValueError, match=r"formation\.n_targets = 4, but preset 'triangle' has 3"):
        SwarmConfig().replace(formation={"preset": "triangle", "n_targets": 4})
    with pytest.raises(ValueError, match=r"formation\.means is only used by .* 'custom'"):
        SwarmConfig().replace(formation={"preset": "square", "means": [(0, 0)]})
    with pytest.raises(ValueError, match=r"formation\.weights has 2 entries .* 3 targets"):
        SwarmConfig().replace(formation={"preset": "triangle", "weights": (1, 2)})
    for name in ("default", "paper_case3", "ring"):  # round trip keeps the derived count
        c = make_config(name)
        assert SwarmConfig.from_dict(c.to_dict()) == c
