"""Settings of a run given as `key=value` strings (`psuite sweep --set`, `psuite reproduce --set`),
applied to a reproduction's typed configuration dataclass.

Keys are the dataclass's field names, dotted into nested dataclasses (`gps.kl_step`); values are
parsed by the field's type (int, float, bool, str, None, tuples of those). An unknown key, or a
value of the wrong type, is a `ValueError` naming the valid keys, raised before any work.

A YAML configuration file (`psuite train --config`) is a nested mapping of the same keys; its
values arrive typed (`flatten` makes dotted keys of it) and are checked against the same field
types (an int where a float is expected is accepted, a list where a tuple is).
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Mapping
from typing import Any


def setting_keys(config_type: type) -> dict[str, Any]:
    """Every settable dotted key of a config dataclass type, with its field type."""
    hints = typing.get_type_hints(config_type)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config_type):
        if not f.init:
            continue
        t = hints[f.name]
        inner = _dataclass_in(t)
        if inner is not None:
            out.update({f"{f.name}.{k}": v for k, v in setting_keys(inner).items()})
        else:
            out[f.name] = t
    return out


ADDED_LATER = "added_later"
"""Field metadata key of a setting added after results were recorded, its value the setting's value
in the runs made before it (`dataclasses.field(default=False, metadata={ADDED_LATER: False})`): a
results file whose `config` lacks the key ran at that value (`recorded_config`), whatever the
default is now. Only a value that runs exactly what those runs ran may be given."""


@functools.cache
def added_later_keys(config_type: type) -> Mapping[str, str]:
    """The dotted keys of `config_type` whose field carries `ADDED_LATER`, each with the value (as
    `--set` text) the runs made before it used (once per type: a sweep asks for every results file
    it reads)."""
    out: dict[str, str] = {}
    hints = typing.get_type_hints(config_type)
    for f in dataclasses.fields(config_type):
        if not f.init:
            continue
        inner = _dataclass_in(hints[f.name])
        if inner is not None:
            out.update({f"{f.name}.{k}": v for k, v in added_later_keys(inner).items()})
        elif ADDED_LATER in f.metadata:
            out[f.name] = setting_text(f.metadata[ADDED_LATER])
    return types.MappingProxyType(out)


def recorded_config(config_type: type | None, recorded: Mapping[str, str] | None) -> dict[str, str] | None:
    """A results file's `config` with the settings added since it was written (`ADDED_LATER`, absent
    from it) at the values the runs before them used: what that run used, comparable with
    `resolved_settings` (so after such a setting's default changes, an older file no longer matches
    a run at the default). None stays None; any other missing key stays missing (the file then
    matches no current run)."""
    if config_type is None or recorded is None:
        return None if recorded is None else dict(recorded)
    later = added_later_keys(config_type)
    return {**{k: v for k, v in later.items() if k not in recorded}, **dict(recorded)}


def unread_fields(config_type: type | None, settings: Mapping[str, Any]) -> frozenset[str]:
    """The top-level fields of `config_type` a run with `settings` never reads, every key under them
    included: those its config's `unread_fields()` names (gps-peg: the GPS runs its starts and
    variants leave out; gps-arm: the robots it leaves out), so that a default changed for one of
    them leaves the results of a sweep that runs only others complete. Types without the method,
    or None, read every field."""
    if config_type is None:
        return frozenset()
    return frozenset(getattr(apply_settings(config_type(), settings), "unread_fields", frozenset)())


def read_keys(config: Mapping[str, str] | None, unread: frozenset[str]) -> dict[str, str] | None:
    """`config`'s dotted keys outside the `unread` fields (`unread_fields`); None stays None."""
    if config is None:
        return None
    return {k: v for k, v in config.items() if k.split(".", 1)[0] not in unread}


def _dataclass_in(t: Any) -> type | None:
    if dataclasses.is_dataclass(t) and isinstance(t, type):
        return t
    return None


def _parse(value: Any, t: Any, key: str) -> Any:
    """`value` as field type `t`: parsed from a string (the command line), or checked when it
    arrived typed (YAML: an int is accepted for a float, a list for a tuple)."""
    origin, args = typing.get_origin(t), typing.get_args(t)
    if origin in (typing.Union, types.UnionType):
        none = value is None or (isinstance(value, str) and value.lower() in ("none", "null"))
        if none and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _parse(value, a, key)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError("; ".join(errors) or f"{key} cannot be None")
    if origin is tuple:
        if isinstance(value, str):
            items: Any = [s for s in value.replace("(", "").replace(")", "").split(":") if s != ""]
        elif isinstance(value, list | tuple):
            items = value
        else:
            raise ValueError(f"{key} is a list, got {value!r}")
        inner = args[0] if args else str
        return tuple(_parse(v, inner, key) for v in items)
    if not isinstance(value, str):
        if t is float and isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        if t in (bool, int, str) and type(value) is t:
            return value
        raise ValueError(f"{key} is {getattr(t, '__name__', t)}, got {value!r} ({type(value).__name__})")
    if t is bool:
        if value.lower() in ("true", "1", "yes"):
            return True
        if value.lower() in ("false", "0", "no"):
            return False
        raise ValueError(f"{key} is a bool (true/false), got {value!r}")
    if t in (int, float, str):
        try:
            return t(value)
        except ValueError as exc:
            raise ValueError(f"{key} is {t.__name__}, got {value!r}") from exc
    raise ValueError(f"{key} has type {t}, which cannot be set from the command line")


def setting_text(value: Any) -> str:
    """A setting's value as `--set` takes it (what `_parse` reads back): None as `none`, a bool as
    `true` / `false`, a tuple ':'-separated (the empty one `()`, which a sweep's grid takes)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if value == ():
        return "()"
    if isinstance(value, tuple):
        return ":".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    return str(value)


def key_values(items: list[str], option: str) -> list[tuple[str, str]]:
    """`key=value` items (of `option`, for its error) as (key, value) pairs, both stripped."""
    out = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{option} takes key=value, got {item!r}")
        out.append((key.strip(), value.strip()))
    return out


def flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested mapping (a YAML file) as dotted keys: {"bc": {"lr": 1e-3}} -> {"bc.lr": 1e-3}."""
    out: dict[str, Any] = {}
    for k, v in mapping.items():
        if not isinstance(k, str):
            raise ValueError(f"configuration keys must be strings, got {k!r}")
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, f"{key}."))
        else:
            out[key] = v
    return out


def apply_settings(config: Any, settings: Mapping[str, Any], *, _prefix: str = "") -> Any:
    """`config` (a dataclass instance) with the settings applied (a new instance; nested dataclasses
    replaced field by field)."""
    keys = setting_keys(type(config))
    unknown = sorted(set(settings) - set(keys))
    if unknown:
        raise ValueError(f"unknown setting(s) {[_prefix + k for k in unknown]} for {type(config).__name__}; "
                         f"valid: {', '.join(_prefix + k for k in sorted(keys))}")
    nested: dict[str, dict[str, Any]] = {}
    direct: dict[str, Any] = {}
    for key, text in settings.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = text
        else:
            direct[head] = _parse(text, keys[key], _prefix + key)
    for head, sub in nested.items():
        direct[head] = apply_settings(getattr(config, head), sub, _prefix=f"{_prefix}{head}.")
    return dataclasses.replace(config, **direct)


def resolved_settings(config_type: type | None, settings: Mapping[str, Any]) -> dict[str, str] | None:
    """Every settable key of `config_type`'s default instance with `settings` applied, as `--set`
    text (None for a reproduction without settings): what a run actually used, defaults included,
    so that a results file made before a default changed is told apart from one made after."""
    if config_type is None:
        return None
    config = apply_settings(config_type(), settings)
    out = {}
    for key in sorted(setting_keys(config_type)):
        value = config
        for part in key.split("."):
            value = getattr(value, part)
        out[key] = setting_text(value)
    return out


def check_settings(config_type: type | None, settings: Mapping[str, Any], *, name: str) -> None:
    """Raise ValueError now (before any work) for settings `config_type` cannot take."""
    if not settings:
        return
    if config_type is None:
        raise ValueError(f"{name} takes no settings (got {sorted(settings)})")
    keys = setting_keys(config_type)
    unknown = sorted(set(settings) - set(keys))
    if unknown:
        raise ValueError(f"unknown setting(s) {unknown} for {name}; valid: {', '.join(sorted(keys))}")
    for key, text in settings.items():
        _parse(text, keys[key], key)
