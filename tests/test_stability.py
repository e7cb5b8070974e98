"""Guard rails and restart (issue: hard cases stay numerically stable)."""

import json

import numpy as np
import pytest

from conftest import SCENES, make_sim
from tisph import cli


MIX = str(SCENES / "restart_mix.toml")  # Shepard density, XSPH, energy equation and a gate


def _differing(a: dict, b: dict) -> list:
    """Snapshot keys of the simulation state whose arrays are not bitwise equal (or present in
    only one); the `run.*` keys are the run writer's CSV row counts, not state."""
    a = {k: v for k, v in a.items() if not k.startswith("run.")}
    b = {k: v for k, v in b.items() if not k.startswith("run.")}
    return sorted(set(a) ^ set(b)) + [k for k in sorted(set(a) & set(b)) if not np.array_equal(a[k], b[k])]


@pytest.fixture(scope="module")
def mix_run(tmp_path_factory):
    """`tisph run` of the restart scene to 0.1 s with snapshots every 0.05 s (stops at the
    output times 0.05 and 0.1), and its final snapshot."""
    out = tmp_path_factory.mktemp("mix") / "run"
    assert cli.main(["run", MIX, "--out", str(out), "--until", "0.1", "--snapshots", "0.05", "--quiet"]) == 0
    final = dict(np.load(out / "snapshots" / "000002.npz"))
    assert float(final["t"]) == pytest.approx(0.1)
    return out, final


def test_restart_scene_exercises_every_piece(mix_run):
    """The restart checks below can only see what the scene exercises: between 0.05 s and
    0.1 s the Shepard re-initialisation runs (every 7 steps), XSPH moves particles, the
    energy equation heats, the gate moves."""
    out, final = mix_run
    mid = dict(np.load(out / "snapshots" / "000001.npz"))
    assert final["launches"] - mid["launches"] > 7
    assert np.abs(final["fx.xsph.dv"]).max() > 1e-4
    assert final["fx.energy.e"].max() > 0.0 and not np.array_equal(final["fx.energy.e"], mid["fx.energy.e"])
    gate = final["kind"] == 2
    assert np.all(final["v"][gate, 1] > 0.0)


def test_warmup_changes_nothing(mix_run):
    """`warmup()` (which the CLI calls before the first step) leaves the trajectory as it
    is: the API run without warmup, stopped at the same output times, equals the CLI run
    bitwise in every snapshot key."""
    _, ref = mix_run
    a = make_sim(MIX)
    a.advance_to(0.05)
    a.advance_to(0.1)
    got = a.snapshot_arrays()
    a.close()
    assert _differing(got, ref) == []


def test_resume_is_bitwise(mix_run):
    """N steps + snapshot + restore + warmup + M steps equals N + M steps, bitwise in every
    snapshot key (CPU, deterministic), through the API."""
    out, ref = mix_run
    c = make_sim(MIX)
    c.restore(dict(np.load(out / "snapshots" / "000001.npz")))
    c.warmup()
    c.advance_to(0.1)
    got = c.snapshot_arrays()
    c.close()
    assert _differing(got, ref) == []


def test_step_kernel_equals_its_passes_launched_one_by_one(mix_run):
    """A run launches a step as one kernel; tisph bench launches its passes as kernels of
    their own (`step(fused=False)`) to split the time by pass. The same loops: 0.05 s of the
    restart scene (Shepard, XSPH, energy, a gate) the second way equals the CLI run's
    snapshot bitwise. And the state at t = 0 that the step kernel's starting mode leaves is
    what the passes launched one by one give: same forces, nothing moved."""
    out, _ = mix_run
    mid = dict(np.load(out / "snapshots" / "000001.npz"))
    b = make_sim(MIX)
    f = b.particles
    a0, drho0, x_start = f.a.to_numpy(), f.drho.to_numpy(), f.x.to_numpy()
    assert np.array_equal(x_start[: b.nf], f.x0.to_numpy()[: b.nf]) and np.abs(a0).max() > 1.0
    work = b.bodies.work_io.read()  # the force pass adds the bodies' power: put it back after
    b.pressure.refresh()
    b.grid.build(f.x)
    b.walls.compute_wall_pressure()
    b.equations.compute_forces()
    assert np.array_equal(f.a.to_numpy(), a0) and np.array_equal(f.drho.to_numpy(), drho0)
    assert b.bodies.work_io.read()["power"] == 2 * work["power"] != 0.0
    b.bodies.work_io.write(work)
    step = b.integrator.step
    b.integrator.step = lambda: step(fused=False)
    b.advance_to(0.05)
    got = b.snapshot_arrays()
    b.close()
    assert _differing(got, mid) == []


def test_cli_resume_is_bitwise(mix_run, tmp_path):
    """`tisph run --resume` from the 0.05 s snapshot to 0.1 s writes the same final
    snapshot as the uninterrupted run, bitwise in every key."""
    out, ref = mix_run
    out2 = tmp_path / "resumed"
    assert cli.main(["run", MIX, "--out", str(out2), "--until", "0.1", "--snapshots", "0.05", "--quiet",
                     "--resume", str(out / "snapshots" / "000001.npz")]) == 0
    got = dict(np.load(out2 / "snapshots" / "000001.npz"))
    assert _differing(got, ref) == []


def test_cli_resume_continues(tmp_path, capsys):
    out1, out2 = tmp_path / "a", tmp_path / "b"
    scene = str(SCENES / "gate_coarse.toml")
    assert cli.main(["run", scene, "--out", str(out1), "--until", "0.2", "--snapshots", "0.1", "--quiet"]) == 0
    snap = out1 / "snapshots" / "000001.npz"
    assert cli.main(["run", scene, "--out", str(out2), "--until", "0.3", "--resume", str(snap), "--quiet"]) == 0
    rows = (out2 / "series.csv").read_text().splitlines()
    assert rows[1].startswith("0.1,") and rows[-1].startswith("0.3,")
    assert json.loads((out2 / "run.json").read_text())["resumed_from"] == str(snap)
    capsys.readouterr()
    code = cli.main(["run", "gate", "--out", str(tmp_path / "c"), "--resume", str(snap), "--quiet"])
    assert code == 2 and "--resume" in capsys.readouterr().err


def test_guard_stops_a_blow_up(tmp_path, capsys):
    """A far too soft EOS (c0 = 2.5 m/s for a 1 m column: 43% compression at rest) with no
    viscosity crushes the bottom particles: the guard stops with a one-line reason, a last
    good snapshot, and valid series rows up to that point."""
    out = tmp_path / "run"
    code = cli.main(["run", str(SCENES / "gate_coarse.toml"), "--out", str(out), "--quiet",
                     "--set", "physics.c0=2.5", "--set", "effects.artificial_viscosity.alpha=0.0", "--until", "2.0"])
    err = capsys.readouterr().err
    assert code == 3
    assert "tisph: error: run stopped at t = " in err and "particle" in err and "last good state" in err
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "failed" and meta["failure"]
    z = np.load(out / "snapshots" / "last_good.npz")
    rows = (out / "series.csv").read_text().splitlines()
    assert float(rows[-2].split(",")[0]) == pytest.approx(float(z["t"]))


def test_guard_passes_the_hydrostatic_tank():
    from tisph.run.guard import Guard

    sim = make_sim(str(SCENES / "hydro_small.toml"))
    g = Guard(sim.scene)
    sim.advance_to(0.2)
    assert g.check(sim.diagnostics()) is None
    sim.close()



def test_a_splash_above_the_domain_top_is_in_the_air_not_lost():
    """A block of water thrown up at 3 m/s in an open tank rises 0.46 m, its lowest particle
    0.2 m above the domain's top (the gate scene's climbing film: a splash whose ballistic top lies above the
    domain): above the top, against gravity, it is in the air, not lost, and the guard lets
    the run go on (the neighbour grid clamps it into its top cells, where its pairs are
    still found by distance); it falls back into the tank. Beyond a side it would be lost."""
    from tisph.run.guard import Guard
    from tisph.scene.format import from_dict
    from tisph.sph.simulation import Simulation

    scene = from_dict({
        "dim": 2, "dx": 0.02, "end_time": 0.7,
        "domain": {"min": [-0.1, -0.1], "max": [0.5, 0.35]},
        "fluid": [{"min": [0.1, 0.1], "max": [0.2, 0.16], "velocity": [0.0, 3.0], "pressure": "zero"}],
        "wall": [{"kind": "tank", "min": [0.0, 0.0], "max": [0.4, 0.3]}],
        "physics": {"density": "continuity", "momentum": "rho_squared"},
        "effects": {"gravity": {"kind": "uniform", "g": [0.0, -9.81]},
                    "artificial_viscosity": {"kind": "monaghan1992", "alpha": 0.02}},
        "output": {"interval": 0.05}})
    sim = Simulation(scene)
    guard = Guard(scene)
    sim.advance_to(0.3)  # near the apex
    d = sim.diagnostics()
    y = sim.state()["x"][: sim.nf, 1]
    assert y.min() > 0.45 and d["lost"] == 0 and d["nonfinite"] == 0, (y.min(), d["lost"])
    assert guard.check(d) is None
    sim.advance_to(0.7)  # back in the tank
    d = sim.diagnostics()
    y = sim.state()["x"][: sim.nf, 1]
    assert np.median(y) < 0.1 and d["lost"] == 0 and guard.check(d) is None, (np.median(y), d)
    sim.close()


BIG = """# A 2D tank of 62 500 fluid particles (above tisph.sph.simulation.SERIAL_BELOW).
dim = 2
dx = 0.004
end_time = 0.0002
[[fluid]]
min = [0.0, 0.0]
max = [1.0, 1.0]
[[wall]]
kind = "tank"
min = [0.0, 0.0]
max = [1.6, 1.2]
[physics]
density = "continuity"
momentum = "rho_squared"
c0 = 44.3
[effects.gravity]
kind = "uniform"
g = [0.0, -9.81]
[effects.artificial_viscosity]
kind = "monaghan1992"
alpha = 0.02
[output]
interval = 0.0002
"""


def test_deterministic_runs_above_the_serial_limit_are_bitwise_equal(tmp_path):
    """Above SERIAL_BELOW particles the counting sort runs in parallel and the order of
    particles within a cell depends on thread timing; `--deterministic` serialises it.
    Two `tisph run --deterministic` runs of a dam break with 62 500 fluid particles
    (7 steps) write bitwise-equal final snapshots (every key). (Measured on this 2-core
    machine: two runs of the same scene without the flag differ in v, a and drho after
    those 7 steps.)"""
    from tisph.sph.simulation import SERIAL_BELOW

    scene = tmp_path / "big.toml"
    scene.write_text(BIG)
    snaps = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        assert cli.main(["run", str(scene), "--out", str(out), "--deterministic", "--snapshots", "0.0002",
                         "--quiet"]) == 0
        meta = json.loads((out / "run.json").read_text())
        assert meta["particles"] >= SERIAL_BELOW and meta["steps"] >= 5
        snaps.append(dict(np.load(sorted((out / "snapshots").glob("*.npz"))[-1])))
    assert float(snaps[0]["t"]) == pytest.approx(0.0002)
    assert _differing(snaps[0], snaps[1]) == []


@pytest.mark.slow
def test_the_papers_scene_at_1_cm_runs_its_6_s_and_agrees_with_2_cm(tmp_path):
    """The gate scene at half its dx (1 cm, 10 404 fluid) for its full 6 s with the default
    physics, as `tisph run` runs it: no guard stop, nothing lost, inside a solid or
    non-finite, the mechanical energy never above its start by more than 0.1 %, and the share
    past the gate at 2.4 s within 3 % of the 2 cm run's (measured: 35.86 % vs 35.91 %; 471 s
    wall on 2 threads)."""
    import csv

    shares = {}
    for dx in (0.02, 0.01):
        out = tmp_path / f"gate_{dx}"
        assert cli.main(["run", "gate", "--set", f"dx={dx}", "--out", str(out), "--quiet"]) == 0
        rows = list(csv.DictReader(open(out / "series.csv")))
        assert float(rows[-1]["t"]) == pytest.approx(6.0)
        for r in rows:
            assert r["lost"] == r["inside_solid"] == r["nonfinite"] == "0", r
        e = [float(r["mechanical_energy"]) for r in rows]
        assert max(e) <= e[0] * 1.001
        n = json.loads((out / "run.json").read_text())["fluid_particles"]
        at = min(rows, key=lambda r: abs(float(r["t"]) - 2.4))
        shares[dx] = float(at["gate_right"]) / n
    assert shares[0.01] == pytest.approx(shares[0.02], rel=0.03)
