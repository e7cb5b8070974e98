"""The sandbox: a scene in the live window at a chosen resolution and sound speed, and what
the window's actions do to it (tisph.window.input makes the actions).

`Sandbox` holds one `Simulation` (2D scenes with the pointer brush, `effects.brush`, which
only the window builds), rebuilds it at another dx or c0 factor keeping the live
parameters, advances simulated time in the pieces the window asks for (landing on every
rewind mark), and applies the actions: the brush under the pointer, holding a body at a
displacement and handing it back, pausing, stepping, rewinding, resetting. It needs no
window: the tests drive it with the input layer's actions.
"""

from __future__ import annotations

import math
import time

from ..errors import TisphError, UsageError
from ..scene.format import SceneError, load_scene
from . import input as actions
from .rewind import RewindBuffer

RESOLUTION_FACTORS = (2.5, 2.0, 1.5, 1.0, 0.75, 0.5)  # the resolutions offered: the scene's dx times these
C0_FACTORS = (5.0, 7.0, 10.0, 14.0, 20.0)  # the sound speeds offered: c0 = factor x the scene's u_max
BRUSH = 'effects.brush={kind="pointer"}'
# The window's reserve for the pointer's emitter, as a share of the scene's fluid: pouring
# can add half the water again (tisph.sph.pour; its slots cost the light per-particle loops
# a skipped index each, nothing in the neighbour search).
WINDOW_RESERVE = 0.5
POINTER = ("brush.mode", "brush.x", "brush.y", "brush.z", "brush.ux", "brush.uy", "brush.uz")  # not kept
KEEP_BUILT = 4  # simulations kept built (switching back to one of them takes no compile)


def c0_override(scene, factor: float) -> str:
    return f"physics.c0={factor * scene.derived.u_max:.6g}"


def c0_factor(scene) -> float:
    """c0 / u_max of a scene (C0_FACTOR unless physics.c0 is given)."""
    return round(scene.derived.c0 / scene.derived.u_max, 2)


def variant(scene_name, overrides, base, dx: float, c0: float):
    """Scene `scene_name` (with `overrides`; `base` is it loaded) at resolution dx and
    c0 = c0 x u_max, in 2D with the brush and a reserve for the pointer's emitter (at least
    WINDOW_RESERVE times the fluid; SceneError when invalid)."""
    extra = [f"dx={dx:.6g}"]
    if abs(c0 - c0_factor(base)) > 1e-9:
        extra.append(c0_override(base, c0))
    if base.dim != 2:
        return load_scene(scene_name, list(overrides or []) + extra)
    plain = load_scene(scene_name, list(overrides or []) + extra)
    reserve = max(plain.derived.n_reserve, math.ceil(WINDOW_RESERVE * plain.derived.n_fluid))
    return load_scene(scene_name, list(overrides or []) + extra + [BRUSH, f"reserve={reserve}"])


class Sandbox:
    """One scene in the window: its simulation at (dx, c0 factor), live parameters kept
    across rebuilds, the rewind buffer, and the actions' effects."""

    def __init__(self, scene_name, overrides=(), arch: str = "cpu", dx: float | None = None,
                 c0: float | None = None, rewind_period: float = 0.1, rewind_span: float = 10.0,
                 max_memory: float | None = None, window: tuple | None = None):
        self.scene_name = scene_name
        self.overrides = list(overrides or [])
        self.arch = arch
        self.max_memory = max_memory
        self.window = window
        self.base = load_scene(scene_name, self.overrides)
        self.has_brush = self.base.dim == 2
        self.dx0 = self.base.dx
        self.c0_0 = c0_factor(self.base)
        self.ladder = self._ladder()
        self.c0_ladder = sorted(set(C0_FACTORS) | {self.c0_0})
        self.rewind = RewindBuffer(rewind_period, rewind_span)
        self.live: dict = {}
        self._counts: dict = {}
        self._built: dict = {}  # (dx, c0) -> (simulation, its t = 0 snapshot), least recently used first
        self.on_close: list = []  # called with a simulation before it is freed (the viewer's pictures of it)
        self.key = None
        self.sim = None
        self.scene = None
        self.paused = False
        self.message = ""
        self.time_rate = 1.0  # simulated s per wall s lately (the pacer sets it): pointer speeds to simulated time
        self.builds = 0
        self.build(dx if dx is not None else self.dx0, c0 if c0 is not None else self.c0_0)

    # ------------------------------------------------------------------ scenes
    def scene_at(self, dx: float, c0: float):
        """The scene at resolution dx and c0 = c0 x u_max (SceneError when invalid)."""
        return variant(self.scene_name, self.overrides, self.base, dx, c0)

    def _ladder(self) -> list[float]:
        """The resolutions offered (coarsest first): the scene's dx times RESOLUTION_FACTORS,
        those that make a valid scene."""
        out = []
        for f in RESOLUTION_FACTORS:
            dx = float(f"{self.dx0 * f:.6g}")
            try:
                self.scene_at(dx, self.c0_0)
            except SceneError:
                continue
            out.append(dx)
        return sorted(set(out) | {self.dx0}, reverse=True)

    def fluid_count(self, dx: float) -> int:
        """Fluid particles of the scene at resolution dx."""
        if dx not in self._counts:
            self._counts[dx] = self.scene_at(dx, self.c0_0).derived.n_fluid
        return self._counts[dx]

    def fits(self, scene) -> None:
        """UsageError when `scene` does not fit in this machine's memory (tisph.run.footprint)."""
        from ..run import footprint

        footprint.check_fits(scene, footprint.estimate(scene, guard=False, window=self.window), self.arch,
                             self.max_memory)

    # ------------------------------------------------------------------ building
    def build(self, dx: float, c0: float) -> None:
        """(Re)build the simulation at (dx, c0), t = 0, the kept live parameters set again.
        A scene that is invalid or too large raises before the current one is touched.

        The first build at a resolution compiles every kernel of the step for it (Taichi
        bakes the counts and lengths in): tens of seconds on a small CPU; later builds load
        them from Taichi's offline cache (a few seconds). The last KEEP_BUILT simulations
        stay built, and going back to one of them only restores its t = 0 state."""
        from ..sph.simulation import Simulation

        key = (round(float(dx), 9), round(float(c0), 6))
        scene = self.scene_at(dx, c0)
        if key not in self._built:
            self.fits(scene)
        if self.sim is not None:
            self.live.update(self.kept_live())
        t0 = time.perf_counter()
        if key in self._built:
            sim, initial = self._built.pop(key)
            sim.restore(initial)
        else:
            while len(self._built) >= KEEP_BUILT:
                old_key = next(iter(self._built))
                if old_key == self.key:
                    self._built[old_key] = self._built.pop(old_key)  # the current one is evicted last
                    old_key = next(iter(self._built))
                self._evict(old_key)
            sim = Simulation(scene, self.arch)
            sim.warmup()
            initial = sim.snapshot_arrays()
            _warm_accessors(sim, initial)
        self._built[key] = (sim, initial)  # most recently used last
        self.sim, self.initial, self.key = sim, initial, key
        self.scene, self.dx, self.c0 = scene, float(dx), float(c0)
        for k, v in self.live.items():
            if k in sim.live_parameters():
                sim.set_live(k, v)
        self.live = self.kept_live()
        self._brush_now: dict = {}
        if self.has_live("brush.mode"):
            sim.set_live("brush.mode", 0.0)
        self.build_s = time.perf_counter() - t0
        self.builds += 1
        self.rewind.clear()
        self.rewind.add(0.0, self.initial)
        self.held: set[int] = set()

    def _evict(self, key) -> None:
        sim, _ = self._built.pop(key)
        for hook in self.on_close:
            hook(sim)
        sim.close()

    def kept_live(self) -> dict:
        """The live parameters a rebuild keeps (all but the pointer's position and velocity)."""
        return {k: self.sim.get_live(k) for k in self.sim.live_parameters() if k not in POINTER}

    def rebuild(self, dx: float | None = None, c0: float | None = None) -> bool:
        """Rebuild at another dx and/or c0 factor; False (and the reason in `message`) when
        that scene is invalid or does not fit: the current simulation stays."""
        dx = self.dx if dx is None else float(dx)
        c0 = self.c0 if c0 is None else float(c0)
        try:
            self.build(dx, c0)
        except (TisphError, UsageError) as e:
            self.message = f"cannot rebuild at dx {dx:g}: {str(e).splitlines()[0]}"
            return False
        self.message = f"rebuilt at dx {100 * dx:g} cm, c0 {c0:g} x u_max in {self.build_s:.1f} s"
        return True

    def close(self) -> None:
        for key in list(self._built):
            self._evict(key)
        self.sim = None

    # ------------------------------------------------------------------ time
    @property
    def t(self) -> float:
        return self.sim.t

    def advance(self, dt: float) -> int:
        """Advance dt of simulated time (`advance_to(t + dt)`)."""
        return self.advance_to(self.sim.t + dt)

    def advance_to(self, target: float) -> int:
        """Advance to simulated time `target`, landing on every rewind mark on the way (a
        state is kept there); returns the steps taken. Leaving a rewound state drops its old
        future. (Frames at the same targets from the same state give the same states.)"""
        if target <= self.sim.t:
            return 0
        self.rewind.resume()
        taken = 0
        while self.sim.t < target - 1e-12:
            mark = self.rewind.next_mark(self.sim.t)
            stop = min(target, mark)
            taken += self.sim.advance_to(stop)
            if stop == mark:
                self.rewind.add(mark, self.sim.snapshot_arrays())
        return taken

    def step_once(self) -> int:
        """One solver step (pauses)."""
        self.paused = True
        dt = float(self.sim.clock.state.dt_next[None])
        return self.advance(dt)

    def rewind_to(self, index: int) -> float:
        """Restore the mark at `index` of the timeline (pauses); returns its time."""
        t, snap = self.rewind.state(index)
        self.sim.restore(snap)
        self.held = {b for b in range(len(self.sim.bodies.names)) if self.sim.bodies.mode(b) == 1}
        self.paused = True
        self.message = f"rewound to t = {t:.1f} s (Space resumes from here)"
        return t

    def reset(self) -> None:
        """Back to t = 0 at this resolution (the live parameters are kept)."""
        self.sim.restore(self.initial)
        self.rewind.clear()
        self.rewind.add(0.0, self.initial)
        self.held = set()
        self.message = "reset"

    # ------------------------------------------------------------------ the actions
    def set_live(self, name: str, value: float) -> None:
        if name in self.sim.live_parameters():
            self.sim.set_live(name, value)
            if name not in POINTER:
                self.live[name] = float(value)

    def live_value(self, name: str) -> float:
        """A live parameter's value as last set (kept ones from the host's copy: no read
        from the device each frame)."""
        if name in self.live:
            return self.live[name]
        return self.sim.get_live(name)

    def has_live(self, name: str) -> bool:
        return self.sim is not None and name in self.sim.live_parameters()

    def _brush(self, values: dict) -> None:
        """Set the brush's live parameters that changed (each is a small write to the device)."""
        for k, v in values.items():
            if self._brush_now.get(k) != v and self.has_live(k):
                self.sim.set_live(k, v)
                self._brush_now[k] = v

    def apply(self, action) -> None:
        """Do what one action of the input layer asks."""
        a = action
        if isinstance(a, actions.BrushAt):
            if not self.has_brush:
                return
            rate = max(self.time_rate, 1e-6)  # the pointer's velocity in m per simulated second
            values = {"brush.mode": float(a.mode)}
            for k, c in enumerate("xyz"[: self.sim.dim]):
                values[f"brush.{c}"] = float(a.at[k])
                values[f"brush.u{c}"] = float(a.velocity[k]) / rate
            self._brush(values)
        elif isinstance(a, actions.BrushOff):
            self._brush({"brush.mode": 0.0})
        elif isinstance(a, actions.HoldBody):
            self.sim.bodies.hold_at(a.body, a.target, self.sim.t)
            self.held.add(a.body)
        elif isinstance(a, actions.ReleaseBody):
            b = self.sim.bodies
            b.hold_at(a.body, b.current(a.body), self.sim.t)
        elif isinstance(a, actions.HandBack):
            for b in range(len(self.sim.bodies.names)):
                if self.sim.bodies.mode(b) == 1:
                    self.sim.bodies.hand_back(b, self.sim.t)
            self.held = set()
            self.message = "bodies handed back to their laws"
        elif isinstance(a, actions.TogglePause):
            self.paused = not self.paused
        elif isinstance(a, actions.StepOnce):
            self.step_once()
        elif isinstance(a, actions.Reset):
            self.reset()
        elif isinstance(a, actions.Rewind):
            i = self.rewind.step(self.sim.t, a.direction) if a.index is None else a.index
            if i is not None:
                self.rewind_to(i)
        elif isinstance(a, actions.SetLive):
            self.set_live(a.name, a.value)
        elif isinstance(a, actions.Rebuild):
            self.rebuild(a.dx, a.c0)

    # ------------------------------------------------------------------ reading
    def body_box(self, b: int) -> tuple:
        """Body b's box (lo, hi) now: its box at t = 0 shifted along its axis."""
        lo, hi = (list(map(float, v)) for v in self.sim.solids.bodies[b])
        ax = self.sim.solids.body_axis[b]
        d = self.sim.bodies.current(b)
        lo[ax] += d
        hi[ax] += d
        return tuple(lo), tuple(hi)

    def bodies(self) -> list[dict]:
        """Each body's name, axis, box now, displacement, travel and mode (0 law, 1 held, 2 returning)."""
        bm = self.sim.bodies
        return [{"name": bm.names[b], "axis": self.sim.solids.body_axis[b], "box": self.body_box(b),
                 "at": bm.current(b), "travel": tuple(bm.travel[b]), "mode": bm.mode(b)}
                for b in range(len(bm.names))]

    def describe(self) -> str:
        return f"dx {100 * self.dx:g} cm, {self.sim.n_fluid} fluid, c0 {self.c0:g} x u_max = {self.scene.derived.c0:.3g} m/s"


def _warm_accessors(sim, initial) -> None:
    """Compile what the window's actions read and write from Python now, not at the first
    drag: Taichi compiles an accessor for each field the first time Python touches it (a
    fraction of a second each on a small CPU: the first stroke of the brush would stall
    the window for seconds). The state is put back as it was (`initial`)."""
    for name in sim.live_parameters():
        sim.set_live(name, sim.get_live(name))
    bm = sim.bodies
    for b in range(len(bm.names)):
        bm.mode(b)
        bm.hold_at(b, bm.current(b), sim.t)
        bm.hand_back(b, sim.t)
    sim.restore(initial)
