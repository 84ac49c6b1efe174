"""Colours of a frame: the group palette, the symbols' colours and the heat map's colour map."""

from __future__ import annotations

import numpy as np

__all__ = ["GROUP_PALETTE", "HEATMAP_COLOURS", "group_colours"]

#: Group colours (RGB), the Okabe-Ito colour-blind-safe palette without black (black is the
#: targets' colour); group ``k`` gets ``GROUP_PALETTE[k % 7]``.
GROUP_PALETTE: np.ndarray = np.array(
    [
        (0, 114, 178),  # blue
        (230, 159, 0),  # orange
        (0, 158, 115),  # bluish green
        (213, 94, 0),  # vermillion
        (204, 121, 167),  # reddish purple
        (86, 180, 233),  # sky blue
        (240, 228, 66),  # yellow
    ],
    dtype=np.uint8,
)
UNASSIGNED_COLOUR: tuple[int, int, int] = (150, 150, 150)
TARGET_COLOUR: tuple[int, int, int] = (0, 0, 0)
ESTIMATE_COLOUR: tuple[int, int, int] = (70, 40, 90)
BACKGROUND_COLOUR: tuple[int, int, int] = (255, 255, 255)
OUTSIDE_COLOUR: tuple[int, int, int] = (228, 228, 228)
GRID_COLOUR: tuple[int, int, int] = (225, 225, 225)
RIM_COLOUR: tuple[int, int, int] = (40, 40, 40)
HEATMAP_COLOURS: tuple[tuple[int, int, int], ...] = (
    (255, 255, 255),  # zero intensity: the background
    (252, 236, 160),  # pale yellow
    (253, 174, 97),  # orange
    (240, 98, 82),  # red
    (187, 55, 112),  # magenta
    (113, 31, 129),  # purple
    (40, 12, 80),  # the peak: dark violet
)
"""Anchors of the heat map's sequential colour map (white, then magma-like), low to high."""


def group_colours(groups: np.ndarray) -> np.ndarray:
    """RGB colour of every agent from its group index.

    Parameters
    ----------
    groups : int array, shape (N,)
        Group index per agent; negative means unassigned (grey).

    Returns
    -------
    uint8 array, shape (N, 3)
    """
    groups = np.asarray(groups)
    out = GROUP_PALETTE[np.mod(groups, len(GROUP_PALETTE))]
    out[groups < 0] = UNASSIGNED_COLOUR
    return out
