"""Error estimates: the Richardson estimate from a solve 1.5 times coarser, the exact error
where u = const is the solution (a second quadrature of the weight), and the a posteriori
truncated share."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad

from kramers import forms
from kramers.elements import MAX_ORDER
from kramers.fem.linear import dot
from kramers.fem.mesh import triangle_areas
from kramers.fem.solution import FEMSolution

__all__ = ["RATE", "MOMENT_RATE", "ERR_AT_SCALE1", "ERR_AT_SCALE1_ELLIPSE", "STEP",
           "difference_and_refinement", "estimate_error", "weight_exact", "quadrature_error",
           "truncation_estimate", "dofs_needed"]


# Convergence exponent k of the relative L2 error in the number of dofs, e ~ N^-k, when all
# spacings of the graded mesh are scaled together (factored form). Asymptotically (p + 1)/2; P4
# measured 2.6 ... 4 at (g, nu) = (0.5, 1), (1, 1), (2, 1) between 3e3 and 3e4 dofs (docs/fem.md).
RATE = {1: 1.0, 2: 1.5, 3: 2.0, 4: 3.0,
         # P6 and P8 measured at (10, 1) and (1, 1) (docs/fem.md); P5, P7 between them
         5: 3.0, 6: 3.25, 7: 3.5, 8: 3.75}


# moments are linear functionals of f: their error falls like h^(2p) = N^-p (superconvergence;
# measured faster still at (1, 1), P4: <q^2> 7e-8 -> 8e-10 for twice the dofs)
MOMENT_RATE = {1: 1.0, 2: 2.0, 3: 3.0, 4: 4.0,
                # above P4 no faster rate than f's is assumed: not measured (the moments' errors
                # there, ~1e-11 ... 1e-13 at (10, 1), sit at the reference's accuracy)
                **{p: RATE[p] for p in range(5, MAX_ORDER + 1)}}


# relative L2 error at scale 1 measured at (g, nu) = (1, 1): only sets the first mesh for a tol
ERR_AT_SCALE1 = {1: 1e-3, 2: 1e-6, 3: 1e-7, 4: 7e-9, 5: 1e-9, 6: 6e-11, 7: 2e-11, 8: 1e-11}


# the same on the isotropic ellipse mesh, measured at (10, 1), P4 (6.6e-6 with 24k dofs); the
# other orders are scaled alike (not measured; the adaptive loop corrects a wrong first guess)
ERR_AT_SCALE1_ELLIPSE = {k: v * 6.6e-6 / 7e-9 for k, v in ERR_AT_SCALE1.items() if k <= 4}
ERR_AT_SCALE1_ELLIPSE.update({5: 1.5e-7, 6: 3.4e-8, 7: 5e-9, 8: 6e-10})  # P6, P8 measured


STEP = 1.5  # the coarse solution of the error estimate has all spacings 1.5 times larger


def difference_and_refinement(fine: FEMSolution, coarse: FEMSolution) -> tuple[float, float]:
    """(d, rho): d = ||f_fine - f_coarse|| / ||f_coarse|| in L2 over the quadrature points of
    the fine mesh (as :func:`relative_l2_difference`), and rho the local refinement between the
    two meshes where that difference lives: the ratio A_coarse / A_fine of the areas of the two
    elements holding each quadrature point (a local ratio of dof densities), averaged
    geometrically with the weights of the squared difference. Where the spacings of both meshes
    are bounded alike (h_min at q = 0, the caps on h and on the grading) the dofs do not scale
    with the mesh, and the ratio of the dof counts understates the refinement where the error is
    (at (1, 1), tol 1e-4: 1.66 against 1.91 here; docs/fem.md)."""
    x, f1 = fine._f_at_qp()
    dx = fine.basis.dx
    f2, el = coarse._values_at(np.vstack([x[0].ravel(), x[1].ravel()]))
    f2 = f2.reshape(f1.shape)
    d2 = (f1 - f2) ** 2 * dx
    d = float(np.sqrt(np.einsum("ij->", d2) / np.einsum("ij,ij->", f2 * f2, dx)))
    af = np.broadcast_to(triangle_areas(fine.mesh)[:, None], f1.shape).ravel()
    ac = np.where(el >= 0, triangle_areas(coarse.mesh)[np.maximum(el, 0)], af)  # outside: no change
    w = d2.ravel()
    tot = float(np.einsum("i->", w))
    rho = math.exp(float(np.einsum("i,i->", w, np.log(ac / af))) / tot) if tot > 0 else math.nan
    return d, rho


def estimate_error(fine: FEMSolution, coarse: FEMSolution, prev=None):
    """Richardson estimate of the error of ``fine`` from its difference to ``coarse``.

    With e ~ N^-k (k = RATE[order], MOMENT_RATE for moments) the two errors have the ratio
    r = rho^-k, the difference is d ~ e_c - e_f = e_f (1 - r)/r, so ``e_f = d r/(1 - r)``.
    rho is the refinement where the difference lives (:func:`difference_and_refinement`: the
    local ratio of dof densities weighted by the squared difference), not the ratio of the dof
    counts N_f/N_c, which the parts of the mesh that do not scale (h_min, the caps) pull toward
    1. Applied to the
    relative L2 norm of f (``discretization_error``) and to each summary moment
    (``moment_error``: relative; <q_y q_z> relative to <q^2>, since it vanishes at g = 0).

    ``prev`` = (difference, fine dofs, coarse dofs) of the previous pair: from the third
    level on, the rate observed between the two differences caps k (never assume faster
    convergence than seen: at (10, 1) P4 converges like N^-1.4 in the range reached, docs/fem.md).
    Returns this pair's (difference, fine dofs, coarse dofs)."""
    d, ratio = difference_and_refinement(fine, coarse)
    if not ratio > 1.0:  # no refinement where the difference is: fall back on the counts
        ratio = fine.dofs / coarse.dofs

    def factor(k):
        r = ratio ** -k
        return r / (1 - r) if r < 1 else math.nan

    k = RATE[fine.order]
    if prev is not None and prev[0] > 0 and d > 0 and prev[1] > prev[2]:
        k = min(k, max(0.5, math.log(prev[0] / d) / math.log(prev[1] / prev[2])))
    fine.convergence_rate = k
    fine.discretization_error = d * factor(k)
    fac = factor(max(k, MOMENT_RATE[fine.order] * k / RATE[fine.order]))
    mf, mc = fine.summary_moments(), coarse.summary_moments()
    ref = {"mean_abs_q": mf["mean_abs_q"], "mean_q2": mf["mean_q2"], "mean_qy_qz": mf["mean_q2"]}
    fine.moment_error = {key: abs(mf[key] - mc[key]) * fac / max(abs(v), 1e-300) for key, v in ref.items()}
    fine.timings["coarse_dofs"] = coarse.dofs
    fine.timings["refinement"] = ratio
    return d, fine.dofs, coarse.dofs


def weight_exact(g: float, a: float, shear_source: float, formulation: str, M, nu: float) -> bool:
    """True when u = const is the exact solution of (W) on any mesh: g = a = 0, no shear
    source, the factored form with M = nu I (then C = nu I - M = 0 and J = exp(-phi) grad u).
    The discrete solution is then that constant (K 1 = 0 exactly), and its only error is the
    quadrature of the weight in the unit mass (:func:`quadrature_error`)."""
    if g != 0 or a != 0 or shear_source != 0 or formulation != "factored":
        return False
    M = np.zeros((2, 2)) if M is None else np.asarray(M)
    return bool(np.allclose(M, nu * np.eye(2), rtol=0.0, atol=1e-14 * max(1.0, nu)))


#: Gauss-Legendre points per direction of the collapsed (Duffy) rule of quadrature_error
_DUFFY_POINTS = 12


def quadrature_error(sol: FEMSolution) -> None:
    """Set the errors of a solution that is exactly exp(-phi) times a constant c
    (:func:`weight_exact`) from a second, far more accurate quadrature of the weight on the
    same mesh: a collapsed Gauss-Legendre rule (Duffy) on every triangle, collapsed at the
    vertex q = 0 on the triangles that hold it, where it integrates the cone |q| of the weight
    without loss (|q| = u |v1 + s (v2 - v1)|, smooth in (u, s)). With I_n these integrals
    (n: 1, |q|, q^2, q_y q_z), the exact density on the mesh's domain is exp(-phi) / I_0:
    the relative L2 error of f is |c I_0 - 1| exactly, and each summary moment's relative
    error is |m - I_n / I_0| / (I_n / I_0) (<q_y q_z> relative to <q^2>). Exact up to the
    accuracy of the second rule (~1e-15 relative), not an estimate: ``convergence_rate`` is
    nan. With the untruncated normalisation Z, the truncated share |1 - I_0 / Z| and the error
    against the untruncated density, |c Z - 1|, are exact too (``_exact``; :func:`_finish`
    reports them as ``truncation_error`` and ``error_estimate``)."""
    m = sol.mesh
    p, t = m.p, m.t
    r2 = (p**2).sum(0)
    i0 = int(np.argmin(r2))
    if r2[i0] != 0.0:
        raise RuntimeError("the mesh has no vertex at q = 0")
    # each triangle as (a, b, c) with a = q = 0 where it holds that vertex
    t = t.copy()
    for k in (1, 2):
        sw = t[k] == i0
        t[0, sw], t[k, sw] = t[k, sw], t[0, sw]
    x, w = np.polynomial.legendre.leggauss(_DUFFY_POINTS)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    U, S = np.meshgrid(x, x, indexing="ij")
    W = np.outer(w, w).ravel()
    U, S = U.ravel(), S.ravel()
    I = np.zeros(4)
    for lo in range(0, t.shape[1], 4096):  # blocks of triangles: bounded memory
        a, b, c = (p[:, t[k, lo:lo + 4096]] for k in range(3))
        e1, e2 = b - a, c - b
        det = np.abs(e1[0] * e2[1] - e1[1] * e2[0])  # q = a + u (e1 + s e2), dq = u det du ds
        q = a[:, :, None] + U[None, None, :] * (e1[:, :, None] + S[None, None, :] * e2[:, :, None])
        wt = forms.weight(q, sol.M) * (det[:, None] * (U * W)[None, :])
        r = np.sqrt((q**2).sum(0))
        I += [np.einsum("ij->", wt), np.einsum("ij,ij->", wt, r), np.einsum("ij,ij->", wt, r * r),
              np.einsum("ij,ij->", wt, q[0] * q[1])]
    I0, I1, I2, I3 = (float(v) for v in I)
    # u = c exactly, and the coefficients are c to rounding; but where the weight spans more
    # than 30 decades (a strong drag) the coefficients where it is tiny hold only rounding,
    # and c is taken from the unit mass instead: m . u = 1 with u = c 1
    wt = forms.weight(sol.basis.doflocs, sol.M)
    if wt.min() > 1e-30 * wt.max():
        c = float(np.mean(sol.coeffs))
    else:
        c = 1.0 / float(np.sum(forms.weighted_mass.assemble(sol.basis, wt=forms.weight(
            np.asarray(sol.basis.global_coordinates()), sol.M))))
    sol.discretization_error = abs(c * I0 - 1.0)
    # the untruncated normalisation 2 pi int_0^inf r exp(-r - nu r^2/2) dr: the truncated share
    # of the mass and the error against the untruncated density, |c Z - 1| (signed sum of the two)
    Z = 2 * math.pi * (1.0 if sol.nu == 0 else quad(
        lambda v: v * math.exp(-v - 0.5 * sol.nu * v * v), 0, math.inf, epsabs=0, epsrel=1e-13,
        limit=200)[0])
    sol._exact = {"truncation": abs(1.0 - I0 / Z), "total": abs(c * Z - 1.0)}
    mf = sol.summary_moments()
    exact = {"mean_abs_q": I1 / I0, "mean_q2": I2 / I0, "mean_qy_qz": I3 / I0}
    sol.moment_error = {k: abs(mf[k] - v) / abs(exact["mean_q2" if k == "mean_qy_qz" else k])
                        for k, v in exact.items()}
    sol.convergence_rate = math.nan


def truncation_estimate(sol: FEMSolution, s2: float | None, moment_order: int, bd: dict
                        ) -> tuple[float, float]:
    """A posteriori truncated shares: of the mass, the boundary density times the local decay
    length (what the relative L2 error of f sees); of <|q|^n> for the highest moment reported
    (n = moment_order), that times R^n / <|q|^n>; ``s2`` is the largest variance of the
    Ornstein-Uhlenbeck covariance (None at nu = 0)."""
    decay = 1.0 / (1.0 + (sol.radius / s2 if s2 else 0.0))
    mass = bd["circle_integral_f"] * decay
    n = moment_order
    x, fw = sol._quad()
    mn = dot(fw, np.sqrt((x**2).sum(0)) ** n)
    return mass, max(mass, mass * sol.radius**n / max(mn, 1e-300))


def dofs_needed(sol: FEMSolution, target: float) -> str:
    """'; about N dofs would meet it ...': the dofs at which the estimates of f and of the
    moments reach ``target`` at the rates the estimate used (e ~ N^-k; the moments' rate as in
    :func:`estimate_error`), or '' where no rate was used (g = 0: the error is measured)."""
    k = sol.convergence_rate
    if not (k > 0):
        return ""
    km = max(k, MOMENT_RATE[sol.order] * k / RATE[sol.order])
    need = max(sol.dofs * (sol.discretization_error / target) ** (1 / k),
               sol.dofs * (sol.moment_error_max / target) ** (1 / km))
    return f"; at the rate seen (e ~ N^-{k:.2g}) about {need:.2g} dofs would meet it"
