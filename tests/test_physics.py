"""Short runs checked against analytical references (not against tisph itself)."""

import numpy as np
import pytest

from conftest import SCENES, make_sim

G = 9.81


def test_hydrostatic_tank_bottom_pressure():
    """Still water 0.4 m deep, 1 s: bottom-row pressure = rho0 g (H - y) within 5% on
    average, and the water stays at rest (max speed < 0.05 m/s, 1.8% of sqrt(2 g H);
    measured 0.03 m/s)."""
    sim = make_sim(str(SCENES / "hydro_small.toml"))
    sim.run(until=1.0)
    d = sim.diagnostics()
    st = sim.state()
    fluid = st["kind"] == 0
    x, p = st["x"][fluid], st["p"][fluid]
    bottom = x[:, 1] < 0.02
    H = 0.4
    ref = 1000.0 * G * (H - x[bottom, 1])
    assert abs(p[bottom].mean() / ref.mean() - 1.0) < 0.05
    assert d["max_speed"] < 0.05
    assert abs(d["level_0"] - H) < 0.01
    assert d["lost"] == 0 and d["inside_solid"] == 0 and d["nonfinite"] == 0
    sim.close()


def test_free_fall_centre_of_mass():
    """A detached block accelerates at g: internal SPH forces are antisymmetric, so its
    centre of mass follows y0 - g t^2 / 2 (up to float32 round-off)."""
    sim = make_sim(str(SCENES / "free_fall.toml"))
    y0 = sim.state()["x"][:, 1].mean()
    ts, ys = [], []
    for t in (0.1, 0.2, 0.3):
        sim.advance_to(t)
        ts.append(t)
        ys.append(sim.state()["x"][:, 1].astype(np.float64).mean())
    expected = y0 - 0.5 * G * np.array(ts) ** 2
    np.testing.assert_allclose(ys, expected, atol=2e-4)
    # Second difference of the centre of mass: acceleration g.
    acc = (ys[2] - 2 * ys[1] + ys[0]) / 0.1**2
    assert acc == pytest.approx(-G, rel=2e-3)
    vy = sim.state()["v"][:, 1].mean()
    assert vy == pytest.approx(-G * 0.3, rel=1e-3)
    sim.close()


def test_coarse_gate_run_keeps_particles():
    """Coarse gate scene for 2 s (gate opens, water flows under it, gate closes): no
    particle lost, none inside a wall or the gate, water on both sides, left higher."""
    sim = make_sim(str(SCENES / "gate_coarse.toml"))
    rows = []
    sim.run(until=2.0, on_output=lambda s: rows.append(s.diagnostics()))
    for d in rows:
        assert d["lost"] == 0 and d["inside_solid"] == 0 and d["nonfinite"] == 0, d
        assert d["n_left"] + d["n_right"] <= sim.nf
    last = rows[-1]
    assert last["n_right"] > 0 and last["n_left"] > last["n_right"]
    assert last["level_0"] > last["level_1"] > 0
    # The gate is where its law says: lowest gate particle = opening + dx/2.
    st = sim.state()
    gate = st["kind"] == 2
    assert st["x"][gate, 1].min() == pytest.approx(0.0 + 0.02, abs=1e-5)
    sim.close()


def test_gate_particles_follow_the_law():
    sim = make_sim(str(SCENES / "gate_coarse.toml"))
    sim.advance_to(0.9)
    st = sim.state()
    gate = st["kind"] == 2
    opening = 0.12  # held from 0.3 s to 1.5 s
    assert st["x"][gate, 1].min() == pytest.approx(opening + 0.02, abs=1e-5)
    np.testing.assert_allclose(st["v"][gate], 0.0, atol=1e-6)  # at rest while held
    sim.advance_to(1.65)
    st = sim.state()
    assert st["x"][gate, 1].min() == pytest.approx(0.06 + 0.02, abs=1e-4)
    np.testing.assert_allclose(st["v"][gate, 1], -0.12 / 0.3, rtol=1e-5)
    sim.close()
