"""What the enabled effects cost: `tisph bench effects SCENE`.

For each effect of a scene (and its moving bodies), the same scene is built without it;
all variants live in one process, are compiled and warmed up alike, then timed in
interleaved rounds (ti.sync() before every clock read). The share of an effect is
1 - t_without / t_with of the step time. Taichi's kernel profiler, when the runtime was
started with it, also gives the per-kernel time of the full scene.
"""

from __future__ import annotations

import csv
import re
import time
from pathlib import Path

from .scene import Scene, from_dict

TAICHI_INTERNAL = ("snode_reader", "snode_writer", "tensor_to_", "ext_arr_to_", "fill_", "clear_")
FIELDS = ["effect", "kind", "step_ms_with", "step_ms_without", "share_percent", "particles_without"]


def kernel_records() -> list:
    """(name, ms) of every kernel task timed since the last clear (needs kernel_profiler=True)."""
    import taichi as ti

    prog = ti.lang.impl.get_runtime().prog
    ti.sync()
    prog.sync_kernel_profiler()
    prog.update_kernel_profiler()
    return [(r.name, r.kernel_time) for r in prog.get_kernel_profiler_records()]


def clear_kernel_records() -> None:
    import taichi as ti

    ti.profiler.clear_kernel_profiler_info()


def launched_kernels(fn) -> set:
    """Names of the tisph kernels that fn() launches (task suffixes and Taichi's own field
    accessors, snode_reader/writer and numpy copies, removed)."""
    clear_kernel_records()
    fn()
    names = {re.sub(r"_c\d+_\d+_kernel_\d+_\w+$", "", name) for name, _ in kernel_records()}
    return {n for n in names if not n.startswith(TAICHI_INTERNAL)}


def variants(scene: Scene) -> tuple[list[tuple[str, str, Scene]], Scene]:
    """[(effect, kind, scene without it)] for each effect of the scene and for its bodies,
    and the full scene; c0 is pinned to the full scene's value in all of them."""
    raw = dict(scene.raw)
    raw.setdefault("physics", {})
    raw["physics"] = dict(raw["physics"]) | {"c0": scene.derived.c0}
    out = []
    for family, params in scene.effects:
        r = dict(raw)
        r["effects"] = {k: v for k, v in raw.get("effects", {}).items() if k != family}
        out.append((family, dict(params)["kind"], from_dict(r, scene.path, scene.name)))
    if scene.bodies:
        r = {k: v for k, v in raw.items() if k != "body"}
        out.append(("bodies", f"{len(scene.bodies)} moving", from_dict(r, scene.path, scene.name)))
    return out, from_dict(raw, scene.path, scene.name)


def _time_steps(sim, steps: int) -> float:
    import taichi as ti

    ti.sync()
    t0 = time.perf_counter()
    sim.clock[2] = 1e30  # T_STOP far away: no step is clipped
    for _ in range(steps):
        sim.batch_k[None] = 0
        sim._step()
    ti.sync()
    return (time.perf_counter() - t0) / steps


def bench_effects(scene: Scene, steps: int = 200, rounds: int = 3, warmup: int = 20) -> list[dict]:
    """Step time of the scene with all its effects and without each one (ms), min over rounds."""
    from .solver import Simulation

    rest, full = variants(scene)
    sims = {"all": Simulation(full)} | {name: Simulation(s) for name, _, s in rest}
    for sim in sims.values():
        sim.warmup()
        _time_steps(sim, warmup)
    best = {name: float("inf") for name in sims}
    for _ in range(rounds):
        for name, sim in sims.items():
            best[name] = min(best[name], _time_steps(sim, steps))
    t_all = best["all"] * 1e3
    rows = [{"effect": "all", "kind": "", "step_ms_with": t_all, "step_ms_without": t_all, "share_percent": 100.0,
             "particles_without": sims["all"].N}]
    for name, kind, _ in rest:
        t_wo = best[name] * 1e3
        rows.append({"effect": name, "kind": kind, "step_ms_with": t_all, "step_ms_without": t_wo,
                     "share_percent": 100.0 * (1.0 - t_wo / t_all), "particles_without": sims[name].N})
    for sim in sims.values():
        sim.close()
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| effect | kind | step with (ms) | step without (ms) | share of the step | particles without |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        share = "—" if r["effect"] == "all" else f"{r['share_percent']:.1f} %"
        lines.append(f"| {r['effect']} | {r['kind']} | {r['step_ms_with']:.3f} | {r['step_ms_without']:.3f} | {share}"
                     f" | {r['particles_without']} |")
    return "\n".join(lines)


def write_csv(rows: list[dict], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    tmp.replace(path)
