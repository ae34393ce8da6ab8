"""``python -m kramers COMMAND``: see ``--help`` (the commands are in :mod:`kramers.cli`)."""

import sys

from kramers.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
