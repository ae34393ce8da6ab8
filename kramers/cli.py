"""The command line of kramers: ``python -m kramers COMMAND`` (see ``--help``).

* ``analytic``: the perturbative solution's moments, marginals and negative region.
  Dimensionless by default (``--g``, ``--a``, ``--psi``; without them the default scene
  ``free``, g = a = psi = 0); with ``--scene``/``--set`` the inputs are physical (TracerScene,
  reduced by docs/units.md) and ``--g``/``--a`` override the reduced values; the output then
  also carries the moments in p-units and the marginals per unit velocity.
* ``solve``: the finite-element steady density (:func:`kramers.fem.solve`) for any shear.
* ``bench``: speed against error of the finite-element solver (:mod:`kramers.bench`).
* ``presets``, ``scene``: the shipped scenes.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import warnings
from pathlib import Path

import numpy as np

from kramers.analytic import UNITS, PerturbativeSolution
from kramers.scene import TracerScene
from powdershear import (
    Command,
    ParameterError,
    Timer,
    check_finite_result,
    check_int,
    check_output_file,
    check_real,
    cli_main,
    presets_command,
    scene_command,
    scene_from_args,
)

__all__ = ["COMMANDS", "DEFERRED_IMPORTS", "main"]

#: project modules imported inside the command that needs them, not at start-up: kramers.fem
#: imports scikit-fem (about 1 s), and the bench matplotlib's plotting besides, which
#: ``analytic``, ``presets`` and ``scene`` would otherwise pay for
DEFERRED_IMPORTS = ("kramers.fem", "kramers.bench")

# ---- analytic ------------------------------------------------------------------------------
ORDERS = (2, 3, 4)


def _add_analytic(p):
    p.add_argument("--g", type=float, default=None, help="shear g = gamma-dot/(D kappa^2) (default 0)")
    p.add_argument("--a", type=float, default=None, help="gradient a = eps A / kappa^4 (default 0)")
    p.add_argument("--psi", type=float, default=None, help="node angle psi [rad] (default 0)")
    p.add_argument("--theta-points", type=int, default=37,
                   help="number of rotation angles theta on [0, pi] (default 37)")
    p.add_argument("--marginal-max", type=float, default=10.0,
                   help="marginals on [-X, X] in q-units (default 10)")
    p.add_argument("--marginal-points", type=int, default=101, help="marginal grid size (default 101)")
    p.add_argument("--rays", type=int, default=72, help="rays for the negative region (default 72)")


def _run_analytic(args) -> dict:
    physical = args.scene is not None or bool(args.set)
    nth = check_int("theta-points", args.theta_points, 2, 100000)
    xmax = check_real("marginal-max", args.marginal_max, 0.0, 1e4, lo_open=True)
    nx = check_int("marginal-points", args.marginal_points, 2, 1000000)
    rays = check_int("rays", args.rays, 1, 100000)
    scene = None
    with Timer() as t_build:
        if physical:
            scene = scene_from_args(args, TracerScene,
                                    psi=args.psi if args.psi is not None else None)
            sol = PerturbativeSolution.from_scene(scene)
            over = {k: v for k, v in (("g", args.g), ("a", args.a)) if v is not None}
            if over:
                sol = PerturbativeSolution(**{**dict(g=sol.g, a=sol.a, psi=sol.psi, kappa=sol.kappa,
                                                     mass=sol.mass), **over})
        else:
            for name in ("g", "a", "psi"):
                v = getattr(args, name)
                if v is not None and not math.isfinite(v):
                    raise ParameterError(name, v, "a finite number")
            # the default scene 'free' is g = a = psi = 0 (kappa = mass = 1)
            sol = PerturbativeSolution(g=args.g or 0.0, a=args.a or 0.0, psi=args.psi or 0.0)
    theta = np.linspace(0.0, np.pi, nth)
    x = np.linspace(-xmax, xmax, nx)
    with Timer() as t_mom:
        closed = sol.closed_form_rotated_moments(theta, ORDERS)
        quad = sol.rotated_moments(theta, ORDERS)
    with Timer() as t_marg:
        marg = {"x": x, "y": sol.marginal("y", x), "z": sol.marginal("z", x),
                "method": "quadrature (sinh substitution, Gauss-Legendre); closed_form: Bessel K",
                "closed_form": {"y": sol.closed_form_marginal("y", x),
                                "z": sol.closed_form_marginal("z", x)}}
        marg["max_abs_difference"] = max(float(np.max(np.abs(marg[a] - marg["closed_form"][a])))
                                         for a in "yz")
    with Timer() as t_neg:
        neg = sol.negative_region(nphi=rays)
        neg_mass = sol.negative_mass()
    result = {
        "units": UNITS,
        "model": sol.model,
        "parameters": {"g": sol.g, "a": sol.a, "psi": sol.psi, "inputs": "physical scene" if physical
                       else "dimensionless"},
        "theta": theta,
        "moments": {"closed_form": closed, "quadrature": quad,
                    "max_abs_difference": max(float(np.max(np.abs(closed[k] - quad[k]))) for k in closed)},
        "summary_moments": {"quadrature": sol.summary_moments(), "closed_form": sol.closed_form_summary()},
        "marginals": marg,
        "negative_region": {"phi": neg.phi, "q_neg": neg.q_neg, "q_pos": neg.q_pos,
                            "q_neg_min": neg.q_neg_min, "negative_mass": neg_mass,
                            "note": "q_neg: radius where f first turns negative along phi (null: never)"},
    }
    check_finite_result("the moments or marginals", [result["moments"], result["summary_moments"],
                        marg["y"], marg["z"]], "g", sol.g,
                        f"inputs for which the perturbative solution is finite (a = {sol.a:g})")
    if physical:
        k, m = sol.kappa, sol.mass
        result["physical"] = {
            "units": "momentum p = q/kappa; velocity u = p/m; P(u) per unit velocity",
            "kappa": k, "mass": m, "temperature": 3.0 / (m * k * k),
            "moments_p": {key: val / k ** int(key[1:]) for key, val in closed.items()},
            "marginals_velocity": {"u": x / (m * k), "y": m * k * marg["y"], "z": m * k * marg["z"]},
        }
        result["scene"] = scene
    result["timings"] = {"build_seconds": t_build.seconds, "moments_seconds": t_mom.seconds,
                         "marginals_seconds": t_marg.seconds, "negative_region_seconds": t_neg.seconds}
    return result


def _text_analytic(res: dict) -> str:
    p = res["parameters"]
    out = [f"perturbative solution, g = {p['g']:.6g}, a = {p['a']:.6g}, psi = {p['psi']:.6g} "
           f"({p['inputs']} inputs)", f"units: {res['units']}", f"model: {res['model']}",
           "theta/pi   " + "  ".join(f"{k:>10}" for k in res["moments"]["closed_form"])]
    th = res["theta"]
    step = max(1, len(th) // 12)
    for i in range(0, len(th), step):
        out.append(f"{th[i] / np.pi:8.4f}   " + "  ".join(
            f"{res['moments']['closed_form'][k][i]:10.5g}" for k in res["moments"]["closed_form"]))
    out.append(f"closed form vs quadrature: max |difference| = {res['moments']['max_abs_difference']:.2e}")
    out.append(f"marginals: quadrature vs Bessel-K closed form, max |difference| = "
               f"{res['marginals']['max_abs_difference']:.2e}")
    out.append("summary: " + ", ".join(f"{k} = {v:.6g}" for k, v in
                                       res["summary_moments"]["quadrature"].items()))
    nr = res["negative_region"]
    out.append(f"density negative beyond q = {nr['q_neg_min']:.4g} (first crossing over all rays); "
               f"negative mass {nr['negative_mass']:.3g}")
    return "\n".join(out)


ANALYTIC = Command("analytic", "the paper's perturbative solution (App. D-F): rotated moments "
                  "(closed form and quadrature), marginals, negative region", _add_analytic, _run_analytic,
                   _text_analytic,
                  scene_class=TracerScene, default_scene="free")


# ---- solve -----------------------------------------------------------------------------------
def _add_solve(p):
    p.add_argument("--g", type=float, default=0.0, help="shear g = gamma-dot/(D kappa^2)")
    p.add_argument("--nu", type=float, default=0.0, help="viscous drag nu >= 0 (not in the paper)")
    p.add_argument("--a", type=float, default=0.0,
                   help="strength of the paper's first-order gradient source, a = eps A/kappa^4")
    p.add_argument("--tol", type=float, default=1e-8,
                   help="target relative L2 error and truncated mass (default 1e-8)")
    p.add_argument("--radius", type=float, default=None,
                   help="disk radius R in q-units (default: chosen from the tail)")
    p.add_argument("--order", type=int, default=None,
                   help="element order 1..8 (default: 4; 8 on the ellipse at tol <= 1e-7)")
    p.add_argument("--formulation", default=None, help="factored (default) or plain")
    p.add_argument("--mesh", default=None, help="graded (default), uniform or image")
    p.add_argument("--h-max", type=float, default=None, help="largest element size")
    p.add_argument("--moment-order", type=int, default=None,
                   help="highest moment <|q|^n> whose truncated share must be below tol/10, so that "
                        "the moments meet tol (default 2: the moments printed)")
    p.add_argument("--max-dofs", type=int, default=None,
                   help="dof budget of one mesh (default 150000)")
    p.add_argument("--max-seconds", type=float, default=None,
                   help="time budget of the solve in seconds (default 50): no mesh is started "
                        "that would end past it")


@contextlib.contextmanager
def _stdout_to_stderr(on: bool):
    """Point file descriptor 1 at stderr while native code runs (``--json``: SuperLU and BLAS
    print to fd 1 directly, past sys.stdout, and stdout must hold only the JSON object)."""
    if not on:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


#: SolveOptions fields that ``solve`` takes from its options of the same name
_SOLVE_OPTIONS = ("radius", "order", "formulation", "mesh", "h_max", "moment_order", "max_dofs",
                  "max_seconds")


def _run_solve(args):
    from kramers import fem  # DEFERRED_IMPORTS

    given = {k: getattr(args, k) for k in _SOLVE_OPTIONS if getattr(args, k) is not None}
    opts = fem.SolveOptions(**given, progress=True)
    with warnings.catch_warnings(record=True) as caught, _stdout_to_stderr(args.json):
        warnings.simplefilter("always", RuntimeWarning)
        sol = fem.solve(args.g, args.nu, args.a, tol=args.tol, options=opts)
    d = sol.to_dict()
    timings = d.pop("timings")
    d["warnings"] = [str(w.message) for w in caught]
    if not sol.converged:
        print(f"kramers solve: warning: {sol.message}", file=sys.stderr)
    d["timings"] = timings
    return d


def _text_solve(r):
    m = r["moments"]
    lines = [
        f"model: {r['model']} ({r['formulation']} P{r['order']}, {r['dofs']} dofs, "
        f"{r['seconds']:.3f} s)",
        f"radius {r['radius']:.4g}   mass {r['mass']:.15f}   min f {r['min_f']:.3e}",
        f"error estimate {r['error_estimate']:.3e} (discretization "
        f"{r['discretization_error']:.3e}, moments {max(r['moment_error'].values(), default=0):.1e}, "
        f"truncation {r['truncation_error']:.3e})",
        f"<|q|> = {m['mean_abs_q']:.10g}   <q^2> = {m['mean_q2']:.10g}   "
        f"<q_y q_z> = {m['mean_qy_qz']:.10g}",
        f"identity <|q|> + nu <q^2> + g <q_y q_z> = 2 - B:  B = {r['boundary_term']:.3e}, "
        f"residual {r['identity_residual']:.1e}",
        f"steady: {r['steady']} -- {r['steady_reason']}",
    ]
    if not r["converged"]:
        lines.append(f"NOT CONVERGED: {r['message']}")
    return "\n".join(lines)


SOLVE = Command("solve", "finite-element steady density of the Kramers equation for any shear "
                "(q-units)", _add_solve, _run_solve, _text_solve)


# ---- bench -----------------------------------------------------------------------------------
def _add_bench(p):
    p.add_argument("--png", default=None,
                   help="where to write the plot (default: fem_bench.png in --out, else here)")
    p.add_argument("--record", default=None,
                   help="where to write this run's JSON record (default: kramers_bench.json in "
                        "--out, else here)")
    p.add_argument("--baseline", default=None,
                   help="a recorded run to print beside (default: docs/benchmarks/kramers.json "
                        "of the source tree)")
    p.add_argument("--note", default="", help="a note stored in the record")
    p.add_argument("--quick", action="store_true", help="fewer and smaller cases, one run each")


def _run_bench(args):
    from kramers import bench  # DEFERRED_IMPORTS

    here = Path(args.out) if args.out else Path(".")
    png = args.png if args.png is not None else str(here / "fem_bench.png")
    record = args.record if args.record is not None else str(here / "kramers_bench.json")
    check_output_file("png", png)
    check_output_file("record", record)
    with _stdout_to_stderr(args.json):
        res = bench.run(png=png, quick=args.quick, note=args.note,
                        baseline=args.baseline if args.baseline is not None else bench.RECORD)
    res["record_file"] = str(bench.write_record(record, res["record"]))
    return res


def _text_bench(r):
    return r["table"] + f"\nplot: {r['png']}\nrecord: {r['record_file']}"


BENCH = Command("bench", "speed against error of the finite-element solver, beside a naive peer "
                "and a recorded run", _add_bench, _run_bench, _text_bench, out_files=("png",))

COMMANDS = [presets_command(TracerScene), scene_command(TracerScene), ANALYTIC, SOLVE, BENCH]


def main(argv=None) -> int:
    """Run ``kramers COMMAND`` with ``argv`` (default: the process's arguments).

    Parameters
    ----------
    argv : list of str or None
        The arguments after the program name.

    Returns
    -------
    int
        The exit status: 0, 2 for bad input (one line on stderr), 130 when interrupted.
    """
    return cli_main("kramers", "Steady Kramers equation of a tracer with Coulomb friction and "
                    "shear: analytic (perturbative) and finite-element solutions.", COMMANDS, argv)
