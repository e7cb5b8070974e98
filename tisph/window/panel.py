"""The window's HUD and panel (Dear ImGui through GGUI), as data first: `hud_lines(view)`
and `panel_rows(view)` say what is shown from the viewer's state (tested without a
window), `draw(gui, layout, view)` shows them in the layout's rectangles and returns the
actions of the widgets the user changed.

The panel offers the scene at the resolutions of its ladder and at the sound speeds of
its c0 ladder, each with the simulated seconds per wall second measured here (`?`: not
run here yet) and its error from the scene's accuracy table; the real-time switch; the
time factor; the brush's radius and strength; the bodies' law speed and handing them
back; the viscosity; pouring and draining (when the scene has an emitter); the rewind
timeline; recording.
"""

from __future__ import annotations

import math

import numpy as np

from . import input as act
from .rates import key as rate_key

NOT_MEASURED = "  ?  "
MODES = ("law", "held", "returning")


def _rate(cap) -> str:
    return NOT_MEASURED if cap is None else f"{cap:5.2f}x"


def hud_lines(view) -> list[str]:
    """The HUD's lines: time and the real-time factor, frame rate and draw path, the
    resolution, the flow's extremes, the bodies, what this machine holds, the mouse, a message."""
    sb, pc, d = view.sandbox, view.pacer, view.diag or {}
    sim = sb.sim
    lines = [f"t = {sim.t:6.2f} s   {pc.describe_rate()}" + ("   PAUSED" if sb.paused else "")
             + (f"   (time factor {pc.speed:g})" if not math.isinf(pc.speed) and pc.speed < 1 else "")]
    lines.append(f"{pc.fps:4.0f} frames/s  draw: {view.draw_label}")
    count = f"{sim.n_fluid} fluid" if "fluid_count" not in d else f"{int(d['fluid_count'])} fluid (reserve {int(d.get('reserve', 0))})"
    lines.append(f"dx {100 * sb.dx:g} cm  {count} ({sim.N} in all)  c0 {sb.c0:g} u_max")
    if d:
        lines.append(f"max speed {d['max_speed']:.2f} m/s  density error {100 * d['max_density_error']:.2f} %")
    bodies = view.bodies_now()
    if bodies:
        lines.append("   ".join(f"{b['name']} {b['at']:+.3f} m ({MODES[b['mode']]})" for b in bodies[:3]))
    cap = pc.capacity()
    lines.append(f"holds {cap:.3g}x here (as fast as it can)" if cap is not None else "measuring ...")
    if sb.sim.dim == 2:
        lines.append("left drag: push / drag a body; right: pull")
    else:
        lines.append("3D: left drag orbits, right zooms (no brush)")
    msg = view.status_message()
    if msg:
        lines.append(msg)
    return lines


def panel_rows(view) -> list[tuple]:
    """The panel's widgets as rows: ('text', label), ('button', label, action),
    ('checkbox', label, value, make_action(new)), ('slider', label, value, lo, hi, make_action(new))."""
    sb, pc = view.sandbox, view.pacer
    rows: list = [("text", view.accuracy_header())]
    for dx in sb.ladder:
        cur = abs(dx - sb.dx) < 1e-12
        cap = view.book.capacity(rate_key(sb.base.name, dx, sb.c0, view.size, view.path_name))
        acc = view.accuracy.at(dx, None if abs(sb.c0 - sb.c0_0) < 1e-9 else sb.c0 * sb.base.derived.u_max) \
            if view.accuracy else None
        label = (f"{'>' if cur else ' '} {100 * dx:4.3g} cm {sb.fluid_count(dx):6d} {_rate(cap)}  "
                 f"{acc.short() if acc else '-'}")
        rows.append(("button", label, act.Rebuild(dx=dx)))
    rows.append(("checkbox", "real time: finest at >= 1x here (t)", view.realtime,
                 lambda v: act.WindowAction("realtime", float(v))))
    rows.append(("text", "sound speed c0/u_max    here  density error"))
    for f in sb.c0_ladder:
        cur = abs(f - sb.c0) < 1e-9
        cap = view.book.capacity(rate_key(sb.base.name, sb.dx, f, view.size, view.path_name))
        c0 = f * sb.base.derived.u_max
        acc = view.accuracy.at(sb.dx0, None if abs(f - sb.c0_0) < 1e-9 else c0) if view.accuracy else None
        err = f"{acc.density:.1f} %" if acc else "-"
        rows.append(("button", f"{'>' if cur else ' '} {f:4g}x {c0:5.1f} m/s {_rate(cap)}  {err}", act.Rebuild(c0=f)))
    fast = math.isinf(pc.speed)
    rows.append(("slider", "time factor", 1.0 if fast else pc.speed, 0.1, 1.0,
                 lambda v: act.SetSpeed(round(v, 2))))
    rows.append(("checkbox", "as fast as it can (no 1x cap)", fast,
                 lambda v: act.SetSpeed(math.inf if v else 1.0)))
    live = sb.sim.live_parameters()
    if "brush.radius" in live:
        rows.append(("slider", "brush radius m", sb.live_value("brush.radius"), 0.02, 0.5,
                     lambda v: act.SetLive("brush.radius", v)))
        rows.append(("slider", "brush 1/s", sb.live_value("brush.strength"), 1.0, 100.0,
                     lambda v: act.SetLive("brush.strength", v)))
    if sb.sim.constants.n_bodies:
        rows.append(("slider", "law speed", sb.live_value("body.speed"), 0.0, 3.0,
                     lambda v: act.SetLive("body.speed", v)))
        rows.append(("button", "hand the bodies back to their laws (g)", act.HandBack()))
    if "artificial_viscosity.alpha" in live:
        rows.append(("slider", "viscosity", sb.live_value("artificial_viscosity.alpha"), 0.0, 0.5,
                     lambda v: act.SetLive("artificial_viscosity.alpha", v)))
    if "emitter.mode" in live:  # pouring and draining (a scene with a reserve: tisph.sph.pour)
        rows.append(("checkbox", "pour (e: emitter to the pointer)", sb.live_value("emitter.mode") > 0,
                     lambda v: act.SetLive("emitter.mode", 1.0 if v else 0.0)))
        rows.append(("slider", "pour /s", sb.live_value("emitter.rate"), 0.0, 5000.0,
                     lambda v: act.SetLive("emitter.rate", v)))
    if "drain.mode" in live:
        rows.append(("checkbox", "drain (d: drain to the pointer)", sb.live_value("drain.mode") > 0,
                     lambda v: act.SetLive("drain.mode", 1.0 if v else 0.0)))
        rows.append(("slider", "drain radius m", sb.live_value("drain.radius"), 0.02, 0.5,
                     lambda v: act.SetLive("drain.radius", v)))
    span = sb.rewind.span()
    if span is not None and span[1] > span[0]:
        rows.append(("slider", "timeline s", min(max(sb.sim.t, span[0]), span[1]),
                     span[0], span[1], lambda v: act.Rewind(index=sb.rewind.nearest(v))))
    rec = view.recorder
    rows.append(("button", f"stop recording ({rec.frames} frames) (v)" if rec else
                 f"record {'GIF' if view.record_fmt == 'gif' else 'MP4'} (v)", act.WindowAction("record")))
    rows.append(("checkbox", "record GIF instead of MP4", view.record_fmt == "gif",
                 lambda v: act.WindowAction("gif", float(v))))
    return rows


def draw(gui, layout, view, with_panel: bool = True) -> list:
    """Show the HUD and (with_panel) the panel; the actions of the widgets changed this frame."""
    out = []
    with gui.sub_window("tisph", *layout.fraction(layout.hud)):
        for line in hud_lines(view):
            gui.text(line)
    if not with_panel:
        return out
    with gui.sub_window("panel", *layout.fraction(layout.panel)):
        for row in panel_rows(view):
            kind = row[0]
            if kind == "text":
                gui.text(row[1])
            elif kind == "button":
                if gui.button(row[1]):
                    out.append(row[2])
            elif kind == "checkbox":
                new = gui.checkbox(row[1], row[2])
                if new != row[2]:
                    out.append(row[3](new))
            elif kind == "slider":
                old = float(np.float32(row[2]))  # Dear ImGui's sliders hold float32
                new = gui.slider_float(row[1], old, row[3], row[4])
                if abs(new - old) > 1e-6 * max(1.0, abs(old)):
                    out.append(row[5](new))
    return out
