"""`tisph run` writes the documented outputs; the CLI is a thin layer over the API."""

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, SCENES
from tisph import cli


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_run_writes_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(["run", str(SCENES / "gate_coarse.toml"), "--out", str(out), "--until", "0.2",
                     "--snapshots", "0.1", "--quiet"])
    assert code == 0
    msg = capsys.readouterr().out
    assert "simulated 0.2 s" in msg and "particle-steps/s" in msg
    series = _rows(out / "series.csv")
    assert [float(r["t"]) for r in series] == pytest.approx([0.0, 0.05, 0.1, 0.15, 0.2])
    for col in ("dt", "gate_opening", "kinetic_energy", "potential_energy", "mechanical_energy", "max_speed",
                "max_density_error", "mean_density_error", "gate_left", "gate_right", "level_0", "level_1", "lost"):
        assert col in series[0]
    assert float(series[-1]["gate_opening"]) == pytest.approx(0.08)
    probes = _rows(out / "probes.csv")
    assert {r["id"] for r in probes} == {"100", "300"}
    assert list(probes[0]) == ["t", "id", "x", "y", "ux", "uy", "vx", "vy"]
    assert float(probes[0]["ux"]) == 0.0
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "finished" and meta["steps"] > 0 and meta["arch"] in ("x64", "arm64")
    assert meta["scene"]["physics"]["density"] == "continuity"
    for k in ("tisph", "taichi", "numpy"):
        assert k in meta["versions"]
    snaps = sorted((out / "snapshots").glob("*.npz"))
    assert [s.name for s in snaps] == ["000000.npz", "000001.npz", "000002.npz"]
    z = np.load(snaps[-1])
    assert set(z.files) >= {"t", "id", "kind", "x", "v", "rho", "p", "m"}
    assert z["x"].shape == (len(z["id"]), 2) and float(z["t"]) == pytest.approx(0.2)
    assert set(np.unique(z["kind"])) == {0, 1, 2}


def test_scenes_lists_builtins(capsys):
    assert cli.main(["scenes"]) == 0
    out = capsys.readouterr().out
    assert "gate" in out and "dam_break_3d" in out


def test_bad_arch_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["run", "gate", "--arch", "tpu"])
    assert e.value.code == 2


def test_3d_scene_runs(tmp_path):
    import tisph

    s = tisph.load_scene("dam_break_3d")
    sim = tisph.Simulation(s)
    sim.advance_to(0.05)
    d = sim.diagnostics()
    assert d["nonfinite"] == 0 and d["lost"] == 0 and d["kinetic_energy"] > 0
    assert sim.state()["x"].shape[1] == 3
    sim.close()


def test_bench_effects_table_and_csv(tmp_path, capsys):
    out = tmp_path / "bench"
    code = cli.main(["bench", "effects", str(SCENES / "hydro_small.toml"), "--steps", "3", "--rounds", "1",
                     "--set", "effects.xsph.kind=monaghan1989", "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "| effect | kind | step with (ms) | step without (ms) | share of the step (median, range over rounds) |" in text
    rows = _rows(out / "bench_effects.csv")
    assert [r["effect"] for r in rows] == ["all", "gravity", "artificial_viscosity", "xsph"]
    assert all(float(r["step_ms_without"]) > 0 for r in rows)
    for r in rows[1:]:  # each share with its range over the rounds; unsettled ones are said to be
        assert float(r["share_min"]) <= float(r["share_percent"]) <= float(r["share_max"])
        assert (r["settled"] == "True") == bench_settled(r) and ("within noise" in text or r["settled"] == "True")


def bench_settled(row) -> bool:
    lo, hi, med = float(row["share_min"]), float(row["share_max"]), float(row["share_percent"])
    return int(row["rounds"]) >= 3 and hi - lo < abs(med)


def test_bench_modes(capsys):
    assert cli.main(["bench", "effect", "gate"]) == 2
    assert "unknown mode 'effect'" in capsys.readouterr().err


def test_bench_throughput_small_case(tmp_path, capsys):
    """`tisph bench --sizes` runs a case and reports its counts and the split of a step."""
    code = cli.main(["bench", "--sizes", "2d:0.05", "--steps", "5", "--out", str(tmp_path)])
    assert code == 0
    out = capsys.readouterr().out
    assert "| 2d:0.05 | 441 |" in out  # (1 m / dx + 1)^2 particles, as the peer counts them
    rows = list(csv.DictReader(open(tmp_path / "bench.csv")))
    r = rows[0]
    assert int(r["steps"]) == 5 and float(r["particle_steps_per_second"]) > 0
    split = sum(float(r[k]) for k in ("neighbour_search_pct", "density_pct", "wall_pressure_pct", "forces_pct",
                                      "integration_pct", "output_checks_pct"))
    assert split == pytest.approx(100.0, abs=0.5)
    assert float(r["mean_dt"]) > 0


def test_bench_unknown_size(capsys):
    assert cli.main(["bench", "--sizes", "huge"]) == 2
    assert "--sizes: unknown case 'huge'" in capsys.readouterr().err


def test_a_second_process_loads_every_kernel_from_the_offline_cache(tmp_path):
    """Two runs of a scene under different Python hash seeds: the second compiles nothing (its
    kernels' keys in Taichi's offline cache are the first's). A layout that followed a set's
    order, which changes with the hash seed, made every process compile every kernel again."""
    cache = tmp_path / "cache"
    kernels = {}
    for seed in ("1", "2"):
        env = dict(os.environ, TISPH_CACHE_DIR=str(cache), PYTHONHASHSEED=seed, PYTHONPATH=str(ROOT))
        res = subprocess.run([sys.executable, "-m", "tisph", "run", str(SCENES / "free_fall.toml"), "--until", "0.01",
                              "--out", str(tmp_path / f"run{seed}"), "--quiet"], env=env, capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, res.stderr
        kernels[seed] = sorted(p.name for p in cache.glob("*.tic"))
    assert kernels["1"] and kernels["2"] == kernels["1"]
