"""The golden rollouts (``tests/golden_rollouts.py``) reproduce their recorded fixtures.

Bit for bit: a reorganisation of the package must not change any seeded trajectory. Where a
change of floating-point summation order is intended, the tolerance goes into ``RTOL`` below
with the reason next to it.
"""

from __future__ import annotations

import numpy as np
import pytest
from golden_rollouts import GOLDEN_DIR, rollouts

ROLLOUTS = rollouts()

# {fixture name: (rtol, reason)}; empty: every fixture bit for bit
RTOL: dict[str, tuple[float, str]] = {}


def test_every_rollout_has_a_fixture():
    recorded = {p.stem for p in GOLDEN_DIR.glob("*.npz")}
    assert recorded == set(ROLLOUTS)


@pytest.mark.parametrize("name", sorted(ROLLOUTS))
def test_golden_rollout(name):
    expected = np.load(GOLDEN_DIR / f"{name}.npz")
    got = ROLLOUTS[name]()
    assert sorted(got) == sorted(expected.files)
    rtol = RTOL.get(name, (0.0, ""))[0]
    for key in expected.files:
        want, have = expected[key], np.asarray(got[key])
        assert have.shape == want.shape, (key, have.shape, want.shape)
        assert have.dtype == want.dtype, (key, have.dtype, want.dtype)
        if rtol == 0.0:
            np.testing.assert_array_equal(have, want, err_msg=f"{name}: {key}")
        else:
            np.testing.assert_allclose(have, want, rtol=rtol, atol=0, err_msg=f"{name}: {key}")
