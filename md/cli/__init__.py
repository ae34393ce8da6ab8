"""md's command line: one parser per command (``python -m md COMMAND --help``)."""

import sys

from kramers.common import cli_main, presets_command, scene_command
from kramers.scene import TracerScene
from md._cli_analysis import COMMANDS as ANALYSIS_COMMANDS
from md._cli_io import EXPORT_LAMMPS
from md._cli_report import REPORT
from md._cli_run import BENCH, RUN
from md._cli_sweep import SWEEP
from md.scene import MDScene

COMMANDS = [presets_command(MDScene, TracerScene), scene_command(MDScene)]
COMMANDS.append(REPORT)
COMMANDS.append(SWEEP)
COMMANDS.extend([RUN, BENCH])
COMMANDS.extend(ANALYSIS_COMMANDS)
COMMANDS.append(EXPORT_LAMMPS)


def main(argv=None) -> int:
    return cli_main("md", "Sheared molecular dynamics of cohesive dissipative Lennard-Jones "
                    "particles under Lees-Edwards boundaries, and its analysis.", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
