"""Sources, sinks and the reserve (tisph.sph.pour): a source emits at the rate it states, a
sink removes what reaches it, the mass is accounted, a reserve slot takes part in no pass
(the water of a scene with a reserve is bitwise that of the scene without one) and a run
continued from a snapshot equals the uninterrupted one."""

import numpy as np
import pytest

from tisph.scene.format import SceneError, from_dict

DX = 0.02
RHO0 = 1000.0


def _scene(**extra):
    """A 1 m x 1 m tank with a 10 cm layer of water, a source above it on the left and a
    sink in the right bottom corner."""
    raw = {
        "dim": 2, "dx": DX, "end_time": 1.0,
        "fluid": [{"min": [0.0, 0.0], "max": [1.0, 0.1]}],
        "wall": [{"kind": "tank", "min": [0.0, 0.0], "max": [1.0, 1.0]}],
        "source": [{"at": [0.3, 0.7], "radius": 0.04, "rate": 0.02, "velocity": [0.0, -2.0]}],
        "sink": [{"min": [0.8, 0.0], "max": [1.0, 0.06]}],
        "effects": {"gravity": {"kind": "uniform", "g": [0.0, -9.81]},
                    "artificial_viscosity": {"kind": "monaghan1992", "alpha": 0.02}},
        "output": {"interval": 0.1},
    }
    raw.update(extra)
    return from_dict(raw, "pour.toml")


@pytest.fixture(scope="module")
def poured():
    """The scene run to 0.5 s, its diagnostics and state at 0.25 and 0.5 s."""
    from tisph.sph.simulation import Simulation

    sim = Simulation(_scene(), deterministic=True)
    out = []
    for t in (0.25, 0.5):
        sim.advance_to(t)
        out.append((sim.diagnostics(), sim.state()))
    yield sim, out
    sim.close()


def test_the_reserve_holds_what_the_sources_emit_over_the_run():
    s = _scene()
    assert s.derived.n_reserve == round(0.02 / DX ** 2 * 1.0)  # rate / dx^2 particles a second, 1 s
    assert _scene(reserve=7).derived.n_reserve == 7


def test_a_source_emits_at_its_rate_and_a_sink_removes_what_reaches_it(poured):
    sim, out = poured
    m = sim.constants.m
    n0 = sim.n_fluid
    for (d, st), t in zip(out, (0.25, 0.5)):
        emitted = 0.02 * RHO0 * t  # rate x rho0 x t (kg per metre of depth)
        assert abs(d["emitted_mass"] - emitted) <= m + 1e-6  # the last particle owed may be a step away
        # The mass balance closes exactly: initial + emitted - drained = the fluid's
        assert d["fluid_mass"] == pytest.approx(n0 * m + d["emitted_mass"] - d["drained_mass"], abs=1e-3)
        assert d["fluid_count"] + d["reserve"] == sim.nf
        fl = st["kind"] == 0
        assert fl.sum() == d["fluid_count"]
        in_sink = fl & (st["x"][:, 0] >= 0.8) & (st["x"][:, 1] <= 0.06)
        assert not in_sink.any()
        assert d["lost"] == 0 and d["inside_solid"] == 0 and d["nonfinite"] == 0
    assert out[1][0]["drained_mass"] > out[0][0]["drained_mass"] > 0  # the layer flows into the sink
    # the emitted water is where the source put it, moving down (above where it splashes)
    st = out[0][1]
    born = (st["kind"] == 0) & (st["x"][:, 1] > 0.45)
    assert born.sum() > 0 and np.all(st["v"][born, 1] < 0) and np.all(np.abs(st["x"][born, 0] - 0.3) < 0.1)


def test_the_series_have_the_pour_columns(poured):
    from tisph.run.output import series_columns
    from tisph.scene.derived import POUR_COLUMNS

    sim, out = poured
    cols = series_columns(sim.scene)
    assert all(c in cols for c in POUR_COLUMNS)
    assert all(c in out[0][0] for c in POUR_COLUMNS)


def test_a_reserve_changes_nothing_of_the_water():
    """Reserve slots are in no pass: with an unused reserve (and the pointer's emitter and
    drain off) the water is bitwise the water without one."""
    from tisph.scene.format import load_scene
    from tisph.sph.simulation import Simulation

    states = []
    for extra in ([], ["reserve=300"]):
        sim = Simulation(load_scene("gate", ["dx=0.05"] + extra), deterministic=True)
        sim.advance_to(0.3)
        st, d = sim.state(), sim.diagnostics()
        fl = st["kind"] == 0
        states.append((st["id"][fl], st["x"][fl], st["v"][fl], st["rho"][fl], d["kinetic_energy"]))
        sim.close()
    (ia, xa, va, ra, ka), (ib, xb, vb, rb, kb) = states
    assert np.array_equal(ia, ib) and np.array_equal(xa, xb) and np.array_equal(va, vb) and np.array_equal(ra, rb)
    assert ka == kb


def test_a_run_continued_from_a_snapshot_equals_the_uninterrupted_one(poured):
    from tisph.sph.simulation import Simulation

    sim, out = poured
    other = Simulation(_scene(), deterministic=True)
    other.advance_to(0.25)
    snap = other.snapshot_arrays()
    other.advance_to(0.4)  # on past the snapshot (more emitted and drained), then back
    other.restore(snap)
    other.advance_to(0.5)
    a, b = out[1][1], other.state()
    for k in ("kind", "x", "v", "rho"):
        assert np.array_equal(a[k], b[k]), k
    assert other.diagnostics()["emitted_mass"] == out[1][0]["emitted_mass"]
    other.close()


@pytest.mark.parametrize("change, key", [
    ({"source": [{"at": [0.5, -0.01], "rate": 0.01}]}, "source[0].at"),
    ({"source": [{"at": [0.5, 0.5], "rate": 0.01, "t0": 0.5, "t1": 0.2}]}, "source[0].t1"),
    ({"source": [{"at": [0.5, 0.5], "rate": 0.0}]}, "source[0].rate"),
    ({"sink": [{"min": [0.5, 0.5], "max": [0.4, 0.6]}]}, "sink[0].max"),
])
def test_bad_sources_and_sinks_name_the_key(change, key):
    with pytest.raises(SceneError) as e:
        _scene(**change)
    assert key in str(e.value)


def test_3d_with_verlet_lists_pours_and_drains_and_keeps_the_mass():
    """In 3D the passes walk Verlet lists: any exchange with the reserve makes them stale, so
    a drained particle is in no list and an emitted one in its neighbours'."""
    from tisph.scene.format import load_scene
    from tisph.sph.simulation import Simulation

    s = load_scene("dam_break_3d", ["dx=0.05", "source=[{at=[0.9,0.2,0.4], radius=0.06, rate=0.02,"
                                    " velocity=[0.0,0.0,-1.0]}]", "sink=[{min=[0.0,0.0,0.0], max=[0.15,0.4,0.08]}]"])
    sim = Simulation(s)
    assert sim.lists is not None
    sim.advance_to(0.3)
    d, st = sim.diagnostics(), sim.state()
    m = sim.constants.m
    assert d["emitted_mass"] > 0 and d["drained_mass"] > 0
    assert d["fluid_mass"] == pytest.approx(sim.n_fluid * m + d["emitted_mass"] - d["drained_mass"], abs=1e-3)
    fl = st["kind"] == 0
    assert not np.any(fl & (st["x"][:, 0] <= 0.15) & (st["x"][:, 1] <= 0.4) & (st["x"][:, 2] <= 0.08))
    assert d["lost"] == 0 and d["inside_solid"] == 0 and d["nonfinite"] == 0 and d["max_density_error"] < 0.05
    sim.close()


def test_a_run_that_starts_dry_counts_the_steps_of_the_water_it_pours(tmp_path):
    """The run's cost counts the fluid particle-steps of the water there is (the fluid count
    at each output time, between two of them their mean), not those of the initial fluid:
    a tank that starts dry does fluid particle-steps once the source pours."""
    import csv

    from tisph.run.runner import RunOptions, run

    dry = _scene(fluid=[], sink=[])
    assert dry.derived.n_fluid == 0
    res = run(dry, RunOptions(out=tmp_path / "run", until=0.3, quiet=True))
    s = res.summary
    with open(tmp_path / "run" / "series.csv") as f:
        rows = list(csv.DictReader(f))
    counts = [float(r["fluid_count"]) for r in rows]
    assert counts[0] == 0 and counts[-1] > 0
    fluid_steps = s["particle_steps_per_second"] * s["wall_seconds"]
    # between what the water at the end would do over every step and nothing
    assert 0 < fluid_steps < counts[-1] * s["steps"]
