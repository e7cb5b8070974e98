"""The SPH equations of the founding paper, as the passes of a step: density by summation
(eq. 11) or normalised summation (eq. 12), and the force pass — momentum (eq. 13 or 14)
plus continuity (eq. 10) plus the enabled effects' pair terms, in one neighbour loop.

The force pass evaluates each fluid-fluid pair once and applies it to both particles (the
pressure, viscous and stress terms are antisymmetric, continuity symmetric, the effects
declare theirs: tisph.sph.effects), race-free without atomics: the domain is cut along x
into strips at least as wide as the largest pair distance, so a particle's neighbours lie
in its own strip or the two beside it; a pair belongs to the particle in the lower strip
(the lower index within one); the even strips run in parallel, each strip serially, writing
their pairs' far sides only into their own strip and the next; then the odd strips; then
every particle adds up (`_finish`). Each particle's sum arrives in the same order whatever
the threads, so runs stay repeatable. A pair with a wall or body particle is one-sided
(the boundary takes its pressure from Adami's condition). On a GPU, where a strip per
thread would leave the device nearly idle, each particle gathers all its pairs instead
(`gather`)."""

import math

import taichi as ti

# Taichi's CPU backend (1.7) hands a parallel range-for to its threads in tasks of at least
# 512 iterations (measured: a loop of up to 512 heavy iterations runs on one thread, 1024 on
# two, block_dim or not); a strip loop has a few dozen iterations, so each strip gets this
# many, to be a task of its own (all but the first skip at once).
CPU_TASK_ITEMS = 512


@ti.data_oriented
class Pressure:
    """The pressure a particle carries and the momentum equation's pressure coefficient.

    c: Constants; f: the particle fields (p, rho, p_rho2 are read and written)."""

    def __init__(self, c, f):
        self.c, self.f = c, f

    @ti.func
    def coef(self, i, j, form: ti.template()):
        """C_ij of the momentum eq. (14) p_i/rho_i^2 + p_j/rho_j^2 (form rho_squared) or
        (13) (p_i + p_j)/(rho_i rho_j) (rho_product); sigma = -p I. Walls take part with
        their Adami pressure unchanged (no tension clip: a one-sided wall force was measured
        to create up to 15% mechanical energy in a stiff-EOS impact)."""
        f = self.f
        coef = 0.0
        if ti.static(form == "rho_squared"):
            coef = f.p_rho2[i] + f.p_rho2[j]
        else:
            coef = (f.p[i] + f.p[j]) / (f.rho[i] * f.rho[j])
        return coef

    @ti.func
    def set(self, i, p):
        """p_i, and p_i / rho_i^2 that the momentum eq. (14) reads for every pair."""
        f = self.f
        f.p[i] = p
        f.p_rho2[i] = p / (f.rho[i] * f.rho[i])

    @ti.kernel
    def refresh(self):
        """p / rho^2 of every particle from its p and rho (after they were written from the host)."""
        f = self.f
        for i in range(self.c.N):
            f.p_rho2[i] = f.p[i] / (f.rho[i] * f.rho[i])


@ti.data_oriented
class Equations:
    """Density by summation and the force pass.

    c: Constants; physics: the scene's [physics]; f: particle fields; kernel, eos, pressure
    (`Pressure`); grid: the neighbour grid (summation densities walk it); pairs: what the
    force pass walks (the grid, or the Verlet lists over it); hooks: the enabled effects by
    hook (tisph.sph.effects.Hooks); bodies: the moving bodies (their power on the fluid);
    clock: the device clock (the step's largest speed and acceleration)."""

    def __init__(self, c, physics, f, kernel, eos, pressure, grid, pairs, hooks, bodies, clock, gather,
                 pair_reach, fields_builder, parallel: bool = True):
        """gather: each particle gathers its pairs (GPU) instead of each pair once (CPU);
        pair_reach: the largest distance of two particles that the pass may pair (the
        kernel support, or the Verlet lists' reach plus the motion since their build);
        parallel: the pass runs as parallel loops (False: inside a serial launch of several
        steps, where the strips need no padding into tasks)."""
        self.c, self.f = c, f
        self.kernel, self.eos, self.pressure = kernel, eos, pressure
        self.grid, self.pairs, self.hooks = grid, pairs, hooks
        self.bodies, self.clock = bodies, clock
        self.density_form = physics.density
        self.momentum_form = physics.momentum
        # Continuity carries the density (also under Shepard, which re-initialises it).
        self.continuity = self.density_form in ("continuity", "shepard")
        # Slots of the force loop's accumulator: acceleration, d rho/dt, the effects'
        # private sums, the power of the moving bodies on particle i.
        offset = c.dim + 1
        for e in hooks.pair_extra:
            e.extra_offset = offset  # where this effect's sums sit in the accumulator
            offset += e.n_extra
        self.work_slot = offset
        self.force_slots = offset + (1 if c.n_bodies > 0 else 0)
        self.gather = bool(gather)
        if not self.gather:
            # Strips of whole grid columns along x, each >= pair_reach wide.
            self.strip_cols = max(1, math.ceil(pair_reach / grid.cell - 1e-9))
            self.n_strips = (grid.res[0] + self.strip_cols - 1) // self.strip_cols
            self.cells_per_col = math.prod(grid.res[1:])
            self.strip_items = CPU_TASK_ITEMS if parallel else 1
            # The far sides of the pairs a particle does not own, summed as they come.
            self.far = ti.Vector.field(self.force_slots, ti.f32)
            fields_builder.dense(ti.i, max(1, c.nf)).place(self.far)

    @ti.func
    def _density_task(self, i, j, xij, r, ret: ti.template()):
        w = self.kernel.W(r)
        ret[0] += self.c.m * w
        ret[1] += self.c.m / self.f.rho[j] * w

    @ti.kernel
    def compute_density(self):
        self.density()

    @ti.func
    def density(self):
        """Density by summation, eq. (11), or normalised (Shepard) summation, eq. (12)
        (the latter as the periodic filter of the continuity density).

        Plain summation underestimates density at a free surface (missing neighbours);
        its pressure is clipped at zero there (Becker & Teschner 2007), Shepard needs no clip.
        """
        c, f = self.c, self.f
        for i in range(c.nf):
            if not f.active(i):
                continue
            acc = ti.Vector([0.0, 0.0])
            self.grid.for_each_neighbour(i, f.x, c.radius, self._density_task, acc)
            if ti.static(self.density_form == "summation"):
                f.rho_prev[i] = acc[0]
            else:
                f.rho_prev[i] = acc[0] / acc[1]
        ti.loop_config(serialize=c.serial_light)
        for i in range(c.nf):
            if not f.active(i):
                continue
            f.rho[i] = f.rho_prev[i]
            p = self.eos.pressure(f.rho[i])
            if ti.static(self.density_form == "summation"):
                p = ti.max(p, 0.0)
            self.pressure.set(i, p)

    @ti.func
    def _pressure_acc(self, i, j, gw):
        """The pressure term of the momentum equation (13)/(14) on i from j."""
        return -self.c.m * self.pressure.coef(i, j, self.momentum_form) * gw

    @ti.func
    def _one_side(self, i, j, xij, r, gw, ret: ti.template()):
        """The pair's terms of particle i (for any j), added to ret: momentum (13)/(14),
        continuity (10), the effects' pair terms, the body's power."""
        c, f = self.c, self.f
        acc = self._pressure_acc(i, j, gw)
        for e in ti.static(self.hooks.pair_acc):
            acc += e.pair_acc(i, j, xij, r, gw)
        for d in ti.static(range(c.dim)):
            ret[d] += acc[d]
        if ti.static(self.continuity):
            # eq. (10): d rho_i/dt = sum_j m_j v_ij . grad_i W_ij
            ret[c.dim] += c.m * (f.v[i] - f.v[j]).dot(gw)
        for e in ti.static(self.hooks.pair_drho):
            ret[c.dim] += e.pair_drho(i, j, xij, r, gw)
        for e in ti.static(self.hooks.pair_extra):
            ex = e.pair_extra(i, j, xij, r, gw)
            for q in ti.static(range(e.n_extra)):
                ret[e.extra_offset + q] += ex[q]
        if ti.static(c.n_bodies > 0):
            if j >= c.nbody0:  # a moving-body particle (stored last)
                ret[self.work_slot] += acc.dot(f.v[j])

    @ti.func
    def _gather_task(self, i, j, xij, r, ret: ti.template()):
        if j != i:
            self._one_side(i, j, xij, r, self.kernel.grad_W(xij, r), ret)

    @ti.func
    def _strip(self, i):
        return self.grid.cell_of[i] // ti.static(self.cells_per_col * self.strip_cols)

    @ti.func
    def _pair_task(self, i, j, xij, r, ret: ti.template()):
        """Each pair once: a boundary j one-sided; a fluid j both sides if i owns the pair
        (its strip is lower, or the same and its index lower): i's into ret, j's into far[j]."""
        c, f = self.c, self.f
        if j >= c.nf:
            self._one_side(i, j, xij, r, self.kernel.grad_W(xij, r), ret)
        elif j != i:
            si, sj = self._strip(i), self._strip(j)
            if si < sj or (si == sj and i < j):
                gw = self.kernel.grad_W(xij, r)
                far = ti.Vector.zero(ti.f32, self.force_slots)
                acc = self._pressure_acc(i, j, gw)
                acc_j = -acc  # the momentum equation's pressure term is antisymmetric
                for e in ti.static(self.hooks.pair_acc):
                    a_i, a_j = e.pair_acc_both(i, j, xij, r, gw)
                    acc += a_i
                    acc_j += a_j
                for d in ti.static(range(c.dim)):
                    ret[d] += acc[d]
                    far[d] = acc_j[d]
                if ti.static(self.continuity):
                    d_i = c.m * (f.v[i] - f.v[j]).dot(gw)  # eq. (10), the same from both sides
                    ret[c.dim] += d_i
                    far[c.dim] = d_i
                for e in ti.static(self.hooks.pair_drho):
                    d_i, d_j = e.pair_drho_both(i, j, xij, r, gw)
                    ret[c.dim] += d_i
                    far[c.dim] += d_j
                for e in ti.static(self.hooks.pair_extra):
                    ex_i, ex_j = e.pair_extra_both(i, j, xij, r, gw)
                    for q in ti.static(range(e.n_extra)):
                        ret[e.extra_offset + q] += ex_i[q]
                        far[e.extra_offset + q] = ex_j[q]
                self.far[j] = self.far[j] + far  # one thread writes this strip and the next: no atomic

    @ti.func
    def _strip_pairs(self, s):
        """The pairs that strip s's particles own (serially, in the fluid's cell order)."""
        c, f = self.c, self.f
        grid = self.grid
        first_cell = s * self.strip_cols * self.cells_per_col
        end_cell = ti.min(first_cell + self.strip_cols * self.cells_per_col, grid.n_cells)
        end = c.nf
        if end_cell < grid.n_cells or ti.static(grid.parked):  # (the parking cell's start ends the last strip)
            end = grid.fluid_start[end_cell]
        for q in range(grid.fluid_start[first_cell], end):
            i = grid.fluid_ids[q]
            own = ti.Vector.zero(ti.f32, self.force_slots)
            self.pairs.for_each_neighbour(i, f.x, c.radius, self._pair_task, own)
            self.far[i] = self.far[i] + own

    @ti.kernel
    def compute_forces(self):
        self.forces()

    @ti.func
    def forces(self):
        """Acceleration (momentum eq. 13/14 + enabled effects) and continuity rate (10);
        the largest speed and acceleration (for the next dt) and the bodies' power."""
        c, f = self.c, self.f
        if ti.static(self.gather):
            for i in range(c.nf):
                if not f.active(i):
                    continue
                acc = ti.Vector.zero(ti.f32, self.force_slots)
                self.pairs.for_each_neighbour(i, f.x, c.radius, self._gather_task, acc)
                self._finish(i, acc)
        else:
            k = ti.static(self.strip_items)
            for t in range((self.n_strips + 1) // 2 * k):
                if t % k == 0:
                    self._strip_pairs(2 * (t // k))
            for t in range(self.n_strips // 2 * k):
                if t % k == 0:
                    self._strip_pairs(2 * (t // k) + 1)
            for i in range(c.nf):
                if not f.active(i):
                    continue
                acc = self.far[i]
                self.far[i] = ti.Vector.zero(ti.f32, self.force_slots)
                self._finish(i, acc)

    @ti.func
    def _finish(self, i, acc):
        """Particle i's rates from its summed pair terms (and the body forces)."""
        c, f = self.c, self.f
        a = ti.Vector.zero(ti.f32, c.dim)
        for d in ti.static(range(c.dim)):
            a[d] = acc[d]
        for e in ti.static(self.hooks.body_acc):
            a += e.body_acc(i)
        for e in ti.static(self.hooks.pair_extra):
            ex = ti.Vector.zero(ti.f32, e.n_extra)
            for q in ti.static(range(e.n_extra)):
                ex[q] = acc[e.extra_offset + q]
            e.finish_extra(i, ex)
        f.a[i] = a
        f.drho[i] = acc[c.dim]
        ti.atomic_max(self.clock.maxes[None].speed, f.v[i].norm())
        ti.atomic_max(self.clock.maxes[None].accel, a.norm())
        if ti.static(c.n_bodies > 0):
            self.bodies.work[None].power += c.m * acc[self.work_slot]
