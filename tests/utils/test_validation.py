"""Tests of rfs_swarm_env.utils.validation: the Section base of the frozen config sections."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest

from rfs_swarm_env.swarm.config import SwarmConfig
from rfs_swarm_env.swarm.config_world import SensingConfig
from rfs_swarm_env.utils.validation import Section, integer, real_number


@dataclass(frozen=True)
class _Probe(Section, section="probe"):
    rate: float = 1.0
    count: int = 2

    def __post_init__(self) -> None:
        self._check("rate", real_number, lo=0.0)
        self._check(("count",), integer, lo=1)


@dataclass(frozen=True)
class _Top(Section):
    count: int = 1

    def __post_init__(self) -> None:
        self._check("count", integer, lo=1)


def test_a_section_stores_the_converted_values_and_names_its_parameters() -> None:
    p = _Probe(rate=3, count=np.int64(4))  # type: ignore[arg-type]
    assert type(p.rate) is float and type(p.count) is int and (p.rate, p.count) == (3.0, 4)
    with pytest.raises(TypeError, match=r"probe\.count must be an integer"):
        _Probe(count=4.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"probe\.rate"):
        _Probe(rate=-1.0)
    with pytest.raises(ValueError, match=r"probe\.count"):
        _Probe(count=0)
    with pytest.raises(ValueError, match=r"^count"):  # no section: the field's own name
        _Top(count=0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.rate = 2.0  # type: ignore[misc]
    # the section name is a class attribute, not a field: it is no parameter
    assert [f.name for f in dataclasses.fields(_Probe)] == ["rate", "count"]
    assert _Probe.section == "probe" and _Top.section == ""


def test_the_config_sections_name_their_parameters_by_section() -> None:
    assert SensingConfig.section == "sensing" and SwarmConfig.section == ""
    with pytest.raises(ValueError, match=r"sensing\.detection_prob"):
        SensingConfig(detection_prob=1.5)
    assert "section" not in {f.name for f in dataclasses.fields(SwarmConfig)}
