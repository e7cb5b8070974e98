"""Diagnostics at output times: energies, extremes and the counts the guard rails check,
from one device-side reduction over the fluid (no per-step host copy)."""

import taichi as ti

from ..device import ScalarBlock

TOTALS = ("kinetic", "potential", "max_speed", "max_error", "error_sum", "max_compression",
          "nonfinite", "lost", "inside", "active")


@ti.data_oriented
class FluidSums:
    """Mass-weighted sums over the fluid, for the effects' diagnostics."""

    def __init__(self, c, f, fields_builder):
        self.c, self.f = c, f
        self.sum = ti.field(ti.f32)
        fields_builder.place(self.sum)

    @ti.kernel
    def _fluid_mass_sum(self, q: ti.template()):
        self.sum[None] = 0.0
        for i in range(self.c.nf):
            if self.f.active(i):
                self.sum[None] += self.c.m * q[i]

    def fluid_mass_sum(self, q) -> float:
        """sum_i m q_i over the fluid (e.g. internal energy from specific energy e)."""
        self._fluid_mass_sum(q)
        return float(self.sum[None])


@ti.data_oriented
class Diagnostics:
    """c: Constants; f: particle fields; clock: the device clock; walls (the inside-a-solid
    test and the guard's count), bodies, probes (the gauges' levels), effects (their
    columns); sides: ((name, body index), ...) of the bodies whose opening and the fluid on
    either side are reported (the scene's output.sides); pour: the reserve's book, or None."""

    def __init__(self, c, f, clock, walls, bodies, probes, effects, sides, fields_builder, pour=None):
        self.c, self.f, self.clock, self.pour = c, f, clock, pour
        self.walls, self.bodies, self.probes, self.effects = walls, bodies, probes, effects
        self.sides = tuple(sides)
        self.totals = ti.Struct.field({k: ti.f32 for k in TOTALS})
        self.side_counts = ti.field(ti.f32)  # fluid left, right of each side body (along x)
        fields_builder.place(self.totals)
        fields_builder.dense(ti.i, max(1, 2 * len(self.sides))).place(self.side_counts)
        self.totals_io = ScalarBlock(self.totals)
        self._zeros = {k: 0.0 for k in TOTALS}

    @ti.kernel
    def _reduce(self):
        c, f = self.c, self.f
        for i in range(c.nf):
            if not f.active(i):
                continue
            xi, vi = f.x[i], f.v[i]
            self.totals[None].active += 1.0
            v2 = vi.dot(vi)
            self.totals[None].kinetic += 0.5 * c.m * v2
            pe = 0.0
            for d in ti.static(range(c.dim)):
                pe -= c.g[d] * xi[d]
            self.totals[None].potential += c.m * pe
            ti.atomic_max(self.totals[None].max_speed, ti.sqrt(v2))
            err = ti.abs(f.rho[i] / c.rho0 - 1.0)
            ti.atomic_max(self.totals[None].max_error, err)
            ti.atomic_max(self.totals[None].max_compression, f.rho[i] / c.rho0 - 1.0)
            self.totals[None].error_sum += err
            finite = True
            for d in ti.static(range(c.dim)):
                if not (ti.abs(xi[d]) < 1e30 and ti.abs(vi[d]) < 1e30):
                    finite = False
            if not (ti.abs(f.rho[i]) < 1e30):
                finite = False
            if not finite:
                self.totals[None].nonfinite += 1.0
            lost = False
            for d in ti.static(range(c.dim)):
                # Beyond the face that gravity points away from (above the top) a centre is a
                # splash in the air that gravity brings back, not a lost particle: the
                # neighbour grid clamps it into its edge cells, where its pairs are still
                # found by their distance.
                if ti.static(c.g[d] >= 0.0):
                    if xi[d] > c.domain_hi[d]:
                        lost = True
                if ti.static(c.g[d] <= 0.0):
                    if xi[d] < c.domain_lo[d]:
                        lost = True
            if lost:
                self.totals[None].lost += 1.0
            if self.walls.inside_solid(xi):
                self.totals[None].inside += 1.0
            for k in ti.static(range(len(self.sides))):
                lo, hi = self.bodies.box(self.sides[k][1])
                if xi[0] < lo[0]:
                    self.side_counts[2 * k] += 1.0
                elif xi[0] > hi[0]:
                    self.side_counts[2 * k + 1] += 1.0

    def compute(self, t: float) -> dict:
        """Energies (J per unit depth in 2D), extremes and counts at the current time t."""
        c = self.c
        self.totals_io.write(self._zeros)
        self.side_counts.fill(0.0)
        self._reduce()
        d = {k: float(v) for k, v in self.totals_io.read().items()}
        out = {
            "t": t,
            "dt": float(self.clock.state.dt_next[None]),
            "kinetic_energy": d["kinetic"],
            "potential_energy": d["potential"],
            "mechanical_energy": d["kinetic"] + d["potential"],
            "max_speed": d["max_speed"],
            "max_density_error": d["max_error"],
            "mean_density_error": d["error_sum"] / max(1.0, d["active"]),
            "max_compression": d["max_compression"],
            "lost": int(d["lost"]),
            "inside_solid": int(d["inside"]),
            "nonfinite": int(d["nonfinite"]),
            "boundary_corrections": int(self.walls.corrections[None]),
        }
        if c.n_bodies:
            out["body_work"] = float(self.bodies.work.work[None])
        if self.sides:
            counts = self.side_counts.to_numpy()
            for k, (name, b) in enumerate(self.sides):
                out[f"{name}_opening"] = self.bodies.current(b)  # from its law or its hold
                out[f"{name}_left"], out[f"{name}_right"] = int(counts[2 * k]), int(counts[2 * k + 1])
        if self.pour is not None:
            out.update(self.pour.diagnostics(d["active"]))
        out.update(self.probes.levels())
        for e in self.effects:
            out.update(e.diagnostics(out))
        return out
