"""Time integration: position Verlet (the symplectic midpoint scheme of DualSPHysics;
Leimkuhler & Reich 2004), the time step chosen on the device, and the device clock.

One step:
    1. x^{n+1/2} = x^n + dt/2 v^n,  v^{n+1/2} = v^n + dt/2 a^n,
       rho^{n+1/2} = rho^n + dt/2 drho^n; bodies to t + dt/2                 (predict)
    2. neighbour grid at x^{n+1/2} (3D: Verlet lists rebuilt where stale); density
       (summation forms); wall pressure (Adami 2012)
    3. a, drho at n+1/2 from the momentum eq. (13)/(14), continuity eq. (10) and effects
    4. v^{n+1} = v^n + dt a^{n+1/2},  x^{n+1} = x^{n+1/2} + dt/2 v^{n+1},
       rho^{n+1} = rho^n + dt drho^{n+1/2}; t += dt; next dt; bodies to t + dt (correct)
    5. (density = shepard) every shepard_every steps, rho re-initialised by eq. (12).

dt = the stable step (tisph.scene.derived.stable_dt) from the largest speed and acceleration of
the step, clipped so that the clock lands exactly on t_stop. The host launches steps in
batches and reads the recorded steps once per batch: no host-device copy inside the loop.
"""

import math

import numpy as np
import taichi as ti

from .. import device
from ..device import ScalarBlock
from ..scene.derived import stable_dt

BATCH = 64  # steps launched between two reads of the recorded time steps
REORDER_EVERY = 25  # steps between two re-sorts of the fluid into cell order (tisph.sph.neighbours)


@ti.data_oriented
class Clock:
    """The device clock: t, the step being taken, where to stop, the next step, and the
    motion laws' time (which runs at the live speed factor `body.speed`); the step's largest
    fluid speed and acceleration (for the next dt); the time steps of the current batch."""

    def __init__(self, fields_builder):
        self.state = ti.Struct.field({"t": ti.f32, "dt": ti.f32, "t_stop": ti.f32, "dt_next": ti.f32, "tau": ti.f32})
        self.maxes = ti.Struct.field({"speed": ti.f32, "accel": ti.f32})
        self.dt_hist = ti.field(ti.f32)
        self.batch_k = ti.field(ti.i32)  # steps recorded in the current batch
        fields_builder.place(self.state, self.maxes, self.batch_k)
        fields_builder.dense(ti.i, BATCH).place(self.dt_hist)
        self.io = ScalarBlock(self.state)

    @property
    def keys(self) -> tuple:
        return self.io.keys

    def read(self) -> dict:
        """The clock on the host (float32 values)."""
        return self.io.read()

    def write(self, values: dict) -> None:
        self.io.write(values)


@ti.data_oriented
class Integrator:
    """Position Verlet over the passes of a step (the module docstring numbers them).

    c: Constants; time, physics: the scene's [time] and [physics]; f: particle fields;
    clock: the device clock; speed: the live time factor of the motion laws (0-d field);
    bodies, grid, lists (Verlet lists or None), equations, walls, pressure, eos, hooks: the
    step's collaborators; recorder: the wall pressure sensors (or None), recorded after every
    step; reorder: called every REORDER_EVERY steps to store the fluid in cell order;
    serial_steps: run several steps per launch, every pass serial (`steps`); pour: the
    exchange with the reserve at the end of every step (tisph.sph.pour), or None."""

    def __init__(self, c, time, physics, f, clock, speed, bodies, grid, lists, equations, walls, pressure, eos,
                 hooks, recorder, reorder, serial_steps, fields_builder, pour=None):
        self.c, self.f, self.clock = c, f, clock
        self.speed, self.bodies = speed, bodies
        self.grid, self.lists = grid, lists
        self.has_lists = lists is not None
        self.equations, self.walls, self.pressure, self.eos, self.hooks = equations, walls, pressure, eos, hooks
        self.recorder, self.reorder = recorder, reorder
        self.pour = pour  # sources, sinks and the reserve (tisph.sph.pour), or None
        self.has_pour = pour is not None
        # Several steps per launch (all passes serial): small scenes without sensors.
        self.serial_steps = bool(serial_steps) and recorder is None
        self.cfl = time.cfl
        self.fixed_dt = time.dt
        self.has_fixed_dt = time.dt is not None
        self.density_form = physics.density
        self.continuity = equations.continuity
        self.shepard_every = physics.shepard_every
        self.launched = 0  # steps launched since t = 0 (the Shepard re-initialisation counts them)
        # 1 while `start` launches the step kernel: the passes that bring the state at t = 0
        # in line run, the clock and the particles' update are passed over.
        self.starting = ti.field(ti.i32)
        fields_builder.place(self.starting)
        self._stable_dt = device.function(stable_dt)

    @ti.func
    def next_dt(self):
        """The fixed dt, or the stable dt of the step just computed."""
        dt = 0.0
        if ti.static(self.has_fixed_dt):
            dt = self.fixed_dt
        else:
            c = self.c
            dt = self._stable_dt(self.cfl, c.h, c.c0, self.clock.maxes[None].speed, self.clock.maxes[None].accel, c.nu)
        return dt

    @ti.func
    def _drift_velocity(self, i):
        """Velocity that moves particle i: v plus the corrections of drift effects (XSPH)."""
        f = self.f
        u = f.v[i]
        for e in ti.static(self.hooks.drift_velocity):
            u += e.drift_velocity(i)
        return u

    @ti.func
    def _place_bodies(self):
        c, f = self.c, self.f
        ti.loop_config(serialize=c.serial_light)
        for i in range(c.nbody0, c.N):
            self.bodies.place(i, f.body_id, f.x0, f.x, f.v)

    @ti.kernel
    def predict(self):
        self._predict()

    @ti.func
    def _predict(self):
        """Choose dt (clipped to land on t_stop); fluid to the half step; bodies to t + dt/2.
        Starting: bodies where their laws put them now."""
        c, f = self.c, self.f
        for _ in range(1):
            if self.starting[None] == 1:
                self.bodies.evaluate(self.clock.state[None].tau, self.clock.state[None].t)
                continue
            t = self.clock.state[None].t
            dt = self.clock.state[None].dt_next
            remaining = self.clock.state[None].t_stop - t
            if remaining <= 1e-3 * dt:
                dt = 0.0
            elif remaining < dt:
                dt = remaining
            elif remaining < 2.0 * dt:
                dt = 0.5 * remaining
            self.clock.state[None].dt = dt
            k = self.clock.batch_k[None]
            self.clock.dt_hist[k] = dt
            self.clock.batch_k[None] = k + 1
            self.bodies.evaluate(self.clock.state[None].tau + 0.5 * dt * self.speed[None], t + 0.5 * dt)
        ti.loop_config(serialize=c.serial_light)
        for i in range(c.nf):
            if self.starting[None] == 1 or not f.active(i):
                continue
            dt = self.clock.state[None].dt
            f.x[i] += 0.5 * dt * self._drift_velocity(i)
            f.v_prev[i] = f.v[i]
            f.v[i] += 0.5 * dt * f.a[i]
            if ti.static(self.continuity):
                f.rho_prev[i] = f.rho[i]
                f.rho[i] += 0.5 * dt * f.drho[i]
                self.pressure.set(i, self.eos.pressure(f.rho[i]))
        if ti.static(c.n_bodies > 0):  # a scene without bodies compiles no body loop
            self._place_bodies()

    @ti.kernel
    def correct(self):
        self._correct()

    @ti.func
    def _correct(self):
        """Kick and second half drift of fluid; t += dt; next dt; bodies to t + dt.
        Starting: the next dt only."""
        c, f = self.c, self.f
        for _ in range(1):
            if self.starting[None] == 0:
                self.clock.state[None].t += self.clock.state[None].dt
                self.clock.state[None].tau += self.clock.state[None].dt * self.speed[None]
                self.bodies.work[None].work += self.clock.state[None].dt * self.bodies.work[None].power
                self.bodies.work[None].power = 0.0
            self.clock.state[None].dt_next = self.next_dt()
            self.clock.maxes[None].speed = 0.0
            self.clock.maxes[None].accel = 0.0
            self.bodies.evaluate(self.clock.state[None].tau, self.clock.state[None].t)
        ti.loop_config(serialize=c.serial_light)
        for i in range(c.nf):
            if self.starting[None] == 1 or not f.active(i):
                continue
            dt = self.clock.state[None].dt
            f.v[i] = f.v_prev[i] + dt * f.a[i]
            f.x[i] += 0.5 * dt * self._drift_velocity(i)
            if ti.static(self.continuity):
                f.rho[i] = f.rho_prev[i] + dt * f.drho[i]
                self.pressure.set(i, self.eos.pressure(f.rho[i]))
            for e in ti.static(self.hooks.post_correct):
                e.post_correct(i, dt)
            self.walls.keep_out_of_solids(i)
        if ti.static(c.n_bodies > 0):  # a scene without bodies compiles no body loop
            self._place_bodies()

    def start(self):
        """Bring the state at t = 0 in line (Simulation construction): bodies placed, p/rho^2,
        grid, density, wall pressure, the first forces and dt, by the step kernel itself
        with the clock and the particles' update passed over (so it compiles once)."""
        self.pressure.refresh()
        self.starting[None] = 1
        self._one_step()
        self.starting[None] = 0

    def _one_step(self) -> None:
        """One step in one launch: where the scene runs serially, the batch kernel for one
        step (its passes are the same, so a small scene compiles the step once, not as both
        kernels: about 4 s on a small CPU), else the step kernel."""
        if self.serial_steps:
            self.fused_steps(1)
        else:
            self.fused_step()

    @ti.kernel
    def fused_step(self):
        """Steps 1-4 of the module docstring in one launch: the passes are the kernel's
        top-level loops, run one after the other as separate kernels would be. One launch
        instead of five saves the host's launch cost (about 75 us each on the 2-core CPU
        machine, a sixth of a step of the gate scene)."""
        self._passes()

    @ti.kernel
    def fused_steps(self, n: ti.i32):
        """n steps in one launch, every pass serial (a small scene, `serial_steps`): the
        launch, the thread pool's dispatch of each pass and the host's loop are paid once."""
        for _ in range(1):
            for _k in range(n):
                self._passes()

    @ti.func
    def _passes(self):
        self._predict()
        if ti.static(self.has_lists):
            self.lists.refresh(self.f.x)  # fills the grid when it builds the lists (or after a re-sort)
        else:
            self.grid.fill(self.f.x)
        if ti.static(self.density_form == "summation"):
            self.equations.density()
        self.walls.wall_pressure()
        self.equations.forces()
        self._correct()
        if ti.static(self.has_pour):
            self.pour.exchange(self.starting)

    def steps(self, n: int) -> None:
        """n steps (launches only; nothing is read back): in launches of several steps where
        the scene runs serially (`serial_steps`; each launch ends where a re-sort or a Shepard
        filter is due, so both fall on the same steps as step by step), else one by one."""
        if not self.serial_steps:
            for _ in range(n):
                self.step()
            return
        while n > 0:
            m = min(n, REORDER_EVERY - self.launched % REORDER_EVERY)
            if self.density_form == "shepard":
                m = min(m, self.shepard_every - self.launched % self.shepard_every)
            self.fused_steps(m)
            self.launched += m
            self._shepard_if_due()
            self._reorder_if_due()
            n -= m

    def _shepard_if_due(self) -> None:
        if self.density_form == "shepard" and self.launched % self.shepard_every == 0:
            # Filter rho^{n+1}; the grid of the half step serves (particles moved by
            # dt/2 v, far less than a cell).
            self.equations.compute_density()

    def _reorder_if_due(self) -> None:
        if self.launched % REORDER_EVERY == 0:
            self.reorder()

    def step(self, fused: bool = True):
        """One step (launches only; nothing is read back). `fused=False` launches the passes
        as kernels of their own (the same loops; tisph bench's split of a step by kernel)."""
        if fused:
            self._one_step()
        else:
            self.predict()
            if self.lists is not None:
                self.lists.update(self.f.x)
            else:
                self.grid.build(self.f.x)
            if self.density_form == "summation":
                self.equations.compute_density()
            self.walls.compute_wall_pressure()
            self.equations.compute_forces()
            self.correct()
        self.launched += 1
        self._shepard_if_due()
        if self.recorder is not None:  # a scene without sensors launches nothing here
            self.recorder.record()
        self._reorder_if_due()

    def advance_to(self, t_stop: float, interrupt=None) -> int:
        """Step until the device clock reaches t_stop exactly (the last steps clipped);
        return the steps taken. If `interrupt()` is true after a batch that ended short of
        t_stop, return there, the clock where the device left it (`self.arrived` False)."""
        taken = 0
        self.arrived = False
        self.clock.state.t_stop[None] = float(t_stop)
        clock = self.clock.read()
        # The device keeps its own float32 clock between output times (the host never
        # rewrites it mid-interval), so a run continued from a snapshot repeats exactly.
        # Done is decided as on the device: t_stop - t <= 1e-3 dt, in float32 on the
        # float32 clock; a batch that recorded a zero step also means the device has arrived.
        while clock["t_stop"] - clock["t"] > np.float32(1e-3) * clock["dt_next"]:
            dt_est = max(float(clock["dt_next"]), 1e-12)
            n = int(min(BATCH, max(1, math.ceil(float(clock["t_stop"] - clock["t"]) / dt_est))))
            self.clock.batch_k[None] = 0
            self.steps(n)
            dts = self.clock.dt_hist.to_numpy()[:n]
            if self.recorder is not None:
                self.recorder.read(dts)
            taken += int(np.count_nonzero(dts > 0.0))
            clock = self.clock.read()
            if np.any(dts <= 0.0):
                break
            not_there = clock["t_stop"] - clock["t"] > np.float32(1e-3) * clock["dt_next"]
            if not_there and interrupt is not None and interrupt():
                return taken
        self.clock.state.t[None] = float(t_stop)
        self.arrived = True
        return taken
