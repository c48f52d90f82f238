"""A tiny declarative schema for TOML configs: typed fields, ranges, choices, clear errors.

Each config section is a frozen dataclass whose fields carry ``spec(...)`` metadata. Loading
checks unknown keys, types and ranges and raises :class:`ConfigError` naming the file, the
dotted field, the value and what is allowed -- before anything is rendered or written.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path

from mirrorbench.errors import ConfigError


def spec(default, *, lo=None, hi=None, choices=None, length=None, doc=""):
    """A dataclass field with validation metadata (``lo``/``hi`` inclusive)."""
    meta = {"lo": lo, "hi": hi, "choices": choices, "length": length, "doc": doc}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _allowed(meta, typ) -> str:
    parts = []
    if meta.get("choices"):
        parts.append("one of " + ", ".join(repr(c) for c in meta["choices"]))
    if meta.get("length"):
        parts.append(f"a list of {meta['length']} numbers")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None or hi is not None:
        parts.append(f"in [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]")
    if not parts:
        parts.append(getattr(typ, "__name__", str(typ)))
    return "; ".join(parts)


def _check_number(x, meta, source, path, typ):
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ConfigError(source, path, x, _allowed(meta, typ))
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        raise ConfigError(source, path, x, _allowed(meta, typ))


def build(cls, data: dict | None, source: str, prefix: str = ""):
    """Instantiate dataclass ``cls`` from a TOML table, validating every field."""
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    renamed = getattr(cls, "RENAMED_FIELDS", {})
    for old in unknown:
        if old in renamed:
            new, why = renamed[old]
            raise ConfigError(source, prefix + old, data[old], f"the same value as '{prefix}{new}' (renamed: {why})")
    if unknown:
        raise ConfigError(source, prefix + unknown[0], data[unknown[0]],
                          "a known field: " + ", ".join(sorted(fields)))
    kwargs = {}
    for name, f in fields.items():
        if name not in data:
            continue
        path = prefix + name
        typ = hints[name]
        kwargs[name] = _convert(data[name], typ, f.metadata, source, path)
    return cls(**kwargs)


def upgrade_renamed(cls, data):
    """A copy of the table tree ``data`` of dataclass ``cls`` with every field an earlier version
    wrote under an old name (``RENAMED_FIELDS`` of each dataclass, nested tables included) under
    its new name: for reading files that version wrote (a report's ``run.json``). User configs are
    not upgraded: :func:`build` refuses an old name with the new one."""
    if not isinstance(data, dict) or not dataclasses.is_dataclass(cls):
        return data
    out = dict(data)
    for old, (new, _why) in getattr(cls, "RENAMED_FIELDS", {}).items():
        if old in out and new not in out:
            out[new] = out.pop(old)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        inner = [a for a in typing.get_args(typ) if dataclasses.is_dataclass(a)]
        sub = typ if dataclasses.is_dataclass(typ) else (inner[0] if inner else None)
        if sub is not None and f.name in out:
            v = out[f.name]
            out[f.name] = [upgrade_renamed(sub, x) for x in v] if isinstance(v, list) else upgrade_renamed(sub, v)
    return out


def _convert(x, typ, meta, source, path):
    origin = typing.get_origin(typ)
    args = typing.get_args(typ)
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        if x is None or (isinstance(x, str) and x.lower() == "none" and type(None) in args):
            return None
        inner = [a for a in args if a is not type(None)][0]
        return _convert(x, inner, meta, source, path)
    if dataclasses.is_dataclass(typ):
        if not isinstance(x, dict):
            raise ConfigError(source, path, x, "a table")
        return build(typ, x, source, path + ".")
    if origin is list or typ is list:
        (item,) = args or (float,)
        if not isinstance(x, list):
            raise ConfigError(source, path, x, "a list")
        if dataclasses.is_dataclass(item):
            return [_convert(v, item, {}, source, f"{path}[{i}]") for i, v in enumerate(x)]
        if meta.get("length") and len(x) != meta["length"]:
            raise ConfigError(source, path, x, _allowed(meta, typ))
        if item is int:
            return [_convert(v, int, meta, source, f"{path}[{i}]") for i, v in enumerate(x)]
        for v in x:
            _check_number(v, meta, source, path, typ)
        return [float(v) for v in x]
    if typ is bool:
        if not isinstance(x, bool):
            raise ConfigError(source, path, x, "true or false")
        return x
    if typ is str:
        if not isinstance(x, str):
            raise ConfigError(source, path, x, _allowed(meta, typ) if meta.get("choices") else "a string")
        if meta.get("choices") and x not in meta["choices"]:
            raise ConfigError(source, path, x, _allowed(meta, typ))
        return x
    if typ is int:
        if isinstance(x, float) and x.is_integer():
            x = int(x)
        if not isinstance(x, int) or isinstance(x, bool):
            raise ConfigError(source, path, x, "an integer " + _allowed(meta, typ))
        _check_number(x, meta, source, path, typ)
        return x
    if typ is float:
        _check_number(x, meta, source, path, typ)
        return float(x)
    return x


def read_toml(path) -> dict:
    """Read a TOML file, turning I/O and syntax errors into one clear ConfigError."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "(file)", str(p), "an existing TOML file")
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(p), "(syntax)", str(e), "valid TOML") from None


def parse_value(text: str):
    """Parse a ``--set`` value as a TOML literal (number, bool, list, quoted string), else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict, overrides: list[str] | dict, source: str = "--set") -> dict:
    """Apply ``key.sub=value`` overrides (strings or a dict) to a nested dict, in place-safe copy.

    List items are addressed by index: ``markers.0.side_m=0.5``.
    """
    import copy

    out = copy.deepcopy(data)
    items = overrides.items() if isinstance(overrides, dict) else []
    if not isinstance(overrides, dict):
        parsed = []
        for ov in overrides:
            if "=" not in ov:
                raise ConfigError(source, ov, ov, "key=value with a dotted key, e.g. rig.height_m=1.5")
            k, v = ov.split("=", 1)
            parsed.append((k.strip(), parse_value(v.strip())))
        items = parsed
    for key, value in items:
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            if isinstance(node, list):
                if not p.isdigit() or int(p) >= len(node):
                    raise ConfigError(source, key, value, f"an index below {len(node)} at '{p}'")
                node = node[int(p)]
            else:
                node = node.setdefault(p, {})
            if not isinstance(node, (dict, list)):
                raise ConfigError(source, key, value, f"'{p}' is a value, not a table")
        if isinstance(node, list):
            node[int(parts[-1])] = value
        else:
            node[parts[-1]] = value
    return out


def to_dict(obj) -> dict:
    """Dataclass config -> plain dict (TOML/JSON-serialisable)."""
    return dataclasses.asdict(obj)
