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
ENGINE_KEYS = ("seed", "threads")
ENGINE_DEFAULTS: dict[str, Any] = {"seed": 0, "threads": 1}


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
        raise MFMError(f"{path}: not valid TOML: {e}") from None
    config = doc.pop("mfm", {})
    profiles = doc.pop("profile", {})
    base = {**ENGINE_DEFAULTS, **flatten(doc)}
    profile = profile or config.get("default_profile") or "default"
    values = dict(base)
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
    raw: dict[str, str] = {}
    if isinstance(overrides, list):
        parsed = {}
        for text in overrides:
            key, value = parse_override(text)
            parsed[key], raw[key] = value, text.split("=", 1)[1].strip()
        overrides = parsed
    overrides = dict(overrides or {})
    for key, value in overrides.items():
        if key not in base:
            raise MFMError(f"--set {key}: unknown params key{closest(key, base)}")
        if isinstance(base[key], str) and not isinstance(value, str) and key in raw:
            value = raw[key]  # --set name=3 on a string param means the string "3"
        overrides[key] = values[key] = coerce(key, value, base[key], "--set")
    return Params(
        values=values, profile=profile, overrides=overrides, config=config, source=path
    )
