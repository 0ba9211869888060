"""Reading one stage's section of `params.yaml` into that stage's params dataclass, checked.

Every field is checked by its annotation, strictly (an `int` is an int: not a bool, not a
float, not "3"; a `float` also takes an int; `X | None`, `list[X]`, `tuple[X, ...]`,
`dict[str, X]` and nested params dataclasses are followed), and by the limits declared with
`param(...)` (a range, choices, a length). A dataclass may add checks that relate several of
its fields in a `relations()` method of (ok, problem) pairs. A bad value is one `InputError`,
`<where>: <key> must be <what>, not <value>`, where `where` names the file actually read and
its section (or the CLI option that gave the value).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import operator
import types
import typing
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pipeline.core.errors import InputError

P = TypeVar("P")

DEFAULT_PARAMS = Path("params.yaml")
SHOWN_CHARS = 60  # a longer value is cut in the message, which stays one line


@dataclasses.dataclass(frozen=True)
class Limits:
    """What a value (every element, for a list or tuple) must satisfy beyond its type."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple[Any, ...] | None = None
    min_len: int | None = None  # of a list, tuple or dict
    max_len: int | None = None

    def allows(self, value: Any) -> bool:
        if value is None:  # the type decides whether None is allowed (`X | None`)
            return True
        if isinstance(value, list | tuple | dict):
            n = len(value)
            if (self.min_len is not None and n < self.min_len) or (
                self.max_len is not None and n > self.max_len
            ):
                return False
            return isinstance(value, dict) or all(self.allows(v) for v in value)
        if self.choices is not None and value not in self.choices:
            return False
        return all(b is None or test(value, b) for b, _, test in self._bounds())

    def describe(self, each: bool = False) -> str:
        """The limits in words ('>= 1 and <= 22', 'one of a, b'); `each`: of a list's items
        ('each >= 1, of length 4')."""
        item = [f"{op} {_number(b)}" for b, op, _ in self._bounds() if b is not None]
        if self.choices is not None:
            item.append("one of " + ", ".join(str(c) for c in self.choices))
        parts = [("each " if each else "") + " and ".join(item)] if item else []
        if self.min_len is not None and self.min_len == self.max_len:
            parts.append(f"of length {self.min_len}")
        else:
            if self.min_len is not None:
                parts.append(f"with at least {self.min_len} item(s)")
            if self.max_len is not None:
                parts.append(f"with at most {self.max_len} item(s)")
        return ", ".join(parts)

    def _bounds(self) -> list[tuple[float | None, str, Callable[[Any, Any], bool]]]:
        """(bound, its sign, its test) for ge, gt, le and lt."""
        return [
            (self.ge, ">=", operator.ge),
            (self.gt, ">", operator.gt),
            (self.le, "<=", operator.le),
            (self.lt, "<", operator.lt),
        ]


def _number(bound: float) -> str:
    return f"{bound:g}" if isinstance(bound, float) else str(bound)


def param(
    default: Any = dataclasses.MISSING,
    *,
    factory: Callable[[], Any] | None = None,
    **limits: Any,
) -> Any:
    """A dataclass field with `default` (or `factory`) and `Limits(**limits)`, checked on load."""
    metadata = {"limits": Limits(**limits)}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


SEED_LIMITS = {"ge": 0, "le": 2**32 - 1}  # what numpy's legacy global seed accepts


def seed_param(default: int = 0) -> Any:
    """A seed field: an integer in [0, 2^32 - 1]."""
    return param(default, **SEED_LIMITS)


def shown(value: Any) -> str:
    """`value` as it would be written in JSON (so "16" and 16 differ), cut to one short line."""
    try:
        text = json.dumps(value, ensure_ascii=False)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= SHOWN_CHARS else text[: SHOWN_CHARS - 3] + "..."


def _is_params(kind: Any) -> bool:
    return isinstance(kind, type) and dataclasses.is_dataclass(kind)


def type_name(kind: Any) -> str:
    """An annotation in words: 'an integer', 'a list of strings', 'a string or null'."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (types.UnionType, typing.Union):
        return " or ".join(type_name(a) for a in args)
    if origin in (list, tuple):
        return f"a list of {_plural(args[0])}"
    if origin is dict:
        return f"a mapping of {_plural(args[1])}"
    if _is_params(kind):
        return "a mapping"
    names = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}
    return names.get(kind, "null" if kind is type(None) else kind.__name__)


def _plural(kind: Any) -> str:
    plurals = {int: "integers", float: "numbers", str: "strings", bool: "booleans"}
    if typing.get_origin(kind) in (list, tuple):
        return f"lists of {_plural(typing.get_args(kind)[0])}"
    return plurals.get(kind) or type_name(kind)


def type_ok(kind: Any, value: Any) -> bool:
    """Whether `value` (as YAML gives it) is of annotation `kind`, strictly."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (types.UnionType, typing.Union):
        return any(type_ok(a, value) for a in args)
    if origin in (list, tuple):
        return isinstance(value, list | tuple) and all(type_ok(args[0], v) for v in value)
    if origin is dict:
        return isinstance(value, dict) and all(
            type_ok(args[0], k) and type_ok(args[1], v) for k, v in value.items()
        )
    if kind is type(None):
        return value is None
    if kind is bool:
        return isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is float:  # finite: no parameter means anything by NaN or infinity
        return type_ok(int, value) or (isinstance(value, float) and abs(value) < float("inf"))
    return isinstance(value, kind)


@functools.cache
def field_specs(cls: type) -> dict[str, tuple[Any, Limits | None]]:
    """Each field of params dataclass `cls`: (resolved annotation, its limits or None)."""
    hints = typing.get_type_hints(cls)
    return {
        f.name: (hints[f.name], f.metadata.get("limits"))
        for f in dataclasses.fields(cls)  # type: ignore[arg-type]
    }


def check_value(kind: Any, limits: Limits | None, value: Any, key: str, where: str) -> None:
    """`<where>: <key> must be <what>, not <value>` unless `value` fits `kind` and `limits`."""
    if type_ok(kind, value) and (limits is None or limits.allows(value)):
        return
    container = typing.get_origin(kind) in (list, tuple, dict)
    limited = limits.describe(container) if limits is not None else ""
    if limited and limits.choices is not None and not container:
        what = limited  # 'one of a, b' says the type
    elif limited:
        what = type_name(kind) + (", " if container else " ") + limited
    else:
        what = type_name(kind)
    raise InputError(where, f"{key} must be {what}, not {shown(value)}")


def check(params: Any, where: str, prefix: str = "") -> None:
    """Check every field of a params dataclass instance (nested ones too), then its
    `relations()`; `where` says where the values came from."""
    for name, (kind, limits) in field_specs(type(params)).items():
        value = getattr(params, name)
        if _is_params(kind) and isinstance(value, kind):
            check(value, where, f"{prefix}{name}.")
        else:
            check_value(kind, limits, value, prefix + name, where)
    relations: Callable[[], Iterable[tuple[bool, str]]] | None = getattr(params, "relations", None)
    for ok, problem in relations() if relations else ():
        if not ok:
            raise InputError(where, prefix + problem)


def params_file_given(path: Path) -> bool:
    """Whether to read `path`: it exists, or it names a file other than the default (a
    `--params` typo is then read_yaml's 'not found' error, not a silent run on defaults)."""
    return path.exists() or path != DEFAULT_PARAMS


def read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise InputError(path, "params file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise InputError(path, f"not valid YAML ({err.__class__.__name__})") from err
    if not isinstance(data, dict):
        raise InputError(path, "expected a mapping of stage sections at the top level")
    return data


def from_mapping(cls: type[P], values: Any, where: str, prefix: str = "") -> P:
    """Build params dataclass `cls` from `values`, checked; unknown keys are an error, missing
    keys use defaults. `prefix` names a nested section inside `where` ('model.')."""
    if not isinstance(values, dict):
        what = prefix[:-1] or "the content"
        raise InputError(where, f"{what} must be a mapping, not {shown(values)}")
    specs = field_specs(cls)
    unknown = sorted(set(values) - set(specs), key=str)
    if unknown:
        names = ", ".join(prefix + str(k) for k in unknown)
        raise InputError(where, f"unknown parameter(s) {names}")
    built = {}
    for name, value in values.items():
        kind, limits = specs[name]
        if _is_params(kind):
            built[name] = from_mapping(kind, value, where, f"{prefix}{name}.")
        else:
            check_value(kind, limits, value, prefix + name, where)
            built[name] = value
    params = cls(**built)
    check(params, where, prefix)
    return params


def override_value(kind: Any, text: Any) -> Any:
    """A CLI override as the field takes it: the text for a string field, else the text read
    as JSON, so `--seed 3` is 3 and `--seed abc` stays "abc" (and is then reported)."""
    if not isinstance(text, str) or type_ok(kind, text):
        return text
    try:
        return json.loads(text)
    except ValueError:
        return text


def with_overrides(params: P, overrides: dict[str, Any], where: str) -> P:
    """`params` with the CLI's overrides (option name = field name; None = not given), each
    checked and named by its option (`--seed`); the relations are checked again after."""
    given = {}
    for name, text in overrides.items():
        if text is None:
            continue
        kind, limits = field_specs(type(params))[name]
        value = override_value(kind, text)
        check_value(kind, limits, value, name, f"--{name.replace('_', '-')}")
        given[name] = value
    if not given:
        return params
    params = dataclasses.replace(params, **given)  # type: ignore[type-var]
    check(params, where)
    return params


def load_section(
    cls: type[P],
    section: str,
    path: Path = DEFAULT_PARAMS,
    overrides: dict[str, Any] | None = None,
) -> P:
    """The `section` of the params file as a checked `cls`, then the CLI's `overrides`; a
    missing section, or a missing default `params.yaml`, gives the defaults."""
    where = f"{path} [{section}]"
    values: Any = {}
    if params_file_given(path):
        values = read_yaml(path).get(section) or {}
        if not isinstance(values, dict):
            raise InputError(path, f"section '{section}' must be a mapping")
    return with_overrides(from_mapping(cls, values, where), overrides or {}, where)


def load_top_level(
    cls: type[P], path: Path = DEFAULT_PARAMS, overrides: dict[str, Any] | None = None
) -> P:
    """The top-level keys of the params file that are fields of `cls` (the other top-level
    keys are sections), checked, then the CLI's `overrides`."""
    values: dict[str, Any] = {}
    if params_file_given(path):
        data = read_yaml(path)
        values = {name: data[name] for name in field_specs(cls) if name in data}
    params = from_mapping(cls, values, str(path))
    return with_overrides(params, overrides or {}, str(path))
