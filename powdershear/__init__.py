"""powdershear: the toolkit's shared infrastructure, below the three packages (kramers,
langevin, md), which all import it and which it imports none of: validation, scenes, atomic
files, result metadata and progress, the command-line convention."""

from powdershear.environment import quarantine as _quarantine

_quarantine()  # before any package imports numba (powdershear/environment.py)

from powdershear.cli import (  # noqa: E402
    Command,
    add_scene_arguments,
    check_outputs,
    cli_main,
    presets_command,
    scene_command,
    scene_from_args,
)
from powdershear.files import atomic_savez, atomic_write_bytes, atomic_write_text  # noqa: E402
from powdershear.jsonfiles import atomic_write_json, to_jsonable  # noqa: E402
from powdershear.runinfo import Timer, progress, result_metadata, set_quiet  # noqa: E402
from powdershear.scenes import Scene, param  # noqa: E402
from powdershear.validation import (  # noqa: E402
    SEED_MAX,
    NumericalError,
    ParameterError,
    check_choice,
    check_finite_result,
    check_int,
    check_output_dir,
    check_output_file,
    check_real,
    check_seed,
)
from powdershear.version import __version__, toolkit_version  # noqa: E402

__all__ = [
    "__version__",
    "Command",
    "NumericalError",
    "ParameterError",
    "SEED_MAX",
    "Scene",
    "Timer",
    "add_scene_arguments",
    "atomic_savez",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "check_choice",
    "check_finite_result",
    "check_int",
    "check_output_dir",
    "check_output_file",
    "check_outputs",
    "check_real",
    "check_seed",
    "cli_main",
    "param",
    "presets_command",
    "progress",
    "result_metadata",
    "scene_command",
    "scene_from_args",
    "set_quiet",
    "to_jsonable",
    "toolkit_version",
]
