"""Solid geometry on the host: particle lattices, the slabs of a tank, box tests, and the
one description of a scene's solids (`Solids`) that the solver, the checks and the
renderers read.

Everything here is plain Python/numpy (no Taichi): scene validation uses it.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np


def lattice(lo, hi, dx: float) -> np.ndarray:
    """Particle centres lo + (k + 1/2) dx filling the box [lo, hi]; dimension-generic.

    Ordered with the *last* coordinate fastest (column by column from the bottom-left in
    2D), which gives the paper's particle numbering.
    """
    counts = lattice_shape(lo, hi, dx)
    axes = [l + (np.arange(n) + 0.5) * dx for l, n in zip(lo, counts)]
    if any(n == 0 for n in counts):
        return np.zeros((0, len(lo)))
    grids = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


def nearest_lattice_id(blocks, dx: float, point) -> int:
    """The 1-based id of the particle of the blocks' lattices (`lattice` of each (lo, hi), in
    order, numbered on) nearest to `point`, found from the lattices' indices alone."""
    best, best_id, first = math.inf, 0, 0
    p = np.asarray(point, dtype=float)
    for lo, hi in blocks:
        shape = lattice_shape(lo, hi, dx)
        n = math.prod(shape)
        if n:
            k = [min(max(int(round((c - l) / dx - 0.5)), 0), m - 1) for c, l, m in zip(p, lo, shape)]
            d = float(np.linalg.norm(p - (np.asarray(lo, dtype=float) + (np.array(k) + 0.5) * dx)))
            if d < best:
                best, best_id = d, first + int(np.ravel_multi_index(k, shape)) + 1
        first += n
    return best_id


def solid_lattice(lo, hi, dx: float) -> np.ndarray:
    """Boundary particles filling the solid box [lo, hi]: round(extent/dx) per axis (at least
    one), spaced evenly so that the outermost layers lie dx'/2 inside every face (dx' the
    fitted spacing, within dx/2 of dx). The solid's surface is then where the scene puts
    it, whatever its size: a box 6.44 dx thick filled on the fluid lattice would leave a
    0.44 dx gap behind one face, where the guard, the sensors and the renderer see the face
    while the wall particles act from deeper inside."""
    counts = [max(1, int(math.floor((h - l) / dx + 0.5))) for l, h in zip(lo, hi)]
    axes = [l + (np.arange(n) + 0.5) * ((h - l) / n) for l, h, n in zip(lo, hi, counts)]
    grids = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


def lattice_shape(lo, hi, dx: float) -> list[int]:
    """Particles along each axis of `lattice(lo, hi, dx)`, without making it. A partial
    layer is dropped: every particle's cell of volume dx^dim lies in the box."""
    return [max(0, int(math.floor((h - l) / dx + 1e-6))) for l, h in zip(lo, hi)]


def lattice_count(lo, hi, dx: float) -> int:
    """len(lattice(lo, hi, dx)), computed without allocating (scene checks at any dx)."""
    return math.prod(lattice_shape(lo, hi, dx))


def solid_shape(lo, hi, dx: float) -> list[int]:
    """Particles along each axis of `solid_lattice(lo, hi, dx)`, without making it."""
    return [max(1, int(math.floor((h - l) / dx + 0.5))) for l, h in zip(lo, hi)]


def solid_count(boxes, dx: float) -> int:
    """len(solid_particles(boxes, dx)), without allocating."""
    return sum(math.prod(solid_shape(lo, hi, dx)) for lo, hi in boxes)


def ball_offsets(radius: float, dim: int) -> np.ndarray:
    """The integer vectors k with |k| <= radius (in lattice spacings; the centre always among
    them), (n, dim), in C order: a source's lattice points c + dx k (tisph.sph.pour)."""
    K = int(math.floor(radius + 1e-6))
    axis = np.arange(-K, K + 1)
    k = np.stack(np.meshgrid(*([axis] * dim), indexing="ij"), -1).reshape(-1, dim)
    return k[(k ** 2).sum(1) <= (radius + 1e-6) ** 2]


GRID_SCAN_BLOCK = 256  # cells per block of the neighbour grid's prefix sum (tisph.sph.neighbours)
# Neighbour-grid cells per support radius, by dimension (tisph.sph.neighbours): 2 = cells of edge h,
# 30 % (2D) and 42 % (3D) fewer candidates than cells of edge 2h; in 1D a row is one range anyway.
CELLS_PER_RADIUS = {1: 1, 2: 2, 3: 2}
# Verlet-list skin per support radius, by dimension (tisph.sph.neighbours.NeighbourList); 0: the
# passes walk the grid. 3D only: measured on the box scene at 2.5 cm (2 threads), the step
# 212-246 -> 113-119 ms; skins of 0.1-0.2 within noise of each other, 0.25 slower. In 2D
# (the gate scene, 2d:0.005) 5-13 % faster, within this machine's noise: not taken, so the
# 2D results stay bit for bit.
LIST_SKIN = {1: 0.0, 2: 0.0, 3: 0.15}
LIST_MARGIN = 1.3  # a list holds this many times the particles of a dx lattice within its reach


@dataclass(frozen=True)
class ListLayout:
    skin: float  # reach = radius + skin
    capacity: int  # entries per particle
    bytes: int  # ids (n x capacity), count and row (n each), the positions at the build (n x dim), 4 B each


def list_layout(n: int, dim: int, dx: float, radius: float) -> ListLayout | None:
    """The Verlet lists of n particles (tisph.sph.neighbours.NeighbourList), or None (LIST_SKIN 0)."""
    skin = LIST_SKIN[dim] * radius
    if skin == 0.0:
        return None
    reach = radius + skin
    ball = {1: 2.0 * reach, 2: math.pi * reach ** 2, 3: 4.0 / 3.0 * math.pi * reach ** 3}[dim]
    capacity = int(math.ceil(LIST_MARGIN * ball / dx ** dim))
    return ListLayout(skin, capacity, 4 * n * (capacity + 2 + dim))  # ids, count, row, x_built


def grid_reach(dim: int, radius: float) -> float:
    """The largest radius the neighbour grid's walk serves: the support, or the lists' reach."""
    return radius + LIST_SKIN[dim] * radius


@dataclass(frozen=True)
class GridLayout:
    """The neighbour grid over [lo, hi] with cells of edge `cell`, `k` cells per walk reach:
    its resolution and the int32 arrays tisph.sph.neighbours.NeighbourGrid allocates,
    declared here once (plain Python, so tisph.run.footprint can size a grid before Taichi
    starts)."""

    lo: tuple
    cell: float
    k: int
    res: tuple
    n_cells: int
    n_blocks: int
    arrays: tuple  # ((name, length), ...), all int32
    parked: bool = False  # one cell more, after the grid's: the reserve's (tisph.sph.pour), never walked

    @property
    def n_slots(self) -> int:
        """Cells counted and scanned: the grid's, and the parking cell where there is one."""
        return self.n_cells + int(self.parked)

    @property
    def bytes(self) -> int:
        return 4 * sum(n for _, n in self.arrays)


def grid_layout(n: int, lo, hi, cell: float, n_fluid: int, k: int = 1, parked: bool = False) -> GridLayout:
    """Cells per axis ceil((hi - lo) / cell); per cell its count, fluid count, start and start in
    the fluid's order, per block of GRID_SCAN_BLOCK cells the partial sums of both, per particle
    its cell, rank and sorted index, per fluid particle its index in the fluid's cell order.
    `parked`: one cell more (the reserve's), after the others in the scan."""
    res = tuple(max(1, int(math.ceil((float(h) - float(l)) / float(cell)))) for l, h in zip(lo, hi))
    n_cells = math.prod(res)
    n_slots = n_cells + int(parked)
    n_blocks = (n_slots + GRID_SCAN_BLOCK - 1) // GRID_SCAN_BLOCK
    arrays = (("cell_count", n_slots), ("cell_fluid", n_slots), ("cell_start", n_slots),
              ("fluid_start", n_slots), ("block_sum", n_blocks), ("block_fluid", n_blocks),
              ("cell_of", n), ("rank", n), ("sorted_ids", n), ("fluid_ids", max(1, n_fluid)))
    return GridLayout(tuple(float(v) for v in lo), float(cell), int(k), res, n_cells, n_blocks, arrays, bool(parked))


def solver_grid(dim: int, radius: float, n: int, lo, hi, n_fluid: int, parked: bool = False) -> GridLayout:
    """The grid a simulation walks: cells of edge `grid_reach` / CELLS_PER_RADIUS over the
    domain [lo, hi] (the one place that sizes it: the solver and tisph.run.footprint); with a
    reserve (`parked`) its parking cell."""
    k = CELLS_PER_RADIUS[dim]
    return grid_layout(n, lo, hi, grid_reach(dim, radius) / k, n_fluid, k, parked)


def tank_solid_boxes(lo, hi, layers: int, dx: float, open_top: bool):
    """The solid slabs of a tank whose fluid interior is [lo, hi]; the top stays open
    unless `open_top` is false. Returned as (lo, hi) boxes that do not overlap."""
    dim = len(lo)
    t = layers * dx
    outer_lo = [l - t for l in lo]
    outer_hi = [h + t for h in hi]
    if open_top:
        outer_hi[dim - 1] = hi[dim - 1]
    boxes = []
    # Peel the outer box axis by axis: each axis contributes a low and a high slab that
    # span the interior range on the axes already peeled and the outer range on the rest.
    cur_lo, cur_hi = list(outer_lo), list(outer_hi)
    for d in range(dim):
        for side in ("lo", "hi"):
            if side == "hi" and d == dim - 1 and open_top:
                continue
            b_lo, b_hi = list(cur_lo), list(cur_hi)
            if side == "lo":
                b_lo[d], b_hi[d] = outer_lo[d], lo[d]
            else:
                b_lo[d], b_hi[d] = hi[d], outer_hi[d]
            boxes.append((b_lo, b_hi))
        cur_lo[d], cur_hi[d] = lo[d], hi[d]
    return boxes


def wall_boxes(wall, dx: float) -> list:
    """The solid boxes of one `[[wall]]`: a tank's slabs, or the block itself."""
    if wall.kind == "tank":
        return tank_solid_boxes(list(wall.min), list(wall.max), wall.layers, dx, wall.open_top)
    return [(list(wall.min), list(wall.max))]


def solid_particles(boxes, dx: float) -> np.ndarray:
    """Boundary particles of non-overlapping solid boxes (`solid_lattice` each)."""
    parts = [solid_lattice(lo, hi, dx) for lo, hi in boxes]
    parts = [p for p in parts if len(p)]
    if not parts:
        return np.zeros((0, len(boxes[0][0]) if boxes else 0))
    return np.concatenate(parts, axis=0)


def boxes_overlap(a, b, tol: float) -> bool:
    """True when the open boxes a and b share a volume thicker than tol on every axis."""
    return all(min(ah, bh) - max(al, bl) > tol for al, ah, bl, bh in zip(a[0], a[1], b[0], b[1]))


def box_contains(outer, inner, tol: float) -> bool:
    return all(ol - tol <= il and ih <= oh + tol for ol, oh, il, ih in zip(outer[0], outer[1], inner[0], inner[1]))


def nearest_face(point, boxes):
    """(distance, axis, side, index) of the box face nearest to `point`, among the faces
    the point can see from outside its box: side -1 is the box's low face (outward normal
    -e_axis), +1 its high face. distance is the Euclidean distance to the box."""
    best = None
    p = np.asarray(point, dtype=float)
    for k, (lo, hi) in enumerate(boxes):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        out = np.maximum(np.maximum(lo - p, p - hi), 0.0)
        dist = float(np.linalg.norm(out))
        # The face: the axis along which the point is farthest beyond (or least inside) the box.
        below, above = lo - p, p - hi
        axis = int(np.argmax(np.maximum(below, above)))
        side = -1 if below[axis] >= above[axis] else 1
        if best is None or dist < best[0]:
            best = (dist, axis, side, k)
    return best


def sensor_points(at, axis: int, side: int, size: float, dx: float) -> np.ndarray:
    """Points covering a sensor of diameter `size` centred on `at` on a face whose normal is
    side * e_axis, spaced at most dx/2 (the centre alone for a point sensor)."""
    dim = len(at)
    tangents = [d for d in range(dim) if d != axis]
    n = max(1, int(np.ceil(size / (0.5 * dx))))
    offs = (np.arange(n) + 0.5) / n * size - 0.5 * size if size > 0 else np.zeros(1)
    if dim == 1 or size == 0:
        return np.array([at], dtype=float)
    if dim == 2:
        pts = np.tile(np.asarray(at, float), (len(offs), 1))
        pts[:, tangents[0]] += offs
        return pts
    u, v = np.meshgrid(offs, offs, indexing="ij")
    keep = u**2 + v**2 <= (0.5 * size) ** 2 + 1e-12
    if not keep.any():
        keep[len(offs) // 2, len(offs) // 2] = True
    pts = np.tile(np.asarray(at, float), (int(keep.sum()), 1))
    pts[:, tangents[0]] += u[keep]
    pts[:, tangents[1]] += v[keep]
    return pts


def corners(lo, hi):
    return [list(c) for c in itertools.product(*zip(lo, hi))]


@dataclass(frozen=True)
class Tank:
    """A tank: fluid interior [lo, hi], walls out to [outer_lo, outer_hi] (no lid if open_top)."""

    lo: tuple
    hi: tuple
    outer_lo: tuple
    outer_hi: tuple
    open_top: bool


@dataclass(frozen=True)
class Solids:
    """A scene's solids, computed once: the fixed solid boxes (every wall slab and block),
    the tanks and the solid blocks as the non-penetration guard treats them, and each
    body's box at t = 0 with its axis of motion (0, 1, 2)."""

    fixed_boxes: tuple  # ((lo, hi), ...) of all [[wall]] entries
    tanks: tuple  # (Tank, ...)
    blocks: tuple  # ((lo, hi), ...) of [[wall]] kind = "box"
    bodies: tuple  # ((lo, hi), ...) of [[body]] at t = 0
    body_axis: tuple  # axis index of each body's motion

    @classmethod
    def of(cls, scene) -> "Solids":
        dx = scene.dx
        fixed = []
        for w in scene.walls:
            fixed += [(tuple(lo), tuple(hi)) for lo, hi in wall_boxes(w, dx)]
        tanks = []
        for w in scene.walls:
            if w.kind == "tank":
                t = w.layers * dx
                tanks.append(Tank(tuple(w.min), tuple(w.max), tuple(c - t for c in w.min),
                                  tuple(c + t for c in w.max), bool(w.open_top)))
        blocks = tuple((tuple(w.min), tuple(w.max)) for w in scene.walls if w.kind == "box")
        bodies = tuple((tuple(b.min), tuple(b.max)) for b in scene.bodies)
        axes = tuple("xyz".index(b.motion.axis) for b in scene.bodies)
        return cls(tuple(fixed), tuple(tanks), blocks, bodies, axes)
