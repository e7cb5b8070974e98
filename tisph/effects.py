"""Physics effects that a scene switches on, each a small piece with its own hooks.

A scene enables an effect with a table `[effects.<family>]` holding a string `kind`
(declared once in `tisph.scene.EFFECTS`); an effect that is not named is not built, not
allocated and not compiled. The solver unrolls the enabled effects with `ti.static`
inside its one neighbour loop (hooks `pair_*`) and its per-particle updates, so three
pairwise effects still cost one traversal, and the step is specialised once per scene.

Hooks (all optional; the solver looks them up by name). i is a fluid particle, j any
neighbour (fluid when j < sim.nf, else boundary; bodies from sim.nbody0 on), x_ij = x_i - x_j, gw = grad_i W_ij:
- `pair_acc(sim, i, j, x_ij, r, gw) -> vec`: acceleration of i due to j.
- `pair_drho(sim, i, j, x_ij, r, gw) -> scalar`: added to d rho_i/dt (continuity only).
- `pair_extra(sim, i, j, x_ij, r, gw) -> ti.Vector(n_extra)` with attribute `n_extra`:
  private sums over the same neighbour loop, handed to `finish_extra(sim, i, sums)`.
- `body_acc(sim, i) -> vec`: a body force per unit mass on i.
- `drift_velocity(sim, i) -> vec`: added to v_i where positions are advanced (XSPH).
- `post_correct(sim, i, dt)`: per-particle update at the end of a step.
- `absorb(sim, i, q)`: specific energy q (J/kg) that the non-penetration guard removed
  from i's motion (an inelastic stop), for the energy balance.
- `viscosity(sim) -> float`: kinematic viscosity for the viscous time-step limit (host).
- `diagnostics(sim, d) -> dict`: columns added to `sim.diagnostics()` (host, per output).
- `initialise(sim)`: host set-up once the fields exist.
Per-particle state comes from `sim.add_particle_field(...)`, single values from
`sim.add_scalar_field()`, scalars that a live window may change from
`sim.add_live_parameter(name, value)`, all called in `__init__`.
"""


import taichi as ti



@ti.data_oriented
class Gravity:
    """Uniform body force g (m/s^2) on every fluid particle (the `g` of eqs. 13/14)."""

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

    @staticmethod
    def kinematic_viscosity(params: dict, h: float, c0: float, dim: int) -> float:
        """Equivalent kinematic viscosity alpha h c0 / (2 (dim + 2)) (Monaghan 2005, eq. 6.18)."""
        return params["alpha"] * h * c0 / (2.0 * (dim + 2))

    def viscosity(self, sim) -> float:
        return self.kinematic_viscosity({"alpha": self.alpha}, sim.h, sim.c0, sim.dim)


@ti.data_oriented
class LaminarViscosity:
    """Laminar viscosity of Morris, Fox & Zhu (1997), J. Comput. Phys. 136, eq. (8):

    dv_i/dt += sum_j m_j (mu_i + mu_j) x_ij . grad_i W_ij / (rho_i rho_j (r^2 + 0.01 h^2)) v_ij,
    with mu = rho nu. Against walls v_j is the wall's prescribed velocity (no slip at the
    prescribed velocity; Adami 2012's extrapolated wall velocity is not used). Its
    time-step limit is dt <= 0.125 h^2 / nu (Morris 1997, eq. 27), through `viscosity()`.
    """

    name = "laminar_viscosity"

    def __init__(self, sim, nu):
        self.nu = float(nu)

    @ti.func
    def pair_acc(self, sim: ti.template(), i, j, xij, r, gw):
        rho_i, rho_j = sim.rho[i], sim.rho[j]
        coef = sim.m * self.nu * (rho_i + rho_j) / (rho_i * rho_j) * xij.dot(gw) / (r * r + 0.01 * sim.h * sim.h)
        return coef * (sim.v[i] - sim.v[j])

    @staticmethod
    def kinematic_viscosity(params: dict, h: float, c0: float, dim: int) -> float:
        return params["nu"]

    def viscosity(self, sim) -> float:
        return self.nu


@ti.data_oriented
class DensityDiffusion:
    """delta-SPH density diffusion added to the continuity equation (10):

    d rho_i/dt += delta h c0 sum_j psi_ij . grad_i W_ij m_j/rho_j,
    psi_ij = 2 (rho_j - rho_i) x_ji / (r^2 + 0.01 h^2)  (Molteni & Colagrossi 2009,
    Comput. Phys. Commun. 180, eq. (8)). The hydrostatically consistent variant of
    Fourtakas et al. (2019), Comput. Fluids 190, eq. (9), diffuses only the dynamic part:
    rho_j - rho_i is replaced by (rho_j - rho_i) - rho^H_ji with
    rho^H_ji = rho0 ((1 + rho0 g . x_ji / B)^(1/gamma) - 1), so still water is not
    disturbed. Fluid neighbours only (walls carry no diffusive flux).
    """

    name = "density_diffusion"

    def __init__(self, sim, delta, hydrostatic: bool):
        self.delta = float(delta)
        self.hydrostatic = bool(hydrostatic)

    @ti.func
    def pair_drho(self, sim: ti.template(), i, j, xij, r, gw):
        out = 0.0
        if j < sim.nf:  # fluid (particles are stored fluid first)
            drho = sim.rho[j] - sim.rho[i]
            if ti.static(self.hydrostatic):
                g_xji = -ti.Vector(sim.g, dt=ti.f32).dot(xij)
                drho -= sim.rho0 * (ti.pow(1.0 + sim.rho0 * g_xji / sim.B, 1.0 / sim.gamma) - 1.0)
            psi_gw = -2.0 * drho * xij.dot(gw) / (r * r + 0.01 * sim.h * sim.h)
            out = self.delta * sim.h * sim.c0 * psi_gw * sim.m / sim.rho[j]
        return out


@ti.data_oriented
class InternalEnergy:
    """Specific internal energy e_i (J/kg), the paper's energy equation (15) or (16):

    de_i/dt = 1/2 sum_j m_j C_ij v_ij . grad_i W_ij + viscous heating, with
    C_ij = (p_i + p_j)/(rho_i rho_j) (eq. 15, kind rho_product) or
    p_i/rho_i^2 + p_j/rho_j^2 (eq. 16, kind rho_squared). The heating is the work of the
    enabled pairwise forces a_ij (viscosities, tensile correction): -1/2 a_ij . v_ij, which
    for artificial viscosity is the standard 1/2 sum_j m_j Pi_ij v_ij . grad_i W_ij
    (Monaghan 1992, eq. 4.2) and for laminar viscosity the SPH pair form of
    mu/(2 rho) eps:eps. A boundary particle stores no energy, so against walls and bodies
    the whole pair term (factor 1 instead of 1/2) goes to i; with C_ij the momentum
    equation's own form, kinetic + potential + internal energy is then conserved exactly
    in the semi-discrete sense, up to the work of moving bodies.
    """

    name = "energy"
    n_extra = 1

    def __init__(self, sim, form: str):
        self.form = form
        self.e = sim.add_particle_field()
        self.de = sim.add_particle_field()
        self.total = sim.add_scalar_field()

    @ti.func
    def pair_extra(self, sim: ti.template(), i, j, xij, r, gw):
        vij = sim.v[i] - sim.v[j]
        w = 0.5
        if j >= sim.nf:  # a boundary particle (stored after the fluid)
            w = 1.0
        de = sim.m * sim.pressure_coef(i, j, self.form) * vij.dot(gw)
        for e in ti.static(sim.fx_pair_acc):
            de -= e.pair_acc(sim, i, j, xij, r, gw).dot(vij)
        return ti.Vector([w * de])

    @ti.func
    def finish_extra(self, sim: ti.template(), i, sums):
        self.de[i] = sums[0]

    @ti.func
    def post_correct(self, sim: ti.template(), i, dt):
        self.e[i] += dt * self.de[i]

    @ti.func
    def absorb(self, sim: ti.template(), i, q):
        """Heat from the non-penetration guard's inelastic stop (J/kg)."""
        self.e[i] += q

    @ti.kernel
    def internal_energy_sum(self, sim: ti.template()):
        self.total[None] = 0.0
        for i in range(sim.nf):
            self.total[None] += sim.m * self.e[i]

    def diagnostics(self, sim, d: dict) -> dict:
        self.internal_energy_sum(sim)
        u = float(self.total[None])
        return {"internal_energy": u, "total_energy": d["mechanical_energy"] + u}


@ti.data_oriented
class TensileCorrection:
    """Artificial stress against the tensile instability, Monaghan (2000), J. Comput.
    Phys. 159, 290 (Sect. 3-4): dv_i/dt += -sum_j m_j (R_i + R_j) f_ij^n grad_i W_ij,
    f_ij = W(r_ij)/W(dx), R_i = epsilon |p_i|/rho_i^2 where p_i < 0 (tension), else 0.
    Fluid pairs only (fluid tension is not applied against walls anyway).
    """

    name = "tensile_correction"

    def __init__(self, sim, epsilon, n):
        self.epsilon = float(epsilon)
        self.n = float(n)
        self.w_dx = float(sim.kernel.W_host(sim.dx))

    @ti.func
    def stress(self, sim: ti.template(), k):
        return self.epsilon * ti.max(-sim.p[k], 0.0) / (sim.rho[k] * sim.rho[k])

    @ti.func
    def pair_acc(self, sim: ti.template(), i, j, xij, r, gw):
        out = ti.Vector.zero(ti.f32, sim.dim)
        if j < sim.nf:  # fluid (particles are stored fluid first)
            f = sim.kernel.W(r) / self.w_dx
            out = -sim.m * (self.stress(sim, i) + self.stress(sim, j)) * ti.pow(f, self.n) * gw
        return out


@ti.data_oriented
class XSPH:
    """XSPH velocity smoothing, Monaghan (1989), J. Comput. Phys. 82, eq. (2.6): particles
    move with v_i + epsilon sum_j m_j/rho_bar_ij (v_j - v_i) W_ij (fluid neighbours); the
    momentum equation still uses v_i. Computed in the force pass, applied in the drifts.
    """

    name = "xsph"

    def __init__(self, sim, epsilon):
        self.epsilon = float(epsilon)
        self.n_extra = sim.dim
        self.dv = sim.add_particle_field(n=sim.dim)

    @ti.func
    def pair_extra(self, sim: ti.template(), i, j, xij, r, gw):
        out = ti.Vector.zero(ti.f32, sim.dim)
        if j < sim.nf:  # fluid (particles are stored fluid first)
            out = sim.m / (0.5 * (sim.rho[i] + sim.rho[j])) * sim.kernel.W(r) * (sim.v[j] - sim.v[i])
        return out

    @ti.func
    def finish_extra(self, sim: ti.template(), i, sums):
        self.dv[i] = self.epsilon * sums

    @ti.func
    def drift_velocity(self, sim: ti.template(), i):
        return self.dv[i]


# (family, kind) -> (class, fixed keyword arguments); the families and kinds are declared
# with their parameters in tisph.scene.EFFECTS.
REGISTRY = {
    ("gravity", "uniform"): (Gravity, {}),
    ("artificial_viscosity", "monaghan1992"): (ArtificialViscosity, {}),
    ("laminar_viscosity", "morris1997"): (LaminarViscosity, {}),
    ("density_diffusion", "molteni_colagrossi"): (DensityDiffusion, {"hydrostatic": False}),
    ("density_diffusion", "fourtakas"): (DensityDiffusion, {"hydrostatic": True}),
    ("energy", "rho_product"): (InternalEnergy, {"form": "rho_product"}),
    ("energy", "rho_squared"): (InternalEnergy, {"form": "rho_squared"}),
    ("tensile_correction", "monaghan2000"): (TensileCorrection, {}),
    ("xsph", "monaghan1989"): (XSPH, {}),
}


def _split(params) -> tuple[str, dict]:
    p = dict(params)
    return p.pop("kind"), p


def build(scene, sim) -> list:
    """Instantiate the effects the scene names, in file order."""
    out = []
    for family, params in scene.effects:
        kind, p = _split(params)
        cls, fixed = REGISTRY[(family, kind)]
        out.append(cls(sim, **p, **fixed))
    return out


def scene_viscosity(scene, h: float, c0: float) -> float:
    """Sum of the enabled viscosities' kinematic viscosity (m^2/s), for the dt limit."""
    nu = 0.0
    for family, params in scene.effects:
        kind, p = _split(params)
        cls = REGISTRY[(family, kind)][0]
        if hasattr(cls, "kinematic_viscosity"):
            nu += cls.kinematic_viscosity(p, h, c0, scene.dim)
    return nu
