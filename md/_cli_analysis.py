"""Commands ``restitution``, ``fcc-energy`` and ``analyze`` of ``python -m md``."""

from __future__ import annotations

import numpy as np

from kramers.common import Command, ParameterError, Timer

__all__ = ["RESTITUTION", "FCC_ENERGY", "COMMANDS"]


# --------------------------------------------------------------------------------------------
# restitution
# --------------------------------------------------------------------------------------------
def _add_restitution(p):
    p.add_argument("--zeta", type=float, default=1.0, help="dashpot zeta* (default 1)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="incident relative speed at r >= r_c, sqrt(eps/m) (default 1)")
    p.add_argument("--cutoff", type=float, default=3.0, help="LJ cutoff r_c (default 3)")
    p.add_argument("--curve", action="store_true",
                   help="also the curves of Fig. 1: e(zeta*) for the two incident speeds")
    p.add_argument("--plot", metavar="PNG", default=None, help="write Fig. 1 as a PNG")


def _run_restitution(args):
    from md import restitution as R

    with Timer() as t:
        c = R.restitution_coefficient(args.zeta, args.speed, args.cutoff)
        res = {"e": c.e, "e_contact": c.e_contact, "e_well": c.e_well, "zeta": c.zeta,
               "speed": c.speed, "speed_contact_in": c.speed_contact_in,
               "speed_contact_out": c.speed_contact_out, "speed_out": c.speed_out,
               "contact_time": c.contact_time, "min_distance": c.min_distance,
               "touched": c.touched, "cutoff": c.cutoff,
               "definition": "e = |v_out| / |v_in| of the relative velocity at r >= r_c "
                             "(e_contact: at r = sigma; e_well: at r = 2^(1/6) sigma)"}
        if args.curve or args.plot:
            zetas = np.round(np.linspace(0.0, 3.2, 33), 10)
            res["fig1"] = R.fig1_curve(zetas, cutoff=args.cutoff)
        if args.plot:
            _plot_fig1(res["fig1"], args.plot)
            res["plot"] = args.plot
    res["timings"] = {"seconds": t.seconds}
    return res


def _plot_fig1(fig1, path):
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kramers.common import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(4.5, 3.4))
    for c, ls in zip(fig1["curves"], ("-", "--"), strict=False):
        ax.plot(fig1["zeta"], c["e"], ls, label=f"v = {c['speed']:.3f}")
    ax.set_xlabel(r"$\zeta^*$")
    ax.set_ylabel("e")
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


RESTITUTION = Command("restitution", "restitution coefficient e of a head-on two-body LJ + dashpot "
                      "collision (paper Fig. 1)", _add_restitution, _run_restitution)

# --------------------------------------------------------------------------------------------
# fcc-energy
# --------------------------------------------------------------------------------------------
def _add_fcc(p):
    p.add_argument("--density", type=float, action="append", default=None,
                   help="crystal density n* (repeatable; default 0.8 0.9 1.0 1.0915)")
    p.add_argument("--face", choices=("100", "111"), action="append", default=None,
                   help="face (repeatable; default both)")
    p.add_argument("--cutoff", type=float, default=3.0, help="LJ cutoff r_c (default 3)")
    p.add_argument("--target", type=float, default=3.5,
                   help="Delta E to locate: the density at which each energy equals it")


def _run_fcc(args):
    from md import fcc

    dens = args.density or [0.8, 0.9, 1.0, 1.0915]
    faces = args.face or list(fcc.FACES)
    with Timer() as t:
        rows = fcc.activation_table(dens, faces, args.cutoff)
        where = {f: {q: fcc.density_for(args.target, f, q, cutoff=args.cutoff)
                     for q in fcc.QUANTITIES} for f in faces}
    return {"rows": rows, "density_reproducing_target": where, "target": args.target,
            "timings": {"seconds": t.seconds}}


def _text_fcc(res):
    out = [f"{'n*':>7} {'face':>5} {'binding':>8} {'hop':>7} {'top-hol':>8} {'bridge':>8} {'top':>7}"]
    for r in res["rows"]:
        out.append(f"{r['density']:7.4f} {r['face']:>5} {r['binding']:8.3f} {r['hop_barrier']:7.3f}"
                   f" {r['top_barrier']:8.3f} {r['bridge_binding']:8.3f} {r['top_binding']:7.3f}")
    out.append(f"density at which each energy equals {res['target']:g} eps (None: not in 0.35..1.3):")
    for f, d in res["density_reproducing_target"].items():
        out.append(f"  ({f}) " + ", ".join(f"{q}: {v if v is None else round(v, 3)}" for q, v in d.items()))
    return "\n".join(out)


FCC_ENERGY = Command("fcc-energy", "energy of a gas particle above an FCC wall and the activation "
                     "energies (paper Appendix B)", _add_fcc, _run_fcc, _text_fcc)

COMMANDS = [RESTITUTION, FCC_ENERGY]


def _raise(name, value, valid):
    raise ParameterError(name, value, valid)
