"""Physics effects that a scene switches on, each a small piece with its own hooks.

A scene names effects under `[effects.<name>]`; an effect that is not named is not
built, not allocated and not compiled. The solver unrolls the enabled effects with
`ti.static` inside its one neighbour loop (hook `pair_acc`) and its per-particle update
(hook `body_acc`), so three pairwise effects still cost one traversal.

Hooks (all optional; the solver looks them up by name). i is a fluid particle, j any
neighbour (fluid or boundary: `sim.kind[j]` tells), x_ij = x_i - x_j, gw = grad_i W_ij:
- `pair_acc(sim, i, j, x_ij, r, gw) -> vec`: acceleration of i due to j.
- `pair_drho(sim, i, j, x_ij, r, gw) -> scalar`: added to d rho_i/dt (continuity only).
- `pair_extra(sim, i, j, x_ij, r, gw) -> ti.Vector(n_extra)` with attribute `n_extra`:
  private sums over the same neighbour loop, handed to `finish_extra(sim, i, sums)`.
- `body_acc(sim, i) -> vec`: a body force per unit mass on i.
- `drift_velocity(sim, i) -> vec`: added to v_i where positions are advanced (XSPH).
- `post_correct(sim, i, dt)`: per-particle update at the end of a step.
- `viscosity(sim) -> float`: kinematic viscosity for the viscous time-step limit (host).
- `initialise(sim)`: host set-up once the fields exist.
Per-particle state comes from `sim.add_particle_field(...)`, scalars that a live window
may change from `sim.add_live_parameter(name, value)`, both called in `__init__`.
"""


import taichi as ti


@ti.data_oriented
class Gravity:
    """Uniform body force g (m/s^2) on every fluid particle."""

    name = "gravity"

    def __init__(self, sim, g):
        self.g = tuple(float(c) for c in g)

    @ti.func
    def body_acc(self, sim: ti.template(), i):
        return ti.Vector(self.g, dt=ti.f32)


@ti.data_oriented
class ArtificialViscosity:
    """Monaghan (1992) artificial viscosity, Annu. Rev. Astron. Astrophys. 30, eq. (4.1):

    Pi_ij = (-alpha c0 mu_ij + beta mu_ij^2) / rho_bar_ij for v_ij . x_ij < 0, else 0,
    mu_ij = h v_ij . x_ij / (r^2 + 0.01 h^2); dv_i/dt += -sum_j m_j Pi_ij grad_i W_ij.
    It stands for the viscous stress tau of the paper's eqs. (13)/(14). Against walls,
    v_j is the wall's prescribed velocity.
    """

    name = "artificial_viscosity"

    def __init__(self, sim, alpha, beta):
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.alpha_live = sim.add_live_parameter("artificial_viscosity.alpha", self.alpha)

    @ti.func
    def pair_acc(self, sim: ti.template(), i, j, xij, r, gw):
        out = ti.Vector.zero(ti.f32, sim.dim)
        vr = (sim.v[i] - sim.v[j]).dot(xij)
        if vr < 0.0:
            mu = sim.h * vr / (r * r + 0.01 * sim.h * sim.h)
            rho_bar = 0.5 * (sim.rho[i] + sim.rho[j])
            pi_ij = (-self.alpha_live[None] * sim.c0 * mu + self.beta * mu * mu) / rho_bar
            out = -sim.m * pi_ij * gw
        return out

    def viscosity(self, sim) -> float:
        """Equivalent kinematic viscosity alpha h c0 / (2 (dim + 2)) (Monaghan 2005)."""
        return self.alpha * sim.h * sim.c0 / (2.0 * (sim.dim + 2))


REGISTRY = {"gravity": Gravity, "artificial_viscosity": ArtificialViscosity}


def build(scene, sim) -> list:
    """Instantiate the effects the scene names, in file order."""
    return [REGISTRY[name](sim, **dict(params)) for name, params in scene.effects]
