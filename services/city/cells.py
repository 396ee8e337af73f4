"""The city's cell grid: which cell holds a point, and which sensors see a set of cells.

Cells are squares of ``size_m`` on the site ENU plane (x east, y north, metres) from the
grid's south-west corner; a point's cell depends on x, y only. "Sees" is the fusion
service's own sensor model (:meth:`services.fusion.sensor_bank.SensorBank.sees_matrix`:
camera field of view, radar beam and range) sampled over the cells grown by a margin.
Pure numpy; no I/O.
"""

from __future__ import annotations

import numpy as np

from common.city_config import CellGrid, cell_id

__all__ = ["SAMPLE_ALTITUDES_M", "CellMap"]

SAMPLE_ALTITUDES_M = (30.0, 80.0, 150.0)  # heights above the site origin where coverage is sampled
SAMPLE_STEP_M = 50.0


class CellMap:
    """Point -> cell lookups over a :class:`common.city_config.CellGrid`."""

    def __init__(self, grid: CellGrid):
        self.grid = grid
        self.ids = grid.ids()
        self._x0, self._y0 = grid.origin_enu_m
        self.size_m = grid.size_m

    def index_of(self, p_enu_m) -> tuple[np.ndarray, np.ndarray]:
        """(N,) columns and rows of (N, 2+) ENU points (outside the grid: -1)."""
        p = np.atleast_2d(np.asarray(p_enu_m, float))
        col = np.floor((p[:, 0] - self._x0) / self.size_m).astype(int)
        row = np.floor((p[:, 1] - self._y0) / self.size_m).astype(int)
        out = (col < 0) | (col >= self.grid.cols) | (row < 0) | (row >= self.grid.rows)
        col[out] = -1
        row[out] = -1
        return col, row

    def cell_of(self, p_enu_m) -> str | None:
        """The cell holding one ENU point, or None outside the grid."""
        col, row = self.index_of(p_enu_m)
        return None if col[0] < 0 else cell_id(int(col[0]), int(row[0]))

    def cells_of(self, p_enu_m) -> list[str | None]:
        col, row = self.index_of(p_enu_m)
        return [None if c < 0 else cell_id(int(c), int(r)) for c, r in zip(col, row)]

    def rect(self, cell: str) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of a cell, ENU metres."""
        col, row = (int(v) for v in cell[1:].split("-"))
        x0, y0 = self._x0 + col * self.size_m, self._y0 + row * self.size_m
        return x0, y0, x0 + self.size_m, y0 + self.size_m

    def distance_outside_m(self, cells: set[str], p_enu_m) -> np.ndarray:
        """(N,) horizontal distance from each point to the nearest of ``cells`` (0 inside), metres."""
        p = np.atleast_2d(np.asarray(p_enu_m, float))
        best = np.full(len(p), np.inf)
        for c in cells:
            x0, y0, x1, y1 = self.rect(c)
            dx = np.maximum(np.maximum(x0 - p[:, 0], p[:, 0] - x1), 0.0)
            dy = np.maximum(np.maximum(y0 - p[:, 1], p[:, 1] - y1), 0.0)
            best = np.minimum(best, np.hypot(dx, dy))
        return best

    def sample_points(self, cells: set[str], margin_m: float) -> np.ndarray:
        """(N, 3) points over ``cells`` grown by ``margin_m``, every ``SAMPLE_STEP_M``, at each sample altitude."""
        pts = []
        for c in sorted(cells):
            x0, y0, x1, y1 = self.rect(c)
            xs = np.arange(x0 - margin_m, x1 + margin_m + 1e-9, SAMPLE_STEP_M)
            ys = np.arange(y0 - margin_m, y1 + margin_m + 1e-9, SAMPLE_STEP_M)
            gx, gy = np.meshgrid(xs, ys)
            for z in SAMPLE_ALTITUDES_M:
                pts.append(np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)]))
        return np.vstack(pts) if pts else np.zeros((0, 3))

    def sensors_seeing(self, bank, sensor_ids: list[str], cells: set[str], margin_m: float,
                       reach_m: dict[str, tuple[np.ndarray, float]] | None = None) -> set[str]:
        """Sensors (of ``bank``, a :class:`SensorBank`) that see any sampled point of ``cells`` + margin.

        ``reach_m``: {sensor id: (position (3,) ENU m, range m)} for sensors whose field of view
        alone does not bound what they detect (cameras: a small UAV is a few pixels beyond it).
        """
        if not cells:
            return set()
        pts = self.sample_points(cells, margin_m)
        sees = bank.sees_matrix(sensor_ids, pts)
        for k, s in enumerate(sensor_ids):
            if reach_m and s in reach_m:
                pos, r = reach_m[s]
                sees[k] &= np.linalg.norm(pts - pos, axis=1) <= r
        return {s for s, row in zip(sensor_ids, sees) if row.any()}
