"""The adaptive loop and the public entry :func:`solve`: validated setup, model choices (domain,
radius, weight, order, first mesh), levels of mesh - assemble - solve, the error estimate
and refinement until the target is met or a budget is spent, and the result's checks."""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
from skfem import MeshTri

from kramers.elements import MAX_ORDER
from kramers.fem.estimate import (
    RATE,
    STEP,
    dofs_needed,
    estimate_error,
    quadrature_error,
    truncation_estimate,
    weight_exact,
)
from kramers.fem.linear import Unresolved, assemble_and_solve
from kramers.fem.mesh import mesh_dofs
from kramers.fem.options import SolveOptions
from kramers.fem.setup import Setup, make_setup, mesh_at
from kramers.fem.solution import FEMSolution, boundary_data, second_moment_identity
from powdershear import ParameterError, check_finite_result, progress

__all__ = ["solve", "solve_scene", "radius_study", "DEFAULT_OPTIONS"]

DEFAULT_OPTIONS = SolveOptions()


def solve(g: float = 0.0, nu: float = 0.0, a: float = 0.0, *, tol: float = 1e-8,
          options: SolveOptions = DEFAULT_OPTIONS) -> FEMSolution:
    """Solve the steady Kramers equation in q-units to a relative error ``tol``.

    Solves ``div_q(grad f + (q/|q|) f + nu q f + g q_z e_y f) = S`` on the domain with zero
    normal flux and unit mass (:mod:`kramers.fem`), refining until the estimated relative L2
    error of f and the relative errors of the reported moments are below ``tol``, or until a
    budget of ``options`` is spent (then ``converged`` is False and ``message`` says which).

    Parameters
    ----------
    g : float
        Shear g = gamma-dot / (D kappa^2), |g| <= 200; negative g is the mirror image
        q_y -> -q_y.
    nu : float
        Viscous drag, in [0, 1e4]. At nu = 0 and g != 0 the untruncated model has no steady
        state: the result is that of the disk, with ``steady`` False.
    a : float
        Strength of the paper's first-order gradient source (App. A), |a| <= 1e4.
    tol : float
        Target relative error of f (L2) and of the moments, in [1e-13, 0.1].
    options : SolveOptions
        The method's knobs (mesh, order, domain, estimate, budgets); see :class:`SolveOptions`.

    Returns
    -------
    FEMSolution
        The density with its moments, error estimates, boundary data and timings.

    Raises
    ------
    ParameterError
        An input outside its range, or a problem that no mesh within the budgets resolves
        (naming the parameter or the budget).

    Warns
    -----
    RuntimeWarning
        When the result does not meet ``tol`` (``message`` says why).

    Examples
    --------
    >>> from kramers.fem import solve
    >>> s = solve(g=1.0, nu=1.0, tol=1e-3)
    >>> round(s.mass, 6), s.converged, s.steady
    (1.0, True, True)
    >>> round(s.summary_moments()["mean_q2"], 2)
    1.23
    """
    t_start = time.perf_counter()
    st = make_setup(g, nu, a, tol, options)
    t_setup = time.perf_counter() - t_start
    with progress(desc="kramers.fem.solve", enabled=None if options.progress else False) as bar:
        st.bar = bar
        sol, target, big = _adaptive_solve(st, t_start)
    t0 = time.perf_counter()
    _finish(st, sol, target, big)
    sol.timings["setup"] = t_setup
    sol.timings["finish"] = time.perf_counter() - t0
    sol.seconds = time.perf_counter() - t_start
    sol.timings["total"] = sol.seconds
    if not sol.converged:
        warnings.warn("kramers.fem.solve: " + sol.message, RuntimeWarning, stacklevel=2)
    return sol


def _level(st: Setup, scale: float, rad: float | None = None, msh: MeshTri | None = None
           ) -> FEMSolution:
    """Mesh (unless given), assemble and solve at one mesh scale: an FEMSolution without error
    estimates."""
    rad = st.radius if rad is None else rad
    t0 = time.perf_counter()
    msh = mesh_at(st, scale, rad) if msh is None else msh
    t_mesh = time.perf_counter() - t0
    if msh.t.shape[1] < 8:
        raise ParameterError("h_max", st.h_max * scale, f"< {rad / 2:g}",
                             "mesh too coarse to mean anything")
    basis, u, lam, tm = assemble_and_solve(msh, st.order, st.g, st.nu, st.a, st.formulation,
                                            st.M, st.intorder, st.shear_source, st.colamd)
    tm["mesh"] = t_mesh
    s = FEMSolution(g=st.g, nu=st.nu, a=st.a, radius=rad, order=st.order,
                    formulation=st.formulation, mesh=msh, basis=basis, coeffs=u, M=st.M,
                    dofs=basis.N, multiplier=lam, model=st.model, timings=tm,
                    shear_source=st.shear_source, domain=st.domain, moment_order=st.moment_order)
    if st.domain == "ellipse":
        s.to_unit, s.radius_unit = np.linalg.inv(st.L), st.radius_unit * rad / st.radius
    return s


class _Budget:
    """The time budget of one solve: a level is started only if the levels before it predict
    it to end within ``max_seconds`` of the start. The prediction is t ~ N^k from the two
    largest levels (k at least 1.5, sparse LU of a 2D mesh; larger where the fill of the LU
    grows faster, as under a drift that the mesh does not resolve)."""

    def __init__(self, st: Setup, t_start: float):
        self.st, self.t_start, self.seen = st, t_start, []

    @property
    def levels(self) -> int:
        return len(self.seen)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t_start

    def predict(self, dofs: int) -> float:
        if not self.seen:
            return 0.0
        by_size = sorted(self.seen)
        n1, t1 = by_size[-1]
        k = 1.5
        smaller = [(n, t) for n, t in by_size if n < n1 / 1.2 and t > 0]
        if smaller and t1 > 0:
            n2, t2 = smaller[-1]
            k = min(max(k, math.log(t1 / t2) / math.log(n1 / n2)), 4.0)
        return t1 * (max(dofs, 1) / n1) ** k

    def allows(self, dofs: int) -> bool:
        # twice the prediction: the fill of the LU can grow faster than the levels showed
        return self.elapsed() + 2.0 * self.predict(dofs) <= self.st.max_seconds

    def record(self, dofs: int, seconds: float) -> None:
        """A level of ``dofs`` took ``seconds``, solved or not."""
        self.seen.append((max(dofs, 1), seconds))

    def text(self, dofs: int) -> str:
        return (f"max_seconds = {self.st.max_seconds:g} s: {self.elapsed():.1f} s spent, the "
                f"next mesh ({dofs} dofs) would take about {self.predict(dofs):.2g} s more")


#: the first mesh's dofs at nu = 0 and |g| > 1: without drag a strong shear presses the density
#: against the boundary, the answer depends on the radius by far more than any tol, and the
#: sparse LU's fill grows steeply with the mesh (a drift the mesh does not resolve): the
#: refinement starts from here, within the time budget
NO_DRAG_FIRST_DOFS = 20_000


class _OverBudget(Exception):
    """The next level would end past ``max_seconds`` (its text says by how much)."""


def _adaptive_solve(st: Setup, t_start: float):
    """Solve at the first scale and, with ``estimate``, once more 1.5 times coarser (at g = 0,
    :func:`weight_exact`, the error is measured instead); while the error exceeds the target,
    go to the scale predicted from it (e ~ N^-k), within ``max_dofs`` and ``max_seconds``.
    Returns the finest solution (its estimates set), the target and, at nu = 0 != g, the solve
    at 1.5 R. The timings of every level (mesh, assemble, solve) are summed into the returned
    solution's; a budget that stopped the loop is in ``st.stopped``."""
    s = st.scale0
    tsum: dict = {}
    budget = _Budget(st, t_start)
    st.stopped = ""

    def level(scale, rad=None, msh=None):
        rad = st.radius if rad is None else rad
        msh = mesh_at(st, scale, rad) if msh is None else msh
        n = mesh_dofs(msh, st.order)
        if budget.levels and not budget.allows(n):
            raise _OverBudget(budget.text(n))
        if st.bar is not None:
            st.bar.set_postfix_str(f"{n} dofs, R = {rad:.3g}, {budget.elapsed():.1f} s")
        t0 = time.perf_counter()
        try:
            lv = _level(st, scale, rad, msh)
        finally:
            budget.record(n, time.perf_counter() - t0)
        if lv.timings.get("fallback") and st.nu == 0:  # no drag: the next ones will need it too
            st.colamd = True
        for k, v in lv.timings.items():
            tsum[k] = tsum.get(k, 0.0) + v
        tsum["levels"] = tsum.get("levels", 0) + 1
        if st.bar is not None:
            st.bar.update(1)
        return lv

    msh = None
    if st.auto_h:  # an explicit h_max is the mesh asked for
        cap = st.max_dofs
        if st.nu == 0 and abs(st.g) > 1:  # no steady state, a strong drift: start coarse
            cap = min(cap, NO_DRAG_FIRST_DOFS)
        s, msh = _scale_within(st, s, max_dofs=cap, jump=cap < st.max_dofs)
    exact = st.estimate and weight_exact(st.g, st.a, st.shear_source, st.formulation, st.M, st.nu)
    need_coarse = st.estimate and not exact

    def first_pair(s, msh):
        fine = level(s, msh=msh)
        if not need_coarse:
            return fine, None
        try:
            try:
                return fine, level(s * STEP)
            except Unresolved:  # a closer coarse level (rho, not the counts, sets the ratio r)
                return fine, level(s * 1.2)
        except _OverBudget as e:
            st.stopped = f"no error estimate: {e}"
            return fine, None

    # a mesh too coarse for a strong drift gives a Galerkin system that is not solved (at
    # (20, 1), P8 with 40k dofs: f dips to -2e-5 of its maximum and the dropped conservation
    # equation keeps a residual of 7.5e-6, UNRESOLVED_MULTIPLIER); start finer
    for attempt in range(8):
        try:
            fine, coarse = first_pair(s, msh)
            break
        except Unresolved as e:
            if not st.auto_h or st.g == 0:  # without shear the drag is what is unresolved
                raise
            s_new = s / 1.25
            while mesh_dofs(mesh_at(st, s_new, st.radius), st.order) > st.max_dofs:
                s_new *= 1.05  # the finest mesh within max_dofs
                if s_new >= s / 1.02:
                    raise _refusal("max_dofs", st.max_dofs, st, e) from None
            if attempt == 7:
                raise _refusal("max_dofs", st.max_dofs, st, e) from None
            s, msh = s_new, None
        except _OverBudget as e:
            raise _refusal("max_seconds", st.max_seconds, st, e) from None
    target, big = st.tol, None
    if st.nu == 0 and st.g != 0 and st.study_radius:
        # no steady state: the answer moves with R by far more than tol; spend dofs only down
        # to 1% of that truncation effect
        try:
            s_big, m_big = _scale_within(st, s, 1.5 * st.radius)
            big = level(s_big, rad=1.5 * st.radius, msh=m_big)
        except (Unresolved, _OverBudget) as e:
            st.stopped = f"no radius study at 1.5 R: {e}"
        else:
            q1, q2 = fine.summary_moments()["mean_q2"], big.summary_moments()["mean_q2"]
            target = max(st.tol, 0.01 * abs(q2 - q1) / abs(q1))
    if not st.estimate or coarse is None and not exact:
        fine.timings = tsum
        return fine, target, big
    # g = 0: u = const solves (W) exactly, so the only error is the quadrature of the weight;
    # it is measured (quadrature_error), not estimated, and no coarse solve is needed (the
    # coarse solve of the Richardson estimate was made with the first one, above)
    prev = None
    # what the truncation leaves of the target, for f and for the moments (a posteriori; it
    # hardly depends on the mesh)
    trunc = (0.0, 0.0) if big is not None else \
        truncation_estimate(fine, st.s2, st.moment_order, boundary_data(fine, st.intorder))
    accept = max(target - trunc[0], 0.5 * target)
    # moments compared on f's scale; their measured errors (g = 0) as they are
    scale_m = 1.0 if exact else accept / max(target - trunc[1], 0.5 * target)
    while True:
        t0 = time.perf_counter()
        if exact:
            quadrature_error(fine)
        else:
            prev = estimate_error(fine, coarse, prev)
        tsum["estimate"] = tsum.get("estimate", 0.0) + time.perf_counter() - t0
        err = max(fine.discretization_error, fine.moment_error_max * scale_m)
        if not st.adapt or not err > accept:
            break
        s_new = _next_scale(s, err, accept, fine.dofs, st.max_dofs, st.order)
        if s_new is None:
            break
        try:
            nxt = level(s_new)
        except Unresolved:  # finer than a mesh that solved, yet singular: stop with that one
            break
        except _OverBudget as e:
            st.stopped = f"refinement stopped: {e}"
            break
        if nxt.dofs < 1.1 * fine.dofs:  # the mesh no longer changes with the scale
            break
        coarse, fine, s = fine, nxt, s_new
    if not exact:
        tsum["coarse_dofs"] = fine.timings.get("coarse_dofs", 0)
        tsum["refinement"] = fine.timings.get("refinement", math.nan)
    fine.timings = tsum
    return fine, target, big


def _refusal(name: str, value, st: Setup, why: Exception) -> ParameterError:
    """The one-line refusal when no first mesh within the budget ``name`` solves the system."""
    return ParameterError(name, value, f"a budget in which a mesh resolves g = {st.g:g} at "
                          f"nu = {st.nu:g} (raise {name} or nu, or lower |g|)",
                          getattr(why, "detail", "") or str(why))


def _scale_within(st: Setup, s: float, rad: float | None = None,
                  max_dofs: int | None = None, jump: bool = False) -> tuple[float, MeshTri]:
    """The scale ``s``, coarsened until the mesh's dofs (counted before assembling: P_p has
    V + (p - 1) E + (p - 1)(p - 2)/2 T of them) fit in ``max_dofs`` (default the setup's), and
    its mesh: a tight tol asked of a hard case would otherwise start with a mesh too fine to
    solve. With ``jump`` the first step goes straight to the scale that the dofs' ~ s^-2 predict
    (a cap far below the first mesh)."""
    rad = st.radius if rad is None else rad
    cap = st.max_dofs if max_dofs is None else max_dofs
    if jump:
        n = mesh_dofs(mesh_at(st, s, rad), st.order)
        s *= max(1.0, math.sqrt(n / cap))
    for _ in range(30):
        m = mesh_at(st, s, rad)
        if mesh_dofs(m, st.order) <= cap:
            break
        s *= 1.15
    return s, m


def _next_scale(s, err, accept, dofs, max_dofs, order):
    """The scale expected to give 0.6 of the accepted error, at most a factor 2 finer (4x the
    dofs); None when even that would exceed max_dofs by too much to be worth a step."""
    f = (0.6 * accept / err) ** (1.0 / (2 * RATE[order]))
    f = min(max(f, 0.5), 0.8)
    if dofs / f**2 > max_dofs:
        f = math.sqrt(dofs / max_dofs)
        if f > 0.9:
            return None
    return s * f


def _finish(st: Setup, sol: FEMSolution, target: float, big: FEMSolution | None) -> None:
    bd = boundary_data(sol, st.intorder)
    sol.boundary_term = bd["B"]
    sol.identity_residual, _ = second_moment_identity(sol, bd["B"])
    sol.boundary = {"circle_integral_f": bd["circle_integral_f"], "max_f": bd["max_f"],
                    "normal_flux_l1": bd["normal_flux_l1"]}
    sol.truncation_error, sol.moment_truncation_error = truncation_estimate(sol, st.s2, st.moment_order, bd)
    sol.steady, sol.steady_reason = True, "nu > 0: well posed for every g" if st.nu > 0 else \
        "g = 0: the exact steady state exp(-|q|)/(2 pi) is normalizable"
    if st.nu == 0 and st.g != 0:
        _no_steady_state(st, sol, bd, big)
    est = sol.discretization_error
    if sol._exact:  # g = 0: measured (quadrature_error), not estimated
        sol.truncation_error = sol._exact["truncation"]
    sol.error_estimate = float(sol._exact["total"] if sol._exact else
                               np.nansum([est, sol.truncation_error]))
    msgs = []
    if st.estimate and math.isfinite(est) and max(est, sol.moment_error_max) > target:
        msgs.append(f"discretization error estimate {max(est, sol.moment_error_max):.2e} > tol "
                    f"{target:.1e} with {sol.dofs} dofs{dofs_needed(sol, target)}: raise "
                    f"max_dofs, lower h_max or raise order (<= {MAX_ORDER})")
    if sol.steady and max(sol.truncation_error, sol.moment_truncation_error) > st.tol:
        msgs.append(f"truncated share {max(sol.truncation_error, sol.moment_truncation_error):.2e}"
                    f" > tol: increase radius"
                    + ("" if st.auto_radius else " (or leave it to be chosen from the tail)"))
    fv = sol._nodal_and_qp_values()
    fmax, fmin = float(fv.max()), float(fv.min())
    floor = max(1e-10, 0.1 * st.tol)  # negative values below the accuracy asked for are noise
    if st.stopped and st.nu == 0 and st.g != 0 and fmin < -0.01 * fmax:
        # the budget stopped the refinement at a mesh that gives no answer, only oscillations
        name, value = "max_seconds", st.max_seconds
        raise ParameterError(name, value, f"a budget in which a mesh resolves g = {st.g:g} at nu = 0 "
                             f"(raise {name}, or add a drag nu > 0)",
                             f"the finest mesh solved, {sol.dofs} dofs, leaves f oscillating down "
                             f"to {fmin / fmax:.2g} of its maximum")
    if st.a == 0 and st.shear_source == 0 and fmin < -floor * fmax:
        msgs.append(f"min f = {fmin:.2e} < -{floor:.0e} max f: spurious oscillations; refine the "
                    "mesh")
    if st.stopped:
        msgs.append(st.stopped)
    if msgs:
        sol.converged = False
        sol.message = "; ".join(msgs)
    check_finite_result("the mass or the moments", [sol.mass, sol.summary_moments(), fmin, fmax],
                        "g" if st.a == 0 else "a", st.g if st.a == 0 else st.a,
                        f"inputs with a finite solution (g = {st.g:g}, nu = {st.nu:g}, a = {st.a:g})")


def _no_steady_state(st: Setup, sol: FEMSolution, bd: dict, big: FEMSolution | None) -> None:
    """nu = 0, g != 0: flag the result and compare with the solve at 1.5 R."""
    R = sol.radius
    sol.steady = False
    sol.steady_reason = ("nu = 0 and g != 0: the untruncated model has no steady state "
                         "(bounded Coulomb friction cannot hold the linear shear at large |q|); "
                         "this density is a property of the disk |q| <= R")
    if not st.study_radius or big is None:
        return
    bb = boundary_data(big, st.intorder)
    m1, m2 = sol.summary_moments(), big.summary_moments()
    rel = abs(m2["mean_q2"] - m1["mean_q2"]) / abs(m1["mean_q2"])
    sol.radius_study = [
        {"radius": R, **m1, "boundary_max_f": bd["max_f"],
         "circle_integral_f": bd["circle_integral_f"]},
        {"radius": 1.5 * R, **m2, "boundary_max_f": bb["max_f"],
         "circle_integral_f": bb["circle_integral_f"]},
    ]
    sol.steady_reason += (f"; <q^2> changes by {rel:.2e} (relative) from R = {R:g} to "
                          f"{1.5 * R:g}, boundary term R oint f = {bd['B']:.3e}")
    sol.truncation_error = max(sol.truncation_error, rel)


def solve_scene(scene, *, tol: float = 1e-8, options: SolveOptions = DEFAULT_OPTIONS
                ) -> FEMSolution:
    """Solve for a scene: :func:`solve` at its reduced (g, nu, a).

    Parameters
    ----------
    scene : TracerScene or TracerParams
        Physical inputs (reduced by docs/units.md) or the dimensionless parameters.
    tol : float
        As in :func:`solve`.
    options : SolveOptions
        As in :func:`solve`.

    Returns
    -------
    FEMSolution
        In q-units.
    """
    p = scene.dimensionless() if hasattr(scene, "dimensionless") else scene
    return solve(p.g, p.nu, p.a, tol=tol, options=options)


def radius_study(g: float, nu: float = 0.0, radii=(10, 15, 20, 30, 40), *, tol: float = 1e-8,
                 options: SolveOptions = DEFAULT_OPTIONS) -> list[dict]:
    """Moments and boundary data of the truncated-disk solutions for growing R.

    Parameters
    ----------
    g, nu : float
        Shear and drag, as in :func:`solve`.
    radii : sequence of float
        The disk radii.
    tol : float
        Sets the first mesh (no adaptation).
    options : SolveOptions
        As in :func:`solve`; ``radius``, ``study_radius`` and ``adapt`` are set here.

    Returns
    -------
    list of dict
        Per radius: the summary moments, the boundary term and data, dofs and the estimate.
    """
    out = []
    for R in radii:
        s = solve(g, nu, tol=tol, options=options.replace(radius=R, study_radius=False,
                                                          adapt=False))
        m = s.summary_moments()
        out.append({"radius": R, **m, "boundary_term": s.boundary_term, **s.boundary,
                    "dofs": s.dofs, "error_estimate": s.discretization_error})
    return out
