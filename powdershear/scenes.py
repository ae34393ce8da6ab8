"""Scenes: frozen, self-checking dataclasses of parameters (``param`` fields with ranges, units and
docs), presets, TOML files and ``key=value`` overrides."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from powdershear.files import atomic_write_text
from powdershear.validation import ParameterError, _range_text, check_choice, check_int, check_real
from powdershear.version import toolkit_version

__all__ = [
    "Scene",
    "param",
]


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


