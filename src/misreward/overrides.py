"""The one way to change a config: dotted paths into its (nested) dataclass fields.

``apply(cfg, {"rl.steps": 120000, "reward.hidden": "256,256,256"})`` is what ``misreward run
--set KEY=VALUE`` and the convenience flags (``--rl-steps`` is ``rl.steps``), study factors
(``lr`` is ``reward.lr``; any dotted path is a factor too), a study's JSON ``base``, ``settings``
and ``preset(**overrides)`` all go through. A string is parsed by the field's declared type (the
CLI's case); a number is made the field's int or float, as the factors always did; a dict for a
dataclass field sets the fields it names, an instance replaces the whole field. A field may name
its own parser in its metadata (``RewardConfig.hidden`` reads ``128x64``, ``128,64``, ``linear``).

Hand-written rather than ``tyro``: tyro builds a whole argparse CLI from a dataclass, while what is
needed here is setting one path of an existing config from a string or a JSON value (study files,
factors, settings), keeping the presets' values and the hashes they give (``RLConfig.kwargs`` is
an untyped dict tyro cannot parse), with our one-line errors; the part tyro would add (typed
string parsing) is the few lines of ``_parse``.
"""

from __future__ import annotations

import json
import types
import typing
from dataclasses import fields, is_dataclass, replace
from typing import Any, Mapping

from misreward.errors import MisrewardError, check

_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def apply(obj, overrides: Mapping[str, Any]):
    """``obj`` (a dataclass) with each dotted path of ``overrides`` set, in order."""
    for path, value in overrides.items():
        obj = set_path(obj, path, value)
    return obj


def is_path(obj, path: str) -> bool:
    """Whether ``path`` names a setting of ``obj`` (a field, or a field of a nested config)."""
    for part in path.split("."):
        if not (is_dataclass(obj) and part in {f.name for f in fields(obj)}):
            return False
        obj = getattr(obj, part)
    return True


def parse_assignment(text: str) -> tuple[str, str]:
    """``rl.steps=120000`` -> ("rl.steps", "120000")."""
    path, sep, value = text.partition("=")
    check(bool(sep and path.strip()), f"--set must look like KEY=VALUE with a dotted KEY (e.g. rl.steps=120000); got {text!r}")
    return path.strip(), value.strip()


def set_path(obj, path: str, value: Any, _where: str = ""):
    head, _, rest = path.partition(".")
    where = f"{_where}{head}"
    known = {f.name: f for f in fields(obj)}
    check(head in known, f"unknown setting {where!r}; known under {_where.rstrip('.') or 'the config'}: {', '.join(known)}")
    hint = typing.get_type_hints(type(obj))[head]
    current = getattr(obj, head)
    if rest:
        check(is_dataclass(current), f"{where} is a single setting, not a group: {path!r} names nothing")
        return replace(obj, **{head: set_path(current, rest, value, f"{where}.")})
    parse = known[head].metadata.get("parse")
    return replace(obj, **{head: parse(value) if parse else _value(hint, value, where, current)})


def _value(hint, value: Any, where: str, current: Any):
    if is_dataclass(hint):
        if isinstance(value, hint):
            return value
        check(isinstance(value, dict), f"{where} is a group of settings; set its fields ({where}.NAME=VALUE) or give an object")
        return apply(current, {k: v for k, v in value.items()})
    if isinstance(value, str):
        return _parse(hint, value, where)
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:  # one value is a tuple of one, as the CLI reads "seeds=2"
        return tuple(_parse(args[0], v, where) if isinstance(v, str) else _value(args[0], v, where, None)
                     for v in (value if isinstance(value, (list, tuple)) else [value]))
    if hint in (int, float) and isinstance(value, (int, float)) and not isinstance(value, bool):
        check(hint is float or float(value).is_integer(), f"{where} must be an integer; got {value!r}")
        return hint(value)
    return value


def _parse(hint, text: str, where: str):
    """A CLI string as a value of type ``hint``; one line naming the setting when it is not one."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    low = text.strip().lower()
    if origin in (typing.Union, types.UnionType):  # X | None
        if low in ("none", "null"):
            return None
        hint = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(hint), typing.get_args(hint)
    try:
        if hint is bool:
            check(low in _TRUE + _FALSE, f"{where} must be true or false; got {text!r}")
            return low in _TRUE
        if hint in (int, float):
            return _value(hint, float(text) if hint is float else int(text), where, None)
        if origin is tuple:
            return tuple(_parse(args[0], v.strip(), where) for v in text.split(",") if v.strip())
        if hint is dict or origin is dict:
            value = json.loads(text)
            check(isinstance(value, dict), f"{where} must be a JSON object; got {text!r}")
            return value
    except (ValueError, TypeError):
        raise MisrewardError(f"{where} must be {getattr(hint, '__name__', hint)}; got {text!r}") from None
    return text
