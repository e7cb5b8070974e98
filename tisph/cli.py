"""The `tisph` command line: a thin layer over the Python API.

Every user error ends as `tisph: error: ...` on stderr with exit code 2 and no traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from . import runtime
from .scene import SceneError, builtin_scenes, load_scene, schema_markdown

EXIT_USAGE = 2


class UsageError(Exception):
    """A bad command line or input; the message is printed after 'tisph: error: '."""


def _fail(msg: str) -> int:
    for line in str(msg).splitlines():
        print(f"tisph: error: {line}", file=sys.stderr)
    return EXIT_USAGE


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
    return 0


def cmd_schema(args) -> int:
    print(schema_markdown())
    return 0


def cmd_check(args) -> int:
    s = _load(args)
    d = s.derived
    print(f"scene {s.name} ({s.path}): valid")
    print(f"  dim {s.dim}, dx {s.dx:g} m, end time {s.end_time:g} s")
    for k, n in enumerate(d.n_fluid_blocks):
        print(f"  fluid[{k}]: {n} particles")
    print(f"  fluid {d.n_fluid}, wall {d.n_wall}, moving body {d.n_body} particles")
    print(f"  h = {d.h:.5g} m (h_factor {s.physics.h_factor:g}), support 2h = {d.radius:.5g} m")
    print(f"  particle mass {d.mass:.5g} kg{' per metre depth' if s.dim == 2 else ''}")
    print(f"  c0 = {d.c0:.5g} m/s ({'given' if s.physics.c0 else 'auto: 10 x u_max'}), u_max = {d.u_max:.4g} m/s,"
          f" B = {d.B:.5g} Pa")
    print(f"  density {s.physics.density}, momentum {s.physics.momentum}, kernel {s.physics.kernel}")
    print(f"  effects: {', '.join(n for n, _ in s.effects) or 'none'}")
    print(f"  time-step limits (cfl {s.time.cfl:g}): acoustic {d.dt_acoustic:.4g} s, force {d.dt_force:.4g} s,"
          f" viscous {d.dt_viscous:.4g} s")
    print(f"  dt {'fixed' if s.time.dt else 'initial'} {d.dt:.4g} s, about {math.ceil(s.end_time / d.dt)} steps")
    for w in warnings(s):
        print(f"  warning: {w}")
    return 0


def warnings(s) -> list[str]:
    """Parameters known to cause trouble (still valid)."""
    out = []
    av = s.effect("artificial_viscosity")
    if av is None or av["alpha"] < 0.01:
        out.append("artificial viscosity alpha < 0.01 (or off): pressure noise and particle disorder are likely")
    if s.derived.c0 < 10 * s.derived.u_max * 0.999:
        out.append(f"c0 = {s.derived.c0:.3g} m/s is below 10 x u_max = {10 * s.derived.u_max:.3g} m/s:"
                   " density errors above 1% are expected")
    if s.physics.density == "summation" and any(True for _ in s.fluids):
        out.append("plain summation density underestimates density at free surfaces; pressure is clipped at 0")
    return out


def cmd_run(args) -> int:
    from .output import Progress, RunWriter

    s = _load(args)
    until = args.until if args.until is not None else s.end_time
    if args.out is None:
        args.out = Path("runs") / s.name
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    quiet = args.quiet
    t_compile = time.perf_counter()
    arch = runtime.init(args.arch)
    if not quiet:
        print(f"tisph: arch {arch} (asked for {args.arch})", file=sys.stderr)
    from .solver import Simulation

    sim = Simulation(s)
    sim.warmup()
    compile_s = time.perf_counter() - t_compile
    writer = RunWriter(out, sim, snapshot_every=args.snapshots)
    prog = Progress(until, quiet=quiet)
    status = "finished"
    t0 = time.perf_counter()

    def on_output(sm):
        writer.write(sm)
        prog.update(sm.t, sm.steps)

    try:
        sim.run(until=until, on_output=on_output)
    except KeyboardInterrupt:
        status = "interrupted"
    wall = time.perf_counter() - t0
    prog.close()
    pps = sim.nf * sim.steps / wall if wall > 0 else 0.0
    summary = {"simulated_time": sim.t, "steps": sim.steps, "wall_seconds": wall, "compile_seconds": compile_s,
               "fluid_particles": sim.nf, "particles": sim.N, "particle_steps_per_second": pps}
    writer.finish(status, summary)
    print(f"tisph: {status}: simulated {sim.t:.4g} s in {sim.steps} steps, wall {wall:.2f} s"
          f" (+ {compile_s:.2f} s compile), {pps / 1e6:.3g} M fluid particle-steps/s -> {out}")
    return 130 if status == "interrupted" else 0


def cmd_study(args) -> int:
    from . import runtime as rt
    from .study import main_for_cli

    rt.init("cpu")
    try:
        return main_for_cli(args)
    except ValueError as e:
        raise UsageError(str(e)) from None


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
    sp.add_argument("--quiet", action="store_true", help="no progress output")
    sp.set_defaults(func=cmd_run)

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
    sp.add_argument("--quiet", action="store_true", help="no progress output")
    sp.set_defaults(func=cmd_study)

    sp = sub.add_parser("check", help="validate a scene and print its derived quantities")
    scene_args(sp)
    sp.set_defaults(func=cmd_check)

    sp = sub.add_parser("scenes", help="list the built-in scenes")
    sp.set_defaults(func=cmd_scenes)

    sp = sub.add_parser("schema", help="print the scene-format reference (Markdown)")
    sp.set_defaults(func=cmd_schema)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except SceneError as e:
        return _fail(str(e))
    except (UsageError, runtime.ArchError) as e:
        return _fail(str(e))
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
