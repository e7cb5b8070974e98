"""Boundaries and motion laws: particle lattices for fluid, walls and moving bodies.

Motion laws are data (tables or named ramps), never code. Each law's `evaluate(t)` is
plain arithmetic that runs both in Python (checks, rendering, tests) and, wrapped as
`ti_evaluate`, inside Taichi kernels, so host and device use one definition. It returns
the displacement along the body's axis and its analytic first and second derivatives.
"""


import itertools
import math

import numpy as np
import taichi as ti


@ti.data_oriented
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

    ti_evaluate = ti.func(evaluate)


@ti.data_oriented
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

    ti_evaluate = ti.func(evaluate)


@ti.data_oriented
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

    ti_evaluate = ti.func(evaluate)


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


# ---------------------------------------------------------------- particle lattices
def lattice(lo, hi, dx: float) -> np.ndarray:
    """Particle centres lo + (k + 1/2) dx filling the box [lo, hi]; dimension-generic.

    Ordered with the *last* coordinate fastest (column by column from the bottom-left in
    2D), which gives the paper's particle numbering.
    """
    # A partial layer is dropped: every particle's cell of volume dx^dim lies in the box.
    counts = [max(0, int(math.floor((h - l) / dx + 1e-6))) for l, h in zip(lo, hi)]
    axes = [l + (np.arange(n) + 0.5) * dx for l, n in zip(lo, counts)]
    if any(n == 0 for n in counts):
        return np.zeros((0, len(lo)))
    grids = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


def tank_solid_boxes(lo, hi, layers: int, dx: float, open_top: bool):
    """The solid slabs of a tank whose fluid interior is [lo, hi]; the top stays open
    unless `open_top` is false. Returned as (lo, hi) boxes that do not overlap."""
    dim = len(lo)
    t = layers * dx
    outer_lo = [l - t for l in lo]
    outer_hi = [h + t for h in hi]
    if open_top:
        outer_hi[dim - 1] = hi[dim - 1]
    boxes = []
    # Peel the outer box axis by axis: each axis contributes a low and a high slab that
    # span the interior range on the axes already peeled and the outer range on the rest.
    cur_lo, cur_hi = list(outer_lo), list(outer_hi)
    for d in range(dim):
        for side in ("lo", "hi"):
            if side == "hi" and d == dim - 1 and open_top:
                continue
            b_lo, b_hi = list(cur_lo), list(cur_hi)
            if side == "lo":
                b_lo[d], b_hi[d] = outer_lo[d], lo[d]
            else:
                b_lo[d], b_hi[d] = hi[d], outer_hi[d]
            boxes.append((b_lo, b_hi))
        cur_lo[d], cur_hi[d] = lo[d], hi[d]
    return boxes


def solid_particles(boxes, dx: float) -> np.ndarray:
    parts = [lattice(lo, hi, dx) for lo, hi in boxes]
    parts = [p for p in parts if len(p)]
    if not parts:
        return np.zeros((0, len(boxes[0][0]) if boxes else 0))
    return np.concatenate(parts, axis=0)


def boxes_overlap(a, b, tol: float) -> bool:
    """True when the open boxes a and b share a volume thicker than tol on every axis."""
    return all(min(ah, bh) - max(al, bl) > tol for al, ah, bl, bh in zip(a[0], a[1], b[0], b[1]))


def box_contains(outer, inner, tol: float) -> bool:
    return all(ol - tol <= il and ih <= oh + tol for ol, oh, il, ih in zip(outer[0], outer[1], inner[0], inner[1]))


def corners(lo, hi):
    return [list(c) for c in itertools.product(*zip(lo, hi))]
