"""Neighbour search on a uniform grid, rebuilt by a counting sort every step.

Cells have edge radius / k (k = `cells_per_radius`), so every neighbour of a particle lies
in the (2k+1)^dim cells around its own; smaller cells (k = 2) visit fewer candidates per
particle: (5/2)^dim h^dim instead of 3^dim h^dim for a support radius 2h, 42 % fewer in
3D. The build is: count particles per cell (atomic), an exclusive prefix sum over the
cells, then a scatter of particle indices into cell order with the fluid particles first
in each cell, and of the fluid's alone into `fluid_ids`, so that passes which need only
fluid neighbours (the wall pressure, the sensors) visit nothing else and a wall far from
the water costs a few loads. No O(N^2)
pass anywhere. The prefix sum is written here (blocked: serial scans inside blocks run in
parallel, one short serial scan over block sums, a parallel add) because Taichi 1.7's
`PrefixSumExecutor` refuses the x64 backend and was seen to return wrong sums on Vulkan
lavapipe.

The same sort gives the fluid's cell order: `reorder` permutes every per-particle field of
the fluid into it (every few steps), so that neighbours sit close in memory and the
neighbour loops read it nearly in sequence.
"""


import taichi as ti

from ..scene.geometry import GRID_SCAN_BLOCK as SCAN_BLOCK

PAIR_BUFFER = 64  # neighbour candidates held per flush of the 3D two-phase loop (_visit_buffered)


@ti.data_oriented
class NeighbourGrid:
    """Cell-sorted particle index over the box [lo, hi] for neighbours within `radius` (the
    largest radius that a walk serves).

    Particles 0..n_fluid-1 are fluid (stored first). Particles outside the box are counted
    in the nearest edge cell (so nothing reads out of bounds; clamping only brings a cell
    closer, so every pair within the radius is still found); the solver reports them as
    lost, except above the top (against gravity: a splash in the air).
    """

    def __init__(self, fb: ti.FieldsBuilder, layout, n: int, dim: int, serial_light: bool,
                 serial_count: bool = False, n_fluid: int | None = None, particles=None):
        """layout: tisph.scene.geometry.GridLayout (cell edge, cells per reach, the arrays);
        with a parking cell (`layout.parked`), `particles` are the particle fields: a fluid
        slot out of use (not `particles.active`) is counted in the parking cell, which comes
        last in the fluid's order and which no walk visits."""
        self.dim = dim
        self.n = n
        self.nf = n if n_fluid is None else int(n_fluid)
        self.k = layout.k
        self.cell = layout.cell
        self.lo = list(layout.lo)
        self.res = list(layout.res)
        self.n_cells = layout.n_cells
        self.parked = layout.parked
        self.n_slots = layout.n_slots
        self.particles = particles
        if self.parked and particles is None:
            raise ValueError("a grid with a parking cell needs the particle fields")
        self.n_blocks = layout.n_blocks
        self.serial_light = serial_light
        self.serial_count = serial_light or serial_count  # fixes the order within cells
        self._moving = None  # (field, scratch) pairs that `reorder` permutes, fixed at its first call
        # Per cell: cell_count, cell_fluid, cell_start, fluid_start; per scan block: block_sum,
        # block_fluid; per particle: cell_of, rank, sorted_ids (int32 each).
        for name, length in layout.arrays:
            f = ti.field(ti.i32)
            fb.dense(ti.i, length).place(f)
            setattr(self, name, f)
        self.need_fill = ti.field(ti.i32)  # 1: `fill_if_needed` fills (set by the Verlet lists)
        fb.place(self.need_fill)
        # A row's starts, counts and ids: all particles (False) or the fluid only (True).
        self._row_arrays = {False: (self.cell_start, self.cell_count, self.sorted_ids),
                            True: (self.fluid_start, self.cell_fluid, self.fluid_ids)}

    @ti.func
    def in_use(self, i):
        """Fluid slot i holds water (Particles.active; constant True without a parking cell)."""
        on = True
        if ti.static(self.parked):
            on = self.particles.active(i)
        return on

    @ti.func
    def cell_coord(self, xi):
        """Integer cell coordinates of a position, clamped to the grid."""
        c = ti.Vector.zero(ti.i32, self.dim)
        for d in ti.static(range(self.dim)):
            k = ti.cast(ti.floor((xi[d] - self.lo[d]) / self.cell), ti.i32)
            c[d] = ti.min(ti.max(k, 0), self.res[d] - 1)
        return c

    @ti.func
    def linear(self, c):
        idx = 0
        for d in ti.static(range(self.dim)):
            idx = idx * self.res[d] + c[d]
        return idx

    @ti.kernel
    def build(self, x: ti.template()):
        """Counting sort of all particles by cell (`fill`)."""
        self.fill(x)

    @ti.func
    def fill(self, x: ti.template()):
        """Counting sort of all particles by cell (count, blocked exclusive scan, scatter),
        fluid first within each cell; a kernel's top-level loops (a step launches it inside
        its one kernel, tisph.sph.integrator)."""
        self._fill(x, False)

    @ti.func
    def fill_if_needed(self, x: ti.template()):
        """`fill` where `need_fill` is set (then cleared), else loops that do nothing: the
        Verlet lists' step (`NeighbourList.refresh`) fills the grid only when it builds lists
        or after a re-sort, the decision being the device's (nothing read back)."""
        self._fill(x, True)

    @ti.func
    def _on(self, gated: ti.template()):
        on = True
        if ti.static(gated):
            on = self.need_fill[None] == 1
        return on

    @ti.func
    def _fill(self, x: ti.template(), gated: ti.template()):
        ti.loop_config(serialize=self.serial_light)
        for c in range(self.n_slots):
            if self._on(gated):
                self.cell_count[c] = 0
                self.cell_fluid[c] = 0
        ti.loop_config(serialize=self.serial_count)
        for i in range(self.n):
            if self._on(gated):
                c = self.linear(self.cell_coord(x[i]))
                if ti.static(self.parked):
                    if i < self.nf and not self.in_use(i):  # a reserve slot: the parking cell
                        c = self.n_cells
                self.cell_of[i] = c
                if i < self.nf:
                    self.rank[i] = ti.atomic_add(self.cell_fluid[c], 1)
                else:
                    self.rank[i] = ti.atomic_add(self.cell_count[c], 1)  # boundary particles, for now
        ti.loop_config(serialize=self.serial_light)
        for b in range(self.n_blocks):
            if self._on(gated):
                s = 0
                sf = 0
                for k in range(SCAN_BLOCK):
                    c = b * SCAN_BLOCK + k
                    if c < self.n_slots:
                        # Read each cell once into locals: the read-modify-write of cell_count
                        # followed by a read of it lost the sums on Vulkan (lavapipe; Taichi 1.7).
                        nf_c = self.cell_fluid[c]
                        n_c = self.cell_count[c] + nf_c
                        self.cell_count[c] = n_c
                        self.cell_start[c] = s
                        self.fluid_start[c] = sf
                        s += n_c
                        sf += nf_c
                self.block_sum[b] = s
                self.block_fluid[b] = sf
        for _ in range(1):
            if self._on(gated):
                s = 0
                sf = 0
                for b in range(self.n_blocks):
                    t = self.block_sum[b]
                    tf = self.block_fluid[b]
                    self.block_sum[b] = s
                    self.block_fluid[b] = sf
                    s += t
                    sf += tf
        ti.loop_config(serialize=self.serial_light)
        for c in range(self.n_slots):
            if self._on(gated):
                self.cell_start[c] += self.block_sum[c // SCAN_BLOCK]
                self.fluid_start[c] += self.block_fluid[c // SCAN_BLOCK]
        ti.loop_config(serialize=self.serial_light)
        for i in range(self.n):
            if self._on(gated):
                c = self.cell_of[i]
                slot = self.rank[i]
                if i >= self.nf:
                    slot += self.cell_fluid[c]
                else:
                    self.fluid_ids[self.fluid_start[c] + slot] = i
                self.sorted_ids[self.cell_start[c] + slot] = i
        if ti.static(gated):
            for _ in range(1):
                self.need_fill[None] = 0

    @ti.func
    def for_each_neighbour(self, i, x: ti.template(), radius: ti.template(), task: ti.template(), ret: ti.template()):
        """Call task(i, j, x_ij, r, ret) for every particle j (i included) with r < radius."""
        self.for_each_near(i, x[i], x, radius, task, ret)

    @ti.func
    def _rows(self, xi):
        """The cell of xi and the first cell and length along the last axis of its rows."""
        ci = self.cell_coord(xi)
        last = ti.static(self.dim - 1)
        lo_last = ti.max(ci[last] - self.k, 0)
        n_last = ti.min(ci[last] + self.k, self.res[last] - 1) - lo_last
        return ci, lo_last, n_last

    @ti.func
    def for_each_near(self, i, xi, x: ti.template(), radius: ti.template(), task: ti.template(), ret: ti.template()):
        """Call task(i, j, xi - x_j, r, ret) for every particle j with r = |xi - x_j| < radius
        (i only labels the caller: a particle index, or a probe's).

        Cells along the last axis are consecutive in the sorted order, so each row of
        2k+1 neighbouring cells is one contiguous range of `sorted_ids`: (2k+1)^(dim-1)
        ranges."""
        self._visit(i, xi, x, radius, task, ret, False)

    @ti.func
    def for_each_fluid_near(self, i, xi, x: ti.template(), radius: ti.template(), task: ti.template(),
                            ret: ti.template()):
        """As `for_each_near`, over fluid particles only (`fluid_ids`, the fluid in cell order,
        so each row is one range again): a point with no water near it visits no particle."""
        self._visit(i, xi, x, radius, task, ret, True)

    @ti.func
    def _row(self, ci, lo_last, off):
        """Whether the row of cells ci + off (offset on the first dim-1 axes) lies inside the
        grid, and the linear index of its first cell (lo_last on the last axis)."""
        c = ci
        inside = True
        last = ti.static(self.dim - 1)
        if ti.static(self.dim == 1):
            inside = off[0] == 0
        else:
            for d in ti.static(range(self.dim - 1)):
                c[d] = ci[d] + off[d]
                if c[d] < 0 or c[d] >= self.res[d]:
                    inside = False
        c[last] = lo_last
        return inside, self.linear(c)

    @ti.func
    def _row_span(self, first, n_last, fluid_only: ti.template()):
        """The range of `sorted_ids` holding every particle of the row's cells first..first+n_last,
        or (fluid_only) of `fluid_ids` holding their fluid."""
        starts, counts = ti.static(*self._row_arrays[fluid_only][:2])
        return starts[first], starts[first + n_last] + counts[first + n_last]

    @ti.func
    def _visit(self, i, xi, x: ti.template(), radius: ti.template(), task: ti.template(), ret: ti.template(),
               fluid_only: ti.template()):
        """The rows of cells around xi: each row one range of `sorted_ids` (all particles), or
        its range of `fluid_ids` (fluid_only; the same j in the same order as the first
        `cell_fluid` entries of each cell's range of `sorted_ids`, one loop instead of one per
        cell: in `tisph bench --sizes 3d:0.01` the wall pass fell from 14 % to 8 % of a step).
        The sums agree to round-off, not bitwise (LLVM's fast math reassociates the one loop's
        sums differently)."""
        ci, lo_last, n_last = self._rows(xi)
        axes = ti.static(max(1, self.dim - 1))
        if ti.static(fluid_only or self.dim < 3):
            for off in ti.grouped(ti.ndrange(*([(-self.k, self.k + 1)] * axes))):
                inside, first = self._row(ci, lo_last, off)
                if inside:
                    start, end = self._row_span(first, n_last, fluid_only)
                    ids = ti.static(self._row_arrays[fluid_only][2])
                    self._visit_range(i, xi, x, radius, task, ret, start, end, ids)
        else:
            self._visit_buffered(i, xi, x, radius, task, ret, ci, lo_last, n_last)

    @ti.func
    def _visit_range(self, i, xi, x: ti.template(), radius: ti.template(), task: ti.template(), ret: ti.template(),
                     start, end, ids: ti.template()):
        """Every j = ids[start..end) within the radius."""
        for k in range(start, end):
            j = ids[k]
            xij = xi - x[j]
            r2 = xij.dot(xij)
            if r2 < radius * radius:
                task(i, j, xij, ti.sqrt(r2), ret)

    @ti.func
    def _visit_buffered(self, i, xi, x: ti.template(), radius: ti.template(), task: ti.template(),
                        ret: ti.template(), ci, lo_last, n_last):
        """The rows of `_visit` (all particles) in two phases, so that the pair work runs
        without a data-dependent branch: candidates' indices go to a local buffer, its count
        advanced only for those within the radius (a select, no branch); the task then runs
        over the buffer, flushed when full and after the last row (one call site, so the task
        is compiled once). The same j in the same order as `_visit_range`; the sums agree to
        round-off (under fast math LLVM may reassociate the tight loop's sums).

        Measured (3D dam break at 1.5 cm, 78 neighbours among 275 candidates): the force pass
        25-30 % faster than the direct loop, whose distance test mispredicts about one
        candidate in four, each miss throwing away the pair work in flight. In 2D (42
        candidates, 21 neighbours) the buffer is 4-20 % slower, so 1D/2D use the direct loop."""
        side = ti.static(2 * self.k + 1)
        axes = ti.static(self.dim - 1)
        n_rows = ti.static(side ** axes)
        buf = ti.Vector.zero(ti.i32, PAIR_BUFFER)
        n = 0
        for row in range(n_rows + 1):  # the extra pass only flushes
            start, end = 0, 0
            if row < n_rows:
                off = ti.Vector.zero(ti.i32, axes)
                for d in ti.static(range(axes)):  # ndrange order: the last axis fastest
                    off[d] = (row // ti.static(side ** (axes - 1 - d))) % side - self.k
                inside, first = self._row(ci, lo_last, off)
                if inside:
                    start, end = self._row_span(first, n_last, False)
            k = start
            while True:
                while k < end and n < PAIR_BUFFER:
                    j = self.sorted_ids[k]
                    xij = xi - x[j]
                    buf[n] = j
                    n += ti.select(xij.dot(xij) < radius * radius, 1, 0)
                    k += 1
                if n == PAIR_BUFFER or row == n_rows:
                    for q in range(n):
                        j = buf[q]
                        xij = xi - x[j]
                        task(i, j, xij, ti.sqrt(xij.dot(xij)), ret)
                    n = 0
                if k >= end:
                    break

    # ------------------------------------------------------------------ cell order of the fluid
    @ti.func
    def dest(self, i):
        """The place of fluid particle i in the cell order of the last build."""
        return self.fluid_start[self.cell_of[i]] + self.rank[i]

    @ti.kernel
    def _permute(self):
        """f[dest(i)] = f[i] for the fluid, for every field of `reorder` (one kernel for all:
        one compile, one launch)."""
        for q in ti.static(range(len(self._moving))):
            f, tmp = ti.static(self._moving[q])
            ti.loop_config(serialize=self.serial_light)
            for i in range(self.nf):
                tmp[self.dest(i)] = f[i]
            ti.loop_config(serialize=self.serial_light)
            for i in range(self.nf):
                f[i] = tmp[i]

    def reorder(self, fields, scratch):
        """Permute the fluid part of every field in `fields` (the same ones at every call)
        into the cell order of the last build; scratch(f) gives a field of f's type and size
        to permute through. The grid then describes the old order: build again before the
        next neighbour loop."""
        moving = tuple((f, scratch(f)) for f in fields)
        if self._moving is None:
            self._moving = moving
        elif any(a is not b for pair, old in zip(moving, self._moving) for a, b in zip(pair, old)) \
                or len(moving) != len(self._moving):
            raise ValueError("reorder: the fields differ from those of the first call (compiled for those)")
        self._permute()


@ti.data_oriented
class NeighbourList:
    """Verlet (1967) neighbour lists over a `NeighbourGrid`: of a fluid particle every
    particle within radius + skin, of a boundary particle the fluid within radius + skin
    (Adami's wall sums), found by the grid's walk and kept while no particle has moved
    skin/2 since: then no pair outside a list can have come within the radius
    (|x_ij| >= radius + skin - 2 skin/2). A pass then tests a list's candidates,
    (1 + skin/radius)^dim times the neighbours, instead of the grid's cells,
    (5/2)^dim (2h)^dim / (4/3 pi (2h)^3) = 3.7 times them in 3D. The same neighbours as
    the grid's walk, in the order of the last build (the sums agree with the grid's to
    round-off, not bitwise).

    Rebuilt (one grid walk of radius + skin; the grid's cells are sized for that) when a
    fluid or body particle has moved skin/2 since the last build, and after `invalidate`
    (a restored or rewritten state). A particle with more than `capacity` candidates
    (compressed far beyond the lattice's count) keeps no list and is walked on the grid, so
    no pair is ever left out.

    The grid is filled only when the lists are built or after a re-sort (`fill_if_needed`):
    in between it holds positions less than skin/2 old, and a walk of the radius over cells
    sized for radius + skin still finds every pair (|x_i - x_j,old| < radius + skin/2). A
    re-sort of the fluid into cell order keeps the lists (`remap`: each list entry j becomes
    j's new index and a particle's list stays in its row, `row`, which moves with it) instead
    of rebuilding them (a rebuild costs 273 ms at 282 000 particles, every 25 steps).
    """

    def __init__(self, fb: ti.FieldsBuilder, grid: NeighbourGrid, radius: float, layout, n_moving_from: int):
        """layout: tisph.scene.geometry.list_layout (skin and capacity, the one declaration of the sizes)."""
        self.grid = grid
        self.dim = grid.dim
        self.nf = grid.nf
        self.n = grid.n
        self.moving_from = int(n_moving_from)  # particles >= this one move (the bodies); walls between do not
        self.radius = float(radius)
        self.skin = float(layout.skin)
        self.cap = int(layout.capacity)
        self.serial_light = grid.serial_light
        self.ids = ti.field(ti.i32)
        self.count = ti.field(ti.i32)
        self.row = ti.field(ti.i32)  # the row of ids holding particle i's list
        self.x_built = ti.Vector.field(self.dim, ti.f32)
        self.moved2 = ti.field(ti.f32)  # the largest squared displacement since the build
        self.stale = ti.field(ti.i32)  # 1: build at the next refresh
        self.builds = ti.field(ti.i32)  # builds so far (for tests and profiling)
        fb.dense(ti.i, self.n * self.cap).place(self.ids)
        fb.dense(ti.i, self.n).place(self.count, self.row, self.x_built)
        # Per-particle fields that move with the particle when the fluid is re-sorted.
        self.per_particle = (self.count, self.row, self.x_built)
        fb.place(self.moved2, self.stale, self.builds)

    def invalidate(self):
        """The particles' positions were rewritten: build at the next refresh."""
        self.stale[None] = 1

    @ti.kernel
    def remap(self):
        """Before the grid's `reorder`: every fluid entry j of every list becomes dest(j), the
        index that j will have in the new order (the same pairs, in the same order)."""
        for i in range(self.n):
            base = self.row[i] * self.cap
            for k in range(ti.min(self.count[i], self.cap)):
                j = self.ids[base + k]
                if j < self.nf:
                    self.ids[base + k] = self.grid.dest(j)

    def resorted(self):
        """After the grid's `reorder`: the grid's arrays hold the old indices; fill it at the
        next refresh (the lists stay)."""
        self.grid.need_fill[None] = 1

    @ti.kernel
    def update(self, x: ti.template()):
        """`refresh` as a kernel of its own."""
        self.refresh(x)

    @ti.func
    def _add(self, i, j, xij, r, ret: ti.template()):
        n = ret[0]
        if n < self.cap:
            self.ids[i * self.cap + n] = j  # a build puts every list in its own row (row[i] = i)
        ret[0] = n + 1

    @ti.func
    def refresh(self, x: ti.template()):
        """Build the lists if a particle has moved skin/2 since the last build (or they are
        stale), filling the grid first; fill it also after a re-sort. A kernel's top-level loops."""
        ti.loop_config(serialize=self.serial_light)
        for q in range(self.nf + self.n - self.moving_from):
            i = q if q < self.nf else q - self.nf + self.moving_from
            d = x[i] - self.x_built[i]
            ti.atomic_max(self.moved2[None], d.dot(d))
        for _ in range(1):
            if self.moved2[None] >= (0.5 * self.skin) ** 2:
                self.stale[None] = 1
            self.moved2[None] = 0.0
            if self.stale[None] == 1:
                self.builds[None] += 1
                self.grid.need_fill[None] = 1
        self.grid.fill_if_needed(x)
        for i in range(self.n):
            if self.stale[None] == 1:
                found = ti.Vector([0])
                if i < self.nf:
                    if self.grid.in_use(i):  # a reserve slot keeps an empty list
                        self.grid.for_each_neighbour(i, x, self.radius + self.skin, self._add, found)
                else:
                    self.grid.for_each_fluid_near(i, x[i], x, self.radius + self.skin, self._add, found)
                self.count[i] = found[0]
                self.row[i] = i
                self.x_built[i] = x[i]
        for _ in range(1):
            self.stale[None] = 0

    @ti.func
    def for_each_neighbour(self, i, x: ti.template(), radius: ti.template(), task: ti.template(),
                           ret: ti.template()):
        """Call task(i, j, x_ij, r, ret) for every j of i's list with r < radius (radius at
        most the list's): every particle for fluid i, the fluid for a boundary particle i."""
        n = self.count[i]
        if n <= self.cap:
            base = self.row[i] * self.cap
            if ti.static(self.dim == 3):
                self._visit_buffered(i, x, radius, task, ret, base, n)
            else:
                self.grid._visit_range(i, x[i], x, radius, task, ret, base, base + n, self.ids)
        elif i < self.nf:
            self.grid.for_each_neighbour(i, x, radius, task, ret)
        else:
            self.grid.for_each_fluid_near(i, x[i], x, radius, task, ret)

    @ti.func
    def _visit_buffered(self, i, x: ti.template(), radius: ti.template(), task: ti.template(), ret: ti.template(),
                        base, n):
        """The list in the two phases of `NeighbourGrid._visit_buffered` (candidates within
        the radius to a local buffer by a select, then the task over the buffer)."""
        xi = x[i]
        buf = ti.Vector.zero(ti.i32, PAIR_BUFFER)
        m = 0
        k = base
        end = k + n
        while True:
            while k < end and m < PAIR_BUFFER:
                j = self.ids[k]
                xij = xi - x[j]
                buf[m] = j
                m += ti.select(xij.dot(xij) < radius * radius, 1, 0)
                k += 1
            for q in range(m):
                j = buf[q]
                xij = xi - x[j]
                task(i, j, xij, ti.sqrt(xij.dot(xij)), ret)
            m = 0
            if k >= end:
                break


@ti.data_oriented
class CellOrder:
    """The fluid stored in the cell order of the grid (locality of the neighbour loops), and
    where each particle id is stored now (`index_of`: ids follow the particles).

    particles: the particle fields (all but kind and body_id move); grid: whose last build
    gives the order; lists: the Verlet lists over it (they follow the particles), or None."""

    STAY = ("kind", "body_id")  # the same for every fluid particle (without a reserve): not permuted

    def __init__(self, c, particles, grid, lists, fields_builder):
        self.c, self.particles, self.grid, self.lists = c, particles, grid, lists
        self.index_of = ti.field(ti.i32)  # storage index of each particle id - 1
        fields_builder.dense(ti.i, c.N).place(self.index_of)

    @ti.kernel
    def update_index(self):
        """index_of from the ids in storage order (after a re-sort or a write from the host)."""
        for i in range(self.c.N):
            self.index_of[self.particles.pid[i]] = i

    def reorder(self):
        """Store the fluid in the cell order of the last grid build; ids, tracked particles
        and outputs follow, and so do the lists (no rebuild)."""
        stay = self.STAY if not self.particles.reserve else ("body_id",)  # reserve slots: kind moves
        moving = [f for name, f in self.particles.fields.items() if name not in stay]
        if self.lists is not None:
            self.lists.remap()
            moving += list(self.lists.per_particle)
        self.grid.reorder(moving, self.particles.scratch)
        self.update_index()
        if self.lists is not None:
            self.lists.resorted()

    def moved(self):
        """The particles' storage order or positions were rewritten from the host."""
        self.update_index()
        if self.lists is not None:
            self.lists.invalidate()
