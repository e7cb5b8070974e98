"""Water that enters and leaves a running scene: sources, sinks and the reserve.

A scene with `[[source]]` or `[[sink]]` tables, or a `reserve` (which also gives the live
window's emitter and drain under the pointer), allocates reserve slots with its fluid
(Kind.RESERVE, tisph.sph.particles). A slot out of use is in no pass: the neighbour grid
counts it in its parking cell, which no walk visits and which comes last in the fluid's cell
order, and every per-particle loop passes over it. A scene without a reserve compiles none
of this.

At the end of every step, in a fixed order (serial where order matters: runs stay bitwise
repeatable):

1. drain: fluid whose centre lies in a sink's box, or within `drain.radius` of the pointer's
   drain, returns to the reserve;
2. emit: a source owes rate dt / dx^dim particles a step (at most its point count: a blocked
   source does not store a burst); it places them on its lattice points c + dx k that no
   fluid centre is within FREE_SPACING dx of (and that lie in the domain and in no solid),
   each a reserve slot turned fluid at the source's velocity, at rest density (p = 0), with
   acceleration g for its first half kick.

The mass and the mechanical energy m (|v|^2 / 2 - g . x) brought in and taken away are summed
on the device (`book`), so the diagnostics can close the balance
E(t) = E(0) + body work + emitted - drained - dissipated.
"""


import numpy as np
import taichi as ti

from ..device import ScalarBlock
from ..scene import geometry
from ..scene.derived import POUR_COLUMNS
from .particles import Kind

FREE_SPACING = 0.9  # a lattice point is free when no fluid centre is within this many dx of it
EMITTER_RADIUS_DX = 2.0  # the pointer's emitter: the lattice points within 2 dx of it (13 in 2D)
EMITTER_RATE = 500.0  # the pointer's emitter's initial rate, particles per simulated second
DRAIN_RADIUS_DX = 5.0  # the pointer's drain's initial radius, in dx
RESERVE, FLUID = int(Kind.RESERVE), int(Kind.FLUID)
BOOK = ("emitted_mass", "drained_mass", "emitted_energy", "drained_energy")


def source_points(scene) -> tuple[np.ndarray, tuple]:
    """All sources' lattice points (n, dim) and each source's (first, count) among them."""
    pts, spans = [], []
    for q in scene.sources:
        k = geometry.ball_offsets(q.radius / scene.dx, scene.dim)
        spans.append((sum(len(p) for p in pts), len(k)))
        pts.append(np.asarray(q.at, dtype=float) + scene.dx * k)
    return (np.concatenate(pts) if pts else np.zeros((0, scene.dim))), tuple(spans)


@ti.data_oriented
class Pour:
    """The reserve's exchange with the fluid (the module docstring's steps).

    c: Constants; scene: its sources and sinks; f: particle fields; grid: the neighbour grid
    (the free-point test walks it); lists: the Verlet lists (made stale by any exchange) or
    None; walls: the inside-a-solid test; pressure, eos: a new particle's pressure; clock:
    t and dt; live: the pointer's emitter and drain are live parameters (`pointer`)."""

    def __init__(self, c, scene, f, grid, lists, walls, pressure, eos, clock, live, pointer: bool, fields_builder):
        self.c, self.f, self.grid, self.lists, self.walls = c, f, grid, lists, walls
        self.pressure, self.eos, self.clock = pressure, eos, clock
        self.has_lists = lists is not None
        self.sinks = tuple((tuple(map(float, s.min)), tuple(map(float, s.max))) for s in scene.sinks)
        pts, self.spans = source_points(scene)
        self.sources = tuple((float(q.rate) / scene.dx ** scene.dim, tuple(map(float, q.velocity)), float(q.t0),
                              float("inf") if q.t1 is None else float(q.t1)) for q in scene.sources)
        self.pointer = bool(pointer) and c.dim == 2
        # The pointer emitter's lattice offsets (in dx) follow the sources' points in `points`
        # and are read in a loop at run time: one copy of the emitting code (the free-point
        # test's grid walk and the activation) in the step, where 13 unrolled copies made the
        # gate's step at 5 cm compile about five times as long.
        offsets = geometry.ball_offsets(EMITTER_RADIUS_DX, c.dim) if self.pointer else np.zeros((0, c.dim))
        self.n_offsets = len(offsets)
        self.n_points = len(pts)
        pts = np.concatenate([pts, offsets])
        self.points = ti.Vector.field(c.dim, ti.f32)
        self.owed = ti.field(ti.f32)  # per source, then the pointer's emitter
        self.book = ti.Struct.field({k: ti.f32 for k in BOOK})
        self.changed = ti.field(ti.i32)  # an exchange happened this step (the lists are stale)
        fields_builder.dense(ti.i, max(1, self.n_points + self.n_offsets)).place(self.points)
        fields_builder.dense(ti.i, len(self.sources) + 1).place(self.owed)
        fields_builder.place(self.book, self.changed)
        self.book_io = ScalarBlock(self.book)
        self._pts = pts.astype(np.float32)
        self.effect_fields = tuple(f.fields[n] for n in f.effect_fields())
        self.rho_new = float(eos.density_host(np.zeros(1))[0])
        if self.pointer:  # off until the window turns them on; rate in particles per simulated s
            self.emitter = {k: live.add(f"emitter.{k}", v) for k, v in
                            (("mode", 0.0), ("rate", EMITTER_RATE), ("x", 0.0), ("y", 0.0))}
            self.drain = {k: live.add(f"drain.{k}", v) for k, v in
                          (("mode", 0.0), ("radius", DRAIN_RADIUS_DX * c.dx), ("x", 0.0), ("y", 0.0))}

    def upload(self) -> None:
        """The sources' points and the pointer emitter's offsets onto the device (once the
        fields exist)."""
        if len(self._pts):
            self.points.from_numpy(self._pts)

    # ------------------------------------------------------------------ the step's exchange
    @ti.func
    def exchange(self, starting: ti.template()):
        """Drain, then emit (the module docstring); top-level loops of the step's kernel,
        which do nothing while `starting[None]` is 1 (the state at t = 0 brought in line)."""
        c, f = self.c, self.f
        for _ in range(1):
            self.changed[None] = 0
        if ti.static(len(self.sinks) > 0 or self.pointer):
            ti.loop_config(serialize=c.serial_light)
            for i in range(c.nf):
                if starting[None] == 0 and f.active(i) and self._drains(f.x[i]):
                    self.book[None].drained_mass += c.m
                    self.book[None].drained_energy += c.m * self._energy(f.x[i], f.v[i])
                    f.kind[i] = RESERVE
                    f.v[i] = ti.Vector.zero(ti.f32, c.dim)
                    f.a[i] = ti.Vector.zero(ti.f32, c.dim)
                    f.drho[i] = 0.0
                    self.changed[None] = 1
        if ti.static(len(self.sources) > 0 or self.pointer):
            for _ in range(1):  # serial: which slot goes to which point is fixed
                if starting[None] == 1:
                    continue
                dt = self.clock.state[None].dt
                slot = 0
                for s in ti.static(range(len(self.sources))):
                    rate, vel, t0, t1 = ti.static(self.sources[s])
                    first, count = ti.static(self.spans[s])
                    t = self.clock.state[None].t  # the step's end
                    on = t > t0
                    if ti.static(t1 < float("inf")):
                        on = on and t - dt < t1
                    if on:
                        self.owed[s] = ti.min(self.owed[s] + rate * dt, float(count))
                        q = first
                        while self.owed[s] >= 1.0 and q < first + count:
                            if self._free(self.points[q]):
                                slot = self._next_slot(slot)
                                if slot >= c.nf:
                                    break
                                self._activate(slot, self.points[q], ti.Vector(vel, dt=ti.f32))
                                self.owed[s] -= 1.0
                            q += 1
                if ti.static(self.pointer):
                    k = ti.static(len(self.sources))
                    if self.emitter["mode"][None] > 0.0:
                        n_off = ti.static(self.n_offsets)
                        self.owed[k] = ti.min(self.owed[k] + self.emitter["rate"][None] * dt, float(n_off))
                        centre = ti.Vector([self.emitter["x"][None], self.emitter["y"][None]])
                        for o in range(n_off):
                            if self.owed[k] >= 1.0 and slot < c.nf:
                                p = centre + c.dx * self.points[ti.static(self.n_points) + o]
                                if self._free(p):
                                    slot = self._next_slot(slot)
                                    if slot < c.nf:
                                        self._activate(slot, p, ti.Vector.zero(ti.f32, c.dim))
                                        self.owed[k] -= 1.0
                    else:
                        self.owed[k] = 0.0
        if ti.static(self.has_lists):
            for _ in range(1):
                if self.changed[None] == 1:
                    self.lists.stale[None] = 1

    @ti.func
    def _energy(self, x, v):
        """Mechanical energy per unit mass: |v|^2 / 2 - g . x."""
        e = 0.5 * v.dot(v)
        for d in ti.static(range(self.c.dim)):
            e -= self.c.g[d] * x[d]
        return e

    @ti.func
    def _drains(self, x):
        inside = False
        for k in ti.static(range(len(self.sinks))):
            lo, hi = ti.static(self.sinks[k])
            here = True
            for d in ti.static(range(self.c.dim)):
                if not (lo[d] <= x[d] <= hi[d]):
                    here = False
            if here:
                inside = True
        if ti.static(self.pointer):
            if self.drain["mode"][None] > 0.0:
                r = x - ti.Vector([self.drain["x"][None], self.drain["y"][None]])
                if r.dot(r) < self.drain["radius"][None] ** 2:
                    inside = True
        return inside

    @ti.func
    def _near_task(self, i, j, xij, r, ret: ti.template()):
        if self.f.active(j) and r < ti.static(FREE_SPACING * self.c.dx):
            ret[0] += 1

    @ti.func
    def _free(self, p):
        """No water within FREE_SPACING dx of point p, p in the domain and in no solid."""
        c = self.c
        ok = not self.walls.inside_solid(p)
        for d in ti.static(range(c.dim)):
            if not (c.domain_lo[d] <= p[d] <= c.domain_hi[d]):
                ok = False
        if ok:
            near = ti.Vector([0])
            self.grid.for_each_fluid_near(-1, p, self.f.x, c.radius, self._near_task, near)
            ok = near[0] == 0
        return ok

    @ti.func
    def _next_slot(self, start):
        """The first reserve slot at or after `start` (c.nf if none is left)."""
        i = start
        while i < self.c.nf and self.f.kind[i] != RESERVE:
            i += 1
        return i

    @ti.func
    def _activate(self, i, p, vel):
        """Reserve slot i becomes water at p with velocity vel, rest density, acceleration g."""
        c, f = self.c, self.f
        f.kind[i] = FLUID
        f.x[i] = p
        f.x0[i] = p
        f.v[i] = vel
        f.v_prev[i] = vel
        f.a[i] = ti.Vector(c.g, dt=ti.f32)
        f.drho[i] = 0.0
        f.rho[i] = self.rho_new
        f.rho_prev[i] = self.rho_new
        self.pressure.set(i, self.eos.pressure(self.rho_new))
        for q in ti.static(range(len(self.effect_fields))):
            self.effect_fields[q][i] *= 0.0
        self.book[None].emitted_mass += c.m
        self.book[None].emitted_energy += c.m * self._energy(p, vel)
        self.changed[None] = 1

    # ------------------------------------------------------------------ host side
    def diagnostics(self, active: float) -> dict:
        """The pour columns (tisph.scene.derived.POUR_COLUMNS) with `active` fluid particles."""
        b = self.book_io.read()
        out = {"fluid_count": int(active), "reserve": int(self.c.nf - active), "fluid_mass": self.c.m * active}
        out.update((k, float(b[k])) for k in BOOK)
        assert tuple(out) == POUR_COLUMNS
        return out

    def scalars(self) -> dict:
        """What a restart snapshot holds of the exchange: the book and what each source owes."""
        out = {f"pour.{k}": v for k, v in self.book_io.read().items()}
        out["pour.owed"] = self.owed.to_numpy()
        return out

    def restore(self, z) -> None:
        self.book_io.write({k: z[f"pour.{k}"] for k in BOOK})
        self.owed.from_numpy(np.asarray(z["pour.owed"], dtype=np.float32))

    def keys(self) -> list[str]:
        return [f"pour.{k}" for k in BOOK] + ["pour.owed"]
