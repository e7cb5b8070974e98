"""Scene files (TOML): one declaration per parameter, one validating pass, frozen objects.

Every parameter is declared once, on the field of the frozen scene object that holds it
(key = field name, type, default, unit, range or choices, one line of doc;
tisph.scene.params.param); the motion laws' parameters below and the effects' on their
declarations (tisph.scene.effects). The section tables read from these classes drive
validation, the error messages, the defaults, the resolved scene (run.json) and the
generated format reference (`tisph schema`). Loading collects *all* errors before
reporting; each reads `FILE: section.key: what is wrong (allowed: ...)`.
"""

from __future__ import annotations

import copy
import difflib
import math
import tomllib
from dataclasses import dataclass, is_dataclass
from pathlib import Path

from . import geometry
from ..data import scenes_dir
from .derived import CFL_MAX, Derived, derive
from .effects import families
from ..errors import SceneError
from .params import REQUIRED, ROLE, TABLE_HEAD, P, Param, internal, pairs, param, params_of, roles, table, tables_of

SCENES_DIR = scenes_dir()  # assets/scenes (tisph/data/scenes in a wheel)
DENSITY_FORMS = ("continuity", "summation", "shepard")
MOMENTUM_FORMS = ("rho_squared", "rho_product")
KERNEL_NAMES = ("cubic_spline", "wendland_c2")


# ------------------------------------------------------------------ frozen scene objects and their parameters
# A section's table lists the parameters in the order its class body writes them; a
# subclass of Box redeclares min and max (their docs differ) and keeps them first among
# its fields, which is the order of the resolved scene.
@dataclass(frozen=True)
class Box:
    """An axis-aligned box; as `[domain]`, the simulated box."""

    min: tuple = param("vec", None, "m", "lower corner of the simulated box (default: geometry + 4 cells, + half its"
                       " height on top)")
    max: tuple = param("vec", None, "m", "upper corner; a particle that leaves the box is lost (above the top,"
                       " against gravity: a splash in the air, not lost)")


@dataclass(frozen=True)
class Fluid(Box):
    min: tuple = param("vec", unit="m", doc="lower corner of the block filled with fluid particles")
    max: tuple = param("vec", unit="m", doc="upper corner of the block")
    velocity: tuple = param("vec", None, "m/s", "initial velocity (default zero)")
    pressure: str = param("str", "hydrostatic", doc="initial pressure", choices=("hydrostatic", "zero"))


@dataclass(frozen=True)
class Wall(Box):
    kind: str = param("str", doc="tank: walls around [min, max]; box: a solid block", choices=("tank", "box"))
    min: tuple = param("vec", unit="m", doc="tank: fluid side of the walls; box: lower corner")
    max: tuple = param("vec", unit="m", doc="tank: inner upper corner (the wall top); box: upper corner")
    layers: int = param("int", 3, doc="tank: wall thickness in particle layers", lo=1, hi=10)
    open_top: bool = param("bool", True, doc="tank: no lid")


@dataclass(frozen=True)
class Motion:
    """A body's prescribed motion: law, axis and the law's parameters (MOTION_LAWS), read
    as attributes (`motion.t`)."""

    law: str = param("str", doc="prescribed displacement law", choices=("table", "linear", "smoothstep", "sine"))
    axis: str = param("str", doc="direction of motion", choices=("x", "y", "z"))
    params: tuple = pairs(inline=True)  # ((key, value), ...) of the law's parameters

    def __getattr__(self, key):
        for k, v in object.__getattribute__(self, "params"):
            if k == key:
                return v
        raise AttributeError(key)


@dataclass(frozen=True)
class Body(Box):
    name: str = param("str", "", doc="label used in outputs")
    min: tuple = param("vec", unit="m", doc="lower corner of the rigid block at t = 0")
    max: tuple = param("vec", unit="m", doc="upper corner of the rigid block at t = 0")
    thickness: str = param("str", "as_given", doc="as_given: refused where thinner than the kernel support 2h;"
                           " support: grown to 2h where thinner, on the side away from the fluid beside it"
                           " (so that every dx gives a valid scene)", choices=("as_given", "support"))
    motion: Motion = table("motion", Motion)


@dataclass(frozen=True)
class Source:
    """Where water enters (tisph.sph.pour): fluid particles from the reserve appear on the
    lattice points dx apart around `at`, within `radius`, where no fluid is near."""

    at: tuple = param("vec", unit="m", doc="centre of the source; its particles sit on the lattice points c + dx k"
                      " (k integer) within radius, one per point that no fluid centre is within 0.9 dx of")
    radius: float = param("float", 0.0, "m", "radius of the disc (3D: ball) of lattice points (0: the centre only)",
                          lo=0.0)
    rate: float = param("float", unit="m^dim/s", doc="volume emitted per second (2D: m^2/s, per metre of depth);"
                        " rate / dx^dim particles per second, mass rate rho0 x rate, as far as the water leaves"
                        " the points (a point takes its next particle when it is free again)", lo=0.0, lo_open=True)
    velocity: tuple = param("vec", None, "m/s", "velocity of the emitted water (default zero)")
    t0: float = param("float", 0.0, "s", "start of the emission", lo=0.0)
    t1: float | None = param("float", None, "s", "end of the emission (default: never)", lo=0.0)


@dataclass(frozen=True)
class Sink(Box):
    """Where water leaves (tisph.sph.pour): fluid whose centre enters the box is removed
    (back to the reserve)."""

    min: tuple = param("vec", unit="m", doc="lower corner of the box that removes fluid whose centre lies in it")
    max: tuple = param("vec", unit="m", doc="upper corner of the box")


@dataclass(frozen=True)
class Physics:
    rho0: float = param("float", 1000.0, "kg/m^3", "rest density", lo=0.0, lo_open=True)
    h_factor: float = param("float", 1.3, "", "smoothing length h = h_factor * dx", lo=1.0, hi=2.5)
    c0: float | None = param(
        "float", None, "m/s", "speed of sound (default 10 x max(sqrt(2 g H), |v0|, the speed of a body face that moves"
        " into water; a face that slides along the water, moves away from it or above it does not count unless a"
        " viscous effect has no-slip walls))", lo=0.0, lo_open=True)
    gamma: float = param("float", 7.0, "", "Tait EOS exponent", lo=1.0, hi=10.0)
    density: str = param("str", "continuity", doc="density: continuity eq. (10), summation (11), or continuity"
                         " re-initialised by the Shepard sum (12) every shepard_every steps", choices=DENSITY_FORMS)
    momentum: str = param("str", "rho_squared", doc="momentum: rho_squared = eq. (14) p_i/rho_i^2 + p_j/rho_j^2;"
                          " rho_product = eq. (13)", choices=MOMENTUM_FORMS)
    kernel: str = param("str", "cubic_spline", doc="smoothing kernel: cubic_spline = eq. (9); wendland_c2 = Wendland"
                        " (1995) C2", choices=KERNEL_NAMES)
    shepard_every: int = param("int", 20, "", "steps between Shepard re-initialisations (density = shepard)",
                               lo=1, hi=10000)
    tension: str = param("str", "keep", doc="negative EOS pressure: keep, or clip to 0 (no tension)",
                         choices=("keep", "clip"))


@dataclass(frozen=True)
class Time:
    cfl: float = param("float", 0.25, "", "time-step factor on the acoustic, force and viscous limits",
                       lo=0.0, lo_open=True, hi=CFL_MAX)
    dt: float | None = param("float", None, "s", "fixed time step (default: adaptive); refused above the stability"
                             " limit", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class PressureProbe:
    name: str = param("str", "", doc="column name in pressure.csv (default P1, P2, ...)")
    at: tuple = param("vec", unit="m", doc="centre of the sensor, on a wall or body surface (within dx/2)")
    size: float = param("float", 0.0, "m", "sensor diameter: the pressure is averaged over this disc (2D: segment)",
                        lo=0.0)
    body: str = param("str", "", doc="name of the body the sensor is on (it moves with it); empty: a fixed wall")


@dataclass(frozen=True)
class Output:
    interval: float = param("float", 0.02, "s", "output interval of series.csv and probes.csv", lo=0.0, lo_open=True)
    track: tuple = param("track", (), doc="tracked fluid particles written to probes.csv: each a particle id"
                         " (1-based) or an initial position [x, y(, z)], which names the fluid particle nearest"
                         " to it at t = 0 at any dx", lo=1)
    sides: tuple = param("names", (), doc="bodies whose opening (displacement along their axis) and the fluid"
                         " on either side along x go to series.csv as NAME_opening, NAME_left, NAME_right")
    gauges: tuple = param("gauges", (), "m", "level gauges: x (2D) or [x, y] (3D) of vertical lines, read as wire"
                          " probes: the floor below plus the wetted length (water where the fluid's kernel sum is at"
                          " least 1/2)")
    pressure_probes: tuple = param("probes", (), "", "wall pressure sensors written to pressure.csv (raw, through"
                                   " a zero-phase low-pass, impulse): the fluid's pressure interpolated at points on"
                                   " the face, 0 where less than half the kernel is wet; a list of tables (keys"
                                   " below)")  # of PressureProbe
    pressure_interval: float = param("float", 0.0, "s", "interval of pressure.csv rows (0: every step; the filter and"
                                     " the impulse use every step)", lo=0.0)


@dataclass(frozen=True)
class Scene:
    path: str = internal()
    name: str = param("str", "", doc="scene name (defaults to the file name)")
    description: str = param("str", "", doc="one line shown by `tisph scenes`")
    dim: int = param("int", doc="spatial dimension", choices=(1, 2, 3))
    dx: float = param("float", unit="m", doc="particle spacing", lo=0.0, lo_open=True, hi=1.0)
    end_time: float = param("float", unit="s", doc="simulated time of a run", lo=0.0, lo_open=True, hi=1e4)
    reserve: int | None = param("int", None, "", "fluid particles allocated at build time beyond the initial"
                                " fluid, for the sources and the live window's emitter (default: what the sources"
                                " emit over their times; 0 without sources); > 0 also gives the pointer's emitter"
                                " and drain", lo=0)
    domain: Box = table("domain", Box)
    fluids: tuple = table("fluid", Fluid, many=True)
    walls: tuple = table("wall", Wall, many=True)
    bodies: tuple = table("body", Body, many=True)
    sources: tuple = table("source", Source, many=True)
    sinks: tuple = table("sink", Sink, many=True)
    physics: Physics = table("physics", Physics)
    time: Time = table("time", Time)
    output: Output = table("output", Output)
    effects: tuple = pairs(depth=2)  # ((name, frozen dict as tuple of (key, value)), ...) in file order
    raw: dict = internal(compare=False, repr=False)
    derived: "Derived" = internal(compare=False, repr=False, default=None)

    def effect(self, name: str) -> dict | None:
        for n, params in self.effects:
            if n == name:
                return dict(params)
        return None

    @property
    def gravity(self) -> tuple:
        g = self.effect("gravity")
        return tuple(g["g"]) if g else (0.0,) * self.dim


# ------------------------------------------------------------------ the tables
TOP = params_of(Scene)
SECTIONS = {key: params_of(cls) for key, cls, many in tables_of(Scene) if not many}  # [domain], [physics], ...
ARRAYS = {key: params_of(cls) for key, cls, many in tables_of(Scene) if many}  # [[fluid]], [[wall]], [[body]]
PRESSURE_PROBE = params_of(PressureProbe)
MOTION_COMMON = params_of(Motion)
MOTION_LAWS = {
    "table": [
        P("t", "floats", unit="s", doc="table times, strictly increasing", min_len=2, lo=0.0),
        P("value", "floats", unit="m", doc="displacement at each time", min_len=2),
    ],
    "linear": [
        P("t0", "float", unit="s", doc="ramp start", lo=0.0),
        P("t1", "float", unit="s", doc="ramp end (> t0)", lo=0.0),
        P("start", "float", 0.0, "m", "displacement before t0"),
        P("end", "float", unit="m", doc="displacement after t1"),
    ],
    "sine": [
        P("amplitude", "float", unit="m", doc="amplitude"),
        P("period", "float", unit="s", doc="period", lo=0.0, lo_open=True),
        P("phase", "float", 0.0, "rad", "phase at t = 0"),
        P("offset", "float", 0.0, "m", "mean displacement"),
    ],
}
MOTION_LAWS["smoothstep"] = MOTION_LAWS["linear"]
# Effects: family -> kind -> its parameters, declared on the scene side (tisph.scene.effects).
# A scene enables one kind per family with `[effects.FAMILY] kind = "KIND"`; an absent
# table leaves the family off (not built).
EFFECTS = {family: {kind: list(cls.params) for kind, cls in kinds.items()} for family, kinds in families().items()}


# ------------------------------------------------------------------ one validator per parameter type
# Each takes (checker, full key, value, Param, dim), reports problems with checker.err and
# returns the value as the scene object holds it (None when it is unusable).
def _hint(word, words) -> str:
    close = difflib.get_close_matches(str(word), [str(w) for w in words], n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _finite(x) -> bool:
    return _number(x) and math.isfinite(x)


def _integer(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _scalar(is_type, what: str, convert=None):
    """A validator of one value: its type, then the declared choices, then the range."""

    def check(c, key, v, p, dim):
        if not is_type(v):
            c.err(key, f"must be {what}, got {v!r}")
            return None
        if convert is not None:
            v = convert(v)
        if p.choices is not None and v not in p.choices:
            c.err(key, f"invalid value {v!r} (allowed: {p.allowed()}){_hint(v, p.choices)}")
            return None
        if not p.in_range(v):
            c.err(key, f"out of range, got {v!r} (allowed: {p.allowed()})")
            return None
        return v

    return check


def _list(is_item, what: str, convert, per_dim: bool = False):
    """A validator of a list (a tuple in the scene): its items' type, its length (per_dim:
    one component per dimension), then each item's range."""

    def check(c, key, v, p, dim):
        if not (isinstance(v, list) and all(is_item(x) for x in v)):
            c.err(key, f"must be a list of {what}, got {v!r}")
            return None
        if per_dim and dim is not None and len(v) != dim:
            c.err(key, f"must have {dim} components (dim = {dim}), got {len(v)}")
            return None
        if len(v) < p.min_len:
            c.err(key, f"needs at least {p.min_len} entries, got {len(v)}")
            return None
        v = tuple(convert(x) for x in v)
        if not all(p.in_range(x) for x in v):
            c.err(key, f"out of range, got {list(v)} (allowed: {p.allowed()})")
        return v

    return check


def _items(what: str, one):
    """A validator of a list whose items one(checker, key[k], item, k, dim) validates
    (None: a bad item, reported and left out)."""

    def check(c, key, v, p, dim):
        if not isinstance(v, list):
            c.err(key, f"must be {what}, got {v!r}")
            return ()
        out = (one(c, f"{key}[{k}]", item, k, dim) for k, item in enumerate(v))
        return tuple(x for x in out if x is not None)

    return check


def _gauge(c, key, g, k, dim):
    """A level gauge: x (dim <= 2) or a list of dim - 1 numbers, as a tuple."""
    if dim is not None and dim <= 2 and _number(g):
        return (float(g),)
    if isinstance(g, list) and dim is not None and len(g) == dim - 1 and all(_number(x) for x in g):
        return tuple(float(x) for x in g)
    want = "a number (the gauge's x)" if dim == 2 else f"a list of {(dim or 1) - 1} numbers"
    c.err(key, f"must be {want}, got {g!r}")
    return None


def _track(c, key, t, k, dim):
    """A tracked particle: an id (int >= 1) or an initial position (dim numbers)."""
    if _integer(t):
        if t >= 1:
            return int(t)
        c.err(key, f"out of range, got {t!r} (allowed: an id >= 1, or a position)")
        return None
    if isinstance(t, list) and dim is not None and len(t) == dim and all(_finite(x) for x in t):
        return tuple(float(x) for x in t)
    c.err(key, f"must be a particle id (an integer >= 1) or a position of {dim or 'dim'} numbers, got {t!r}")
    return None


def _name(c, key, t, k, dim):
    if isinstance(t, str) and t:
        return t
    c.err(key, f"must be a name (a non-empty string), got {t!r}")
    return None


def _probe(c, key, t, k, dim):
    """A pressure sensor: a table of PRESSURE_PROBE, as a PressureProbe."""
    n = len(c.errors)
    pv = c.table(t, key, PRESSURE_PROBE, dim)
    if pv is None or len(c.errors) > n:
        return None
    return PressureProbe(**pv | {"name": pv["name"] or f"P{k + 1}"})


VALIDATORS = {
    "float": _scalar(_finite, "a number", float),
    "int": _scalar(_integer, "an integer"),
    "bool": _scalar(lambda x: isinstance(x, bool), "true or false"),
    "str": _scalar(lambda x: isinstance(x, str), "a string"),
    "vec": _list(_finite, "numbers", float, per_dim=True),
    "floats": _list(_finite, "numbers", float),
    "gauges": _items("a list", _gauge),
    "track": _items("a list", _track),
    "names": _items("a list of names", _name),
    "probes": _items("a list of tables", _probe),
}


# ------------------------------------------------------------------ validation machinery
class _Check:
    def __init__(self):
        self.errors: list[str] = []

    def err(self, key: str, msg: str):
        self.errors.append(f"{key}: {msg}")

    def table(self, data, key: str, params: list[Param], dim: int | None, extra: tuple = ()):
        """Validate one TOML table against its declared params; return {key: value}."""
        out = {}
        if not isinstance(data, dict):
            self.err(key, f"must be a table, got {type(data).__name__}")
            return None
        known = [p.key for p in params] + list(extra)
        for k in data:
            if k not in known:
                self.unknown(f"{key}.{k}" if key else k, k, known)
        for p in params:
            full = f"{key}.{p.key}" if key else p.key
            if p.key not in data:
                if p.default is REQUIRED:
                    self.err(full, f"missing (required; {p.doc})")
                else:
                    out[p.key] = p.default
                continue
            out[p.key] = self.value(full, data[p.key], p, dim)
        return out

    def unknown(self, full: str, k: str, known: list[str]):
        self.err(full, f"unknown key (allowed: {', '.join(known)}){_hint(k, known)}")

    def value(self, key: str, v, p: Param, dim: int | None):
        return VALIDATORS[p.type](self, key, v, p, dim)


# ------------------------------------------------------------------ overrides (--set)
def _parse_path(path: str):
    """'body[0].motion.t' -> ['body', 0, 'motion', 't']."""
    parts = []
    for seg in path.split("."):
        name, _, rest = seg.partition("[")
        if not name:
            raise ValueError(f"bad key {path!r}")
        parts.append(name)
        while rest:
            idx, _, rest = rest.partition("]")
            if not idx.isdigit():
                raise ValueError(f"bad index in {path!r}")
            parts.append(int(idx))
            rest = rest.lstrip("[")
    return parts


def apply_override(raw: dict, assignment: str) -> None:
    """Apply one `section.key=value` to the raw TOML dict; value parsed as TOML (else string).

    `effects.NAME=off` removes the effect table NAME; `effects.NAME={...}` sets a whole table.
    """
    if "=" not in assignment:
        raise ValueError(f"--set {assignment!r}: expected section.key=value")
    path, _, text = assignment.partition("=")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    parts = _parse_path(path.strip())
    if len(parts) == 2 and parts[0] == "effects" and value == "off":
        # `effects.NAME=off` removes an effect table (an effect is always a table, never "off").
        eff = raw.get("effects")
        if isinstance(eff, dict):
            eff.pop(parts[1], None)
        return
    node = raw
    for i, part in enumerate(parts[:-1]):
        nxt = parts[i + 1]
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                raise ValueError(f"--set {path}: no entry [{part}]")
            node = node[part]
        else:
            if not isinstance(node, dict):
                raise ValueError(f"--set {path}: {part!r} is not inside a table")
            node = node.setdefault(part, [] if isinstance(nxt, int) else {})
    last = parts[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise ValueError(f"--set {path}: no entry [{last}]")
        node[last] = value
    else:
        if not isinstance(node, dict):
            raise ValueError(f"--set {path}: not a table")
        node[last] = value


# ------------------------------------------------------------------ loading
def resolve_path(name_or_path: str) -> Path:
    """A path to a .toml file, or the name of a built-in scene in assets/scenes/."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    return SCENES_DIR / f"{name_or_path}.toml"


def builtin_scenes() -> list[tuple[str, str]]:
    """(name, description) of every built-in scene."""
    out = []
    for f in sorted(SCENES_DIR.glob("*.toml")):
        try:
            desc = tomllib.loads(f.read_text()).get("description", "")
        except tomllib.TOMLDecodeError:
            desc = "(unreadable)"
        out.append((f.stem, desc))
    return out


def load_scene(name_or_path: str, overrides: list[str] | tuple = ()) -> Scene:
    """Load, override and validate a scene; raise SceneError listing every problem."""
    path = resolve_path(name_or_path)
    shown = str(path)
    if not path.exists():
        known = [n for n, _ in builtin_scenes()]
        raise SceneError(str(name_or_path), [f"no such file or built-in scene (built-in: {', '.join(known)})"
                                             f"{_hint(name_or_path, known)}"])
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SceneError(shown, [f"not valid TOML: {e}"]) from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(shown, [f"cannot read: {e}"]) from None
    errors = []
    for o in overrides:
        try:
            apply_override(raw, o)
        except ValueError as e:
            errors.append(str(e))
    if errors:
        raise SceneError(shown, errors)
    return from_dict(raw, shown, default_name=path.stem)


def from_dict(raw: dict, path: str = "<scene>", default_name: str = "scene") -> Scene:
    """Validate a scene given as a dict (the parsed TOML)."""
    raw = copy.deepcopy(raw)
    c = _Check()
    known_top = [p.key for p in TOP] + list(SECTIONS) + list(ARRAYS) + ["effects"]
    top = c.table({k: v for k, v in raw.items() if k in [p.key for p in TOP]}, "", TOP, None)
    for k in raw:
        if k not in known_top:
            c.unknown(k, k, known_top)
    dim = top.get("dim") if top else None
    if dim not in (1, 2, 3):
        raise SceneError(path, c.errors or ["dim: missing"])
    sec = {name: c.table(raw.get(name, {}), name, params, dim) or {} for name, params in SECTIONS.items()}
    arrays = {}
    for name, cls, many in tables_of(Scene):
        if not many:
            continue
        items = raw.get(name, [])
        if not isinstance(items, list):
            c.err(name, f"must be an array of tables ([[{name}]]), got {type(items).__name__}")
            items = []
        nested = tuple(key for key, _, _ in tables_of(cls))  # validated below ([body.motion])
        arrays[name] = [c.table(it, f"{name}[{k}]", ARRAYS[name], dim, nested) or {} for k, it in enumerate(items)]
    if not arrays["fluid"] and not arrays["source"] and not (top or {}).get("reserve"):
        c.err("fluid", "at least one [[fluid]] block is required (or a [[source]], or a reserve > 0 for the"
                       " live window's emitter)")
    motions = []
    for k, it in enumerate(raw.get("body", []) if isinstance(raw.get("body"), list) else []):
        key = f"body[{k}].motion"
        m = it.get("motion") if isinstance(it, dict) else None
        if m is None:
            c.err(key, "missing (required: a [body.motion] table with a law)")
            motions.append(None)
            continue
        if not isinstance(m, dict):
            c.err(key, "must be a table")
            motions.append(None)
            continue
        law = m.get("law")
        law_params = MOTION_LAWS.get(law, []) if isinstance(law, str) else []
        mv = c.table(m, key, MOTION_COMMON + law_params, dim)
        motions.append(mv)
    effects = []
    raw_eff = raw.get("effects", {})
    if not isinstance(raw_eff, dict):
        c.err("effects", "must be a table of effect tables")
        raw_eff = {}
    for name, tbl in raw_eff.items():
        v = _effect_table(c, name, tbl, dim)
        if v is not None:
            effects.append((name, tuple(v.items())))
    _effects_have_continuity(c, sec["physics"].get("density"), raw_eff)

    scene = None
    if not c.errors:
        scene = _build(raw, path, default_name, top, sec, arrays, motions, effects)
        _semantic_checks(c, scene)
        if not c.errors:
            scene = _with_derived(c, scene)
    if c.errors:
        raise SceneError(path, c.errors)
    return scene


def _effect_table(c: _Check, name: str, tbl, dim):
    """Validate one `[effects.NAME]` table: its `kind`, then that kind's parameters."""
    key = f"effects.{name}"
    if name not in EFFECTS:
        c.unknown(key, name, list(EFFECTS))
        return None
    kinds = list(EFFECTS[name])
    if not isinstance(tbl, dict):
        c.err(key, f"must be a table with a kind (allowed kinds: {', '.join(kinds)})")
        return None
    kind = tbl.get("kind")
    if kind is None:
        c.err(f"{key}.kind", f"missing (required: which {name} to use; allowed: {', '.join(kinds)})")
        return None
    if not isinstance(kind, str) or kind not in kinds:
        c.err(f"{key}.kind", f"invalid value {kind!r} (allowed: {', '.join(kinds)}){_hint(kind, kinds)}")
        return None
    v = c.table(tbl, key, EFFECTS[name][kind], dim, extra=("kind",))
    return None if v is None else {"kind": kind} | v


def _effects_have_continuity(c: _Check, density, raw_eff: dict) -> None:
    """An effect whose declaration says `needs_continuity` is a term of the continuity
    equation: refused with summation density. A table whose kind is not valid counts when
    every kind of its family needs it."""
    if density != "summation":
        return
    for name, tbl in raw_eff.items():
        kinds = families().get(name)
        if kinds is None:
            continue
        kind = tbl.get("kind") if isinstance(tbl, dict) else None
        declared = [kinds[kind]] if isinstance(kind, str) and kind in kinds else kinds.values()
        if all(d.needs_continuity for d in declared):
            c.err(f"effects.{name}", "needs the continuity equation (it is a term of it): physics.density"
                                     " = \"continuity\" or \"shepard\", got 'summation'"
                                     f" (or remove it: --set effects.{name}=off)")


def _build(raw, path, default_name, top, sec, arrays, motions, effects) -> Scene:
    """The scene objects from the validated tables, with the defaults that depend on the
    scene filled in (zero velocity, body and scene names)."""
    zero = (0.0,) * top["dim"]
    common = [p.key for p in MOTION_COMMON]
    support = 2.0 * sec["physics"]["h_factor"] * top["dx"]
    fluid_boxes = [(f["min"], f["max"]) for f in arrays["fluid"]]
    bodies = tuple(
        Body(**b | {"name": b["name"] or f"body{k}"} | _grown(b, support, fluid_boxes),
             motion=Motion(**{kk: m[kk] for kk in common}, params=tuple((kk, vv) for kk, vv in m.items()
                                                                         if kk not in common)))
        for k, (b, m) in enumerate(zip(arrays["body"], motions))
    )
    return Scene(
        path=path,
        **top | {"name": top["name"] or default_name},
        domain=Box(**sec["domain"]),
        fluids=tuple(Fluid(**f | {"velocity": f["velocity"] or zero}) for f in arrays["fluid"]),
        walls=tuple(Wall(**w) for w in arrays["wall"]),
        bodies=bodies,
        sources=tuple(Source(**q | {"velocity": q["velocity"] or zero}) for q in arrays["source"]),
        sinks=tuple(Sink(**q) for q in arrays["sink"]),
        physics=Physics(**sec["physics"]),
        time=Time(**sec["time"]),
        output=Output(**sec["output"]),
        effects=tuple(effects),
        raw=raw,
    )


def _grown(body: dict, support: float, fluid_boxes) -> dict:
    """{min, max} of a body with thickness = "support": along every axis where it is thinner
    than the kernel support, grown to it away from the fluid blocks on one side of it along
    that axis (both ways when fluid lies on neither or both sides)."""
    if body["thickness"] != "support":
        return {}
    lo, hi = list(body["min"]), list(body["max"])
    for d in range(len(lo)):
        grow = support - (hi[d] - lo[d])
        if grow <= 0.0:
            continue
        below = any(f_hi[d] <= lo[d] + 1e-9 and _overlap_except(d, f_lo, f_hi, lo, hi) for f_lo, f_hi in fluid_boxes)
        above = any(f_lo[d] >= hi[d] - 1e-9 and _overlap_except(d, f_lo, f_hi, lo, hi) for f_lo, f_hi in fluid_boxes)
        share = 0.0 if below and not above else 1.0 if above and not below else 0.5  # of the growth below
        lo[d] -= share * grow
        hi[d] += (1.0 - share) * grow
    return {"min": tuple(lo), "max": tuple(hi)}


def _overlap_except(axis: int, a_lo, a_hi, b_lo, b_hi) -> bool:
    """Whether boxes a and b overlap on every axis but `axis`."""
    return all(a_lo[k] < b_hi[k] and b_lo[k] < a_hi[k] for k in range(len(a_lo)) if k != axis)


# ------------------------------------------------------------------ rules between the parts of a scene
# Each takes (checker, scene, tol): tol is the length below which two coordinates count as
# equal (1e-9 + 1e-6 dx).
def _fluid_blocks_thick_enough(c: _Check, s: Scene, tol: float) -> None:
    """Every fluid block is at least one spacing dx thick along every axis."""
    for k, b in enumerate(s.fluids):
        for d in range(s.dim):
            if b.max[d] - b.min[d] < s.dx - tol:
                c.err(f"fluid[{k}].max", f"block thinner than one spacing dx = {s.dx:g} along axis {'xyz'[d]}")


def _walls_well_formed(c: _Check, s: Scene, tol: float) -> None:
    """A wall's (and a sink's) max lies above its min."""
    for name, boxes in (("wall", s.walls), ("sink", s.sinks)):
        for k, w in enumerate(boxes):
            if any(w.max[d] <= w.min[d] for d in range(s.dim)):
                c.err(f"{name}[{k}].max", "must be above min on every axis")


def _bodies_well_formed(c: _Check, s: Scene, tol: float) -> None:
    """A body's max lies above its min, its axis exists, its motion law's parameters agree."""
    dim = s.dim
    for k, b in enumerate(s.bodies):
        if any(b.max[d] <= b.min[d] for d in range(dim)):
            c.err(f"body[{k}].max", "must be above min on every axis")
        m = b.motion
        if "xyz".index(m.axis) >= dim:
            c.err(f"body[{k}].motion.axis", f"axis {m.axis!r} does not exist in {dim}D (allowed: {', '.join('xyz'[:dim])})")
        if m.law == "table":
            if len(m.t) != len(m.value):
                c.err(f"body[{k}].motion.value", f"needs one value per time ({len(m.t)}), got {len(m.value)}")
            if any(b2 <= a2 for a2, b2 in zip(m.t, m.t[1:])):
                c.err(f"body[{k}].motion.t", f"times must be strictly increasing, got {list(m.t)}")
        elif m.law in ("linear", "smoothstep") and m.t1 <= m.t0:
            c.err(f"body[{k}].motion.t1", f"must be greater than t0 = {m.t0:g}, got {m.t1:g}")


def _solids_thick_enough(c: _Check, s: Scene, tol: float) -> None:
    """Walls and bodies are at least the kernel support 2h thick, so that fluid on one side
    does not feel the other."""
    dx, dim = s.dx, s.dim
    support = 2.0 * s.physics.h_factor * dx
    for k, w in enumerate(s.walls):
        thick = [w.layers * dx] if w.kind == "tank" else [w.max[d] - w.min[d] for d in range(dim)]
        if min(thick) < support - tol:
            need = math.ceil(support / dx - 1e-9)
            key = f"wall[{k}].layers" if w.kind == "tank" else f"wall[{k}].max"
            c.err(key, f"wall is {min(thick):g} m thick, thinner than the kernel support 2h = {support:g} m, so fluid"
                       f" would feel through it (allowed: at least {need} layers of dx = {dx:g} m)")
    for k, b in enumerate(s.bodies):
        thick = min(b.max[d] - b.min[d] for d in range(dim))
        if thick < support - tol:
            c.err(f"body[{k}].max", f"body is {thick:g} m thick, thinner than the kernel support 2h = {support:g} m,"
                                    f" so fluid on both sides would interact through it (allowed: >= {support:g} m)")


def _fluid_outside_solids(c: _Check, s: Scene, tol: float) -> None:
    """No fluid block lies partly inside a wall, a body or an earlier fluid block."""
    solids = []
    for k, w in enumerate(s.walls):
        solids += [(f"wall[{k}]", bx) for bx in geometry.wall_boxes(w, s.dx)]
    for k, b in enumerate(s.bodies):
        solids.append((f"body[{k}] ({b.name})", (list(b.min), list(b.max))))
    for k, f in enumerate(s.fluids):
        for name, bx in solids:
            if geometry.boxes_overlap((f.min, f.max), bx, tol):
                c.err(f"fluid[{k}]", f"block [{_fmt(f.min)}]..[{_fmt(f.max)}] lies partly inside {name}"
                                     f" [{_fmt(bx[0])}]..[{_fmt(bx[1])}]")
        for j in range(k):
            g = s.fluids[j]
            if geometry.boxes_overlap((f.min, f.max), (g.min, g.max), tol):
                c.err(f"fluid[{k}]", f"overlaps fluid[{j}]")


def _sensors_on_surfaces(c: _Check, s: Scene, tol: float) -> None:
    """A pressure sensor names an existing body (or none) and sits within dx/2 of that
    body's surface (of a wall's without one)."""
    dx = s.dx
    body_names = [b.name for b in s.bodies]
    for k, q in enumerate(s.output.pressure_probes):
        key = f"output.pressure_probes[{k}]"
        if q.body and q.body not in body_names:
            c.err(f"{key}.body", f"no body named {q.body!r} (allowed: {', '.join(body_names) or 'none'})"
                                 f"{_hint(q.body, body_names)}")
            continue
        boxes = ([(list(b.min), list(b.max)) for b in s.bodies if b.name == q.body] if q.body
                 else [bx for w in s.walls for bx in geometry.wall_boxes(w, dx)])
        near = geometry.nearest_face(q.at, boxes) if boxes else None
        if near is None or near[0] > 0.5 * dx + tol:
            where = f"{near[0]:.4g} m from" if near else "not near"
            c.err(f"{key}.at", f"[{_fmt(q.at)}] is {where} the nearest {'body' if q.body else 'wall'} surface"
                               f" (a sensor sits on a surface, within dx/2 = {0.5 * dx:g} m)")


def _sensor_names_unique(c: _Check, s: Scene, tol: float) -> None:
    """No two pressure sensors share a name (a column of pressure.csv)."""
    names = [q.name for q in s.output.pressure_probes]
    for n in sorted({n for n in names if names.count(n) > 1}):
        c.err("output.pressure_probes", f"name {n!r} is used twice")


def _sides_name_bodies(c: _Check, s: Scene, tol: float) -> None:
    """output.sides names bodies of the scene, each once."""
    names = [b.name for b in s.bodies]
    for k, n in enumerate(s.output.sides):
        if n not in names:
            c.err(f"output.sides[{k}]", f"no body named {n!r} (allowed: {', '.join(names) or 'none'}){_hint(n, names)}")
        elif s.output.sides.index(n) != k:
            c.err(f"output.sides[{k}]", f"body {n!r} is named twice")


def _sources_well_formed(c: _Check, s: Scene, tol: float) -> None:
    """A source's end lies after its start."""
    for k, q in enumerate(s.sources):
        if q.t1 is not None and q.t1 <= q.t0:
            c.err(f"source[{k}].t1", f"must be greater than t0 = {q.t0:g}, got {q.t1:g}")


def _sources_outside_solids(c: _Check, s: Scene, tol: float) -> None:
    """A source's centre lies in no wall or body (nor, with a given domain, outside it)."""
    solids = [(f"wall[{k}]", bx) for k, w in enumerate(s.walls) for bx in geometry.wall_boxes(w, s.dx)]
    solids += [(f"body[{k}] ({b.name})", (b.min, b.max)) for k, b in enumerate(s.bodies)]
    for k, q in enumerate(s.sources):
        for name, (lo, hi) in solids:
            if all(lo[d] < q.at[d] < hi[d] for d in range(s.dim)):
                c.err(f"source[{k}].at", f"[{_fmt(q.at)}] lies inside {name} [{_fmt(lo)}]..[{_fmt(hi)}]")
        if _domain_given(s) and not all(s.domain.min[d] <= q.at[d] <= s.domain.max[d] for d in range(s.dim)):
            c.err(f"source[{k}].at", f"[{_fmt(q.at)}] lies outside the domain"
                                     f" [{_fmt(s.domain.min)}]..[{_fmt(s.domain.max)}]")


def _domain_given(s: Scene) -> bool:
    return s.domain.min is not None and s.domain.max is not None


def _domain_above_min(c: _Check, s: Scene, tol: float) -> None:
    """A given domain's max lies above its min."""
    if _domain_given(s) and any(s.domain.max[d] <= s.domain.min[d] for d in range(s.dim)):
        c.err("domain.max", "must be above domain.min on every axis")


def _domain_contains_fluid(c: _Check, s: Scene, tol: float) -> None:
    """A given domain holds every fluid block."""
    if not _domain_given(s):
        return
    dom = (s.domain.min, s.domain.max)
    for k, f in enumerate(s.fluids):
        if not geometry.box_contains(dom, (f.min, f.max), tol):
            c.err(f"fluid[{k}]", f"block lies outside the domain [{_fmt(dom[0])}]..[{_fmt(dom[1])}]")


def _domain_whole(c: _Check, s: Scene, tol: float) -> None:
    """The domain's min and max are given together or not at all."""
    if (s.domain.min is None) != (s.domain.max is None):
        c.err("domain", "give both min and max, or neither")


def _c0_derivable(c: _Check, s: Scene, tol: float) -> None:
    """Without c0, some speed to derive it from: gravity, an initial or a source's velocity, or a body."""
    g = s.gravity
    if s.physics.c0 is None and math.sqrt(sum(x * x for x in g)) == 0 and not any(
        any(v != 0 for v in f.velocity) for f in s.fluids + s.sources
    ) and not s.bodies:
        c.err("physics.c0", "required when there is no gravity, no initial or source velocity and no moving body"
                            " (no speed to derive it from)")


# The rules, in the order they report; a stage runs only when the ones before it found
# nothing (the second measures the solids and boxes that the first checks).
SEMANTIC_RULES = (
    (_fluid_blocks_thick_enough, _walls_well_formed, _bodies_well_formed, _sources_well_formed),
    (_solids_thick_enough, _fluid_outside_solids, _sensors_on_surfaces, _sensor_names_unique, _sides_name_bodies,
     _domain_above_min, _domain_contains_fluid, _domain_whole, _sources_outside_solids, _c0_derivable),
)


def _semantic_checks(c: _Check, s: Scene) -> None:
    tol = 1e-9 + 1e-6 * s.dx
    for stage in SEMANTIC_RULES:
        for rule in stage:
            rule(c, s, tol)
        if c.errors:
            return


def _fmt(v) -> str:
    return ", ".join(f"{x:g}" for x in v)


def _with_derived(c: _Check, s: Scene) -> Scene:
    object.__setattr__(s, "derived", derive(s, c.err, Box))
    return s


# ------------------------------------------------------------------ the resolved scene (run.json)
def _plain(v):
    """A scene value as plain data: scene objects as tables, tuples as lists."""
    if is_dataclass(v):
        return _resolved(v)
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def _pairs(items, depth: int) -> dict:
    return {k: _pairs(v, depth - 1) if depth > 1 else _plain(v) for k, v in items}


def _resolved(obj) -> dict:
    """A scene object as the table it was read from, every default filled in, in field order."""
    out = {}
    for f in roles(type(obj)):
        m, v = f.metadata, getattr(obj, f.name)
        if m[ROLE] == "param":
            out[f.name] = _plain(v)
        elif m[ROLE] == "table":
            out[m["key"]] = _plain(v)
        elif m[ROLE] == "pairs":
            if m["inline"]:
                out |= _pairs(v, m["depth"])
            else:
                out[f.name] = _pairs(v, m["depth"])
    return out


def resolved_dict(s: Scene) -> dict:
    """The scene with every default filled in, as plain data (for run.json)."""
    out = _resolved(s)
    out["domain"] = _plain(s.derived.domain)  # the given domain, or the one derived
    return out | {"derived": s.derived.as_dict()}


def schema_markdown() -> str:
    """The scene-format reference, generated from the declarations above."""
    lines = list(TABLE_HEAD)

    def rows(prefix, params):
        lines.extend(p.row(prefix) for p in params)

    rows("", TOP)
    for name, params in SECTIONS.items():
        rows(f"{name}.", params)
    for name, params in ARRAYS.items():
        rows(f"[[{name}]] ", params)
    rows("output.pressure_probes[k].", PRESSURE_PROBE)
    rows("[body.motion] ", MOTION_COMMON)
    for law in ("table", "linear", "sine"):
        rows(f"[body.motion] law={law}{'/smoothstep' if law == 'linear' else ''}: ", MOTION_LAWS[law])
    for name, kinds in families().items():
        lines.append(f"| `effects.{name}.kind` | str | required (table absent = off) |  | {', '.join(kinds)} |"
                     f" which {name} to use |")
        for kind, cls in kinds.items():
            if not cls.params:
                lines.append(f"| `effects.{name}` kind={kind} | | | | | {cls.summary} |")
            rows(f"effects.{name} kind={kind}: ", cls.params)
    return "\n".join(lines)
