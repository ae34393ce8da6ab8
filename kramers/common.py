"""The old home of the shared infrastructure, now the package ``powdershear``; every name
keeps importing from here."""

from powdershear import *  # noqa: F403
from powdershear import __all__  # noqa: F401
from powdershear.cli import _Parser, _text  # noqa: F401
from powdershear.runinfo import _QUIET  # noqa: F401
from powdershear.scenes import _parse_value, _toml_value  # noqa: F401
from powdershear.validation import (  # noqa: F401
    _CREATED_DIRS,
    _first_existing,
    _is_np_int,
    _is_np_real,
    _make_dir,
    _num,
    _probe_writable,
    _range_text,
    _remove_created_dirs,
)
