"""The golden rollouts (``tests/golden_rollouts.py``) reproduce their recorded fixtures.

Bit for bit: a reorganisation of the package must not change any seeded trajectory. Where a
change of floating-point summation order is intended, the tolerance goes into ``RTOL`` below
with the reason next to it.
"""

from __future__ import annotations

import numpy as np
import pytest
from golden_rollouts import GOLDEN_DIR, MACHINES_DIR, machine_recordings, rollouts

ROLLOUTS = rollouts()

# (gym_* and mpc_*: re-recorded, bit for bit, when the Gymnasium env became the batch of one
# of the batched simulator (issue 12); pettingzoo_*: when the PettingZoo env became the batch of
# one of the batched multi-agent env: their random streams are the batched simulator's. Same
# law: RFS-MPC on RFSSwarm-v0, 90 seeds, time-mean divergence 318.4 +- 37.6 before, 312.5 +-
# 33.1 after (z = -1.1), D(20 s) 208 / 201 (z = -0.5); RFSSwarmGroundTruth-v0, 120 seeds,
# 325.2 / 317.4 (z = -1.8), 231 / 226 (z = -0.5). Before, the reward's one divergence kernel
# (H1b) had moved their rewards by <= 5e-15.)

# (paper_feedback: re-recorded, bit for bit, when simulate_feedback moved onto the batch of one:
# its truth draws from the batched simulator's stream, its marked scans from their own
# generator; before, H1a's one GM-PHD scan kernel had given it rtol 1e-12. Same law: the Case 2
# disturbed swarm of docs/paper (400 agents, 50 steps), seeds 0-99, old SwarmSimulator path
# (e7abc3d) vs the batch of one, mean +- std: GM-PHD feedback, final worst distance 0.115 +-
# 0.063 -> 0.108 +- 0.049 m (z = -0.9), final mean 0.0616 +- 0.025 -> 0.0611 +- 0.021 (z =
# -0.2), mean @0.17 s 0.0475 -> 0.0485 (z = +0.4), time-mean 0.5179 -> 0.5177 (z = -0.1),
# final count error of the PHD 2.17 -> 2.09 agents per group (z = -0.7); open loop, final
# worst 0.514 -> 0.492 (z = -1.5), final mean 0.345 -> 0.333 (z = -1.3), time-mean 0.6962 ->
# 0.6965 (z = +0.1); alive at the end 400.1 -> 398.3 (z = -1.1).)

# {fixture name: (rtol, reason)}; empty: every fixture bit for bit
RTOL: dict[str, tuple[float, str]] = {}

# The fixtures whose rounding depends on the kind of CPU: the MPC optimizer's and the paper's
# runs call LAPACK / BLAS (OpenBLAS picks its kernels by the CPU's instruction sets) and
# numpy's SIMD loops. Bit for bit on every machine kind that recorded them (tests/golden, and
# tests/golden/machines/<kind>/ with that kind's fingerprint); on another kind, within
# CROSS_MACHINE_RTOL of each array's scale. Measured, both recordings made from the commits
# that recorded the fixtures, and the current code bit for bit with each on its own machine:
# the reference recording vs an AMD EPYC (llvm cpu znver3, AVX2, no AVX-512) differ by <= 1.1e-5
# (mpc_RFSSwarm-v0's actions; the paper's H = 10 run 9.8e-6) and by <= 5.1e-13 in the other
# paper runs; every gym_* and pettingzoo_* fixture is bit for bit on both.
CPU_DEPENDENT = ("mpc_", "paper_")
CROSS_MACHINE_RTOL = 1e-3


def _compare(expected, got: dict, name: str, rtol: float) -> None:
    assert sorted(got) == sorted(expected.files)
    for key in expected.files:
        want, have = expected[key], np.asarray(got[key])
        assert have.shape == want.shape, (key, have.shape, want.shape)
        assert have.dtype == want.dtype, (key, have.dtype, want.dtype)
        if rtol == 0.0 or want.dtype.kind not in "fc":
            np.testing.assert_array_equal(have, want, err_msg=f"{name}: {key}")
        else:  # relative to the array's scale: entries near zero carry the rounding of the others
            scale = float(np.nanmax(np.abs(want))) if np.any(np.isfinite(want)) else 0.0
            np.testing.assert_allclose(
                have, want, rtol=rtol, atol=rtol * scale, err_msg=f"{name}: {key}"
            )


def test_every_rollout_has_a_fixture():
    recorded = {p.stem for p in GOLDEN_DIR.glob("*.npz")}
    assert recorded == set(ROLLOUTS)


def test_machine_recordings_are_known_cpu_dependent_fixtures():
    for folder in MACHINES_DIR.glob("*"):
        assert (folder / "machine.json").is_file(), folder
        for p in folder.glob("*.npz"):
            assert p.stem in ROLLOUTS and p.stem.startswith(CPU_DEPENDENT), p


@pytest.mark.parametrize("name", sorted(ROLLOUTS))
def test_golden_rollout(name):
    got = ROLLOUTS[name]()
    rtol = RTOL.get(name, (0.0, ""))[0]
    own = machine_recordings(name)
    if own:  # this kind of machine recorded it
        _compare(np.load(own[0]), got, name, rtol)
        return
    expected = np.load(GOLDEN_DIR / f"{name}.npz")
    if not name.startswith(CPU_DEPENDENT):
        _compare(expected, got, name, rtol)
        return
    try:
        _compare(expected, got, name, rtol)
    except AssertionError:  # another kind of CPU than the recording's
        _compare(expected, got, name, max(rtol, CROSS_MACHINE_RTOL))


@pytest.mark.parametrize("name", ["gym_RFSSwarmPerAgent-v0", "gym_RFSSwarmLarge-v0"])
def test_threads_never_change_a_result(name):
    """The threaded and the serial build of every kernel give the same rollout, bit for bit
    (threads split independent tasks; no reduction crosses them), so the thread policy never
    changes a trajectory."""
    from rfs_swarm_env._kernels import threads

    previous = threads.set_policy(0)  # every kernel call with > 1 task threaded
    try:
        threaded = ROLLOUTS[name]()
    finally:
        threads.set_policy(None)  # never threaded
    try:
        serial = ROLLOUTS[name]()
    finally:
        threads.set_policy(previous)
    assert sorted(threaded) == sorted(serial)
    for key in serial:
        np.testing.assert_array_equal(threaded[key], serial[key], err_msg=f"{name}: {key}")
