"""The WCSPH solver: particle state in Taichi fields and the step as Taichi kernels.

Particles are stored fluid first, then fixed-wall particles, then moving-body particles,
structure-of-arrays. One step (position Verlet / symplectic midpoint, as in
DualSPHysics' symplectic scheme; Leimkuhler & Reich 2004):

    x^{n+1/2} = x^n + dt/2 v^n,  v^{n+1/2} = v^n + dt/2 a^n,
    rho^{n+1/2} = rho^n + dt/2 drho^n                                         (predict)
    neighbour grid at x^{n+1/2}; density (summation forms); wall pressure (Adami 2012)
    a, drho at n+1/2 from the momentum eq. (13)/(14) and continuity eq. (10)  (forces)
    v^{n+1} = v^n + dt a^{n+1/2},  x^{n+1} = x^{n+1/2} + dt/2 v^{n+1},
    rho^{n+1} = rho^n + dt drho^{n+1/2}                                       (correct)

The time step is chosen on the device from the acoustic, force and viscous limits and
recorded; the host reads the recorded steps once per batch of steps, so nothing is
copied between host and device inside the step loop.
"""


import math

import numpy as np
import taichi as ti

from . import boundaries, effects as effects_mod, runtime
from .kernel import make_kernel
from .neighbours import NeighbourGrid

FLUID, WALL, BODY = 0, 1, 2
BATCH = 64  # steps launched between two reads of the recorded time steps
SERIAL_BELOW = 60_000  # on CPU, light per-particle loops run serially below this count
# (a parallel loop costs ~60 us of thread dispatch on a 2-core VM; see tisph bench)

# clock[] slots
T, DT, T_STOP, DT_NEXT, TAU = 0, 1, 2, 3, 4
# diagnostics slots
D_KE, D_PE, D_VMAX, D_ERRMAX, D_ERRSUM, D_LEFT, D_RIGHT, D_LOST, D_INSIDE, D_NONFINITE, D_COMP, D_N = range(12)


@ti.data_oriented
class Simulation:
    """A scene's particles and its specialised WCSPH step.

    >>> sim = Simulation(load_scene("gate")); sim.run(until=0.5); sim.state()["x"]

    `deterministic=True` makes runs bitwise repeatable on the CPU (a run continued from a
    snapshot equals the uninterrupted run); it is implied for CPU runs below SERIAL_BELOW
    particles, where the counting sort runs serially anyway.
    """

    def __init__(self, scene, arch: str | None = None, deterministic: bool = False):
        self.arch = runtime.ensure(arch or "cpu")
        self.scene = scene
        d = scene.derived
        self.dim = scene.dim
        self.dx = scene.dx
        self.h = d.h
        self.radius = d.radius
        self.m = d.mass
        self.rho0 = scene.physics.rho0
        self.c0 = d.c0
        self.B = d.B
        self.gamma = scene.physics.gamma
        self.density_form = scene.physics.density
        # Shepard (eq. 12) as a re-initialisation of the continuity density every
        # `shepard_every` steps (Colagrossi & Landrini 2003): on its own, eq. (12) with the
        # lagged rho_j returns rho0 for any particle arrangement (no pressure response).
        self.continuity = self.density_form in ("continuity", "shepard")
        self.shepard_every = scene.physics.shepard_every
        self._launches = 0
        self.momentum_form = scene.physics.momentum
        self.clip_tension = scene.physics.tension == "clip"
        self.cfl = scene.time.cfl
        self.fixed_dt = scene.time.dt
        self.has_fixed_dt = scene.time.dt is not None
        self.g = tuple(float(c) for c in scene.gravity)
        self.kernel = make_kernel(scene.physics.kernel, self.dim, self.h)

        init = self._initial_particles()
        self.nf = int(np.sum(init["kind"] == FLUID))
        self.nbody0 = self.nf + int(np.sum(init["kind"] == WALL))  # first body particle
        self.N = len(init["kind"])
        self.n_bodies = len(scene.bodies)
        self.laws = [boundaries.make_law(b.motion) for b in scene.bodies]
        self.body_axis = [("xyz").index(b.motion.axis) for b in scene.bodies]
        self.serial_light = runtime.is_cpu() and self.N < SERIAL_BELOW
        self._solid_boxes = self._fixed_solid_boxes()
        t = [w.layers * self.dx for w in scene.walls]
        self._tanks = [(tuple(w.min), tuple(w.max), tuple(c - tk for c in w.min),
                        tuple(c + tk for c in w.max), bool(w.open_top))
                       for w, tk in zip(scene.walls, t) if w.kind == "tank"]
        self._blocks = [(tuple(w.min), tuple(w.max)) for w in scene.walls if w.kind == "box"]
        self.domain_lo = list(d.domain.min)
        self.domain_hi = list(d.domain.max)
        self.gauges = list(scene.output.gauges)
        self.track_idx = [tid - 1 for tid in scene.output.track]

        fb = ti.FieldsBuilder()
        self._fb = fb
        self.particle_fields = []
        self._live = {}
        vec = lambda: ti.Vector.field(self.dim, ti.f32)  # noqa: E731
        self.x, self.v, self.a, self.x0, self.v_prev = vec(), vec(), vec(), vec(), vec()
        self.rho, self.p, self.drho, self.rho_prev, self.p_rho2 = (ti.field(ti.f32) for _ in range(5))
        self.kind, self.body_id = ti.field(ti.i32), ti.field(ti.i32)
        for f in (self.x, self.v, self.a, self.x0, self.v_prev, self.rho, self.p, self.drho, self.rho_prev, self.p_rho2,
                  self.kind, self.body_id):
            fb.dense(ti.i, self.N).place(f)
        self.clock = ti.field(ti.f32)
        self.maxes = ti.field(ti.f32)
        self.dt_hist = ti.field(ti.f32)
        self.batch_k = ti.field(ti.i32)
        self.guard = ti.field(ti.i32)
        self.body_state = ti.field(ti.f32)
        self.diag = ti.field(ti.f32)
        self.probe_x, self.probe_v = vec(), vec()
        fb.dense(ti.i, 5).place(self.clock)
        fb.dense(ti.i, 2).place(self.maxes)
        self.body_work = ti.field(ti.f32)
        fb.dense(ti.i, 2).place(self.body_work)  # [power this step, work since t = 0]
        fb.dense(ti.i, BATCH).place(self.dt_hist)
        fb.place(self.batch_k)
        fb.dense(ti.i, 1).place(self.guard)
        fb.dense(ti.ij, (max(1, self.n_bodies), 3)).place(self.body_state)
        fb.dense(ti.i, D_N + max(1, len(self.gauges))).place(self.diag)
        fb.dense(ti.i, max(1, len(self.track_idx))).place(self.probe_x, self.probe_v)
        # Bitwise-repeatable runs need the within-cell order of the counting sort fixed:
        # a serial count does that (it is serial anyway for small CPU runs).
        self.deterministic = bool(deterministic) or self.serial_light
        self.grid = NeighbourGrid(fb, self.N, self.dim, self.domain_lo, self.domain_hi, self.radius,
                                  self.serial_light, serial_count=self.deterministic)
        self.particle_fields += [self.x, self.v, self.a, self.x0, self.v_prev, self.rho, self.p, self.drho,
                                 self.rho_prev, self.kind, self.body_id]
        self._core_fields = list(self.particle_fields)
        self.live = ti.field(ti.f32)
        fb.dense(ti.i, 1).place(self.live)
        self._live["body.speed"] = (self.live, 0)
        self._build_effects()
        self._tree = fb.finalize()
        self._fb = None
        self.live[0] = 1.0
        for f, value in getattr(self, "_pending_live", []):
            f[None] = value
        for e in self.effects:
            if hasattr(e, "initialise"):
                e.initialise(self)

        self.x.from_numpy(init["x"].astype(np.float32))
        self.x0.from_numpy(init["x"].astype(np.float32))
        self.v.from_numpy(init["v"].astype(np.float32))
        self.rho.from_numpy(init["rho"].astype(np.float32))
        self.p.from_numpy(init["p"].astype(np.float32))
        self.kind.from_numpy(init["kind"].astype(np.int32))
        self.body_id.from_numpy(init["body"].astype(np.int32))
        self.ids = init["id"]
        self.t = 0.0
        self.steps = 0
        self.clock[T] = 0.0
        self.clock[DT_NEXT] = float(self.fixed_dt or d.dt)
        self._start()

    # ------------------------------------------------------------------ set-up (host)
    def _build_effects(self):
        """Instantiate the scene's effects and sort their hooks (see tisph.effects)."""
        self.effects = effects_mod.build(self.scene, self)
        has = lambda hook: tuple(e for e in self.effects if hasattr(e, hook))  # noqa: E731
        self.fx_pair_acc = has("pair_acc")
        self.fx_pair_drho = has("pair_drho")
        self.fx_pair_extra = has("pair_extra")
        self.fx_body_acc = has("body_acc")
        self.fx_post_correct = has("post_correct")
        self.fx_drift = has("drift_velocity")
        self.fx_absorb = has("absorb")
        offset = self.dim + 1
        for e in self.fx_pair_extra:
            e.extra_offset = offset
            offset += e.n_extra
        self.work_slot = offset  # power of the moving bodies on fluid particle i
        self.force_slots = offset + (1 if self.n_bodies > 0 else 0)
        self.nu = sum(e.viscosity(self) for e in has("viscosity"))

    def add_particle_field(self, dtype=ti.f32, n: int | None = None):
        """Allocate a per-particle field for an effect (only while the simulation is built)."""
        if self._fb is None:
            raise RuntimeError("particle fields can only be added while the Simulation is built")
        f = ti.field(dtype) if n is None else ti.Vector.field(n, dtype)
        self._fb.dense(ti.i, self.N).place(f)
        self.particle_fields.append(f)
        return f

    def add_scalar_field(self, dtype=ti.f32):
        """Allocate a single value for an effect (e.g. a reduction), freed with the simulation."""
        if self._fb is None:
            raise RuntimeError("fields can only be added while the Simulation is built")
        f = ti.field(dtype)
        self._fb.place(f)
        return f

    def add_live_parameter(self, name: str, value: float):
        """A scalar that kernels read from a field, so it can change between steps
        without recompiling (the live window's panel). Returns (field, index)."""
        if self._fb is None:
            raise RuntimeError("live parameters can only be added while the Simulation is built")
        f = ti.field(ti.f32)
        self._fb.place(f)
        self._live[name] = (f, None)
        self._pending_live = getattr(self, "_pending_live", []) + [(f, value)]
        return f

    def set_live(self, name: str, value: float) -> None:
        """Change a live parameter, e.g. 'body.speed' (time factor of the motion laws) or
        'artificial_viscosity.alpha'."""
        if name not in self._live:
            raise KeyError(f"no live parameter {name!r} (have: {', '.join(sorted(self._live))})")
        f, idx = self._live[name]
        if idx is None:
            f[None] = float(value)
        else:
            f[idx] = float(value)

    def get_live(self, name: str) -> float:
        f, idx = self._live[name]
        return float(f[None] if idx is None else f[idx])

    def live_parameters(self) -> list[str]:
        return sorted(self._live)

    def _initial_particles(self) -> dict:
        s, dx, dim = self.scene, self.scene.dx, self.scene.dim
        xs, vs, kinds, bodies, rhos, ps = [], [], [], [], [], []
        g = np.array(self.g)
        for f in s.fluids:
            pts = boundaries.lattice(f.min, f.max, dx)
            xs.append(pts)
            vs.append(np.tile(np.array(f.velocity), (len(pts), 1)))
            if f.pressure == "hydrostatic" and np.any(g != 0):
                # p = rho0 g . (x - x_s), x_s on the block face that gravity points away from.
                surface = np.where(g < 0, np.array(f.max), np.array(f.min))
                p = self.rho0 * ((pts - surface) @ g)
            else:
                p = np.zeros(len(pts))
            p = np.maximum(p, 0.0)
            ps.append(p)
            rhos.append(self.rho0 * (p / self.B + 1.0) ** (1.0 / self.gamma))
            kinds.append(np.full(len(pts), FLUID))
            bodies.append(np.full(len(pts), -1))
        from .scene import wall_solid_boxes

        for w in s.walls:
            pts = boundaries.solid_particles(wall_solid_boxes(s, w), dx)
            xs.append(pts)
            kinds.append(np.full(len(pts), WALL))
            bodies.append(np.full(len(pts), -1))
        for k, b in enumerate(s.bodies):
            pts = boundaries.lattice(b.min, b.max, dx)
            xs.append(pts)
            kinds.append(np.full(len(pts), BODY))
            bodies.append(np.full(len(pts), k))
        x = np.concatenate(xs).reshape(-1, dim)
        n, nf = len(x), sum(len(p) for p in ps)
        v = np.zeros((n, dim))
        v[:nf] = np.concatenate(vs).reshape(-1, dim)
        rho = np.full(n, self.rho0)
        rho[:nf] = np.concatenate(rhos)
        p = np.zeros(n)
        p[:nf] = np.concatenate(ps)
        return dict(x=x, v=v, rho=rho, p=p, kind=np.concatenate(kinds), body=np.concatenate(bodies),
                    id=np.arange(1, n + 1))

    def _fixed_solid_boxes(self):
        from .scene import wall_solid_boxes

        boxes = []
        for w in self.scene.walls:
            boxes += [(tuple(lo), tuple(hi)) for lo, hi in wall_solid_boxes(self.scene, w)]
        return boxes

    def _start(self):
        """Bring the state at t = 0 in line: bodies placed, wall pressure, first forces."""
        self._end_step_bodies()
        self._refresh_p_rho2()
        self.grid.build(self.x)
        if self.density_form == "summation":
            self._compute_density()
        self._compute_wall_pressure()
        self._compute_forces()
        self._reset_maxes()

    # ------------------------------------------------------------------ physics (device)
    @ti.func
    def eos(self, rho):
        """Tait/Cole EOS p = B ((rho/rho0)^gamma - 1), B = c0^2 rho0 / gamma (Monaghan 1994);
        with physics.tension = "clip", p >= 0 (free-surface water bears no tension)."""
        p = self.B * (ti.pow(rho / self.rho0, self.gamma) - 1.0)
        if ti.static(self.clip_tension):
            p = ti.max(p, 0.0)
        return p

    @ti.func
    def eos_inverse(self, p):
        return self.rho0 * ti.pow(ti.max(p / self.B + 1.0, 1e-6), 1.0 / self.gamma)

    @ti.func
    def _eval_bodies(self, tau):
        """Body states at law time tau; the laws run at `live[0]` times real speed."""
        speed = self.live[0]
        for b in ti.static(range(self.n_bodies)):
            pos, vel, acc = self.laws[b].ti_evaluate(tau)
            self.body_state[b, 0] = pos
            self.body_state[b, 1] = vel * speed
            self.body_state[b, 2] = acc * speed * speed

    @ti.func
    def _place_body_particle(self, i):
        b = self.body_id[i]
        for k in ti.static(range(self.n_bodies)):
            if b == k:
                e = ti.Vector.unit(self.dim, self.body_axis[k], ti.f32)
                self.x[i] = self.x0[i] + self.body_state[k, 0] * e
                self.v[i] = self.body_state[k, 1] * e

    @ti.func
    def _drift_velocity(self, i):
        """Velocity that moves particle i: v plus the corrections of drift effects (XSPH)."""
        u = self.v[i]
        for e in ti.static(self.fx_drift):
            u += e.drift_velocity(self, i)
        return u

    @ti.func
    def _body_acc_vec(self, i):
        out = ti.Vector.zero(ti.f32, self.dim)
        b = self.body_id[i]
        for k in ti.static(range(self.n_bodies)):
            if b == k:
                out = self.body_state[k, 2] * ti.Vector.unit(self.dim, self.body_axis[k], ti.f32)
        return out

    @ti.kernel
    def _predict(self):
        """Choose dt (clipped to land on t_stop); fluid to the half step; bodies to t + dt/2."""
        for _ in range(1):
            t = self.clock[T]
            dt = self.clock[DT_NEXT]
            remaining = self.clock[T_STOP] - t
            if remaining <= 1e-3 * dt:
                dt = 0.0
            elif remaining < dt:
                dt = remaining
            elif remaining < 2.0 * dt:
                dt = 0.5 * remaining
            self.clock[DT] = dt
            k = self.batch_k[None]
            self.dt_hist[k] = dt
            self.batch_k[None] = k + 1
            self._eval_bodies(self.clock[TAU] + 0.5 * dt * self.live[0])
        ti.loop_config(serialize=self.serial_light)
        for i in range(self.nf):
            dt = self.clock[DT]
            self.x[i] += 0.5 * dt * self._drift_velocity(i)
            self.v_prev[i] = self.v[i]
            self.v[i] += 0.5 * dt * self.a[i]
            if ti.static(self.continuity):
                self.rho_prev[i] = self.rho[i]
                self.rho[i] += 0.5 * dt * self.drho[i]
                self._set_pressure(i, self.eos(self.rho[i]))
        if ti.static(self.n_bodies > 0):  # a scene without bodies compiles no body loop
            ti.loop_config(serialize=self.serial_light)
            for i in range(self.nbody0, self.N):
                self._place_body_particle(i)

    @ti.func
    def _density_task(self, i, j, xij, r, ret: ti.template()):
        w = self.kernel.W(r)
        ret[0] += self.m * w
        ret[1] += self.m / self.rho[j] * w

    @ti.kernel
    def _compute_density(self):
        """Density by summation, eq. (11), or normalised (Shepard) summation, eq. (12)
        (the latter as the periodic filter of the continuity density).

        Plain summation underestimates density at a free surface (missing neighbours);
        its pressure is clipped at zero there (Becker & Teschner 2007), Shepard needs no clip.
        """
        for i in range(self.nf):
            acc = ti.Vector([0.0, 0.0])
            self.grid.for_each_neighbour(i, self.x, self.radius, self._density_task, acc)
            if ti.static(self.density_form == "summation"):
                self.rho_prev[i] = acc[0]
            else:
                self.rho_prev[i] = acc[0] / acc[1]
        ti.loop_config(serialize=self.serial_light)
        for i in range(self.nf):
            self.rho[i] = self.rho_prev[i]
            p = self.eos(self.rho[i])
            if ti.static(self.density_form == "summation"):
                p = ti.max(p, 0.0)
            self._set_pressure(i, p)

    @ti.func
    def _wall_task(self, i, j, xij, r, ret: ti.template()):
        if j < self.nf:  # fluid (stored first; an index test, no load)
            w = self.kernel.W(r)
            ret[0] += self.p[j] * w
            ret[1] += w
            for d in ti.static(range(self.dim)):
                ret[2 + d] += self.rho[j] * xij[d] * w

    @ti.kernel
    def _compute_wall_pressure(self):
        """Generalised wall condition, Adami, Hu & Adams 2012, JCP 231, eq. (27):

        p_w = (sum_f p_f W_wf + (g - a_w) . sum_f rho_f r_wf W_wf) / sum_f W_wf,
        rho_w from the inverse EOS; a_w is the wall's prescribed acceleration. Clipped at
        p_w >= 0 so that walls never pull fluid.
        """
        for i in range(self.nf, self.N):
            acc = ti.Vector.zero(ti.f32, self.dim + 2)
            self.grid.for_each_neighbour(i, self.x, self.radius, self._wall_task, acc)
            pw = 0.0
            if acc[1] > 0.0:
                ga = ti.Vector(self.g, dt=ti.f32) - self._body_acc_vec(i)
                s = 0.0
                for d in ti.static(range(self.dim)):
                    s += ga[d] * acc[2 + d]
                pw = ti.max((acc[0] + s) / acc[1], 0.0)
            self.rho[i] = self.eos_inverse(pw)
            self._set_pressure(i, pw)

    @ti.func
    def pressure_coef(self, i, j, form: ti.template()):
        """C_ij of the momentum eq. (14) p_i/rho_i^2 + p_j/rho_j^2 (form rho_squared) or
        (13) (p_i + p_j)/(rho_i rho_j) (rho_product); sigma = -p I. Walls take part with
        their Adami pressure unchanged (no tension clip: a one-sided wall force was measured
        to create up to 15% mechanical energy in a stiff-EOS impact)."""
        coef = 0.0
        if ti.static(form == "rho_squared"):
            coef = self.p_rho2[i] + self.p_rho2[j]
        else:
            coef = (self.p[i] + self.p[j]) / (self.rho[i] * self.rho[j])
        return coef

    @ti.func
    def _set_pressure(self, i, p):
        """p_i, and p_i / rho_i^2 that the momentum eq. (14) reads for every pair."""
        self.p[i] = p
        self.p_rho2[i] = p / (self.rho[i] * self.rho[i])

    @ti.kernel
    def _refresh_p_rho2(self):
        for i in range(self.N):
            self.p_rho2[i] = self.p[i] / (self.rho[i] * self.rho[i])

    @ti.func
    def _force_task(self, i, j, xij, r, ret: ti.template()):
        if j != i:
            gw = self.kernel.grad_W(xij, r)
            acc = -self.m * self.pressure_coef(i, j, self.momentum_form) * gw
            for e in ti.static(self.fx_pair_acc):
                acc += e.pair_acc(self, i, j, xij, r, gw)
            for d in ti.static(range(self.dim)):
                ret[d] += acc[d]
            if ti.static(self.continuity):
                # eq. (10): d rho_i/dt = sum_j m_j v_ij . grad_i W_ij
                ret[self.dim] += self.m * (self.v[i] - self.v[j]).dot(gw)
            for e in ti.static(self.fx_pair_drho):
                ret[self.dim] += e.pair_drho(self, i, j, xij, r, gw)
            for e in ti.static(self.fx_pair_extra):
                ex = e.pair_extra(self, i, j, xij, r, gw)
                for q in ti.static(range(e.n_extra)):
                    ret[e.extra_offset + q] += ex[q]
            if ti.static(self.n_bodies > 0):
                if j >= self.nbody0:  # a moving-body particle (stored last)
                    ret[self.work_slot] += acc.dot(self.v[j])

    @ti.kernel
    def _compute_forces(self):
        """Acceleration (momentum eq. 13/14 + enabled effects) and continuity rate (10)."""
        for i in range(self.nf):
            acc = ti.Vector.zero(ti.f32, self.force_slots)
            self.grid.for_each_neighbour(i, self.x, self.radius, self._force_task, acc)
            a = ti.Vector.zero(ti.f32, self.dim)
            for d in ti.static(range(self.dim)):
                a[d] = acc[d]
            for e in ti.static(self.fx_body_acc):
                a += e.body_acc(self, i)
            for e in ti.static(self.fx_pair_extra):
                ex = ti.Vector.zero(ti.f32, e.n_extra)
                for q in ti.static(range(e.n_extra)):
                    ex[q] = acc[e.extra_offset + q]
                e.finish_extra(self, i, ex)
            self.a[i] = a
            self.drho[i] = acc[self.dim]
            ti.atomic_max(self.maxes[0], self.v[i].norm())
            ti.atomic_max(self.maxes[1], a.norm())
            if ti.static(self.n_bodies > 0):
                self.body_work[0] += self.m * acc[self.work_slot]

    @ti.func
    def _next_dt(self):
        """dt = cfl * min(h/(c0 + |v|max), sqrt(h/|a|max), h^2/(2 nu)) (Monaghan 1992; Morris 1997)."""
        dt = 0.0
        if ti.static(self.has_fixed_dt):
            dt = self.fixed_dt
        else:
            dt = self.cfl * self.h / (self.c0 + self.maxes[0])
            if self.maxes[1] > 0.0:
                dt = ti.min(dt, self.cfl * ti.sqrt(self.h / self.maxes[1]))
            if ti.static(self.nu > 0.0):
                dt = ti.min(dt, 0.5 * self.cfl * self.h * self.h / self.nu)
        return dt

    @ti.kernel
    def _correct(self):
        """Kick and second half drift of fluid; t += dt; next dt; bodies to t + dt."""
        for _ in range(1):
            self.clock[T] += self.clock[DT]
            self.clock[TAU] += self.clock[DT] * self.live[0]
            self.body_work[1] += self.clock[DT] * self.body_work[0]
            self.body_work[0] = 0.0
            self.clock[DT_NEXT] = self._next_dt()
            self.maxes[0] = 0.0
            self.maxes[1] = 0.0
            self._eval_bodies(self.clock[TAU])
        ti.loop_config(serialize=self.serial_light)
        for i in range(self.nf):
            dt = self.clock[DT]
            self.v[i] = self.v_prev[i] + dt * self.a[i]
            self.x[i] += 0.5 * dt * self._drift_velocity(i)
            if ti.static(self.continuity):
                self.rho[i] = self.rho_prev[i] + dt * self.drho[i]
                self._set_pressure(i, self.eos(self.rho[i]))
            for e in ti.static(self.fx_post_correct):
                e.post_correct(self, i, dt)
            for _pass in ti.static(range(2)):
                self._keep_out_of_solids(i)
        if ti.static(self.n_bodies > 0):  # a scene without bodies compiles no body loop
            ti.loop_config(serialize=self.serial_light)
            for i in range(self.nbody0, self.N):
                self._place_body_particle(i)

    @ti.func
    def _push_out_of_box(self, i, lo, hi, vel_wall):
        """If particle i's centre is inside the box [lo, hi], move it to the nearest face and
        remove the velocity component into that face (relative to the wall); count it."""
        xi = self.x[i]
        inside = True
        for d in ti.static(range(self.dim)):
            if not (lo[d] < xi[d] and xi[d] < hi[d]):
                inside = False
        if inside:
            best = 1e30
            axis = 0
            sign = 1.0
            for d in ti.static(range(self.dim)):
                if xi[d] - lo[d] < best:
                    best = xi[d] - lo[d]
                    axis = d
                    sign = -1.0
                if hi[d] - xi[d] < best:
                    best = hi[d] - xi[d]
                    axis = d
                    sign = 1.0
            n = ti.Vector.zero(ti.f32, self.dim)
            for d in ti.static(range(self.dim)):
                if d == axis:
                    n[d] = sign
                    self.x[i][d] = (hi[d] if sign > 0 else lo[d]) + sign * 1e-4 * self.dx
            vn = (self.v[i] - vel_wall).dot(n)
            if vn < 0.0:
                self.v[i] -= vn * n
                self._absorb(i, 0.5 * vn * vn)
            ti.atomic_add(self.guard[0], 1)

    @ti.func
    def _absorb(self, i, q):
        """The guard's inelastic stop releases q (J/kg): effects with an `absorb` hook
        (the energy equation) take it as heat."""
        for e in ti.static(self.fx_absorb):
            e.absorb(self, i, q)

    @ti.func
    def _keep_in_tank(self, i, lo, hi, outer_lo, outer_hi, open_top: ti.template()):
        """A centre inside a tank's walls goes back into the tank's interior [lo, hi]
        (coordinates clamped; the velocity into the wall removed); counted."""
        xi = self.x[i]
        in_outer = True
        in_inner = True
        for d in ti.static(range(self.dim)):
            top = ti.static(open_top and d == self.dim - 1)
            if not (outer_lo[d] < xi[d] and (top or xi[d] < outer_hi[d])):
                in_outer = False
            if not (lo[d] <= xi[d] and (top or xi[d] <= hi[d])):
                in_inner = False
        if in_outer and not in_inner:
            eps = 1e-4 * self.dx
            v_before = self.v[i]
            for d in ti.static(range(self.dim)):
                if xi[d] < lo[d]:
                    self.x[i][d] = lo[d] + eps
                    self.v[i][d] = ti.max(self.v[i][d], 0.0)
                if ti.static(not (open_top and d == self.dim - 1)):
                    if xi[d] > hi[d]:
                        self.x[i][d] = hi[d] - eps
                        self.v[i][d] = ti.min(self.v[i][d], 0.0)
            self._absorb(i, 0.5 * (v_before.dot(v_before) - self.v[i].dot(self.v[i])))
            ti.atomic_add(self.guard[0], 1)

    @ti.func
    def _keep_out_of_solids(self, i):
        """Last-resort non-penetration guard (the Adami pressure keeps fluid out; in violent
        impacts a centre can still cross a wall surface by a fraction of dx). Counted in the
        `boundary_corrections` output so that its use is visible."""
        for k in ti.static(range(len(self._tanks))):
            lo, hi, olo, ohi, open_top = self._tanks[k]
            self._keep_in_tank(i, ti.Vector(lo, dt=ti.f32), ti.Vector(hi, dt=ti.f32), ti.Vector(olo, dt=ti.f32),
                               ti.Vector(ohi, dt=ti.f32), open_top)
        for k in ti.static(range(len(self._blocks))):
            lo, hi = self._blocks[k]
            self._push_out_of_box(i, ti.Vector(lo, dt=ti.f32), ti.Vector(hi, dt=ti.f32),
                                  ti.Vector.zero(ti.f32, self.dim))
        for b in ti.static(range(self.n_bodies)):
            e = ti.Vector.unit(self.dim, self.body_axis[b], ti.f32)
            lo = ti.Vector(self.scene.bodies[b].min, dt=ti.f32) + self.body_state[b, 0] * e
            hi = ti.Vector(self.scene.bodies[b].max, dt=ti.f32) + self.body_state[b, 0] * e
            self._push_out_of_box(i, lo, hi, self.body_state[b, 1] * e)

    @ti.kernel
    def _end_step_bodies(self):
        for _ in range(1):
            self._eval_bodies(self.clock[TAU])
        if ti.static(self.n_bodies > 0):
            for i in range(self.nbody0, self.N):
                self._place_body_particle(i)

    @ti.kernel
    def _reset_maxes(self):
        for _ in range(1):
            self.clock[DT_NEXT] = self._next_dt()
            self.maxes[0] = 0.0
            self.maxes[1] = 0.0

    def _step(self):
        self._predict()
        self.grid.build(self.x)
        if self.density_form == "summation":
            self._compute_density()
        self._compute_wall_pressure()
        self._compute_forces()
        self._correct()
        self._launches += 1
        if self.density_form == "shepard" and self._launches % self.shepard_every == 0:
            # Filter rho^{n+1}; the grid of the half step serves (particles moved by
            # dt/2 v, far less than a cell).
            self._compute_density()

    # ------------------------------------------------------------------ driving (host)
    def warmup(self):
        """Compile every kernel of the step and of the outputs without changing the state:
        a step clipped to t_stop = t has dt = 0; the step's stored rates are put back."""
        keep = self._step_state()
        self.clock[T_STOP] = float(self.clock[T])
        self.batch_k[None] = 0
        self._step()
        self.diagnostics()
        self.probes()
        self._restore_step_state(keep)
        ti.sync()

    def _step_state(self) -> dict:
        return {"a": self.a.to_numpy(), "drho": self.drho.to_numpy(), "clock": self.clock.to_numpy(),
                "body_work": self.body_work.to_numpy()}

    def _restore_step_state(self, st: dict) -> None:
        self.a.from_numpy(st["a"])
        self.drho.from_numpy(st["drho"])
        self.clock.from_numpy(st["clock"])
        self.body_work.from_numpy(st["body_work"])

    # ------------------------------------------------------------------ snapshots and restart
    def snapshot_arrays(self) -> dict:
        """Everything needed to continue the run exactly: `state()` plus the stored rates,
        the device clock, the guard counter and the effects' particle fields."""
        out = self.state()
        out.update(self._step_state())
        out["t_host"] = np.float64(self.t)
        out["steps"] = np.int64(self.steps)
        out["launches"] = np.int64(self._launches)
        out["guard"] = self.guard.to_numpy()
        for k, f in enumerate(self.particle_fields[len(self._core_fields):]):
            out[f"effect_{k}"] = f.to_numpy()
        return out

    def restore(self, z) -> None:
        """Continue from a snapshot written by `snapshot_arrays` (an npz mapping)."""
        kind = self.kind.to_numpy()
        if "clock" not in z:
            raise ValueError("not a restart snapshot (no 'clock' array): written by an older tisph?")
        if len(z["kind"]) != self.N or not np.array_equal(z["kind"], kind):
            raise ValueError(f"snapshot has {len(z['kind'])} particles of other kinds than the scene's {self.N}")
        self.x.from_numpy(z["x"])
        self.v.from_numpy(z["v"])
        self.rho.from_numpy(z["rho"])
        self.p.from_numpy(z["p"])
        self._refresh_p_rho2()
        self._restore_step_state(z)
        self.guard.from_numpy(z["guard"])
        for k, f in enumerate(self.particle_fields[len(self._core_fields):]):
            f.from_numpy(z[f"effect_{k}"])
        self.t = float(z["t_host"])
        self.steps = int(z["steps"])
        self._launches = int(z["launches"])

    def advance_to(self, t_stop: float) -> int:
        """Advance to exactly t_stop (the last steps are clipped); return the steps taken."""
        taken = 0
        self.clock[T_STOP] = float(t_stop)
        clock = self.clock.to_numpy()
        # The device keeps its own float32 clock between output times (the host never
        # rewrites it mid-interval), so a run continued from a snapshot repeats exactly.
        # Done is decided as on the device: t_stop - t <= 1e-3 dt.
        # The test is the device's own, in float32 on the float32 clock and t_stop; a batch
        # that recorded a zero step also means the device has arrived.
        while clock[T_STOP] - clock[T] > np.float32(1e-3) * clock[DT_NEXT]:
            dt_est = max(float(clock[DT_NEXT]), 1e-12)
            n = int(min(BATCH, max(1, math.ceil(float(clock[T_STOP] - clock[T]) / dt_est))))
            self.batch_k[None] = 0
            for _ in range(n):
                self._step()
            dts = self.dt_hist.to_numpy()[:n]
            taken += int(np.count_nonzero(dts > 0.0))
            self.t += float(dts.astype(np.float64).sum())
            clock = self.clock.to_numpy()
            if np.any(dts <= 0.0):
                break
        self.t = float(t_stop)
        self.clock[T] = float(t_stop)
        self.steps += taken
        return taken

    def run(self, until: float | None = None, every: float | None = None, on_output=None, should_stop=None):
        """Advance to `until` (default: the scene's end time), stopping every `every` seconds
        (default: the scene's output interval) and at `until` to call on_output(self), also
        once before the first step; stop early when should_stop(self) is true."""
        until = self.scene.end_time if until is None else float(until)
        every = self.scene.output.interval if every is None else float(every)
        if on_output is not None and self.steps == 0:
            on_output(self)
            if should_stop is not None and should_stop(self):
                return self
        callback = on_output if on_output is not None else (lambda sim: None)
        return run_events(self, until, [Periodic(every, callback, end=until, start=self.t, after_start=True)],
                          should_stop=should_stop)

    # ------------------------------------------------------------------ diagnostics
    @ti.kernel
    def _diagnose(self):
        for k in range(D_N + ti.static(max(1, len(self.gauges)))):
            self.diag[k] = 0.0
        for _ in range(1):
            self.diag[D_ERRMAX] = 0.0
            for k in ti.static(range(len(self.gauges))):
                self.diag[D_N + k] = -1e30
        for i in range(self.nf):
            xi, vi = self.x[i], self.v[i]
            v2 = vi.dot(vi)
            self.diag[D_KE] += 0.5 * self.m * v2
            pe = 0.0
            for d in ti.static(range(self.dim)):
                pe -= self.g[d] * xi[d]
            self.diag[D_PE] += self.m * pe
            ti.atomic_max(self.diag[D_VMAX], ti.sqrt(v2))
            err = ti.abs(self.rho[i] / self.rho0 - 1.0)
            ti.atomic_max(self.diag[D_ERRMAX], err)
            ti.atomic_max(self.diag[D_COMP], self.rho[i] / self.rho0 - 1.0)
            self.diag[D_ERRSUM] += err
            finite = True
            for d in ti.static(range(self.dim)):
                if not (ti.abs(xi[d]) < 1e30 and ti.abs(vi[d]) < 1e30):
                    finite = False
            if not (ti.abs(self.rho[i]) < 1e30):
                finite = False
            if not finite:
                self.diag[D_NONFINITE] += 1.0
            lost = False
            for d in ti.static(range(self.dim)):
                if xi[d] < self.domain_lo[d] or xi[d] > self.domain_hi[d]:
                    lost = True
            if lost:
                self.diag[D_LOST] += 1.0
            if self._inside_solid(xi):
                self.diag[D_INSIDE] += 1.0
            if ti.static(self.n_bodies > 0):
                lo = self.scene.bodies[0].min[0]
                hi = self.scene.bodies[0].max[0]
                if ti.static(self.body_axis[0] == 0):
                    lo += self.body_state[0, 0]
                    hi += self.body_state[0, 0]
                if xi[0] < lo:
                    self.diag[D_LEFT] += 1.0
                elif xi[0] > hi:
                    self.diag[D_RIGHT] += 1.0
            for k in ti.static(range(len(self.gauges))):
                dist2 = 0.0
                for d in ti.static(range(self.dim - 1)):
                    dist2 += (xi[d] - self.gauges[k][d]) ** 2
                if dist2 < self.h * self.h:
                    ti.atomic_max(self.diag[D_N + k], xi[self.dim - 1])

    @ti.func
    def _inside_solid(self, xi):
        """Centre strictly inside a wall slab or a body's block at its current position."""
        inside = False
        for k in ti.static(range(len(self._solid_boxes))):
            lo, hi = self._solid_boxes[k]
            ok = True
            for d in ti.static(range(self.dim)):
                if not (lo[d] < xi[d] and xi[d] < hi[d]):
                    ok = False
            if ok:
                inside = True
        for b in ti.static(range(self.n_bodies)):
            ok = True
            for d in ti.static(range(self.dim)):
                shift = 0.0
                if ti.static(d == self.body_axis[b]):
                    shift = self.body_state[b, 0]
                if not (self.scene.bodies[b].min[d] + shift < xi[d] and xi[d] < self.scene.bodies[b].max[d] + shift):
                    ok = False
            if ok:
                inside = True
        return inside

    def diagnostics(self) -> dict:
        """Energies (J per unit depth in 2D), extremes and counts at the current time."""
        self._diagnose()
        d = self.diag.to_numpy().astype(float)
        out = {
            "t": self.t,
            "dt": float(self.clock[DT_NEXT]),
            "kinetic_energy": d[D_KE],
            "potential_energy": d[D_PE],
            "mechanical_energy": d[D_KE] + d[D_PE],
            "max_speed": d[D_VMAX],
            "max_density_error": d[D_ERRMAX],
            "mean_density_error": d[D_ERRSUM] / max(1, self.nf),
            "max_compression": d[D_COMP],
            "lost": int(d[D_LOST]),
            "inside_solid": int(d[D_INSIDE]),
            "nonfinite": int(d[D_NONFINITE]),
            "boundary_corrections": int(self.guard[0]),
        }
        if self.n_bodies:
            out["body_work"] = float(self.body_work[1])
            out["gate_opening"] = float(self.laws[0].evaluate(float(self.clock[TAU]))[0])
            out["n_left"] = int(d[D_LEFT])
            out["n_right"] = int(d[D_RIGHT])
        for k in range(len(self.gauges)):
            y = d[D_N + k]
            out[f"level_{k}"] = float(y + 0.5 * self.dx) if y > -1e29 else 0.0
        for e in self.effects:
            if hasattr(e, "diagnostics"):
                out.update(e.diagnostics(self, out))
        return out

    @ti.kernel
    def _gather_probes(self):
        for k in ti.static(range(len(self.track_idx))):
            self.probe_x[k] = self.x[self.track_idx[k]]
            self.probe_v[k] = self.v[self.track_idx[k]]

    def probes(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of the tracked particles, (n_track, dim) each."""
        if not self.track_idx:
            return np.zeros((0, self.dim)), np.zeros((0, self.dim))
        self._gather_probes()
        n = len(self.track_idx)
        return self.probe_x.to_numpy()[:n], self.probe_v.to_numpy()[:n]

    def state(self) -> dict:
        """All particles as numpy arrays: t, id, kind (0 fluid, 1 wall, 2 body), x, v, rho, p, m."""
        kind = self.kind.to_numpy()
        return {
            "t": np.float64(self.t),
            "id": self.ids.copy(),
            "kind": kind,
            "x": self.x.to_numpy(),
            "v": self.v.to_numpy(),
            "rho": self.rho.to_numpy(),
            "p": self.p.to_numpy(),
            "m": np.where(kind == FLUID, self.m, 0.0).astype(np.float32),
        }

    def initial_positions(self) -> np.ndarray:
        return self.x0.to_numpy()

    def close(self):
        """Free this simulation's fields (the Taichi runtime stays for the next one)."""
        if getattr(self, "_tree", None) is not None:
            self._tree.destroy()
            self._tree = None


# ---------------------------------------------------------------------- scheduling (host)
class Periodic:
    """Event times 0, every, 2 every, ... (the k-th computed as k * every: no drift), and
    `end` itself when given and not on that grid (as Simulation.run's last output)."""

    def __init__(self, every: float, callback, end: float | None = None, start: float = 0.0,
                 after_start: bool = False):
        self.every = float(every)
        self.callback = callback
        self.end = end
        # The first event at `start` itself (a resumed run writes its first row there), or,
        # with after_start, at the first grid time after it.
        k = start / self.every
        self.k = int(math.floor(k + 1e-9)) + 1 if after_start else int(math.ceil(k - 1e-9))
        self.done_end = False

    def next_time(self) -> float:
        t = self.k * self.every
        if self.end is not None and t > self.end + 1e-9 * max(1.0, self.end):
            return math.inf if self.done_end else self.end
        return t

    def fire(self, sim) -> None:
        if self.end is not None and abs(self.next_time() - self.end) <= 1e-9 * max(1.0, self.end):
            self.done_end = True
        self.callback(sim)
        self.k += 1


class AtTimes:
    """Event times from a sorted list."""

    def __init__(self, times, callback):
        self.times = sorted(float(t) for t in times)
        self.callback = callback
        self.k = 0

    def next_time(self) -> float:
        return self.times[self.k] if self.k < len(self.times) else math.inf

    def fire(self, sim) -> None:
        self.callback(sim)
        self.k += 1


def run_events(sim, until: float, events, should_stop=None, tol: float = 1e-9):
    """Advance `sim` to `until`, stopping exactly at every event time (advance_to) and
    firing the events due there, in the order given. Events at t <= sim.t fire first."""
    until = float(until)
    while True:
        for e in events:
            while e.next_time() <= sim.t + tol and e.next_time() <= until + tol:
                e.fire(sim)
        if sim.t >= until - tol or (should_stop is not None and should_stop(sim)):
            break
        target = min([until] + [e.next_time() for e in events])
        sim.advance_to(target)
    return sim
