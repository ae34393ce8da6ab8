"""``python -m md COMMAND``: see ``--help`` (the commands live in md.cli)."""

import sys

from md.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
