"""The live window's two ways of drawing a frame, and the measurement that picks one.

- `CanvasPath` ("canvas"): GGUI draws the particles as canvas circles (3D: a GGUI scene
  with an orbiting orthographic camera), the solids and the overlay as triangles and the
  plots as lines; per frame one kernel fills the particles' centres and colours
  (`tisph.render.ggui.GGUIRenderer`), which GGUI copies into its vertex buffer.
- `ImagePath` ("image", 2D): a Taichi kernel paints the particles and the bodies into a
  packed RGBA array over a background painted once on the host (walls, colour bar, plot
  frames and labels), the plots' lines on top, and the frame goes to GGUI as one image
  upload (`canvas.set_image`).

Which is faster depends on the Vulkan driver: on lavapipe (software Vulkan) GGUI's image
upload of a full window costs more than rasterising a few thousand circles; on a GPU
both are cheap. `measure` times both in the window and the viewer keeps the faster.
Both take an `Overlay`: quads, text and line segments in pixels (y down).
"""


import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..render import font
from ..render.layout import BACKGROUND, BODY, INK, WALL, N_COLOURS, load_colormap

PATHS = ("canvas", "image")
OFFSCREEN = -10.0  # canvas coordinate of unused vertices
TRIANGLE_VERTICES = 6 * 2048  # the canvas path's overlay: quads of the colour bar, frames and text
LINE_VERTICES = 2 * 4096  # the canvas path's lines: the plots' curves
RING_VERTICES = 2 * 64  # the brush's ring (uploaded every frame while brushing)
# Both are allocated once: a Taichi field made or freed while the window runs costs every
# kernel a new link on its next launch (about a second on a small CPU).


@dataclass
class Overlay:
    """What both paths draw over the particles, in pixels (y down). `quads` (x0, y0, x1,
    y1, colour at y1, colour at y0) and `text` (font items) change rarely: bump
    `static_version` when they do; `segments` (n, 4) and `colours` (n, 3) carry the lines
    (plots, the brush's ring): bump `lines_version`."""

    quads: list = field(default_factory=list)
    text: list = field(default_factory=list)
    static_version: int = 0
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    colours: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    lines_version: int = 0
    line_px: int = 1
    ring: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))  # the brush's circle, per frame


def colour_bar_quads(picture, cf) -> tuple[list, list]:
    """The colour bar of colour field `cf` in `picture` (a Layout): gradient quads plus the
    frame and ticks, and the title and tick labels (font items)."""
    rects, text = picture.overlay(cf, None)
    cmap = load_colormap(cf.cmap)
    x0, y0, x1, y1 = picture.bar
    nseg = 64
    quads = []
    for k in range(nseg):
        ya, yb = y1 - (y1 - y0) * k / nseg, y1 - (y1 - y0) * (k + 1) / nseg
        quads.append((x0, yb, x1, ya, cmap[round(k / nseg * (N_COLOURS - 1))],
                      cmap[round((k + 1) / nseg * (N_COLOURS - 1))]))
    quads += [(r[0], r[1], r[2], r[3], r[4:7], r[4:7]) for r in rects]
    return quads, text


def text_quads(text, quads: list) -> list:
    """Append the ink of the font items `text` to `quads` as one quad per horizontal run of
    lit pixels in a glyph's row (a software rasteriser pays per triangle)."""
    for g, x, y, sc in text:
        bm = font.glyph_bitmap(font.CHARS[g])
        for row in range(bm.shape[0]):
            lit = np.flatnonzero(bm[row])
            if not len(lit):
                continue
            breaks = np.flatnonzero(np.diff(lit) > 1)
            starts = np.concatenate([[lit[0]], lit[breaks + 1]])
            ends = np.concatenate([lit[breaks], [lit[-1]]]) + 1
            for a, b in zip(starts, ends):
                quads.append((x + a * sc, y + row * sc, x + b * sc, y + (row + 1) * sc, INK, INK))
    return quads


def pack_rgba(rgb) -> np.ndarray:
    """sRGB colours in [0, 1] (..., 3) -> packed uint32 RGBA (red in the lowest byte)."""
    q = (np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint32)
    return q[..., 0] | (q[..., 1] << 8) | (q[..., 2] << 16) | np.uint32(0xFF000000)


def paint_background(W: int, H: int, picture, boxes, overlay: Overlay) -> np.ndarray:
    """The image path's background as a (W, H) packed RGBA array (x, row 0 at the bottom):
    the background colour, the fixed walls `boxes` (world, clipped to the picture), the
    overlay's quads (vertical gradients) and text."""
    img = np.empty((H, W, 3), np.float32)  # rows y down while painting
    img[:] = BACKGROUND
    px0, py0, px1, py1 = picture.pic
    for lo, hi in boxes:
        (a, b), (c, d) = picture.world_to_pixel([lo[:2], hi[:2]])
        i0, i1 = max(px0, math.ceil(min(a, c) - 0.5)), min(px1, math.floor(max(a, c) - 0.5) + 1)
        j0, j1 = max(py0, math.ceil(min(b, d) - 0.5)), min(py1, math.floor(max(b, d) - 0.5) + 1)
        if i1 > i0 and j1 > j0:
            img[j0:j1, i0:i1] = WALL
    for x0, y0, x1, y1, cb, ct in overlay.quads:
        i0, i1 = max(0, int(round(x0))), min(W, int(round(x1)))
        j0, j1 = max(0, int(round(y0))), min(H, int(round(y1)))
        if i1 > i0 and j1 > j0:
            s = ((np.arange(j0, j1) + 0.5 - y0) / max(y1 - y0, 1e-9))[:, None]  # 0 at the top, 1 at the bottom
            img[j0:j1, i0:i1] = (np.asarray(ct) + s * (np.asarray(cb) - np.asarray(ct)))[:, None, :]
    for g, x, y, sc in overlay.text:
        bm = np.kron(font.glyph_bitmap(font.CHARS[g]), np.ones((sc, sc), bool))
        h, w = bm.shape
        sub = img[max(0, y):min(H, y + h), max(0, x):min(W, x + w)]
        m = bm[max(0, -y):max(0, -y) + sub.shape[0], max(0, -x):max(0, -x) + sub.shape[1]]
        sub[m] = INK
    return np.ascontiguousarray(pack_rgba(img)[::-1].T)


class CanvasPath:
    """GGUI canvas circles (2D) or a GGUI scene (3D), triangles and lines."""

    name = "canvas"
    label = "canvas"

    def __init__(self, sim, window, picture, field_name: str = "speed"):
        import taichi as ti

        from ..render.ggui import GGUIRenderer, ggui_cwd

        self.ti = ti
        self.window = window
        self.W, self.H = picture.W, picture.H
        with ggui_cwd():
            self.r = GGUIRenderer(sim, self.W, self.H, field_name, window=window, layout=picture)
        self.canvas = self.r.canvas
        self.dim = sim.dim
        self._tri = self._vertices(TRIANGLE_VERTICES)
        self._lines = self._vertices(LINE_VERTICES)
        self._ring = self._vertices(RING_VERTICES)
        self._tri_version = self._lines_version = None
        self._n_lines = self._n_ring = 0
        self._fill = _fill_kernel()
        self.orbit = [math.radians(picture.AZIMUTH), math.radians(picture.ELEVATION), 0.0]  # 3D: az, el, zoom

    def set_field(self, name: str) -> None:
        self.r.set_field(name)

    def _vertices(self, n: int):
        """A pair of vertex fields (position, colour) for n vertices, and their tree."""
        ti = self.ti
        v, c = ti.Vector.field(2, ti.f32), ti.Vector.field(3, ti.f32)
        fb = ti.FieldsBuilder()
        fb.dense(ti.i, n).place(v, c)
        return v, c, n, fb.finalize()

    def _upload(self, buf, verts: np.ndarray, cols: np.ndarray, used: int) -> int:
        """Fill a buffer with n vertices (what does not fit is dropped; those past n that
        were used before go off screen): a copy of the n vertices only. Returns n."""
        n = min(len(verts), buf[2])
        v = np.ascontiguousarray(np.asarray(verts, np.float32).reshape(-1, 2)[:n])
        c = np.ascontiguousarray(np.asarray(cols, np.float32).reshape(-1, 3)[:n])
        if n == 0:
            v, c = np.zeros((1, 2), np.float32), np.zeros((1, 3), np.float32)
        self._fill(buf[0], buf[1], v, c, n, max(n, used), OFFSCREEN)
        return n

    def _sync_overlay(self, ov: Overlay) -> None:
        from ..render.ggui import _quad_vertices

        if ov.static_version != self._tri_version:
            quads = text_quads(ov.text, list(ov.quads))
            v, c = _quad_vertices(quads[: TRIANGLE_VERTICES // 6], self.W, self.H)
            self._n_tri = self._upload(self._tri, v, c, getattr(self, "_n_tri", self._tri[2]))
            self._tri_version = ov.static_version
        if ov.lines_version != self._lines_version:
            v, col = self._line_vertices(ov.segments, ov.colours)
            self._n_lines = self._upload(self._lines, v, col, self._n_lines)
            self._lines_version = ov.lines_version
        if len(ov.ring) or self._n_ring:
            v, col = self._line_vertices(ov.ring, np.tile(np.asarray(INK, np.float32), (len(ov.ring), 1)))
            self._n_ring = self._upload(self._ring, v, col, self._n_ring)

    def _line_vertices(self, segments, colours):
        s = np.asarray(segments, np.float64).reshape(-1, 4)
        v = np.stack([s[:, 0] / self.W, 1.0 - s[:, 1] / self.H, s[:, 2] / self.W, 1.0 - s[:, 3] / self.H], 1)
        return v.reshape(-1, 2), np.repeat(np.asarray(colours, np.float32).reshape(-1, 3), 2, axis=0)

    def _camera_3d(self) -> None:
        """Orthographic camera orbiting the picture's centre; the centre stays where the
        window's layout put it (the picture's (cx, cy))."""
        r, L = self.r, self.r.layout
        az, el, zoom = self.orbit
        d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        fwd = -d
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= max(np.linalg.norm(right), 1e-9)
        up = np.cross(right, fwd)
        span = float(np.linalg.norm(L.view_span))
        dist = 100.0 * span + 1.0
        k = r.k * math.exp(zoom)
        cam = r.camera
        cam.projection_mode(self.ti.ui.ProjectionMode.Orthogonal)
        cam.position(*(L.centre + dist * d))
        cam.lookat(*L.centre)
        cam.up(*up)
        cam.left(-r.cx / k)
        cam.right((self.W - r.cx) / k)
        cam.top(-(self.H - r.cy) / k)
        cam.bottom(r.cy / k)
        cam.z_near(0.01)
        cam.z_far(2.0 * dist + span)
        r.scene_eye = L.centre + dist * d
        r.sphere_radius = 2.0 * max(1.0, 0.5 * L.dx * k) / self.W * math.tan(math.radians(22.5)) * dist

    def draw(self, ov: Overlay) -> None:
        r, cv = self.r, self.canvas
        self._sync_overlay(ov)
        if self.dim == 3:
            self._camera_3d()
        r.draw_scene()
        cv.triangles(self._tri[0], per_vertex_color=self._tri[1])
        if self._n_lines:
            cv.lines(self._lines[0], width=ov.line_px * 1.5 / self.H, per_vertex_color=self._lines[1])
        if self._n_ring:
            cv.lines(self._ring[0], width=ov.line_px * 1.5 / self.H, per_vertex_color=self._ring[1])

    def close(self) -> None:
        for buf in (self._tri, self._lines, self._ring):
            if buf is not None:
                buf[3].destroy()
        self._tri = self._lines = None
        self.r.close()


class ImagePath:
    """The Taichi-kernel picture (2D) shown with one image upload."""

    name = "image"
    label = "image"

    def __init__(self, sim, window, picture, field_name: str = "speed"):
        from ..render.ggui import ggui_cwd

        if sim.dim != 2:
            raise ValueError("the image path draws 2D scenes (3D: the canvas path orbits the camera)")
        self.pic = _picture_class()(sim, picture)
        self.pic.set_field(field_name)
        self.picture = picture
        self.W, self.H = picture.W, picture.H
        with ggui_cwd():
            self.canvas = window.get_canvas()
        self.frame = np.zeros((self.W, self.H), np.uint32)
        self.bg = None
        self._bg_version = None
        self.boxes = list(sim.solids.fixed_boxes)
        self.body_colour = int(pack_rgba(BODY))
        self.ink = int(pack_rgba(INK))
        self._seg = np.zeros((0, 4), np.float32)
        self._seg_col = np.zeros(0, np.uint32)
        self._lines_version = None

    def set_field(self, name: str) -> None:
        self.pic.set_field(name)

    def draw(self, ov: Overlay) -> None:
        from ..sph import compat

        if ov.static_version != self._bg_version:
            self.bg = paint_background(self.W, self.H, self.picture, self.boxes, ov)
            self._bg_version = ov.static_version
        if ov.lines_version != self._lines_version:
            self._seg = np.ascontiguousarray(np.asarray(ov.segments, np.float32).reshape(-1, 4))
            self._seg_col = np.ascontiguousarray(pack_rgba(np.asarray(ov.colours).reshape(-1, 3)).astype(np.uint32))
            self._lines_version = ov.lines_version
        np.copyto(self.frame, self.bg)
        field_index, lo, hi = self.pic._field_args()
        self.pic.paint(self.frame, field_index, lo, hi, self.body_colour)
        if len(self._seg):
            self.pic.segments(self.frame, self._seg, self._seg_col, len(self._seg), ov.line_px)
        if len(ov.ring):
            ring = np.ascontiguousarray(ov.ring, np.float32)
            self.pic.segments(self.frame, ring, np.full(len(ring), self.ink, np.uint32), len(ring), ov.line_px)
        compat.ggui_set_image_rgba(self.canvas, self.frame)

    def close(self) -> None:
        self.pic.close()


_KERNELS = {}


def _fill_kernel():
    """fill(v, c, verts, cols, n, used, off): the first n vertices from the arrays, those
    from n to `used` off screen (the ones past `used` are already)."""
    if "fill" not in _KERNELS:
        import taichi as ti

        @ti.kernel
        def fill(v: ti.template(), c: ti.template(), verts: ti.types.ndarray(), cols: ti.types.ndarray(), n: ti.i32,
                 used: ti.i32, off: ti.f32):
            for i in range(used):
                if i < n:
                    v[i] = ti.Vector([verts[i, 0], verts[i, 1]])
                    c[i] = ti.Vector([cols[i, 0], cols[i, 1], cols[i, 2]])
                else:
                    v[i] = ti.Vector([off, off])

        _KERNELS["fill"] = fill
    return _KERNELS["fill"]


_PICTURE = {}


def _picture_class():
    """The image path's kernels (defined on first use: this module imports without Taichi)."""
    if "cls" in _PICTURE:
        return _PICTURE["cls"]
    import taichi as ti

    from ..render.kernel import DeviceView

    @ti.data_oriented
    class WindowPicture(DeviceView):
        """Particles, bodies and line segments painted into a (W, H) packed RGBA array
        (x, row 0 at the bottom): what GGUI's set_image takes as it is."""

        def __init__(self, sim, picture):
            self._init_view(sim, picture)
            fb = ti.FieldsBuilder()
            self._alloc_common(fb)
            self._tree = fb.finalize()
            self._fill_common()

        def close(self):
            if getattr(self, "_tree", None) is not None:
                self._tree.destroy()
                self._tree = None

        @ti.func
        def _pack(self, c):
            q = ti.cast(ti.math.clamp(c, 0.0, 1.0) * 255.0 + 0.5, ti.u32)
            return q[0] | (q[1] << 8) | (q[2] << 16) | ti.u32(0xFF000000)

        @ti.func
        def _put(self, img: ti.template(), px, py, col):
            if self.pic[0] <= px and px < self.pic[2] and self.pic[1] <= py and py < self.pic[3]:
                img[px, self.H - 1 - py] = col

        @ti.kernel
        def paint(self, img: ti.types.ndarray(), field: ti.i32, lo: ti.f32, hi: ti.f32, body: ti.u32):
            """The bodies where they are now, then the fluid particles as discs."""
            for b in ti.static(range(self.n_bodies)):
                blo, bhi = self.bodies.box(b)
                a, c = self._project(blo), self._project(bhi)
                i0 = ti.cast(ti.ceil(ti.min(a[0], c[0]) - 0.5), ti.i32)
                i1 = ti.cast(ti.floor(ti.max(a[0], c[0]) - 0.5), ti.i32) + 1
                j0 = ti.cast(ti.ceil(ti.min(a[1], c[1]) - 0.5), ti.i32)
                j1 = ti.cast(ti.floor(ti.max(a[1], c[1]) - 0.5), ti.i32) + 1
                for i, j in ti.ndrange((i0, i1), (j0, j1)):
                    self._put(img, i, j, body)
            r = ti.static(self.radius_px)
            R = ti.static(int(math.ceil(self.radius_px)))
            for i in range(self.nf):
                if not self.f.active(i):  # a reserve slot (tisph.sph.pour) is not water
                    continue
                c = self._project(self.f.x[i])
                col = self._pack(self._colour(i, field, lo, hi))
                ix0 = ti.cast(ti.floor(c[0]), ti.i32)
                iy0 = ti.cast(ti.floor(c[1]), ti.i32)
                for a, b in ti.ndrange((-R, R + 1), (-R, R + 1)):
                    px, py = ix0 + a, iy0 + b
                    dxp, dyp = px + 0.5 - c[0], py + 0.5 - c[1]
                    if dxp * dxp + dyp * dyp <= r * r:
                        self._put(img, px, py, col)

        @ti.kernel
        def segments(self, img: ti.types.ndarray(), seg: ti.types.ndarray(), col: ti.types.ndarray(), n: ti.i32,
                     width: ti.i32):
            """Line segments (pixels, y down), `width` pixels wide, anywhere in the window."""
            for s in range(n):
                x0, y0, x1, y1 = seg[s, 0], seg[s, 1], seg[s, 2], seg[s, 3]
                m = ti.cast(ti.max(ti.abs(x1 - x0), ti.abs(y1 - y0)), ti.i32) + 1
                for q in range(m + 1):
                    f = q / m
                    px = ti.cast(ti.floor(x0 + f * (x1 - x0)), ti.i32)
                    py = ti.cast(ti.floor(y0 + f * (y1 - y0)), ti.i32)
                    for a, b in ti.ndrange(width, width):
                        if 0 <= px + a and px + a < self.W and 0 <= py + b and py + b < self.H:
                            img[px + a, self.H - 1 - (py + b)] = col[s]

    _PICTURE["cls"] = WindowPicture
    return WindowPicture


def make_path(name: str, sim, window, picture, field_name: str = "speed"):
    if name == "canvas":
        return CanvasPath(sim, window, picture, field_name)
    if name == "image":
        return ImagePath(sim, window, picture, field_name)
    raise ValueError(f"unknown draw path {name!r} (allowed: {', '.join(PATHS)})")


def measure(frame, paths: dict, rounds: int = 3, frames: int = 8) -> dict:
    """Median wall seconds of one whole frame (`frame(path)`: draw, the panel, show) per
    path, the paths interleaved in `rounds` rounds of `frames` frames (the first frame of
    each round dropped: a path's first frame after another's uploads its buffers)."""
    times = {name: [] for name in paths}
    for _ in range(rounds):
        for name, path in paths.items():
            for k in range(frames + 1):
                t0 = time.perf_counter()
                frame(path)
                if k:
                    times[name].append(time.perf_counter() - t0)
    return {name: float(np.median(ts)) for name, ts in times.items()}
