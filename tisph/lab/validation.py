"""Validation metrics: each built-in validation scene's error against its reference.

A *meter* samples a running Simulation at its output times (`sample(sim)`, passed as
`sim.run(on_output=...)`) and reports a dict of metrics (`result()`); `METERS` maps scene
names to meters. Sampling uses small device-side reductions (a column histogram) or
`sim.state()` at output times only, never inside the step loop.

References:
- dam break: Martin & Moyce (1952), Phil. Trans. R. Soc. A 244, 312, n^2 = 1 (square
  column): front Z = x_front/a against T = t sqrt(g/a); residual height H = eta/a at the
  upstream wall against tau = t sqrt(g/a). Data: shared/data/martin_moyce_1952.csv.
- hydrostatic: p = rho0 g (H - y), held 60 sqrt(H/g).
- gate outflow: the free-flow sluice-gate discharge q = Cc a sqrt(2 g (h1 - Cc a)),
  Cc = 0.61 (Bernoulli from the reservoir, approach velocity neglected, to the vena
  contracta of depth Cc a), and Torricelli's efflux speed sqrt(2 g h).
"""



import csv
import json
import math
import os
from pathlib import Path

import numpy as np

from ..sph.particles import Kind
from ..sph.transducer import FILTER_HZ, impulse_between, zero_phase_lowpass

ROOT = Path(__file__).resolve().parent.parent
CC = 0.61  # contraction coefficient of a sharp-edged sluice gate
T_MIN, T_MAX, SHIFT_MAX = 0.8, 3.3, 0.3  # Martin & Moyce comparison window and time shift
FRONT_WINDOW, FRONT_MIN_PARTICLES = 4, 4  # bulk-front rule (see front_from_histogram)


# ------------------------------------------------------------------ reference data
def reference_data_dir() -> Path:
    """The reference-data folder: $TISPH_REFERENCE_DATA, else assets/reference (tisph/data/reference in a wheel)
    (a verbatim copy of the project's shared/data/martin_moyce_1952.csv, sources in its header),
    else shared/data beside a checkout."""
    from ..data import reference_dir

    candidates = [os.environ.get("TISPH_REFERENCE_DATA")] if os.environ.get("TISPH_REFERENCE_DATA") else []
    candidates += [reference_dir(), ROOT / "shared" / "data", ROOT.parent / "shared" / "data"]
    for c in candidates:
        if (Path(c) / "martin_moyce_1952.csv").exists():
            return Path(c)
    raise FileNotFoundError("martin_moyce_1952.csv not found in " + ", ".join(map(str, candidates))
                            + " (set TISPH_REFERENCE_DATA to the folder holding it)")


def reference_table(name: str) -> dict[str, np.ndarray]:
    """Columns of a vendored reference CSV (`#` lines are its header: source, units, ...)."""
    path = reference_data_dir() / name
    lines = [line for line in path.read_text().splitlines() if line and not line.startswith("#")]
    rows = list(csv.reader(lines))
    data = np.array(rows[1:], dtype=float)
    return {k: data[:, i] for i, k in enumerate(rows[0])}


def martin_moyce(quantity: str, n2: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(T, value) rows of the Martin & Moyce (1952) CSV: quantity 'front' (Z) or 'residual_height' (H)."""
    path = reference_data_dir() / "martin_moyce_1952.csv"
    rows = [r for r in csv.DictReader(line for line in path.read_text().splitlines() if not line.startswith("#"))
            if r["quantity"] == quantity and int(r["n2"]) == n2]
    t = np.array([float(r["time_nondim"]) for r in rows])
    v = np.array([float(r["value"]) for r in rows])
    order = np.argsort(t)
    return t[order], v[order]


# ------------------------------------------------------------------ pure metric functions
def front_from_histogram(count: np.ndarray, xmax: np.ndarray, window: int = FRONT_WINDOW,
                         n_min: int = FRONT_MIN_PARTICLES) -> float:
    """Bulk front from a column histogram of fluid particles (bins of width dx along x).

    Rule: the front is the largest particle x in the farthest non-empty bin b whose window
    of bins b-window+1..b holds at least n_min particles. A lone splashed particle (or a
    pair) running ahead of the tongue does not count; a tongue one particle thick over
    `window` spacings does. Returns nan when no bin qualifies.
    """
    c = np.asarray(count, dtype=np.int64)
    run = np.convolve(c, np.ones(window, dtype=np.int64))[: len(c)]  # run[b] = sum c[b-window+1..b]
    ok = np.nonzero((run >= n_min) & (c > 0))[0]
    return float(xmax[ok[-1]]) if len(ok) else math.nan


def column_histogram(x: np.ndarray, lo: float, dx: float, nbins: int):
    """Host twin of FrontMeter's device reduction (for tests): count and max x per bin."""
    b = np.clip(((x - lo) / dx).astype(int), 0, nbins - 1)
    count = np.bincount(b, minlength=nbins)
    xmax = np.full(nbins, -np.inf)
    np.maximum.at(xmax, b, x)
    return count, xmax


def rms_error(t_sim, z_sim, t_ref, z_ref, t_min=T_MIN, t_max=T_MAX, shift: float = 0.0) -> float:
    """RMS of z_sim(t + shift) - z_ref(t) over the reference points with t_min <= t <= t_max.

    z_sim is linearly interpolated; reference points whose shifted time lies outside the
    simulated record are skipped (nan when none is left).
    """
    t_sim, z_sim = np.asarray(t_sim, float), np.asarray(z_sim, float)
    keep = np.isfinite(z_sim)
    t_sim, z_sim = t_sim[keep], z_sim[keep]
    sel = (t_ref >= t_min - 1e-9) & (t_ref <= t_max + 1e-9)
    ts, zr = t_ref[sel] + shift, z_ref[sel]
    inside = (ts >= t_sim.min()) & (ts <= t_sim.max()) if len(t_sim) else np.zeros(len(ts), bool)
    if not np.any(inside):
        return math.nan
    d = np.interp(ts[inside], t_sim, z_sim) - zr[inside]
    return float(np.sqrt(np.mean(d * d)))


def best_shift_rms(t_sim, z_sim, t_ref, z_ref, shift_max=SHIFT_MAX, t_min=T_MIN, t_max=T_MAX):
    """(rms, shift) minimising rms_error over shifts |shift| <= shift_max (grid step 0.005)."""
    best = (math.inf, 0.0)
    for s in np.linspace(-shift_max, shift_max, int(round(2 * shift_max / 0.005)) + 1):
        e = rms_error(t_sim, z_sim, t_ref, z_ref, t_min, t_max, float(s))
        if e < best[0]:
            best = (e, float(s))
    return best if math.isfinite(best[0]) else (math.nan, math.nan)


def sluice_discharge(h1: float, a: float, g: float, cc: float = CC) -> float:
    """Free-flow sluice-gate discharge per unit width q = Cc a sqrt(2 g (h1 - Cc a)) (m^2/s)."""
    return cc * a * math.sqrt(max(0.0, 2.0 * g * (h1 - cc * a)))


def sluice_transfer(law, h1_0: float, length: float, g: float, t_end: float, cc: float = CC,
                    steps: int = 20000) -> float:
    """Fraction of a reservoir (width `length`, depth h1_0) released under a gate whose opening
    is law.evaluate(t)[0], integrating dh1/dt = -q(h1, a(t))/length (free outflow assumed)."""
    h1, dt = h1_0, t_end / steps
    for k in range(steps):
        a = max(0.0, float(law.evaluate((k + 0.5) * dt)[0]))
        h1 -= sluice_discharge(h1, a, g, cc) * dt / length if a > 0 else 0.0
    return 1.0 - h1 / h1_0


def _g(scene) -> float:
    return float(np.linalg.norm(scene.gravity))


# ------------------------------------------------------------------ meters
class FrontMeter:
    """Dam break vs Martin & Moyce (1952), n^2 = 1. Column width a = first fluid block's x extent.

    Per output: a device-side column histogram of fluid x (count and max x per bin of width
    dx, max height per bin) copied to the host (a few hundred numbers). Front Z = (x_front +
    dx/2 - x_wall)/a with x_front from `front_from_histogram` (dx/2: a particle's cell edge);
    residual height = top of the fluid within max(2 dx, 0.05 a) of the upstream wall, + dx/2,
    over a. Metrics: front RMS over 0.8 <= T <= 3.3 without and with the best |dT| <= 0.3;
    residual height at the first reference time (tau = 0.8) and its RMS error over the
    reference points inside the record (tau = 0.8 .. 3.08 for a run to T = 3.6).
    """

    primary = "front_rms_Z"

    def __init__(self, sim):
        s = sim.scene
        f = s.fluids[0]
        self.sim = sim
        self.a = f.max[0] - f.min[0]
        self.x_wall = f.min[0]
        self.g = _g(s)
        self.time_scale = math.sqrt(self.g / self.a)
        self.lo = float(sim.constants.domain_lo[0])
        self.dx = sim.dx
        self.nbins = int(math.ceil((sim.constants.domain_hi[0] - self.lo) / self.dx)) + 1
        self.histogram = _column_histogram(sim, self.nbins, self.lo, self.dx)
        self.T, self.Z, self.H = [], [], []  # for n^2 = 1 the residual height's tau equals T

    @staticmethod
    def default_until(scene) -> float:
        """Time covering T_MAX plus the largest time shift."""
        f = scene.fluids[0]
        return (T_MAX + SHIFT_MAX) / math.sqrt(_g(scene) / (f.max[0] - f.min[0]))

    def sample(self, sim):
        count, xmax, ymax = self.histogram()
        T = sim.t * self.time_scale
        front = front_from_histogram(count, xmax)
        self.T.append(T)
        self.Z.append((front + 0.5 * self.dx - self.x_wall) / self.a)
        strip = int(math.ceil(max(2 * self.dx, 0.05 * self.a) / self.dx))
        b0 = int((self.x_wall - self.lo) / self.dx)
        top = ymax[b0:b0 + strip + 1][count[b0:b0 + strip + 1] > 0]
        self.H.append(((top.max() + 0.5 * self.dx) / self.a) if len(top) else 0.0)

    def result(self) -> dict:
        t_ref, z_ref = martin_moyce("front", 1)
        T, Z = np.array(self.T), np.array(self.Z)
        rms0 = rms_error(T, Z, t_ref, z_ref)
        rms_s, shift = best_shift_rms(T, Z, t_ref, z_ref)
        th, hh = martin_moyce("residual_height", 1)
        H_sim = float(np.interp(th[0], self.T, self.H)) if len(self.T) and self.T[-1] >= th[0] else math.nan
        return {"front_rms_Z": rms0, "front_rms_Z_shifted": rms_s, "front_shift_T": shift,
                "residual_H_at_tau": float(th[0]), "residual_H": H_sim, "residual_H_ref": float(hh[0]),
                "residual_rms_H": rms_error(self.T, self.H, th, hh, t_min=0.0, t_max=math.inf)}

    def close(self):
        self.histogram.tree.destroy()


def _column_histogram(sim, nbins: int, lo: float, dx: float):
    """A device reduction over the fluid of `sim`: per bin of width dx along x, the particle
    count, max x and max height (built on first use; taichi is imported here, not at import)."""
    import taichi as ti

    @ti.data_oriented
    class ColumnHistogram:
        def __init__(self):
            fb = ti.FieldsBuilder()
            self.count, self.xmax, self.ymax = ti.field(ti.i32), ti.field(ti.f32), ti.field(ti.f32)
            fb.dense(ti.i, nbins).place(self.count, self.xmax, self.ymax)
            self.tree = fb.finalize()

        @ti.kernel
        def fill(self, x: ti.template()):
            for b in range(nbins):
                self.count[b] = 0
                self.xmax[b] = -1e30
                self.ymax[b] = -1e30
            for i in range(sim.nf):
                b = ti.min(ti.max(ti.cast((x[i][0] - lo) / dx, ti.i32), 0), nbins - 1)
                ti.atomic_add(self.count[b], 1)
                ti.atomic_max(self.xmax[b], x[i][0])
                ti.atomic_max(self.ymax[b], x[i][sim.dim - 1])

        def __call__(self):
            self.fill(sim.particles.x)
            return self.count.to_numpy(), self.xmax.to_numpy(), self.ymax.to_numpy()

    return ColumnHistogram()


class HydrostaticMeter:
    """Still water held for HOLD = 60 sqrt(H/g) (unless the run's `until` is given) against
    p = rho0 g (H - y), H = initial depth.

    Pressure RMS over fluid particles deeper than DEPTH_DX = 3 dx below the initial surface
    (H - y >= 3 dx: the kernel support, 2.6 dx, lies inside the water), over rho0 g H,
    averaged over the outputs in the last quarter of the run (`sim.state()` there). Max
    spurious speed over every output of the hold (device diagnostic), over sqrt(g H).
    Free-surface drift: change of the median column top (+ dx/2) between t = 0 and the
    end, over H.
    """

    primary = "pressure_rms_rel"
    HOLD = 60.0  # hold time in units of sqrt(H/g)
    DEPTH_DX = 3.0  # pressure compared deeper than this many dx

    def __init__(self, sim):
        s = sim.scene
        f = s.fluids[0]
        self.sim = sim
        self.H = f.max[-1] - f.min[-1]
        self.y0 = f.min[-1]
        self.g = _g(s)
        self.rho0 = s.physics.rho0
        self.until = None
        self.p_rms, self.vmax = [], 0.0
        self.surface0 = self._surface(sim.state())
        self.surface_end = self.surface0

    @classmethod
    def default_until(cls, scene) -> float:
        f = scene.fluids[0]
        return cls.HOLD * math.sqrt((f.max[-1] - f.min[-1]) / _g(scene))

    def _surface(self, st) -> float:
        fl = st["kind"] == Kind.FLUID
        x = st["x"][fl]
        cols = np.round((x[:, 0] - x[:, 0].min()) / self.sim.dx).astype(int)
        tops = np.full(cols.max() + 1, -np.inf)
        np.maximum.at(tops, cols, x[:, -1])
        return float(np.median(tops[np.isfinite(tops)]) + 0.5 * self.sim.dx - self.y0)

    def sample(self, sim):
        self.vmax = max(self.vmax, sim.diagnostics()["max_speed"])
        until = self.until or self.default_until(sim.scene)
        if sim.t >= 0.75 * until - 1e-9:
            st = sim.state()
            fl = st["kind"] == Kind.FLUID
            y = st["x"][fl][:, -1] - self.y0
            band = self.H - y >= self.DEPTH_DX * sim.dx - 1e-9
            p_ref = self.rho0 * self.g * (self.H - y[band])
            err = (st["p"][fl][band] - p_ref) / (self.rho0 * self.g * self.H)
            self.p_rms.append(float(np.sqrt(np.mean(err * err))))
            self.surface_end = self._surface(st)

    def result(self) -> dict:
        return {"pressure_rms_rel": float(np.mean(self.p_rms)) if self.p_rms else math.nan,
                "max_speed_rel": float(self.vmax / math.sqrt(self.g * self.H)),
                "surface_drift_rel": (self.surface_end - self.surface0) / self.H}

    def close(self):
        pass


def first_above(t, p, level) -> float:
    """The first time of the record (t, p) at which p exceeds level (nan if never)."""
    above = np.nonzero(np.asarray(p) > level)[0]
    return float(np.asarray(t)[above[0]]) if len(above) else math.nan


class LobovskyMeter:
    """The dry-bed dam break of Lobovsky et al. (2014) (`dam_break_lobovsky`), in
    t* = t sqrt(g/H) and p / (rho0 g H), H the column height:

    - arrival: the first time the fluid's largest x reaches the far wall - dx/2 (linear
      between outputs), beside TrixiParticles' WCSPH reference runs (instant release);
    - first impact: the first step the 15 mm sensor (S2, the second pressure probe) exceeds
      0.1 rho0 g H, raw, against the same onset of the experiment's sensor-2 median curve
      (`impact_time_error`, the primary metric) and of its 2.5 / 97.5 % curves (the band);
    - peaks of the first impact (before t* = 3.4) at S1 (3 mm) and S2 (15 mm), raw
      (`peak_S1`) and through the sensors' zero-phase low-pass (`peak_S1_filtered`;
      tisph.sph.transducer.FILTER_HZ), against the median and the 2.5 / 97.5 % percentiles of
      ~100 repetitions' peaks (Table 2);
    - the first-impact impulse at S2, the integral of p / (rho0 g H) dt* from the onset to
      t* = 3.4, against the same integral of the sensor-2 median curve from its onset
      (`impulse_S2_error`); S1's beside it (no reference);
    - the front speed for t* > 1 up to the arrival (least squares), against Table 1's 1.56.
    """

    primary = "impact_time_error"
    ONSET = 0.1  # p / (rho0 g H) taken as the start of the impact
    PEAK_UNTIL = 3.4  # t*: the first impact is over (the water runs up the wall)

    def __init__(self, sim):
        s = sim.scene
        self.sim = sim
        self.g = _g(s)
        f = s.fluids[0]
        self.H = f.max[-1] - f.min[-1]
        self.wall_x = s.walls[0].max[0]
        self.rows = []  # (t, front x)

    @staticmethod
    def default_until(scene) -> float:
        return scene.end_time

    def sample(self, sim):
        st = sim.state()
        self.rows.append((sim.t, float(st["x"][st["kind"] == Kind.FLUID, 0].max())))

    def result(self) -> dict:
        ts = math.sqrt(self.H / self.g)
        r = np.array(self.rows, dtype=float)
        tstar, xf = r[:, 0] / ts, r[:, 1]
        target = self.wall_x - 0.5 * self.sim.dx
        hit = np.nonzero(xf >= target)[0]
        arrival = math.nan
        if len(hit):
            k = hit[0]
            arrival = float(tstar[k]) if k == 0 else float(np.interp(target, xf[k - 1:k + 1], tstar[k - 1:k + 1]))
        sel = (tstar >= 1.0) & (tstar <= (arrival if math.isfinite(arrival) else tstar[-1]))
        speed = float(np.polyfit(tstar[sel], xf[sel] / self.H, 1)[0]) if sel.sum() > 3 else math.nan
        out = {"arrival_tstar": arrival, "front_speed": speed,
               "front_speed_ref": float(reference_table("lobovsky2014_front_speed.csv")["v_front_nd"][0])}
        peer = reference_table("trixiparticles_dambreak2d_reference_runs.csv")
        for k in np.nonzero(peer["method"] == 0)[0]:  # WCSPH, instant release, H/dx 40, 80, 400
            out[f"arrival_tstar_peer_{int(peer['H_over_dx'][k])}"] = float(peer["t_arrival_star"][k])
        t, p = self.sim.pressure_history()
        if len(t):
            rgh = self.sim.scene.physics.rho0 * self.g * self.H
            t_star, p_rel = t / ts, p / rgh
            band = reference_table("lobovsky2014_h300_sensor2_band_impact.csv")
            ref = {c: first_above(band["t_star"], band[c], self.ONSET) for c in ("p975", "median", "p025")}
            onset = first_above(t_star, p_rel[:, 1], self.ONSET)
            first = t_star <= self.PEAK_UNTIL
            p_filt = zero_phase_lowpass(t, p_rel)
            stats = reference_table("lobovsky2014_peak_pressure_stats.csv")
            out |= {"impact_tstar": onset, "impact_tstar_ref": ref["median"],
                    "impact_tstar_band_lo": ref["p975"], "impact_tstar_band_hi": ref["p025"],
                    "impact_time_error": abs(onset / ref["median"] - 1.0), "filter_hz": FILTER_HZ}
            for j, sensor in ((0, 1), (1, 2)):
                row = np.nonzero((stats["H_mm"] == 300) & (stats["sensor"] == sensor))[0][0]
                out[f"peak_S{sensor}"] = float(p_rel[first, j].max()) if first.any() else math.nan
                out[f"peak_S{sensor}_filtered"] = float(p_filt[first, j].max()) if first.any() else math.nan
                out[f"peak_S{sensor}_ref"] = float(stats["median_nd"][row])
                out[f"peak_S{sensor}_band_lo"] = float(stats["p025_nd"][row])
                out[f"peak_S{sensor}_band_hi"] = float(stats["p975_nd"][row])
                out[f"impulse_S{sensor}"] = impulse_between(t_star, p_rel[:, j], onset, self.PEAK_UNTIL)
            whole = reference_table("lobovsky2014_h300_sensor2_band.csv")
            out["impulse_S2_ref"] = impulse_between(whole["t_star"], whole["median"],
                                                    first_above(whole["t_star"], whole["median"], self.ONSET),
                                                    self.PEAK_UNTIL)
            out["impulse_S2_error"] = out["impulse_S2"] / out["impulse_S2_ref"] - 1.0
        return out

    def close(self):
        pass


def _side_of(scene, body) -> str:
    """The name under which the diagnostics report the fluid on either side of `body` (it
    must be in the scene's output.sides)."""
    if body.name not in scene.output.sides:
        raise ValueError(f"{scene.path}: output.sides must name the body {body.name!r} (its opening and the fluid"
                         f" on either side are what this scene's metric reads)")
    return body.name


class GateOutflowMeter:
    """Discharge and jet speed under a gate held at a fixed opening a.

    Discharge: fluid particles crossing the gate (diagnostic GATE_right) per unit time times
    dx^2 (2D, per metre of depth) between 40 % and 100 % of the run, against the mean of
    q = Cc a sqrt(2 g (h1 - Cc a)) over the same outputs, h1 = level gauge 0 (upstream).
    Jet speed: mean horizontal velocity of fluid in the box a/2 .. 3a/2 downstream of the
    gate, below the vena contracta depth Cc a (`sim.state()` at outputs), against
    sqrt(2 g (h1 - Cc a)) (Bernoulli to the vena contracta) and Torricelli sqrt(2 g h1).
    """

    primary = "discharge_error"
    T_START = 0.4  # fraction of the run after which the outflow is taken as established

    def __init__(self, sim):
        s = sim.scene
        self.sim = sim
        self.g = _g(s)
        self.gate = s.bodies[0]
        self.side = _side_of(s, self.gate)
        self.rows = []  # (t, fluid right of the gate, h1, a, jet_u)
        self.until = None

    @staticmethod
    def default_until(scene) -> float:
        return scene.end_time

    def sample(self, sim):
        d = sim.diagnostics()
        a = d[f"{self.side}_opening"]
        st = sim.state()
        fl = st["kind"] == Kind.FLUID
        x, v = st["x"][fl], st["v"][fl]
        x_gate = self.gate.max[0]
        box = (x[:, 0] > x_gate + 0.5 * a) & (x[:, 0] < x_gate + 1.5 * a) & (x[:, -1] < self.gate.min[-1] + CC * a)
        jet = float(np.mean(v[box, 0])) if np.any(box) else math.nan
        self.rows.append((sim.t, d[f"{self.side}_right"], d["level_0"], a, jet))

    def result(self) -> dict:
        r = np.array(self.rows, dtype=float)
        t = r[:, 0]
        sel = t >= self.T_START * t[-1] - 1e-9
        t, n_right, h1, a, jet = (r[sel, k] for k in range(5))
        q_sim = (n_right[-1] - n_right[0]) * self.sim.dx ** self.sim.dim / (t[-1] - t[0])
        q_ref = float(np.mean([sluice_discharge(hh, aa, self.g) for hh, aa in zip(h1, a)]))
        u_vc = float(np.mean(np.sqrt(2 * self.g * np.maximum(h1 - CC * a, 0.0))))
        u_tor = float(np.mean(np.sqrt(2 * self.g * h1)))
        u_jet = float(np.nanmean(jet)) if np.any(np.isfinite(jet)) else math.nan
        return {"discharge": q_sim, "discharge_ref": q_ref, "discharge_ratio": q_sim / q_ref,
                "discharge_error": abs(q_sim / q_ref - 1.0),
                "h1_mean": float(np.mean(h1)), "jet_speed": u_jet, "jet_speed_ref": u_vc,
                "jet_speed_torricelli": u_tor, "jet_error": abs(u_jet / u_vc - 1.0)}

    def close(self):
        pass


class GateMeter:
    """The reference gate scene (no experiment): final levels at the two gauges, the share
    of the water right of the gate against the sluice-gate relation integrated over the gate
    law (`sluice_transfer`), the tracked particles' end positions, and the largest density
    error |rho/rho0 - 1| seen at an output (what a lower sound speed costs)."""

    primary = "transfer_error"

    def __init__(self, sim):
        self.sim = sim
        self.side = _side_of(sim.scene, sim.scene.bodies[0])
        self.last = None
        self.density_error = 0.0

    @staticmethod
    def default_until(scene) -> float:
        return scene.end_time

    def sample(self, sim):
        self.last = sim.diagnostics()
        self.density_error = max(self.density_error, float(self.last["max_density_error"]))

    def result(self) -> dict:
        s, d = self.sim.scene, self.last
        f = s.fluids[0]
        moved = d[f"{self.side}_right"] / self.sim.n_fluid
        ref = sluice_transfer(self.sim.bodies.laws[0], f.max[-1] - f.min[-1], s.bodies[0].min[0] - f.min[0], _g(s),
                              self.sim.t)
        out = {"level_left": d.get("level_0", math.nan), "level_right": d.get("level_1", math.nan),
               "moved_fraction": moved, "moved_fraction_ref": ref, "transfer_error": abs(moved / ref - 1.0),
               "max_density_error": self.density_error}
        px, _ = self.sim.probes()
        for n, p in enumerate(px):  # by their place in output.track: the same particle at every dx
            for k, c in enumerate("xyz"[: s.dim]):
                out[f"track{n}_{c}"] = float(p[k])
        return out

    def close(self):
        pass


class BoxImpactMeter:
    """The MARIN dam break against a box (Kleefsman et al. 2005; SPHERIC Test 2) against
    its experiment (reference CSVs `spheric_test2_kleefsman2005_*.csv`, one run, ~1 kHz):

    - water depth at the gauges H1..H4 (output.gauges, in that order; read as the
      experiment's vertical wire probes read it, the wetted length, tisph.sph.probes): RMS of the
      simulated minus the measured depth over 0 <= t <= 2 s, over the column height 0.55 m;
    - P1 (the first pressure sensor, on the box face towards the water): first impact = the
      first time it exceeds 500 Pa, raw (the experiment's onset: 0.393 s), the peak, raw,
      averaged over 5 ms and through the sensors' zero-phase low-pass (`peak_P1_filtered`;
      tisph.sph.transducer.FILTER_HZ; the experiment's: 11.24 kPa raw, 10.62 kPa over 5 ms, 11.11
      kPa filtered alike), and the quasi-static level, the mean over 0.6..1.0 s (3.66 kPa;
      2.85 kPa over 1.0..1.4 s, after the impact's decay). The pressures are every recorded
      step (`Simulation.pressure_history`).
    """

    primary = "gauge_rms_max"
    ONSET_PA = 500.0
    GAUGE_UNTIL = 2.0

    def __init__(self, sim):
        self.sim = sim
        self.T, self.levels = [], []
        self.column = sim.scene.fluids[0].max[-1] - sim.scene.fluids[0].min[-1]

    @staticmethod
    def default_until(scene) -> float:
        return scene.end_time

    def sample(self, sim):
        d = sim.diagnostics()
        self.T.append(sim.t)
        self.levels.append([d[f"level_{k}"] for k in range(len(sim.scene.output.gauges))])

    @staticmethod
    def experiment() -> dict:
        h = reference_table("spheric_test2_kleefsman2005_heights.csv")
        p = reference_table("spheric_test2_kleefsman2005_pressures.csv")
        w = reference_table("spheric_test2_kleefsman2005_impact_window.csv")
        return {"heights": h, "pressures": p, "impact": w}

    def result(self) -> dict:
        t, p = self.sim.pressure_history()
        return self.metrics(self.T, self.levels, t, p[:, 0] if len(t) else p, self.column)

    @classmethod
    def from_run(cls, out) -> dict:
        """The same metrics from a `tisph run` folder's series.csv (level_k columns) and P1's
        record: every step from the run's last snapshot, which carries it (a run with
        --snapshots; tisph.run.output), else pressure.csv's rows (P1 first: p_P1, and its
        filtered column, computed from every step but read at the rows' times); for a long
        run measured after the fact."""
        out = Path(out)
        series = np.genfromtxt(out / "series.csv", delimiter=",", names=True)
        levels = sorted((n for n in series.dtype.names if n.startswith("level_")), key=lambda n: int(n[6:]))
        scene = json.loads((out / "run.json").read_text())["scene"]
        fl = scene["fluid"][0]
        column = fl["max"][-1] - fl["min"][-1]
        T, L = series["t"], np.stack([series[n] for n in levels], axis=1)
        snaps = sorted((out / "snapshots").glob("[0-9]*.npz")) if (out / "snapshots").is_dir() else []
        if snaps:
            with np.load(snaps[-1]) as z:
                if "run.pressure_t" in z and len(z["run.pressure_t"]) and z["run.pressure_t"][-1] >= T[-1] - 1e-6:
                    return cls.metrics(T, L, z["run.pressure_t"], z["run.pressure_p"][:, 0], column)
        pr = np.genfromtxt(out / "pressure.csv", delimiter=",", names=True)
        p1 = pr.dtype.names[1]
        filtered = pr["pf" + p1[1:]] if "pf" + p1[1:] in pr.dtype.names else None
        return cls.metrics(T, L, pr["t"], pr[p1], column, filtered)

    @classmethod
    def metrics(cls, T, levels, t, p1, column, p1_filtered=None) -> dict:
        """Gauge RMS (0..2 s, over the column height), P1's onset, peaks and quasi-static
        levels, each with the experiment's value beside it. p1_filtered: P1 through the
        sensors' low-pass (default: filtered here from t, p1)."""
        ex = cls.experiment()
        out = {}
        T, L = np.asarray(T, float), np.asarray(levels, float)
        h = ex["heights"]
        sel = h["t_s"] <= min(cls.GAUGE_UNTIL, T[-1] if len(T) else 0.0)
        for k in range(min(4, L.shape[1] if L.ndim == 2 else 0)):
            sim_k = np.interp(h["t_s"][sel], T, L[:, k])
            out[f"gauge_rms_H{k + 1}"] = float(np.sqrt(np.mean((sim_k - h[f"H{k + 1}_m"][sel]) ** 2)) / column)
        out["gauge_rms_max"] = max((v for k, v in out.items() if k.startswith("gauge_rms_H")), default=math.nan)
        t, p1 = np.asarray(t, float), np.asarray(p1, float)
        if len(t):
            onset = first_above(t, p1, cls.ONSET_PA)
            w = ex["impact"]
            exp_onset = first_above(w["t_s"], w["P1_Pa"], cls.ONSET_PA)
            win = max(1, int(round(0.005 / max(np.median(np.diff(t)), 1e-9)))) if len(t) > 1 else 1
            ma = np.convolve(p1, np.ones(win) / win, mode="same")
            qs = (t >= 0.6) & (t <= 1.0)
            qs2 = (t >= 1.0) & (t <= 1.4)
            ep = ex["pressures"]
            pf = zero_phase_lowpass(t, p1) if p1_filtered is None else np.asarray(p1_filtered, float)
            out |= {"impact_time": onset, "impact_time_ref": exp_onset, "impact_time_error": onset / exp_onset - 1.0,
                    "peak_P1": float(p1.max()), "peak_P1_ref": float(w["P1_Pa"].max()),
                    "peak_P1_filtered": float(pf.max()), "filter_hz": FILTER_HZ,
                    "peak_P1_filtered_ref": float(zero_phase_lowpass(w["t_s"], w["P1_Pa"]).max()),
                    "peak_P1_5ms": float(ma.max()),
                    "peak_P1_5ms_ref": float(np.convolve(w["P1_Pa"], np.ones(5) / 5, mode="same").max()),
                    "quasi_static_P1": float(p1[qs].mean()) if qs.any() else math.nan,
                    "quasi_static_P1_ref": float(ep["P1_Pa"][(ep["t_s"] >= 0.6) & (ep["t_s"] <= 1.0)].mean()),
                    "late_P1": float(p1[qs2].mean()) if qs2.any() else math.nan,
                    "late_P1_ref": float(ep["P1_Pa"][(ep["t_s"] >= 1.0) & (ep["t_s"] <= 1.4)].mean())}
            out["quasi_static_P1_error"] = out["quasi_static_P1"] / out["quasi_static_P1_ref"] - 1.0
        return out

    def close(self):
        pass


METERS = {"dam_break": FrontMeter, "dam_break_box_3d": BoxImpactMeter, "dam_break_lobovsky": LobovskyMeter, "hydrostatic": HydrostaticMeter, "gate_outflow": GateOutflowMeter,
          "gate": GateMeter}


def meter_for(scene):
    """The meter class for a scene name, or None."""
    return METERS.get(scene.name)
