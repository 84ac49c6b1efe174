"""utils.arrays.broadcast against numpy.broadcast_to."""

import numpy as np
import pytest

from rfs_swarm_env.utils.arrays import broadcast, identities


@pytest.mark.parametrize(
    ("shape", "target"),
    [
        ((3, 4), (3, 4)),  # already that shape: x itself
        ((3, 4), (1, 3, 4)),  # a batch of one: a view
        ((3, 4), (1, 1, 3, 4)),
        ((3, 4), (5, 3, 4)),  # a real broadcast
        ((1, 4), (2, 3, 4)),
        ((), (2,)),
        ((0, 2), (1, 0, 2)),
    ],
)
def test_broadcast_equals_numpy(shape, target):
    x = np.arange(np.prod(shape), dtype=np.float64).reshape(shape)
    out = broadcast(x, target)
    ref = np.broadcast_to(x, target)
    assert out.shape == ref.shape == target
    np.testing.assert_array_equal(out, ref)
    assert np.shares_memory(out, x) or x.size == 0


def test_same_shape_is_the_input_itself():
    x = np.ones((2, 3))
    assert broadcast(x, (2, 3)) is x


def test_shapes_that_do_not_broadcast_raise():
    with pytest.raises(ValueError):
        broadcast(np.ones((3, 4)), (2, 4))
    with pytest.raises(ValueError):
        broadcast(np.ones((3, 4)), (3,))


@pytest.mark.parametrize(("shape", "d"), [((), 2), ((3,), 4), ((2, 0), 4), ((1, 5), 1)])
def test_identities_are_fresh_identity_stacks(shape, d):
    out = identities(shape, d)
    np.testing.assert_array_equal(out, np.broadcast_to(np.eye(d), shape + (d, d)))
    assert out.flags.writeable and out.flags.c_contiguous
    out[...] = 0.0  # its own memory
    np.testing.assert_array_equal(identities(shape, d), np.broadcast_to(np.eye(d), shape + (d, d)))
