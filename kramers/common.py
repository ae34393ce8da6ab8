"""Infrastructure shared by the three packages: validation, scenes, atomic files, command lines.

It lives in ``kramers`` because ``langevin`` and ``md`` may import ``kramers`` and not the other
way round. Nothing here knows any physics.

* :class:`ParameterError` -- the one exception for bad input. Its message is one line that names
  the parameter, the value given and the valid range; the command lines print it and exit 2.
* :func:`param` and :class:`Scene` -- frozen, validated parameter objects, loadable from TOML,
  from presets and from ``key=value`` overrides.
* :func:`atomic_write_text`, :func:`atomic_write_json`, :func:`atomic_write_bytes`,
  :func:`atomic_savez` -- write to a temporary file in the same folder, fsync, rename.
* :func:`cli_main` and :class:`Command` -- the ``python -m PKG <command>`` convention: ``--json``
  prints one JSON object on stdout and nothing else, ``--out DIR`` saves ``result.json`` with the
  scene, the toolkit version, the seed and the timings.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
import os
import platform
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

__all__ = [
    "ParameterError",
    "check_real",
    "check_int",
    "check_choice",
    "check_seed",
    "check_output_dir",
    "check_output_file",
    "check_finite_result",
    "NumericalError",
    "SEED_MAX",
    "param",
    "Scene",
    "atomic_write_text",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_savez",
    "toolkit_version",
    "result_metadata",
    "to_jsonable",
    "Command",
    "cli_main",
    "progress",
    "Timer",
]


# --------------------------------------------------------------------------------------------
# errors and validation
# --------------------------------------------------------------------------------------------
class ParameterError(ValueError):
    """Bad input. ``str(err)`` is one line naming the parameter, the value and the valid range."""

    def __init__(self, name: str, value: Any, valid: str, detail: str = ""):
        self.name, self.value, self.valid = name, value, valid
        msg = f"parameter '{name}': got {value!r}; valid: {valid}"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)


def _num(v) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def _range_text(lo, hi, lo_open, hi_open) -> str:
    if lo is None and hi is None:
        return "any finite number"
    if hi is None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    if lo is None:
        return f"{'<' if hi_open else '<='} {_num(hi)}"
    return f"{'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"


def check_real(name: str, value: Any, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, hi_open: bool = False) -> float:
    """Return ``float(value)`` if it is a finite real number in the given range, else raise."""
    valid = "a finite number " + _range_text(lo, hi, lo_open, hi_open)
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not _is_np_real(value):
        raise ParameterError(name, value, valid, "wrong type")
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(name, value, valid)
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ParameterError(name, value, valid)
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise ParameterError(name, value, valid)
    return x


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """Return ``int(value)`` if it is an integer in ``[lo, hi]``, else raise."""
    valid = "an integer " + _range_text(lo, hi, False, False)
    if isinstance(value, bool):
        raise ParameterError(name, value, valid, "wrong type")
    if isinstance(value, float) or _is_np_real(value):
        if not (math.isfinite(float(value)) and float(value).is_integer()):
            raise ParameterError(name, value, valid, "wrong type")
        value = int(value)
    if not isinstance(value, int) and not _is_np_int(value):
        raise ParameterError(name, value, valid, "wrong type")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ParameterError(name, value, valid)
    return v


#: Seeds of every command: [0, 2^32 - 1] (what every random generator here and in LAMMPS can
#: take without folding the value).
SEED_MAX = 2**32 - 1


def check_seed(name: str, value: Any) -> int:
    """A random seed: an integer in [0, SEED_MAX]."""
    return check_int(name, value, 0, SEED_MAX)


class NumericalError(ParameterError):
    """A result came out non-finite (overflow, a diverging solve): the inputs named are outside
    what the numerics can represent. Exit status 2, like any bad input."""


def check_finite_result(what: str, values: Any, name: str, value: Any, valid: str) -> None:
    """Raise :class:`NumericalError` blaming parameter ``name`` unless every number in ``values``
    (a number, an array, or nested dicts/lists of them) is finite; ``what`` names the result."""
    import numpy as np

    def bad(v) -> bool:
        if isinstance(v, Mapping):
            return any(bad(x) for x in v.values())
        if isinstance(v, (list, tuple)):
            return any(bad(x) for x in v)
        if isinstance(v, np.ndarray):
            return v.dtype.kind in "fc" and not bool(np.all(np.isfinite(v)))
        if isinstance(v, (bool, np.bool_)) or v is None or isinstance(v, str):
            return False
        if isinstance(v, (int, float, np.integer, np.floating)):
            return not math.isfinite(float(v))
        return False

    if bad(values):
        raise NumericalError(name, value, valid, f"{what} is not finite")


def _first_existing(p: Path) -> Path:
    q = p
    while not q.exists() and q != q.parent:
        q = q.parent
    return q


def _probe_writable(d: Path, name: str, value: Any, valid: str) -> None:
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-test.", dir=d)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise ParameterError(name, str(value), valid, f"cannot write in {d}: "
                             f"{e.strerror or e}") from None


#: folders made by check_output_dir/check_output_file in this process, newest last; the command
#: line removes those still empty when the command fails
_CREATED_DIRS: list[Path] = []


def _make_dir(d: Path, name: str, value: Any, valid: str) -> None:
    base = _first_existing(d)
    if not base.is_dir():
        raise ParameterError(name, str(value), valid, f"{base} is a file, not a folder")
    missing = []
    q = d
    while q != base:
        missing.append(q)
        q = q.parent
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ParameterError(name, str(value), valid, f"cannot create {d}: "
                             f"{e.strerror or e}") from None
    _CREATED_DIRS.extend(reversed(missing))
    _probe_writable(d, name, value, valid)


def check_output_dir(name: str, path: str | os.PathLike) -> Path:
    """Make sure ``path`` is (or can be made) a writable folder; create it. Raise otherwise."""
    valid = "a writable folder (existing, or one that can be created)"
    if isinstance(path, str) and not path.strip():
        raise ParameterError(name, path, valid, "empty path")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ParameterError(name, str(path), valid, "an existing file, not a folder")
    _make_dir(p, name, path, valid)
    return p


def check_output_file(name: str, path: str | os.PathLike) -> Path:
    """Make sure a file can be written at ``path`` (its folder is created). Raise otherwise."""
    valid = "a file path in a writable folder"
    if isinstance(path, str) and not path.strip():
        raise ParameterError(name, path, valid, "empty path")
    p = Path(path)
    if p.is_dir():
        raise ParameterError(name, str(path), valid, "an existing folder, not a file")
    if p.exists() and not os.access(p, os.W_OK):
        raise ParameterError(name, str(path), valid, "an existing file that cannot be written")
    _make_dir(p.parent if str(p.parent) else Path("."), name, path, valid)
    return p


def _remove_created_dirs() -> None:
    """Remove the folders the output checks made that are still empty (a refused command
    leaves nothing behind)."""
    while _CREATED_DIRS:
        d = _CREATED_DIRS.pop()
        try:
            d.rmdir()
        except OSError:
            pass


def check_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ParameterError(name, value, "one of " + ", ".join(map(str, choices)))
    return value


def _is_np_real(v) -> bool:
    try:
        import numpy as np
    except ImportError:  # pragma: no cover
        return False
    return isinstance(v, (np.floating, np.integer)) and not isinstance(v, np.bool_)


def _is_np_int(v) -> bool:
    import numpy as np

    return isinstance(v, np.integer)


# --------------------------------------------------------------------------------------------
# scenes
# --------------------------------------------------------------------------------------------
def param(default: Any, *, lo: float | None = None, hi: float | None = None,
          lo_open: bool = False, hi_open: bool = False, choices: Sequence[str] | None = None,
          doc: str = "", unit: str = "") -> Any:
    """A dataclass field with its validation rule and documentation.

    The kind (float, int, bool, str) is taken from the type of ``default``.
    """
    kind = type(default).__name__
    meta = dict(lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices, doc=doc,
                unit=unit, kind=kind)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Scene:
    """Base of the frozen, validated parameter objects.

    Subclasses are ``@dataclass(frozen=True)`` with fields made by :func:`param`, a ``KIND``
    string, and ``PRESETS``: a mapping from preset name to ``(description, {field: value})``.
    Cross-field rules go in :meth:`_check`.
    """

    KIND: ClassVar[str] = "scene"
    PRESETS: ClassVar[Mapping[str, tuple[str, Mapping[str, Any]]]] = {}

    def __post_init__(self):
        for f in dataclasses.fields(self):
            m = f.metadata
            if "kind" not in m:
                continue
            v = getattr(self, f.name)
            kind = m["kind"]
            if kind == "float":
                v = check_real(f.name, v, m["lo"], m["hi"], m["lo_open"], m["hi_open"])
            elif kind == "int":
                v = check_int(f.name, v, m["lo"], m["hi"])
            elif kind == "bool":
                if not isinstance(v, bool):
                    raise ParameterError(f.name, v, "true or false", "wrong type")
            elif kind == "str":
                if m["choices"] is not None:
                    v = check_choice(f.name, v, m["choices"])
                elif not isinstance(v, str):
                    raise ParameterError(f.name, v, "a string", "wrong type")
            object.__setattr__(self, f.name, v)
        self._check()

    def _check(self) -> None:
        """Cross-field validation; raise :class:`ParameterError`."""

    # ---- construction -----------------------------------------------------------------
    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls) if "kind" in f.metadata]

    @classmethod
    def _translate(cls, d: dict[str, Any]) -> dict[str, Any]:
        """Hook: accept alternative inputs (e.g. a temperature instead of kappa)."""
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = ""):
        d = dict(d)
        kind = d.pop("kind", cls.KIND)
        if kind != cls.KIND:
            raise ParameterError("kind", kind, f"'{cls.KIND}' for this command"
                                 + (f" (in {source})" if source else ""))
        d = cls._translate(d)
        names = cls.field_names()
        for k in d:
            if k not in names:
                raise ParameterError(k, d[k], "a known key: " + ", ".join(names),
                                     f"unknown key{' in ' + source if source else ''}")
        return cls(**d)

    @classmethod
    def from_toml(cls, path: str | os.PathLike):
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ParameterError("scene", str(path), "a preset name or an existing TOML file: "
                                 + ", ".join(cls.PRESETS)) from None
        except IsADirectoryError:
            raise ParameterError("scene", str(path), "a preset name or a TOML file",
                                 "a folder, not a file") from None
        except OSError as e:
            raise ParameterError("scene", str(path), "a readable TOML file",
                                 f"cannot read it: {e.strerror or e}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            detail = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise ParameterError("scene", str(path), "a TOML file", f"not valid TOML: {detail}") from None
        if not data:  # an empty file is almost always a mistake, not "all defaults"
            raise ParameterError("scene", str(path), "a TOML file with at least one key (write "
                                 f"kind = \"{cls.KIND}\" for all defaults)", "the file is empty")
        return cls.from_dict(data, source=str(path))

    @classmethod
    def preset(cls, name: str):
        if name not in cls.PRESETS:
            raise ParameterError("scene", name, "a preset: " + ", ".join(cls.PRESETS)
                                 + ", or a TOML file")
        return cls.from_dict(dict(cls.PRESETS[name][1]))

    @classmethod
    def load(cls, spec: str | os.PathLike | None):
        """A preset name, a TOML path, or None for the default preset (the first one)."""
        if spec is None:
            return cls.preset(next(iter(cls.PRESETS))) if cls.PRESETS else cls()
        s = str(spec)
        if s in cls.PRESETS:
            return cls.preset(s)
        if s.endswith(".toml") or os.path.exists(s):
            return cls.from_toml(s)
        raise ParameterError("scene", s, "a preset: " + ", ".join(cls.PRESETS) + ", or a TOML file")

    def with_overrides(self, overrides: Mapping[str, Any] | Iterable[str]):
        """Return a copy with fields replaced; strings ``key=value`` are parsed by field kind."""
        if not isinstance(overrides, Mapping):
            parsed = {}
            for item in overrides:
                if "=" not in item:
                    raise ParameterError("set", item, "key=value")
                k, v = item.split("=", 1)
                parsed[k.strip()] = v.strip()
            overrides = parsed
        kinds = {f.name: f.metadata.get("kind") for f in dataclasses.fields(self)}
        values = {}
        for k, v in overrides.items():
            if k not in kinds or kinds[k] is None:
                alt = self._translate({k: v})
                if alt != {k: v}:  # an accepted alternative input, such as temperature
                    alt = {kk: _parse_value(kinds.get(kk), vv, kk) for kk, vv in alt.items()}
                    values.update(alt)
                    continue
                raise ParameterError(k, v, "a known key: " + ", ".join(self.field_names()),
                                     "unknown key")
            values[k] = _parse_value(kinds[k], v, k)
        return dataclasses.replace(self, **values)

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    # ---- output -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = {"kind": self.KIND}
        d.update({k: getattr(self, k) for k in self.field_names()})
        return d

    def to_toml(self) -> str:
        lines = [f"# {type(self).__name__} (toolkit {toolkit_version()})"]
        for f in dataclasses.fields(self):
            if "kind" not in f.metadata:
                continue
            m = f.metadata
            if m["doc"]:
                lines.append(f"# {m['doc']}" + (f" [{m['unit']}]" if m["unit"] else ""))
            lines.append(f"{f.name} = {_toml_value(getattr(self, f.name))}")
        return "kind = " + _toml_value(self.KIND) + "\n" + "\n".join(lines) + "\n"

    def save(self, path: str | os.PathLike) -> Path:
        return atomic_write_text(path, self.to_toml())

    @classmethod
    def describe(cls) -> str:
        out = io.StringIO()
        for f in dataclasses.fields(cls):
            m = f.metadata
            if "kind" not in m:
                continue
            rng = (("one of " + ", ".join(m["choices"])) if m["choices"] else
                   _range_text(m["lo"], m["hi"], m["lo_open"], m["hi_open"])
                   if m["kind"] in ("float", "int") else m["kind"])
            out.write(f"  {f.name:<22} {m['kind']:<5} default {f.default!r:<10} {rng}"
                      f"{'  [' + m['unit'] + ']' if m['unit'] else ''}  {m['doc']}\n")
        return out.getvalue()


def _parse_value(kind: str | None, v: Any, name: str) -> Any:
    if not isinstance(v, str):
        return v
    try:
        if kind == "float":
            return float(v)
        if kind == "int":
            return int(v)
        if kind == "bool":
            if v.lower() in ("true", "1", "yes"):
                return True
            if v.lower() in ("false", "0", "no"):
                return False
            raise ValueError
    except ValueError:
        raise ParameterError(name, v, f"a value of kind {kind}", "wrong type") from None
    return v


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    return json.dumps(str(v))


# --------------------------------------------------------------------------------------------
# atomic files
# --------------------------------------------------------------------------------------------
def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def to_jsonable(obj: Any) -> Any:
    """Numbers, arrays, dataclasses and paths to plain JSON types (NaN/inf become null)."""
    import numpy as np

    if isinstance(obj, Scene):
        return obj.to_dict()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {k: to_jsonable(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n")


def atomic_savez(path: str | os.PathLike, **arrays) -> Path:
    """``numpy.savez`` through a temporary file (no pickled objects: load with allow_pickle=False)."""
    import numpy as np

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


# --------------------------------------------------------------------------------------------
# metadata, timing, progress
# --------------------------------------------------------------------------------------------
def toolkit_version() -> str:
    from kramers import __version__

    return __version__


def result_metadata(scene: Any = None, seed: int | None = None,
                    timings: Mapping[str, float] | None = None, **extra) -> dict[str, Any]:
    """What every saved result carries: scene, toolkit version, seed, timings, platform."""
    import numpy as np

    meta = {
        "toolkit_version": toolkit_version(),
        "scene": to_jsonable(scene) if scene is not None else None,
        "seed": seed,
        "timings": dict(timings or {}),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }
    meta.update(extra)
    return meta


class Timer:
    """``with Timer() as t: ...; t.seconds``"""

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.seconds = float("nan")
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0
        return False


_QUIET = False


def progress(iterable: Iterable | None = None, total: int | None = None, desc: str = "",
             enabled: bool | None = None):
    """A tqdm bar on a terminal; silent under ``--json``, in CI and when stderr is not a tty."""
    from tqdm.auto import tqdm

    if enabled is None:
        enabled = (not _QUIET) and sys.stderr.isatty() and not os.environ.get("CI")
    return tqdm(iterable, total=total, desc=desc, disable=not enabled, leave=False)


# --------------------------------------------------------------------------------------------
# command lines
# --------------------------------------------------------------------------------------------
@dataclass
class Command:
    """One subcommand: ``add_arguments(parser)`` declares options, ``run(args) -> dict``.

    ``run`` returns a JSON-able dict of results. It may include ``scene`` (a Scene), ``seed``
    and ``timings``; :func:`cli_main` moves them into ``meta``. ``text(result) -> str`` renders
    it for a terminal (default: an indented listing).
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], dict]
    text: Callable[[dict], str] | None = None
    scene_class: type | None = None  # adds --scene and --set when given
    saves: bool = True  # adds --out
    default_scene: str | None = None  # the preset used without --scene (None: the first)
    out_files: tuple[str, ...] = ()  # argument names of output files, checked before run
    out_dirs: tuple[str, ...] = ()  # argument names of output folders (besides --out)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def add_scene_arguments(p: argparse.ArgumentParser, scene_class: type,
                        default: str | None = None) -> None:
    names = ", ".join(scene_class.PRESETS) or "none"
    default = default or next(iter(scene_class.PRESETS), None)
    p.set_defaults(_default_scene=default)
    p.add_argument("--scene", metavar="FILE|PRESET", default=None,
                   help=f"a TOML file or a preset ({names}); default: {default}")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override a scene field (repeatable); see the 'presets' command")


def scene_from_args(args: argparse.Namespace, scene_class: type, **direct) -> Any:
    """The scene from ``--scene`` and ``--set``, then the command's own flags (not None)."""
    spec = getattr(args, "scene", None)
    scene = scene_class.load(spec if spec is not None else getattr(args, "_default_scene", None))
    if getattr(args, "set", None):
        scene = scene.with_overrides(args.set)
    direct = {k: v for k, v in direct.items() if v is not None}
    if direct:
        scene = scene.with_overrides(direct)
    return scene


def _text(result: Mapping, indent: int = 0) -> str:
    out = []
    for k, v in result.items():
        if isinstance(v, Mapping):
            out.append(" " * indent + f"{k}:")
            out.append(_text(v, indent + 2))
        elif isinstance(v, list) and len(v) > 8:
            out.append(" " * indent + f"{k}: [{len(v)} values]")
        else:
            out.append(" " * indent + f"{k}: {v}")
    return "\n".join(out)


def cli_main(prog: str, description: str, commands: Sequence[Command],
             argv: Sequence[str] | None = None) -> int:
    """Parse, run, print (text or one JSON object) and save. Returns the exit status."""
    global _QUIET
    parser = _Parser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"powdershear {toolkit_version()} ({prog})",
                        help="print the toolkit's version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    by_name = {}
    for c in commands:
        sp = sub.add_parser(c.name, help=c.help, description=c.help)
        if c.scene_class is not None:
            add_scene_arguments(sp, c.scene_class, c.default_scene)
        if c.saves:
            sp.add_argument("--out", metavar="DIR", default=None,
                            help="folder for result.json and other files (written atomically)")
        sp.add_argument("--json", action="store_true",
                        help="print one JSON object on stdout and nothing else")
        c.add_arguments(sp)
        by_name[c.name] = c
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    cmd = by_name[args.command]
    _QUIET = bool(args.json)
    t0 = time.perf_counter()
    _CREATED_DIRS.clear()
    try:
        if args.json:  # keep stdout clean: anything printed by libraries goes to stderr
            real_stdout, sys.stdout = sys.stdout, sys.stderr
        try:
            check_outputs(args, cmd)  # before any work: a bad path must not cost a run
            result = dict(cmd.run(args))
        finally:
            if args.json:
                sys.stdout = real_stdout
    except ParameterError as e:
        _remove_created_dirs()
        print(f"{prog} {cmd.name}: error: {e}", file=sys.stderr)
        return 2
    except (OverflowError, ZeroDivisionError, FloatingPointError, MemoryError) as e:
        # a safety net, not a contract: inputs should be refused before they overflow
        _remove_created_dirs()
        print(f"{prog} {cmd.name}: numerical failure: {type(e).__name__}: "
              f"{str(e).splitlines()[0] if str(e) else ''} (exit 3: please report the command)",
              file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"{prog} {cmd.name}: interrupted; files already written are complete",
              file=sys.stderr)
        return 130
    _CREATED_DIRS.clear()
    status = int(result.pop("exit_status", 0) or 0)
    failure = result.pop("failure", None)
    timings = dict(result.pop("timings", {}) or {})
    timings.setdefault("total_seconds", time.perf_counter() - t0)
    meta = result_metadata(result.pop("scene", None), result.pop("seed", None), timings,
                           command=f"{prog} {' '.join(sys.argv[1:] if argv is None else argv)}")
    result["meta"] = meta
    out = getattr(args, "out", None)
    if out:
        path = atomic_write_json(Path(out) / "result.json", result)
        result.setdefault("result_file", str(path))
    if args.json:
        sys.stdout.write(json.dumps(to_jsonable(result), allow_nan=False) + "\n")
    else:
        shown = {k: v for k, v in result.items() if k != "meta"}
        print(cmd.text(result) if cmd.text else _text(to_jsonable(shown)))
    if status:
        print(f"{prog} {cmd.name}: error: {failure or 'failed'}", file=sys.stderr)
    return status


def check_outputs(args: argparse.Namespace, cmd: Command) -> None:
    """Check ``--out`` and the command's other output paths; create the folders."""
    out = getattr(args, "out", None)
    if cmd.saves and out is not None:
        check_output_dir("out", out)
    for name in cmd.out_dirs:
        v = getattr(args, name, None)
        if v is not None:
            check_output_dir(name.replace("_", "-"), v)
    for name in cmd.out_files:
        v = getattr(args, name, None)
        if v is not None:
            check_output_file(name.replace("_", "-"), v)


def presets_command(*scene_classes: type) -> Command:
    """``presets``: list the shipped presets and the fields of each scene kind."""

    def add(p):
        p.add_argument("name", nargs="?", default=None, help="show this preset as TOML")

    def run(args):
        if args.name is not None:
            for cls in scene_classes:
                if args.name in cls.PRESETS:
                    s = cls.preset(args.name)
                    return {"name": args.name, "description": cls.PRESETS[args.name][0],
                            "toml": s.to_toml(), "scene": s}
            names = [n for cls in scene_classes for n in cls.PRESETS]
            raise ParameterError("name", args.name, "a preset: " + ", ".join(names))
        return {cls.KIND: {n: d for n, (d, _) in cls.PRESETS.items()} for cls in scene_classes}

    def text(res):
        if "toml" in res:
            return f"# {res['description']}\n{res['toml']}"
        out = []
        for cls in scene_classes:
            out.append(f"{cls.KIND} scenes ({cls.__name__}); fields:")
            out.append(cls.describe().rstrip())
            out.append("  presets:")
            out += [f"    {n:<18} {d}" for n, (d, _) in cls.PRESETS.items()]
        return "\n".join(out)

    return Command("presets", "list the shipped presets, or print one as TOML", add, run, text,
                   saves=False)


def scene_command(scene_class: type) -> Command:
    """``scene``: resolve --scene and --set and print (or save) the resulting TOML."""

    def add(p):
        p.add_argument("--write", metavar="FILE", default=None, help="save the scene as TOML")

    def run(args):
        s = scene_from_args(args, scene_class)
        if args.write:
            s.save(args.write)
        return {"toml": s.to_toml(), "scene": s}

    return Command("scene", "resolve a scene (preset or TOML plus overrides) and print it as TOML",
                   add, run, text=lambda r: r["toml"], scene_class=scene_class, saves=False,
                   out_files=("write",))
