"""The Taichi-kernel renderer: rasterises the picture in Taichi kernels that read the
simulation's fields on the device; needs neither a display nor Vulkan. `DeviceView`, the
part both renderers share (layout constants, colormaps on the device, particle colour),
lives here too."""

import math

import numpy as np
import taichi as ti

from . import font
from ..sph import runtime
from ..sph.walls import inside_box
from .layout import (BACKGROUND, BODY, DEFAULT_SIZE, FIELDS, INK, MAX_RECTS, MAX_TEXT, N_COLOURS, WALL, ColourField,
                     Layout, _box_edges, colour_fields, load_colormap)


@ti.data_oriented
class DeviceView:
    """Layout constants, colormaps on the device and the per-particle colour."""

    def _init_view(self, sim, layout: Layout):
        self.sim = sim
        self.f, self.bodies = sim.particles, sim.bodies
        self.layout = layout
        self.dim = sim.dim
        self.nf = sim.nf
        self.n_bodies = sim.constants.n_bodies
        self.rho0 = float(sim.constants.rho0)
        self.fixed_boxes = list(sim.solids.fixed_boxes)
        self.body_boxes = list(sim.solids.bodies)
        self.vv = [tuple(float(c) for c in row) for row in layout.view_vectors()]
        # layout constants the kernels read (compile-time)
        self.W, self.H, self.k, self.cx, self.cy = layout.W, layout.H, layout.k, layout.cx, layout.cy
        self.pic, self.bar, self.radius_px = layout.pic, layout.bar, layout.radius_px
        self.depth_range = layout.depth_range
        self.cfs = colour_fields(sim.scene)
        self.field = "speed"

    def _alloc_common(self, fb):
        self.cmaps = ti.Vector.field(3, ti.f32)
        fb.dense(ti.ij, (len(FIELDS), N_COLOURS)).place(self.cmaps)

    def _fill_common(self):
        maps = np.stack([load_colormap(self.cfs[f].cmap) for f in FIELDS]).astype(np.float32)
        self.cmaps.from_numpy(maps)

    def set_field(self, name: str):
        if name not in FIELDS:
            raise ValueError(f"unknown colour field {name!r} (allowed: {', '.join(FIELDS)})")
        self.field = name

    @property
    def colour_field(self) -> ColourField:
        return self.cfs[self.field]

    def _field_args(self):
        cf = self.colour_field
        return FIELDS.index(cf.name), float(cf.lo), float(cf.hi)

    @ti.func
    def _project(self, p):
        """World point -> (pixel x, pixel y, depth); Layout.world_to_pixel."""
        u, v, d = 0.0, 0.0, 0.0
        if ti.static(self.dim == 3):
            c = ti.Vector(self.vv[3])
            q = p - c
            u = q.dot(ti.Vector(self.vv[0]))
            v = q.dot(ti.Vector(self.vv[1]))
            d = q.dot(ti.Vector(self.vv[2]))
        elif ti.static(self.dim == 2):
            u, v = p[0], p[1]
        else:
            u = p[0]
        return ti.Vector([self.cx + self.k * u, self.cy - self.k * v, d])

    @ti.func
    def _colour(self, i, field: ti.i32, lo: ti.f32, hi: ti.f32):
        """Colormap colour of fluid particle i: speed |v|, pressure p or density error."""
        value = 0.0
        if field == 0:
            value = self.f.v[i].norm()
        elif field == 1:
            value = self.f.p[i]
        else:
            value = self.f.rho[i] / self.rho0 - 1.0
        s = ti.math.clamp((value - lo) / (hi - lo), 0.0, 1.0)
        return self.cmaps[field, ti.cast(ti.floor(s * (N_COLOURS - 1) + 0.5), ti.i32)]

    @ti.func
    def _body_shift(self, b: ti.template()):
        return self.bodies.offset(b)



@ti.data_oriented
class KernelRenderer(DeviceView):
    """Rasterises the picture in Taichi kernels into `img` (H x W, rgb u8, row 0 at the top).

    Per frame: background and solids per pixel; fluid particles as discs in two passes
    (a z-buffer of keys with atomic_min, then the colour of the winning particle: the
    picture does not depend on thread order); overlay (gradient, rectangles, glyphs)."""

    SOLID = -2  # z-buffer value of pixels covered by a 2D solid

    def __init__(self, sim, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1], field: str = "speed"):
        runtime.ensure()
        self._init_view(sim, Layout(sim.scene, width, height))
        self.set_field(field)
        fb = ti.FieldsBuilder()
        self.img = ti.Vector.field(3, ti.u8)
        self.zbuf = ti.field(ti.i32)
        fb.dense(ti.ij, (self.H, self.W)).place(self.img, self.zbuf)
        self._alloc_common(fb)
        self.glyphs = ti.field(ti.i32)
        fb.dense(ti.ij, (len(font.CHARS), font.HEIGHT)).place(self.glyphs)
        self.text = ti.Vector.field(4, ti.i32)
        fb.dense(ti.i, MAX_TEXT).place(self.text)
        self.rects = ti.Vector.field(7, ti.f32)
        fb.dense(ti.i, MAX_RECTS).place(self.rects)
        self.edges = ti.Vector.field(3, ti.f32)
        self.edge_body = ti.field(ti.i32)
        self.edge_list = []
        if self.dim == 3:
            for lo, hi in self.fixed_boxes:
                self.edge_list += [(a, b, -1) for a, b in _box_edges(lo, hi)]
            for bi, (lo, hi) in enumerate(self.body_boxes):
                self.edge_list += [(a, b, bi) for a, b in _box_edges(lo, hi)]
        self.n_edge_list = len(self.edge_list)
        fb.dense(ti.ij, (max(1, len(self.edge_list)), 2)).place(self.edges)
        fb.dense(ti.i, max(1, len(self.edge_list))).place(self.edge_body)
        self._tree = fb.finalize()
        self._fill_common()
        self.glyphs.from_numpy(font.glyph_rows())
        if self.edge_list:
            self.edges.from_numpy(np.array([[a, b] for a, b, _ in self.edge_list], dtype=np.float32))
            self.edge_body.from_numpy(np.array([b for _, _, b in self.edge_list], dtype=np.int32))
        self._text_np = np.zeros((MAX_TEXT, 4), np.int32)
        self._rects_np = np.zeros((MAX_RECTS, 7), np.float32)

    def close(self):
        if getattr(self, "_tree", None) is not None:
            self._tree.destroy()
            self._tree = None

    # -- kernels
    @ti.func
    def _rgb8(self, c):
        return ti.cast(ti.math.clamp(c, 0.0, 1.0) * 255.0 + 0.5, ti.u8)

    @ti.func
    def _inside_solid_2d(self, w):
        inside = 0  # 0 none, 1 fixed wall, 2 body
        for k in ti.static(range(len(self.fixed_boxes))):
            lo, hi = self.fixed_boxes[k]
            if inside_box(w, lo, hi):
                inside = 1
        for b in ti.static(range(self.n_bodies)):
            lo, hi = self.bodies.box(b)
            if inside_box(w, lo, hi):
                inside = 2
        return inside

    @ti.kernel
    def _clear(self):
        """Background; in 2D the solids at their current positions (per pixel)."""
        bg = self._rgb8(ti.Vector(BACKGROUND))
        wall = self._rgb8(ti.Vector(WALL))
        body = self._rgb8(ti.Vector(BODY))
        for j, i in self.img:
            self.img[j, i] = bg
            self.zbuf[j, i] = 2147483647
            if ti.static(self.dim == 2):
                if self.pic[0] <= i and i < self.pic[2] and self.pic[1] <= j and j < self.pic[3]:
                    w = ti.Vector([(i + 0.5 - self.cx) / self.k, (self.cy - (j + 0.5)) / self.k])
                    s = self._inside_solid_2d(w)
                    if s == 1:
                        self.img[j, i] = wall
                        self.zbuf[j, i] = self.SOLID
                    elif s == 2:
                        self.img[j, i] = body
                        self.zbuf[j, i] = self.SOLID

    @ti.func
    def _splat_key(self, i, c, dxp, dyp, r):
        """z-buffer key of particle i at pixel offset (dxp, dyp): its id in 1D/2D,
        the quantised depth of the sphere's surface in 3D (smaller is nearer)."""
        key = self.f.pid[i]  # the particle's id: the same picture whatever the storage order
        if ti.static(self.dim == 3):
            nz = ti.sqrt(ti.max(0.0, 1.0 - (dxp * dxp + dyp * dyp) / (r * r)))
            d = c[2] - nz * r / self.k
            s = (d - self.depth_range[0]) / (self.depth_range[1] - self.depth_range[0])
            key = ti.cast(ti.math.clamp(s, 0.0, 1.0) * 16777215.0, ti.i32)
        return key

    @ti.kernel
    def _splat(self, second: ti.i32, field: ti.i32, lo: ti.f32, hi: ti.f32):
        """Pass 0: atomic_min of the keys; pass 1: the winning particle writes its colour
        (in 3D shaded by the sphere normal's z, 0.55 + 0.45 n_z)."""
        r = ti.static(self.radius_px)
        R = ti.static(int(math.ceil(self.radius_px)))
        for i in range(self.nf):
            if not self.f.active(i):  # a reserve slot (tisph.sph.pour) is not water
                continue
            c = self._project(self.f.x[i])
            col = ti.Vector([0.0, 0.0, 0.0])
            if second:
                col = self._colour(i, field, lo, hi)
            ix0 = ti.cast(ti.floor(c[0]), ti.i32)
            iy0 = ti.cast(ti.floor(c[1]), ti.i32)
            for a, b in ti.ndrange((-R, R + 1), (-R, R + 1)):
                px, py = ix0 + a, iy0 + b
                dxp = px + 0.5 - c[0]
                dyp = py + 0.5 - c[1]
                if (dxp * dxp + dyp * dyp <= r * r and self.pic[0] <= px and px < self.pic[2]
                        and self.pic[1] <= py and py < self.pic[3]):
                    key = self._splat_key(i, c, dxp, dyp, r)
                    if not second:
                        if self.zbuf[py, px] != self.SOLID:
                            ti.atomic_min(self.zbuf[py, px], key)
                    elif self.zbuf[py, px] == key:
                        shade = 1.0
                        if ti.static(self.dim == 3):
                            shade = 0.55 + 0.45 * ti.sqrt(ti.max(0.0, 1.0 - (dxp * dxp + dyp * dyp) / (r * r)))
                        self.img[py, px] = self._rgb8(col * shade)

    @ti.kernel
    def _draw_edges(self):
        """3D: box edges of the walls and bodies as 1-2 px lines on top."""
        ink = self._rgb8(ti.Vector(BODY))
        for e in range(self.n_edge_list):
            a = self.edges[e, 0]
            b = self.edges[e, 1]
            for bi in ti.static(range(self.n_bodies)):
                if self.edge_body[e] == bi:
                    a += self._body_shift(bi)
                    b += self._body_shift(bi)
            pa, pb = self._project(a), self._project(b)
            n = ti.cast(ti.max(ti.abs(pb[0] - pa[0]), ti.abs(pb[1] - pa[1])), ti.i32) + 1
            for s in range(n + 1):
                f = s / n
                px = ti.cast(ti.floor(pa[0] + f * (pb[0] - pa[0])), ti.i32)
                py = ti.cast(ti.floor(pa[1] + f * (pb[1] - pa[1])), ti.i32)
                if self.pic[0] <= px and px < self.pic[2] and self.pic[1] <= py and py < self.pic[3]:
                    self.img[py, px] = ink

    @ti.kernel
    def _draw_overlay(self, n_rects: ti.i32, n_text: ti.i32, field: ti.i32):
        """Colour-bar gradient (bottom = lo), rectangles, then glyphs at their scale."""
        x0, y0, x1, y1 = ti.static(self.bar)
        for j, i in ti.ndrange((y0, y1), (x0, x1)):
            s = (y1 - 1 - j) / ti.max(1, y1 - 1 - y0)
            self.img[j, i] = self._rgb8(self.cmaps[field, ti.cast(ti.floor(s * (N_COLOURS - 1) + 0.5), ti.i32)])
        for k in range(n_rects):
            q = self.rects[k]
            for j, i in ti.ndrange((ti.cast(q[1], ti.i32), ti.cast(q[3], ti.i32)),
                                   (ti.cast(q[0], ti.i32), ti.cast(q[2], ti.i32))):
                if 0 <= i and i < self.W and 0 <= j and j < self.H:
                    self.img[j, i] = self._rgb8(ti.Vector([q[4], q[5], q[6]]))
        ink = self._rgb8(ti.Vector(INK))
        for k, row, col in ti.ndrange(n_text, font.HEIGHT, font.WIDTH):
            it = self.text[k]
            if (self.glyphs[it[0], row] >> (font.WIDTH - 1 - col)) & 1:
                sc = it[3]
                for a, b in ti.ndrange(sc, sc):
                    px = it[1] + col * sc + a
                    py = it[2] + row * sc + b
                    if 0 <= px and px < self.W and 0 <= py and py < self.H:
                        self.img[py, px] = ink

    # -- host
    def render(self, t: float | None = None) -> np.ndarray:
        """The picture at the simulation's current state as (H, W, 3) uint8."""
        t = self.sim.t if t is None else t
        field, lo, hi = self._field_args()
        self._clear()
        self._splat(0, field, lo, hi)
        self._splat(1, field, lo, hi)
        if self.edge_list:
            self._draw_edges()
        rects, text = self.layout.overlay(self.colour_field, t)
        nr, nt = min(len(rects), MAX_RECTS), min(len(text), MAX_TEXT)
        self._rects_np[:nr] = np.array(rects[:nr], dtype=np.float32)
        self._text_np[:nt] = np.array(text[:nt], dtype=np.int32).reshape(-1, 4)
        self.rects.from_numpy(self._rects_np)
        self.text.from_numpy(self._text_np)
        self._draw_overlay(nr, nt, field)
        return self.img.to_numpy()

