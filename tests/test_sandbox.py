"""The live window's logic without a window: the input layer's actions on the sandbox (the
brush, dragging the gate, rewinding), the layout rule, the panel's rows, the accuracy
table, the rates and the real-time switch, the pacer and the recorder."""

import math

import numpy as np
import pytest

from tisph.window import input as act
from tisph.window.accuracy import AccuracyTable
from tisph.window.layout import WindowLayout
from tisph.window.pacing import Pacer
from tisph.window.rates import RateBook, realtime_choice
from tisph.window.rewind import RewindBuffer

SIZE = (1280, 720)


@pytest.fixture(scope="module")
def sandbox():
    from tisph.window.sandbox import Sandbox

    sb = Sandbox("gate", dx=0.05, window=SIZE)
    yield sb
    sb.close()


def _layer(sb, size=SIZE):
    lay = WindowLayout.of(sb.scene, *size)
    pic = lay.picture_layout(sb.scene)
    return act.InputLayer(lay, pic, sb.sim.dim, sb.bodies), pic


def _apply(sb, actions):
    for a in actions:
        sb.apply(a)


def _fresh(sb, law_speed=1.0):
    sb.reset()
    sb.paused = False
    sb.apply(act.BrushOff())
    sb.set_live("body.speed", law_speed)


# ------------------------------------------------------------------ dragging the gate
def test_a_drag_of_the_gate_moves_it_to_the_pointer_and_the_water_flows_out(sandbox):
    sb = sandbox
    _fresh(sb, law_speed=0.0)  # the law keeps the gate shut: only the drag opens it
    sb.advance(0.4)
    assert sb.sim.diagnostics()["gate_right"] == 0 and sb.sim.bodies.current(0) == 0.0
    _fresh(sb, law_speed=0.0)
    layer, pic = _layer(sb)
    lo, hi = sb.body_box(0)
    x, y = pic.world_to_pixel([[0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])]])[0]
    assert layer.body_at(x, y) == 0 and layer.body_at(x - 0.2 * pic.k, y) is None
    first = layer.handle(act.Pointer("press", x, y, "left", 0.0))
    assert len(first) == 1 and isinstance(first[0], act.HoldBody) and first[0].body == 0
    _apply(sb, first)
    for k in range(1, 11):  # up by 8 cm over 10 frames
        moved = layer.handle(act.Pointer("move", x, y - k * 0.008 * pic.k, None, 0.02 * k))
        assert isinstance(moved[0], act.HoldBody) and moved[0].target == pytest.approx(0.008 * k, abs=1e-6)
        _apply(sb, moved)
        sb.advance(0.02)
    assert sb.sim.bodies.mode(0) == 1
    assert sb.sim.bodies.current(0) == pytest.approx(0.08, abs=1e-4)  # at the pointer (the cap is c0/10 = 4.5 m/s)
    _apply(sb, layer.handle(act.Pointer("release", x, y - 0.08 * pic.k, "left", 0.25)))
    sb.advance(0.4)
    assert sb.sim.bodies.current(0) == pytest.approx(0.08, abs=1e-4)  # released: it holds there
    d = sb.sim.diagnostics()
    assert d["gate_opening"] == pytest.approx(0.08, abs=1e-4)
    assert d["gate_right"] > 20  # the water under it flowed out
    # dragged past its travel (the law's range, 0 .. 0.1 m): clamped
    _apply(sb, layer.handle(act.Pointer("press", x, y - 0.08 * pic.k, "left", 1.0)))
    _apply(sb, layer.handle(act.Pointer("move", x, y - 0.3 * pic.k, None, 1.1)))
    sb.advance(0.05)
    assert sb.sim.bodies.current(0) == pytest.approx(0.1, abs=1e-4)
    _apply(sb, layer.handle(act.Pointer("release", x, y - 0.3 * pic.k, "left", 1.2)))
    # `g` hands it back to its law (frozen at its start: shut), at the speed cap
    _apply(sb, layer.handle(act.Key("g")))
    sb.advance(0.1)
    assert sb.sim.bodies.mode(0) == 0 and sb.sim.bodies.current(0) == 0.0
    sb.set_live("body.speed", 1.0)


# ------------------------------------------------------------------ the brush
def _by_id(sim):
    st = sim.state()
    f = st["kind"] == 0
    return st["x"][f], st["v"][f]


def test_the_brush_moves_the_fluid_within_its_radius_and_no_other(sandbox):
    sb = sandbox
    _fresh(sb, law_speed=0.0)
    sb.advance(0.05)
    layer, pic = _layer(sb)
    centre, R = np.array([0.5, 0.5]), 0.15
    sb.set_live("brush.radius", R)
    sb.set_live("brush.strength", 50.0)
    start = sb.sim.snapshot_arrays()
    x0, v0 = _by_id(sb.sim)
    dt = float(sb.sim.clock.state.dt_next[None])
    t = sb.sim.t
    sb.sim.advance_to(t + dt)  # one step without the brush
    _, v_plain = _by_id(sb.sim)
    sb.sim.restore(start)
    px, py = pic.world_to_pixel([centre])[0]
    press = layer.handle(act.Pointer("press", px, py, "left", 0.0))
    assert press == [act.BrushAt(act.PUSH, pytest.approx(tuple(centre), abs=1e-9), (0.0, 0.0))]
    # the pointer moves right at 2 m/s of wall time (the sandbox runs at 1x: 2 m/s simulated)
    moves = [layer.handle(act.Pointer("move", px + 2.0 * pic.k * s, py, None, s))[-1] for s in np.arange(1, 11) / 50]
    assert moves[-1].velocity[0] == pytest.approx(2.0, rel=0.05) and abs(moves[-1].velocity[1]) < 1e-9  # smoothed
    _apply(sb, [moves[-1]])
    sb.sim.advance_to(t + dt)  # the same step with the brush
    _, v_brush = _by_id(sb.sim)
    r = np.linalg.norm(x0 - np.array(moves[-1].at), axis=1)
    inside, outside = r < R - 1e-3, r > R + 1e-3
    assert inside.sum() > 10 and outside.sum() > 100
    assert np.array_equal(v_brush[outside], v_plain[outside])  # bit for bit: the brush touched none of them
    assert np.all(v_brush[inside, 0] > v_plain[inside, 0])  # every one inside pushed along the drag
    # held for 0.1 s: the water under the brush takes up its velocity, the water far away does not
    sb.advance(0.1)
    x1, v1 = _by_id(sb.sim)
    near = np.linalg.norm(x0 - np.array(moves[-1].at), axis=1) < 0.5 * R
    far = np.linalg.norm(x0 - np.array(moves[-1].at), axis=1) > 3 * R
    assert v1[near, 0].mean() > 0.5
    assert np.abs(v1[far]).mean() < 0.2 * v1[near, 0].mean()
    _apply(sb, layer.handle(act.Pointer("release", px, py, "left", 0.2)))
    assert sb.sim.get_live("brush.mode") == 0.0
    # the right button pulls towards the pointer
    pull = layer.handle(act.Pointer("press", px, py, "right", 1.0))
    assert pull[0].mode == act.PULL
    _apply(sb, pull)
    assert sb.sim.get_live("brush.mode") == act.PULL
    _apply(sb, layer.handle(act.Pointer("release", px, py, "right", 1.1)))
    sb.set_live("body.speed", 1.0)


def test_e_and_d_put_the_emitter_and_the_drain_under_the_pointer(sandbox):
    layer, pic = _layer(sandbox)
    x, y = pic.world_to_pixel([[0.4, 0.7]])[0]
    layer.handle(act.Pointer("move", x, y, None, 0.0))
    acts = layer.handle(act.Key("e"))
    assert [a.name for a in acts] == ["emitter.x", "emitter.y", "emitter.mode"]
    assert [a.value for a in acts] == pytest.approx([0.4, 0.7, 1.0])
    assert [a.name for a in layer.handle(act.Key("d"))] == ["drain.x", "drain.y", "drain.mode"]


def test_the_emitter_adds_water_under_the_pointer_and_the_drain_removes_what_reaches_it(sandbox):
    sb = sandbox
    _fresh(sb, law_speed=0.0)
    layer, pic = _layer(sb)
    d0 = sb.sim.diagnostics()
    assert d0["fluid_count"] == sb.sim.n_fluid and d0["reserve"] >= sb.sim.n_fluid // 2  # the window's reserve
    x, y = pic.world_to_pixel([[1.5, 0.8]])[0]  # over the dry right basin
    layer.handle(act.Pointer("move", x, y, None, 0.0))
    _apply(sb, layer.handle(act.Key("e")) + [act.SetLive("emitter.rate", 400.0)])
    sb.advance(0.3)
    d1 = sb.sim.diagnostics()
    born = d1["fluid_count"] - d0["fluid_count"]
    assert born > 0 and d1["emitted_mass"] == pytest.approx(born * sb.sim.constants.m, rel=1e-5)
    st = sb.sim.state()
    new = (st["kind"] == 0) & (st["x"][:, 0] > 1.2)  # the right basin had no water
    assert new.sum() == born and np.all(np.abs(st["x"][new, 0] - 1.5) < 0.3)
    # The drain over the same place takes the new water back, and only that
    sb.set_live("emitter.mode", 0.0)
    _apply(sb, layer.handle(act.Key("d")) + [act.SetLive("drain.radius", 0.35)])  # (the gate is at x = 1.0-1.06)
    sb.advance(0.6)
    d2 = sb.sim.diagnostics()
    st = sb.sim.state()
    assert d2["drained_mass"] > 0 and d2["fluid_count"] == d1["fluid_count"] - round(d2["drained_mass"] / sb.sim.constants.m)
    fl = st["kind"] == 0
    assert np.all(np.hypot(st["x"][fl, 0] - 1.5, st["x"][fl, 1] - 0.8) >= 0.35)  # none inside the drain's disc
    assert d2["fluid_count"] >= sb.sim.n_fluid - 5  # the left basin's water stayed (the gate is shut)
    sb.set_live("drain.mode", 0.0)


def test_presses_on_the_panel_are_the_panels(sandbox):
    layer, _ = _layer(sandbox)
    x0, y0, x1, y1 = layer.layout.panel
    assert layer.handle(act.Pointer("press", 0.5 * (x0 + x1), 0.5 * (y0 + y1), "left", 0.0)) == []
    assert layer.handle(act.Pointer("move", 100, 100, None, 0.1)) == []
    assert layer.handle(act.Pointer("release", 100, 100, "left", 0.2)) == []
    assert layer.drag is None


# ------------------------------------------------------------------ rewinding
def _inputs(layer, pic, sb, k):
    """The same inputs at the same frames in both runs: the gate held at frame 6 and let
    go at 14, a pull at (1.5, 0.1) from frame 24 to 28 (after the rewind point)."""
    lo, hi = sb.body_box(0)
    gx, gy = pic.world_to_pixel([[0.5 * (lo[0] + hi[0]), 0.6]])[0]
    bx, by = pic.world_to_pixel([[1.5, 0.1]])[0]
    if k == 6:
        return layer.handle(act.Pointer("press", gx, gy, "left", k / 40)) + \
            layer.handle(act.Pointer("move", gx, gy - 0.03 * pic.k, None, k / 40 + 0.01))
    if k == 14:
        return layer.handle(act.Pointer("release", gx, gy, "left", k / 40))
    if k == 24:
        return layer.handle(act.Pointer("press", bx, by, "right", k / 40))
    if 24 < k < 29:
        return layer.handle(act.Pointer("move", bx, by - 2 * (k - 24), None, k / 40))
    if k == 29:
        return layer.handle(act.Pointer("release", bx, by, "right", k / 40))
    return []


def test_rewinding_and_resuming_reproduces_the_original_states_bit_for_bit(sandbox):
    sb = sandbox
    _fresh(sb)
    layer, pic = _layer(sb)
    for k in range(1, 41):  # 1 s of simulated time in frames of 1/40 s
        _apply(sb, _inputs(layer, pic, sb, k))
        sb.advance_to(k / 40)
    assert sb.rewind.times()[-1] == pytest.approx(1.0) and len(sb.rewind) == 11
    original = {round(t, 9): snap for t, snap in zip(sb.rewind.times(), [s for _, s in sb.rewind._marks])}
    assert original[0.5]["bodies.hold.mode"][0] == 1  # the hold is in the state
    t = sb.rewind_to(sb.rewind.nearest(0.5))
    assert t == 0.5 and sb.t == 0.5 and sb.paused
    assert sb.sim.bodies.mode(0) == 1
    sb.paused = False
    for k in range(21, 41):
        _apply(sb, _inputs(layer, pic, sb, k))
        sb.advance_to(k / 40)
    again = {round(t, 9): snap for t, snap in zip(sb.rewind.times(), [s for _, s in sb.rewind._marks])}
    assert sorted(again) == sorted(original)
    for t in (0.6, 0.7, 0.8, 0.9, 1.0):
        a, b = original[t], again[t]
        assert sorted(a) == sorted(b)
        for name in a:
            assert np.array_equal(np.asarray(a[name]), np.asarray(b[name])), (t, name)


def test_scrubbing_keeps_the_future_until_the_run_resumes(sandbox):
    sb = sandbox
    _fresh(sb)
    for k in range(1, 13):
        sb.advance_to(k / 40)
    assert sb.rewind.times()[-1] == pytest.approx(0.3)
    sb.apply(act.Rewind(-1))  # Left: the mark before now
    assert sb.t == pytest.approx(0.2)
    sb.apply(act.Rewind(-1))
    assert sb.t == pytest.approx(0.1) and len(sb.rewind) == 4  # the later marks stay while scrubbing
    sb.apply(act.Rewind(+1))
    assert sb.t == pytest.approx(0.2)
    sb.paused = False
    sb.advance(0.01)
    assert sb.rewind.times()[-1] == pytest.approx(0.2)  # resumed: the old future is gone


def test_the_rewind_marks_are_landed_on_exactly():
    rb = RewindBuffer(0.1, 1.0)
    assert rb.next_mark(0.0) == 0.1 and rb.next_mark(0.19999999999999998) == 0.2
    assert rb.next_mark(0.2) == pytest.approx(0.3) and rb.next_mark(0.25) == pytest.approx(0.3)
    for k in range(30):
        rb.add(k * 0.1, {"k": k})
    assert len(rb) == 11 and rb.times()[0] == pytest.approx(1.9)  # the newest 1 s
    with pytest.raises(ValueError):
        rb.add(0.15, {})


# ------------------------------------------------------------------ a rebuild
def test_a_rebuild_keeps_the_live_parameters_and_going_back_reuses_the_build(sandbox):
    sb = sandbox
    _fresh(sb)
    sb.set_live("artificial_viscosity.alpha", 0.05)
    sb.set_live("brush.radius", 0.2)
    first = sb.sim
    assert sb.rebuild(dx=0.04)
    assert sb.sim.n_fluid == 625 and sb.t == 0.0
    assert sb.sim.get_live("artificial_viscosity.alpha") == pytest.approx(0.05)
    assert sb.sim.get_live("brush.radius") == pytest.approx(0.2)
    assert sb.rebuild(dx=0.05)
    assert sb.sim is first and sb.build_s < 5.0  # kept built: no compile
    assert not sb.rebuild(dx=1e-4)  # far too fine for this machine: refused, the current one stays
    assert sb.sim is first and "cannot rebuild" in sb.message
    sb.set_live("artificial_viscosity.alpha", 0.02)
    sb.set_live("brush.radius", 0.1)


def test_the_ladder_offers_the_gates_resolutions(sandbox):
    assert [round(100 * d, 6) for d in sandbox.ladder] == [5, 4, 3, 2, 1.5, 1]
    assert sandbox.c0_ladder == [5.0, 7.0, 10.0, 14.0, 20.0]


# ------------------------------------------------------------------ layout and panel
@pytest.mark.parametrize("size", [(1280, 720), (1920, 1080)])
def test_the_hud_panel_and_plots_cover_neither_the_tank_nor_the_gate(size):
    from tisph.render.layout import _scene_boxes
    from tisph.scene.format import builtin_scenes, load_scene

    for name, _ in builtin_scenes():
        scene = load_scene(name)
        lay = WindowLayout.of(scene, *size)
        assert lay.covering() == [], (name, size)
        pic = lay.picture_layout(scene)
        for lo, hi in _scene_boxes(scene):  # every box (the gate over its travel too) inside the tank box
            if scene.dim == 2:
                (a, b), (c, d) = pic.world_to_pixel([lo, hi])
                t = lay.tank
                assert t[0] <= a + 1e-6 and c <= t[2] + 1e-6 and t[1] <= d + 1e-6 and b <= t[3] + 1e-6
        ui = lay.ui_rects()
        assert ui["hud"][2] == size[0] and ui["panel"][3] == size[1] and ui["plots"][3] == size[1]


def test_the_input_layer_maps_pixels_back_to_the_world(sandbox):
    layer, pic = _layer(sandbox)
    pts = np.array([[0.1, 0.2], [1.3, 0.9], [2.4, 0.05]])
    px = pic.world_to_pixel(pts)
    back = np.array([layer.world(x, y) for x, y in px])
    assert np.allclose(back, pts, atol=1e-9)


class _View:
    """What panel.hud_lines / panel_rows read from the viewer."""

    def __init__(self, sb):
        self.sandbox, self.pacer, self.book = sb, Pacer(), RateBook(None)
        self.accuracy = AccuracyTable.of("gate")
        self.diag = sb.sim.diagnostics()
        self.size, self.path_name, self.draw_label = SIZE, "canvas", "canvas"
        self.realtime, self.recorder, self.record_fmt = False, None, "mp4"

    def status_message(self):
        return ""

    def bodies_now(self):
        return self.sandbox.bodies()

    def accuracy_header(self):
        return "dx fluid here error"


def test_the_panel_offers_resolutions_sound_speeds_pouring_and_draining(sandbox):
    from tisph.window import panel

    view = _View(sandbox)
    rows = panel.panel_rows(view)
    rebuilds = [r[2] for r in rows if r[0] == "button" and isinstance(r[2], act.Rebuild)]
    assert [round(100 * a.dx, 6) for a in rebuilds if a.dx] == [5, 4, 3, 2, 1.5, 1]
    assert [a.c0 for a in rebuilds if a.c0] == [5.0, 7.0, 10.0, 14.0, 20.0]
    current = [r[1] for r in rows if r[0] == "button" and r[1].startswith(">")]
    assert len(current) == 2 and "5 cm" in current[0] and "?" in current[0]  # not measured here yet
    labels = [r[1] for r in rows]
    assert "brush radius m" in labels and "time factor" in labels
    assert any(ln.startswith("t = ") and ("slow motion" in ln or "real time" in ln) for ln in panel.hud_lines(view))
    pour = next(r for r in rows if r[0] == "checkbox" and r[1].startswith("pour"))
    assert pour[3](True) == act.SetLive("emitter.mode", 1.0)
    assert any(r[1].startswith("drain") for r in rows)
    d = sandbox.sim.diagnostics()
    view.diag = d
    assert any(f"{d['fluid_count']} fluid (reserve {d['reserve']})" in ln for ln in panel.hud_lines(view))


# ------------------------------------------------------------------ accuracy, rates, pacing
def test_the_accuracy_table_gives_errors_against_the_finest_row(tmp_path):
    path = tmp_path / "gate.accuracy.csv"
    path.write_text("scene,variant,physics.c0,dx,status,moved_fraction,level_left,level_right,max_density_error\n"
                    "gate,base,,0.02,finished,0.36,0.60,0.22,0.012\n"
                    "gate,c0,22.37,0.02,finished,0.35,0.61,0.22,0.045\n"
                    "gate,dx,,0.05,finished,0.30,0.65,0.20,0.010\n"
                    "gate,dx,,0.01,finished,0.40,0.58,0.23,0.011\n"
                    "gate,dx,,0.03,unstable,0.1,0.1,0.1,0.5\n")
    t = AccuracyTable.of("gate", folder=tmp_path)
    assert t.reference_dx() == 0.01
    a = t.at(0.05)
    assert a.errors["share"][1] == pytest.approx(25.0) and a.errors["levels"][1] == pytest.approx(70.0)
    assert a.short() == "25.0% / 70mm" and t.at(0.01).short() == "reference"
    assert t.at(0.02, 22.37).density == pytest.approx(4.5) and t.at(0.03) is None  # unstable rows are not errors
    assert AccuracyTable.of("hydrostatic", folder=tmp_path) is None


def test_the_shipped_gate_table_covers_the_panels_resolutions_and_sound_speeds():
    t = AccuracyTable.of("gate")
    assert t is not None, "assets/scenes/gate.accuracy.csv is missing (docs/usage.md: how to regenerate it)"
    for dx in (0.05, 0.04, 0.03, 0.02, 0.015):
        assert t.at(dx) is not None, dx
    assert len(t.c0_values()) >= 3


def test_the_real_time_switch_picks_the_finest_resolution_measured_at_1x():
    ladder = [0.05, 0.04, 0.03, 0.02]
    caps = {0.05: 2.0, 0.04: 1.2, 0.03: 0.6}
    assert realtime_choice(ladder, 0.05, caps.get) == 0.04  # holds: try finer
    assert realtime_choice(ladder, 0.04, caps.get) == 0.04  # finer measured below 1x: stay
    assert realtime_choice(ladder, 0.03, caps.get) == 0.04  # below 1x: coarser
    assert realtime_choice(ladder, 0.02, lambda d: None) == 0.02  # nothing measured: stay
    caps = {0.05: 3.0, 0.04: 2.0, 0.03: 1.5}
    assert realtime_choice(ladder, 0.03, caps.get) == 0.02  # an unmeasured finer one is tried


def test_the_rate_book_keeps_measurements_across_sessions(tmp_path):
    book = RateBook(tmp_path / "rates.json")
    book.record("gate|dx=0.05", 1.3, 33.0, seconds=5.0)
    book.record("gate|dx=0.04", 0.7, 31.0, seconds=0.5)  # too short to count
    book.save()
    again = RateBook(tmp_path / "rates.json")
    assert again.capacity("gate|dx=0.05") == 1.3 and again.capacity("gate|dx=0.04") is None


def test_the_pacer_asks_for_real_time_within_the_frame_budget():
    p = Pacer(speed=1.0, fps_target=32.0)
    assert p.plan(0.0, 1e-4, False) == pytest.approx(4e-4)  # a few steps first, to measure them
    p.stepped(0.01, 0.01)  # 1 simulated s per stepping s
    p.framed(0.02, 0.01, 0.01, 0.02)  # 10 ms of drawing a frame
    want = p.plan(0.01, 1e-4, False)  # 10 ms of wall time at 1x: 10 ms
    assert want == pytest.approx(0.01)
    budget = 1 / 32 - 0.01
    assert p.plan(0.11, 1e-4, False) == pytest.approx(budget)  # 100 ms asked, the budget allows less
    assert p.capacity() == pytest.approx(budget / (budget + 0.01))
    p.speed = 0.2
    assert p.plan(0.12, 1e-4, False) == pytest.approx(0.2 * 0.01)
    assert p.plan(0.13, 1e-4, True) == 0.0
    p.speed = math.inf
    assert p.plan(0.14, 1e-4, False) == pytest.approx(budget)
    p.framed(0.1, 0.0, 0.0, 0.2)  # drawing slower than the frame budget: stepping still gets a share
    assert p.budget() > 0.2 * p.draw_s


def test_a_recording_takes_frames_on_the_wall_clock_and_reads_back(tmp_path):
    import imageio.v2 as iio

    from tisph.window.recorder import Recorder

    from tisph.window.recorder import RECORD_FPS_GIF

    rec = Recorder(tmp_path / "w.gif", (320, 180))
    img = np.zeros((160, 90, 3), np.uint8)  # GGUI's layout: a column per row, each from the bottom
    img[:, :10] = 255  # the bottom rows white
    grabs = []

    def grab(step):
        grabs.append(step)
        img[:, 10:, 0] = len(grabs) * 20
        return img

    n = 12  # window frames over 1 s; the recording takes one every 1 / RECORD_FPS_GIF s, t = 0 .. 1 s
    for k in range(n):
        rec.frame(k / (n - 1), grab)
    assert rec.frames == int(RECORD_FPS_GIF) + 1 and len(grabs) <= n and set(grabs) == {2}
    path = rec.close()
    with iio.get_reader(path) as r:
        frames = [np.asarray(f) for f in r]
    assert len(frames) == rec.frames and frames[0].shape[:2] == (90, 160)  # upright: 160 wide, 90 high
    assert frames[0][-1].min() > 240 and frames[0][0, :, 1].max() < 15  # the white rows at the bottom
