"""Mutation check: every deliberate break of the solver below must turn at least one test red.

    python tests/mutation_check.py               # all mutations, table on stdout
    python tests/mutation_check.py --list        # names only
    python tests/mutation_check.py --only pressure_sign,wall_acceleration --out table.md

Each mutation is a text substitution in a COPY of the project (tisph/, tests/, assets/ and
pyproject.toml in a temporary folder), applied exactly once: if the text is not found
exactly once the script stops, so a refactor that moves the code shows up here instead of
a mutation that silently mutates nothing. pytest then runs the mutation's tests in the
copy (tests/conftest.py puts the copy's root first on sys.path, so the copy's tisph is
the one imported) and the table lists, per mutation, the tests that failed. The
unmutated copy is run first on the union of the tests: they must all pass.
`tests/test_mutations.py` (marked slow) runs this script and requires every mutation
to be caught. The Taichi offline cache of the copies is shared ($TISPH_CACHE_DIR, or a
folder in the system temp dir): the cache key is the compiled IR, so a mutated kernel
never hits an unmutated entry.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

OPS = "tests/test_operators.py"
PHYS = "tests/test_physics.py"
RELAX = f"{PHYS}::test_hydrostatic_pressure_builds_up_from_zero"
ADAMI = f"{PHYS}::test_adami_wall_pressure_with_an_accelerating_floor"
COUETTE = "tests/test_effects.py::test_laminar_viscosity_couette_decay_rate"
AV_SHEAR = "tests/test_effects.py::test_artificial_viscosity_shear_decay_rate"
RESTART = "tests/test_stability.py"
DETERMINISTIC = "tests/test_stability.py::test_deterministic_runs_above_the_serial_limit_are_bitwise_equal"


@dataclass(frozen=True)
class Mutation:
    name: str
    what: str
    edits: tuple  # ((file, old, new), ...), each old found exactly once in its file
    tests: tuple  # pytest node ids run against the mutated copy


MUTATIONS = (
    Mutation("pressure_sign", "momentum eqs. (13)/(14): the pressure term's sign flipped",
             (("tisph/sph/equations.py", "return -self.c.m * self.pressure.coef(i, j, self.momentum_form) * gw",
               "return self.c.m * self.pressure.coef(i, j, self.momentum_form) * gw"),),
             (OPS, RELAX, ADAMI)),
    Mutation("wall_pressure_term", "Adami eq. (27): the (g - a_w) . sum rho r W term dropped",
             (("tisph/sph/walls.py", "pw = ti.max((acc[0] + s) / acc[1], 0.0)", "pw = ti.max(acc[0] / acc[1], 0.0)"),),
             (RELAX, ADAMI)),
    Mutation("wall_acceleration", "Adami eq. (27): the wall's acceleration a_w left out",
             (("tisph/sph/walls.py", "a_w = self.bodies.acceleration(i, f.body_id)",
               "a_w = ti.Vector.zero(ti.f32, c.dim)"),),
             (ADAMI,)),
    Mutation("artificial_viscosity_x2", "Monaghan (1992) viscosity: alpha doubled inside the pair term",
             (("tisph/sph/effects.py", "pi_ij = (-self.alpha_live[None] * c.c0 * mu + self.beta * mu * mu) / (0.5",
               "pi_ij = (-2.0 * self.alpha_live[None] * c.c0 * mu + self.beta * mu * mu) / (0.5"),),
             (AV_SHEAR, RELAX)),
    Mutation("laminar_viscosity_x2", "Morris (1997) viscosity: nu doubled inside the pair term",
             (("tisph/sph/effects.py", "coef = c.m * self.nu * (rho_i + rho_j)",
               "coef = 2.0 * c.m * self.nu * (rho_i + rho_j)"),),
             (COUETTE,)),
    Mutation("continuity_sign", "continuity eq. (10): the sign of d rho/dt flipped",
             (("tisph/sph/equations.py", "ret[c.dim] += c.m * (f.v[i] - f.v[j]).dot(gw)",
               "ret[c.dim] -= c.m * (f.v[i] - f.v[j]).dot(gw)"),),
             (OPS, RELAX)),
    Mutation("frozen_density", "continuity density never updated (a frozen pressure)",
             (("tisph/sph/integrator.py", "f.rho[i] += 0.5 * dt * f.drho[i]", "f.rho[i] += 0.0 * dt * f.drho[i]"),
              ("tisph/sph/integrator.py", "f.rho[i] = f.rho_prev[i] + dt * f.drho[i]",
               "f.rho[i] = f.rho_prev[i] + 0.0 * dt * f.drho[i]")),
             (RELAX, ADAMI)),
    Mutation("shepard_unnormalised", "Shepard eq. (12): the normalisation sum_j m/rho_j W dropped",
             (("tisph/sph/equations.py", "f.rho_prev[i] = acc[0] / acc[1]", "f.rho_prev[i] = acc[0]"),),
             (OPS,)),
    Mutation("kernel_alpha_10pc", "cubic spline eq. (9): the 2D normalisation alpha 10 % high",
             (("tisph/sph/kernel.py", "2: 10.0 / (7.0 * math.pi)", "2: 1.1 * 10.0 / (7.0 * math.pi)"),),
             (OPS, "tests/test_kernel.py")),
    Mutation("rho_product_form", "momentum eq. (13): rho_i rho_i instead of rho_i rho_j",
             (("tisph/sph/equations.py", "coef = (f.p[i] + f.p[j]) / (f.rho[i] * f.rho[j])",
               "coef = (f.p[i] + f.p[j]) / (f.rho[i] * f.rho[i])"),),
             (OPS,)),
    Mutation("eos_gamma", "Tait EOS: exponent gamma - 0.5",
             (("tisph/sph/eos.py", "p = self.B * (ti.pow(rho / self.rho0, self.gamma) - 1.0)",
               "p = self.B * (ti.pow(rho / self.rho0, self.gamma - 0.5) - 1.0)"),),
             (OPS, RELAX)),
    Mutation("warmup_without_restore", "warmup() puts back only the rates and the clock (the restart bugs)",
             (("tisph/sph/simulation.py", "        self.restore(keep)\n        ti.sync()",
               "        self.particles.write({\"a\": keep[\"a\"], \"drho\": keep[\"drho\"]})\n"
               "        self._restore_clock(keep)\n        ti.sync()"),),
             (RESTART,)),
    Mutation("deterministic_ignored", "--deterministic does not serialise the counting sort",
             (("tisph/sph/simulation.py", "serial_count=self.deterministic, n_fluid=c.nf,",
               "serial_count=False, n_fluid=c.nf,"),),
             (DETERMINISTIC,)),
    Mutation("guard_off", "the non-penetration guard does nothing",
             (("tisph/sph/integrator.py", "                e.post_correct(i, dt)\n            self.walls.keep_out_of_solids(i)",
               "                e.post_correct(i, dt)\n            pass"),),
             ("tests/test_hard_cases.py::test_guard_puts_centres_back",)),
)


def copy_project(dest: Path) -> None:
    for name in ("tisph", "tests", "assets"):
        shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    shutil.copy2(ROOT / "pyproject.toml", dest / "pyproject.toml")


def apply(dest: Path, m: Mutation) -> None:
    for file, old, new in m.edits:
        path = dest / file
        text = path.read_text()
        n = text.count(old)
        if n != 1:
            raise SystemExit(f"mutation {m.name}: {file}: the text to mutate occurs {n} times (must be once): {old!r}")
        path.write_text(text.replace(old, new))


def run_tests(dest: Path, tests, cache: str) -> tuple[list[str], list[str], str]:
    """(failed, passed, output tail) of pytest on `tests` in the copy at `dest`."""
    report = dest / "report.xml"
    env = dict(os.environ, TISPH_CACHE_DIR=cache, PYTHONDONTWRITEBYTECODE="1", TISPH_MUTATION_ROOT=str(dest))
    env.pop("PYTHONPATH", None)
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "", "-p", "no:cacheprovider", f"--junitxml={report}", *tests]
    res = subprocess.run(cmd, cwd=dest, env=env, capture_output=True, text=True)
    failed, passed = [], []
    if report.exists():
        for case in ET.parse(report).getroot().iter("testcase"):
            name = f"{case.get('classname', '').replace('.', '/')}.py::{case.get('name')}"
            name = name.replace("tests/", "", 1) if name.startswith("tests/") else name
            bad = case.find("failure") is not None or case.find("error") is not None
            (failed if bad else passed).append(name)
    return failed, passed, (res.stdout + res.stderr)[-3000:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=None, help="comma-separated mutation names")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="also write the table (Markdown) here")
    ap.add_argument("--no-baseline", action="store_true", help="skip the run of the unmutated copy")
    args = ap.parse_args(argv)
    muts = list(MUTATIONS)
    if args.list:
        for m in muts:
            print(f"{m.name}: {m.what}")
        return 0
    if args.only:
        names = set(args.only.split(","))
        unknown = names - {m.name for m in muts}
        if unknown:
            raise SystemExit(f"unknown mutation(s): {', '.join(sorted(unknown))}")
        muts = [m for m in muts if m.name in names]
    cache = os.environ.get("TISPH_CACHE_DIR") or str(Path(tempfile.gettempdir()) / "tisph-mutation-cache")
    rows, missed = [], []
    with tempfile.TemporaryDirectory(prefix="tisph-mut-") as tmp:
        if not args.no_baseline:
            base = Path(tmp) / "baseline"
            copy_project(base)
            tests = sorted({t for m in muts for t in m.tests})
            failed, passed, tail = run_tests(base, tests, cache)
            print(f"baseline: {len(passed)} passed, {len(failed)} failed", flush=True)
            if failed or not passed:
                print(tail)
                raise SystemExit(f"the unmutated copy fails: {', '.join(failed) or 'no test ran'}")
        for m in muts:
            dest = Path(tmp) / m.name
            copy_project(dest)
            apply(dest, m)
            failed, passed, tail = run_tests(dest, m.tests, cache)
            rows.append((m, failed, passed))
            print(f"{m.name}: {len(failed)} failed, {len(passed)} passed", flush=True)
            if not failed:
                missed.append(m.name)
            shutil.rmtree(dest, ignore_errors=True)
    lines = ["| mutation | what | tests that failed | tests that passed |", "|---|---|---|---|"]
    for m, failed, passed in rows:
        lines.append(f"| `{m.name}` | {m.what} | {', '.join(f'`{t}`' for t in failed) or '**none**'} |"
                     f" {', '.join(f'`{t}`' for t in passed) or '-'} |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        args.out.write_text(table + "\n")
    if missed:
        print(f"not caught: {', '.join(missed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
