"""``python -m langevin COMMAND``: see ``--help`` (the commands live in langevin.cli)."""

import sys

from langevin.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
