"""Particle state: kinds, the initial particles of a scene, and the fields that hold them.

Particles are stored fluid first, then fixed-wall particles, then moving-body particles
(so a kind test is an index test), structure-of-arrays in Taichi fields registered by
name: outputs and restart snapshots find every field by its name.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from ..scene import geometry
from .. import device
from ..device import ti


class Kind(IntEnum):
    """Particle kinds, as stored in the `kind` field and in snapshots."""

    FLUID = 0
    WALL = 1
    BODY = 2
    RESERVE = 3  # a fluid slot not in use (tisph.sph.pour): stored with the fluid, in no pass


def hydrostatic_pressure(pts, block, g, rho0) -> np.ndarray:
    """p = rho0 g . (x - x_s), x_s on the block face that gravity points away from, >= 0."""
    g = np.asarray(g, dtype=float)
    surface = np.where(g < 0, np.array(block.max), np.array(block.min))
    return np.maximum(rho0 * ((pts - surface) @ g), 0.0)


def initial_particles(scene, eos_density) -> dict:
    """Positions, velocities, densities, pressures, kinds, body ids and 1-based ids of all
    particles at t = 0, as numpy arrays. Fluid blocks start at rest pressure (`zero`) or in
    hydrostatic balance under gravity (`hydrostatic`, the default), with the density of
    that pressure from the EOS (`eos_density(p)`). The reserve's slots (Kind.RESERVE, at rest
    at rho0) follow the initial fluid."""
    dx, dim = scene.dx, scene.dim
    rho0 = scene.physics.rho0
    g = np.array(scene.gravity, dtype=float)
    xs, vs, kinds, bodies, rhos, ps = [], [], [], [], [], []
    for f in scene.fluids:
        pts = geometry.lattice(f.min, f.max, dx)
        xs.append(pts)
        vs.append(np.tile(np.array(f.velocity), (len(pts), 1)))
        if f.pressure == "hydrostatic" and np.any(g != 0):
            p = hydrostatic_pressure(pts, f, g, rho0)
        else:
            p = np.zeros(len(pts))
        ps.append(p)
        rhos.append(eos_density(p))
        kinds.append(np.full(len(pts), Kind.FLUID))
        bodies.append(np.full(len(pts), -1))
    n_reserve = scene.derived.n_reserve
    if n_reserve:  # the reserve's slots, after the initial fluid, at the domain's lower corner
        xs.append(np.tile(np.array(scene.derived.domain.min, dtype=float), (n_reserve, 1)))
        vs.append(np.zeros((n_reserve, dim)))
        ps.append(np.zeros(n_reserve))
        rhos.append(eos_density(np.zeros(n_reserve)))
        kinds.append(np.full(n_reserve, Kind.RESERVE))
        bodies.append(np.full(n_reserve, -1))
    for w in scene.walls:
        pts = geometry.solid_particles(geometry.wall_boxes(w, dx), dx)
        xs.append(pts)
        kinds.append(np.full(len(pts), Kind.WALL))
        bodies.append(np.full(len(pts), -1))
    for k, b in enumerate(scene.bodies):
        pts = geometry.solid_lattice(b.min, b.max, dx)
        xs.append(pts)
        kinds.append(np.full(len(pts), Kind.BODY))
        bodies.append(np.full(len(pts), k))
    x = np.concatenate(xs).reshape(-1, dim)
    n, nf = len(x), sum(len(p) for p in ps)
    v = np.zeros((n, dim))
    v[:nf] = np.concatenate(vs).reshape(-1, dim)
    rho = np.full(n, rho0)
    rho[:nf] = np.concatenate(rhos)
    p = np.zeros(n)
    p[:nf] = np.concatenate(ps)
    return dict(x=x, v=v, rho=rho, p=p, kind=np.concatenate(kinds).astype(np.int32), body=np.concatenate(bodies),
                id=np.arange(1, n + 1))


# Bytes of one component of each field type (Taichi and numpy alike).
ITEMSIZE = {"f32": 4, "i32": 4, "f64": 8, "i64": 8, "u8": 1}

# The core particle fields, declared once: (name, components, type); "dim" = a vector of
# dim components. `Particles` allocates exactly these, and tisph.run.footprint sizes them.
CORE_FIELDS = (("x", "dim", "f32"), ("v", "dim", "f32"), ("a", "dim", "f32"), ("x0", "dim", "f32"),
               ("v_prev", "dim", "f32"), ("rho", 1, "f32"), ("p", 1, "f32"), ("drho", 1, "f32"),
               ("rho_prev", 1, "f32"), ("p_rho2", 1, "f32"), ("kind", 1, "i32"), ("body_id", 1, "i32"),
               ("pid", 1, "i32"))


def scratch_fields(fields) -> tuple:
    """The scratch fields `Particles.finalize` allocates for reordering: one per distinct
    (components, type) among `fields`."""
    return tuple(("scratch", c, t) for c, t in sorted({(str(c), t) for _, c, t in fields}))


def components(comps, dim: int) -> int:
    return dim if comps == "dim" else int(comps)


def fields_bytes(n: int, dim: int, fields) -> int:
    """Bytes of per-particle fields [(name, components, type), ...] for n particles."""
    return sum(n * components(c, dim) * ITEMSIZE[t] for _, c, t in fields)


# What `initial_particles` returns (numpy): x, v float64 vectors; rho, p float64; kind
# int32; body, id int64. Building it (lattices, then concatenation) holds about twice
# that at its peak (measured: 137 MB of resident growth for 73 MB of arrays, gate, 1.1 M).
INITIAL_ARRAYS = (("x", "dim", "f64"), ("v", "dim", "f64"), ("rho", 1, "f64"), ("p", 1, "f64"),
                  ("kind", 1, "i32"), ("body", 1, "i64"), ("id", 1, "i64"))
INITIAL_PEAK_FACTOR = 2.0

# The arrays of the state (Simulation.state: these with t, id, kind and m) and of a restart
# snapshot (Simulation.snapshot_arrays: the state, the stored rates, each effect field and
# the scalars below), declared once.
STATE_FIELDS = ("x", "v", "rho", "p")
RATE_FIELDS = ("a", "drho")
SNAPSHOT_ARRAYS = ((("id", 1, "i64"), ("kind", 1, "i32"), ("m", 1, "f32"))
                   + tuple(spec for spec in CORE_FIELDS if spec[0] in STATE_FIELDS + RATE_FIELDS))
SNAPSHOT_SCALARS = ("t", "t_host", "steps", "launches", "corrections")  # not per particle
SNAPSHOT_SCALAR_PREFIXES = ("clock.", "bodies.", "pour.")  # the device clock, the bodies' work, the reserve's book


class Particles:
    """The particle fields of one simulation, by name. Core fields (SI units):
    x, v, a (m, m/s, m/s^2), x0 (initial position), v_prev (velocity at the step start),
    rho, rho_prev, drho (kg/m^d, its rate), p (Pa), p_rho2 (p/rho^2), kind, body_id, and
    pid (the particle's id - 1: the fluid is kept in cell order, tisph.sph.neighbours).
    Effects add theirs with `add(name, ...)`."""

    CORE = tuple(name for name, _, _ in CORE_FIELDS)

    def __init__(self, fields_builder, n: int, dim: int, reserve: bool = False):
        self.n, self.dim = n, dim
        self.reserve = bool(reserve)  # fluid slots may be out of use (Kind.RESERVE)
        self._fb = fields_builder
        self.fields: dict = {}
        self._specs: dict = {}  # name -> (dtype, components or None)
        self._scratch: dict = {}
        self._io_kernels: dict = {}
        for name, comps, typ in CORE_FIELDS:
            self._new(name, getattr(ti, typ), dim if comps == "dim" else None)

    @device.func
    def active(self, i):
        """Fluid slot i holds water (not a reserve slot); constant True without a reserve, so
        a scene without one compiles no test."""
        on = True
        if ti.static(self.reserve):
            on = self.kind[i] == 0  # Kind.FLUID
        return on

    def _new(self, name, dtype, n):
        f = ti.field(dtype) if n is None else ti.Vector.field(n, dtype)
        self._fb.dense(ti.i, self.n).place(f)
        self.fields[name] = f
        self._specs[name] = (dtype, n)
        setattr(self, name, f)
        return f

    def add(self, name: str, dtype=None, n: int | None = None):
        """A per-particle field named `name` (scalar, or a vector of n components)."""
        if self._fb is None:
            raise RuntimeError("particle fields can only be added while the Simulation is built")
        if name in self.fields:
            raise ValueError(f"particle field {name!r} exists already")
        return self._new(name, dtype or ti.f32, n)

    def finalize(self):
        """Allocate one scratch field per kind of field (for reordering); no field after this."""
        # In the order the specs first appear (a set's order changes from process to process
        # with Python's hash seed, and the fields' layout is part of every kernel's key in
        # Taichi's offline cache: each process would compile every kernel again).
        for spec in dict.fromkeys(self._specs.values()):
            dtype, n = spec
            f = ti.field(dtype) if n is None else ti.Vector.field(n, dtype)
            self._fb.dense(ti.i, self.n).place(f)
            self._scratch[spec] = f
        self._fb = None

    # -- host copies: one kernel per set of fields (Taichi's to_numpy/from_numpy compile and
    # launch one per field: for the gate scene 20 of them, 3 s of its compile, cold cache)
    def read(self, names) -> dict:
        """{name: numpy array} of the fields `names`, as `to_numpy` gives them."""
        names = tuple(names)
        get, _, layout, width = self._io(names)
        b32, bi = self._blocks(width)
        get(b32, bi)
        out = {}
        for name, is_int, col, comps in layout:
            block = bi if is_int else b32
            out[name] = np.ascontiguousarray(block[:, col] if comps is None else block[:, col:col + comps])
        return out

    def write(self, arrays: dict) -> None:
        """Set the fields named in `arrays` from numpy arrays shaped as `to_numpy` gives them."""
        names = tuple(arrays)
        _, put, layout, width = self._io(names)
        b32, bi = self._blocks(width)
        for name, is_int, col, comps in layout:
            block = bi if is_int else b32
            a = np.asarray(arrays[name])
            if a.shape != ((self.n,) if comps is None else (self.n, comps)):
                raise ValueError(f"particle field {name!r}: shape {a.shape}, expected {self.n} rows"
                                 + ("" if comps is None else f" of {comps}"))
            if comps is None:
                block[:, col] = a
            else:
                block[:, col:col + comps] = a
        put(b32, bi)

    def _blocks(self, width):
        """The float32 and int32 host arrays of a copy (one column at least)."""
        return (np.zeros((self.n, max(width[0], 1)), np.float32),
                np.zeros((self.n, max(width[1], 1)), np.int32))

    def effect_fields(self) -> tuple:
        """Names of the fields the effects added (all but the core ones)."""
        return tuple(n for n in self.fields if n not in self.CORE)

    def _io(self, names: tuple):
        if names in self._io_kernels:
            return self._io_kernels[names]
        layout, width = [], [0, 0]
        for name in names:
            dtype, comps = self._specs[name]
            if dtype not in (ti.f32, ti.i32):
                raise TypeError(f"particle field {name!r}: {dtype} (read/write copy f32 and i32 fields)")
            is_int = dtype == ti.i32
            layout.append((name, is_int, width[is_int], comps))
            width[is_int] += 1 if comps is None else comps
        fields = tuple(self.fields[name] for name in names)
        plan = tuple((is_int, col, -1 if comps is None else comps) for _, is_int, col, comps in layout)
        n = self.n
        arr32 = ti.types.ndarray(dtype=ti.f32, ndim=2)
        arri = ti.types.ndarray(dtype=ti.i32, ndim=2)

        def get(b32, bi):
            for i in range(n):
                for q in ti.static(range(len(fields))):
                    is_int, col, comps = ti.static(plan[q])
                    if ti.static(comps < 0):
                        if ti.static(is_int):
                            bi[i, col] = fields[q][i]
                        else:
                            b32[i, col] = fields[q][i]
                    else:
                        for c in ti.static(range(comps)):
                            b32[i, col + c] = fields[q][i][c]

        def put(b32, bi):
            for i in range(n):
                for q in ti.static(range(len(fields))):
                    is_int, col, comps = ti.static(plan[q])
                    if ti.static(comps < 0):
                        if ti.static(is_int):
                            fields[q][i] = bi[i, col]
                        else:
                            fields[q][i] = b32[i, col]
                    else:
                        for c in ti.static(range(comps)):
                            fields[q][i][c] = b32[i, col + c]

        get.__annotations__ = put.__annotations__ = {"b32": arr32, "bi": arri}
        self._io_kernels[names] = (ti.kernel(get), ti.kernel(put), layout, width)
        return self._io_kernels[names]

    def scratches(self) -> tuple:
        """The scratch fields `finalize` allocated, one per kind of field."""
        return tuple(self._scratch.values())

    def scratch(self, f):
        """The scratch field of f's kind (type and components): for a particle field, or a
        per-particle field held elsewhere (the neighbour lists' count, row and positions)."""
        return self._scratch[(f.dtype, getattr(f, "n", None))]
