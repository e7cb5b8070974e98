"""The input layer: pointer and key events in, actions out.

`InputLayer.handle(event)` turns one `Pointer` or `Key` event (pixels, y down, wall-clock
seconds) into the actions below; `tisph.window.sandbox.Sandbox.apply` does the ones that
touch the simulation, the viewer the others. Nothing here needs a window, so the tests
drive the same logic the window runs.

In 2D: the left button on a body holds it and drags it along its axis (the body follows
at the solver's speed cap, within its travel; released, it holds still; `g` hands it back
to its law); the left button elsewhere pushes the water along the drag, the right button
pulls it towards the pointer (the brush). In 3D the left button orbits the camera and the
right one zooms (no brush, no drag). Presses on the HUD or the panel belong to the panel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

PUSH, PULL = 1, 2  # brush modes (the live parameter brush.mode)
VELOCITY_TAU = 0.06  # s of wall time: the pointer's velocity is smoothed over about this
HIT_MARGIN_PX = 4  # a body is hit this close to its box (thin gates)


# ------------------------------------------------------------------ events
@dataclass(frozen=True)
class Pointer:
    """A pointer event: kind 'press', 'move' or 'release', at pixel (x, y) (y down), button
    'left' or 'right' (press and release), at wall time t (s)."""

    kind: str
    x: float
    y: float
    button: str | None = None
    t: float = 0.0


@dataclass(frozen=True)
class Key:
    """A key pressed: 'space', 'escape', 'up', 'down', 'left', 'right' or a letter."""

    name: str
    t: float = 0.0


# ------------------------------------------------------------------ actions
@dataclass(frozen=True)
class BrushAt:
    """The brush on at world point `at` in `mode` (PUSH, PULL), the pointer's velocity
    (m per wall second; the sandbox turns it into m per simulated second)."""

    mode: int
    at: tuple
    velocity: tuple


@dataclass(frozen=True)
class BrushOff:
    pass


@dataclass(frozen=True)
class HoldBody:
    """Hold body `body` and move it towards displacement `target` (m along its axis)."""

    body: int
    target: float


@dataclass(frozen=True)
class ReleaseBody:
    """The drag of `body` ended: it holds where it is."""

    body: int


@dataclass(frozen=True)
class HandBack:
    """Every held body returns to its law."""


@dataclass(frozen=True)
class TogglePause:
    pass


@dataclass(frozen=True)
class StepOnce:
    pass


@dataclass(frozen=True)
class Reset:
    pass


@dataclass(frozen=True)
class Rewind:
    """To the rewind mark before (direction -1) or after (+1) now, or to the mark `index`."""

    direction: int = 0
    index: int | None = None


@dataclass(frozen=True)
class SetLive:
    name: str
    value: float


@dataclass(frozen=True)
class Rebuild:
    """Rebuild the simulation at resolution dx and/or sound speed c0 (factor of u_max)."""

    dx: float | None = None
    c0: float | None = None


@dataclass(frozen=True)
class Speed:
    """Faster (+1) or slower (-1) on the ladder of time factors."""

    direction: int


@dataclass(frozen=True)
class Orbit:
    """3D: turn the camera by (azimuth, elevation) radians."""

    azimuth: float
    elevation: float


@dataclass(frozen=True)
class Zoom:
    """3D: zoom by exp(amount)."""

    amount: float


@dataclass(frozen=True)
class SetSpeed:
    """The time factor: slow motion 0.1 .. 1 (real time), or inf (as fast as it can)."""

    value: float


@dataclass(frozen=True)
class WindowAction:
    """An action of the window alone: 'quit', 'screenshot', 'record', 'hud', 'field'
    (cycle the colour), 'realtime' (the real-time switch), 'gif' (record GIF instead of
    MP4); `value` where one is needed."""

    name: str
    value: float | None = None


KEYS = {
    "space": TogglePause(), "n": StepOnce(), "r": Reset(), "g": HandBack(),
    "left": Rewind(-1), "right": Rewind(+1), "up": Speed(+1), "down": Speed(-1),
    "escape": WindowAction("quit"), "q": WindowAction("quit"), "s": WindowAction("screenshot"),
    "v": WindowAction("record"), "h": WindowAction("hud"), "c": WindowAction("field"),
    "t": WindowAction("realtime"),
}
PLACES = {"e": "emitter", "d": "drain"}  # keys that put the emitter / the drain under the pointer and on (2D)


# ------------------------------------------------------------------ the layer
@dataclass
class _Drag:
    kind: str  # 'brush', 'body', 'orbit', 'zoom', 'panel'
    button: str
    x: float
    y: float
    t: float
    world: tuple = ()
    body: int = -1
    start: float = 0.0
    velocity: list = field(default_factory=list)


class InputLayer:
    """Events to actions for one window: `layout` (tisph.window.layout.WindowLayout) says
    where the panel is, `picture` (tisph.render.layout.Layout) maps pixels to the world,
    `bodies()` gives the bodies now (`Sandbox.bodies()`: box, axis, displacement)."""

    def __init__(self, layout, picture, dim: int, bodies=lambda: []):
        self.layout = layout
        self.picture = picture
        self.dim = dim
        self.bodies = bodies
        self.drag: _Drag | None = None
        self.pointer = None  # the last pointer position (pixels), for the brush's ring

    def world(self, x: float, y: float) -> tuple:
        """The world point (2D) under pixel (x, y)."""
        p = self.picture
        return ((x - p.cx) / p.k, (p.cy - y) / p.k)

    def pixels_per_metre(self) -> float:
        return self.picture.k

    def body_at(self, x: float, y: float) -> int | None:
        """The body under pixel (x, y) (within HIT_MARGIN_PX of its box), if any."""
        wx, wy = self.world(x, y)
        m = HIT_MARGIN_PX / self.picture.k
        for b, info in enumerate(self.bodies()):
            lo, hi = info["box"]
            if lo[0] - m <= wx <= hi[0] + m and lo[1] - m <= wy <= hi[1] + m:
                return b
        return None

    def handle(self, ev) -> list:
        """The actions of one event."""
        if isinstance(ev, Key):
            if ev.name in PLACES and self.pointer is not None and self.dim == 2:
                w = self.world(*self.pointer)
                name = PLACES[ev.name]
                return [SetLive(f"{name}.{c}", w[k]) for k, c in enumerate("xy")] + [SetLive(f"{name}.mode", 1.0)]
            a = KEYS.get(ev.name)
            return [a] if a is not None else []
        self.pointer = (ev.x, ev.y)
        if ev.kind == "press":
            return self._press(ev)
        if ev.kind == "move":
            return self._move(ev)
        if ev.kind == "release":
            return self._release(ev)
        raise ValueError(f"unknown pointer event {ev.kind!r}")

    def _press(self, ev) -> list:
        if self.drag is not None:  # a second button during a drag: ignored
            return []
        if self.layout.inside_ui(ev.x, ev.y):
            self.drag = _Drag("panel", ev.button, ev.x, ev.y, ev.t)
            return []
        if self.dim == 3:
            self.drag = _Drag("orbit" if ev.button == "left" else "zoom", ev.button, ev.x, ev.y, ev.t)
            return []
        if self.dim != 2:
            return []
        w = self.world(ev.x, ev.y)
        if ev.button == "left":
            b = self.body_at(ev.x, ev.y)
            if b is not None:
                info = self.bodies()[b]
                self.drag = _Drag("body", ev.button, ev.x, ev.y, ev.t, w, b, info["at"])
                return [HoldBody(b, info["at"])]
        mode = PUSH if ev.button == "left" else PULL
        self.drag = _Drag("brush", ev.button, ev.x, ev.y, ev.t, w, velocity=[0.0, 0.0])
        return [BrushAt(mode, w, (0.0, 0.0))]

    def _move(self, ev) -> list:
        d = self.drag
        if d is None or d.kind == "panel":
            return []
        if d.kind == "orbit":
            a = Orbit(-3.0 * (ev.x - d.x) / self.layout.W, 3.0 * (ev.y - d.y) / self.layout.H)
            d.x, d.y = ev.x, ev.y
            return [a]
        if d.kind == "zoom":
            a = Zoom(2.0 * (ev.y - d.y) / self.layout.H)
            d.x, d.y = ev.x, ev.y
            return [a]
        w = self.world(ev.x, ev.y)
        if d.kind == "body":
            ax = self.bodies()[d.body]["axis"]
            return [HoldBody(d.body, d.start + (w[ax] - d.world[ax]))]
        # the brush: the pointer's velocity, smoothed over VELOCITY_TAU of wall time
        dt = ev.t - d.t
        if dt > 0:
            a = 1.0 - math.exp(-dt / VELOCITY_TAU)
            raw = [(w[k] - d.world[k]) / dt for k in range(2)]
            d.velocity = [(1 - a) * d.velocity[k] + a * raw[k] for k in range(2)]
            d.world, d.t = w, ev.t
        mode = PUSH if d.button == "left" else PULL
        return [BrushAt(mode, w, tuple(d.velocity))]

    def _release(self, ev) -> list:
        d = self.drag
        if d is None or ev.button != d.button:
            return []
        self.drag = None
        if d.kind == "brush":
            return [BrushOff()]
        if d.kind == "body":
            return [ReleaseBody(d.body)]
        return []

    def brushing(self) -> bool:
        return self.drag is not None and self.drag.kind == "brush"
