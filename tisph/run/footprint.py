"""What a run needs, estimated from the scene before any Taichi field exists.

Memory: the particle fields (tisph.sph.particles.CORE_FIELDS and the effects' declared
`particle_fields`), the neighbour grid and the 3D Verlet lists (tisph.scene.geometry.grid_layout,
list_layout, which tisph.sph.neighbours allocates), the video renderer's fields (tisph.render.layout), and the
host copies: the initial arrays while a Simulation is built, the restart snapshot being
taken and the guard's last good state while it runs. Each size is read from the
declaration the allocating code uses, so the estimate cannot drift from the allocation.
Disk: series.csv / probes.csv rows, snapshot count and size, video frames.

`check_fits` refuses (UsageError, exit 2) a run that cannot fit the memory this machine
has available (Linux: /proc/meminfo MemAvailable, capped by a cgroup limit; elsewhere
os.sysconf); on CUDA also the GPU's free memory as nvidia-smi reports it. Metal shares
the host's memory; for Vulkan no device figure is read (only the host is checked).
Plain Python: nothing here imports Taichi, so a refusal takes milliseconds.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from ..scene import geometry
from ..scene.effects import scene_pair_sums, scene_particle_fields
from . import output
from ..render.video import frame_count
from ..sph.schedule import event_count
from ..errors import UsageError
from ..sph.particles import (CORE_FIELDS, INITIAL_ARRAYS, INITIAL_PEAK_FACTOR, SNAPSHOT_ARRAYS, fields_bytes,
                             scratch_fields)

GB = 1e9
CPU_ARCHS = ("cpu", "x64", "arm64")  # asked for, or obtained (tisph.sph.runtime)
I32_MAX = 2**31 - 1  # particle and cell indices are int32 on the device
# Resident memory of the compiled step and output kernels and of Taichi's per-simulation
# state, beyond the fields: measured on x64 as the growth of a 3.9k-particle gate run
# (fields < 1 MB): 35-45 MB with the offline cache cold or warm.
KERNELS_BYTES = 45_000_000
# The encoder (imageio-ffmpeg's ffmpeg, libx264 preset medium) is a process of its own;
# measured peak resident size: 160 MB at 1280x720, 60 MB at 320x180 (grows with the frame).
FFMPEG_BASE_BYTES = 40_000_000
FFMPEG_BYTES_PER_PIXEL = 130

# Output bounds above which `tisph check` and `tisph run` warn (see output_warnings).
MAX_SERIES_ROWS = 1_000_000
MAX_OUTPUT_BYTES = 20 * GB
MAX_DISK_SHARE = 0.5
# Bytes on disk: a CSV value is at most 13 characters (%.7g with sign and exponent) + a
# comma; a compressed npz keeps most of its float32 bytes (measured 0.8-0.9 of them on the
# gate scene: positions and velocities do not compress) and is counted whole; an H.264
# frame of the particle picture at crf 23 measured 0.1-0.15 bit per pixel (0.02 byte),
# a GIF frame about 0.5 byte per pixel.
CSV_VALUE_BYTES = 14
VIDEO_BYTES_PER_PIXEL = {".mp4": 0.02, ".gif": 0.5}


@dataclass
class Footprint:
    """Estimated bytes of a run, by part; `total` is what the machine must have free."""

    n: int
    n_fluid: int
    dim: int
    grid: geometry.GridLayout
    device: dict = field(default_factory=dict)  # Taichi fields, by part
    host: dict = field(default_factory=dict)  # numpy copies at their peak, by part
    snapshot_bytes: int = 0  # one restart snapshot, uncompressed
    encoder_bytes: int = 0  # the ffmpeg process of a video

    @property
    def device_bytes(self) -> int:
        return sum(self.device.values())

    @property
    def host_bytes(self) -> int:
        return sum(self.host.values()) + KERNELS_BYTES + self.encoder_bytes

    @property
    def total(self) -> int:
        """On a CPU the fields live in host memory: everything together."""
        return self.device_bytes + self.host_bytes

    def describe(self) -> str:
        g = self.grid
        dev = ", ".join(f"{k} {size(v)}" for k, v in self.device.items())
        host = ", ".join(f"{k} {size(v)}" for k, v in self.host.items())
        enc = f", video encoder {size(self.encoder_bytes)}" if self.encoder_bytes else ""
        return (f"about {size(self.total)} for {self.n} particles: fields {size(self.device_bytes)} ({dev};"
                f" grid {' x '.join(str(r) for r in g.res)} = {g.n_cells} cells), host copies at their peak"
                f" {host}, compiled kernels {size(KERNELS_BYTES)}{enc}")


def size(b: float) -> str:
    """Bytes in MB below a GB, else GB (decimal units)."""
    return f"{b / 1e6:.3g} MB" if b < GB else f"{b / GB:.3g} GB"


def _gb(b: float) -> str:
    return f"{b / GB:.3g}"


def estimate(scene, video: tuple | None = None, renderer: str = "kernel", guard: bool = True,
             window: tuple | None = None) -> Footprint:
    """The memory a run of `scene` needs. video = (path, fps, (W, H)) as tisph.render.video.check_video_args
    gives it; window = (W, H) of the live window (GGUI); guard = the guard keeps a last good state."""
    from ..render.layout import renderer_bytes

    d = scene.derived
    dim = scene.dim
    n_fluid = d.n_fluid + d.n_reserve  # fluid slots: the initial fluid and the reserve
    n = n_fluid + d.n_wall + d.n_body
    grid = geometry.solver_grid(dim, d.radius, n, d.domain.min, d.domain.max, n_fluid, d.n_reserve > 0)
    lists = geometry.list_layout(n, dim, scene.dx, d.radius)
    fx = scene_particle_fields(scene)
    fp = Footprint(n=n, n_fluid=n_fluid, dim=dim, grid=grid)
    fp.device["particles"] = fields_bytes(n, dim, CORE_FIELDS)
    fp.device["reorder scratch"] = fields_bytes(n, dim, scratch_fields(CORE_FIELDS + tuple(fx)))
    if fx:
        fp.device["effects"] = fields_bytes(n, dim, fx)
    fp.device["grid"] = grid.bytes
    fp.device["pair sums"] = 4 * n_fluid * scene_pair_sums(scene)  # the force pass's far sides (CPU)
    if lists is not None:
        fp.device["neighbour lists"] = lists.bytes
    fp.snapshot_bytes = fields_bytes(n, dim, SNAPSHOT_ARRAYS) + fields_bytes(n, dim, fx)
    ids = 8 * n  # the id order (int64 argsort) that state() and the outputs sort by
    build = INITIAL_PEAK_FACTOR * fields_bytes(n, dim, INITIAL_ARRAYS)
    # Running: the guard's last good state and the snapshot (or final state) being taken.
    run = ids + (2 if guard else 1) * fp.snapshot_bytes
    if video is not None:
        w, h = video[2]
        fp.device["renderer"] = renderer_bytes(renderer, w, h, n_fluid, dim)
        run += 3 * w * h  # the frame read back for the encoder
        fp.encoder_bytes = FFMPEG_BASE_BYTES + FFMPEG_BYTES_PER_PIXEL * w * h
    if window is not None:
        fp.device["window"] = renderer_bytes("ggui", window[0], window[1], n_fluid, dim)
    fp.host["initial arrays" if build >= run else "snapshot copies"] = int(max(build, run))
    return fp


# ------------------------------------------------------------------ what the machine has
def _meminfo() -> dict:
    out = {}
    with open("/proc/meminfo") as f:
        for line in f:
            k, _, v = line.partition(":")
            parts = v.split()
            if parts:
                out[k] = int(parts[0]) * (1024 if len(parts) > 1 and parts[1] == "kB" else 1)
    return out


def _cgroup_room() -> int | None:
    """Bytes left under this process's cgroup memory limit (v2 memory.max, or v1
    memory.limit_in_bytes), or None without a limit."""
    try:
        with open("/proc/self/cgroup") as f:
            lines = [ln.strip().split(":", 2) for ln in f if ln.count(":") >= 2]
    except OSError:
        return None
    candidates = []
    for _, ctrl, rel in lines:
        rel = rel.lstrip("/")
        if ctrl == "":
            candidates += [(Path("/sys/fs/cgroup") / rel, "memory.max", "memory.current"),
                           (Path("/sys/fs/cgroup"), "memory.max", "memory.current")]
        elif "memory" in ctrl.split(","):
            base = Path("/sys/fs/cgroup/memory")
            candidates += [(base / rel, "memory.limit_in_bytes", "memory.usage_in_bytes"),
                           (base, "memory.limit_in_bytes", "memory.usage_in_bytes")]
    for base, lim, cur in candidates:
        try:
            limit = (base / lim).read_text().strip()
            used = int((base / cur).read_text().strip())
        except (OSError, ValueError):
            continue
        if limit == "max" or int(limit) >= 2**60:
            return None
        return int(limit) - used
    return None


def available_memory() -> tuple[int | None, str]:
    """(bytes of memory available for a new run, where the figure comes from); None if unknown.
    Linux: MemAvailable (the kernel's estimate of what can be allocated without swapping),
    capped by the cgroup limit when one is set; elsewhere os.sysconf's available pages,
    else its physical pages."""
    try:
        avail = _meminfo()["MemAvailable"]
        room = _cgroup_room()
        if room is not None and room < avail:
            return max(0, room), "the cgroup memory limit"
        return avail, "MemAvailable"
    except (OSError, KeyError, ValueError):
        pass
    for pages in ("SC_AVPHYS_PAGES", "SC_PHYS_PAGES"):
        try:
            return os.sysconf(pages) * os.sysconf("SC_PAGE_SIZE"), f"os.sysconf {pages}"
        except (ValueError, OSError, AttributeError):
            continue
    return None, "unknown"


def gpu_memory(arch: str) -> tuple[int | None, str]:
    """Free memory of the first visible NVIDIA GPU for arch cuda/gpu (nvidia-smi), else None."""
    if arch not in ("cuda", "gpu") or shutil.which("nvidia-smi") is None:
        return None, "unknown"
    try:
        res = subprocess.run(["nvidia-smi", "--query-gpu=memory.free", "--format=csv,noheader,nounits"],
                             capture_output=True, text=True, timeout=10)
        lines = [ln for ln in res.stdout.split() if ln.strip()]
        visible = os.environ.get("CUDA_VISIBLE_DEVICES", "0").split(",")[0].strip()
        k = int(visible) if visible.isdigit() and int(visible) < len(lines) else 0
        return int(float(lines[k]) * 2**20), "nvidia-smi memory.free"
    except (OSError, subprocess.SubprocessError, ValueError, IndexError):
        return None, "unknown"


# ------------------------------------------------------------------ refusals
def check_indices(scene, fp: Footprint) -> None:
    """Refuse counts that int32 indices cannot address (whatever the memory)."""
    if fp.n > I32_MAX:
        raise UsageError(f"{scene.path}: {fp.n:.4g} particles: more than the 2^31 - 1 that int32 particle indices"
                         f" address (use a coarser dx)")
    g = fp.grid
    if g.n_cells > I32_MAX:
        raise UsageError(f"{scene.path}: the neighbour grid would have {' x '.join(str(r) for r in g.res)} ="
                         f" {g.n_cells:.4g} cells (of edge {g.cell:.3g} m over"
                         f" the domain), more than the 2^31 - 1"
                         " that int32 cell indices address (shrink domain.min/max or use a coarser dx)")
    lists = geometry.list_layout(fp.n, scene.dim, scene.dx, scene.derived.radius)
    if lists is not None and fp.n * lists.capacity > I32_MAX:
        raise UsageError(f"{scene.path}: {fp.n:.4g} particles x {lists.capacity} neighbour-list slots: more than the"
                         " 2^31 - 1 entries that int32 list indices address (use a coarser dx)")


def check_fits(scene, fp: Footprint, arch: str = "cpu", max_memory_gb: float | None = None) -> str:
    """Raise UsageError when the run does not fit; return a one-line summary otherwise.
    max_memory_gb replaces the machine's figures (the user's own limit)."""
    check_indices(scene, fp)
    checks = []  # (bytes needed, bytes there, who has them, where the figure comes from)
    if max_memory_gb is not None:
        need = fp.total if arch in CPU_ARCHS else max(fp.host_bytes, fp.device_bytes)
        checks.append((need, int(max_memory_gb * GB), "--max-memory allows {} GB", "--max-memory"))
    else:
        avail, src = available_memory()
        dev, dsrc = gpu_memory(arch)
        if dev is not None:
            checks.append((fp.device_bytes, dev, "this GPU has {} GB available", dsrc))
            if avail is not None:
                checks.append((fp.host_bytes, avail, "this machine has {} GB available", src))
        elif avail is not None:
            # CPU, or a GPU whose memory is not read (Metal shares the host's memory).
            checks.append((fp.total, avail, "this machine has {} GB available", src))
    for need, have, who, _ in checks:
        if need > have:
            cells = f" and {fp.grid.n_cells:.3g} grid cells" if fp.device["grid"] > fp.device["particles"] else ""
            raise UsageError(f"{scene.path}: {fp.n} particles{cells} need about {_gb(need)} GB;"
                             f" {who.format(_gb(have))} (raise with --max-memory GB or use a coarser dx)")
    if not checks:
        return f"needs about {_gb(fp.total)} GB; the memory available here is unknown (not checked)"
    need, have, _, src = checks[0]
    return f"needs about {_gb(need)} GB of {_gb(have)} GB available ({src})"


# ------------------------------------------------------------------ disk
def series_columns(scene) -> int:
    """Columns of series.csv (tisph.run.output.series_columns)."""
    return len(output.series_columns(scene))


@dataclass
class Outputs:
    until: float
    series_rows: int
    probes_rows: int
    csv_bytes: int
    snapshots: int  # 0 without --snapshots
    snapshot_bytes: int  # one, uncompressed (an upper bound of the npz)
    frames: int
    video_bytes: int

    @property
    def total_bytes(self) -> int:
        return self.csv_bytes + self.snapshots * self.snapshot_bytes + self.video_bytes


def outputs(scene, fp: Footprint, until: float | None = None, snapshots: float | None = None,
            video: tuple | None = None) -> Outputs:
    """Rows, snapshots and frames a run to `until` writes (video = (path, fps, (W, H)))."""
    until = scene.end_time if until is None else float(until)
    rows = event_count(scene.output.interval, until)
    prows = rows * len(scene.output.track)
    csv_bytes = rows * series_columns(scene) * CSV_VALUE_BYTES + prows * (2 + 3 * scene.dim) * CSV_VALUE_BYTES
    nsnap = event_count(snapshots, until) if snapshots else 0
    frames, vbytes = 0, 0
    if video is not None:
        path, fps, (w, h) = video
        frames = frame_count(until, fps)
        vbytes = int(frames * w * h * VIDEO_BYTES_PER_PIXEL.get(Path(path).suffix.lower(), 0.5))
    return Outputs(until, rows, prows, int(csv_bytes), nsnap, fp.snapshot_bytes, frames, vbytes)


def free_disk(path) -> int | None:
    """Free bytes on the file system that holds `path` (or its nearest existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


def output_warnings(scene, o: Outputs, out=None) -> list[str]:
    """Outputs that will swamp the disk or the run, each as one line. Bounds, and why:
    - an output interval below the time step: every row costs a (clipped) step, and below
      1e-3 dt the step clips to zero, so the run only writes rows and never gets far;
    - more than MAX_SERIES_ROWS rows: a row resolves the flow's time scales (the paper's
      gate run has 301); a million is more than any plot or comparison reads, and each
      costs a device reduction and a host read (~1 ms), i.e. a quarter of an hour;
    - more than MAX_OUTPUT_BYTES in all, or more than MAX_DISK_SHARE of the free disk."""
    out_w = []
    d = scene.derived
    if scene.output.interval < d.dt:
        out_w.append(f"output.interval = {scene.output.interval:g} s is shorter than the time step"
                     f" ({d.dt:.3g} s at the start): every row costs a step (below {1e-3 * d.dt:.2g} s the step"
                     f" clips to zero and the run stops advancing); {o.series_rows:.3g} rows to t = {o.until:g} s")
    elif o.series_rows > MAX_SERIES_ROWS:
        out_w.append(f"series.csv will get {o.series_rows:.3g} rows (output.interval = {scene.output.interval:g} s"
                     f" over {o.until:g} s), more than {MAX_SERIES_ROWS:.0e}")
    free = free_disk(out) if out is not None else None
    if o.total_bytes > MAX_OUTPUT_BYTES or (free is not None and o.total_bytes > MAX_DISK_SHARE * free):
        where = f" of the {size(free)} free at {out}" if free is not None else ""
        out_w.append(f"the outputs will take about {size(o.total_bytes)}{where}: CSV {size(o.csv_bytes)},"
                     f" snapshots {o.snapshots} x {size(o.snapshot_bytes)}, video {size(o.video_bytes)}")
    return out_w


def describe_outputs(o: Outputs) -> list[str]:
    lines = [f"series.csv {o.series_rows} rows, probes.csv {o.probes_rows} rows (about {o.csv_bytes / 1e6:.3g} MB)",
             f"snapshot {o.snapshot_bytes / 1e6:.3g} MB each (uncompressed)"
             + (f", {o.snapshots} of them" if o.snapshots else " (with --snapshots DT: until / DT + 1 of them)")]
    if o.frames:
        lines.append(f"video {o.frames} frames (about {o.video_bytes / 1e6:.3g} MB)")
    return lines
