"""Commands ``restitution``, ``fcc-energy`` and ``analyze`` of ``python -m md``."""

from __future__ import annotations

import numpy as np

from kramers.common import Command, ParameterError, Timer

__all__ = ["RESTITUTION", "COMMANDS"]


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

COMMANDS = [RESTITUTION]


def _raise(name, value, valid):
    raise ParameterError(name, value, valid)
