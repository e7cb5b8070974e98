"""`tisph view` and the demos: clean exits without a display, the window under Xvfb."""

import os
import shutil
import subprocess
import sys
import time

import imageio.v2 as iio
import numpy as np
import pytest

from conftest import ROOT, SCENES


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(extra)
    return env


def _run(args, env, cwd, timeout=180):
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("display", [None, ":4321"])
def test_view_without_display_says_so_and_exits_2(tmp_path, display):
    env = _env(PYTHONPATH=str(ROOT), **({"DISPLAY": display} if display else {}))
    res = _run(["-m", "tisph", "view", "gate"], env, tmp_path)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if not ln.startswith("[Taichi]")]
    assert len(lines) == 1 and lines[0].startswith("tisph: error: no display")
    assert "tisph run SCENE --video" in lines[0] and "Traceback" not in res.stderr
    assert list(tmp_path.iterdir()) == []


def test_live_sandbox_demo_without_display(tmp_path):
    res = _run([str(ROOT / "demos" / "live_sandbox.py"), "--max-steps", "5"], _env(), tmp_path)
    assert res.returncode == 2 and "no display" in res.stderr and "Traceback" not in res.stderr


def test_export_video_demo(tmp_path):
    out = tmp_path / "demo.mp4"
    res = _run([str(ROOT / "demos" / "export_video.py"), "--scene", str(SCENES / "gate_coarse.toml"),
                "--out", str(out), "--max-steps", "30", "--size", "320x192"], _env(), tmp_path)
    assert res.returncode == 0, res.stderr
    with iio.get_reader(out) as r:
        frames = [np.asarray(f) for f in r]
    assert len(frames) >= 1 and frames[0].shape == (192, 320, 3)


def _x_server(numbers, screen, tools=("Xvfb",)):
    """An Xvfb display (skips without Xvfb, the other `tools`, or a Vulkan driver for GGUI)."""
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"{' and '.join(missing)} needed (apt-get install {' '.join(t.lower() for t in missing)}):"
                    " the live window is not tested")
    from tisph import render

    ok, why = render.ggui_available()
    if not ok:
        pytest.skip(f"GGUI needs a Vulkan driver (apt-get install libvulkan1 mesa-vulkan-drivers): {why}")
    num = next(n for n in numbers if not os.path.exists(f"/tmp/.X11-unix/X{n}") and not os.path.exists(f"/tmp/.X{n}-lock"))
    proc = subprocess.Popen([shutil.which("Xvfb"), f":{num}", "-screen", "0", screen, "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(100):
        if os.path.exists(f"/tmp/.X11-unix/X{num}"):
            break
        time.sleep(0.05)
    else:
        proc.terminate()
        pytest.skip("Xvfb did not start")
    yield f":{num}"
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture
def xvfb():
    yield from _x_server(range(90, 200), "1280x800x24")


def test_live_window_under_xvfb_runs_and_keeps_imgui_ini_out(tmp_path, xvfb):
    res = _run(["-m", "tisph", "view", str(SCENES / "gate_coarse.toml"), "--size", "640x360", "--max-frames", "3"],
               _env(DISPLAY=xvfb, PYTHONPATH=str(ROOT)), tmp_path)
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "imgui.ini").exists()


# ------------------------------------------------------------------ closing the window (issue 14)
def _x11():
    import ctypes
    import ctypes.util

    lib = ctypes.util.find_library("X11")
    if lib is None:
        pytest.skip("libX11 not found: cannot send the window manager's close request")
    x = ctypes.CDLL(lib)
    P, U, I = ctypes.c_void_p, ctypes.c_ulong, ctypes.c_int
    x.XOpenDisplay.restype, x.XOpenDisplay.argtypes = P, [ctypes.c_char_p]
    x.XDefaultRootWindow.restype, x.XDefaultRootWindow.argtypes = U, [P]
    x.XQueryTree.argtypes = [P, U, ctypes.POINTER(U), ctypes.POINTER(U), ctypes.POINTER(ctypes.POINTER(U)),
                             ctypes.POINTER(ctypes.c_uint)]
    x.XFetchName.argtypes = [P, U, ctypes.POINTER(ctypes.c_char_p)]
    x.XInternAtom.restype, x.XInternAtom.argtypes = U, [P, ctypes.c_char_p, I]
    x.XSendEvent.argtypes = [P, U, I, ctypes.c_long, P]
    x.XFlush.argtypes = x.XCloseDisplay.argtypes = [P]
    x.XFree.argtypes = [P]
    return x


def _find_window(x, dpy, title: bytes):
    import ctypes

    todo = [x.XDefaultRootWindow(dpy)]
    while todo:
        w = todo.pop()
        name = ctypes.c_char_p()
        if x.XFetchName(dpy, w, ctypes.byref(name)) and name.value is not None:
            found = name.value == title
            x.XFree(name)
            if found:
                return w
        root, parent = ctypes.c_ulong(), ctypes.c_ulong()
        kids, n = ctypes.POINTER(ctypes.c_ulong)(), ctypes.c_uint()
        if x.XQueryTree(dpy, w, ctypes.byref(root), ctypes.byref(parent), ctypes.byref(kids), ctypes.byref(n)):
            todo += [kids[i] for i in range(n.value)]
            if n.value:
                x.XFree(kids)
    return None


def _wait_window(display, title, proc, timeout=300):
    x = _x11()
    dpy = x.XOpenDisplay(display.encode())
    assert dpy, f"cannot open {display}"
    t0 = time.time()
    try:
        while time.time() - t0 < timeout:
            assert proc.poll() is None, proc.communicate()
            w = _find_window(x, dpy, title.encode())
            if w:
                return x, dpy, w
            time.sleep(0.2)
    except BaseException:
        x.XCloseDisplay(dpy)
        raise
    x.XCloseDisplay(dpy)
    pytest.fail("the window did not open")


def _send_close(x, dpy, w):
    """What a window manager sends when the window's close button is clicked
    (ICCCM: a WM_PROTOCOLS client message carrying WM_DELETE_WINDOW)."""
    import ctypes

    class ClientMessage(ctypes.Structure):
        _fields_ = [("type", ctypes.c_int), ("serial", ctypes.c_ulong), ("send_event", ctypes.c_int),
                    ("display", ctypes.c_void_p), ("window", ctypes.c_ulong), ("message_type", ctypes.c_ulong),
                    ("format", ctypes.c_int), ("l", ctypes.c_long * 5)]

    class XEvent(ctypes.Union):
        _fields_ = [("xclient", ClientMessage), ("pad", ctypes.c_long * 24)]

    ev = XEvent()
    ev.xclient.type = 33  # ClientMessage
    ev.xclient.window = w
    ev.xclient.message_type = x.XInternAtom(dpy, b"WM_PROTOCOLS", 0)
    ev.xclient.format = 32
    ev.xclient.l[0] = x.XInternAtom(dpy, b"WM_DELETE_WINDOW", 0)
    x.XSendEvent(dpy, w, 0, 0, ctypes.byref(ev))
    x.XFlush(dpy)


def _view(display, tmp_path, *extra):
    return subprocess.Popen([sys.executable, "-m", "tisph", "view", str(SCENES / "gate_coarse.toml"), "--size", "320x192",
                             *extra], cwd=tmp_path, env=_env(DISPLAY=display, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("how", ["close button", "SIGINT", "SIGTERM"])
def test_live_window_closed_or_interrupted_exits_0(tmp_path, xvfb, how):
    import signal

    proc = _view(xvfb, tmp_path)
    try:
        x, dpy, w = _wait_window(xvfb, "tisph: gate_coarse", proc)
        time.sleep(1.0)  # a few frames drawn
        if how == "close button":
            _send_close(x, dpy, w)
        else:
            proc.send_signal(getattr(signal, how))
        x.XCloseDisplay(dpy)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "error" not in err.lower()


def test_scene_errors_with_a_display_are_one_line(tmp_path, xvfb):
    env = _env(DISPLAY=xvfb, PYTHONPATH=str(ROOT))
    for extra, want in ((["--set", "physics.h_factr=1.3"], "physics.h_factr: unknown key"),
                        (["--set", "dx=0.0001", "--max-memory", "4"], "particles need about")):
        res = _run(["-m", "tisph", "view", "gate", *extra], env, tmp_path)
        lines = [ln for ln in res.stderr.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
        assert res.returncode == 2 and len(lines) == 1 and lines[0].startswith("tisph: error: "), res.stderr
        assert want in lines[0]
    # An error raised while the window is open: the window is closed, the same one line printed.
    code = ("import sys; from tisph import cli; from tisph.sph import simulation; from tisph.errors import SceneError\n"
            "def boom(self): raise SceneError('lab.toml', ['physics.c0: too small for this flow'])\n"
            "simulation.Simulation.warmup = boom\n"
            f"sys.exit(cli.main(['view', {str(SCENES / 'gate_coarse.toml')!r}, '--size', '320x192']))")
    res = _run(["-c", code], env, tmp_path)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and not ln.startswith("[")]
    assert res.returncode == 2 and lines == ["tisph: error: lab.toml: physics.c0: too small for this flow"], res.stderr


# ------------------------------------------------------------------ the sandbox in a real window
@pytest.fixture
def big_xvfb():
    """An X server large enough for a 1920x1080 window, and xdotool to drive it."""
    yield from _x_server(range(200, 300), "2048x1280x24", tools=("Xvfb", "xdotool"))


def _xdo(display, *args):
    subprocess.run(["xdotool", *map(str, args)], env=_env(DISPLAY=display), check=True, timeout=30)


def _start_view(display, cwd, size, *extra):
    proc = subprocess.Popen([sys.executable, "-m", "tisph", "view", str(SCENES / "gate_window.toml"), "--size", size,
                             "--state-out", "state.json", *extra], cwd=cwd, env=_env(DISPLAY=display, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = [], []
    import threading

    def read(stream, lines):
        for line in stream:
            lines.append(line)

    for stream, lines in ((proc.stdout, out), (proc.stderr, err)):
        threading.Thread(target=read, args=(stream, lines), daemon=True).start()
    t0 = time.time()
    while not any("ready" in ln for ln in out):
        assert proc.poll() is None, "".join(err)
        assert time.time() - t0 < 400, "the window did not get ready:\n" + "".join(out + err)
        time.sleep(0.3)
    wid = subprocess.run(["xdotool", "search", "--name", "tisph: gate_window"], env=_env(DISPLAY=display),
                         capture_output=True, text=True, timeout=30).stdout.split()[0]
    time.sleep(1.0)
    return proc, out, err, wid


def _window_geometry(size):
    """Where the gate, the water and the UI are in the window (the window's own layout code)."""
    from tisph.scene.format import load_scene
    from tisph.window.layout import WindowLayout
    from tisph.window.sandbox import c0_factor, variant

    base = load_scene(str(SCENES / "gate_window.toml"))
    scene = variant(str(SCENES / "gate_window.toml"), [], base, base.dx, c0_factor(base))
    lay = WindowLayout.of(scene, *size)
    return scene, lay, lay.picture_layout(scene)


def _box_pixels(pic, lo, hi):
    (a, b), (c, d) = pic.world_to_pixel([lo[:2], hi[:2]])
    return int(np.ceil(min(a, c))), int(np.ceil(min(b, d))), int(np.floor(max(a, c))), int(np.floor(max(b, d)))


def _check_layout_on_screen(png, scene, lay, pic):
    """The screenshot's walls and gate are the picture's colours (nothing covers them) and
    the HUD and panel are drawn in their rectangles (Dear ImGui's dark windows)."""
    from tisph.render.layout import BODY, WALL
    from tisph.scene.geometry import Solids

    img = np.asarray(iio.imread(png))[:, :, :3].astype(int)
    assert img.shape[:2] == (lay.H, lay.W)
    wall = (np.array(WALL) * 255 + 0.5).astype(int)
    boxes = list(Solids.of(scene).fixed_boxes)
    for lo, hi in boxes:  # the tank's walls, the right one (where the jet runs up) too
        x0, y0, x1, y1 = _box_pixels(pic, lo, hi)
        patch = img[y0 + 1:y1 - 1, x0 + 1:x1 - 1]
        share = np.mean(np.all(np.abs(patch - wall) <= 3, axis=-1))
        assert share > 0.9, (lo, hi, share)
    body = (np.array(BODY) * 255 + 0.5).astype(int)
    g = scene.bodies[0]
    x0, y0, x1, y1 = _box_pixels(pic, g.min, g.max)
    top = img[y0 + 1:y0 + (y1 - y0) // 3, x0 + 1:x1 - 1]  # the gate's top third (it may have been lifted)
    assert np.mean(np.all(np.abs(top - body) <= 3, axis=-1)) > 0.9
    for name in ("hud", "panel"):
        x0, y0, x1, y1 = lay.ui_rects()[name]
        assert img[y0 + 25:y1 - 5, x0 + 5:x1 - 5].mean() < 90, name  # Dear ImGui's dark window is there


def test_the_window_driven_by_the_mouse_brush_gate_recording_and_layout(tmp_path, big_xvfb):
    """A scripted session in a real window: a left drag through the still water (the brush
    pushes it), a drag of the gate upwards (it rises and holds), `e` over the dry basin (the
    emitter pours there), `v` twice (a recording),
    `s` (a screenshot: the layout rule on screen), `q`."""
    size = (1280, 720)
    scene, lay, pic = _window_geometry(size)
    proc, out, err, wid = _start_view(big_xvfb, tmp_path, "1280x720")
    try:
        wx, wy = pic.world_to_pixel([[0.3, 0.4]])[0]
        g = scene.bodies[0]
        gx, gy = pic.world_to_pixel([[0.5 * (g.min[0] + g.max[0]), 0.6]])[0]
        _xdo(big_xvfb, "mousemove", "--window", wid, int(wx), int(wy))
        time.sleep(0.3)
        _xdo(big_xvfb, "mousedown", 1)
        for k in range(1, 16):
            _xdo(big_xvfb, "mousemove", "--window", wid, int(wx + 0.03 * pic.k * k), int(wy))
            time.sleep(0.07)
        _xdo(big_xvfb, "mouseup", 1)
        time.sleep(1.0)
        _xdo(big_xvfb, "mousemove", "--window", wid, int(gx), int(gy))
        time.sleep(0.3)
        _xdo(big_xvfb, "mousedown", 1)
        for k in range(1, 9):  # up by 8 cm
            _xdo(big_xvfb, "mousemove", "--window", wid, int(gx), int(gy - 0.01 * pic.k * k))
            time.sleep(0.1)
        time.sleep(1.5)
        _xdo(big_xvfb, "mouseup", 1)
        ex, ey = pic.world_to_pixel([[1.8, 0.8]])[0]  # over the dry right basin: `e` pours there
        _xdo(big_xvfb, "mousemove", "--window", wid, int(ex), int(ey))
        time.sleep(0.3)
        _xdo(big_xvfb, "key", "e")
        time.sleep(2.0)
        _xdo(big_xvfb, "key", "v")
        time.sleep(2.0)
        _xdo(big_xvfb, "key", "v")
        time.sleep(0.5)
        _xdo(big_xvfb, "key", "s")
        time.sleep(1.0)
        _xdo(big_xvfb, "key", "q")
        proc.wait(timeout=120)
        time.sleep(0.5)  # the readers take the last lines
        out = "".join(out)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(err)
    assert "Traceback" not in "".join(err)
    import json

    state = json.loads((tmp_path / "state.json").read_text())
    gate = state["bodies"][0]
    assert gate["mode"] == 1 and gate["at"] > 0.03, state  # raised by the drag (its law keeps it shut), held
    assert state["max_speed_seen"] > 0.5, state  # the brush moved the still water
    assert state["fluid_count"] > 400 and state["emitted_mass"] > 0, state  # `e` poured water
    summary = [ln for ln in out.splitlines() if ln.startswith("tisph: view gate_window:") and "frames in" in ln]
    assert len(summary) == 1 and "frames/s" in summary[0] and "simulated s per wall s" in summary[0]
    assert "dx 0.05 m" in summary[0] and "400 fluid particles" in summary[0]
    (rec,) = state["recordings"]
    assert f"tisph: recorded {rec['path']}: {rec['frames']} frames" in out
    with iio.get_reader(rec["path"]) as r:
        frames = [np.asarray(f) for f in r]
    assert len(frames) == rec["frames"] >= 2 and frames[0].shape == (720, 1280, 3)
    (shot,) = state["screenshots"]
    _check_layout_on_screen(shot, scene, lay, pic)


def test_the_layout_on_screen_at_1920x1080(tmp_path, big_xvfb):
    size = (1920, 1080)
    scene, lay, pic = _window_geometry(size)
    assert lay.covering() == []
    proc, out, err, wid = _start_view(big_xvfb, tmp_path, "1920x1080")
    try:
        _xdo(big_xvfb, "mousemove", "--window", wid, 10, 10)
        _xdo(big_xvfb, "key", "s")
        time.sleep(1.0)
        _xdo(big_xvfb, "key", "q")
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(err)
    import json

    (shot,) = json.loads((tmp_path / "state.json").read_text())["screenshots"]
    _check_layout_on_screen(shot, scene, lay, pic)


def test_bad_view_options_are_one_line_errors(tmp_path):
    env = _env(PYTHONPATH=str(ROOT))
    for extra, want in ((["--record", "x.avi"], "--record x.avi: unknown format"),
                        (["--draw", "image", "--dx", "0.0001", "--max-memory", "1"], "particles need about"),
                        (["--size", "100x7"], "--size 100x7")):
        res = _run(["-m", "tisph", "view", "gate", *extra], env, tmp_path)
        lines = [ln for ln in res.stderr.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
        assert res.returncode == 2 and len(lines) == 1 and lines[0].startswith("tisph: error: "), res.stderr
        assert want in lines[0], lines
    res = _run(["-m", "tisph", "view", "gate", "--speed", "3"], env, tmp_path)
    assert res.returncode == 2 and "--speed" in res.stderr and "Traceback" not in res.stderr
    assert list(tmp_path.iterdir()) == []
