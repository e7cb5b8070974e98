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


@pytest.fixture
def xvfb():
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb): the live window is not tested")
    from tisph import render

    ok, why = render.ggui_available()
    if not ok:
        pytest.skip(f"GGUI needs a Vulkan driver (apt-get install libvulkan1 mesa-vulkan-drivers): {why}")
    num = next(n for n in range(90, 200) if not os.path.exists(f"/tmp/.X11-unix/X{n}") and not os.path.exists(f"/tmp/.X{n}-lock"))
    proc = subprocess.Popen([exe, f":{num}", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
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


def test_live_window_under_xvfb_runs_and_keeps_imgui_ini_out(tmp_path, xvfb):
    res = _run(["-m", "tisph", "view", str(SCENES / "gate_coarse.toml"), "--size", "640x360", "--max-frames", "3"],
               _env(DISPLAY=xvfb, PYTHONPATH=str(ROOT)), tmp_path)
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "imgui.ini").exists()
