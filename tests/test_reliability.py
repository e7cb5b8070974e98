"""Nothing lost, nothing hung (issue 14): runs killed or interrupted mid-way leave valid
files and continue exactly; unwritable output ends with one line; oversized runs are
refused before anything is allocated. The runs are real `python -m tisph run` processes."""

import csv
import errno
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT, SCENES

SCENE = str(SCENES / "gate_coarse.toml")
# 0.02 s rows and 0.05 s snapshots over 0.3 s of the coarse gate scene (about 1100 steps).
RUN = [SCENE, "--until", "0.3", "--set", "output.interval=0.02", "--snapshots", "0.05", "--quiet"]
# Rows every 0.1 s (about 350 steps, 6 batches of steps): a signal lands between output times.
RUN_SIG = [SCENE, "--until", "0.3", "--set", "output.interval=0.1", "--snapshots", "0.1", "--quiet"]


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT)
    return env


def _start(args, cwd):
    return subprocess.Popen([sys.executable, "-m", "tisph", "run", *args], cwd=cwd, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _tisph(args, cwd, timeout=600):
    return subprocess.run([sys.executable, "-m", "tisph", *args], cwd=cwd, env=_env(), capture_output=True,
                          text=True, timeout=timeout)


def _error_lines(stderr):
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]


def _wait_rows(proc, path, rows, timeout=600):
    """Wait until `path` has at least `rows` data rows (the run is under way)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            pytest.fail(f"the run ended before it could be interrupted: {proc.communicate()}")
        if path.exists() and path.read_bytes().count(b"\n") > rows:
            return
        time.sleep(0.02)
    pytest.fail("the run did not get under way")


def _lines(path):
    return path.read_bytes().splitlines()


def _read_valid(out):
    """Every file of a run folder read back: CSVs parse with complete rows, run.json loads,
    every finished snapshot loads. Returns (series rows, probes rows, run.json)."""
    with open(out / "series.csv", newline="") as f:
        series = list(csv.DictReader(f))
    with open(out / "probes.csv", newline="") as f:
        probes = list(csv.DictReader(f))
    for rows in (series, probes):
        for r in rows:
            assert None not in r and all(v is not None and v != "" for v in r.values()), r
            [float(v) for v in r.values()]
    assert (out / "series.csv").read_bytes().endswith(b"\n")
    meta = json.loads((out / "run.json").read_text())
    for p in sorted((out / "snapshots").glob("*.npz")):
        with np.load(p) as z:
            for k in z.files:
                z[k]
    return series, probes, meta


def _reference(tmp_path_factory, args):
    out = tmp_path_factory.mktemp("ref") / "run"
    res = _tisph(["run", *args, "--out", str(out)], out.parent)
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run's files."""
    return _reference(tmp_path_factory, RUN)


@pytest.fixture(scope="module")
def reference_sig(tmp_path_factory):
    return _reference(tmp_path_factory, RUN_SIG)


def _assert_continuous_and_equal(out, reference, every=0.02):
    series, _, meta = _read_valid(out)
    t = [float(r["t"]) for r in series]
    assert t == pytest.approx([every * k for k in range(round(0.3 / every) + 1)], abs=1e-6)  # none missing or twice
    # CPU, fewer than 60 000 particles: deterministic, so the continued run equals the uninterrupted one.
    assert _lines(out / "series.csv") == _lines(reference / "series.csv")
    assert _lines(out / "probes.csv") == _lines(reference / "probes.csv")
    ref = json.loads((reference / "run.json").read_text())
    assert meta["status"] == "finished" and meta["final"] == ref["final"]
    with np.load(sorted((out / "snapshots").glob("*.npz"))[-1]) as a, \
            np.load(sorted((reference / "snapshots").glob("*.npz"))[-1]) as b:
        assert float(a["t_host"]) == float(b["t_host"]) == pytest.approx(0.3)
        for k in ("x", "v", "rho", "p", "a", "drho"):
            assert np.array_equal(a[k], b[k]), k
    return meta


def test_kill_9_leaves_valid_files_and_resume_latest_continues_exactly(tmp_path, reference):
    out = tmp_path / "run"
    proc = _start([*RUN, "--out", str(out)], tmp_path)
    _wait_rows(proc, out / "series.csv", 8)  # past t = 0.14: two snapshots are written
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    series, probes, meta = _read_valid(out)
    assert meta["status"] == "running"
    assert meta["progress"]["series_rows"] <= len(series) and float(series[-1]["t"]) <= 0.3
    assert len(probes) == 2 * len(series)  # both tracked particles at every output time
    snaps = sorted((out / "snapshots").glob("*.npz"))
    assert len(snaps) >= 2
    rows_before = len(series)
    res = _tisph(["run", *RUN, "--out", str(out), "--resume", "latest"], tmp_path)
    assert res.returncode == 0, res.stderr
    meta = _assert_continuous_and_equal(out, reference)
    assert meta["resumes"][0]["from"] == str(snaps[-1])
    assert rows_before > 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_with_status_and_snapshot_and_resumes_exactly(tmp_path, reference_sig, sig):
    out = tmp_path / "run"
    proc = _start([*RUN_SIG, "--out", str(out)], tmp_path)
    # The row at t = 0.1 is out; the signal goes at once (0.2 s of simulated time, about 700
    # steps, are left: on an idle CPU a fraction of a second, so a pause here let the run end).
    _wait_rows(proc, out / "series.csv", 2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err and "interrupted" in err
    series, _, meta = _read_valid(out)
    assert meta["status"] == "interrupted"
    t_stop = meta["simulated_time"]
    assert 0.1 <= t_stop < 0.3  # at the next output time or after the next batch of steps
    last = sorted((out / "snapshots").glob("*.npz"))[-1]
    with np.load(last) as z:  # the final snapshot: the state where the run stopped
        assert float(z["t_host"]) == t_stop and int(z["steps"]) == meta["total_steps"]
        assert int(z["run.series_rows"]) == len(series)
    res = _tisph(["run", *RUN_SIG, "--out", str(out), "--resume", "latest"], tmp_path)
    assert res.returncode == 0, res.stderr
    _assert_continuous_and_equal(out, reference_sig, every=0.1)


def test_sigint_stops_after_the_current_batch_between_output_times(tmp_path, reference_sig, monkeypatch, capsys):
    """In-process, deterministic: SIGINT arrives in the launch that takes the run past step
    400 (the rows are at steps 0, ~350, ~700; a small scene launches several steps at once):
    the run stops after that batch of steps, mid-interval, and continues exactly."""
    from tisph import cli
    from tisph.sph.integrator import Integrator

    real_steps = Integrator.steps
    sent = []

    def steps(self, n):
        real_steps(self, n)
        if self.launched >= 400 and not sent:
            sent.append(self.launched)
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(Integrator, "steps", steps)
    out = tmp_path / "run"
    assert cli.main(["run", *RUN_SIG, "--out", str(out)]) == 130
    assert "Traceback" not in capsys.readouterr().err
    monkeypatch.setattr(Integrator, "steps", real_steps)
    series, _, meta = _read_valid(out)
    assert meta["status"] == "interrupted" and len(series) == 2
    assert 400 <= meta["total_steps"] < 400 + 64 and 0.1 < meta["simulated_time"] < 0.2
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handlers are put back
    assert cli.main(["run", *RUN_SIG, "--out", str(out), "--resume", "latest"]) == 0
    _assert_continuous_and_equal(out, reference_sig, every=0.1)


def test_resume_a_snapshot_into_its_own_folder_cuts_the_rows_after_it(tmp_path, reference):
    """A finished run continued from an older snapshot of its own folder is refused (its
    newer snapshots would be overwritten); from its newest one, rows after it are dropped."""
    out = tmp_path / "run"
    res = _tisph(["run", *RUN, "--out", str(out), "--until", "0.2"], tmp_path)
    assert res.returncode == 0, res.stderr
    snaps = sorted((out / "snapshots").glob("*.npz"))
    res = _tisph(["run", *RUN, "--out", str(out), "--resume", str(snaps[1])], tmp_path)
    assert res.returncode == 2 and "newer snapshots" in res.stderr
    # Pretend the run went on past its newest snapshot (rows written, then killed):
    extra = b"0.21," + b"0," * 20 + b"\n" + b"0.22,1,2"  # a complete row and a partial one
    (out / "series.csv").write_bytes((out / "series.csv").read_bytes() + extra)
    res = _tisph(["run", *RUN, "--out", str(out), "--resume", str(snaps[-1])], tmp_path)
    assert res.returncode == 0, res.stderr
    _assert_continuous_and_equal(out, reference)


def test_resume_latest_refuses_another_scene_and_an_empty_folder(tmp_path):
    res = _tisph(["run", SCENE, "--out", str(tmp_path / "none"), "--resume", "latest"], tmp_path)
    assert res.returncode == 2 and "no snapshot" in res.stderr
    assert not (tmp_path / "none").exists()
    out = tmp_path / "run"
    res = _tisph(["run", SCENE, "--until", "0.02", "--snapshots", "0.01", "--quiet", "--out", str(out)], tmp_path)
    assert res.returncode == 0, res.stderr
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    res = _tisph(["run", SCENE, "--set", "physics.c0=30", "--out", str(out), "--resume", "latest"], tmp_path)
    assert res.returncode == 2 and "another scene" in res.stderr and "physics.c0" in res.stderr
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


# ------------------------------------------------------------------ unwritable output
def _mount_tmpfs(path, options):
    if os.geteuid() != 0:
        return False
    path.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
    return res.returncode == 0


def _umount(path):
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_read_only_folder_file_in_the_way_are_one_line_exit_2(tmp_path):
    ro = tmp_path / "ro"
    mounted = _mount_tmpfs(ro, "ro,size=64k")
    if not mounted:
        ro.mkdir(exist_ok=True)
        ro.chmod(0o555)
        if os.access(ro, os.W_OK):
            pytest.skip("cannot make a read-only folder here (root without mount)")
    try:
        cases = [(ro / "run", "Read-only file system" if mounted else "Permission denied")]
        (tmp_path / "afile").write_text("x")
        cases += [(tmp_path / "afile", "exists and is not a folder"), (tmp_path / "afile" / "run", "Not a directory")]
        for out, why in cases:
            res = _tisph(["run", SCENE, "--until", "0.01", "--quiet", "--out", str(out)], tmp_path)
            lines = _error_lines(res.stderr)
            assert res.returncode == 2 and len(lines) == 1, res.stderr
            assert lines[0].startswith(f"tisph: error: --out {out}") and why in lines[0]
        assert (tmp_path / "afile").read_text() == "x" and list(ro.iterdir()) == []
    finally:
        if mounted:
            _umount(ro)
        else:
            ro.chmod(0o755)


def test_full_disk_mid_run_stops_with_one_line_exit_4_and_keeps_what_was_written(tmp_path):
    """A 192 kB tmpfs fills up with the snapshots (about 40 kB each) part-way through the run."""
    disk = tmp_path / "disk"
    if not _mount_tmpfs(disk, "size=192k"):
        pytest.skip("needs root and mount to make a small tmpfs (the mocked full disk test runs anyway)")
    try:
        out = disk / "run"
        res = _tisph(["run", SCENE, "--until", "0.3", "--set", "output.interval=0.02", "--snapshots", "0.02",
                      "--quiet", "--out", str(out)], tmp_path)
        lines = [ln for ln in _error_lines(res.stderr) if not ln.startswith("tisph: warning: the outputs will take")]
        assert res.returncode == 4 and len(lines) == 1, res.stderr  # (the warning said it would not fit)
        assert lines[0].startswith("tisph: error: cannot write ")
        assert "No space left on device" in lines[0] and "what was written before is kept" in lines[0]
        series, probes, meta = _read_valid(out)
        assert len(series) >= 2 and len(probes) == 2 * len(series)
        assert meta["status"] in ("running", "failed")
        assert not list((out / "snapshots").glob("*.part"))
        snaps = sorted((out / "snapshots").glob("*.npz"))
        assert len(snaps) >= 1
    finally:
        _umount(disk)


def test_full_disk_during_a_row_cuts_back_to_complete_rows(tmp_path, monkeypatch, capsys):
    """Mocked: the 6th series row gets half-written, then ENOSPC."""
    from tisph import cli
    from tisph.run import output

    real = output.RunWriter._put
    calls = {"n": 0}

    def put(f, data):
        if f.name.endswith("series.csv"):
            calls["n"] += 1
            if calls["n"] == 6:
                f.write(data[: len(data) // 2])
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(f, data)

    monkeypatch.setattr(output.RunWriter, "_put", staticmethod(put))
    out = tmp_path / "run"
    code = cli.main(["run", SCENE, "--until", "0.2", "--set", "output.interval=0.02", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 4
    lines = _error_lines(err)
    assert len(lines) == 1 and "series.csv: No space left on device" in lines[0]
    series, probes, meta = _read_valid(out)
    assert [float(r["t"]) for r in series] == pytest.approx([0.0, 0.02, 0.04, 0.06, 0.08])
    assert len(probes) == 2 * len(series)
    assert meta["status"] == "failed" and "No space left" in meta["failure"]


# ------------------------------------------------------------------ too large to run
def test_run_view_study_refuse_a_scene_that_does_not_fit(tmp_path):
    """dx = 1e-4 in the gate scene: 1.1e8 particles, about 33 GB; refused in milliseconds
    of work (no Taichi started), nothing written."""
    cmds = [["run", "gate", "--set", "dx=0.0001", "--out", str(tmp_path / "run")],
            ["view", "gate", "--set", "dx=0.0001"],
            ["study", "gate", "--sweep", "dx=0.02,0.0001", "--out", str(tmp_path / "study")]]
    from tisph import load_scene
    from tisph.run import footprint

    need = f"{footprint.estimate(load_scene('gate', ['dx=0.0001'])).total / footprint.GB:.3g}"
    for cmd in cmds:
        res = _tisph([*cmd, "--max-memory", "8"], tmp_path)
        lines = _error_lines(res.stderr)
        assert res.returncode == 2 and len(lines) == 1, res.stderr
        assert lines[0].startswith("tisph: error: ") and "gate.toml: 111387018 particles need about " in lines[0]
        # the footprint's estimate (checked against measured growth in test_footprint); the
        # window's GGUI buffers come on top in `view`
        assert (f"about {need} GB" in lines[0]) == (cmd[0] != "view")
        assert "; --max-memory allows 8 GB (raise with --max-memory GB or use a coarser dx)" in lines[0]
    assert list(tmp_path.iterdir()) == []
    # refused before Taichi is even imported
    code = ("import sys; from tisph import cli; c = cli.main(['run', 'gate', '--set', 'dx=0.0001', '--max-memory', '8',"
            f" '--out', {str(tmp_path / 'run')!r}]); print('taichi' in sys.modules); sys.exit(c)")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=_env(), capture_output=True, text=True)
    assert res.returncode == 2 and res.stdout.strip() == "False"
    assert list(tmp_path.iterdir()) == []


def test_exploding_grid_is_refused_with_its_cell_count(tmp_path):
    res = _tisph(["run", "gate", "--set", "domain.max=[5000.0, 5000.0]", "--out", str(tmp_path / "r")], tmp_path)
    lines = _error_lines(res.stderr)
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert "cells" in lines[0] and "192316 x 192316 = 3.699e+10 cells" in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_check_prints_memory_and_output_estimates_and_warns(tmp_path):
    res = _tisph(["check", "gate", "--set", "output.interval=1e-9", "--snapshots", "0.5", "--video", "a.mp4"], tmp_path)
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "memory: about" in out and "3534 particles" in out and "grid 112 x 70 = 7840 cells" in out
    assert "series.csv 6000000001 rows" in out and "13 of them" in out and "video 181 frames" in out
    assert "warning: output.interval = 1e-09 s is shorter than the time step" in out
    res = _tisph(["run", "gate", "--set", "output.interval=1e-9", "--until", "1e-6", "--quiet",
                  "--out", str(tmp_path / "r")], tmp_path)
    assert res.returncode == 0 and "tisph: warning: output.interval = 1e-09 s" in res.stderr


def test_a_closed_terminal_does_not_fail_the_run(tmp_path):
    """An ended ssh session: stdout and stderr closed under the run, then SIGHUP. Progress
    and messages are dropped, the run goes on, and the hangup stops it like SIGTERM."""
    out = tmp_path / "run"
    args = [a for a in RUN_SIG if a != "--quiet"]
    proc = subprocess.Popen([sys.executable, "-m", "tisph", "run", *args, "--out", str(out)], cwd=tmp_path,
                            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    proc.stderr.close()
    _wait_rows(proc, out / "series.csv", 2)
    proc.send_signal(signal.SIGHUP)
    assert proc.wait(timeout=120) == 128 + signal.SIGHUP
    _, _, meta = _read_valid(out)
    assert meta["status"] == "interrupted" and len(list((out / "snapshots").glob("*.npz"))) >= 2
