"""``python -m kramers solve`` and ``python -m kramers bench`` (kramers.fem, kramers.bench)."""

from __future__ import annotations

import warnings

from powdershear import Command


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
    p.add_argument("--formulation", default="factored", help="factored (default) or plain")
    p.add_argument("--mesh", default="graded", help="graded (default) or uniform")
    p.add_argument("--h-max", type=float, default=None, help="largest element size")
    p.add_argument("--moment-order", type=int, default=2,
                   help="highest moment <|q|^n> whose truncated share must be below tol/10, so that "
                        "the moments meet tol (default 2: the moments printed)")


def _run_solve(args):
    from kramers import fem

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        sol = fem.solve(g=args.g, nu=args.nu, a=args.a, tol=args.tol, radius=args.radius,
                        order=args.order, formulation=args.formulation, mesh=args.mesh,
                        h_max=args.h_max, moment_order=args.moment_order)
    d = sol.to_dict()
    timings = d.pop("timings")
    d["warnings"] = [str(w.message) for w in caught]
    if not sol.converged:
        import sys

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
    from pathlib import Path

    from kramers import bench
    from powdershear import check_output_file

    here = Path(args.out) if args.out else Path(".")
    png = args.png if args.png is not None else str(here / "fem_bench.png")
    record = args.record if args.record is not None else str(here / "kramers_bench.json")
    check_output_file("png", png)
    check_output_file("record", record)
    res = bench.run(png=png, quick=args.quick, note=args.note,
                    baseline=args.baseline if args.baseline is not None else bench.RECORD)
    res["record_file"] = str(bench.write_record(record, res["record"]))
    return res


def _text_bench(r):
    return r["table"] + f"\nplot: {r['png']}\nrecord: {r['record_file']}"


BENCH = Command("bench", "speed against error of the finite-element methods, with the naive "
                "baseline in the same run", _add_bench, _run_bench, _text_bench, out_files=("png",))
