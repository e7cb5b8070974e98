"""The GGUI renderer: draws the picture through GGUI's offscreen window
(`show_window=False`) or on the canvas of the live window: canvas circles with per-vertex
colours, triangles for the solids and the overlay, a GGUI scene with an orthographic
camera in 3D. Needs a Vulkan driver (lavapipe works on CPUs); `ggui_available()` tells
whether GGUI can start here (GGUI raises "Vulkan must be available for GGUI" without one).
"""

import math
import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import taichi as ti

from . import font
from ..sph import compat, runtime
from .kernel import DeviceView
from .layout import (BACKGROUND, BODY, DEFAULT_SIZE, INK, MAX_RECTS, MAX_TEXT, N_COLOURS, WALL, Layout, _box_edges,
                     load_colormap)


def _cache_dir() -> Path:
    base = os.environ.get("TISPH_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "tisph")
    d = Path(base) / "ggui"
    d.mkdir(parents=True, exist_ok=True)
    return d


@contextmanager
def ggui_cwd():
    """Run GGUI calls in tisph's cache folder: Dear ImGui writes `imgui.ini` into the
    current directory, and it must not land in users' folders."""
    old = os.getcwd()
    os.chdir(_cache_dir())
    try:
        yield
    finally:
        os.chdir(old)


_ggui_state: dict = {}
_open_windows: dict = {}  # id -> offscreen GGUI windows not yet destroyed


def _track_window(window) -> None:
    """Destroy a window left open at exit inside the cache folder: Dear ImGui writes its
    imgui.ini when the window goes, into whatever the current directory is then."""
    if not _open_windows:
        import atexit

        atexit.register(_destroy_open_windows)
    _open_windows[id(window)] = window


def _destroy_window(window) -> None:
    if _open_windows.pop(id(window), None) is not None:
        with ggui_cwd():
            window.destroy()


def _destroy_open_windows() -> None:
    for w in list(_open_windows.values()):
        _destroy_window(w)


def ggui_available() -> tuple[bool, str]:
    """(True, '') when a GGUI offscreen window can be created here, else (False, why).
    Probed once per process by creating a tiny offscreen window."""
    if "ok" in _ggui_state:
        return _ggui_state["ok"], _ggui_state["why"]
    runtime.ensure()
    ok, why = False, ""
    try:
        if not compat.ggui_in_build():
            why = "this taichi build has no GGUI"
        else:
            with ggui_cwd():
                w = ti.ui.Window("tisph probe", (16, 16), show_window=False)
            _track_window(w)
            _destroy_window(w)
            ok = True
    except Exception as e:  # GGUI raises RuntimeError("Vulkan must be available for GGUI")
        why = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
    _ggui_state.update(ok=ok, why=why)
    return ok, why


@ti.data_oriented
class GGUIRenderer(DeviceView):
    """Draws the Layout's picture through GGUI: in an offscreen window of its own, or on
    the canvas of a given window (the live viewer; `layout` places the picture in it).
    GGUI's canvas has y up, 0..1."""

    def __init__(self, sim, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1], field: str = "speed",
                 window=None, layout: Layout | None = None):
        runtime.ensure()
        self._init_view(sim, layout or Layout(sim.scene, width, height))
        self.set_field(field)
        nbox = len(self.fixed_boxes) + self.n_bodies
        fb = ti.FieldsBuilder()
        self._alloc_common(fb)
        self.centres = ti.Vector.field(self.dim if self.dim == 3 else 2, ti.f32)
        self.colours = ti.Vector.field(3, ti.f32)
        fb.dense(ti.i, max(1, self.nf)).place(self.centres, self.colours)
        self.solid_v = ti.Vector.field(2, ti.f32)
        self.solid_c = ti.Vector.field(3, ti.f32)
        fb.dense(ti.i, 6 * max(1, nbox)).place(self.solid_v, self.solid_c)
        self.n_over = 6 * (MAX_RECTS + MAX_TEXT * font.WIDTH * font.HEIGHT + 4 * 64)
        self.over_v = ti.Vector.field(2, ti.f32)
        self.over_c = ti.Vector.field(3, ti.f32)
        fb.dense(ti.i, self.n_over).place(self.over_v, self.over_c)
        if self.dim == 3:
            edges = []
            for lo, hi in self.fixed_boxes:
                edges += _box_edges(lo, hi)
            self.n_edges = len(edges)
            self.lines = ti.Vector.field(3, ti.f32)
            fb.dense(ti.i, max(2, 2 * self.n_edges)).place(self.lines)
        self._tree = fb.finalize()
        self._fill_common()
        if self.dim == 3 and self.n_edges:
            self.lines.from_numpy(np.array(edges, dtype=np.float32).reshape(-1, 3))
        self._own_window = window is None
        with ggui_cwd():
            self.window = window or ti.ui.Window("tisph", (self.W, self.H), show_window=False)
        if self._own_window:
            _track_window(self.window)
        with ggui_cwd():
            self.canvas = self.window.get_canvas()
            if self.dim == 3:
                self.scene3d = self.window.get_scene()
                self.camera = ti.ui.Camera()
                self._set_camera()

    def close(self):
        if getattr(self, "_own_window", False) and getattr(self, "window", None) is not None:
            _destroy_window(self.window)
            self.window = None
        if getattr(self, "_tree", None) is not None:
            self._tree.destroy()
            self._tree = None

    def _set_camera(self):
        """Orthographic camera matching Layout's 3D projection."""
        L = self.layout
        dist = 100.0 * (self.depth_range[1] - self.depth_range[0]) + 1.0
        eye = L.centre - dist * L.fwd
        cam = self.camera
        cam.projection_mode(ti.ui.ProjectionMode.Orthogonal)
        cam.position(*eye)
        cam.lookat(*L.centre)
        cam.up(*L.up)
        cam.left(-self.cx / self.k)
        cam.right((self.W - self.cx) / self.k)
        cam.top(-(self.H - self.cy) / self.k)  # GGUI flips y after projecting
        cam.bottom(self.cy / self.k)
        cam.fov(45.0)
        cam.z_near(0.01)
        cam.z_far(2.0 * dist + self.depth_range[1] - self.depth_range[0])
        self.scene_eye = eye
        # GGUI sizes particles as in perspective: half size (NDC x) = radius / (tan(fov/2) distance);
        # the camera is far away, so this radius gives radius_px pixels everywhere (within 1 %).
        self.sphere_radius = 2.0 * self.radius_px / self.W * math.tan(math.radians(22.5)) * dist

    @ti.kernel
    def _prepare(self, field: ti.i32, lo: ti.f32, hi: ti.f32):
        """Canvas coordinates (or 3D positions) and colours of the fluid particles; the
        solids' triangles in 2D at their current positions."""
        for i in range(self.nf):
            self.colours[i] = self._colour(i, field, lo, hi)
            if ti.static(self.dim == 3):
                self.centres[i] = self.f.x[i]
                if not self.f.active(i):  # beyond the far plane: a reserve slot is not water
                    self.centres[i] = ti.Vector([1e6, 1e6, 1e6])
            else:
                c = self._project(self.f.x[i])
                inside = (self.pic[0] <= c[0] and c[0] < self.pic[2] and self.pic[1] <= c[1] and c[1] < self.pic[3]
                          and self.f.active(i))  # a reserve slot (tisph.sph.pour) is not water
                self.centres[i] = ti.Vector([c[0] / self.W, 1.0 - c[1] / self.H]) if inside else ti.Vector([-1.0, -1.0])
        if ti.static(self.dim == 2):
            for _ in range(1):
                for k in ti.static(range(len(self.fixed_boxes) + self.n_bodies)):
                    lo_w = ti.Vector([0.0, 0.0])
                    hi_w = ti.Vector([0.0, 0.0])
                    col = ti.Vector(WALL)
                    if ti.static(k < len(self.fixed_boxes)):
                        lo_w = ti.Vector(self.fixed_boxes[k][0], dt=ti.f32)
                        hi_w = ti.Vector(self.fixed_boxes[k][1], dt=ti.f32)
                    else:
                        b = ti.static(k - len(self.fixed_boxes))
                        lo_w, hi_w = self.bodies.box(b)
                        col = ti.Vector(BODY)
                    a = self._project(lo_w)
                    c = self._project(hi_w)
                    u0, v0 = a[0] / self.W, 1.0 - a[1] / self.H
                    u1, v1 = c[0] / self.W, 1.0 - c[1] / self.H
                    self.solid_v[6 * k + 0] = ti.Vector([u0, v0])
                    self.solid_v[6 * k + 1] = ti.Vector([u1, v0])
                    self.solid_v[6 * k + 2] = ti.Vector([u1, v1])
                    self.solid_v[6 * k + 3] = ti.Vector([u0, v0])
                    self.solid_v[6 * k + 4] = ti.Vector([u1, v1])
                    self.solid_v[6 * k + 5] = ti.Vector([u0, v1])
                    for q in ti.static(range(6)):
                        self.solid_c[6 * k + q] = col

    def _overlay_triangles(self, t):
        """Overlay as triangles with per-vertex colours: bar gradient, rectangles and glyph
        pixels (cached per colour field), and the time stamp's glyph pixels."""
        cf = self.colour_field
        if getattr(self, "_static", (None,))[0] != cf.name:
            rects, text = self.layout.overlay(cf, None)
            cmap = load_colormap(cf.cmap)
            x0, y0, x1, y1 = self.bar
            nseg = 64
            quads = []  # x0, y0, x1, y1 (pixels, y down), colour at y1 (bottom), colour at y0 (top)
            for k in range(nseg):
                ya, yb = y1 - (y1 - y0) * k / nseg, y1 - (y1 - y0) * (k + 1) / nseg
                ca = cmap[int(round(k / nseg * (N_COLOURS - 1)))]
                cb = cmap[int(round((k + 1) / nseg * (N_COLOURS - 1)))]
                quads.append((x0, yb, x1, ya, ca, cb))
            quads += [(r[0], r[1], r[2], r[3], r[4:7], r[4:7]) for r in rects]
            self._static = (cf.name, _glyph_quads(text, quads))
        quads = _glyph_quads(self.layout.time_stamp(t), [])
        v, c = _quad_vertices(self._static[1] + quads, self.W, self.H)
        n = min(len(v), self.n_over)
        vv = np.zeros((self.n_over, 2), np.float32)
        cc = np.zeros((self.n_over, 3), np.float32)
        vv[:n], cc[:n] = v[:n], c[:n]
        self.over_v.from_numpy(vv)
        self.over_c.from_numpy(cc)

    def draw_scene(self):
        """The particles and solids of the current state on the canvas: the background,
        then (3D) the scene through the camera or (2D) circles and the solids' triangles."""
        cv = self.canvas
        self._prepare(*self._field_args())
        cv.set_background_color(BACKGROUND)
        if self.dim == 3:
            sc = self.scene3d
            sc.set_camera(self.camera)
            sc.ambient_light((0.55, 0.55, 0.55))
            sc.point_light(pos=tuple(self.scene_eye), color=(0.5, 0.5, 0.5))
            sc.particles(self.centres, radius=self.sphere_radius, per_vertex_color=self.colours)
            if self.n_edges:
                sc.lines(self.lines, width=1.5, color=BODY)
            cv.scene(sc)
        else:
            cv.circles(self.centres, radius=self.radius_px / self.H, per_vertex_color=self.colours)
            cv.triangles(self.solid_v, per_vertex_color=self.solid_c)

    def draw(self, t: float | None = None):
        """Issue the draw calls of one frame on the canvas (no read-back, no show)."""
        t = self.sim.t if t is None else t
        self.draw_scene()
        self._overlay_triangles(t)
        self.canvas.triangles(self.over_v, per_vertex_color=self.over_c)

    def render(self, t: float | None = None) -> np.ndarray:
        """The picture as (H, W, 3) uint8, read back from the offscreen window."""
        with ggui_cwd():
            self.draw(t)
            img = self.window.get_image_buffer_as_numpy()
        rgb = np.transpose(img[:, ::-1, :3], (1, 0, 2))
        return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)



def _glyph_quads(text, quads: list) -> list:
    """Append one ink quad per lit glyph pixel of the font items `text` to `quads`."""
    for g, x, y, sc in text:
        for row, col in zip(*np.nonzero(font.glyph_bitmap(font.CHARS[g]))):
            px, py = x + col * sc, y + row * sc
            quads.append((px, py, px + sc, py + sc, INK, INK))
    return quads


def _quad_vertices(quads, W: int, H: int):
    """Quads in pixels (y down) -> two triangles each in GGUI canvas coordinates (y up):
    vertices (6n, 2) and per-vertex colours (6n, 3), bottom colour below, top above."""
    q = np.array([qd[:4] for qd in quads], dtype=np.float64).reshape(-1, 4)
    cbot = np.array([qd[4] for qd in quads], dtype=np.float32).reshape(-1, 3)
    ctop = np.array([qd[5] for qd in quads], dtype=np.float32).reshape(-1, 3)
    u0, u1 = q[:, 0] / W, q[:, 2] / W
    vt, vb = 1.0 - q[:, 1] / H, 1.0 - q[:, 3] / H
    corner = lambda u, v: np.stack([u, v], 1)  # noqa: E731
    v = np.stack([corner(u0, vb), corner(u1, vb), corner(u1, vt), corner(u0, vb), corner(u1, vt), corner(u0, vt)], 1)
    c = np.stack([cbot, cbot, ctop, cbot, ctop, ctop], axis=1)
    return v.reshape(-1, 2).astype(np.float32), c.reshape(-1, 3)
