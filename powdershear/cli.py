"""The command-line convention of ``python -m kramers|langevin|md``: commands, ``--json``,
``--out``, ``--scene``/``--set``, ``--version``, one-line errors with exit status 2."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from powdershear.environment import pending_error
from powdershear.jsonfiles import atomic_write_json, to_jsonable
from powdershear.runinfo import result_metadata, set_quiet
from powdershear.validation import (
    _CREATED_DIRS,
    ParameterError,
    _remove_created_dirs,
    check_output_dir,
    check_output_file,
)
from powdershear.version import toolkit_version

__all__ = [
    "Command",
    "add_scene_arguments",
    "check_outputs",
    "cli_main",
    "os_error_text",
    "presets_command",
    "scene_command",
    "scene_from_args",
]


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
    env_error = pending_error()
    if env_error:
        print(f"{prog} {cmd.name}: error: {env_error}", file=sys.stderr)
        return 2
    set_quiet(bool(args.json))
    _ignore_sigxfsz()
    t0 = time.perf_counter()
    _CREATED_DIRS.clear()
    try:
        # under --json stdout carries one JSON object: Python's and native libraries' output
        # (BLAS, SuperLU) go to stderr while the command runs
        with _stdout_to_stderr(bool(args.json)):
            check_outputs(args, cmd)  # before any work: a bad path must not cost a run
            result = dict(cmd.run(args))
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
    except OSError as e:  # a full disk, a file too large, a read-only place, a name too long
        _remove_created_dirs()
        print(f"{prog} {cmd.name}: error: {os_error_text(e, _output_paths(args, cmd))}",
              file=sys.stderr)
        return 2
    _CREATED_DIRS.clear()
    if args.json:
        sys.stdout.write(json.dumps(to_jsonable(result), allow_nan=False) + "\n")
    else:
        shown = {k: v for k, v in result.items() if k != "meta"}
        print(cmd.text(result) if cmd.text else _text(to_jsonable(shown)))
    if status:
        print(f"{prog} {cmd.name}: error: {failure or 'failed'}", file=sys.stderr)
    return status


def os_error_text(e: OSError, paths: Sequence[str] = ()) -> str:
    """One line for an OS error on output: the path (the error's, else the command's output
    paths), the reason and its errno name; what to do for the common ones."""
    import errno as _errno

    code = _errno.errorcode.get(e.errno or 0, "")
    where = e.filename if e.filename is not None else (", ".join(map(str, paths)) or "output")
    where = str(where)
    if len(where) > 200:
        where = where[:80] + f"...({len(where)} characters)..." + where[-40:]
    reason = (e.strerror or str(e) or type(e).__name__).splitlines()[0] if (e.strerror or str(e)) \
        else type(e).__name__
    hint = {"ENOSPC": "free space there and rerun (with --resume where the command has it)",
            "EFBIG": "the file size limit (ulimit -f) is reached; raise it or write elsewhere",
            "EDQUOT": "the disk quota is used up; free space or write elsewhere",
            "ENAMETOOLONG": "use a shorter path",
            "EACCES": "choose a folder you can write in", "EPERM": "choose a folder you can write in",
            "EROFS": "the file system is read-only; choose another folder"}.get(code, "")
    text = f"cannot write {where}: {reason}" + (f" ({code})" if code else "")
    return text + (f"; {hint}" if hint else "")


def _output_paths(args: argparse.Namespace, cmd: Command) -> list[str]:
    names = (["out"] if cmd.saves else []) + list(cmd.out_dirs) + list(cmd.out_files)
    return [str(getattr(args, n)) for n in names if getattr(args, n, None) is not None]


def _ignore_sigxfsz() -> None:
    """A file size limit (ulimit -f) then fails the write with EFBIG, reported in one line,
    instead of killing the process."""
    import signal

    if hasattr(signal, "SIGXFSZ"):
        try:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        except (ValueError, OSError):  # not the main thread
            pass


@contextlib.contextmanager
def _stdout_to_stderr(enabled: bool):
    """Point file descriptor 1 (and ``sys.stdout``) at stderr while the block runs; restored
    after, so that only what the caller prints then reaches stdout."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    try:
        saved = os.dup(1)
        os.dup2(2, 1)
    except OSError:  # no descriptor 1 or 2 (a daemon): Python's stdout is redirected still
        saved = None
    real_stdout, sys.stdout = sys.stdout, sys.stderr
    try:
        yield
    finally:
        sys.stdout = real_stdout
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        if saved is not None:
            _flush_c_stdio()
            os.dup2(saved, 1)
            os.close(saved)


def _flush_c_stdio() -> None:
    """Flush the C library's stdout buffer (native code's printf) before fd 1 is restored."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):
        pass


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
