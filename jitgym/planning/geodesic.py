"""Obstacle-aware estimate of the path to the goal, for the search heuristic.

Fast-Planner's heuristic only knows the straight line, so a wall across the way is a deep local
minimum: the search fills the space in front of it before going round. This module computes,
once per search, shortest path lengths to the goal on a coarse copy of the map (blocks of
``cell_factor``³ ESDF cells; a block is free when any of its cells keeps the clearance) with
Dijkstra over the 26-connected block graph (edge lengths 1, √2, √3 blocks;
``scipy.sparse.csgraph.dijkstra``). A goal outside the window is joined to every free block on
the window's faces by the straight line from there.

``displacement_m(p)`` is that length, less one block diagonal (the discretisation, so that near
the goal and in open space it is not longer than the straight line), along the direction in
which the shortest path leaves ``p`` (down the gradient of the length field). The search uses it
in place of ``Δp`` where it is longer than the straight line.

Outside the window, and in blocks not connected to the goal, it is unknown (NaN) and the search
falls back to the straight line.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from jitgym.planning.esdf import LocalMap

FloatArray = NDArray[np.float64]


@functools.lru_cache(maxsize=4)
def _grid_edges(shape: tuple[int, int, int]) -> tuple[NDArray[np.int64], ...]:
    """Undirected 26-neighbour edges (source, target) of a grid and their lengths in blocks."""
    index = np.arange(int(np.prod(shape))).reshape(shape)
    sources, targets, lengths = [], [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                if (dx, dy, dz) <= (0, 0, 0):
                    continue  # each undirected edge once
                lo = [max(0, -d) for d in (dx, dy, dz)]
                hi = [n - max(0, d) for n, d in zip(shape, (dx, dy, dz), strict=True)]
                source = index[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
                target = index[
                    lo[0] + dx : hi[0] + dx, lo[1] + dy : hi[1] + dy, lo[2] + dz : hi[2] + dz
                ]
                sources.append(source.ravel())
                targets.append(target.ravel())
                lengths.append(np.full(source.size, np.sqrt(dx * dx + dy * dy + dz * dz)))
    return np.concatenate(sources), np.concatenate(targets), np.concatenate(lengths)


class GeodesicField:
    """Coarse shortest-path length to a goal through free space.

    Args:
        local_map: the ESDF (moving obstacles included).
        goal_m: (3,) goal, world ENU, m.
        clearance_m: blocks where no cell keeps this distance are walls, m.
        max_altitude_m: blocks entirely above this height are walls, m (None: no ceiling).
        cell_factor: ESDF cells per block edge (3: 0.45 m blocks on the 0.15 m map).
    """

    def __init__(
        self,
        local_map: LocalMap,
        goal_m: ArrayLike,
        clearance_m: float,
        max_altitude_m: float | None = None,
        cell_factor: int = 3,
    ) -> None:
        if not (isinstance(cell_factor, int) and cell_factor >= 1):
            raise ValueError(f"cell_factor must be an int >= 1, got {cell_factor!r}")
        goal = np.asarray(goal_m, dtype=float)
        factor = cell_factor
        self.cell_m = local_map.resolution_m * factor
        self.origin_m = local_map.origin_m
        shape = tuple(n // factor for n in local_map.shape)
        self.shape = shape
        esdf = local_map.esdf[: shape[0] * factor, : shape[1] * factor, : shape[2] * factor]
        blocks = esdf.reshape(shape[0], factor, shape[1], factor, shape[2], factor)
        free = blocks.max(axis=(1, 3, 5)) >= clearance_m
        centres = [self.origin_m[a] + (np.arange(shape[a]) + 0.5) * self.cell_m for a in range(3)]
        if max_altitude_m is not None:
            block_bottom = centres[2] - 0.5 * self.cell_m
            free &= (block_bottom <= max_altitude_m)[None, None, :]
        if local_map.dynamic_obstacles:
            grid = np.stack(np.meshgrid(*centres, indexing="ij"), axis=-1).reshape(-1, 3)
            # A block is free if some point in it may be: allow half its diagonal.
            slack = 0.5 * np.sqrt(3) * self.cell_m
            for obstacle in local_map.dynamic_obstacles:
                distance = obstacle.shape_distance(grid)
                distance = distance - obstacle.safety_margin_m
                free &= (distance + slack >= clearance_m).reshape(shape)
        self._offset_m = 0.0
        self._blocks = np.full(shape, np.nan)
        self._direction = np.full(shape + (3,), np.nan)
        if not np.any(free):
            return
        sources, targets, lengths = _grid_edges(shape)
        flat_free = free.ravel()
        keep = flat_free[sources] & flat_free[targets]
        sources, targets, lengths = sources[keep], targets[keep], lengths[keep]
        n = flat_free.size
        index = np.floor((goal - self.origin_m) / self.cell_m).astype(np.int64)
        if np.all((index >= 0) & (index < np.asarray(shape))):
            # Seed: the goal's block, or the nearest free block when the goal is blocked.
            if not free[tuple(index)]:
                _, nearest = ndimage.distance_transform_edt(~free, return_indices=True)
                nearest_index = nearest[:, index[0], index[1], index[2]]
                self._offset_m = self.cell_m * float(np.linalg.norm(nearest_index - index))
                index = nearest_index
            seed = int(np.ravel_multi_index(tuple(index), shape))
        else:
            # Goal outside the window: a virtual seed joined to every free block on the window's
            # faces by the straight-line distance from that block to the goal.
            face = np.zeros(shape, dtype=bool)
            face[[0, -1], :, :] = face[:, [0, -1], :] = face[:, :, [0, -1]] = True
            exits = np.flatnonzero((face & free).ravel())
            exit_centres = (
                self.origin_m
                + (np.stack(np.unravel_index(exits, shape), axis=1) + 0.5) * self.cell_m
            )
            seed = n
            n += 1
            sources = np.concatenate([sources, np.full(len(exits), seed)])
            targets = np.concatenate([targets, exits])
            lengths = np.concatenate(
                [lengths, np.linalg.norm(exit_centres - goal, axis=1) / self.cell_m]
            )
        graph = csr_matrix((lengths, (sources, targets)), shape=(n, n))
        blocks_to_goal = dijkstra(graph, directed=False, indices=seed)[: flat_free.size]
        blocks_to_goal = blocks_to_goal.reshape(shape)
        reached = np.isfinite(blocks_to_goal)
        self._blocks = np.where(reached, blocks_to_goal, np.nan)
        # Wall blocks next to free space take their nearest reached block's value plus the gap,
        # so states inside the clearance band (near the start) get a value too.
        if np.any(reached) and not np.all(reached):
            gap, nearest = ndimage.distance_transform_edt(~reached, return_indices=True)
            filled = blocks_to_goal[nearest[0], nearest[1], nearest[2]] + gap
            self._blocks = np.where(~reached & (gap <= 2.0), filled, self._blocks)
        # Direction of the shortest path: down the gradient of the length field (walls high).
        known = np.isfinite(self._blocks)
        if np.any(known):
            field = np.where(known, self._blocks, np.max(self._blocks[known]) + 4.0)
            gradient = np.stack(np.gradient(field), axis=-1)
            norm = np.linalg.norm(gradient, axis=-1, keepdims=True)
            self._direction = np.where(norm > 1e-9, -gradient / np.maximum(norm, 1e-9), np.nan)

    def length_m(self, points_m: FloatArray) -> FloatArray:
        """(M,) path length estimate from ``points_m`` (M, 3) to the goal, m; NaN outside the
        window or where unknown."""
        return self._lookup(points_m)[0]

    def displacement_m(self, points_m: FloatArray) -> FloatArray:
        """(M, 3) path length times the direction the shortest path leaves each point in, m;
        rows of NaN outside the window or where unknown. Stands in for the straight ``Δp``."""
        length, direction = self._lookup(points_m)
        return length[:, None] * direction

    def _lookup(self, points_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        index = np.floor((points_m - self.origin_m) / self.cell_m).astype(np.int64)
        inside = np.all((index >= 0) & (index < np.asarray(self.shape)), axis=1)
        clamped = np.clip(index, 0, np.asarray(self.shape) - 1)
        blocks = self._blocks[clamped[:, 0], clamped[:, 1], clamped[:, 2]]
        # Two points in neighbouring blocks may be almost a block diagonal closer.
        length = np.maximum(blocks - np.sqrt(3.0), 0.0) * self.cell_m + self._offset_m
        direction = self._direction[clamped[:, 0], clamped[:, 1], clamped[:, 2]]
        return np.where(inside, length, np.nan), direction
