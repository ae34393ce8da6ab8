"""``python -m langevin COMMAND``: see ``--help``."""

import sys

from kramers.scene import TracerScene
from langevin._cli import RUN_COMMAND, SPATIAL_COMMAND
from langevin.bench import BENCH_COMMAND
from langevin.spatial import SpatialTracerScene
from powdershear import cli_main, presets_command, scene_command

COMMANDS = [presets_command(TracerScene, SpatialTracerScene), scene_command(TracerScene)]
COMMANDS.append(RUN_COMMAND)
COMMANDS.append(BENCH_COMMAND)
COMMANDS.append(SPATIAL_COMMAND)


def main(argv=None) -> int:
    return cli_main("langevin", "Tracer Langevin ensembles with Coulomb friction and shear.",
                    COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
