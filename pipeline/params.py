"""params.toml: a base table, profile overrides, and typed ``--set key=value`` overrides.

Every parameter is addressed by its flattened dotted key (``tactile.images.size``). The ``[mfm]``
table is engine configuration, not a parameter, and ``[profile.NAME]`` tables hold overrides;
an override may only change a key the base table defines, and must keep its type.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from .errors import MFMError

#: Keys every stage's identity includes: the seed its RNGs derive from and the thread count that
#: changes floating-point results of torch and BLAS.
ENGINE_KEYS = ("seed", "threads", "isa")
ENGINE_DEFAULTS: dict[str, Any] = {"seed": 0, "threads": 1, "isa": "portable"}
ENGINE_RANGES = {"seed": "int [0, 9223372036854775807]", "threads": "int [1, 1024]",
                 "isa": "str portable|native"}


def flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested TOML tables to ``{"a.b.c": value}``; lists and scalars are values."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, full + "."))
        else:
            flat[full] = value
    return flat


def closest(key: str, known: list[str] | set[str]) -> str:
    """A ``"; closest known key: X"`` suffix for error messages, or ``""``."""
    import difflib

    match = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.5)
    return f"; closest known key: {match[0]}" if match else ""


def _type_name(value: Any) -> str:
    return {bool: "bool", int: "int", float: "float", str: "string", list: "list"}.get(
        type(value), type(value).__name__
    )


def coerce(key: str, value: Any, reference: Any, where: str) -> Any:
    """Check ``value`` against the type of the base value ``reference``; ints widen to float."""
    if isinstance(reference, bool) or isinstance(value, bool):
        if type(value) is not type(reference):
            raise MFMError(
                f"{where}: {key} expects {_type_name(reference)}, got {value!r} "
                f"({_type_name(value)})"
            )
        return value
    if isinstance(reference, float) and isinstance(value, int):
        return float(value)
    if type(value) is not type(reference):
        raise MFMError(
            f"{where}: {key} expects {_type_name(reference)}, got {value!r} ({_type_name(value)})"
        )
    return value


def parse_override(text: str) -> tuple[str, Any]:
    """``key=value`` with a TOML value (``3``, ``1e-4``, ``true``, ``"s"``, ``[1, 2]``).

    A bare word that is not valid TOML (``--set model=full``) is taken as a string.
    """
    if "=" not in text:
        raise MFMError(f"--set {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    if not key:
        raise MFMError(f"--set {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


# -- declared types and ranges ---------------------------------------------------------------
#
# ``[mfm.ranges.<table>]`` in params.toml, written right after the table it describes, gives a
# spec per key: ``"int [1, inf)"``, ``"float (0, 1]"``, ``"str fail|quarantine"``, ``"bool"``,
# ``"list[float] [0, inf) len 7"``, ``"list[str] FT|FVT len >= 1"``, ``"timestamp"`` (ISO 8601),
# ``"dir holding A B"`` (a folder, relative to the workspace, holding files A and B; ``dir?``
# also accepts a path where nothing exists). Every value, after the profile and ``--set``, is
# checked before anything runs; a bad one is an MFMError naming the key, the value, where it
# was set and what is allowed.


class Range:
    """One parsed spec (see above)."""

    __slots__ = ("spec", "kind", "elem", "lo", "hi", "lo_open", "hi_open", "choices", "length",
                 "min_length", "holding", "optional")

    def __init__(self, spec: str):
        import re

        self.spec = spec
        self.lo = self.hi = None
        self.lo_open = self.hi_open = False
        self.choices: list[str] | None = None
        self.length: int | None = None
        self.min_length: int | None = None
        self.holding: list[str] = []
        self.optional = False
        rest = spec.strip()
        m = re.match(r"(list\[(int|float|str)\]|int|float|str|bool|timestamp|dir\??)\s*(.*)$",
                     rest)
        if not m:
            raise ValueError(f"unknown type in {spec!r} (expected int, float, str, bool, "
                             f"timestamp, dir, list[int|float|str])")
        self.kind = "list" if m.group(1).startswith("list") else m.group(1).rstrip("?")
        self.optional = m.group(1) == "dir?"
        self.elem = m.group(2) if self.kind == "list" else self.kind
        rest = m.group(3).strip()
        lm = re.search(r"\blen\s*(>=)?\s*(\d+)\s*$", rest)
        if lm:
            if self.kind != "list":
                raise ValueError(f"len in {spec!r}: only lists have a length")
            if lm.group(1):
                self.min_length = int(lm.group(2))
            else:
                self.length = int(lm.group(2))
            rest = rest[: lm.start()].strip()
        if self.kind == "dir":
            hm = re.match(r"holding\s+(.+)$", rest)
            if rest and not hm:
                raise ValueError(f"{spec!r}: expected 'dir holding FILE ...'")
            self.holding = hm.group(1).split() if hm else []
            return
        im = re.match(r"([\[(])\s*(-?inf|[-+0-9.eE]+)\s*,\s*(-?inf|[-+0-9.eE]+)\s*([\])])$", rest)
        if im:
            if self.elem not in ("int", "float"):
                raise ValueError(f"{spec!r}: an interval needs a numeric type")
            self.lo, self.hi = float(im.group(2)), float(im.group(3))
            self.lo_open, self.hi_open = im.group(1) == "(", im.group(4) == ")"
        elif rest:
            if self.elem != "str":
                raise ValueError(f"{spec!r}: choices need a string type")
            self.choices = rest.split("|")

    def describe(self) -> str:
        what = {"int": "an int", "float": "a number", "str": "a string", "bool": "true or false",
                "timestamp": "an ISO 8601 time (2019-06-03T09:00:00Z)"}
        if self.kind == "dir":
            files = " and ".join(self.holding)
            s = f"a folder holding {files}" if files else "a folder"
            return s + (" (or a path where nothing exists)" if self.optional else "")
        base = what[self.elem]
        if self.lo is not None:
            base += (f" in {'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}"
                     f"{')' if self.hi_open else ']'}")
        if self.choices:
            base = "one of " + ", ".join(f'"{c}"' for c in self.choices)
        if self.kind == "list":
            n = (f"{self.length} " if self.length is not None else
                 f"at least {self.min_length} " if self.min_length else "")
            return f"a list of {n}values, each {base}"
        return base

    def problem(self, value: Any, root: Path | None) -> str | None:
        """Why ``value`` does not fit, or None."""
        if self.kind == "list":
            if not isinstance(value, list):
                return "not a list"
            if self.length is not None and len(value) != self.length:
                return f"it has {len(value)}"
            if self.min_length is not None and len(value) < self.min_length:
                return f"it has {len(value)}"
            for i, v in enumerate(value):
                why = self._scalar(v, root)
                if why:
                    return f"element {i}: {why}"
            return None
        return self._scalar(value, root)

    def _scalar(self, v: Any, root: Path | None) -> str | None:
        import math

        if self.elem == "bool":
            return None if isinstance(v, bool) else "not true or false"
        if self.elem in ("int", "float"):
            if isinstance(v, bool) or not isinstance(v, int | float) or (
                    self.elem == "int" and not isinstance(v, int)):
                return f"not {'an int' if self.elem == 'int' else 'a number'}"
            if not math.isfinite(v) and not (self.lo is not None and (
                    v == self.hi == math.inf or v == self.lo == -math.inf)):
                return "not finite"
            if self.lo is not None:
                if v < self.lo or (self.lo_open and v == self.lo) or v > self.hi or (
                        self.hi_open and v == self.hi):
                    return "out of range"
            return None
        if not isinstance(v, str):
            return "not a string"
        if self.kind == "timestamp":
            from datetime import datetime

            try:
                datetime.fromisoformat(v.replace("Z", "+00:00"))
            except ValueError:
                return "not an ISO 8601 time"
            return None
        if self.kind == "dir":
            p = Path(v)
            p = p if p.is_absolute() or root is None else root / p
            if not p.exists() and not p.is_symlink():
                return None if self.optional else f"{p} does not exist"
            if not p.is_dir():
                return f"{p} is not a folder"
            lacking = [f for f in self.holding if not (p / f).is_file()]
            if lacking:
                return f"{p} lacks {', '.join(lacking)}"
            return None
        if self.choices is not None and v not in self.choices:
            return "not one of those"
        return None


def _num(x: float) -> str:
    if x in (float("inf"), -float("inf")):
        return "inf" if x > 0 else "-inf"
    return str(int(x)) if x.is_integer() and abs(x) < 1e16 else repr(x)


def parse_ranges(table: dict[str, Any], where: str) -> dict[str, Range]:
    out: dict[str, Range] = {}
    for key, spec in flatten(table).items():
        if not isinstance(spec, str):
            raise MFMError(f"{where} [mfm.ranges]: {key} = {spec!r}: expected a spec string "
                           f"such as \"int [1, inf)\"")
        try:
            out[key] = Range(spec)
        except ValueError as e:
            raise MFMError(f"{where} [mfm.ranges]: {key}: {e}") from None
    return out


def check_ranges(values: dict[str, Any], ranges: dict[str, Range], origin: dict[str, str],
                 root: Path | None, where: str) -> None:
    """Raise an MFMError for the first value outside its declared range."""
    for key in ranges:
        if key not in values:
            raise MFMError(f"{where} [mfm.ranges] declares {key!r}, which is not a params "
                           f"key{closest(key, values)}")
    for key, rng in ranges.items():
        why = rng.problem(values[key], root)
        if why:
            import json

            raise MFMError(f"params {key} = {json.dumps(values[key])} ({origin.get(key, where)}):"
                           f" {why}; expected {rng.describe()}")


class Params:
    """The resolved parameters of one run: base values, then the profile, then ``--set``."""

    __slots__ = ("values", "profile", "overrides", "config", "source")

    def __init__(self, values: dict[str, Any], profile: str, overrides: dict[str, Any],
                 config: dict[str, Any], source: Path | None):
        self.values, self.profile, self.overrides = values, profile, overrides
        self.config, self.source = config, source

    def select(self, declared: list[str], stage: str) -> dict[str, Any]:
        """The values of the keys a stage declared; a declared table prefix selects its keys."""
        out: dict[str, Any] = {}
        for key in declared:
            if key in self.values:
                out[key] = self.values[key]
                continue
            prefix = key + "."
            sub = {k: v for k, v in self.values.items() if k.startswith(prefix)}
            if not sub:
                raise MFMError(
                    f"stage {stage} declares params key {key!r}, which "
                    f"{self.source or 'params.toml'} does not define{closest(key, self.values)}"
                )
            out.update(sub)
        for key in ENGINE_KEYS:
            out[key] = self.values[key]
        return dict(sorted(out.items()))


def duplicate_key(text: str) -> tuple[str, int, int] | None:
    """The first dotted key a TOML text sets twice, with the two line numbers (tomllib says
    only "Cannot overwrite a value" and where). Reads ``[table]`` headers and ``key = value``
    lines; multi-line values and inline tables are skipped."""
    import re

    seen: dict[str, int] = {}
    table = ""
    in_string = False
    for n, line in enumerate(text.splitlines(), start=1):
        if line.count('"""') % 2 or line.count("'''") % 2:
            in_string = not in_string
            continue
        if in_string:
            continue
        s = line.split("#", 1)[0].strip() if '"' not in line.split("#", 1)[0] else line.strip()
        m = re.fullmatch(r"\[\s*([A-Za-z0-9_.\-\s\"]+?)\s*\]", s)
        if m:
            table = m.group(1).replace('"', "").replace(" ", "")
            if table in seen:
                return table, seen[table], n
            seen[table] = n
            continue
        m = re.match(r"([A-Za-z0-9_\-\.\"]+)\s*=", s)
        if m:
            key = (table + "." if table else "") + m.group(1).replace('"', "")
            if key in seen:
                return key, seen[key], n
            seen[key] = n
    return None


def load_params(
    path: Path, profile: str | None = None, overrides: list[str] | dict[str, Any] | None = None
) -> Params:
    """Read ``path`` and resolve ``profile`` and ``overrides`` (``key=value`` strings or a dict)."""
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise MFMError(f"{path}: not found (the workspace needs a params.toml)") from None
    except tomllib.TOMLDecodeError as e:
        dup = duplicate_key(path.read_text(errors="replace"))
        raise MFMError(f"{path}: not valid TOML: {e}"
                       + (f" (the key {dup[0]!r} is set twice: lines {dup[1]} and {dup[2]})"
                          if dup else "")) from None
    config = doc.pop("mfm", {})
    profiles = doc.pop("profile", {})
    base = {**ENGINE_DEFAULTS, **flatten(doc)}
    profile = profile or config.get("default_profile") or "default"
    values = dict(base)
    origin = dict.fromkeys(base, f"set in {path.name}")
    if profile != "default" or profile in profiles:
        if profile not in profiles:
            known = ", ".join(sorted(profiles)) or "none"
            raise MFMError(f"{path}: no [profile.{profile}] table (profiles: {known})")
        for key, value in flatten(profiles[profile]).items():
            if key not in base:
                raise MFMError(
                    f"{path}: [profile.{profile}] sets unknown key {key!r}{closest(key, base)}"
                )
            values[key] = coerce(key, value, base[key], f"{path} [profile.{profile}]")
            origin[key] = f"[profile.{profile}] of {path.name}"
    raw: dict[str, str] = {}
    if isinstance(overrides, list):
        parsed = {}
        for text in overrides:
            key, value = parse_override(text)
            if key in parsed:
                raise MFMError(f"--set {key} is given twice ({raw[key]} and "
                               f"{text.split('=', 1)[1].strip()}): say which one you mean")
            parsed[key], raw[key] = value, text.split("=", 1)[1].strip()
        overrides = parsed
    overrides = dict(overrides or {})
    for key, value in overrides.items():
        if key not in base:
            raise MFMError(f"--set {key}: unknown params key{closest(key, base)}")
        if isinstance(base[key], str) and not isinstance(value, str) and key in raw:
            value = raw[key]  # --set name=3 on a string param means the string "3"
        overrides[key] = values[key] = coerce(key, value, base[key], "--set")
        origin[key] = "--set"
    ranges = parse_ranges({**ENGINE_RANGES, **config.get("ranges", {})}, str(path))
    check_ranges(values, ranges, origin, path.parent, str(path))
    return Params(
        values=values, profile=profile, overrides=overrides, config=config, source=path
    )
