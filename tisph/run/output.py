"""Run outputs: series.csv, probes.csv, run.json and npz snapshots, written so that an
interruption at any moment (Ctrl-C, SIGTERM, kill -9, a full disk) leaves valid files.

- CSV rows go out with one unbuffered write per output time (the series row and the
  tracked particles' rows), so the files hold complete rows only; if a write fails
  half-way (disk full) both files are cut back to the last complete output time.
- Snapshots are written as NNNNNN.npz.part and renamed when complete, so every
  NNNNNN.npz is a finished one; each records how many CSV rows existed when it was taken
  (`run.series_rows`, `run.probes_rows`, `run.last_row_t`), which is what a resumed run
  cuts the CSVs back to (`tisph run --resume latest`).
- pressure.csv's filtered columns (pf_NAME) need the whole record (a zero-phase filter looks
  forward in time): its rows go out during the run with them empty, and `close` rewrites
  the file (through a temporary file and a rename) with them filled in from every recorded
  step; snapshots carry that every-step record, so a resumed run fills them for all of it.
- run.json is replaced atomically (write, then rename): status "running" with the last
  state (`progress`) while the run goes, updated at every snapshot and every
  PROGRESS_EVERY_S of wall time, then "finished", "interrupted" or "failed".
Files are not fsync'ed: a killed process loses nothing the kernel accepted; a power cut
may lose the last seconds.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import OutputError, UsageError
from ..scene.derived import POUR_COLUMNS
from ..scene.effects import scene_columns
from ..scene.format import resolved_dict
from ..sph.transducer import FILTER_HZ, cumulative_impulse, zero_phase_lowpass

ENERGIES = ["kinetic_energy", "potential_energy", "mechanical_energy"]
EXTREMES = ["max_speed", "max_density_error", "mean_density_error", "max_compression"]
GUARD = ["lost", "inside_solid", "nonfinite", "boundary_corrections"]
PROGRESS_EVERY_S = 10.0  # wall seconds between run.json updates of a running run
SNAPSHOT_GLOB = "[0-9][0-9][0-9][0-9][0-9][0-9].npz"


def series_columns(scene) -> list[str]:
    """The columns of series.csv for `scene`, in order: time and step, the side bodies'
    openings, the energies (with those the effects add), the extremes, the fluid on either
    side of each side body, the gauges' levels, the bodies' work, the reserve's book (a
    scene with sources, sinks or a reserve) and the guard's counts."""
    sides = scene.output.sides
    return (["t", "dt"] + [f"{b}_opening" for b in sides] + ENERGIES + list(scene_columns(scene)) + EXTREMES
            + [f"{b}_{side}" for b in sides for side in ("left", "right")]
            + [f"level_{k}" for k in range(len(scene.output.gauges))] + (["body_work"] if scene.bodies else [])
            + (list(POUR_COLUMNS) if scene.derived.n_reserve else []) + GUARD)


def pressure_columns(names) -> list[str]:
    """The columns of pressure.csv for sensors `names`: time, the raw reading of each sensor
    (p_NAME, Pa), its zero-phase low-pass at FILTER_HZ (pf_NAME, Pa) and its impulse since
    t = 0 (impulse_NAME, Pa s; tisph.sph.transducer)."""
    return (["t"] + [f"p_{n}" for n in names] + [f"pf_{n}" for n in names]
            + [f"impulse_{n}" for n in names])


def versions() -> dict:
    import taichi
    from ..version import __version__

    return {"tisph": __version__, "taichi": taichi.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "platform": platform.platform()}


def write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        tmp.write_text(json.dumps(data, indent=2, default=_jsonable) + "\n")
        os.replace(tmp, path)
    except OSError as e:
        _unlink(tmp)
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from None


def _unlink(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def _jsonable(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)


def require_folder(path, what: str = "--out") -> Path:
    """`path` as a Path, if it is a folder or does not exist yet; UsageError otherwise."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{what} {path}: exists and is not a folder")
    return path


def prepare_out(path: Path, what: str = "--out") -> list[Path]:
    """Create the folder `path` (and parents) and check that a file can be written there;
    return the folders created (to remove if the run cannot start). UsageError otherwise."""
    path = require_folder(path, what)
    created, p = [], path
    while not p.exists():
        created.append(p)
        p = p.parent
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".tisph-write-test-{os.getpid()}"
        with open(probe, "wb") as f:
            f.write(b"0")
        probe.unlink()
    except OSError as e:
        remove_empty(created)
        raise UsageError(f"{what} {path}: cannot write there ({e.strerror or e})") from None
    return created


def remove_empty(folders) -> None:
    """Remove folders made by prepare_out, innermost first, where still empty."""
    for p in folders:
        try:
            p.rmdir()
        except OSError:
            pass


def snapshot_files(out: Path) -> list[Path]:
    """The finished numbered snapshots of a run folder, oldest first (no .part files)."""
    d = Path(out) / "snapshots"
    return sorted(d.glob(SNAPSHOT_GLOB)) if d.is_dir() else []


@dataclass
class AppendPoint:
    """Where a resumed run continues an existing run folder: the snapshot's time and the
    CSV rows that existed when it was taken (None for snapshots of older tisph versions:
    rows are then cut by time)."""

    snapshot: Path
    t: float
    series_rows: int | None = None
    probes_rows: int | None = None
    last_row_t: float | None = None
    pressure_t: np.ndarray | None = None  # the sensors' every-step record up to the snapshot
    pressure_p: np.ndarray | None = None

    @classmethod
    def of(cls, path: Path, z: dict) -> "AppendPoint":
        def get(k, f):
            return f(z[k]) if k in z else None
        return cls(Path(path), float(z["t_host"]), get("run.series_rows", int), get("run.probes_rows", int),
                   get("run.last_row_t", float), get("run.pressure_t", np.asarray), get("run.pressure_p", np.asarray))

    @property
    def row_at_start(self) -> bool:
        """The output row at the snapshot's time is in the files already."""
        return self.last_row_t is not None and self.last_row_t == self.t


def cut_csv(path: Path, keep_rows: int | None, t_before: float) -> int:
    """Rewrite `path` (through a temporary file and a rename) with its header and its
    first keep_rows complete rows, or, with keep_rows None, the complete rows whose t lies
    before t_before (1e-6 relative: the CSV holds 7 digits). Returns the rows kept."""
    data = path.read_bytes() if path.exists() else b""
    lines = data.split(b"\n")
    complete = [ln + b"\n" for ln in lines[:-1]]  # the part after the last newline is partial
    if not complete:
        raise UsageError(f"--resume: {path} has no header line")
    head, rows = complete[0], complete[1:]
    if keep_rows is not None:
        if keep_rows > len(rows):
            raise UsageError(f"--resume: {path} has {len(rows)} rows, fewer than the {keep_rows} the snapshot"
                             " was taken after (was it changed or cut?)")
        rows = rows[:keep_rows]
    else:
        tol = 1e-6 * max(abs(t_before), 1e-300)
        rows = [r for r in rows if float(r.split(b",", 1)[0]) < t_before - tol]
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(head + b"".join(rows))
    os.replace(tmp, path)
    return len(rows)


class RunWriter:
    """Writes a run's files under `out`: `write(sim)` at each output time, `snapshot(sim)`
    when the run's schedule says (tisph.sph.schedule events), `finish` at the end. With
    `append`, continues the files of an existing run folder from that point instead."""

    def __init__(self, out: Path, sim, meta: dict | None = None, append: AppendPoint | None = None):
        self.out = Path(out)
        self.sim = sim
        self.dim = sim.dim
        self.append = append
        self.last_snapshot_t = None
        self.last = None
        self.series_rows = self.probes_rows = 0
        self.last_row_t = None
        self._last_progress = time.perf_counter()
        self._series_cols = None
        self._cols_checked = False
        axes = "xyz"[: self.dim]
        probe_cols = ["t", "id"] + list(axes) + [f"u{a}" for a in axes] + [f"v{a}" for a in axes]
        now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            series, probes = self.out / "series.csv", self.out / "probes.csv"
            if append is None:
                self.n_snap = 0
                self.meta = {"scene": resolved_dict(sim.scene), "scene_file": sim.scene.path, "versions": versions(),
                             "arch": sim.arch, "command": sys.argv, "status": "running", "started": now} | (meta or {})
                self._series_f = open(series, "wb", buffering=0)
                self._probes_f = open(probes, "wb", buffering=0)
                self._put(self._probes_f, _csv_line(probe_cols))
            else:
                self.meta = self._old_meta()
                for k in ("failure", "last_good_snapshot", "final", "finished"):  # of the part before
                    self.meta.pop(k, None)
                self.meta.update(status="running", arch=sim.arch, versions=versions())
                self.meta.setdefault("resumes", []).append(
                    {"from": str(append.snapshot), "t": append.t, "command": sys.argv, "started": now})
                self.series_rows = cut_csv(series, append.series_rows, append.t)
                self.probes_rows = cut_csv(probes, append.probes_rows, append.t)
                self.last_row_t = append.last_row_t if append.series_rows is not None else None
                with open(series, "rb") as f:
                    self._series_cols = f.readline().decode().strip().split(",")
                nums = [int(p.stem) for p in snapshot_files(self.out)]
                self.n_snap = max(nums) + 1 if nums else 0
                self.last_snapshot_t = append.t
                self._series_f = open(series, "ab", buffering=0)
                self._probes_f = open(probes, "ab", buffering=0)
            self._open_pressure(sim, append)
            write_json(self.out / "run.json", self.meta)
        except OSError as e:
            raise OutputError(f"cannot write {e.filename or self.out}: {e.strerror or e}") from None
        self._x0 = sim.initial_positions()[sim.probe_points.track_idx] if sim.probe_points.track_idx else None

    def _open_pressure(self, sim, append) -> None:
        """pressure.csv of the scene's wall pressure sensors (none without them). A continued
        run keeps the rows up to its snapshot's time (written before the snapshot was taken)
        and the every-step record the snapshot carries (the filter and the impulse go on
        from it)."""
        self._pressure_f = None
        if sim.pressure_probes is None:
            return
        path = self.out / "pressure.csv"
        names = sim.pressure_probes.names
        self._pressure_cols = pressure_columns(names)
        self._pressure_every = sim.scene.output.pressure_interval
        self._pressure_next = 0.0  # next row time on the pressure_interval grid
        self._pressure_done = 0  # recorded steps already looked at
        self._record_before = (np.zeros(0), np.zeros((0, len(names))))  # the record up to a resumed snapshot
        self._impulse = None  # (t, p, impulse) of the last step integrated
        if append is None or not path.exists():
            self._pressure_f = open(path, "wb", buffering=0)
            self._put(self._pressure_f, _csv_line(self._pressure_cols))
            return
        with open(path, "rb") as f:
            cols = f.readline().decode().strip().split(",")
        if cols != self._pressure_cols:
            raise UsageError(f"--resume: {path} has the columns {','.join(cols)}; this scene writes"
                             f" {','.join(self._pressure_cols)}")
        t_snap = append.t * (1 + 2e-6)  # rows up to the snapshot's own step (7 digits in the file)
        cut_csv(path, None, t_snap)
        lines = path.read_bytes().splitlines()
        if len(lines) > 1 and self._pressure_every > 0:
            t_last = float(lines[-1].split(b",", 1)[0])
            self._pressure_next = (int(t_last / self._pressure_every + 1e-9) + 1) * self._pressure_every
        if append.pressure_t is not None and append.pressure_p is not None and len(append.pressure_t):
            t, p = append.pressure_t.astype(np.float64), append.pressure_p.astype(np.float64).reshape(-1, len(names))
        else:  # a snapshot without the record: the rows of the file stand for it
            rows = np.array([[float(v) for v in ln.split(b",")[: 1 + len(names)]] for ln in lines[1:]]).reshape(
                -1, 1 + len(names))
            t, p = rows[:, 0], rows[:, 1:]
        self._record_before = (t, p)
        if len(t):
            self._impulse = (t[-1], p[-1], cumulative_impulse(t, p)[-1])
        self._pressure_f = open(path, "ab", buffering=0)

    def pressure_record(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """(t, p) of every recorded step of the run, the part before a resumed snapshot included."""
        t, p = sim.pressure_history()
        t0, p0 = self._record_before
        return (np.concatenate([t0, t]), np.concatenate([p0, p])) if len(t0) else (t, p)

    def _old_meta(self) -> dict:
        try:
            return json.loads((self.out / "run.json").read_text())
        except (OSError, ValueError):
            return {"scene": resolved_dict(self.sim.scene), "scene_file": self.sim.scene.path}

    @staticmethod
    def _put(f, data: bytes) -> None:
        """All of `data` to an unbuffered file (a raw write may take only part of it)."""
        view = memoryview(data)
        while view:
            n = f.write(view)
            view = view[n:]

    def write(self, sim) -> dict:
        """One output time: a row of series.csv and the tracked particles' rows of
        probes.csv, all or nothing (both files are cut back if a write fails)."""
        d = sim.diagnostics()
        self.last = d
        head = b""
        if not self._cols_checked:
            cols = series_columns(sim.scene)
            if self._series_cols is None:
                self._series_cols, head = cols, _csv_line(cols)
            elif self._series_cols != cols:
                raise UsageError(f"--resume: {self.out / 'series.csv'} has the columns {','.join(self._series_cols)};"
                                 f" this scene writes {','.join(cols)}")
            self._cols_checked = True
        series = head + _csv_line([_fmt(d[k]) for k in self._series_cols])
        probes = b""
        if sim.probe_points.track_idx:
            x, v = sim.probes()
            rows = []
            for k, tid in enumerate(sim.probe_points.track_ids):
                u = x[k] - self._x0[k]
                rows.append([_fmt(sim.t), tid] + [_fmt(c) for c in (*x[k], *u, *v[k])])
            probes = _csv_lines(rows)
        s0, p0 = self._series_f.tell(), self._probes_f.tell()
        name = "series.csv"
        try:
            self._put(self._series_f, series)
            name = "probes.csv"
            if probes:
                self._put(self._probes_f, probes)
        except OSError as e:
            for f, pos in ((self._series_f, s0), (self._probes_f, p0)):  # back to the last complete time
                try:
                    f.truncate(pos)
                    f.seek(pos)
                except OSError:
                    pass
            raise OutputError(f"cannot write {self.out / name}: {e.strerror or e}") from None
        self._write_pressure(sim)
        self.series_rows += 1
        self.probes_rows += len(sim.scene.output.track) if sim.probe_points.track_idx else 0
        self.last_row_t = float(sim.t)
        if time.perf_counter() - self._last_progress > PROGRESS_EVERY_S:
            self.progress(sim)
        return d

    def _write_pressure(self, sim) -> None:
        """Rows of pressure.csv recorded since the last call: every step, or the first step
        at or after each multiple of output.pressure_interval; the impulse integrated over
        every step, the filtered columns left empty (`close` fills them)."""
        if self._pressure_f is None:
            return
        t, p = sim.pressure_history()
        tn, pn = t[self._pressure_done:], p[self._pressure_done:]
        if len(tn):  # the impulse goes on from the last step integrated
            if self._impulse is None:
                impulse = cumulative_impulse(tn, pn)
            else:
                t0, p0, i0 = self._impulse
                impulse = i0 + cumulative_impulse(np.concatenate([[t0], tn]) - t0, np.concatenate([[p0], pn]))[1:]
            self._impulse = (tn[-1], pn[-1], impulse[-1])
        empty = [""] * p.shape[1]
        rows = []
        for k in range(self._pressure_done, len(t)):
            if self._pressure_every > 0:
                if t[k] < self._pressure_next - 1e-9:
                    continue
                self._pressure_next = (int(t[k] / self._pressure_every + 1e-9) + 1) * self._pressure_every
            rows.append([_fmt(t[k])] + [_fmt(v) for v in p[k]] + empty
                        + [_fmt(v) for v in impulse[k - self._pressure_done]])
        self._pressure_done = len(t)
        if rows:
            try:
                self._put(self._pressure_f, _csv_lines(rows))
            except OSError as e:
                raise OutputError(f"cannot write {self.out / 'pressure.csv'}: {e.strerror or e}") from None

    def progress(self, sim, snapshot: Path | None = None) -> None:
        """run.json of a running run: the last state written."""
        self._last_progress = time.perf_counter()
        prog = {"t": float(sim.t), "steps": int(sim.steps), "series_rows": self.series_rows,
                "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        if snapshot is not None:
            prog["last_snapshot"] = str(snapshot)
        elif "progress" in self.meta and "last_snapshot" in self.meta["progress"]:
            prog["last_snapshot"] = self.meta["progress"]["last_snapshot"]
        self.meta["progress"] = prog
        self.meta["last"] = self.last
        write_json(self.out / "run.json", self.meta)

    def snapshot(self, sim, name: str | None = None, arrays: dict | None = None) -> Path:
        """Write a snapshot (numbered unless `name` is given): to NAME.part, then renamed."""
        t = float(arrays["t_host"]) if arrays is not None else float(sim.t)
        if name is None and self.last_snapshot_t is not None and self.last_snapshot_t == t and self.n_snap > 0:
            return self.out / "snapshots" / f"{self.n_snap - 1:06d}.npz"  # this time is saved already
        if arrays is None:  # the current state, with the CSV rows written so far
            self._write_pressure(sim)  # pressure.csv complete up to this step
            st = sim.snapshot_arrays() | {
                "run.series_rows": np.int64(self.series_rows), "run.probes_rows": np.int64(self.probes_rows),
                "run.last_row_t": np.float64(self.last_row_t if self.last_row_t is not None else math.nan)}
            if self._pressure_f is not None:  # the sensors' every-step record, for the filter of a resumed run
                st["run.pressure_t"], st["run.pressure_p"] = self.pressure_record(sim)
        else:
            st = arrays
        path = self.out / "snapshots" / (name or f"{self.n_snap:06d}.npz")
        tmp = path.with_name(path.name + ".part")
        try:
            path.parent.mkdir(exist_ok=True)
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **st)
            os.replace(tmp, path)
        except OSError as e:
            _unlink(tmp)
            raise OutputError(f"cannot write {path}: {e.strerror or e}") from None
        if name is None:
            self.n_snap += 1
            self.last_snapshot_t = t
            self.progress(sim, path)
        return path

    def finish(self, status: str, summary: dict, final_snapshot: bool = False) -> None:
        """Close the files and write run.json's final state; with final_snapshot, also a
        snapshot of the current state unless one was just written (a stopped run)."""
        try:
            if final_snapshot and self.last is not None and (self.last_snapshot_t is None
                                                             or abs(self.last_snapshot_t - self.sim.t) > 1e-9):
                self.snapshot(self.sim)
        finally:
            self.close()
        self.meta.update(summary)
        self.meta["status"] = status
        self.meta["final"] = self.last
        self.meta.pop("last", None)
        self.meta["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        write_json(self.out / "run.json", self.meta)

    def close(self) -> None:
        pressure = self._pressure_f is not None
        try:
            self._write_pressure(self.sim)
        except OutputError:
            pressure = False
        for f in (self._series_f, self._probes_f, self._pressure_f):
            if f is None:
                continue
            try:
                f.close()
            except OSError:
                pass
        self._pressure_f = None
        if pressure:
            self._fill_filtered()

    def _fill_filtered(self) -> None:
        """Rewrite pressure.csv with its pf_NAME columns: the zero-phase low-pass
        (tisph.sph.transducer.zero_phase_lowpass, FILTER_HZ) of the whole every-step record, read
        at each row's time. Through a temporary file and a rename: a failure leaves the file
        as it was (the columns empty)."""
        path = self.out / "pressure.csv"
        tmp = path.with_suffix(".csv.tmp")
        try:
            t, p = self.pressure_record(self.sim)
            lines = path.read_bytes().split(b"\n")
            if len(t) < 2 or len(lines) < 3:
                return
            head, rows = lines[0], [ln for ln in lines[1:] if ln]
            n = p.shape[1]
            cells = [ln.split(b",") for ln in rows]
            rt = np.array([float(c[0]) for c in cells])
            pf = zero_phase_lowpass(t, p, FILTER_HZ)
            at = np.stack([np.interp(rt, t, pf[:, j]) for j in range(n)], axis=1)
            at[np.abs(at) < 1e-6] = 0.0  # the filter's tail in still air: below a micropascal
            out = [head]
            for c, v in zip(cells, at):
                out.append(b",".join(c[: 1 + n] + [_fmt(x).encode() for x in v] + c[1 + 2 * n:]))
            tmp.write_bytes(b"\n".join(out) + b"\n")
            os.replace(tmp, path)
        except (OSError, ValueError, IndexError):
            _unlink(tmp)


def _csv_line(values) -> bytes:
    return _csv_lines([values])


def _csv_lines(rows) -> bytes:
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue().encode()


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.7g}"


class Progress:
    """One updating line on a terminal, a plain line every 10% otherwise; silent if quiet."""

    def __init__(self, total: float, quiet: bool = False, stream=None, start: float = 0.0):
        self.total = total
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = time.perf_counter()
        self.start = start
        self.last_print = -1.0
        self.next_tenth = 0.1

    def update(self, t: float, steps: int):
        if self.quiet:
            return
        frac = min(1.0, t / self.total) if self.total > 0 else 1.0
        wall = time.perf_counter() - self.t0
        done = (t - self.start) / (self.total - self.start) if self.total > self.start else 1.0
        eta = wall / done * (1 - done) if done > 0 else float("nan")
        line = f"t = {t:7.3f} / {self.total:g} s  {100 * frac:5.1f}%  {steps} steps  wall {wall:6.1f} s  ETA {eta:6.1f} s"
        try:  # a closed terminal or pipe must not stop the run: progress is only shown
            if self.tty:
                if wall - self.last_print > 0.2 or frac >= 1.0:
                    bar = "#" * int(20 * frac)
                    self.stream.write(f"\r[{bar:<20}] {line}")
                    self.stream.flush()
                    self.last_print = wall
            elif frac + 1e-9 >= self.next_tenth:
                self.stream.write(line + "\n")
                self.stream.flush()
                while self.next_tenth <= frac + 1e-9:
                    self.next_tenth += 0.1
        except OSError:
            self.quiet = True

    def close(self):
        if not self.quiet and self.tty:
            try:
                self.stream.write("\n")
                self.stream.flush()
            except OSError:
                pass
