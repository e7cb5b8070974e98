"""Quantities derived from a scene, each computed in one place: smoothing length, mass,
the reference speeds and the sound speed, the EOS constant, the time-step law, particle
counts and the domain. Plain Python (no Taichi at import); `stable_dt` also runs on the
device (tisph.device.function)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import geometry, motion
from ..device import ti
from .effects import every_family, scene_no_slip, scene_viscosity

CFL_MAX = 0.25  # measured: cfl 0.3 with a stiff EOS (c0 = 40 sqrt(gH)) created 20% energy, 0.4 blew up
C0_FACTOR = 10.0  # c0 = C0_FACTOR x the largest expected speed: density errors ~ (u/c0)^2 ~ 1 %
# The diagnostics (and series.csv columns) of a scene with a reserve (tisph.sph.pour): active
# fluid particles, those left in the reserve, the active fluid's mass, the mass and the
# mechanical energy the sources brought and the sinks took away (per metre of depth in 2D).
POUR_COLUMNS = ("fluid_count", "reserve", "fluid_mass", "emitted_mass", "drained_mass", "emitted_energy",
                "drained_energy")


def stable_dt(cfl: ti.template(), h: ti.template(), c0: ti.template(), v_max, a_max, nu: ti.template()):
    """dt = cfl * min(h/(c0 + |v|max), sqrt(h/|a|max), h^2/(2 nu)): acoustic, force and
    viscous limits (Monaghan 1992; Morris et al. 1997). Host and device (cfl, h, c0, nu are
    compile-time constants there)."""
    dt = cfl * h / (c0 + v_max)
    if a_max > 0.0:
        dt = ti.min(dt, cfl * ti.sqrt(h / a_max))
    if ti.static(nu > 0.0):
        dt = ti.min(dt, 0.5 * cfl * h * h / nu)
    return dt


def column_height(scene) -> float:
    """Tallest water column, measured along gravity (0 without gravity)."""
    g = np.array(scene.gravity, dtype=float)
    gnorm = float(np.linalg.norm(g))
    if gnorm == 0:
        return 0.0
    ghat = -g / gnorm
    return max((float(np.dot(np.array(f.max) - np.array(f.min), np.abs(ghat))) for f in scene.fluids), default=0.0)


def source_particles(scene, source, until: float) -> float:
    """Particles a source emits from its t0 to min(t1, until): rate / dx^dim per second."""
    t1 = until if source.t1 is None else min(source.t1, until)
    return max(0.0, t1 - source.t0) * source.rate / scene.dx ** scene.dim


def reserve_size(scene) -> int:
    """The reserve: the scene's `reserve`, or what its sources emit over their times (to
    end_time for a source without t1); 0 without sources."""
    if scene.reserve is not None:
        return int(scene.reserve)
    return sum(math.ceil(source_particles(scene, q, scene.end_time) - 1e-6) for q in scene.sources)


def pour_speed(scene) -> float:
    """The fastest speed poured water reaches: a source's speed after falling from its
    centre to the lowest point of the scene's fluid and walls, sqrt(|v|^2 + 2 |g| dz)
    (energy conservation; dz >= 0 measured along gravity); 0 without sources."""
    g = np.array(scene.gravity, dtype=float)
    gnorm = float(np.linalg.norm(g))
    boxes = [(f.min, f.max) for f in scene.fluids] + [bx for w in scene.walls for bx in geometry.wall_boxes(w, scene.dx)]
    lows = [p for lo, hi in boxes for p in geometry.corners(lo, hi)]
    speed = 0.0
    for q in scene.sources:
        drop = 0.0
        if gnorm > 0 and lows:
            ghat = g / gnorm
            drop = max(0.0, max(float(np.dot(np.array(p) - np.array(q.at), ghat)) for p in lows))
        speed = max(speed, math.sqrt(float(np.dot(q.velocity, q.velocity)) + 2.0 * gnorm * drop))
    return speed


def body_driving_speed(scene, body, samples: int = 2001) -> float:
    """Largest speed at which `body` can drive the water: the speed of its leading face (the
    face whose outward normal points along the motion) at the times, sampled over
    [0, end_time], when that face moves into water. It does when
      - motion along gravity: the leading face lies below the highest initial free surface
        (a face above the water, such as the top of a lifted gate, pushes only air);
      - motion across gravity: part of the body lies below that surface and an initial
        fluid block lies on the leading side (a plate moving away from the water does not
        push it).
    Faces parallel to the motion slide along the water and drive it only through a no-slip
    viscous term: with one (an effect whose declaration says `no_slip`), or without gravity or with gravity not
    along an axis (no free surface to compare with), the body's full speed counts.
    c0 = 10 x this speed keeps the Mach number <= 0.1 where a body pushes water, so that
    its density error ~ (u/c0)^2 stays near 1 % (Monaghan 1994, J. Comput. Phys. 110, 399).
    """
    law = motion.make_law(body.motion)
    a = "xyz".index(body.motion.axis)
    ts = np.linspace(0.0, max(scene.end_time, 1e-9), samples)
    pv = np.array([law.evaluate(float(t))[:2] for t in ts], dtype=float)
    disp, vel = pv[:, 0], pv[:, 1]
    g = np.array(scene.gravity, dtype=float)
    axes = np.nonzero(g)[0]
    if scene_no_slip(scene) or len(axes) != 1:
        return float(np.max(np.abs(vel)))
    v_ax = int(axes[0])
    up = -1.0 if g[v_ax] > 0 else 1.0  # sign of "up" along the vertical axis
    # Heights are measured as up * coordinate; the highest initial free surface:
    level = max((max(up * f.min[v_ax], up * f.max[v_ax]) for f in scene.fluids), default=-math.inf)
    tol = 1e-9
    speed = 0.0
    for d, u in zip(disp, vel):
        if u == 0.0:
            continue
        lo, hi = body.min[a] + d, body.max[a] + d
        if a == v_ax:
            rising = u * up > 0
            face = max(up * lo, up * hi) if rising else min(up * lo, up * hi)  # leading face height
            pushes = face < level - tol or (not rising and face <= level + tol)
        else:
            bottom = min(up * body.min[v_ax], up * body.max[v_ax])
            face = hi if u > 0 else lo
            ahead = any((f.max[a] > face + tol) if u > 0 else (f.min[a] < face - tol) for f in scene.fluids)
            pushes = bottom < level - tol and ahead
        if pushes:
            speed = max(speed, abs(float(u)))
    return speed


@dataclass(frozen=True)
class Derived:
    h: float
    radius: float
    mass: float
    c0: float
    B: float
    n_fluid_blocks: tuple
    n_fluid: int
    n_wall: int
    n_body: int
    n_reserve: int  # fluid slots beyond the initial fluid (reserve_size)
    track_ids: tuple  # output.track resolved to 1-based fluid ids
    H: float  # tallest column along gravity
    u_ref: float  # max(sqrt(2 g H), |v0|): the fastest flow gravity or the start can make
    u_body: float  # fastest body speed over the run (the guard's speed bound)
    u_drive: float  # fastest speed at which a body face moves into water (body_driving_speed)
    u_pour: float  # fastest speed of poured water (pour_speed)
    u_max: float  # max(u_ref, u_drive, u_pour): the speeds c0 is set for
    nu: float  # kinematic viscosity of the enabled effects (for the viscous limit)
    dt_acoustic: float
    dt_force: float
    dt_viscous: float
    dt: float
    domain: "Box"  # noqa: F821

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items() if k != "domain"} | {
            "domain": {"min": list(self.domain.min), "max": list(self.domain.max)}
        }


def derive(scene, err, box_type):
    """The Derived quantities of a validated scene; problems found go to err(key, message)."""
    dim, dx, ph = scene.dim, scene.dx, scene.physics
    h = ph.h_factor * dx
    mass = ph.rho0 * dx**dim
    gnorm = float(np.linalg.norm(np.array(scene.gravity)))
    # Counted, not built: a scene with 1e9 particles is checked (and refused) in microseconds.
    n_blocks = tuple(geometry.lattice_count(f.min, f.max, dx) for f in scene.fluids)
    n_fluid = sum(n_blocks)
    n_wall = sum(geometry.solid_count(geometry.wall_boxes(w, dx), dx) for w in scene.walls)
    n_body = sum(geometry.solid_count([(b.min, b.max)], dx) for b in scene.bodies)
    H = column_height(scene)
    u_grav = math.sqrt(2.0 * gnorm * H)
    u_init = max((float(np.linalg.norm(f.velocity)) for f in scene.fluids), default=0.0)
    u_ref = max(u_grav, u_init)
    u_body = max([motion.law_speed_bound(motion.make_law(b.motion), scene.end_time) for b in scene.bodies] or [0.0])
    u_drive = max([body_driving_speed(scene, b) for b in scene.bodies] or [0.0])
    u_pour = pour_speed(scene)
    # The speeds the water can reach: the free fall from the tallest column, the initial
    # velocity, a body's speed only where it drives the water (body_driving_speed), and
    # poured water's (pour_speed).
    u_max = max(u_grav, u_init, u_drive, u_pour)
    c0 = ph.c0 if ph.c0 is not None else C0_FACTOR * u_max
    B = c0 * c0 * ph.rho0 / ph.gamma
    cfl = scene.time.cfl
    nu = scene_viscosity(scene, h, c0)
    dt_ac = float(stable_dt(cfl, h, c0, u_max, 0.0, 0.0))
    dt_f = cfl * math.sqrt(h / gnorm) if gnorm > 0 else math.inf
    dt_v = 0.5 * cfl * h * h / nu if nu > 0 else math.inf
    dt_lim = min(dt_ac, dt_f, dt_v)
    if scene.time.dt is not None:
        limit = float(stable_dt(CFL_MAX, h, c0, u_max, gnorm, nu))
        if scene.time.dt > limit:
            err("time.dt", f"{scene.time.dt:g} s is above the stability limit {limit:.4g} s"
                           f" (acoustic CFL {CFL_MAX} h/(c0 + u_max) with h = {h:g} m, c0 = {c0:g} m/s)"
                           f" (allowed: (0, {limit:.4g}])")
    blocks = [(f.min, f.max) for f in scene.fluids]
    track_ids = tuple(t if isinstance(t, int) else geometry.nearest_lattice_id(blocks, dx, t) for t in scene.output.track)
    for k, tid in enumerate(track_ids):
        if tid > n_fluid:
            err(f"output.track[{k}]", f"id {tid} does not exist (allowed: 1..{n_fluid})")
    # Domain: given, or the bounding box of all geometry (bodies over their travel) + 4 cells.
    boxes = [(list(f.min), list(f.max)) for f in scene.fluids]
    for w in scene.walls:
        boxes += geometry.wall_boxes(w, dx)
    for b in scene.bodies:
        boxes.append(motion.travel_box(b, scene.end_time))
    if scene.domain.min is not None:
        dom = box_type(tuple(scene.domain.min), tuple(scene.domain.max))
    else:
        margin = 4 * 2.0 * h
        lo = [min(bx[0][d] for bx in boxes) - margin for d in range(dim)]
        hi = [max(bx[1][d] for bx in boxes) + margin for d in range(dim)]
        # Splashes rise above open tanks: leave half the geometry's height above it.
        hi[dim - 1] += 0.5 * (hi[dim - 1] - lo[dim - 1])
        dom = box_type(tuple(lo), tuple(hi))
    for k, gpos in enumerate(scene.output.gauges):
        for d, v in enumerate(gpos):
            if not dom.min[d] <= v <= dom.max[d]:
                err(f"output.gauges[{k}]", f"position {list(gpos)} lies outside the domain")
    return Derived(h=h, radius=2.0 * h, mass=mass, c0=c0, B=B, n_fluid_blocks=n_blocks, n_fluid=n_fluid,
                   n_wall=n_wall, n_body=n_body, n_reserve=reserve_size(scene), track_ids=track_ids, H=H, u_ref=u_ref,
                   u_body=u_body, u_drive=u_drive, u_pour=u_pour, u_max=u_max,
                   nu=nu,
                   dt_acoustic=dt_ac, dt_force=dt_f, dt_viscous=dt_v,
                   dt=scene.time.dt if scene.time.dt is not None else dt_lim, domain=dom)


def _fmt(v) -> str:
    return ", ".join(f"{x:g}" for x in v)


def warnings(scene) -> list[str]:
    """Parameters known to cause trouble (the scene is still valid); `tisph check` prints them:
    each effect family's (its declaration's `warnings`), the scene's own, then each family's
    about water under gravity (`still_water_warnings`)."""
    families = every_family(scene)
    out = [w for decl, params in families for w in decl.warnings(scene, params)]
    d = scene.derived
    if d.c0 < C0_FACTOR * d.u_max * 0.999:
        out.append(f"c0 = {d.c0:.3g} m/s is below {C0_FACTOR:g} x u_max = {C0_FACTOR * d.u_max:.3g} m/s:"
                   " density errors above 1% are expected")
    if scene.physics.density == "summation":
        out.append("plain summation density underestimates density at free surfaces; pressure is clipped at 0")
    for k, (b, given) in enumerate(zip(scene.bodies, scene.raw.get("body", []))):
        grown = [d for d in range(scene.dim) if b.max[d] - b.min[d] > given["max"][d] - given["min"][d] + 1e-12]
        if grown:
            out.append(f"body[{k}] ({b.name}): grown to the kernel support 2h = {2 * d.h:g} m along "
                       + ", ".join("xyz"[g] for g in grown) + f" (thickness = \"support\"): [{_fmt(b.min)}]..[{_fmt(b.max)}]")
    gnorm = float(np.linalg.norm(np.array(scene.gravity, dtype=float)))
    if gnorm > 0 and d.H > 0:
        t_ref = math.sqrt(d.H / gnorm)
        out += [w for decl, params in families for w in decl.still_water_warnings(scene, params, t_ref)]
    return out
