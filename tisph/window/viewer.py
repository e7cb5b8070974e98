"""`tisph view SCENE`: the live window, a sandbox of the scene.

The window shows the water (tisph.window.draw: canvas circles or a kernel picture with
one image upload, whichever `measure` finds faster here), a colour bar, a strip of live
plots (tisph.window.plots), a HUD and a panel (tisph.window.panel) laid out so that none
covers the tank (tisph.window.layout). Each frame advances the simulation by what the
pacer (tisph.window.pacing) asks: real time or a slower time factor, never more than fits
in the frame budget, so the frame rate stays near 30/s and the simulation runs in slow
motion when it cannot keep up. Pointer and key events go through the input layer
(tisph.window.input) to the sandbox (tisph.window.sandbox): the brush, dragging a body,
pausing, rewinding (tisph.window.rewind), rebuilding at another resolution or sound speed.
`v` records what the window shows (tisph.window.recorder).

Keys: Space pause/resume, n one step, r reset, Left/Right the rewind timeline, Up/Down
the time factor, g hand the bodies back, t the real-time switch, c the colour field,
v record, s screenshot, h HUD and panel on/off, e / d the emitter / drain to the pointer (and on)
(2D), Esc or q quit. GGUI 1.7 reports letters, arrows and a few named keys.

GGUI ends the process when it cannot open a window; `view()` therefore checks for a
display first and says what to do instead.
"""

from __future__ import annotations

import math
import os
import re
import sys
import time
from pathlib import Path

from ..sph import runtime
from ..errors import UsageError
from ..render import FIELDS
from ..render.video import parse_size
from ..scene.format import load_scene
from . import input as act
from . import panel
from .draw import Overlay, colour_bar_quads, make_path, measure
from .layout import WindowLayout
from .pacing import Pacer
from .plots import LivePlots, brush_ring
from .rates import MIN_SECONDS, RateBook, key as rate_key, realtime_choice
from .recorder import Recorder, recording_path, window_frame

NO_DISPLAY = ("no display: the live window needs one (DISPLAY or WAYLAND_DISPLAY is not set);"
              " without a display, make a video instead: tisph run SCENE --video out.mp4")
DIAGNOSTICS_HZ = 5.0  # diagnostics (a reduction over the particles) per wall second
RATE_EVERY_S = 2.0  # the measured rate goes to the rate book this often
REALTIME_EVERY_S = 3.0  # the real-time switch looks at the rate this often
MESSAGE_S = 5.0
GGUI_KEYS = {" ": "space", "Escape": "escape", "Up": "up", "Down": "down", "Left": "left", "Right": "right"}
DRAWS = ("auto", "canvas", "image")

MEASURE_WARMUP_FRAMES = 10  # frames before --measure times a resolution


def display_problem() -> str | None:
    """Why a window cannot open here, or None. On X11 a local display's socket must exist
    (GLFW would otherwise end the process)."""
    if sys.platform in ("darwin", "win32"):
        return None
    disp, wayland = os.environ.get("DISPLAY", ""), os.environ.get("WAYLAND_DISPLAY", "")
    if not disp and not wayland:
        return NO_DISPLAY
    m = re.fullmatch(r":(\d+)(\.\d+)?", disp)
    if m and not wayland and not Path(f"/tmp/.X11-unix/X{m.group(1)}").exists():
        return (f"no display: DISPLAY={disp} but no X server listens there;"
                " without a display, make a video instead: tisph run SCENE --video out.mp4")
    return None


def check_record_path(path) -> Path:
    p = Path(path)
    if p.suffix.lower() not in (".mp4", ".gif"):
        raise UsageError(f"--record {p}: unknown format {p.suffix or '(none)'!r} (allowed: .mp4, .gif)")
    if p.exists() and p.is_dir():
        raise UsageError(f"--record {p}: is a folder")
    return p


def view(scene_name, overrides=(), arch: str = "cpu", size: str = "1280x720", max_frames: int | None = None,
         max_steps: int | None = None, until: float | None = None, max_memory: float | None = None,
         draw: str = "auto", dx: float | None = None, c0: float | None = None, speed: float = 1.0,
         realtime: bool = False, record=None, measure_s: float | None = None, measure_dx=None,
         state_out=None, threads: int | None = None) -> int:
    """Open the live window on a scene; returns the exit code: 0 when the window is closed
    (Esc, q, the window's close button, Ctrl-C or SIGTERM). Stops by itself after
    max_frames frames, max_steps steps or simulated time `until` when given (tests, demos).
    `measure_s`: open the window at each resolution (`measure_dx`, default the ladder) for
    that many seconds and print the table of rates instead. Errors (a bad scene, a scene
    too large for the memory, no display) are TisphErrors, raised before the window opens
    or after it is closed again. Prints one summary line when the window closes; `state_out`
    (tests, scripts): a JSON file of what the window did (`Viewer.report`)."""
    from ..run import footprint
    from ..run.signals import StopSignals

    w, h = parse_size(size)
    if draw not in DRAWS:
        raise UsageError(f"--draw {draw}: unknown (allowed: {', '.join(DRAWS)})")
    record = check_record_path(record) if record else None
    scene = load_scene(scene_name, list(overrides or []))
    footprint.check_fits(scene, footprint.estimate(scene, guard=False, window=(w, h)), arch, max_memory)
    if dx is not None or c0 is not None:  # the starting resolution / sound speed: valid, and fits
        from .sandbox import c0_factor, variant

        sc = variant(scene_name, overrides, scene, scene.dx if dx is None else dx, c0_factor(scene) if c0 is None else c0)
        footprint.check_fits(sc, footprint.estimate(sc, guard=False, window=(w, h)), arch, max_memory)
    why = display_problem()
    if why:
        raise UsageError(why)
    runtime.init(arch, cpu_threads=threads)
    from ..render import ggui_available

    ok, reason = ggui_available()
    if not ok:
        raise UsageError(f"the live window needs GGUI with Vulkan ({reason}); without it, make a video instead:"
                         f" tisph run {scene.name} --video out.mp4")
    with StopSignals(doing="closing the window") as stop:
        try:
            v = Viewer(scene_name, overrides, w, h, arch=arch, draw=draw, dx=dx, c0=c0, speed=speed,
                       realtime=realtime, max_memory=max_memory)
        except KeyboardInterrupt:  # a second Ctrl-C while the window opens
            return 0
        try:
            if record:
                v.start_recording(record)
            if measure_s:
                v.measure_table(measure_s, measure_dx, stop=stop)
            else:
                v.loop(max_frames=max_frames, max_steps=max_steps, until=until, stop=stop)
        except KeyboardInterrupt:  # a second Ctrl-C inside a frame: close at once
            pass
        finally:
            report = v.report()
            v.close()
        print(v.summary(), flush=True)
        if state_out:
            import json

            Path(state_out).write_text(json.dumps(report, indent=1))
    return 0


class Viewer:
    """The live window: the sandbox, its picture, the plots, the HUD and the panel."""

    def __init__(self, scene_name, overrides, width: int, height: int, arch: str = "cpu", draw: str = "auto",
                 dx=None, c0=None, speed: float = 1.0, realtime: bool = False, max_memory=None,
                 start_dir: Path | None = None, rates: RateBook | None = None):
        import taichi as ti

        from ..render import ggui_cwd
        from .accuracy import AccuracyTable
        from .sandbox import Sandbox

        self.ti = ti
        self.W, self.H = width, height
        self.size = (width, height)
        self.start_dir = Path(start_dir or os.getcwd()).resolve()
        self.draw_choice = draw
        self.window = None
        self.recorder = None
        self.record_fmt = "mp4"
        self.realtime = bool(realtime)
        self.hud_on = True
        self.field = "speed"
        self.shots = 0
        self.diag = None
        self.paths: dict = {}  # id(sim) -> draw path
        self._message, self._message_t = "", 0.0
        self.frames = 0
        self.sim_seconds = 0.0  # simulated time advanced in the window (all resolutions)
        self.wall0 = None
        self.steps_total = 0
        self.recordings: list = []
        self.screenshots: list = []
        self.book = rates if rates is not None else RateBook()
        print(f"tisph: view {scene_name}: building the simulation (the first build at a resolution on this"
              " machine compiles its kernels: tens of seconds on a small CPU) ...", flush=True)
        self.sandbox = Sandbox(scene_name, overrides, arch, dx=dx, c0=c0, max_memory=max_memory,
                               window=(width, height))
        if dx is not None and float(dx) not in self.sandbox.ladder:
            self.sandbox.ladder = sorted(set(self.sandbox.ladder) | {float(dx)}, reverse=True)
        self.sandbox.on_close.append(self._forget_sim)
        self.accuracy = AccuracyTable.of(self.sandbox.base.name)
        self.pacer = Pacer(speed)
        self._cwd = ggui_cwd()
        self._cwd.__enter__()  # imgui.ini goes to tisph's cache folder, not the user's
        try:
            self.window = ti.ui.Window(f"tisph: {self.sandbox.base.name}", (width, height), vsync=False)
            self.gui = self.window.get_gui()
            self._setup()
            self._choose_path()
        except BaseException:  # no half-open window left behind: close it, then report
            self.close()
            raise

    # ------------------------------------------------------------------ the scene in the window
    def _setup(self) -> None:
        """Layout, picture, input layer and plots of the sandbox's current simulation."""
        sb = self.sandbox
        self.layout = WindowLayout.of(sb.scene, self.W, self.H)
        self.picture = self.layout.picture_layout(sb.scene)
        self.input = act.InputLayer(self.layout, self.picture, sb.sim.dim, sb.bodies)
        self.plots = LivePlots(sb.scene, self.layout.plots, self.layout.scale, sb.sim.n_fluid)
        self.overlay = Overlay(line_px=self.layout.scale)
        self._static_key = None
        self._plots_lines = None
        self.diag = sb.sim.diagnostics()
        self._diag_t = 0.0
        self.pacer.reset(sb.sim.t)
        self._rate_t = self._rt_t = time.perf_counter()
        self._run_at_rate = 0.0

    def _path_for(self, name: str):
        sim = self.sandbox.sim
        key = (id(sim), name)
        if key not in self.paths:
            self.paths[key] = make_path(name, sim, self.window, self.picture, self.field)
        path = self.paths[key]
        path.set_field(self.field)
        return path

    def _forget_sim(self, sim) -> None:
        for key in [k for k in self.paths if k[0] == id(sim)]:
            self.paths.pop(key).close()

    def _choose_path(self) -> None:
        """The draw path: the one asked for, or (auto, 2D) the faster of the two, measured
        here on whole frames (draw, panel, show)."""
        names = ["canvas", "image"] if self.sandbox.sim.dim == 2 else ["canvas"]
        if self.draw_choice != "auto":
            if self.draw_choice not in names:
                raise UsageError(f"--draw {self.draw_choice}: draws 2D scenes only (3D: canvas)")
            names = [self.draw_choice]
        self._update_overlay()
        if len(names) == 1:
            self.path_name, self.path_ms = names[0], {}
        else:
            paths = {n: self._path_for(n) for n in names}
            ms = measure(lambda p: self._frame_only(p), paths)
            self.path_name = min(ms, key=ms.get)
            self.path_ms = {n: 1e3 * s for n, s in ms.items()}
            # (the slower one stays allocated until the window closes: freeing Taichi fields
            # while it runs would make every kernel's next launch link again, seconds here)
        self.path = self._path_for(self.path_name)

    path_ms: dict = {}
    path_name = "canvas"

    @property
    def draw_label(self) -> str:
        """The draw path and, when both were measured, each one's frame time."""
        if not hasattr(self, "path"):
            return "measuring"
        if len(self.path_ms) > 1:
            others = ", ".join(f"{n} {v:.0f}" for n, v in self.path_ms.items() if n != self.path_name)
            return f"{self.path.label} {self.path_ms[self.path_name]:.0f} ms ({others})"
        return self.path.label

    def accuracy_header(self) -> str:
        if self.accuracy is None:
            return "resolution  fluid   here"
        return f"dx       fluid   here  error vs {self._ref_label()}"

    def _frame_only(self, path) -> None:
        path.draw(self.overlay)
        if self.hud_on:
            panel.draw(self.gui, self.layout, self, with_panel=self.hud_on is True)
        self.window.show()

    _bodies = None

    def bodies_now(self) -> list:
        """The bodies as of the last diagnostics (the HUD reads them every frame)."""
        if self._bodies is None:
            self._bodies = self.sandbox.bodies()
        return self._bodies

    # ------------------------------------------------------------------ messages
    def say(self, text: str) -> None:
        self._message, self._message_t = text, time.perf_counter()

    def status_message(self) -> str:
        if self.recorder is not None:
            return f"REC {self.recorder.path.name}: {self.recorder.frames} frames"
        sb_msg = self.sandbox.message
        if sb_msg:
            self.say(sb_msg)
            self.sandbox.message = ""
        if self._message and time.perf_counter() - self._message_t < MESSAGE_S:
            return self._message
        return ""

    # ------------------------------------------------------------------ events and actions
    def events(self) -> list:
        """This frame's events for the input layer: key and button presses, the pointer's
        position, releases (GGUI's event queue keeps presses only: releases are polled)."""
        ti, win = self.ti, self.window
        now = time.perf_counter()
        cx, cy = win.get_cursor_pos()
        x, y = cx * self.W, (1.0 - cy) * self.H
        out = []
        for e in win.get_events(ti.ui.PRESS):
            k = e.key
            if k in (ti.ui.LMB, ti.ui.RMB):
                out.append(act.Pointer("press", x, y, "left" if k == ti.ui.LMB else "right", now))
            else:
                out.append(act.Key(GGUI_KEYS.get(k, str(k).lower()), now))
        d = self.input.drag
        out.append(act.Pointer("move", x, y, None, now))
        if d is not None and not win.is_pressed(ti.ui.LMB if d.button == "left" else ti.ui.RMB):
            out.append(act.Pointer("release", x, y, d.button, now))
        return out

    def apply(self, a) -> bool:
        """Do one action; False when the window is to close."""
        sb = self.sandbox
        if isinstance(a, act.WindowAction):
            return self._window_action(a)
        if isinstance(a, act.Speed):
            self.pacer.faster(a.direction)
        elif isinstance(a, act.SetSpeed):
            self.pacer.speed = a.value
        elif isinstance(a, act.Orbit) and hasattr(self.path, "orbit"):
            o = self.path.orbit
            o[0] += a.azimuth
            o[1] = min(1.45, max(-1.45, o[1] + a.elevation))
        elif isinstance(a, act.Zoom) and hasattr(self.path, "orbit"):
            self.path.orbit[2] = min(2.0, max(-2.0, self.path.orbit[2] + a.amount))
        elif isinstance(a, act.Rebuild):
            self.rebuild(a.dx, a.c0)
        else:
            t_before = sb.sim.t
            sb.apply(a)
            if isinstance(a, act.Rewind) and sb.sim.t != t_before:
                self.plots.truncate(sb.sim.t)
                self.pacer.reset(sb.sim.t)
                self.diag = sb.sim.diagnostics()
            elif isinstance(a, act.Reset):
                self.plots.clear()
                self.pacer.reset(sb.sim.t)
                self.diag = sb.sim.diagnostics()
        return True

    def _window_action(self, a) -> bool:
        name = a.name
        if name == "quit":
            return False
        if name == "screenshot":
            self._shot = True
        elif name == "record":
            if self.recorder is None:
                self.start_recording(recording_path(self.start_dir, self.sandbox.base.name, self.record_fmt))
            else:
                self.stop_recording()
        elif name == "gif":
            self.record_fmt = "gif" if a.value else "mp4"
        elif name == "hud":  # HUD and panel -> the HUD alone -> neither (each costs the frame time)
            self.hud_on = {True: "hud", "hud": False, False: True}[self.hud_on]
        elif name == "field":
            self.field = FIELDS[(FIELDS.index(self.field) + 1) % len(FIELDS)]
            self.path.set_field(self.field)
            self.say(f"colour: {self.field}")
        elif name == "realtime":
            self.realtime = (not self.realtime) if a.value is None else bool(a.value)
            self.say(f"real-time switch {'on' if self.realtime else 'off'}")
        return True

    def rebuild(self, dx=None, c0=None) -> None:
        """Rebuild at another resolution / sound speed (a frame saying so first: the first
        build at a resolution on a machine compiles for tens of seconds)."""
        sb = self.sandbox
        dx = sb.dx if dx is None else dx
        c0 = sb.c0 if c0 is None else c0
        if abs(dx - sb.dx) < 1e-12 and abs(c0 - sb.c0) < 1e-12:
            return
        self._record_rate()
        built = (round(float(dx), 9), round(float(c0), 6)) in sb._built
        self.say(f"building dx {100 * dx:g} cm, c0 {c0:g} x u_max" + ("" if built else " (compiling ...)"))
        self._frame_only(self.path)
        if sb.rebuild(dx, c0):
            self._setup()
            self.path = self._path_for(self.path_name)
        self.say(sb.message)
        sb.message = ""

    def start_recording(self, path) -> None:
        path = Path(path)
        self.recorder = Recorder(path, self.size)
        print(f"tisph: recording {path}", file=sys.stderr, flush=True)

    def stop_recording(self) -> None:
        rec, self.recorder = self.recorder, None
        if rec is None:
            return
        out = rec.close()
        if out is None:
            self.say("recording: no frame taken")
            return
        print(f"tisph: recorded {out}: {rec.summary()}", flush=True)
        self.recordings.append({"path": str(out), "frames": rec.frames, "size": list(rec.size), "fps": rec.fps})
        self.say(f"recorded {out.name}")

    # ------------------------------------------------------------------ drawing
    def _update_overlay(self) -> None:
        ov = self.overlay
        quads, text, changed = self.plots.static()
        key = (self.field, id(self.picture))
        if changed or key != self._static_key:
            bq, bt = colour_bar_quads(self.picture, self.path_field_cf())
            ov.quads, ov.text = bq + quads, bt + text
            ov.static_version += 1
            self._static_key = key
        if self.input.brushing() and self.input.pointer is not None:
            ov.ring = brush_ring(*self.input.pointer, self.sandbox.live_value("brush.radius") * self.picture.k)
        elif len(ov.ring):
            ov.ring = ov.ring[:0]
        if self.plots.lines_version != self._plots_lines:
            ov.segments, ov.colours = self.plots.segments()
            ov.lines_version += 1
            self._plots_lines = self.plots.lines_version

    def path_field_cf(self):
        from ..render.layout import colour_fields

        return colour_fields(self.sandbox.scene)[self.field]

    # ------------------------------------------------------------------ rates
    def _record_rate(self) -> None:
        sb, pc = self.sandbox, self.pacer
        if pc.run_s >= MIN_SECONDS and pc.capacity() is not None:
            self.book.record(rate_key(sb.base.name, sb.dx, sb.c0, self.size, self.path_name), pc.capacity(), pc.fps,
                             pc.run_s)

    def _realtime_step(self) -> None:
        sb = self.sandbox

        def cap(dx):
            if abs(dx - sb.dx) < 1e-12:
                return self.pacer.capacity()
            return self.book.capacity(rate_key(sb.base.name, dx, sb.c0, self.size, self.path_name))

        target = realtime_choice(sb.ladder, sb.dx, cap)
        if target != sb.dx:
            self.rebuild(dx=target)

    # ------------------------------------------------------------------ the loop
    def frame(self) -> bool:
        """One frame; False when the window is to close."""
        sb, pc, win = self.sandbox, self.pacer, self.window
        start = time.perf_counter()
        if self.wall0 is None:
            self.wall0 = start
        self._shot = False
        for ev in self.events():
            for a in self.input.handle(ev):
                if not self.apply(a):
                    return False
        for a in self._pending:
            if not self.apply(a):
                return False
        self._pending = []
        dt = pc.plan(start, float(self.diag.get("dt", 1e-4)), sb.paused)
        step_s = 0.0
        if dt > 0:
            sb.time_rate = max(0.01, pc.sim_rate if pc.sim_rate > 0 else (1.0 if math.isinf(pc.speed) else pc.speed))
            t0, s0 = time.perf_counter(), sb.sim.t
            self.steps_total += sb.advance_to(sb.sim.t + dt)
            step_s = time.perf_counter() - t0
            pc.stepped(sb.sim.t - s0, step_s)
            self.sim_seconds += sb.sim.t - s0
        if start - self._diag_t >= 1.0 / DIAGNOSTICS_HZ:
            self._diag_t = start
            self.diag = sb.sim.diagnostics()
            self.max_speed_seen = max(self.max_speed_seen, float(self.diag["max_speed"]))
            self._bodies = None
            self.plots.add(sb.sim.t, self.diag)
            if sb.scene.output.pressure_probes:
                self.plots.add_pressure(*sb.sim.pressure_history())
        self._update_overlay()
        self.path.draw(self.overlay)
        if self.hud_on:
            self._pending = panel.draw(self.gui, self.layout, self, with_panel=self.hud_on is True)
        if self.recorder is not None:
            try:
                self.recorder.frame(start, lambda step: window_frame(win, step))
            except OSError as e:
                print(f"tisph: warning: recording stopped: {e}", file=sys.stderr)
                self.recorder.writer.abort()
                self.recorder = None
        if self._shot:
            self._screenshot()
        win.show()
        self.frames += 1
        end = time.perf_counter()
        pc.framed(end - start, step_s, sb.sim.t, end)
        if end - self._rate_t >= RATE_EVERY_S:
            self._rate_t = end
            self._record_rate()
        if self.realtime and not sb.paused and end - self._rt_t >= REALTIME_EVERY_S:
            self._rt_t = end
            if pc.run_s >= MIN_SECONDS:
                self._realtime_step()
        if dt == 0 or (pc.capacity() or 0) > pc.speed:
            pc.idle(start)
        return True

    _pending: list = []

    def _screenshot(self) -> None:
        while True:
            p = self.start_dir / (f"tisph_{self.sandbox.base.name}_{self.sandbox.sim.t:07.3f}s"
                                  f"{'_%d' % self.shots if self.shots else ''}.png")
            self.shots += 1
            if not p.exists():
                break
        try:
            self.window.save_image(str(p))
        except (OSError, RuntimeError) as e:  # an unwritable folder: say so, keep the window
            self.say("screenshot failed")
            print(f"tisph: warning: cannot save the screenshot {p}: {e}", file=sys.stderr)
        else:
            self.say(f"saved {p.name}")
            self.screenshots.append(str(p))
            print(f"tisph: screenshot {p}", file=sys.stderr)

    def loop(self, max_frames=None, max_steps=None, until=None, stop=None):
        """Frames until the window is closed, or `stop()` (a signal) is true. "ready" is
        printed once the first frame is on screen (what it compiles lazily is done then)."""
        frames = 0
        while self.window.running and not (stop is not None and stop()):
            if not self.frame():
                break
            frames += 1
            if frames == 1:
                print(f"tisph: view {self.sandbox.base.name}: ready ({self.sandbox.describe()}; draw: {self.draw_label})",
                      flush=True)
            if ((max_frames is not None and frames >= max_frames) or (max_steps is not None and self.steps_total >= max_steps)
                    or (until is not None and self.sandbox.sim.t >= until - 1e-9)):
                break

    def measure_table(self, seconds: float, dxs=None, stop=None) -> list[dict]:
        """Run each resolution (default: the ladder) for `seconds` wall seconds as fast as it
        can, after MEASURE_WARMUP_FRAMES frames; print the table of fluid particles, simulated s per wall s, frames/s and the
        accuracy table's error (stdout, Markdown)."""
        sb = self.sandbox
        dxs = sb.ladder if not dxs else [float(v) for v in dxs]
        self.pacer.speed = math.inf
        rows = []
        for dx in dxs:
            if stop is not None and stop():
                break
            self.rebuild(dx=dx)
            if abs(sb.dx - dx) > 1e-12:
                continue
            for _ in range(MEASURE_WARMUP_FRAMES):  # a new build's first frames compile its draw kernels
                self.frame()
            t_end = time.perf_counter() + seconds
            f0, s0, w0 = self.frames, sb.sim.t, time.perf_counter()
            while time.perf_counter() < t_end and self.window.running and not (stop is not None and stop()):
                self.frame()
            span = time.perf_counter() - w0
            self._record_rate()
            acc = self.accuracy.at(dx) if self.accuracy else None
            rows.append({"dx": dx, "fluid": sb.sim.n_fluid, "sim_per_wall": (sb.sim.t - s0) / span,
                         "fps": (self.frames - f0) / span, "error": acc.short() if acc else "",
                         "capacity": self.pacer.capacity()})
        print(f"| resolution | fluid particles | simulated s per wall s | frames/s | error vs {self._ref_label()} |")
        print("|---|---|---|---|---|")
        for r in rows:
            print(f"| {100 * r['dx']:g} cm | {r['fluid']} | {r['sim_per_wall']:.3f} | {r['fps']:.1f} | {r['error']} |")
        print(f"(window {self.W}x{self.H}, draw: {self.draw_label}; {seconds:g} s per resolution, as fast as it can)")
        return rows

    def _ref_label(self) -> str:
        ref = self.accuracy.reference_dx() if self.accuracy else None
        return f"{100 * ref:g} cm" if ref else "the finest"

    # ------------------------------------------------------------------ the end
    def report(self) -> dict:
        """What the window did, for tests and scripts: time, frames, the resolution, the
        bodies now, the largest speed seen, the water poured, the recordings and screenshots written."""
        sb = self.sandbox
        d = sb.sim.diagnostics() if sb.sim is not None else {}
        return {"t": sb.sim.t if sb.sim else None, "frames": self.frames, "steps": self.steps_total, "dx": sb.dx,
                "fluid": sb.sim.n_fluid if sb.sim else None, "draw": self.path_name, "draw_ms": self.path_ms,
                "bodies": [{k: b[k] for k in ("name", "at", "mode")} for b in sb.bodies()] if sb.sim else [],
                "max_speed_seen": self.max_speed_seen, "kinetic_energy": d.get("kinetic_energy"),
                "fluid_count": d.get("fluid_count"), "emitted_mass": d.get("emitted_mass"),
                "recordings": self.recordings, "screenshots": self.screenshots, "builds": sb.builds}

    max_speed_seen = 0.0

    def summary(self) -> str:
        sb = self.sandbox
        wall = (time.perf_counter() - self.wall0) if self.wall0 else 0.0
        fps = self.frames / wall if wall > 0 else 0.0
        rate = self.sim_seconds / wall if wall > 0 else 0.0
        return (f"tisph: view {sb.base.name}: {self.frames} frames in {wall:.1f} s ({fps:.1f} frames/s),"
                f" simulated {self.sim_seconds:.3f} s ({rate:.3g} simulated s per wall s), dx {sb.dx:g} m,"
                f" {sb.fluid_count(sb.dx)} fluid particles")

    def close(self):
        if self.window is None:
            return
        try:
            self.stop_recording()
            self._record_rate()
            self.book.save()
            for p in self.paths.values():
                p.close()
            self.paths.clear()
            self.sandbox.close()
            self.window.destroy()
        finally:
            self.window = None
            self._cwd.__exit__(None, None, None)
