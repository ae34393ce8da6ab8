"""``python -m kramers analytic``: the perturbative solution's moments, marginals and negative region.

Dimensionless by default (``--g``, ``--a``, ``--psi``; without them the default scene ``free``,
g = a = psi = 0); with ``--scene``/``--set`` the inputs are
physical (TracerScene, reduced by docs/units.md) and ``--g``/``--a`` override the reduced values;
the output then also carries the moments in p-units and the marginals per unit velocity.
"""

from __future__ import annotations

import math

import numpy as np

from kramers.analytic import UNITS, PerturbativeSolution
from kramers.scene import TracerScene
from powdershear import (
    Command,
    ParameterError,
    Timer,
    check_finite_result,
    check_int,
    check_real,
    scene_from_args,
)

ORDERS = (2, 3, 4)


def _add(p):
    p.add_argument("--g", type=float, default=None, help="shear g = gamma-dot/(D kappa^2) (default 0)")
    p.add_argument("--a", type=float, default=None, help="gradient a = eps A / kappa^4 (default 0)")
    p.add_argument("--psi", type=float, default=None, help="node angle psi [rad] (default 0)")
    p.add_argument("--theta-points", type=int, default=37,
                   help="number of rotation angles theta on [0, pi] (default 37)")
    p.add_argument("--marginal-max", type=float, default=10.0,
                   help="marginals on [-X, X] in q-units (default 10)")
    p.add_argument("--marginal-points", type=int, default=101, help="marginal grid size (default 101)")
    p.add_argument("--rays", type=int, default=72, help="rays for the negative region (default 72)")


def _run(args) -> dict:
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


def _text(res: dict) -> str:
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


COMMAND = Command("analytic", "the paper's perturbative solution (App. D-F): rotated moments "
                  "(closed form and quadrature), marginals, negative region", _add, _run, _text,
                  scene_class=TracerScene, default_scene="free")
