"""Run-time guard rails: a cheap check at every output interval that stops a run which
blows up, with a one-line reason, instead of letting it write garbage.

The check reads the output-time diagnostics (one device-side reduction, no per-step host
copy). Bounds, stated once here:
- every value finite; no particle outside the domain (above its top, against gravity, a splash
  is in the air and comes back: not lost); no fluid centre inside a wall or body;
- max compression rho/rho0 - 1 <= 0.5 (WCSPH is built for ~1%; 50% means a particle is
  being crushed, pressure ~ 16 B, and the run is no longer meaningful);
- max speed <= 3 max(u_ref, u_pour) + the fastest body speed, u_ref = max(sqrt(2 g H), |v0|),
  u_pour the speed of poured water after its fall (tisph.scene.derived.pour_speed): no free-
  surface flow driven by gravity or the initial velocity gets faster than sqrt(2 g H);
  splashes stay below 2-3 times that (the reference gate run peaks at 10.7 m/s against a
  bound of 13.7 m/s).
Tension (rho < rho0) is not bounded: the Tait EOS caps it at -B, and isolated splash
particles legitimately keep a low density under the continuity equation.
"""

from __future__ import annotations

import math

import numpy as np

from ..sph.particles import Kind

MAX_COMPRESSION = 0.5
SPEED_FACTOR = 3.0


class Guard:
    def __init__(self, scene):
        d = scene.derived
        self.max_speed = SPEED_FACTOR * max(d.u_ref, d.u_pour, 1e-9) + d.u_body
        self.max_compression = MAX_COMPRESSION
        self.domain = d.domain

    def bounds(self) -> dict:
        return {"max_speed": self.max_speed, "max_compression": self.max_compression}

    def check(self, d: dict) -> str | None:
        """The first violated invariant as 'what (value vs bound)', or None."""
        if d["nonfinite"]:
            return f"{d['nonfinite']} particles with non-finite position, velocity or density"
        if not (math.isfinite(d["max_speed"]) and math.isfinite(d["max_density_error"])):
            return "non-finite diagnostics"
        if d["lost"]:
            return f"{d['lost']} particles left the domain"
        if d["inside_solid"]:
            return f"{d['inside_solid']} fluid particles inside a wall or body"
        if d["max_compression"] > self.max_compression:
            return f"compression rho/rho0 - 1 = {d['max_compression']:.3g} above the bound {self.max_compression:g}"
        if d["max_speed"] > self.max_speed:
            return f"speed {d['max_speed']:.4g} m/s above the bound {self.max_speed:.4g} m/s"
        return None

    def culprit(self, sim, reason: str) -> str:
        """Name the particle behind a failed check (host copy: only on failure)."""
        st = sim.state()
        f = st["kind"] == Kind.FLUID
        ids, x, v, rho = st["id"][f], st["x"][f], st["v"][f], st["rho"][f]
        bad = ~np.isfinite(np.concatenate([x, v, rho[:, None]], axis=1)).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
        elif "left the domain" in reason:
            lo, hi = np.array(self.domain.min), np.array(self.domain.max)
            g = np.asarray(sim.constants.g, dtype=float)  # above the top (against gravity) is not lost
            k = int(np.argmax((((x < lo) & (g <= 0.0)) | ((x > hi) & (g >= 0.0))).any(axis=1)))
        elif "compression" in reason:
            k = int(np.argmax(rho))
        elif "speed" in reason:
            k = int(np.argmax(np.linalg.norm(v, axis=1)))
        else:
            return ""
        return f"particle {int(ids[k])} at ({', '.join(f'{c:.4g}' for c in x[k])})"
