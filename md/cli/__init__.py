"""md's command line: one parser per command (``python -m md COMMAND --help``)."""

import sys

from kramers.scene import TracerScene
from md.cli.analysis import COMMANDS as ANALYSIS_COMMANDS
from md.cli.io import EXPORT_LAMMPS
from md.cli.report import JOINT, REPORT
from md.cli.run import BENCH, RUN
from md.cli.sweep import SWEEP
from md.scene import MDScene
from powdershear import cli_main, presets_command, scene_command

COMMANDS = [presets_command(MDScene, TracerScene), scene_command(MDScene)]
COMMANDS.extend([REPORT, JOINT])
COMMANDS.append(SWEEP)
COMMANDS.extend([RUN, BENCH])
COMMANDS.extend(ANALYSIS_COMMANDS)
COMMANDS.append(EXPORT_LAMMPS)


def main(argv=None) -> int:
    return cli_main("md", "Sheared molecular dynamics of cohesive dissipative Lennard-Jones "
                    "particles under Lees-Edwards boundaries, and its analysis.", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
