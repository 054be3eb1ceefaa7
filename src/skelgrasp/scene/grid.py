"""The frame gridded over the support, before the support settles on it."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Grid"]


class Grid(NamedTuple):
    """A frame gridded over the support (:func:`grid_frame`), before the support settles
    on it: the fields of :class:`HeightMap` of the same names, and the grid's extent."""

    height_m: np.ndarray
    known: np.ndarray
    camera_cell: tuple[float, float, float]
    source_px: np.ndarray
    border: np.ndarray
    x0_m: float
    y1_m: float
    cell_m: float

    @property
    def shape(self) -> tuple[int, int]:
        rows, cols = self.height_m.shape
        return rows, cols
