"""Prescribed motion: the laws a body follows and where the bodies are at a given time.

Motion laws are data (tables or named ramps), never code. Each law's `evaluate(t)` is
plain arithmetic that runs both in Python (checks, rendering, tests) and, as
`ti_evaluate`, inside Taichi kernels, so host and device use one definition. It returns
the displacement along the body's axis and its analytic first and second derivatives.

`BodyMotion` holds the bodies' state on the device (displacement, velocity, acceleration
of each body at the current law time) and is the one place that turns it into a body's
offset, box and particle positions. Importing this module does not start Taichi.
"""

from __future__ import annotations

import math

import numpy as np

from . import device
from .device import ScalarBlock, ti


class TableLaw:
    """Piecewise-linear displacement through (t_k, value_k); constant outside the table.

    Velocity is the slope of the segment that holds t (right-continuous at the knots);
    acceleration is zero between knots (the impulses at the knots are not represented).
    """

    def __init__(self, t, value):
        self.t = [float(v) for v in t]
        self.value = [float(v) for v in value]
        self.last = len(self.t) - 1

    def evaluate(self, t):
        pos = self.value[0] * 1.0
        vel = 0.0
        for k in ti.static(range(self.last)):
            if t >= self.t[k] and t < self.t[k + 1]:
                slope = (self.value[k + 1] - self.value[k]) / (self.t[k + 1] - self.t[k])
                pos = self.value[k] + slope * (t - self.t[k])
                vel = slope
        if t >= self.t[self.last]:
            pos = self.value[self.last] * 1.0
        return pos, vel, 0.0

    ti_evaluate = device.func(evaluate)


class RampLaw:
    """Ramp from `start` at t0 to `end` at t1, linear or smoothstep s^2 (3 - 2 s)."""

    def __init__(self, t0, t1, start, end, smooth: bool):
        self.t0, self.t1 = float(t0), float(t1)
        self.start, self.end = float(start), float(end)
        self.smooth = bool(smooth)

    def evaluate(self, t):
        span = self.t1 - self.t0
        s = (t - self.t0) / span
        pos = self.start * 1.0
        vel = 0.0
        acc = 0.0
        if s >= 1.0:
            pos = self.end * 1.0
        elif s > 0.0:
            delta = self.end - self.start
            if ti.static(self.smooth):
                pos = self.start + delta * s * s * (3.0 - 2.0 * s)
                vel = delta * 6.0 * s * (1.0 - s) / span
                acc = delta * (6.0 - 12.0 * s) / (span * span)
            else:
                pos = self.start + delta * s
                vel = delta / span
        return pos, vel, acc

    ti_evaluate = device.func(evaluate)


class SineLaw:
    """offset + amplitude * sin(2 pi t / period + phase), from t = 0 on."""

    def __init__(self, amplitude, period, phase, offset):
        self.amplitude, self.period = float(amplitude), float(period)
        self.phase, self.offset = float(phase), float(offset)

    def evaluate(self, t):
        w = 2.0 * math.pi / self.period
        arg = w * t + self.phase
        pos = self.offset + self.amplitude * ti.sin(arg)
        vel = self.amplitude * w * ti.cos(arg)
        acc = -self.amplitude * w * w * ti.sin(arg)
        return pos, vel, acc

    ti_evaluate = device.func(evaluate)


def make_law(motion) -> TableLaw | RampLaw | SineLaw:
    """Build the law object from a validated `scene.Motion`."""
    if motion.law == "table":
        return TableLaw(motion.t, motion.value)
    if motion.law in ("linear", "smoothstep"):
        return RampLaw(motion.t0, motion.t1, motion.start, motion.end, motion.law == "smoothstep")
    if motion.law == "sine":
        return SineLaw(motion.amplitude, motion.period, motion.phase, motion.offset)
    raise ValueError(f"unknown motion law {motion.law!r}")


def law_speed_bound(law, t_end: float, samples: int = 2001) -> float:
    """Largest |velocity| of a law over [0, t_end], sampled (host side)."""
    ts = np.linspace(0.0, max(t_end, 1e-9), samples)
    return max(abs(law.evaluate(float(t))[1]) for t in ts)


def travel_box(body, t_end: float, samples: int = 2001):
    """Bounding box (lo, hi) of a body over its motion on [0, t_end] (sampled)."""
    law = make_law(body.motion)
    axis = "xyz".index(body.motion.axis)
    ds = [law.evaluate(float(t))[0] for t in np.linspace(0.0, t_end, samples)]
    lo, hi = list(body.min), list(body.max)
    lo[axis] += min(ds)
    hi[axis] += max(ds)
    return lo, hi


class BodyMotion:
    """The moving bodies on the device: each body's displacement, velocity and
    acceleration along its axis at the current law time (`state`), evaluated from its law
    at `speed` (a live time factor) times real time."""

    def __init__(self, scene, solids, fields_builder, speed):
        self.n = len(scene.bodies)
        self.dim = scene.dim
        self.laws = [make_law(b.motion) for b in scene.bodies]
        for law in self.laws:
            device.compile(type(law))
        self.axis = list(solids.body_axis)
        self.boxes = list(solids.bodies)
        self.speed = speed  # 0-d field: the live time factor `body.speed`
        self.state = ti.Struct.field({"pos": ti.f32, "vel": ti.f32, "acc": ti.f32})
        fields_builder.dense(ti.i, max(1, self.n)).place(self.state)
        # Work of the bodies on the fluid: power in the current step, work since t = 0 (J,
        # per metre of depth in 2D).
        self.work = ti.Struct.field({"power": ti.f32, "work": ti.f32})
        fields_builder.place(self.work)
        self.work_io = ScalarBlock(self.work)

    def displacement(self, b: int, tau: float) -> float:
        """Displacement of body b at law time tau (host)."""
        return float(self.laws[b].evaluate(float(tau))[0])

    @device.func
    def evaluate(self, tau):
        """Body states at law time tau; velocity and acceleration scale with the speed factor."""
        speed = self.speed[None]
        for b in ti.static(range(self.n)):
            pos, vel, acc = self.laws[b].ti_evaluate(tau)
            self.state[b].pos = pos
            self.state[b].vel = vel * speed
            self.state[b].acc = acc * speed * speed

    @device.func
    def unit(self, b: ti.template()):
        return ti.Vector.unit(self.dim, self.axis[b], ti.f32)

    @device.func
    def offset(self, b: ti.template()):
        """Displacement vector of body b now."""
        return self.state[b].pos * self.unit(b)

    @device.func
    def velocity(self, b: ti.template()):
        return self.state[b].vel * self.unit(b)

    @device.func
    def box(self, b: ti.template()):
        """Body b's box [lo, hi] now."""
        lo = ti.Vector(self.boxes[b][0], dt=ti.f32) + self.offset(b)
        hi = ti.Vector(self.boxes[b][1], dt=ti.f32) + self.offset(b)
        return lo, hi

    @device.func
    def place(self, i, body_id, x0, x, v):
        """Put body particle i where its body is (position and velocity)."""
        for k in ti.static(range(self.n)):
            if body_id[i] == k:
                x[i] = x0[i] + self.offset(k)
                v[i] = self.velocity(k)

    @device.func
    def acceleration(self, i, body_id):
        """Prescribed acceleration vector of particle i's body (zero for fixed walls)."""
        out = ti.Vector.zero(ti.f32, self.dim)
        for k in ti.static(range(self.n)):
            if body_id[i] == k:
                out = self.state[k].acc * self.unit(k)
        return out
