"""``python -m kramers COMMAND``: see ``--help``."""

import sys

from kramers._cli_analytic import COMMAND as _analytic_command
from kramers._cli_fem import BENCH as _fem_bench
from kramers._cli_fem import SOLVE as _fem_solve
from kramers.scene import TracerScene
from powdershear import cli_main, presets_command, scene_command

COMMANDS = [presets_command(TracerScene), scene_command(TracerScene)]
COMMANDS.append(_analytic_command)
COMMANDS += [_fem_solve, _fem_bench]


def main(argv=None) -> int:
    return cli_main("kramers", "Steady Kramers equation of a tracer with Coulomb friction and "
                    "shear: analytic (perturbative) and finite-element solutions.", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
