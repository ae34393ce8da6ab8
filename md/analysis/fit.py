"""Fit of the tracer model's parameters to measured rotated moments (paper Sec. III B, Fig. moment).

Model (kramers.analytic, the verified first-order solution; App. D-E with the node angle psi)::

    f(p) = kappa^2 [f00 + a f1_01 sin(phi - psi) + g f2_10 sin 2(phi - psi)](kappa p)
    g = gamma-dot / (D kappa^2),   a = eps A / kappa^4

Its Cartesian moments M_ab = <p_y^a p_z^b> (a + b = n = 2, 3, 4) follow from the exact radial
moments :func:`kramers.analytic.radial_moment` and exact angular averages; the rotated moments
of the paper (Eqs. 2nd_y - 4th_z, with the verified kappa^-7 in the third moments) are linear
combinations of them. The measured quantity is the Cartesian moment tensor of the slab
(md.analysis.RotatedMoments.tensor) with its covariance; the fit minimises
the weighted squares of (data - model) over (kappa, g >= 0, eps A, psi) at the given shear
rate. ``weights="diagonal"`` (default) weights each moment by its variance and takes the
parameter covariance from the sandwich (J^T W J)^-1 J^T W C W J (J^T W J)^-1, which is right for
the correlated moments; ``weights="full"`` is generalised least squares with C^-1 and
(J^T C^-1 J)^-1. For a model that does not fit (chi^2/dof >> 1, as with MD data) full GLS on
strongly correlated moments can land outside the data (Peelle's pertinent puzzle: on the
interface run it put <u^2> below every measured value), hence the default. chi^2/dof is always
computed with the full covariance. Standard errors are not rescaled by chi^2.
D = gamma-dot / (g kappa^2) follows by the delta method; when the measured anisotropy
of the second moments vanishes the fit sits at g = 0 and D is unbounded (reported as inf, with
``extra['at_bound']``).

``centered=True`` (default) compares with central moments, as the MD measures the fluctuation
about the local mean velocity: to first order the model's mean <p_y'> = -27 eps A kappa^-5
sin(theta - psi) shifts the third moments to -522 eps A kappa^-7 sin(theta - psi) (instead of
-765), the second and fourth are unchanged. ``centered=False`` fits the raw moments as the paper
did. ``shared_psi=False`` lets the shear term and the gradient term have separate node angles
(the paper notes that the nodes of the second/fourth moments and of the third do not agree).

With the interface steepness eps (md.analysis.interface) A = (eps A) / eps; mu F0 = kappa D.
:func:`predicted_vdfs` gives P(u_y), P(u_z) of the fitted model (analytic; FEM when asked) and
the goodness of fit chi^2/dof against the measured histograms with their errors.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.optimize import least_squares

from kramers.analytic import PerturbativeSolution
from kramers.fem import solve
from kramers.observables import marginal, rotated_density
from md.analysis.models import FirstOrderModel, first_order_moments_q, make_model, model_cartesian_moments
from md.analysis.vdf import rotation_weights
from powdershear import ParameterError, check_choice, check_real

__all__ = ["TracerFit", "fit_tracer", "fit_model", "vdf_data", "vdf_chi2",
           "predicted_vdfs"]

@dataclass
class TracerFit:
    kappa: float
    D: float
    epsA: float
    psi: float
    kappa_err: float
    D_err: float
    epsA_err: float
    psi_err: float
    psi_grad: float | None
    psi_grad_err: float | None
    shear_rate: float
    chi2_dof: float
    dof: int
    centered: bool
    covariance: np.ndarray
    orders: tuple
    eps: float | None = None
    eps_err: float | None = None
    extra: dict = field(default_factory=dict)
    nu: float = 0.0
    nu_err: float | None = None
    model: str = "first-order"
    kind: str = "moments"
    forward: object = field(default=None, repr=False, compare=False)

    @property
    def friction_force(self) -> float:
        """mu F0 = kappa D."""
        return self.kappa * self.D

    @property
    def A(self) -> float | None:
        return None if not self.eps else self.epsA / self.eps

    @property
    def A_err(self) -> float | None:
        if not self.eps:
            return None
        rel = (self.epsA_err / self.epsA) ** 2 if self.epsA else 0.0
        rel += (self.eps_err / self.eps) ** 2 if self.eps_err else 0.0
        return abs(self.A) * math.sqrt(rel)

    @property
    def g(self) -> float:
        """gamma-dot / (D kappa^2), the dimensionless shear of the model."""
        if not math.isfinite(self.D):
            return 0.0
        return self.shear_rate / (self.D * self.kappa**2)

    @property
    def a(self) -> float:
        return self.epsA / self.kappa**4

    def model_moments(self, n: int) -> np.ndarray:
        if self.forward is not None:
            labels = [(n, k) for k in range(n + 1)]
            return self.forward.moments(labels, self.kappa, self.g, self.epsA, self.psi, self.psi_grad,
                                        self.nu, self.centered)
        return model_cartesian_moments(n, self.kappa, self.D, self.epsA, self.psi, self.shear_rate,
                                       self.psi_grad, self.centered)

    def marginals(self, edges) -> tuple[np.ndarray, np.ndarray]:
        """Bin averages of P(u_y), P(u_z) (m = 1) over ``edges`` from this fit's own forward
        model (fluctuations about the model's mean when ``centered``)."""

        fw = self.forward if self.forward is not None else FirstOrderModel()
        if self.psi_grad is not None and fw.name == "fem":
            return fw.marginals(edges, self.kappa, self.g, self.epsA, self.psi, self.nu, self.centered,
                                psi_grad=self.psi_grad)
        return fw.marginals(edges, self.kappa, self.g, self.epsA, self.psi, self.nu, self.centered)

    def rotated(self, n: int, theta, axis: str = "y") -> np.ndarray:
        return rotation_weights(n, theta, axis) @ self.model_moments(n)

    def solution(self):
        """The fitted kramers.analytic.PerturbativeSolution (psi of the shear term)."""

        return PerturbativeSolution(g=self.g, a=self.a, psi=self.psi, kappa=self.kappa)

    def to_dict(self) -> dict:
        fw, self.forward = self.forward, None
        try:
            d = asdict(self)
        finally:
            self.forward = fw
        d.pop("forward", None)
        d["covariance"] = np.asarray(self.covariance).tolist()
        d.update(friction_force=self.friction_force, A=self.A, A_err=self.A_err, g=self.g, a=self.a)
        return d


def _unpack(p, shared):
    if shared:
        return p[0], p[1], p[2], p[3], None
    return p[0], p[1], p[2], p[3], p[4]


def fit_tracer(moments, shear_rate: float, eps: float | None = None, eps_err: float | None = None,
               centered: bool | None = None, shared_psi: bool = True, orders=None,
               weights: str = "diagonal") -> TracerFit:
    """Fit (kappa, D, eps A, psi) to a :class:`md.analysis.RotatedMoments` (or to a tuple
    (vector, covariance, labels) of Cartesian moments). ``shear_rate``: gamma-dot of the model
    (the global or the local one at the interface). ``centered`` defaults to the
    RotatedMoments' own ``center`` setting."""
    gd = check_real("shear_rate", shear_rate)
    asked = orders
    vec, cov, labels, centered = _moment_data(moments, orders, centered)
    orders = sorted({n for n, _ in labels}) if asked is None else list(asked)
    if 2 not in orders:
        raise ParameterError("orders", orders, "a set containing 2 (kappa needs the second moments)")
    if not np.all(np.isfinite(vec)) or not np.all(np.isfinite(cov)):
        raise ParameterError("moments", "non-finite", "finite moments and covariance")
    Lc, sig, weights = _whitening(cov, weights)
    ords = sorted({n for n, _ in labels})

    def model(p):
        k, g, eA, psi, pg = _unpack(p, shared_psi)
        parts = {n: first_order_moments_q(n, g, eA / k**4, psi, pg, centered) / k**n for n in ords}
        return np.array([parts[n][kk] for n, kk in labels])

    def resid(p):
        return np.linalg.solve(Lc, vec - model(p))

    # starting values from the second (and third) moments
    M = {lab: v for lab, v in zip(labels, vec, strict=True)}
    m20, m11, m02 = M[(2, 0)], M[(2, 1)], M[(2, 2)]
    k0 = math.sqrt(6.0 / max(m20 + m02, 1e-12))
    gs, gc = k0**2 * (m20 - m02) / 15.0, -2.0 * k0**2 * m11 / 15.0
    psi0 = 0.5 * math.atan2(gs, gc)
    g0 = max(math.hypot(gs, gc), 1e-3)
    if 3 in ords:
        m30, m03 = M[(3, 0)], M[(3, 3)]
        c3 = 522.0 if centered else 765.0
        a0 = k0**3 * math.hypot(m30, m03) / c3
        # <p_y^3> = c3 a sin(psi) / k^3, <p_z^3> = -c3 a cos(psi) / k^3
        psi_a0 = math.atan2(m30, -m03)
    else:
        a0, psi_a0 = 0.0, psi0
    best = None
    for pa in {psi_a0, psi0}:
        p0 = [k0, g0, a0 * k0**4, pa] + ([] if shared_psi else [psi_a0])
        if not shared_psi:
            p0[3] = psi0
        lo = [1e-3, 0.0, -np.inf, -4 * np.pi] + ([] if shared_psi else [-4 * np.pi])
        hi = [1e3, np.inf, np.inf, 4 * np.pi] + ([] if shared_psi else [4 * np.pi])
        try:
            r = least_squares(resid, p0, bounds=(lo, hi), x_scale="jac", max_nfev=4000)
        except ValueError:
            continue
        if best is None or r.cost < best.cost:
            best = r
    if best is None:
        raise ParameterError("moments", "tensor", "moments a least-squares fit can start from")
    J = best.jac  # whitened: Lc^-1 d(model)/dp
    bread = np.linalg.pinv(J.T @ J)
    if weights == "full":
        pcov = bread
    else:  # sandwich: the moments are correlated, the weights are not
        Cw = cov / np.outer(sig, sig)
        pcov = bread @ (J.T @ Cw @ J) @ bread
    perr = np.sqrt(np.maximum(np.diag(pcov), 0.0))
    dof = max(len(vec) - len(best.x), 1)
    r = vec - model(best.x)
    try:
        chi2 = float(r @ np.linalg.solve(cov, r)) / dof  # with the full covariance
    except np.linalg.LinAlgError:
        chi2 = float(2 * best.cost) / dof
    k, g, eA, psi, pg = _unpack(best.x, shared_psi)
    wrap = lambda x: (x + np.pi) % (2 * np.pi) - np.pi
    psi = wrap(psi)
    pg = None if pg is None else wrap(pg)
    D, D_err = _diffusion(gd, k, g, pcov)
    fit = TracerFit(float(k), float(D), float(eA), float(psi), float(perr[0]), D_err,
                    float(perr[2]), float(perr[3]), None if pg is None else float(pg),
                    None if pg is None else float(perr[4]), gd, chi2, dof, bool(centered), pcov,
                    tuple(ords), eps, eps_err)
    fit.extra.update(g=float(g), g_err=float(perr[1]), at_bound=bool(g == 0.0), weights=weights,
                     chi2_dof_diagonal=float(np.sum((r / sig) ** 2)) / dof,
                     parameters=("kappa", "g", "epsA", "psi") + (() if shared_psi else ("psi_grad",)),
                     converged=bool(best.status > 0), nfev=int(best.nfev), max_nfev=4000)
    return fit


def predicted_vdfs(fit: TracerFit, vdf=None, slab: int = 0, u=None, fem: bool = False,
                   fem_tol: float = 1e-4) -> dict:
    """P(u_y), P(u_z) of the fitted model beside the measured histograms of ``vdf`` (a SlabVDF
    or RotatedMoments; slab index ``slab``), with chi^2/dof over bins with counts >= 5.

    With ``fit.centered`` the model marginals are shifted by the model's mean velocity (the
    measured u are fluctuations about the slab mean). ``fem=True`` adds the FEM solution of
    kramers.fem at the same (g, a), rotated by psi (it has no node angle of its own).
    """

    if u is None:
        u = vdf.bin_centers if vdf is not None else np.linspace(-5, 5, 101)
    u = np.asarray(u, float)
    sol = fit.solution()
    mk = sol.mass * sol.kappa
    mean = {"y": 0.0, "z": 0.0}
    if fit.centered:
        m1 = model_cartesian_moments(1, fit.kappa, fit.D, fit.epsA, fit.psi, fit.shear_rate,
                                     fit.psi_grad, centered=False)
        mean = {"y": float(m1[0]), "z": float(m1[1])}
    out = {"u": u, "analytic": {}, "units": "per unit velocity (m = 1)"}
    for ax in ("y", "z"):
        out["analytic"][ax] = sol.marginal_velocity(ax, u + mean[ax])
    if fem:
        fs = solve(g=fit.g, nu=0.0, a=fit.a, tol=fem_tol)
        rot = rotated_density(fs.evaluate, fit.psi)
        out["fem"] = {ax: mk * marginal(rot, ax, mk * (u + mean[ax])) for ax in ("y", "z")}
    if vdf is not None:
        pdf, err = vdf.pdf()
        counts = vdf.bin_counts
        out["measured"] = {}
        out["chi2_dof"] = {}
        for i, ax in ((1, "y"), (2, "z")):
            p, e, c = pdf[slab, i], err[slab, i], counts[slab, i]
            ok = (c >= 5) & np.isfinite(e) & (e > 0)
            out["measured"][ax] = {"pdf": p, "stderr": e}
            for kind in ("analytic", "fem"):
                if kind in out:
                    r = (p[ok] - out[kind][ax][ok]) / e[ok]
                    out["chi2_dof"][f"{kind}_{ax}"] = float(np.sum(r**2) / max(ok.sum(), 1))
    return out


#: The paper's fitted tracer parameters at the interface point (Sec. III B): eps ~ 0.20,
#: "mu" ~ 1.3 read as kappa (docs/errata.md), D = 5.2, A ~ 0.088, psi = 2 pi / 9, gamma-dot* = 10^-0.2.
PAPER = {"eps": 0.20, "kappa": 1.3, "D": 5.2, "A": 0.088, "psi": 2 * math.pi / 9,
         "shear_rate": 10**-0.2}


def paper_fit(centered: bool = False) -> TracerFit:
    """The paper's parameters as a :class:`TracerFit` (raw moments, as the paper compared)."""
    p = PAPER
    return TracerFit(p["kappa"], p["D"], p["eps"] * p["A"], p["psi"], 0.0, 0.0, 0.0, 0.0, None, None,
                     p["shear_rate"], float("nan"), 0, centered, np.zeros((4, 4)), (2, 3, 4),
                     p["eps"], 0.0)


def chi2_of(fit: TracerFit, moments) -> tuple[float, int]:
    """(chi^2 / dof, dof) of a parameter set against a moment tensor with its covariance."""
    vec, cov, labels = moments.tensor() if not isinstance(moments, tuple) else moments
    parts = {n: fit.model_moments(n) for n in sorted({n for n, _ in labels})}
    r = np.asarray(vec) - np.array([parts[n][k] for n, k in labels])
    chi2 = float(r @ np.linalg.solve(np.asarray(cov), r))
    return chi2 / len(r), len(r)


# ------------------------------------------------------------------------------------------
# fits with any forward model (md.analysis.models)
# ------------------------------------------------------------------------------------------
def _diffusion(gd, k, g, pcov):
    """D = gamma-dot / (g kappa^2) and its error by the delta method (kappa and g are the first
    two fit parameters); unbounded when g = 0 (no shear anisotropy)."""
    if not (g > 0 and gd != 0):
        return math.inf, math.nan
    D = gd / (g * k**2)
    grad = np.zeros(pcov.shape[0])
    grad[0], grad[1] = -2 * D / k, -D / g
    return D, float(math.sqrt(max(grad @ pcov @ grad, 0.0)))


def _whitening(cov, weights):
    """(L, sig, weights) with cov ~ L L^T and sig the standard errors: L = diag(sig)
    (``diagonal``), or the Cholesky factor of the full covariance (``full``; back to diagonal
    when it is singular)."""
    weights = check_choice("weights", weights, ("diagonal", "full"))
    sig = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    if weights == "full":
        try:
            return np.linalg.cholesky(cov), sig, weights
        except np.linalg.LinAlgError:
            weights = "diagonal"
    return np.diag(sig), sig, weights


def _moment_data(moments, orders, centered):
    if isinstance(moments, tuple):
        vec, cov, labels = moments
        centered = True if centered is None else centered
    else:
        vec, cov, labels = moments.tensor()
        centered = moments.center if centered is None else centered
    vec, cov = np.asarray(vec, float), np.asarray(cov, float)
    orders = sorted({n for n, _ in labels}) if orders is None else list(orders)
    sel = [i for i, (n, _) in enumerate(labels) if n in orders]
    return vec[sel], cov[np.ix_(sel, sel)], [labels[i] for i in sel], bool(centered)


def vdf_data(vdf, slab: int = 0, min_counts: int = 5) -> dict:
    """The measured marginals of one slab of a SlabVDF (or RotatedMoments): bin edges, P(u_y),
    P(u_z) with standard errors, counts, and the mask of bins with >= ``min_counts`` counts and a
    finite positive error (the bins that enter chi^2)."""
    pdf, err = vdf.pdf()
    counts = vdf.bin_counts
    out = {"edges": np.asarray(vdf.bin_edges, float), "samples": int(vdf.slab_counts[slab]),
           "frames": int(vdf.frames), "blocks": int(vdf._blocks())}
    for i, ax in ((1, "y"), (2, "z")):
        p, e, c = pdf[slab, i], err[slab, i], counts[slab, i]
        out[ax] = {"pdf": p, "stderr": e, "counts": c,
                   "used": (c >= min_counts) & np.isfinite(e) & (e > 0) & np.isfinite(p)}
    return out


def vdf_chi2(data: dict, py, pz) -> dict:
    """chi^2 per used bin of predicted bin averages (py, pz) against :func:`vdf_data`."""
    out = {}
    for ax, pred in (("y", py), ("z", pz)):
        d = data[ax]
        u = d["used"]
        r = (d["pdf"][u] - np.asarray(pred)[u]) / d["stderr"][u]
        out[ax] = float(np.sum(r**2) / max(u.sum(), 1))
        out[f"{ax}_bins"] = int(u.sum())
    return out


def fit_model(data, shear_rate: float, model="first-order", kind: str = "moments",
              eps: float | None = None, eps_err: float | None = None, centered: bool | None = None,
              shared_psi: bool = True, fit_nu: bool = False, nu: float = 0.0, orders=None,
              weights: str = "diagonal", slab: int = 0, start: TracerFit | None = None,
              min_counts: int = 5) -> TracerFit:
    """Fit the tracer parameters with a forward model of md.analysis.models.

    ``model``: 'first-order' (kramers.analytic), 'fem' (kramers.fem, the full equation) or a
    model object (reuse one FEMModel across fits: its matrices are assembled once). ``kind``:
    'moments' (the Cartesian moment tensor of a RotatedMoments, or (vec, cov, labels); weights
    and sandwich errors as :func:`fit_tracer`) or 'vdf' (P(u_y) and P(u_z) of slab ``slab`` of a
    SlabVDF jointly, bins with >= ``min_counts`` counts, errors (J^T J)^-1 with the histogram
    errors, bins treated as independent). ``fit_nu``: the viscous drag nu = gamma_v/(D kappa^2)
    is a free parameter (FEM only); else it is held at ``nu``. The fit starts from ``start`` or
    from the first-order moment fit. Parameters: (kappa, g >= 0, eps A, psi[, psi_grad][, nu >= 0]).
    ``extra`` records the seconds, the solves of the FEM and the number of model evaluations.
    """

    t0 = time.perf_counter()
    gd = check_real("shear_rate", shear_rate)
    kind = check_choice("kind", kind, ("moments", "vdf"))
    fw = make_model(model)
    nu = check_real("nu", nu, 0.0)
    if (fit_nu or nu > 0) and not fw.supports_nu:
        raise ParameterError("fit_nu", fit_nu, "False (and nu = 0) with the first-order model",
                             "the paper's expansion has no viscous drag; use model='fem'")
    if kind == "vdf" and not shared_psi and fw.name != "fem":
        raise ParameterError("shared_psi", shared_psi, "True for a VDF fit with the first-order model")
    solves0 = getattr(getattr(fw, "solver", None), "solves", 0)
    evals0 = fw.evaluations
    if kind == "moments":
        vec, cov, labels, centered = _moment_data(data, orders, centered)
        if start is None:
            start = fit_tracer((vec, cov, labels), gd, centered=centered, shared_psi=shared_psi,
                               weights=weights)
        Lc, sig, weights = _whitening(cov, weights)
        Linv = np.linalg.inv(Lc)
    else:
        vd = vdf_data(data, slab, min_counts)
        centered = bool(getattr(data, "center", True)) if centered is None else bool(centered)
        if start is None:
            mt = data.cartesian_moments((2, 3, 4), slab) if hasattr(data, "cartesian_moments") else None
            if mt is None:
                raise ParameterError("start", None, "a TracerFit to start the VDF fit from")
            start = fit_tracer(mt, gd, centered=centered)
        yu, zu = vd["y"]["used"], vd["z"]["used"]
        meas = np.concatenate([vd["y"]["pdf"][yu], vd["z"]["pdf"][zu]])
        errs = np.concatenate([vd["y"]["stderr"][yu], vd["z"]["stderr"][zu]])
    names = ["kappa", "g", "epsA", "psi"] + ([] if shared_psi else ["psi_grad"]) + (["nu"] if fit_nu else [])
    g0 = max(start.g, 1e-3)
    p0 = [start.kappa, g0, start.epsA, start.psi]
    if not shared_psi:
        p0.append(start.psi_grad if start.psi_grad is not None else start.psi)
    if fit_nu:
        p0.append(max(start.nu, 0.05))
    lo = [1e-3, 0.0, -np.inf, -4 * np.pi] + ([] if shared_psi else [-4 * np.pi]) + ([0.0] if fit_nu else [])
    hi = [1e3, 50.0, np.inf, 4 * np.pi] + ([] if shared_psi else [4 * np.pi]) + ([50.0] if fit_nu else [])

    def unpack(p):
        d = dict(zip(names, p, strict=True))
        return (d["kappa"], d["g"], d["epsA"], d["psi"], d.get("psi_grad"), d.get("nu", nu))

    def resid(p):
        k, g, eA, psi, pg, n_ = unpack(p)
        if kind == "moments":
            return Linv @ (vec - fw.moments(labels, k, g, eA, psi, pg, n_, centered))
        if fw.name == "fem":
            py, pz = fw.marginals(vd["edges"], k, g, eA, psi, n_, centered, psi_grad=pg)
        else:
            py, pz = fw.marginals(vd["edges"], k, g, eA, psi, n_, centered)
        return (meas - np.concatenate([py[yu], pz[zu]])) / errs

    # VDF fits: chi^2 to 1e-6 relative is plenty, and every evaluation integrates 2 x 121 chords
    # (and at most 40 steps: in the dense plate the VDF is nearly Gaussian and the fit walks along
    # the degenerate direction kappa -> 0, nu kappa^2 fixed; extra['converged'] says so)
    tol = 1e-8 if kind == "moments" else 1e-6
    max_nfev = 200 * len(p0) if kind == "moments" else 40
    r = least_squares(resid, np.clip(p0, lo, hi), bounds=(lo, hi), x_scale="jac", diff_step=1e-6,
                      max_nfev=max_nfev, ftol=tol, xtol=tol)
    # our own forward-difference Jacobian at the solution (scipy's is modified at active bounds:
    # its column of a parameter at nu = 0 came back zero); one-sided into the allowed region
    f0 = resid(r.x)
    J = np.empty((len(f0), len(r.x)))
    for i in range(len(r.x)):
        h = 1e-6 * max(1.0, abs(r.x[i]))
        x1 = r.x.copy()
        x1[i] = x1[i] + h if x1[i] + h <= hi[i] else x1[i] - h
        J[:, i] = (resid(x1) - f0) / (x1[i] - r.x[i])
    bread = np.linalg.pinv(J.T @ J)
    if kind == "moments" and weights == "diagonal":
        Cw = cov / np.outer(sig, sig)
        pcov = bread @ (J.T @ Cw @ J) @ bread
    else:
        pcov = bread
    perr = np.sqrt(np.maximum(np.diag(pcov), 0.0))
    res_final = resid(r.x)
    npts = len(res_final)
    dof = max(npts - len(r.x), 1)
    if kind == "moments":
        k, g, eA, psi, pg, n_ = unpack(r.x)
        dv = vec - fw.moments(labels, k, g, eA, psi, pg, n_, centered)
        try:
            chi2 = float(dv @ np.linalg.solve(cov, dv)) / dof
        except np.linalg.LinAlgError:
            chi2 = float(np.sum(res_final**2)) / dof
    else:
        chi2 = float(np.sum(res_final**2)) / dof
    k, g, eA, psi, pg, n_ = unpack(r.x)
    ix = {n: i for i, n in enumerate(names)}
    D, D_err = _diffusion(gd, k, g, pcov)
    wrap = lambda x: (x + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    fit = TracerFit(float(k), float(D), float(eA), float(wrap(psi)), float(perr[0]), D_err,
                    float(perr[2]), float(perr[3]), None if pg is None else float(wrap(pg)),
                    None if pg is None else float(perr[ix["psi_grad"]]), gd, chi2, dof, bool(centered),
                    pcov, tuple(sorted({n for n, _ in labels})) if kind == "moments" else (),
                    eps, eps_err, nu=float(n_), nu_err=float(perr[ix["nu"]]) if fit_nu else None,
                    model=fw.name, kind=kind, forward=fw)
    solves = getattr(getattr(fw, "solver", None), "solves", 0) - solves0
    fit.extra.update(g=float(g), g_err=float(perr[1]), at_bound=bool(g == 0.0), parameters=tuple(names),
                     seconds=time.perf_counter() - t0, solves=int(solves),
                     evaluations=int(fw.evaluations - evals0), nfev=int(r.nfev), points=int(npts),
                     weights=weights if kind == "moments" else "histogram errors", fit_nu=bool(fit_nu),
                     nu_at_bound=bool(fit_nu and n_ == 0.0), converged=bool(r.status > 0),
                     max_nfev=int(max_nfev))
    return fit
