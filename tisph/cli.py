"""The `tisph` command line: a thin layer over the Python API.

Every user error ends as `tisph: error: ...` on stderr with exit code 2 and no traceback
(library code raises tisph.errors.TisphError; this module prints it). How a run or a study
ended is printed here and turned into its exit code (tisph.errors.ExitCode).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from pathlib import Path

# Taichi's banner would land in the output of `tisph schema` and friends; tisph reports
# the arch and versions itself (run.json, `tisph run`'s first line).
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")

from .sph import runtime  # noqa: E402
from .scene.derived import warnings  # noqa: E402
from .errors import ExitCode, TisphError, UsageError  # noqa: E402
from .scene.format import builtin_scenes, load_scene, schema_markdown  # noqa: E402


def _fail(msg: str, code: int = ExitCode.BAD_INPUT) -> int:
    for line in str(msg).splitlines():
        print(f"tisph: error: {line}", file=sys.stderr)
    return code


class _Tolerant:
    """A text stream whose writes are dropped once its reader is gone (a closed pipe or
    terminal): a run's messages are only shown, they must not end it."""

    def __init__(self, inner):
        self._inner = inner
        self.dead = False

    def write(self, text):
        if not self.dead:
            try:
                return self._inner.write(text)
            except OSError:
                self.dead = True
        return len(text)

    def flush(self):
        if not self.dead:
            try:
                self._inner.flush()
            except OSError:
                self.dead = True

    def __getattr__(self, name):
        return getattr(self._inner, name)


@contextlib.contextmanager
def _tolerant_streams():
    """sys.stdout and sys.stderr made tolerant (`_Tolerant`) while a run goes: whatever
    writes to them (the run, Taichi's start-up, this module) cannot end it when an ssh
    session ends. Taichi, imported under them, sees a wrapped stdout: tisph/__init__.py
    turns its print buffer off, which would otherwise wrap every kernel launch."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _Tolerant(sys.stdout), _Tolerant(sys.stderr)
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved


def _load(args) -> "Scene":  # noqa: F821
    return load_scene(args.scene, getattr(args, "set", None) or [])


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def cmd_scenes(args) -> int:
    rows = builtin_scenes()
    width = max((len(n) for n, _ in rows), default=4)
    for name, desc in rows:
        print(f"{name:<{width}}  {desc}")
    return ExitCode.OK


def cmd_schema(args) -> int:
    print(schema_markdown())
    return ExitCode.OK


def cmd_check(args) -> int:
    s = _load(args)
    d = s.derived
    print(f"scene {s.name} ({s.path}): valid")
    print(f"  dim {s.dim}, dx {s.dx:g} m, end time {s.end_time:g} s")
    for k, n in enumerate(d.n_fluid_blocks):
        print(f"  fluid[{k}]: {n} particles")
    print(f"  fluid {d.n_fluid}, wall {d.n_wall}, moving body {d.n_body} particles")
    if d.n_reserve:
        print(f"  reserve {d.n_reserve} fluid slots (sources {len(s.sources)}, sinks {len(s.sinks)}"
              + (", the pointer's emitter and drain" if s.reserve else "") + ")")
    print(f"  h = {d.h:.5g} m (h_factor {s.physics.h_factor:g}), support 2h = {d.radius:.5g} m")
    print(f"  particle mass {d.mass:.5g} kg{' per metre depth' if s.dim == 2 else ''}")
    print(f"  c0 = {d.c0:.5g} m/s ({'given' if s.physics.c0 else 'auto: 10 x u_max'}), u_max = {d.u_max:.4g} m/s,"
          f" B = {d.B:.5g} Pa")
    print(f"  density {s.physics.density}, momentum {s.physics.momentum}, kernel {s.physics.kernel}")
    print(f"  effects: {', '.join(n for n, _ in s.effects) or 'none'}")
    for q in s.output.pressure_probes:
        print(f"  pressure sensor {q.name} at [{', '.join(f'{c:g}' for c in q.at)}], diameter {q.size:g} m"
              + (f", on body {q.body}" if q.body else ""))
    print(f"  time-step limits (cfl {s.time.cfl:g}): acoustic {d.dt_acoustic:.4g} s, force {d.dt_force:.4g} s,"
          f" viscous {d.dt_viscous:.4g} s")
    until = args.until if args.until is not None else s.end_time
    print(f"  dt {'fixed' if s.time.dt else 'initial'} {d.dt:.4g} s, about {math.ceil(until / d.dt)} steps")
    from .run import footprint
    from .render.video import check_video_args

    video = check_video_args(args.video, args.fps, args.size) if args.video else None
    renderer = "kernel" if args.arch == "cpu" else "ggui"
    fp = footprint.estimate(s, video=video, renderer=renderer)
    print(f"  memory: {fp.describe()}")
    refusal = None
    try:
        print(f"  memory: {footprint.check_fits(s, fp, args.arch, args.max_memory)}")
    except TisphError as e:
        refusal = str(e)
    o = footprint.outputs(s, fp, until, args.snapshots, video)
    for line in footprint.describe_outputs(o):
        print(f"  outputs to t = {until:g} s: {line}")
    for w in warnings(s) + footprint.output_warnings(s, o, args.out or Path("runs") / s.name):
        print(f"  warning: {w}")
    if refusal:
        print(f"  warning: tisph run would refuse it: {refusal}")
    return ExitCode.OK


def cmd_run(args) -> int:
    from .run.runner import RunOptions, run
    from .render.video import check_video_args

    s = _load(args)
    video = check_video_args(args.video, args.fps, args.size) if args.video else None
    resume = args.resume if args.resume in (None, "latest") else Path(args.resume)
    if resume == "latest" and args.out is None:
        raise UsageError("--resume latest: needs --out DIR (the folder of the run to continue)")
    opts = RunOptions(out=Path(args.out) if args.out is not None else Path("runs") / s.name, until=args.until,
                      arch=args.arch, snapshots=args.snapshots, resume=resume,
                      deterministic=args.deterministic, guard=not args.no_guard, quiet=args.quiet, video=video,
                      renderer=args.renderer, plots=args.plots, vtk=args.vtk, ply=args.ply,
                      max_memory=args.max_memory)
    with _tolerant_streams():
        return _report_run(run(s, opts, sys.stderr))


def _report_run(res) -> int:
    """Say how a run ended (errors and interruptions on stderr, the rest on stdout); its exit code."""
    s, out = res.summary, res.out
    t, steps = s["simulated_time"], s["steps"]
    if res.status == "unstable":
        where = f"; last good state (t = {res.snapshot_t:.6g} s) in {res.snapshot}" if res.snapshot else ""
        return _fail(f"run stopped at {res.failure}{where}", ExitCode.UNSTABLE)
    if res.status == "output_error":
        return _fail(f"{res.failure}; the run stopped at t = {t:.6g} s; what was written before is kept in {out}",
                     ExitCode.OUTPUT_ERROR)
    if res.status == "interrupted":
        where = (f"; state saved in {res.snapshot}; continue with --resume latest" if res.snapshot
                 else "; files valid up to the last output")
        print(f"tisph: interrupted ({res.signal_name}) at t = {t:.6g} s after {steps} steps{where} -> {out}",
              file=sys.stderr)
    else:
        pps = s["particle_steps_per_second"]
        print(f"tisph: {res.status}: simulated {t:.4g} s in {steps} steps, wall {s['wall_seconds']:.2f} s"
              f" (+ {s['compile_seconds']:.2f} s compile), {pps / 1e6:.3g} M fluid particle-steps/s -> {out}")
    if res.video:
        print(f"tisph: video {res.video}: {res.video_summary}")
    if res.status == "interrupted":
        return ExitCode.interrupted(res.signum)
    if res.plots is not None:
        print(f"tisph: plots: {', '.join(str(p) for p in res.plots)}")
    if res.particle_files:
        print(f"tisph: particle files {res.particle_files}")
    return ExitCode.OK


BENCH_MODES = ("effects",)


def cmd_bench(args) -> int:
    """`tisph bench effects SCENE`: what each effect costs (tisph.lab.bench)."""
    if args.mode is None:
        return cmd_bench_throughput(args)
    if args.mode not in BENCH_MODES:
        raise UsageError(f"bench: unknown mode {args.mode!r} (allowed: {', '.join(BENCH_MODES)})")
    if args.scene is None:
        raise UsageError("bench effects: missing SCENE (a .toml file or a built-in scene name)")
    from .lab import bench
    from .run.output import require_folder

    s = _load(args)
    if not s.effects and not s.bodies:
        raise UsageError(f"bench effects: scene {s.name} enables no effect and no moving body")
    if args.out is not None:
        require_folder(args.out)
    arch = runtime.init(args.arch)  # no kernel profiler: it would time its own work into every pass
    rows = bench.bench_effects(s, steps=args.steps, rounds=args.rounds)
    print(f"tisph bench effects {s.name}: {args.steps} steps per variant and round, {rows[0]['rounds']} interleaved"
          f" rounds (at least {args.rounds}, until every share's range excludes zero or 12), arch {arch},"
          f" {rows[0]['particles_without']} particles")
    print(bench.markdown(rows))
    if args.out is not None:
        path = Path(args.out) / "bench_effects.csv"
        bench.write_csv(rows, path)
        print(f"tisph: wrote {path}", file=sys.stderr)
    return ExitCode.OK


def cmd_bench_throughput(args) -> int:
    """`tisph bench`: throughput of fixed scenes after warm-up, with the split of a step."""
    from .lab import bench
    from .run.output import require_folder

    if args.scene is not None:
        raise UsageError(f"bench: unexpected argument {args.scene!r} (`tisph bench` takes --sizes)")
    try:
        cases = bench.default_cases(args.sizes.split(",") if args.sizes else None)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if args.out is not None:
        require_folder(args.out)
    arch = runtime.init(args.arch, kernel_profiler=runtime.ARCH_PROFILABLE.get(args.arch, False))
    print(f"tisph bench: arch {arch} (asked for {args.arch}), {args.steps} timed steps per case", file=sys.stderr)
    rows = []
    for label, spec in cases:
        print(f"tisph bench: {label} ...", file=sys.stderr, flush=True)
        rows.append(bench.bench_case(label, spec, steps=args.steps, profile=runtime.is_cpu()))
        if args.out is not None:
            bench.write_rows(rows, Path(args.out) / "bench.csv", bench.THROUGHPUT_FIELDS)
    table = bench.throughput_markdown(rows)
    print(table)
    if args.peer:
        from .lab import peer

        try:
            prows = bench.peer_comparison(rows, peer, sim_time=args.peer_time, rounds=args.rounds)
        except peer.PeerError as e:
            raise UsageError(f"--peer splishsplash: {e}") from None
        if args.out is not None:
            bench.write_rows(prows, Path(args.out) / "bench_peer.csv", bench.PEER_FIELDS)
        print()
        print(bench.peer_markdown(prows))
        table += "\n\n" + bench.peer_markdown(prows)
    if args.out is not None:
        (Path(args.out) / "bench.md").write_text(table + "\n")
        print(f"tisph: wrote {Path(args.out) / 'bench.csv'} and bench.md", file=sys.stderr)
    return ExitCode.OK


def _time_factor(text: str) -> float:
    v = _positive_float(text)
    if not 0.1 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in 0.1 .. 1 (slow motion .. real time; --fast for no cap), got {text!r}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return v


def cmd_plot(args) -> int:
    from .render.plots import write_plots

    for p in write_plots(args.dir, args.out):
        print(p)
    return ExitCode.OK


def cmd_export(args) -> int:
    from .run.export import export_run

    print(f"tisph: particle files {export_run(args.dir, args.out, vtk=args.vtk, ply=args.ply).summary()}")
    return ExitCode.OK


def cmd_view(args) -> int:
    from .window.viewer import view

    measure_dx = None
    if args.measure_dx:
        try:
            measure_dx = [float(v) for v in args.measure_dx.split(",")]
        except ValueError:
            raise UsageError(f"--measure-dx {args.measure_dx}: expected resolutions in m, e.g. 0.05,0.04") from None
        if any(not (v > 0 and math.isfinite(v)) for v in measure_dx):
            raise UsageError(f"--measure-dx {args.measure_dx}: each resolution must be a positive number of metres")
    with _tolerant_streams():
        return view(args.scene, args.set, arch=args.arch, size=args.size, max_frames=args.max_frames,
                    until=args.until, max_memory=args.max_memory, draw=args.draw, dx=args.dx, c0=args.c0,
                    speed=math.inf if args.fast else args.speed, realtime=args.realtime, record=args.record,
                    measure_s=args.measure, measure_dx=measure_dx, state_out=args.state_out, threads=args.threads)


def cmd_study(args) -> int:
    from .lab import study

    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    try:
        if args.plot_only:
            if args.out is None:
                raise ValueError("--plot-only needs --out DIR (the folder holding study.csv)")
            study.replot(args.out, log)
            return ExitCode.OK
        if not (args.workers or args.scheduler):
            runtime.init(args.arch)  # the serial study's one runtime; a cluster's workers start their own
        res = study.study(args.scene, args.sweep, args.set, args.out, args.until, args.one_at_a_time, log=log,
                          workers=args.workers, scheduler=args.scheduler, arch=args.arch,
                          max_memory=args.max_memory)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if not res["complete"]:
        return ExitCode.INTERRUPTED
    return ExitCode.OK if all(r["status"] in study.KEPT for r in res["rows"]) else ExitCode.STUDY_INCOMPLETE


def max_memory(sp):
    sp.add_argument("--max-memory", type=_positive_float, default=None, metavar="GB",
                    help="memory the run may use, instead of what this machine has available (MemAvailable)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tisph", description="Taichi WCSPH sandbox")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def scene_args(sp):
        sp.add_argument("scene", help="a scene file (.toml) or a built-in scene name (see `tisph scenes`)")
        sp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", default=[],
                        help="override a scene value (TOML syntax; repeatable)")

    sp = sub.add_parser("run", help="run a scene headless and write its outputs")
    scene_args(sp)
    sp.add_argument("--out", type=Path, default=None, help="output folder (default runs/<scene name>)")
    sp.add_argument("--until", type=_positive_float, default=None, help="simulated end time in s")
    sp.add_argument("--arch", choices=runtime.ARCH_CHOICES, default="cpu", help="Taichi backend (default cpu)")
    sp.add_argument("--snapshots", type=_positive_float, default=None, metavar="DT",
                    help="write snapshots/NNNNNN.npz every DT seconds of simulated time")
    sp.add_argument("--resume", default=None, metavar="SNAPSHOT|latest",
                    help="continue from a snapshot .npz of the same scene (written with --snapshots, or when a run"
                         " is interrupted); `latest` = the newest in --out DIR, continuing DIR's files")
    sp.add_argument("--deterministic", action="store_true",
                    help="bitwise-repeatable run on the CPU (serial counting sort)")
    sp.add_argument("--no-guard", action="store_true", help="do not stop a run that violates the invariants")
    sp.add_argument("--quiet", action="store_true", help="no progress output")
    sp.add_argument("--video", type=Path, default=None, metavar="FILE.mp4|FILE.gif",
                    help="write a video, one frame every 1/fps of simulated time (no display needed)")
    sp.add_argument("--fps", type=_positive_float, default=None, help="video frames per simulated second (default 30)")
    sp.add_argument("--size", default=None, metavar="WxH", help="video size in pixels (default 1280x720, GIF 640x360)")
    sp.add_argument("--renderer", choices=("auto", "kernel", "ggui"), default="auto",
                    help="video renderer: Taichi kernels, GGUI offscreen (Vulkan), or auto (GGUI on a GPU arch)")
    sp.add_argument("--plots", action="store_true", help="write the paper's figures into OUT/plots (needs matplotlib)")
    sp.add_argument("--vtk", action="store_true", help="ParaView: OUT/vtk/NNNNNN.vtu + particles.pvd at every output")
    sp.add_argument("--ply", action="store_true", help="renderers: OUT/ply/NNNNNN.ply (fluid) at every output")
    max_memory(sp)
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("view", help="open the live window (GGUI; needs a display)")
    scene_args(sp)
    sp.add_argument("--arch", choices=runtime.ARCH_CHOICES, default="cpu", help="Taichi backend (default cpu)")
    sp.add_argument("--size", default="1280x720", metavar="WxH", help="window size in pixels")
    sp.add_argument("--dx", type=_positive_float, default=None, metavar="M",
                    help="start at this resolution (the panel offers multiples of the scene's dx)")
    sp.add_argument("--c0", type=_positive_float, default=None, metavar="FACTOR",
                    help="start with the sound speed c0 = FACTOR x the scene's u_max (default: the scene's, 10)")
    sp.add_argument("--speed", type=_time_factor, default=1.0, metavar="F",
                    help="time factor: 1 real time (the default), 0.1 .. 1 slow motion")
    sp.add_argument("--fast", action="store_true", help="no real-time cap: as fast as the machine goes")
    sp.add_argument("--realtime", action="store_true",
                    help="the real-time switch on: the finest resolution this machine holds at >= 1x real time")
    sp.add_argument("--draw", choices=("auto", "canvas", "image"), default="auto",
                    help="how frames are drawn: GGUI canvas circles, a kernel picture uploaded as one image,"
                         " or auto (both measured in the window, the faster kept)")
    sp.add_argument("--record", type=Path, default=None, metavar="FILE.mp4|FILE.gif",
                    help="record what the window shows from the start (v starts and stops a recording too)")
    sp.add_argument("--threads", type=_positive_int, default=None, metavar="N",
                    help="CPU threads of the solver (default: every core)")
    sp.add_argument("--measure", type=_positive_float, default=None, metavar="SECONDS",
                    help="measure: run each resolution SECONDS wall seconds as fast as it can, print the table, close")
    sp.add_argument("--measure-dx", default=None, metavar="DX,DX,...", help="the resolutions --measure runs (m)")
    sp.add_argument("--until", type=_positive_float, default=None, help=argparse.SUPPRESS)
    sp.add_argument("--state-out", type=Path, default=None, help=argparse.SUPPRESS)  # tests: what the window did
    sp.add_argument("--max-frames", type=int, default=None, help=argparse.SUPPRESS)
    max_memory(sp)
    sp.set_defaults(func=cmd_view)

    sp = sub.add_parser("plot", help="write the paper's figures (PNG) from a run folder")
    sp.add_argument("dir", type=Path, help="the --out folder of `tisph run`")
    sp.add_argument("--out", type=Path, default=None, help="where to write the PNG files (default DIR/plots)")
    sp.set_defaults(func=cmd_plot)

    sp = sub.add_parser("export", help="convert a run's snapshots (--snapshots) to ParaView / PLY files")
    sp.add_argument("dir", type=Path, help="the --out folder of `tisph run ... --snapshots DT`")
    sp.add_argument("--vtk", action="store_true", help="write DIR/vtk/NNNNNN.vtu + particles.pvd")
    sp.add_argument("--ply", action="store_true", help="write DIR/ply/NNNNNN.ply (fluid particles)")
    sp.add_argument("--out", type=Path, default=None, help="write into this folder instead of DIR")
    sp.set_defaults(func=cmd_export)

    sp = sub.add_parser("study", help="run a grid of scene variants: error metrics vs cost (CSV + plot)")
    scene_args(sp)
    sp.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="values of one scene key to sweep (--set syntax; `effects.NAME=off` removes an effect;"
                         " repeatable: the grid is the product)")
    sp.add_argument("--out", type=Path, default=None, help="output folder (default runs/study-<scene name>)")
    sp.add_argument("--until", type=_positive_float, default=None,
                    help="simulated end time in s (default: what the scene's metric needs, else end_time)")
    sp.add_argument("--plot-only", action="store_true",
                    help="no runs: redraw DIR/study.png and the dx order from the --out DIR/study.csv")
    sp.add_argument("--one-at-a-time", action="store_true",
                    help="vary one sweep at a time around the base scene instead of running the product")
    sp.add_argument("--workers", type=_positive_int, default=None, metavar="N",
                    help="run the variants on a Dask LocalCluster of N worker processes on this machine"
                         ' (needs pip install "tisph[cluster]")')
    sp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run the variants on the Dask cluster whose scheduler is at ADDRESS (tcp://host:8786)")
    sp.add_argument("--arch", choices=runtime.ARCH_CHOICES, default="cpu",
                    help="Taichi backend (default cpu; a GPU study runs serially, in this process)")
    sp.add_argument("--quiet", action="store_true", help="no progress output")
    max_memory(sp)
    sp.set_defaults(func=cmd_study)

    sp = sub.add_parser("check", help="validate a scene and print its derived quantities, memory and outputs")
    scene_args(sp)
    sp.add_argument("--until", type=_positive_float, default=None, help="size the outputs of a run to T s")
    sp.add_argument("--snapshots", type=_positive_float, default=None, metavar="DT", help="... with --snapshots DT")
    sp.add_argument("--video", type=Path, default=None, metavar="FILE.mp4|FILE.gif", help="... with a video")
    sp.add_argument("--fps", type=_positive_float, default=None, help="video frames per simulated second")
    sp.add_argument("--size", default=None, metavar="WxH", help="video size in pixels")
    sp.add_argument("--out", type=Path, default=None, help="output folder (for its free disk space)")
    sp.add_argument("--arch", choices=runtime.ARCH_CHOICES, default="cpu", help="check the memory of this backend")
    max_memory(sp)
    sp.set_defaults(func=cmd_check)

    sp = sub.add_parser("scenes", help="list the built-in scenes")
    sp.set_defaults(func=cmd_scenes)

    sp = sub.add_parser("bench", help="benchmarks: `bench effects SCENE` = the cost of each effect")
    sp.add_argument("mode", nargs="?", default=None, help="effects = the cost of each effect of SCENE;"
                    " omitted = the throughput benchmark")
    sp.add_argument("scene", nargs="?", default=None, help="a scene file (.toml) or a built-in scene name")
    sp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", default=[],
                    help="override a scene value (TOML syntax; repeatable)")
    sp.add_argument("--steps", type=_positive_int, default=200, help="timed steps per case / variant and round (default 200)")
    sp.add_argument("--rounds", type=_positive_int, default=3,
                    help="interleaved timing rounds (default 3): bench effects at least (more until the shares"
                    " settle, up to 12), --peer exactly")
    sp.add_argument("--out", type=Path, default=None, help="folder for bench_effects.csv")
    sp.add_argument("--arch", choices=runtime.ARCH_CHOICES, default="cpu", help="Taichi backend (default cpu)")
    sp.add_argument("--sizes", default=None, metavar="CASES",
                    help="throughput cases, comma-separated: gate, 2d:0.02, 2d:0.01, 2d:0.005, 3d:0.01 (default all)")
    sp.add_argument("--peer", choices=("splishsplash",), default=None,
                    help="also run the 2D and 3D dam break cases in SPlisHSPlasH (own venv) and print the ratio")
    sp.add_argument("--peer-time", type=_positive_float, default=0.2, metavar="T",
                    help="simulated seconds of the peer comparison runs (default 0.2)")
    sp.set_defaults(func=cmd_bench)

    sp = sub.add_parser("schema", help="print the scene-format reference (Markdown)")
    sp.set_defaults(func=cmd_schema)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except TisphError as e:
        return _fail(str(e), e.exit_code)
    except BrokenPipeError:
        return ExitCode.OK
    except KeyboardInterrupt:  # Ctrl-C where no command handles it (set-up, compile, study)
        print("\ntisph: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
