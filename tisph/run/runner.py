"""`tisph run`: drive one simulation to its end time with its outputs, video and plots.

The CLI parses the command line into `RunOptions`, calls `run` and turns its `RunResult`
into messages and an exit code (tisph.errors.ExitCode); `tisph study` runs its variants
through the same `run`, and the Python API can too. Before anything is allocated or
written, the run's memory is estimated (tisph.run.footprint) and refused if it does not fit
(UsageError), and its outputs are sized (warnings). Everything the run writes goes under
`out` (see tisph.run.output). A run ends `finished`; `unstable` (stopped by the guard rails,
the last good state kept); `output_error` (an output could not be written mid-run, what
was written before stays valid); or `interrupted` (a stop signal, with a final snapshot to
continue from, `--resume latest`).
"""

from __future__ import annotations

import json
import signal
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import footprint
from ..sph import runtime
from ..errors import OutputError, SnapshotError, UsageError
from .signals import StopSignals
from .output import (AppendPoint, Progress, RunWriter, _jsonable, prepare_out, remove_empty, require_folder,
                     snapshot_files, write_json)
from ..sph.schedule import AtTimes, Periodic, run_events


@dataclass
class RunOptions:
    out: Path
    until: float | None = None
    arch: str = "cpu"
    snapshots: float | None = None  # simulated seconds between snapshots
    resume: Path | str | None = None  # a snapshot to continue from, or "latest" (out's newest)
    deterministic: bool = False
    guard: bool = True
    quiet: bool = False
    video: tuple | None = None  # (path, fps, (W, H)), validated by tisph.render.video.check_video_args
    renderer: str = "auto"
    plots: bool = False
    vtk: bool = False  # ParaView particle files at every output (tisph.run.export)
    ply: bool = False  # PLY particle files at every output
    max_memory: float | None = None  # GB the run may use, instead of what the machine has available


def load_snapshot(path: Path) -> dict:
    try:
        return dict(np.load(path))
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise UsageError(f"--resume {path}: cannot read snapshot ({e})") from None


def _snapshot_time(path: Path) -> float | None:
    try:
        with np.load(path) as z:
            return float(z["t_host"])
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return None


def resolve_resume(resume, out: Path) -> tuple[Path | None, dict | None, AppendPoint | None]:
    """(snapshot path, its arrays, where to continue out's files or None for a new folder).
    `latest` is the newest readable numbered snapshot of out; a snapshot of out itself
    continues out's files too, if no newer snapshot is there (nothing is overwritten)."""
    if resume is None:
        return None, None, None
    if str(resume) == "latest":
        snaps = snapshot_files(out)
        if not snaps:
            raise UsageError(f"--resume latest: no snapshot in {out / 'snapshots'} (a run writes them with"
                             " --snapshots DT, and when it is interrupted)")
        for p in reversed(snaps):  # a snapshot is renamed into place when complete; still, skip a bad one
            try:
                z = load_snapshot(p)
            except UsageError:
                continue
            return p, z, AppendPoint.of(p, z)
        raise UsageError(f"--resume latest: no readable snapshot in {out / 'snapshots'}")
    path = Path(resume)
    z = load_snapshot(path)
    if "t_host" not in z:
        raise UsageError(f"--resume {path}: not a restart snapshot (no t_host)")
    if path.parent.name == "snapshots" and out.exists() and path.resolve().parent.parent == out.resolve():
        t = float(z["t_host"])
        newer = [p for p in snapshot_files(out) if p.resolve() != path.resolve()
                 and (_snapshot_time(p) or -1.0) > t + 1e-9 * max(1.0, t)]
        if newer:
            raise UsageError(f"--resume {path}: {out} holds newer snapshots ({newer[-1].name});"
                             " continue from the newest with --resume latest, or write into another --out folder")
        return path, z, AppendPoint.of(path, z)
    return path, z, None


def _flat(d, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out |= _flat(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_same_scene(scene, out: Path) -> None:
    """A run continued in its folder must be of the same scene (same resolved values)."""
    from ..scene.format import resolved_dict

    try:
        old = json.loads((out / "run.json").read_text())["scene"]
    except (OSError, ValueError, KeyError):
        return  # no record to compare with; the snapshot's particle kinds are still checked
    new = json.loads(json.dumps(resolved_dict(scene), default=_jsonable))
    a, b = _flat(old), _flat(new)
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    diff = [k for k in diff if not k.startswith("derived.")] or diff  # the causes, not their consequences
    if diff:
        raise UsageError(f"--resume: {out} was run with another scene (differs in {', '.join(diff[:5])}"
                         f"{', ...' if len(diff) > 5 else ''}); resume into another --out folder")


def preflight(scene, opts: RunOptions, until: float, out: Path, err) -> footprint.Footprint:
    """Size the run before anything exists: refuse what does not fit, warn about outputs."""
    renderer = opts.renderer if opts.renderer != "auto" else ("kernel" if opts.arch == "cpu" else "ggui")
    fp = footprint.estimate(scene, video=opts.video, renderer=renderer, guard=opts.guard)
    footprint.check_fits(scene, fp, opts.arch, opts.max_memory)
    o = footprint.outputs(scene, fp, until, opts.snapshots, opts.video)
    for w in footprint.output_warnings(scene, o, out):
        print(f"tisph: warning: {w}", file=err)
    free = footprint.free_disk(out)
    if free is not None and o.csv_bytes > free:
        raise UsageError(f"--out {out}: series.csv and probes.csv alone would take about {o.csv_bytes / 1e9:.3g} GB"
                         f" ({o.series_rows:.3g} rows); the disk has {free / 1e9:.3g} GB free (raise output.interval)")
    return fp


@dataclass
class RunResult:
    """How a run ended, for whoever reports it (the CLI's messages and exit code, a study's
    record). `summary` holds what run.json got at the end, as JSON values: the costs and
    counts, `failure`, `last_good_snapshot`, `meter_seconds` and `metrics` where they apply."""

    status: str  # finished | unstable | interrupted | output_error
    out: Path
    summary: dict
    final: dict | None = None  # run.json's "final": the diagnostics of the last output time
    failure: str | None = None  # unstable: the guard's finding; output_error: what could not be written
    signum: int | None = None  # interrupted: the stop signal (SIGINT for a bare KeyboardInterrupt)
    snapshot: Path | None = None  # unstable: the last good state; interrupted: the snapshot to continue from
    snapshot_t: float | None = None  # the simulated time of the last good state
    video: Path | None = None  # the published video
    video_summary: str = ""  # its frames and their cost
    plots: list | None = None  # the figures written (--plots, a finished run)
    particle_files: str = ""  # the ParaView / PLY series written (--vtk, --ply)

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum or signal.SIGINT).name


RUN_JSON_STATUS = {"unstable": "failed", "output_error": "failed"}  # run.json's name where it differs


def run(scene, opts: RunOptions, stream=None, meter=None) -> RunResult:
    """Run `scene` with `opts` and return how it ended. The run's messages (the arch, the
    output warnings, progress, a stop signal's notice) go to `stream` (sys.stderr when None);
    how it ended is the caller's to report. The simulation's fields are freed at the end.
    UsageError (or another TisphError) when it cannot start; nothing is left written then.

    `meter(sim)`, when given, builds an object with `sample(sim)` and `result() -> dict`
    (tisph.lab.validation's meters): it samples every output time, its time is kept out of
    `wall_seconds` (as `meter_seconds`) and a finished run's result is run.json's `metrics`."""
    stream = stream if stream is not None else sys.stderr
    with StopSignals(stream) as stop:
        return Run(scene, opts, stream, stop, meter).execute()


class Run:
    """One run as named steps: `check` (before anything exists), `start` (Taichi, the
    simulation built or restored and warmed up), `open_outputs` (video, run files, guard,
    meter, progress, particle files), `advance` (the events up to the end time) and
    `finish` (one path for every outcome)."""

    def __init__(self, scene, opts: RunOptions, stream, stop: StopSignals, meter=None):
        self.scene, self.opts, self.stream, self.stop, self.meter = scene, opts, stream, stop, meter
        self.until = opts.until if opts.until is not None else scene.end_time
        self.out = Path(opts.out)
        self.resume_path = self.resume = self.append = None  # the snapshot continued from (check)
        self.sim = self.rec = self.writer = self.guard = self.gauge = self.exporter = self.progress = None
        self.failure = None  # the guard's finding at an output time
        self.last_good = None  # the state at the last output time that passed the guard
        self.broken = None  # the OutputError that ended the run
        self.at_once = False  # a second signal stopped it inside a batch of steps
        self.meter_s = 0.0
        # Fluid particle-steps of a scene that pours (its fluid count changes): the count at
        # each output time times the steps since the one before (the mean of both ends).
        self.fluid_steps = 0.0
        self.fluid_mark = None  # (steps, fluid count) at the last output time

    def execute(self) -> RunResult:
        self.check()
        created = prepare_out(self.out)
        if self.opts.video:
            created += prepare_out(Path(self.opts.video[0]).absolute().parent, "--video")
        try:
            self.start()
            try:
                self.open_outputs()
                self.advance()
            except BaseException:
                self.abort()
                raise
            return self.finish()
        finally:
            if self.sim is not None:
                self.sim.close()
            remove_empty(created)  # only folders still empty: a run that could not start leaves nothing

    def check(self) -> None:
        """Refuse what cannot run, before anything is allocated or written."""
        opts, out = self.opts, self.out
        require_folder(out)
        if opts.plots:
            from ..render.plots import require_matplotlib

            require_matplotlib()
        self.resume_path, self.resume, self.append = resolve_resume(opts.resume, out)
        if self.append is not None:
            check_same_scene(self.scene, out)
            if opts.video and Path(opts.video[0]).exists():
                raise UsageError(f"--video {opts.video[0]}: exists (the video of the run being continued);"
                                 " give the continuation's video another name")
        preflight(self.scene, opts, self.until, out, self.stream)

    def start(self) -> None:
        """Start Taichi, build the simulation (or restore it from the snapshot), compile it."""
        self.t_compile = time.perf_counter()
        arch = runtime.init(self.opts.arch)
        if not self.opts.quiet:
            print(f"tisph: arch {arch} (asked for {self.opts.arch})", file=self.stream)
        from ..sph.simulation import Simulation

        self.sim = Simulation(self.scene, deterministic=self.opts.deterministic)
        if self.resume is not None:
            try:
                self.sim.restore(self.resume)
            except SnapshotError as e:
                raise UsageError(f"--resume {self.resume_path}: {e}") from None
        self.sim.warmup()

    def open_outputs(self) -> None:
        """The video's recorder (compiled with the rest: its warm-up counts as compile time),
        the run files, the guard, the meter, the progress line and the particle files."""
        opts, sim = self.opts, self.sim
        if opts.video:
            from ..render.video import FrameRecorder

            self.rec = FrameRecorder(sim, *opts.video, backend=opts.renderer)
            self.rec.warmup()
        self.compile_s = time.perf_counter() - self.t_compile
        fresh = self.resume_path and not self.append  # a snapshot continued into a new folder
        self.writer = RunWriter(self.out, sim, meta={"resumed_from": str(self.resume_path)} if fresh else None,
                                append=self.append)
        if opts.guard:
            from .guard import Guard

            self.guard = Guard(self.scene)
        self.gauge = self.meter(sim) if self.meter is not None else None
        self.progress = Progress(self.until, quiet=opts.quiet, stream=self.stream, start=sim.t)
        if opts.vtk or opts.ply:  # particle files for ParaView / renderers, at the series.csv times
            from .export import FrameExporter

            self.exporter = FrameExporter(self.out, vtk=opts.vtk, ply=opts.ply)

    def on_output(self, sim) -> None:
        """An output time: the rows, the progress line, the guard's check, the meter's sample."""
        d = self.writer.write(sim)
        self.progress.update(sim.t, sim.steps)
        if sim.pour is not None:
            n = float(d["fluid_count"])
            if self.fluid_mark is not None:
                self.fluid_steps += 0.5 * (self.fluid_mark[1] + n) * (sim.steps - self.fluid_mark[0])
            self.fluid_mark = (sim.steps, n)
        if self.guard is not None:
            reason = self.guard.check(d)
            if reason:
                who = self.guard.culprit(sim, reason)
                self.failure = f"t = {sim.t:.6g} s, step {sim.steps}: {reason} {who}".rstrip()
            else:
                self.last_good = sim.snapshot_arrays()
        if self.gauge is not None and self.failure is None:
            tm = time.perf_counter()
            self.gauge.sample(sim)
            self.meter_s += time.perf_counter() - tm

    def events(self) -> list:
        """What happens at which simulated times, in firing order: outputs, snapshots, video
        frames, the plots' snapshots, particle files."""
        opts, sim, until, every = self.opts, self.sim, self.until, self.scene.output.interval
        skip_first = self.append is not None and self.append.row_at_start  # that row is in the files already
        events = [Periodic(every, self.on_output, end=until, start=sim.t, after_start=skip_first)]
        if opts.snapshots:
            events.append(Periodic(opts.snapshots, self.writer.snapshot, end=until, start=sim.t))
        if self.rec:
            events.append(self.rec.event())
        if opts.plots:
            from ..render.plots import snapshot_times

            events.append(AtTimes([t for t in snapshot_times(until) if t >= sim.t - 1e-9], self.writer.snapshot))
        if self.exporter:
            events.append(Periodic(every, self.exporter, end=until, start=sim.t))
        return events

    def advance(self) -> None:
        """Step to the end time through the events, until the guard, a signal or an output
        that cannot be written stops it; the wall time of the stepping, the meter's taken out."""
        t0 = time.perf_counter()
        self.steps0 = self.sim.steps
        if self.sim.pour is not None and self.fluid_mark is None:  # a resumed run writes no row here
            self.fluid_mark = (self.sim.steps, float(self.sim.diagnostics()["fluid_count"]))
        try:
            run_events(self.sim, self.until, self.events(), should_stop=lambda sm: self.failure is not None,
                       interrupt=self.stop)
        except KeyboardInterrupt:  # a second signal: stop now, no final snapshot
            self.at_once = True
        except OutputError as e:
            self.broken = e
        self.wall = time.perf_counter() - t0 - self.meter_s

    def abort(self) -> None:
        """An exception ended the run: drop the video, close the files (run.json says running)."""
        if self.rec:
            self.rec.close(ok=False)
        if self.writer is not None:
            self.writer.close()

    def outcome(self) -> str:
        """How the stepping ended: an unwritable output first, then the guard, then a signal."""
        if self.broken is not None:
            return "output_error"
        if self.failure is not None:
            return "unstable"
        return "interrupted" if self.at_once or self.stop.signum is not None else "finished"

    def costs(self) -> dict:
        """What the run cost and covered: run.json's counts and timings, a study's cost columns."""
        sim, steps = self.sim, self.sim.steps - self.steps0
        fluid_steps = sim.n_fluid * steps
        if sim.pour is not None and self.fluid_mark is not None:
            fluid_steps = self.fluid_steps + self.fluid_mark[1] * (sim.steps - self.fluid_mark[0])
        pps = fluid_steps / self.wall if self.wall > 0 else 0.0
        return {"simulated_time": sim.t, "steps": steps, "total_steps": sim.steps, "wall_seconds": self.wall,
                "compile_seconds": self.compile_s, "fluid_particles": sim.n_fluid, "particles": sim.N,
                "particle_steps_per_second": pps}

    def finish(self) -> RunResult:
        """Write run.json's final state (and the last good or the final snapshot), publish
        the video, write the plots of a finished run; the result. An output that cannot be
        written here ends the run as one that could not be written while it ran."""
        self.progress.close()
        status, summary = self.outcome(), self.costs()
        if self.gauge is not None:
            summary["meter_seconds"] = self.meter_s
            if status == "finished":
                summary["metrics"] = self.gauge.result()
            if hasattr(self.gauge, "close"):
                self.gauge.close()
        res = RunResult(status, self.out, summary, failure=self.failure)
        if status != "output_error":
            try:
                self.write_end(res)
            except OutputError as e:
                self.broken, status = e, "output_error"
        if status == "output_error":
            self.write_broken(summary)
            res.failure = str(self.broken)
        res.status = status
        res.video = _close_video(self.rec)
        if res.video:
            res.video_summary = self.rec.summary()
        if status == "interrupted":
            snaps = snapshot_files(self.out)
            res.snapshot = snaps[-1] if snaps and not self.at_once else None
            res.signum = self.stop.signum or signal.SIGINT
        if status == "finished" and self.opts.plots:
            from ..render.plots import write_plots

            res.plots = write_plots(self.out)
        if self.exporter:
            res.particle_files = self.exporter.summary()
        res.summary, res.final = _plain(summary), _plain(self.writer.meta.get("final"))
        return res

    def write_end(self, res: RunResult) -> None:
        """run.json's final state; an unstable run's last good state; a stopped run's final
        snapshot (unless one was just written)."""
        if res.status == "unstable":
            res.summary["failure"] = self.failure
            if self.last_good is not None:
                res.snapshot = self.writer.snapshot(self.sim, "last_good.npz", self.last_good)
                res.snapshot_t = float(self.last_good["t"])
            res.summary["last_good_snapshot"] = str(res.snapshot) if res.snapshot else None
        stopped = res.status == "interrupted" and not self.at_once
        self.writer.finish(RUN_JSON_STATUS.get(res.status, res.status), res.summary,
                           final_snapshot=bool(self.opts.snapshots) or stopped)

    def write_broken(self, summary: dict) -> None:
        """run.json of a run whose outputs could not be written: failed, with what failed;
        if even that cannot be written, run.json keeps its last state (running, with progress)."""
        self.writer.close()
        summary["failure"] = str(self.broken)
        try:
            self.writer.meta.update(summary, status="failed")
            write_json(self.out / "run.json", self.writer.meta)
        except OutputError:
            pass


def _plain(d):
    """`d` as run.json holds it (numpy scalars and arrays as JSON numbers and lists)."""
    return None if d is None else json.loads(json.dumps(d, default=_jsonable))


def _close_video(rec):
    """Publish the video (the frames so far), or drop it if the encoder broke."""
    if rec is None:
        return None
    try:
        return rec.close()
    except (OSError, ValueError, RuntimeError):
        try:
            rec.close(ok=False)
        except (OSError, ValueError, RuntimeError):
            pass
        return None
