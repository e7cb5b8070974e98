"""Scene validation: every invalid case exits 2 naming the dotted key, writes nothing."""

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tisph import cli
from tisph.scene.format import SCENES_DIR, SceneError, apply_override, builtin_scenes, load_scene

GATE = (SCENES_DIR / "gate.toml").read_text()


def _write(tmp_path, text, name="bad.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _run_cli(args, capsys):
    code = cli.main(args)
    err = capsys.readouterr().err
    return code, err


CASES = [
    ("unknown key", GATE.replace('density = "continuity"', 'densty = "continuity"'),
     "physics.densty: unknown key", "did you mean 'density'"),
    ("wrong type", GATE.replace("dx = 0.02", 'dx = "fine"'), "dx: must be a number", ""),
    ("out of range", GATE.replace("h_factor = 1.3", "h_factor = 5.0"), "physics.h_factor: out of range",
     "allowed: [1, 2.5]"),
    ("bad choice", GATE.replace('density = "continuity"', 'density = "sum"'), "physics.density: invalid value",
     "allowed: continuity, summation, shepard"),
    ("fluid inside gate", GATE.replace("max = [1.02, 1.02]", "max = [1.06, 1.02]"), "fluid[0]: block",
     "inside body[0] (gate)"),
    ("fluid inside wall", GATE.replace("min = [0.0, 0.0]\nmax = [1.02, 1.02]", "min = [-0.04, 0.0]\nmax = [1.02, 1.02]"),
     "fluid[0]: block", "inside wall[0]"),
    ("table not increasing", GATE.replace("t = [0.0, 0.3, 1.5, 1.8]", "t = [0.0, 0.3, 0.2, 1.8]"),
     "body[0].motion.t: times must be strictly increasing", ""),
    ("table lengths", GATE.replace("value = [0.0, 0.10, 0.10, 0.0]", "value = [0.0, 0.10, 0.0]"),
     "body[0].motion.value: needs one value per time", ""),
    ("vector length", GATE.replace("min = [0.0, 0.0]\nmax = [1.02, 1.02]", "min = [0.0, 0.0, 0.0]\nmax = [1.02, 1.02]"),
     "fluid[0].min: must have 2 components", ""),
    ("track id", GATE.replace("track = [[0.15, 0.85], [0.53, 0.51]]", "track = [400, 9999]"), "output.track[1]: id 9999 does not exist",
     "allowed: 1..2601"),
    ("fixed dt", GATE.replace("cfl = 0.25", "cfl = 0.25\ndt = 0.01"), "time.dt: 0.01 s is above the stability limit", ""),
    ("unknown effect", GATE.replace("[effects.gravity]", "[effects.gravty]"), "effects.gravty: unknown key",
     "did you mean 'gravity'"),
    ("missing", GATE.replace("dx = 0.02\n", ""), "dx: missing", ""),
    ("unknown law", GATE.replace('law = "table"', 'law = "tabel"'), "body[0].motion.law: invalid value",
     "did you mean 'table'"),
    ("thin gate", GATE.replace("min = [1.02, 0.0]\nmax = [1.08, 1.2]\nthickness", "min = [1.02, 0.0]\nmax = [1.04, 1.2]\n#"),
     "body[0].max: body is 0.02 m thick", "kernel support"),
    ("top-level typo", GATE.replace("end_time = 6.0", "endtime = 6.0"), "endtime: unknown key", "did you mean 'end_time'"),
    ("not toml", "dim = = 2\n", "not valid TOML", ""),
]


@pytest.mark.parametrize("label,text,key,extra", CASES, ids=[c[0] for c in CASES])
def test_invalid_scene_exit_2_with_key(tmp_path, capsys, label, text, key, extra):
    path = _write(tmp_path, text)
    out = tmp_path / "out"
    code, err = _run_cli(["run", str(path), "--out", str(out), "--quiet"], capsys)
    assert code == 2
    assert f"tisph: error: {path}: {key}" in err
    assert extra in err
    assert "Traceback" not in err
    assert not out.exists(), "nothing may be written for an invalid scene"


def test_all_errors_collected(tmp_path):
    text = GATE.replace("h_factor = 1.3", "h_factor = 9.0").replace('density = "continuity"', 'density = "x"')
    with pytest.raises(SceneError) as e:
        load_scene(str(_write(tmp_path, text)))
    keys = [line.split(":")[0] for line in e.value.errors]
    assert "physics.h_factor" in keys and "physics.density" in keys


def test_set_overrides_are_validated(tmp_path, capsys):
    out = tmp_path / "out"
    code, err = _run_cli(["run", "gate", "--set", "physics.momentum=foo", "--out", str(out), "--quiet"], capsys)
    assert code == 2 and "physics.momentum: invalid value 'foo'" in err and not out.exists()
    s = load_scene("gate", ["physics.density=shepard", "body[0].motion.value=[0, 0.2, 0.2, 0]",
                            "effects.artificial_viscosity.alpha=0.1"])
    assert s.physics.density == "shepard"
    assert s.bodies[0].motion.value == (0.0, 0.2, 0.2, 0.0)
    assert s.effect("artificial_viscosity")["alpha"] == 0.1


def test_override_paths():
    raw = {"a": {"b": 1}, "body": [{"motion": {"t": [0, 1]}}]}
    apply_override(raw, "a.c=2.5")
    apply_override(raw, "body[0].motion.t=[0, 2]")
    apply_override(raw, "a.name=hello")
    assert raw == {"a": {"b": 1, "c": 2.5, "name": "hello"}, "body": [{"motion": {"t": [0, 2]}}]}
    with pytest.raises(ValueError):
        apply_override(raw, "body[3].x=1")
    with pytest.raises(ValueError):
        apply_override(raw, "noequals")


def test_unknown_scene_name(capsys):
    code, err = _run_cli(["check", "gat"], capsys)
    assert code == 2 and "did you mean 'gate'" in err


def test_builtin_scenes_valid_and_described():
    names = [n for n, _ in builtin_scenes()]
    for required in ("gate", "dam_break", "hydrostatic", "dam_break_3d"):
        assert required in names
    for name, desc in builtin_scenes():
        s = load_scene(name)
        assert desc and s.derived.n_fluid + s.derived.n_reserve > 0  # water, or a source of it
        text = (SCENES_DIR / f"{name}.toml").read_text()
        assert text.startswith("#"), f"{name}.toml must open with a comment"


def lattice_of(s):
    from tisph.scene.geometry import lattice

    return np.concatenate([lattice(f.min, f.max, s.dx) for f in s.fluids])


def test_gate_scene_is_the_papers():
    s = load_scene("gate")
    d = s.derived
    assert d.n_fluid == 2601 and s.dim == 2 and s.dx == 0.02 and s.end_time == 6.0
    assert s.bodies[0].min == (1.02, 0.0) and s.bodies[0].max == (1.08, 1.2)
    assert d.track_ids == (400, 1352)  # the paper's particles, named by their initial positions
    assert d.c0 == pytest.approx(10 * (2 * 9.81 * 1.02) ** 0.5)
    from tisph.scene.geometry import lattice

    pts = lattice(s.fluids[0].min, s.fluids[0].max, s.dx)
    assert pts[399] == pytest.approx([0.15, 0.85]) and pts[1351] == pytest.approx([0.53, 0.51])


def test_a_body_thinner_than_the_support_grows_away_from_the_water():
    """thickness = "support": the gate (6 cm) at dx = 5 cm (2h = 13 cm) grows downstream, the
    side without water, to 2h; at 2 cm (2h = 5.2 cm) it is as given; a block with water on
    both sides grows both ways."""
    assert load_scene("gate").bodies[0].max == (1.08, 1.2)
    coarse = load_scene("gate", ["dx=0.05"])
    assert coarse.bodies[0].min == (1.02, 0.0) and coarse.bodies[0].max == pytest.approx((1.02 + 0.13, 1.2))
    free = load_scene("gate", ["dx=0.05", "body[0].min=[1.6, 0.0]", "body[0].max=[1.66, 1.2]",
                               "fluid=[{min=[0.0, 0.0], max=[1.0, 1.0]}, {min=[2.0, 0.0], max=[2.4, 0.5]}]"])
    assert free.bodies[0].min[0] == pytest.approx(1.6 - 0.035) and free.bodies[0].max[0] == pytest.approx(1.66 + 0.035)
    with pytest.raises(SceneError, match="body is 0.06 m thick"):
        load_scene("gate", ["dx=0.05", "body[0].thickness=as_given"])


@pytest.mark.parametrize("dx", [0.005, 0.01, 0.015])
def test_a_tracked_position_names_the_nearest_particle_at_any_dx(dx):
    s = load_scene("gate", [f"dx={dx}"])
    pts = lattice_of(s)
    for pos, tid in zip(s.output.track, s.derived.track_ids):
        dist = np.linalg.norm(pts - np.array(pos), axis=1)
        assert dist[tid - 1] == pytest.approx(dist.min()) and dist.min() <= 0.5 * np.sqrt(2) * dx + 1e-12


def test_check_prints_derived(capsys):
    assert cli.main(["check", "gate"]) == 0
    out = capsys.readouterr().out
    for word in ("2601", "h = 0.026", "c0 = 44.7", "acoustic", "force", "viscous"):
        assert word in out


def test_no_traceback_from_the_console(tmp_path):
    bad = _write(tmp_path, GATE.replace("dim = 2", "dim = 4"))
    r = subprocess.run([sys.executable, "-m", "tisph", "check", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2
    assert "dim: invalid value 4 (allowed: 1, 2, 3)" in r.stderr and "Traceback" not in r.stderr


def test_schema_lists_every_section(capsys):
    assert cli.main(["schema"]) == 0
    out = capsys.readouterr().out
    for key in ("`dx`", "`physics.density`", "`[[wall]] layers`", "`effects.gravity kind=uniform: g`", "`effects.energy.kind`", "`output.gauges`"):
        assert key in out


def _body_scene(body, av_walls="free_slip", extra_effects=None):
    from tisph.scene.format import from_dict

    eff = {"gravity": {"kind": "uniform", "g": [0.0, -9.81]},
           "artificial_viscosity": {"kind": "monaghan1992", "alpha": 0.02, "walls": av_walls}}
    eff |= extra_effects or {}
    return from_dict({"dim": 2, "dx": 0.012, "end_time": 0.5, "fluid": [{"min": [0.0, 0.0], "max": [0.6, 0.3]}],
                      "wall": [{"kind": "tank", "min": [0.0, 0.0], "max": [1.61, 0.6]}], "body": [body],
                      "effects": eff})


def test_c0_counts_a_body_only_where_it_pushes_water():
    """c0 = 10 x max(sqrt(2 g H), |v0|, the speed of a face moving into water): a gate lifted
    at 4.5 m/s (its top face rises in air) and a piston moving away from the water leave
    c0 at 10 sqrt(2 g H); a piston pushing into the water at 4 m/s and a plate lowered into
    it set 40 m/s; with a no-slip viscous wall term the sliding gate drags water and counts
    again. The guard's bound keeps the full body speed."""
    c_grav = 10 * (2 * 9.81 * 0.3) ** 0.5
    gate = {"name": "gate", "min": [0.6, 0.0], "max": [0.636, 0.6],
            "motion": {"law": "linear", "axis": "y", "t0": 0.0, "t1": 0.7 / 4.5, "end": 0.7}}
    s = _body_scene(gate)
    assert s.derived.c0 == pytest.approx(c_grav)
    assert s.derived.u_body == pytest.approx(4.5)
    assert _body_scene(gate, av_walls="no_slip").derived.c0 == pytest.approx(45.0)
    assert _body_scene(gate, extra_effects={"laminar_viscosity": {"kind": "morris1997", "nu": 1e-6}}).derived.c0 \
        == pytest.approx(45.0)
    away = {"name": "p", "min": [0.6, 0.0], "max": [0.636, 0.6],
            "motion": {"law": "linear", "axis": "x", "t0": 0.0, "t1": 0.1, "end": 0.4}}
    assert _body_scene(away).derived.c0 == pytest.approx(c_grav)
    push = {"name": "p", "min": [0.9, 0.0], "max": [0.936, 0.6],
            "motion": {"law": "linear", "axis": "x", "t0": 0.0, "t1": 0.1, "end": -0.4}}
    assert _body_scene(push).derived.c0 == pytest.approx(40.0)
    # Lowered into the water (its bottom face below the surface, moving down): counts.
    lower = {"name": "g", "min": [0.6, 0.2], "max": [0.636, 0.6],
             "motion": {"law": "linear", "axis": "y", "t0": 0.0, "t1": 0.05, "end": -0.2}}
    assert _body_scene(lower).derived.c0 == pytest.approx(40.0)


def test_check_warns_about_still_water_without_its_defaults(tmp_path, capsys):
    """tisph check: continuity density without density diffusion run longer than 3 sqrt(H/g),
    and no positive-pressure artificial stress with the cubic spline at h = 1.3 dx, are
    warned about; the built-in scenes (which carry both) are not."""
    assert cli.main(["check", "hydrostatic"]) == 0
    assert "warning" not in capsys.readouterr().out
    args = ["check", "hydrostatic", "--set", "effects.density_diffusion=off", "--set", "effects.tensile_correction=off"]
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "without density diffusion for 16 sqrt(H/g)" in out
    assert "no artificial stress for p > 0" in out
    # A short run (2 sqrt(H/g)) is not warned about the diffusion.
    assert cli.main(args + ["--set", "end_time=0.6"]) == 0
    assert "without density diffusion" not in capsys.readouterr().out


def _every_part_scene():
    """A scene with one item of every array, a pressure sensor and an effect with parameters."""
    from tisph.scene.format import from_dict

    return from_dict({
        "dim": 2, "dx": 0.02, "end_time": 1.0, "fluid": [{"min": [0.0, 0.0], "max": [0.4, 0.4]}],
        "wall": [{"kind": "tank", "min": [0.0, 0.0], "max": [1.5, 0.8]}],
        "body": [{"name": "plate", "min": [1.0, 0.0], "max": [1.06, 0.8],
                  "motion": {"law": "sine", "axis": "y", "amplitude": 0.01, "period": 1.0}}],
        "source": [{"at": [0.7, 0.6], "radius": 0.04, "rate": 0.01, "t1": 0.5}],
        "sink": [{"min": [1.2, 0.0], "max": [1.5, 0.05]}],
        "effects": {"gravity": {"kind": "uniform", "g": [0.0, -9.81]}},
        "output": {"pressure_probes": [{"at": [0.2, 0.0]}]}})


def test_every_declared_parameter_is_in_the_schema_and_the_resolved_scene():
    """Each parameter declared on a scene object's fields is a row of `tisph schema` and a
    key of resolved_dict (run.json), in its table."""
    from tisph.scene.format import (ARRAYS, MOTION_COMMON, MOTION_LAWS, PRESSURE_PROBE, SECTIONS, TOP,
                                    resolved_dict, schema_markdown)

    schema, r = schema_markdown(), resolved_dict(_every_part_scene())
    tables = [("", TOP, r)] + [(f"{k}.", ps, r[k]) for k, ps in SECTIONS.items()]
    tables += [(f"[[{k}]] ", ps, r[k][0]) for k, ps in ARRAYS.items()]
    tables += [("output.pressure_probes[k].", PRESSURE_PROBE, r["output"]["pressure_probes"][0]),
               ("[body.motion] ", MOTION_COMMON, r["body"][0]["motion"]),
               ("[body.motion] law=sine: ", MOTION_LAWS["sine"], r["body"][0]["motion"])]
    for prefix, params, resolved in tables:
        for p in params:
            assert f"| `{prefix}{p.key}` |" in schema
            assert p.key in resolved, (prefix, p.key)
    assert list(r["physics"]) == [p.key for p in SECTIONS["physics"]]


def test_a_scene_field_must_say_what_it_is():
    """A field of a scene object declared without param(), table(), pairs() or internal()
    is refused when its table is read (at import for the scene's own classes)."""
    from dataclasses import dataclass

    from tisph.scene.params import param, params_of

    @dataclass(frozen=True)
    class Section:
        a: float = param("float", 1.0, doc="declared")
        b: float = 0.0

    with pytest.raises(TypeError, match=r"Section\.b: a scene field must be declared"):
        params_of(Section)


def test_every_parameter_type_has_a_validator():
    from tisph.scene.format import ARRAYS, EFFECTS, MOTION_COMMON, MOTION_LAWS, PRESSURE_PROBE, SECTIONS, TOP, VALIDATORS

    params = TOP + MOTION_COMMON + PRESSURE_PROBE + [p for ps in [*SECTIONS.values(), *ARRAYS.values(),
                                                                  *MOTION_LAWS.values()] for p in ps]
    params += [p for kinds in EFFECTS.values() for ps in kinds.values() for p in ps]
    assert {p.type for p in params} == set(VALIDATORS)


def test_check_warnings_come_from_the_declarations_in_order():
    """The warnings about an effect family come from its declaration, whether it is on or
    off: first each family's (artificial viscosity), then the scene's own (c0, density),
    then each family's about still water (density diffusion, tensile correction)."""
    from tisph.scene.derived import warnings

    off = ["effects.artificial_viscosity=off", "effects.density_diffusion=off", "effects.tensile_correction=off",
           "physics.c0=1.0"]
    got = [w.split(" ")[:2] for w in warnings(load_scene("hydrostatic", off))]
    assert got == [["artificial", "viscosity"], ["c0", "="], ["continuity", "density"], ["no", "artificial"]]
    got = [w.split(" ")[:2] for w in warnings(load_scene("hydrostatic", off + ["physics.density='summation'"]))]
    assert got == [["artificial", "viscosity"], ["c0", "="], ["plain", "summation"], ["no", "artificial"]]
    assert warnings(load_scene("hydrostatic")) == []
