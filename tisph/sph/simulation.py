"""`Simulation`: a scene's particles and its WCSPH step, behind one small facade.

The pieces, each in its own module and each built from what it reads: the constants and
live parameters (tisph.sph.context), particle state (tisph.sph.particles), the neighbour
grid and lists (tisph.sph.neighbours), the EOS (tisph.sph.eos), the equations
(tisph.sph.equations), walls and the non-penetration guard (tisph.sph.walls), the moving
bodies (tisph.sph.bodies), the device clock and the integrator (tisph.sph.integrator),
diagnostics and probes (tisph.sph.diagnostics, tisph.sph.probes), and the effects the scene
switches on (tisph.sph.effects). This class builds them in the order they need each other
and offers the API: run, advance_to, state, diagnostics, probes, snapshots and restart,
live parameters.
"""

from __future__ import annotations

import numpy as np
import taichi as ti

from .. import device
from ..errors import SnapshotError
from ..scene import geometry
from ..scene.geometry import Solids
from . import compat, effects as effects_mod, runtime
from .bodies import BodyMotion
from .context import Constants, LiveParameters
from .diagnostics import Diagnostics, FluidSums
from .effects import EffectContext, Hooks
from .eos import TaitEOS
from .equations import Equations, Pressure
from .integrator import BATCH, Clock, Integrator
from .kernel import make_kernel
from .neighbours import CellOrder, NeighbourGrid, NeighbourList
from .particles import RATE_FIELDS, SNAPSHOT_SCALARS, STATE_FIELDS, Kind, Particles, initial_particles
from .pour import Pour
from .probes import PressureProbes, Probes
from .schedule import Periodic, run_events
from .walls import Walls

SERIAL_STEPS_BELOW = 2_500  # on CPU, below this count batches of steps run serially in one launch (measured: gate at 1.8k particles 0.84 vs 0.91 ms a step, 3.5k 2.27 vs 1.85 ms)
SERIAL_BELOW = 60_000  # on CPU, light per-particle loops run serially below this count
# (a parallel loop costs ~60 us of thread dispatch on a 2-core VM; see tisph bench)


@ti.data_oriented
class Simulation:
    """A scene's particles and its specialised WCSPH step.

    >>> sim = Simulation(load_scene("gate")); sim.run(until=0.5); sim.state()["x"]

    `deterministic=True` makes runs bitwise repeatable on the CPU (a run continued from a
    snapshot equals the uninterrupted run); it is implied for CPU runs below SERIAL_BELOW
    particles, where the counting sort runs serially anyway. `pair_form` "once" (each fluid
    pair evaluated once, the CPU's default in 1D and 2D) or "gather" (each particle gathers its pairs,
    the GPU's) chooses the force pass (tisph.sph.equations); both give the same result to
    round-off.
    """

    def __init__(self, scene, arch: str | None = None, deterministic: bool = False, pair_form: str | None = None):
        self.arch = runtime.ensure(arch or "cpu")
        self.scene = scene
        ph = scene.physics
        d = scene.derived
        self.kernel = make_kernel(ph.kernel, scene.dim, d.h)
        self.eos = device.compile(TaitEOS)(ph.rho0, d.c0, ph.gamma, ph.tension == "clip")
        self.solids = Solids.of(scene)

        init = initial_particles(scene, self.eos.density_host)
        kinds = init["kind"]
        nf = int(np.sum((kinds == Kind.FLUID) | (kinds == Kind.RESERVE)))  # fluid slots, the reserve's included
        n_wall, n = int(np.sum(kinds == Kind.WALL)), len(kinds)
        reserve = d.n_reserve > 0
        serial_light = runtime.is_cpu() and n < SERIAL_BELOW
        # (a scene with pressure sensors reads them every step: one step per launch)
        serial_steps = runtime.is_cpu() and n < SERIAL_STEPS_BELOW and not scene.output.pressure_probes
        c = self.constants = Constants.of(scene, nf, n_wall, n, serial_light)
        # Bitwise-repeatable runs need the within-cell order of the counting sort fixed:
        # a serial count does that (it is serial anyway for small CPU runs).
        self.deterministic = bool(deterministic) or serial_light
        if pair_form not in (None, "once", "gather"):
            raise ValueError(f"pair_form: {pair_form!r} (allowed: once, gather)")
        # Each pair once on the CPU in 1D/2D; in 3D (Verlet lists) each particle gathers:
        # measured on the 3D dam break at 1 cm, 2 threads, 145-149 ms a step gathering
        # against 216-232 ms once (the lists hold both sides of every pair, so the once form
        # walks them all to use half).
        gather = (pair_form or ("once" if runtime.is_cpu() and scene.dim < 3 else "gather")) == "gather"

        # The pieces, each built from what it reads (in this order: each needs those above it).
        n_matrix = compat.matrix_field_count()
        fb = ti.FieldsBuilder()
        try:
            f = self.particles = device.compile(Particles)(fb, c.N, c.dim, reserve)
            self.live = LiveParameters(fb)
            speed = self.live.add("body.speed", 1.0)  # time factor of the motion laws
            self.bodies = device.compile(BodyMotion)(scene, self.solids, fb, speed)
            grid = geometry.solver_grid(c.dim, c.radius, c.N, c.domain_lo, c.domain_hi, c.nf, reserve)
            self.grid = NeighbourGrid(fb, grid, c.N, c.dim, serial_light, serial_count=self.deterministic, n_fluid=c.nf,
                                      particles=f if reserve else None)
            layout = geometry.list_layout(c.N, c.dim, c.dx, c.radius)
            # The passes' pairs: Verlet lists over the grid (3D), or the grid's walk itself.
            self.lists = NeighbourList(fb, self.grid, c.radius, layout, c.nbody0) if layout else None
            pairs = self.lists if self.lists is not None else self.grid
            self.order = CellOrder(c, f, self.grid, self.lists, fb)
            self.clock = Clock(fb)
            self.pressure = Pressure(c, f)
            self.sums = FluidSums(c, f, fb)
            self.hooks = Hooks()
            self.effects = effects_mod.build(scene, EffectContext(c, f, self.kernel, self.eos, self.pressure,
                                                                  self.solids, self.live, self.sums, self.hooks))
            # The largest distance the pass may pair: the support, or (Verlet lists) what a
            # list holds plus what both particles may move until it is rebuilt.
            reach = c.radius if self.lists is None else c.radius + 2.0 * self.lists.skin
            self.equations = Equations(c, ph, f, self.kernel, self.eos, self.pressure, self.grid, pairs, self.hooks,
                                       self.bodies, self.clock, gather, reach, fb, parallel=not serial_steps)
            self.walls = Walls(c, f, self.kernel, self.eos, self.pressure, self.solids, self.bodies, self.grid,
                               self.lists, self.hooks, fb)
            self.pressure_probes = (PressureProbes(c, scene, f, self.kernel, self.grid, self.clock, self.bodies, fb,
                                                   BATCH)
                                    if scene.output.pressure_probes else None)
            # Sources, sinks and the reserve (a scene's reserve > 0 adds the pointer's emitter and drain).
            self.pour = (Pour(c, scene, f, self.grid, self.lists, self.walls, self.pressure, self.eos, self.clock,
                              self.live, bool(scene.reserve), fb) if reserve else None)
            self.integrator = Integrator(c, scene.time, ph, f, self.clock, speed, self.bodies, self.grid, self.lists,
                                         self.equations, self.walls, self.pressure, self.eos, self.hooks,
                                         self.pressure_probes, self.order.reorder, serial_steps, fb, self.pour)
            self.probe_points = Probes(c, scene.output, d.track_ids, f, self.kernel, self.grid, self.order.index_of, fb)
            names = [b.name for b in scene.bodies]
            sides = [(name, names.index(name)) for name in scene.output.sides]
            self.diag = Diagnostics(c, f, self.clock, self.walls, self.bodies, self.probe_points, self.effects, sides,
                                    fb, self.pour)
            f.finalize()
            self._tree = fb.finalize()
        except BaseException:
            compat.discard_builder(fb, n_matrix)  # a failed build must not leave an unfinalized builder behind
            raise
        self.live.start()

        x_init = init["x"].astype(np.float32)
        f.write({"x": x_init, "x0": x_init, "v": init["v"].astype(np.float32),
                 "rho": init["rho"].astype(np.float32), "p": init["p"].astype(np.float32),
                 "kind": init["kind"].astype(np.int32), "body_id": init["body"].astype(np.int32),
                 "pid": (init["id"] - 1).astype(np.int32)})
        self.order.moved()
        if self.pressure_probes is not None:
            self.pressure_probes.upload()
        if self.pour is not None:
            self.pour.upload()
        self.t = 0.0
        self.steps = 0
        self.clock.state.t[None] = 0.0
        self.clock.state.dt_next[None] = float(scene.time.dt or d.dt)
        self.integrator.start()

    # The public facts of a simulation (its constants hold the rest).
    @property
    def nf(self) -> int:
        """Fluid slots: the fluid particles and the reserve's (tisph.sph.pour)."""
        return self.constants.nf

    @property
    def n_fluid(self) -> int:
        """Fluid particles at t = 0 (the reserve not counted)."""
        return self.scene.derived.n_fluid

    @property
    def N(self) -> int:
        """All particles: fluid, walls, bodies."""
        return self.constants.N

    @property
    def dim(self) -> int:
        return self.constants.dim

    @property
    def dx(self) -> float:
        return self.constants.dx

    # ------------------------------------------------------------------ live parameters
    def set_live(self, name: str, value: float) -> None:
        """Change a live parameter, e.g. 'body.speed' (time factor of the motion laws) or
        'artificial_viscosity.alpha'."""
        self.live.set(name, value)

    def get_live(self, name: str) -> float:
        return self.live.get(name)

    def live_parameters(self) -> list[str]:
        return self.live.names()

    # ------------------------------------------------------------------ stepping
    def _id_order(self, ids=None) -> np.ndarray:
        """Storage indices in particle-id order (of `ids`, the ids in storage order, if given)."""
        return np.argsort(self.particles.pid.to_numpy() if ids is None else ids, kind="stable")

    def warmup(self):
        """Compile every kernel of the step and of the outputs without changing the state:
        a step clipped to t_stop = t (dt = 0), then everything a restart snapshot holds is
        put back (`restore`): the stored rates, the clock, the step count that schedules the
        Shepard re-initialisation, the storage order, and the effects' fields that the
        zero-length step recomputed at the end-of-step state (XSPH's drift velocity, the
        energy rate)."""
        keep = self.snapshot_arrays()
        self.clock.state.t_stop[None] = float(self.clock.state.t[None])
        self.clock.batch_k[None] = 0
        self.integrator.step()
        self.order.reorder()  # compiled here too (it runs every REORDER_EVERY steps)
        self.diagnostics()
        self.probes()
        self.restore(keep)
        ti.sync()

    def _clock_state(self) -> dict:
        out = {f"clock.{k}": v for k, v in self.clock.read().items()}
        out.update({f"bodies.{k}": v for k, v in self.bodies.work_io.read().items()})
        out.update(self.bodies.hold_arrays())
        if self.pour is not None:
            out.update(self.pour.scalars())
        return out

    def _restore_clock(self, st) -> None:
        self.clock.write({k: st[f"clock.{k}"] for k in self.clock.keys})
        self.bodies.work_io.write({k: st[f"bodies.{k}"] for k in self.bodies.work.keys})
        self.bodies.restore_holds(st)
        if self.pour is not None:
            self.pour.restore(st)

    def advance_to(self, t_stop: float, interrupt=None) -> int:
        """Advance to exactly t_stop (the last steps are clipped); return the steps taken.
        When `interrupt()` turns true (checked after each batch of steps), stop there:
        `t` is then the device clock's time, short of t_stop."""
        taken = self.integrator.advance_to(t_stop, interrupt)
        self.t = float(t_stop) if self.integrator.arrived else float(self.clock.state.t[None])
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

    # ------------------------------------------------------------------ outputs
    def diagnostics(self) -> dict:
        """Energies (J per unit depth in 2D), extremes and counts at the current time."""
        return self.diag.compute(self.t)

    def probes(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of the tracked particles, (n_track, dim) each."""
        return self.probe_points.tracked()

    def pressure_history(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, p) of the pressure sensors at every step so far: p (steps, sensors) in Pa,
        columns in the order of `output.pressure_probes` (empty without sensors)."""
        if self.pressure_probes is None:
            return np.zeros(0), np.zeros((0, 0))
        return self.pressure_probes.history()

    def _storage_state(self, extra: tuple = ()) -> dict:
        """`state()`'s arrays in storage order, and the particle fields `extra`: one copy."""
        st = self.particles.read(("pid", "kind") + STATE_FIELDS + tuple(extra))
        kind = st["kind"]
        out = {"t": np.float64(self.t), "id": st.pop("pid").astype(np.int64) + 1, "kind": kind}
        out.update((k, st[k]) for k in STATE_FIELDS)
        out["m"] = np.where(kind == Kind.FLUID, self.constants.m, 0.0).astype(np.float32)
        out.update((k, st[k]) for k in extra)
        return out

    def state(self) -> dict:
        """All particles as numpy arrays in id order (fluid first, ids 1..N): t, id, kind
        (0 fluid, 1 wall, 2 body), x, v, rho, p, m."""
        st = self._storage_state()
        order = self._id_order(st["id"])
        return {k: (v if k == "t" else v[order]) for k, v in st.items()}

    def set_state(self, **arrays) -> None:
        """Overwrite particle arrays given in id order as `state()` gives them (any of x, v,
        rho, p), then bring what follows from them in line at the current time, as at t = 0:
        p / rho^2, the neighbours, the wall pressure, the rates a and d rho/dt and the next dt.
        `set_state()` with no arrays recomputes those from the state as it is."""
        bad = sorted(set(arrays) - set(STATE_FIELDS))
        if bad:
            raise ValueError(f"set_state: unknown arrays {bad} (allowed: {', '.join(STATE_FIELDS)})")
        if arrays:
            order = self._id_order()  # storage index of each id, in id order
            now = self.particles.read(tuple(arrays))
            for name, a in arrays.items():
                now[name][order] = np.asarray(a, dtype=np.float32).reshape(now[name][order].shape)
            self.particles.write(now)
        self.order.moved()
        self.integrator.start()

    def initial_positions(self) -> np.ndarray:
        """Initial positions in id order."""
        return self.particles.x0.to_numpy()[self._id_order()]

    # ------------------------------------------------------------------ snapshots and restart
    def snapshot_arrays(self) -> dict:
        """Everything needed to continue the run exactly, each array by name and in storage
        order (`id` gives each row's particle): `state()`'s arrays plus the stored rates,
        the device clock, the guard counter and the effects' fields."""
        out = self._storage_state(RATE_FIELDS + self.particles.effect_fields())
        out.update(self._clock_state())
        out["t_host"] = np.float64(self.t)
        out["steps"] = np.int64(self.steps)
        out["launches"] = np.int64(self.integrator.launched)
        out["corrections"] = np.int64(self.walls.corrections[None])
        return out

    def restore(self, z) -> None:
        """Continue from a snapshot written by `snapshot_arrays` (an npz mapping)."""
        need = ["kind", *STATE_FIELDS, *RATE_FIELDS] + [k for k in SNAPSHOT_SCALARS if k != "t"]
        need += [f"clock.{k}" for k in self.clock.keys] + [f"bodies.{k}" for k in self.bodies.work.keys]
        need += self.particles.effect_fields()
        need += self.pour.keys() if self.pour is not None else []
        missing = [k for k in need if k not in z]
        if missing:
            raise SnapshotError(f"not a restart snapshot of this scene: no {', '.join(missing)}"
                                " (written by an older tisph, or the scene's effects differ?)")
        def slots(kind):  # a reserve slot and a fluid particle are the same kind of slot
            return np.where(np.asarray(kind) == Kind.RESERVE, Kind.FLUID, kind)

        if (len(z["kind"]) != self.N or not np.array_equal(slots(z["kind"]), slots(self.particles.kind.to_numpy()))
                or "id" not in z or sorted(z["id"]) != list(range(1, self.N + 1))):
            raise SnapshotError(f"snapshot has {len(z['kind'])} particles of other kinds than the scene's {self.N}")
        # The snapshot's storage order: ids, and the initial positions that go with them.
        zpid = (np.asarray(z["id"]) - 1).astype(np.int32)
        now = self.particles.read(("pid", "x0"))
        x0_by_id = now["x0"][self._id_order(now["pid"])]
        arrays = {"pid": zpid, "x0": x0_by_id[zpid]}
        arrays.update((k, z[k]) for k in STATE_FIELDS + RATE_FIELDS)
        arrays.update((n, z[n]) for n in self.particles.effect_fields())
        if self.pour is not None:  # which slots hold water
            arrays["kind"] = np.asarray(z["kind"], dtype=np.int32)
        self.particles.write(arrays)
        self.order.moved()
        self.pressure.refresh()
        self._restore_clock(z)
        self.walls.corrections[None] = int(z["corrections"])
        self.t = float(z["t_host"])
        self.steps = int(z["steps"])
        self.integrator.launched = int(z["launches"])

    def close(self):
        """Free this simulation's fields (the Taichi runtime stays for the next one)."""
        if getattr(self, "_tree", None) is not None:
            self._tree.destroy()
            self._tree = None
