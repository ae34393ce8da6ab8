"""Forward models of the joint fit (md.analysis.joint): the density P(u_y, u_z) of the fluctuation
velocity, integrated over square 2D bins, for named hypotheses.

Every model density is shifted to zero mean (the MD histogram is of u = v - slab mean), so in
velocity units (m = 1) ``f_u(u) = kappa^2 F(kappa u + <q>)`` with F the density in q = kappa p;
its cusp (q = 0, where exp(-|q|) is not smooth) sits at u = -<q>/kappa.

Bin integrals (:func:`bin_integrals`): tensor Gauss-Legendre in each bin; in the bins around the
cusp the square is split into the four triangles with apex at the cusp (signed, so the cusp may
lie outside the bin) and each triangle is mapped to the unit square by the Duffy transform, in
which exp(-|q|) is smooth.
"""

from __future__ import annotations

import math

import numpy as np

from md.analysis.models import FEMModel, central_tensor, raw_tensor, rotate_tensor
from powdershear import ParameterError, check_int

__all__ = ["JointModel", "FirstOrderJoint", "FEMJoint", "LiquidMixture", "JOINT_MODELS", "joint_model",
           "bin_integrals",
           "sample_first_order", "first_order_density_q"]

# polar rule of the first-order moments (exact for exp(-q) q^k, k <= 12, and trig degree < 64) and
# of its negative mass (min(f, 0) is not smooth: a finer rule)
_QX, _QW = np.polynomial.legendre.leggauss(8)


def _polar_rule(qmax: float, panels: int, nphi: int):
    e = np.linspace(0.0, qmax, panels + 1)
    half, mid = 0.5 * np.diff(e), 0.5 * (e[1:] + e[:-1])
    q = (mid[:, None] + half[:, None] * _QX).ravel()
    wq = (half[:, None] * _QW).ravel()
    phi = 2 * np.pi * np.arange(nphi) / nphi
    Q, P = np.meshgrid(q, phi, indexing="ij")
    W = (wq * q)[:, None] * np.full(nphi, 2 * np.pi / nphi)[None, :]
    return Q.ravel() * np.cos(P.ravel()), Q.ravel() * np.sin(P.ravel()), W.ravel()


_MOM_RULE = _polar_rule(60.0, 40, 64)
_NEG_RULE = _polar_rule(60.0, 120, 512)


# ------------------------------------------------------------------------------------------
# bin integrals
# ------------------------------------------------------------------------------------------
def _duffy_nodes(y0, y1, z0, z1, c, m: int):
    """Nodes (..., 4 edges, 2 pieces, m, m, 2) and signed weights of the integral over the
    rectangles [y0, y1] x [z0, z1] (arrays of one shape) as four Duffy triangles with apex c.

    Triangle (c, V_i, V_i+1) is c + s (V_i - c + t (V_i+1 - V_i)), s, t in [0, 1], Jacobian
    s cross(V_i - c, V_i+1 - V_i): signed, so the four sum to the rectangle wherever c is. The t
    range is split at the foot of the perpendicular from c, where |q| is not smooth in t."""
    x, w = np.polynomial.legendre.leggauss(m)
    s, ws = 0.5 * (x + 1), 0.5 * w
    y0, y1, z0, z1 = (np.asarray(v, float)[..., None] for v in (y0, y1, z0, z1))
    V = np.stack([np.stack([y0, z0], -1), np.stack([y1, z0], -1), np.stack([y1, z1], -1),
                  np.stack([y0, z1], -1)], -2)[..., 0, :, :]  # (..., 4, 2)
    a = V
    e = np.roll(V, -1, axis=-2) - V
    d0 = a - c
    cross = d0[..., 0] * e[..., 1] - d0[..., 1] * e[..., 0]  # (..., 4)
    t0 = np.clip(-np.sum(d0 * e, -1) / np.sum(e * e, -1), 0.0, 1.0)
    ta = np.stack([np.zeros_like(t0), t0], -1)  # (..., 4, 2)
    tb = np.stack([t0, np.ones_like(t0)], -1)
    t = ta[..., None] + (tb - ta)[..., None] * s  # (..., 4, 2, m) (t index)
    wt = (tb - ta)[..., None] * ws
    d = d0[..., None, None, :] + t[..., None] * e[..., None, None, :]  # (..., 4, 2, m_t, 2)
    p = c + s[:, None, None] * d[..., None, :, :]  # (..., 4, 2, m_s, m_t, 2)
    W = (ws * s)[:, None] * wt[..., None, :] * cross[..., None, None, None]
    return p, W


def bin_integrals(f, edges, cusp=None, points: int = 4, near: int = 2, cusp_points: int = 8) -> np.ndarray:
    """P[i, j] = int over [e_i, e_i+1] x [e_j, e_j+1] of f(u_y, u_z) (f vectorised, broadcasting).

    Tensor Gauss-Legendre with ``points`` per axis and bin; bins within ``near`` of the bin
    holding ``cusp`` (a point where f is continuous but not smooth) use Duffy triangles with apex
    at the cusp and ``cusp_points`` per axis (module docstring)."""
    e = np.asarray(edges, float)
    B = len(e) - 1
    x, w = np.polynomial.legendre.leggauss(check_int("points", points, 1, 32))
    half, mid = 0.5 * np.diff(e), 0.5 * (e[1:] + e[:-1])
    nodes = (mid[:, None] + half[:, None] * x).ravel()
    wts = (half[:, None] * w).ravel()
    F = f(nodes[:, None], nodes[None, :]) * np.outer(wts, wts)
    n = len(x)
    P = F.reshape(B, n, B, n).sum(axis=(1, 3))
    if cusp is None:
        return P
    c = np.asarray(cusp, float)
    iy = int(np.clip(np.searchsorted(e, c[0], side="right") - 1, 0, B - 1))
    iz = int(np.clip(np.searchsorted(e, c[1], side="right") - 1, 0, B - 1))
    I = np.arange(max(iy - near, 0), min(iy + near, B - 1) + 1)
    J = np.arange(max(iz - near, 0), min(iz + near, B - 1) + 1)
    II, JJ = np.meshgrid(I, J, indexing="ij")
    p, W = _duffy_nodes(e[II], e[II + 1], e[JJ], e[JJ + 1], c, cusp_points)
    vals = f(p[..., 0], p[..., 1]) * W
    P[II, JJ] = vals.reshape(II.shape + (-1,)).sum(-1)
    return P


# ------------------------------------------------------------------------------------------
# models
# ------------------------------------------------------------------------------------------
def first_order_density_q(qy, qz, g, a, psi_shear, psi_grad, b=0.0):
    """The paper's Eq. (cartesian) in q-units with separate node angles of the shear and the
    gradient terms (equal angles: kramers.analytic.PerturbativeSolution.evaluate).

    ``b``: the response to the tracers' own density gradient, the source b q_z f00 beside the
    paper's a (q - 2) q_z f00 (App. A holds only the gradient of kappa). The same operator that
    turns a (q - 2) q into the paper's a (q + q^2/3 + q^3/3) turns b q into b (3 q + q^2) / 2
    (tests/test_md_joint.py checks both with sympy), along the same gradient direction."""
    qy, qz = np.asarray(qy, float), np.asarray(qz, float)
    q = np.sqrt(qy * qy + qz * qz)
    s2, c2 = math.sin(2 * psi_shear), math.cos(2 * psi_shear)
    br = (1.0 + (a / 3.0 * (3.0 + q + q * q) + b / 2.0 * (3.0 + q))
          * (qy * math.sin(psi_grad) - qz * math.cos(psi_grad))
          + g / 4.0 * ((qy * qy - qz * qz) * s2 - 2.0 * qy * qz * c2))
    return np.exp(-q) / (2 * np.pi) * br


def _shift_tensor(T: np.ndarray, my: float, mz: float) -> np.ndarray:
    """Moments about (my, mz) from the raw tensor T (no normalisation)."""
    nmax = T.shape[0] - 1
    out = np.zeros_like(T)
    for a in range(nmax + 1):
        for b in range(nmax + 1 - a):
            out[a, b] = sum(math.comb(a, i) * math.comb(b, j) * (-my) ** (a - i) * (-mz) ** (b - j) * T[i, j]
                            for i in range(a + 1) for j in range(b + 1))
    return out


class JointModel:
    """A named hypothesis for P(u_y, u_z) of one slab.

    ``names`` (parameter order), ``bounds`` {name: (lo, hi)} (None: unbounded), ``periods``
    {angle: period} (results are wrapped), ``start`` (default starting point), ``description``,
    ``nests`` {smaller model: constraint that reduces this one to it}. Subclasses provide
    ``_density(p) -> (f_u, cusp)``, ``_moment_tensor(p)`` (central, q-units) and
    ``negative_mass(p)``."""

    name = ""
    names: tuple = ()
    bounds: dict = {}
    periods: dict = {}
    start: dict = {}
    description = ""
    nests: dict = {}

    @property
    def n_params(self) -> int:
        return len(self.names)

    def params(self, p) -> dict:
        """Parameters as a dict from a dict or a sequence in the order of ``names``."""
        if isinstance(p, dict):
            missing = [k for k in self.names if k not in p]
            if missing:
                raise ParameterError("params", sorted(p), f"a value for each of {', '.join(self.names)}")
            return {k: float(p[k]) for k in self.names}
        v = [float(x) for x in p]
        if len(v) != len(self.names):
            raise ParameterError("params", len(v), f"{len(self.names)} values ({', '.join(self.names)})")
        return dict(zip(self.names, v, strict=True))

    def density_bins(self, p, edges, points: int = 4) -> np.ndarray:
        """Probability of each 2D bin (u_y index first) of the zero-mean model density."""
        f, cusp = self._density(self.params(p))
        return bin_integrals(f, edges, cusp, points)

    def density(self, p):
        """The zero-mean density f_u(u_y, u_z) (per unit velocity^2, m = 1), vectorised."""
        return self._density(self.params(p))[0]

    def predictions(self, p, edges=None) -> dict:
        """Central Cartesian moments M_ab = <u_y^a u_z^b>, 2 <= a + b <= 4 (key "M_ab"), and with
        ``edges`` the bin probabilities and the marginal densities P(u_y), P(u_z) over the
        bins (the 2D bins summed over the other axis, divided by the bin width); the negative
        mass, ``flagged`` (negative mass > 1e-3) and ``negative_part``: what min(f, 0) contributes
        to each central moment (the higher moments of a truncated density feel its negative
        tails long before its negative mass reaches the flag)."""
        p = self.params(p)
        T = self._moment_tensor(p)
        k = p["kappa"]
        out = {f"M_{a}{n - a}": float(T[a, n - a] / k**n) for n in (2, 3, 4) for a in range(n, -1, -1)}
        neg = self.negative_mass(p)
        Tn = self._negative_tensor(p)
        out["negative_part"] = {f"M_{a}{n - a}": float(Tn[a, n - a] / k**n)
                                for n in (2, 3, 4) for a in range(n, -1, -1)}
        out.update(negative_mass=neg, flagged=bool(neg > 1e-3))
        if edges is not None:
            e = np.asarray(edges, float)
            P = self.density_bins(p, e)
            du = np.diff(e)
            out.update(bins=P, marginal_y=P.sum(axis=1) / du, marginal_z=P.sum(axis=0) / du,
                       bin_edges=e)
        return out

    def start_from_moments(self, M: dict) -> dict:
        """A starting point from the central moments of the data (first-order relations:
        <q^2> = 6, <q_y^2> - <q_z^2> = 15 g sin 2psi, <q_y q_z> = -7.5 g cos 2psi, central
        <q_y^3> = 522 a sin psi_g, <q_z^3> = -522 a cos psi_g)."""
        s = dict(self.start)
        m2 = M.get("M_20", 0) + M.get("M_02", 0)
        if m2 > 0:
            k = math.sqrt(6.0 / m2)
            s["kappa"] = k
            gs = (M["M_20"] - M["M_02"]) * k * k / 15.0
            gc = -M["M_11"] * k * k / 7.5
            ay, az = M["M_30"] * k**3 / 522.0, -M["M_03"] * k**3 / 522.0
            ps = 0.5 * math.atan2(gs, gc)
            pg = math.atan2(ay, az)
            if "g" in s:
                s["g"] = max(math.hypot(gs, gc), 0.01)
            if "epsA" in s:
                s["epsA"] = max(math.hypot(ay, az), 1e-3) * k**4
            for name, val in (("psi", ps), ("psi_shear", ps), ("psi_grad", pg)):
                if name in s:
                    s[name] = val
            if "psi" in s and "epsA" in s:
                # one angle for both terms: the odd part fixes it modulo 2 pi, the quadrupole only
                # modulo pi
                s["psi"] = pg
        lo_hi = self.bounds
        for name, v in s.items():
            lo, hi = lo_hi.get(name, (None, None))
            if lo is not None and v <= lo:
                s[name] = lo + 0.1 * (1 + abs(lo)) if hi is None else lo + 0.01 * (hi - lo)
            if hi is not None and s[name] >= hi:
                s[name] = hi - 0.01 * (hi - (lo if lo is not None else hi - 1))
        return s

    def describe(self) -> dict:
        return {"model": self.name, "parameters": list(self.names), "description": self.description}


class FirstOrderJoint(JointModel):
    """The paper's first-order solution, one node angle (``first-order``) or separate angles of
    the shear and gradient terms (``first-order-2psi``). Parameters kappa, g = gamma-dot/(D
    kappa^2), eps A (a = eps A / kappa^4), the angle(s)."""

    def __init__(self, shared_psi: bool = True, density_gradient: bool = False):
        self.shared_psi = bool(shared_psi)
        self.density_gradient = bool(density_gradient)
        if self.density_gradient:
            # first-order-2psi plus the response to the tracers' density gradient
            # (first_order_density_q's b), along the gradient term's direction psi_grad
            self.shared_psi = False
            self.name = "first-order-2psi+ngrad"
            self.names = ("kappa", "g", "epsA", "b_n", "psi_shear", "psi_grad")
            self.periods = {"psi_shear": math.pi, "psi_grad": 2 * math.pi}
            self.start = {"kappa": 1.3, "g": 0.05, "epsA": 0.02, "b_n": 0.0, "psi_shear": 0.7,
                          "psi_grad": 0.7}
            self.nests = {"first-order-2psi": ("b_n = 0", 1, False)}
            self.description = ("first-order-2psi plus b_n (3 q + q^2)/2 along psi_grad, the response to "
                                "the tracers' density gradient; params kappa, g, epsA, b_n, psi_shear, "
                                "psi_grad")
        elif self.shared_psi:
            self.name = "first-order"
            self.names = ("kappa", "g", "epsA", "psi")
            self.periods = {"psi": 2 * math.pi}
            self.start = {"kappa": 1.3, "g": 0.05, "epsA": 0.02, "psi": 0.7}
            self.nests = {}
            self.description = ("paper's first order (Eq. cartesian), one node angle psi; params kappa, g, "
                                "epsA, psi")
        else:
            self.name = "first-order-2psi"
            self.names = ("kappa", "g", "epsA", "psi_shear", "psi_grad")
            self.periods = {"psi_shear": math.pi, "psi_grad": 2 * math.pi}
            self.start = {"kappa": 1.3, "g": 0.05, "epsA": 0.02, "psi_shear": 0.7, "psi_grad": 0.7}
            self.nests = {"first-order": ("psi_grad = psi_shear", 1, False)}
            self.description = ("first order with node angles psi_shear (shear term) and psi_grad (gradient "
                                "term); params kappa, g, epsA, psi_shear, psi_grad")
        # g >= 0 and eps A >= 0: a sign change of either is a rotation of its angle (by pi/2 and
        # pi), so free signs would give each fit two equivalent minima
        self.bounds = {"kappa": (0.05, 20.0), "g": (0.0, 2.0), "epsA": (0.0, None)}

    def _angles(self, p):
        if self.shared_psi:
            return p["psi"], p["psi"]
        return p["psi_shear"], p["psi_grad"]

    def _ab(self, p) -> tuple[float, float]:
        """The q-unit amplitudes (a, b) of the kappa-gradient and density-gradient terms."""
        return p["epsA"] / p["kappa"] ** 4, (p["b_n"] if self.density_gradient else 0.0)

    def _fq(self, qy, qz, p):
        ps, pg = self._angles(p)
        a, b = self._ab(p)
        return first_order_density_q(qy, qz, p["g"], a, ps, pg, b)

    def mean_q(self, p) -> tuple[float, float]:
        """<q> of the first-order density: (27 a + 21 b / 2) (sin psi_g, -cos psi_g) (exact for
        the truncated form: the radial integrals of q^3 (3 + q + q^2) a / 3 and q^3 (3 + q) b / 2
        against exp(-q), halved by the angular mean)."""
        a, b = self._ab(p)
        _, pg = self._angles(p)
        m = 27.0 * a + 10.5 * b
        return m * math.sin(pg), -m * math.cos(pg)

    def _density(self, p):
        k = p["kappa"]
        my, mz = self.mean_q(p)

        def f(uy, uz):
            return k * k * self._fq(k * uy + my, k * uz + mz, p)

        return f, (-my / k, -mz / k)

    def _moment_tensor(self, p):
        qy, qz, w = _MOM_RULE
        return central_tensor(raw_tensor(np.vstack([qy, qz]), self._fq(qy, qz, p) * w))

    def _negative_tensor(self, p):
        qy, qz, w = _NEG_RULE
        fq = self._fq(qy, qz, p)
        return _shift_tensor(raw_tensor(np.vstack([qy, qz]), np.minimum(fq, 0.0) * w), *self.mean_q(p))

    def negative_mass(self, p) -> float:
        p = self.params(p)
        qy, qz, w = _NEG_RULE
        return float(np.sum(np.maximum(-self._fq(qy, qz, p), 0.0) * w))


class FEMJoint(JointModel):
    """The full equation (md.analysis.models.FEMModel): ``fem`` (nu = 0, gradient source of
    amplitude eps A along psi, or psi_grad with ``shared_psi=False``), ``fem+drag`` (nu free,
    no gradient source) and ``fem+drag+grad`` (nu free with the gradient source built on the
    drag's own base state, kramers.forms.source_eps). At nu = 0 and g > 0 the density depends on
    the disk radius (no steady state; kramers.fem)."""

    def __init__(self, drag: bool = False, shared_psi: bool = True, gradient: bool | None = None,
                 fem=None, density_gradient: bool = False, aniso_bath: bool = False, **fem_kw):
        self.drag = bool(drag)
        gradient = (not self.drag) if gradient is None else bool(gradient)
        self.gradient = gradient
        self.shared_psi = bool(shared_psi) or not gradient
        # the density-gradient source (kramers.forms.source_ngrad) beside App. A's: only on the
        # full model with drag and two angles
        self.density_gradient = bool(density_gradient)
        if self.density_gradient and not (self.drag and gradient and not self.shared_psi):
            raise ParameterError("density_gradient", density_gradient,
                                 "False unless drag, gradient and two angles (fem+drag+grad-2psi+ngrad)")
        # an anisotropic noise D (I + B) of the bath, |B| = r_D, long axis at chi_D from the
        # shear frame's y axis (kramers.fem.AffineSolver.solve's aniso); only on top of +ngrad
        self.aniso_bath = bool(aniso_bath)
        if self.aniso_bath and not self.density_gradient:
            raise ParameterError("aniso_bath", aniso_bath,
                                 "False unless density_gradient (fem+drag+grad-2psi+ngrad+aniso)")
        if fem is None:

            fem = FEMModel(**fem_kw)
        self.fem = fem
        names = ["kappa", "g"]
        if gradient:
            names.append("epsA")
        if self.density_gradient:
            names.append("b_n")
        if self.drag:
            names.append("nu")
        names += ["psi"] if self.shared_psi else ["psi_shear", "psi_grad"]
        if self.aniso_bath:
            names += ["r_D", "chi_D"]
        self.names = tuple(names)
        self.bounds = {"kappa": (0.05, 20.0), "g": (0.0, 2.0), "nu": (0.0, 50.0), "epsA": (0.0, None),
                       "r_D": (0.0, 0.9)}
        self.periods = ({"psi": 2 * math.pi} if self.shared_psi
                        else {"psi_shear": math.pi, "psi_grad": 2 * math.pi})
        self.start = {k: v for k, v in {"kappa": 1.3, "g": 0.05, "epsA": 0.02, "b_n": 0.0, "nu": 0.1,
                                        "psi": 0.7, "psi_shear": 0.7, "psi_grad": 0.7, "r_D": 0.05,
                                        "chi_D": 0.3}.items()
                      if k in self.names}
        if self.aniso_bath:
            self.periods["chi_D"] = math.pi
            self.name = "fem+drag+grad-2psi+ngrad+aniso"
            self.nests = {"fem+drag+grad-2psi+ngrad": ("r_D = 0", 2, True)}
            self.description = ("fem+drag+grad-2psi+ngrad with an anisotropic noise D (I + B) of the bath, "
                                "|B| = r_D, long axis at chi_D in the shear frame; params "
                                f"{', '.join(self.names)}")
        elif self.density_gradient:
            self.name = "fem+drag+grad-2psi+ngrad"
            self.nests = {"fem+drag+grad-2psi": ("b_n = 0", 1, False)}
            self.description = ("fem+drag+grad-2psi plus the source b_n q_z f0 of the tracers' density "
                                "gradient (kramers.forms.source_ngrad) along psi_grad; params "
                                f"{', '.join(self.names)}")
        elif self.drag and gradient:
            self.name = "fem+drag+grad" if self.shared_psi else "fem+drag+grad-2psi"
            self.nests = ({"fem+drag": ("epsA = 0", 1, True), "fem": ("nu = 0", 1, True)}
                          if self.shared_psi else
                          {"fem+drag+grad": ("psi_grad = psi_shear", 1, False),
                           "fem-2psi": ("nu = 0", 1, True)})
            self.description = ("full equation (FEM) with viscous drag nu free and the gradient source "
                                "on the drag's own base state exp(-q - nu q^2/2)/Z; params "
                                f"{', '.join(self.names)}")
        elif self.drag:
            self.name = "fem+drag"
            self.nests = {"fem-even": ("nu = 0", 1, True)}
            self.description = ("full equation (FEM) with viscous drag nu free and no gradient source "
                                f"(a = 0); params {', '.join(self.names)}")
        elif not gradient:
            self.name = "fem-even"
            self.nests = {}
            self.description = ("full equation (FEM) at nu = 0 without gradient source (the nu = 0 limit of "
                                f"fem+drag); params {', '.join(self.names)}")
        else:
            self.name = "fem" if self.shared_psi else "fem-2psi"
            self.nests = {} if self.shared_psi else {"fem": ("psi_grad = psi_shear", 1, False)}
            self.description = ("full equation (FEM) at nu = 0 with the gradient source; depends on the disk "
                                f"radius {self.fem.radius:g} (no steady state at nu = 0, g > 0); params "
                                f"{', '.join(self.names)}")

    def _unpack(self, p):
        k = p["kappa"]
        psi = p["psi"] if self.shared_psi else p["psi_shear"]
        pg = None if self.shared_psi else p["psi_grad"]
        epsA = p.get("epsA", 0.0)
        nu = p.get("nu", 0.0)
        bn = p.get("b_n", 0.0)
        src = self.fem._amplitudes(k, epsA, psi, pg, bn)  # (a_z, a_y, b_z, b_y)
        r, chi = p.get("r_D", 0.0), p.get("chi_D", 0.0)
        aniso = (r * math.cos(2 * chi), r * math.sin(2 * chi))  # (b0, b1) of the bath's noise
        return k, p["g"], epsA, nu, psi, pg, bn, src, aniso

    def _density(self, p):
        k, g, epsA, nu, psi, pg, bn, (az, ay, bz, by), an = self._unpack(p)
        my, mz = self.fem.mean(k, g, epsA, psi, pg, nu, b_n=bn, aniso=an)
        c, s = math.cos(psi), math.sin(psi)
        fem = self.fem

        def f(uy, uz):
            qy, qz = k * (uy + my), k * (uz + mz)
            # the rotated density at q is f(R(-psi) q)
            return k * k * fem.density_q(c * qy + s * qz, -s * qy + c * qz, g, az, ay, nu, bz, by, an)

        return f, (-my, -mz)

    def _moment_tensor(self, p):
        k, g, epsA, nu, psi, pg, bn, _, an = self._unpack(p)
        return self.fem.tensor(k, g, epsA, psi, pg, nu, centered=True, b_n=bn, aniso=an)

    def _negative_tensor(self, p):
        k, g, epsA, nu, psi, pg, bn, (az, ay, bz, by), an = self._unpack(p)
        my, mz = self.fem.mean(k, g, epsA, psi, pg, nu, b_n=bn, aniso=an)
        T = rotate_tensor(self.fem.negative_tensor_q(g, az, ay, nu, bz, by, an), psi)
        return _shift_tensor(T, k * my, k * mz)

    def negative_mass(self, p) -> float:
        k, g, epsA, nu, psi, pg, bn, (az, ay, bz, by), an = self._unpack(self.params(p))
        return self.fem.negative_mass_q(g, az, ay, nu, bz, by, an)

    def describe(self) -> dict:
        d = super().describe()
        d["fem"] = self.fem.describe()
        return d


def _gauss_tensor_cov(cov: np.ndarray, nmax: int) -> np.ndarray:
    """Central moments <q_y^a q_z^b> of the zero-mean Gaussian of covariance ``cov`` (2 x 2):
    q = L x with L its Cholesky factor and x standard normal, so q_y^a q_z^b is a polynomial in
    the independent x_1, x_2, expanded binomially (exact)."""
    L = np.linalg.cholesky(np.asarray(cov, float))
    l11, l21, l22 = L[0, 0], L[1, 0], L[1, 1]

    def m(n):  # <x^n> of the standard normal
        return 0.0 if n % 2 else float(np.prod(np.arange(n - 1, 0, -2)))

    T = np.zeros((nmax + 1, nmax + 1))
    for a in range(nmax + 1):
        for b in range(nmax + 1 - a):
            T[a, b] = sum(math.comb(b, j) * l11**a * l21**j * l22 ** (b - j) * m(a + j) * m(b - j)
                          for j in range(b + 1))
    return T


def _liquid_cov(T: float, r: float, chi: float) -> np.ndarray:
    """The liquid's velocity covariance T (1 + r R(chi)), R the traceless reflection of axis
    angle chi: eigenvalues T (1 +- r), the long axis at angle chi from u_y, so <u_y u_z> =
    T r sin 2 chi and <u_y^2> - <u_z^2> = 2 T r cos 2 chi."""
    c, s = math.cos(2 * chi), math.sin(2 * chi)
    return T * np.array([[1 + r * c, r * s], [r * s, 1 - r * c]])


class LiquidMixture(JointModel):
    """A slab that holds two populations: a fraction ``w_liq`` of liquid, a Maxwellian of
    temperature ``T_liq`` (velocity units, m = 1), and the rest the tracer model ``base``
    (``<base>+liquid``). Where the slab straddles the interface the liquid's particles are not
    tracers in the gas; this asks whether the cusp deficit and the 3-5 shell are that mixture.
    Nested in it: the base model at w_liq = 0 (on the boundary).

    ``sheared=True`` (``<base>+sheared-liquid``): the liquid's Maxwellian is anisotropic, as the
    velocities of a sheared liquid are (a kinetic shear stress and normal-stress difference),
    with covariance T_liq (1 + r_liq R(chi_liq)) (:func:`_liquid_cov`); two more parameters,
    the isotropic liquid nested at r_liq = 0 (on the boundary, chi_liq then not identified)."""

    def __init__(self, base: JointModel, sheared: bool = False):
        self.base, self.sheared = base, bool(sheared)
        liq = ("w_liq", "T_liq") + (("r_liq", "chi_liq") if sheared else ())
        self.name = base.name + ("+sheared-liquid" if sheared else "+liquid")
        self.names = tuple(base.names) + liq
        self.bounds = {**base.bounds, "w_liq": (0.0, 0.95), "T_liq": (0.01, 100.0)}
        self.periods = dict(base.periods)
        self.start = {**base.start, "w_liq": 0.2, "T_liq": 0.5}
        self.nests = {base.name: ("w_liq = 0", len(liq), True)}
        if sheared:
            # r < 1 keeps the covariance positive definite; the start tilts the long axis to
            # chi = 3 pi / 4, the sign of a shear stress <u_y u_z> < 0
            self.bounds.update(r_liq=(0.0, 0.9))
            self.periods["chi_liq"] = math.pi
            self.start.update(r_liq=0.1, chi_liq=0.75 * math.pi)
            self.nests[base.name + "+liquid"] = ("r_liq = 0", 2, True)
        kind = "a sheared (anisotropic) Maxwellian" if sheared else "an isotropic Maxwellian"
        self.description = (f"{base.name} for the gas plus a fraction w_liq of liquid, {kind} of "
                            f"temperature T_liq; params {', '.join(self.names)}")

    def _split(self, p):
        cov = _liquid_cov(p["T_liq"], p["r_liq"], p["chi_liq"]) if self.sheared else \
            p["T_liq"] * np.eye(2)
        return {k: p[k] for k in self.base.names}, p["w_liq"], cov

    def _density(self, p):
        b, w, cov = self._split(p)
        fb, cusp = self.base._density(b)
        inv, det = np.linalg.inv(cov), float(np.linalg.det(cov))
        norm = 1.0 / (2 * np.pi * math.sqrt(det))

        def f(uy, uz):
            quad = inv[0, 0] * uy * uy + 2 * inv[0, 1] * uy * uz + inv[1, 1] * uz * uz
            return (1 - w) * fb(uy, uz) + w * norm * np.exp(-0.5 * quad)

        return f, cusp

    def _moment_tensor(self, p):
        b, w, cov = self._split(p)
        Tb = self.base._moment_tensor(b)
        return (1 - w) * Tb + w * _gauss_tensor_cov(b["kappa"] ** 2 * cov, Tb.shape[0] - 1)

    def _negative_tensor(self, p):
        b, w, _ = self._split(p)
        return (1 - w) * self.base._negative_tensor(b)

    def negative_mass(self, p) -> float:
        b, w, _ = self._split(self.params(p))
        return (1 - w) * self.base.negative_mass(b)

    def start_from_moments(self, M: dict) -> dict:
        return {**self.base.start_from_moments(M),
                **{k: self.start[k] for k in self.names if k not in self.base.names}}

    def describe(self) -> dict:
        d = super().describe()
        d["base"] = self.base.describe()
        return d


JOINT_MODELS = ("first-order", "first-order-2psi", "first-order-2psi+ngrad", "fem", "fem-2psi",
                "fem-even", "fem+drag", "fem+drag+grad", "fem+drag+grad-2psi",
                "fem+drag+grad-2psi+ngrad", "first-order-2psi+liquid", "fem+drag+liquid",
                "fem+drag+grad-2psi+liquid", "first-order-2psi+sheared-liquid",
                "fem+drag+sheared-liquid", "fem+drag+grad-2psi+sheared-liquid",
                "fem+drag+grad-2psi+ngrad+liquid", "fem+drag+grad-2psi+ngrad+sheared-liquid",
                "fem+drag+grad-2psi+ngrad+aniso", "fem+drag+grad-2psi+ngrad+aniso+liquid")


def joint_model(name, **kw) -> JointModel:
    """A joint model by name (``JOINT_MODELS``), or the object itself. FEM models take the
    FEMModel keywords (or ``fem=`` an existing FEMModel, shared between models)."""
    if isinstance(name, JointModel):
        return name
    if isinstance(name, str) and name.endswith("+sheared-liquid") and name in JOINT_MODELS:
        return LiquidMixture(joint_model(name[: -len("+sheared-liquid")], **kw), sheared=True)
    if isinstance(name, str) and name.endswith("+liquid") and name in JOINT_MODELS:
        return LiquidMixture(joint_model(name[: -len("+liquid")], **kw))
    if name == "first-order":
        return FirstOrderJoint(True)
    if name == "first-order-2psi":
        return FirstOrderJoint(False)
    if name == "first-order-2psi+ngrad":
        return FirstOrderJoint(False, density_gradient=True)
    if name == "fem":
        return FEMJoint(drag=False, **kw)
    if name == "fem-2psi":
        return FEMJoint(drag=False, shared_psi=False, **kw)
    if name == "fem-even":
        return FEMJoint(drag=False, gradient=False, **kw)
    if name == "fem+drag":
        return FEMJoint(drag=True, **kw)
    if name == "fem+drag+grad":
        return FEMJoint(drag=True, gradient=True, **kw)
    if name == "fem+drag+grad-2psi":
        return FEMJoint(drag=True, gradient=True, shared_psi=False, **kw)
    if name == "fem+drag+grad-2psi+ngrad":
        return FEMJoint(drag=True, gradient=True, shared_psi=False, density_gradient=True, **kw)
    if name == "fem+drag+grad-2psi+ngrad+aniso":
        return FEMJoint(drag=True, gradient=True, shared_psi=False, density_gradient=True, aniso_bath=True,
                        **kw)
    raise ParameterError("model", name, ", ".join(JOINT_MODELS) + " or a JointModel")


def sample_first_order(n: int, model: FirstOrderJoint, params, rng) -> np.ndarray:
    """Exact samples (u_y, u_z) of max(f_u, 0) for a first-order joint model (zero-mean density).

    The bracket 1 + B of Eq. (cartesian) obeys |B| <= E(q) - 1, E = 1 + |a|(3q + q^2 + q^3)/3
    + |b|(3q + q^2)/2 + |g| q^2/4, so q exp(-q) E(q) is a Gamma(2..5) mixture envelope; a
    proposal is kept with probability max(1 + B, 0)/E."""
    p = model.params(params)
    k, g = p["kappa"], p["g"]
    a, b = model._ab(p)
    ps, pg = model._angles(p)
    my, mz = model.mean_q(p)
    w = np.array([1.0, 2.0 * (abs(a) + 1.5 * abs(b)), 6.0 * (abs(a) / 3 + abs(b) / 2 + abs(g) / 4),
                  24.0 * abs(a) / 3])
    w = w / w.sum()
    out, need = [], int(n)
    while need > 0:
        m = int(need * 1.5) + 100
        q = rng.gamma(2 + rng.choice(4, size=m, p=w), 1.0)
        phi = rng.uniform(0, 2 * np.pi, size=m)
        qy, qz = q * np.cos(phi), q * np.sin(phi)
        br = first_order_density_q(qy, qz, g, a, ps, pg, b) * 2 * np.pi * np.exp(q)
        E = 1 + abs(a) * (3 * q + q**2 + q**3) / 3 + abs(b) * (3 * q + q**2) / 2 + abs(g) * q**2 / 4
        keep = rng.uniform(size=m) * E < np.maximum(br, 0)
        out.append(np.column_stack([qy[keep] - my, qz[keep] - mz]) / k)
        need -= int(keep.sum())
    return np.concatenate(out)[:n]
