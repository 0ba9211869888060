"""Reading a params file (`params.yaml`) and one stage's section of it into that stage's params
dataclass, checked.

The file fails closed. It must be UTF-8 (a leading BOM is dropped) and a YAML mapping whose
top-level names are all in `TOP_LEVEL` (the stage sections, `SECTIONS`, and the top-level keys,
`TOP_LEVEL_KEYS`); a duplicate key at any level, an anchor, an alias or a merge key (`<<`), a
syntax error and an unknown name are each one `InputError` giving the line (and column) and the
key. A section a command reads must be present and a mapping: `section: {}` (an explicit empty
mapping) means its defaults, while a missing section, or one that is null, a list, a number or
a string, is an error. Keys missing inside a section, or at the top level (the roots,
`sampler`), take their defaults. Only when there is no params file at all at the default path
(`params.yaml`) does a command run on the defaults (`params_file_given`).

Every field is checked by its annotation, strictly (an `int` is an int: not a bool, not a
float, not "3"; a `float` also takes an int; `X | None`, `list[X]`, `tuple[X, ...]`,
`dict[str, X]` and nested params dataclasses are followed), and by the limits declared with
`param(...)` (a range, choices, a length). A dataclass may add checks that relate several of
its fields in a `relations()` method of (ok, problem) pairs. A bad value is one `InputError`,
`<where>: <key> must be <what>, not <value>`, where `where` names the file actually read and
its section (or the CLI option that gave the value); values are shown cut short (`shown`),
never serialised whole.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import operator
import reprlib
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pipeline.core.errors import InputError

P = TypeVar("P")

DEFAULT_PARAMS = Path("params.yaml")
SHOWN_CHARS = 60  # a longer value is cut in the message, which stays one line
# The stage sections of a params file (every one a command reads, as in params.yaml and
# profiles/*.yaml) and its top-level scalar keys (`DataRoots`, `SamplerParam`); a test checks
# them against what pipeline/cli.py reads.
SECTIONS = frozenset({
    "scenes", "synth", "sample_frames", "make_tiny_vlm", "pretrain_tiny_vlm", "extract_tokens",
    "train_ae", "encode_targets", "score", "export_gaussians", "select_tokens", "answer",
    "lora", "train_splat", "released", "import_checkpoint", "ablate", "distributed",
})  # fmt: skip
TOP_LEVEL_KEYS = frozenset({"scenes_root", "qa_root", "splits_root", "sampler"})
TOP_LEVEL = SECTIONS | TOP_LEVEL_KEYS
SUGGEST_CUTOFF = 0.75  # how alike an unknown key and a known one are to suggest it (difflib)
MAX_DEPTH = 32  # YAML nesting a params file may have (its own is 4 deep); deeper is refused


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
    released: Any = dataclasses.MISSING,
    quiet_default: bool = False,
    affects_output: bool = True,
    **limits: Any,
) -> Any:
    """A dataclass field with `default` (or `factory`) and `Limits(**limits)`, checked on load.

    `released`: the value that does what the released SplatTalk code does, which makes the
    field a released-mode switch (docs/released.md tables them all). `quiet_default`: while
    the field holds its default it is left out of `fingerprint_values`, so that adding it
    kept the stamps of outputs made before it existed. `affects_output=False` (a worker
    count): never in `fingerprint_values`, since no output depends on it."""
    metadata: dict[str, Any] = {
        "limits": Limits(**limits),
        "quiet_default": quiet_default,
        "affects_output": affects_output,
    }
    if released is not dataclasses.MISSING:
        metadata["released"] = released
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


SEED_LIMITS = {"ge": 0, "le": 2**32 - 1}  # what numpy's legacy global seed accepts


def seed_param(default: int = 0) -> Any:
    """A seed field: an integer in [0, 2^32 - 1]."""
    return param(default, **SEED_LIMITS)


def fingerprint_values(params: Any) -> dict[str, Any]:
    """`dataclasses.asdict(params)` for a fingerprint, less the fields no output depends on
    and the `quiet_default` fields that hold their defaults."""
    values = dataclasses.asdict(params)
    for f in dataclasses.fields(params):
        quiet = f.metadata.get("quiet_default") and values[f.name] == f.default
        if quiet or not f.metadata.get("affects_output", True):
            del values[f.name]
    return values


def shown(value: Any) -> str:
    """`value` as it would be written in JSON (so "16" and 16 differ), cut to one short line.

    Encoded piece by piece and stopped once past the limit, so a huge value (a list of a
    million items, a structure of shared references) costs no more than its first few items.
    """
    text = ""
    try:
        for piece in json.JSONEncoder(ensure_ascii=False).iterencode(value):
            text += piece
            if len(text) > SHOWN_CHARS:
                break
    except (TypeError, ValueError):
        text = reprlib.repr(value)
    return text if len(text) <= SHOWN_CHARS else text[: SHOWN_CHARS - 3] + "..."


def key_name(key: Any) -> str:
    """A mapping key as a message names it: bare when a plain name, else as `shown` writes it
    (so a key holding a newline cannot break the one line)."""
    return key if isinstance(key, str) and key.isidentifier() else shown(key)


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
    `--params` typo is then read_params' 'not found' error, not a silent run on defaults)."""
    return path.exists() or path != DEFAULT_PARAMS


class RefusedYAML(yaml.MarkedYAMLError):
    """Valid YAML that a params file may not hold (a duplicate key, an anchor, an alias)."""


class ParamsLoader(yaml.SafeLoader):
    """The safe loader, refusing anchors, aliases and merge keys (so nothing is expanded: no
    "billion laughs"), nesting deeper than `MAX_DEPTH`, and duplicate keys at any level."""

    depth = 0  # of the node being composed

    def compose_node(self, parent: Any, index: Any) -> Any:
        """The next node, unless it is an alias or has an anchor, or is nested too deep."""
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            refused = "anchors and aliases (&, *) are not allowed in a params file"
            raise RefusedYAML(problem=refused, problem_mark=event.start_mark)
        if self.depth >= MAX_DEPTH:
            refused = f"nested deeper than {MAX_DEPTH} levels"
            raise RefusedYAML(problem=refused, problem_mark=event.start_mark)
        self.depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        """The mapping of `node`, unless a key is a merge key (<<) or comes twice."""
        first: dict[Any, int] = {}  # key -> the line it is first on
        for key_node, _ in node.value:
            mark = key_node.start_mark
            if key_node.tag == "tag:yaml.org,2002:merge":
                refused = "merge keys (<<) are not allowed in a params file"
                raise RefusedYAML(problem=refused, problem_mark=mark)
            key = self.construct_object(key_node, deep=True)
            try:
                seen = key in first
            except TypeError:  # unhashable: the safe loader says so
                continue
            if seen:
                problem = f"duplicate key {key_name(key)} (first at line {first[key]})"
                raise RefusedYAML(problem=problem, problem_mark=mark)
            first[key] = mark.line + 1
        return super().construct_mapping(node, deep)


def _at(mark: yaml.Mark) -> str:
    """Where `mark` is, 1-based, as the messages say it."""
    return f"line {mark.line + 1}, column {mark.column + 1}"


def _compose(text: str, where: Path) -> tuple[yaml.Node | None, Any]:
    """The YAML document of `text` read with `ParamsLoader`: (its node tree, its value); a
    YAML error is one line giving its line and column."""
    try:
        loader = ParamsLoader(text)  # the reader checks every character here
        try:
            node = loader.get_single_node()
            return node, None if node is None else loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        at = "" if mark is None else f"{_at(mark)}: "
        said = "" if isinstance(err, RefusedYAML) else "not valid YAML: "
        raise InputError(where, f"{at}{said}{err.problem or err.context}") from err
    except yaml.reader.ReaderError as err:  # a control character, at `position` in `text`
        line = text.count("\n", 0, err.position) + 1
        problem = f"line {line}: not valid YAML: {err.reason} (character #x{err.character:04x})"
        raise InputError(where, problem) from err
    except yaml.YAMLError as err:
        raise InputError(where, f"not valid YAML ({err.__class__.__name__})") from err


def _key_lines(node: yaml.Node | None, prefix: str = "") -> dict[str, int]:
    """The 1-based line of every mapping key under `node`, by its dotted name."""
    lines: dict[str, int] = {}
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode):
                lines[prefix + key.value] = key.start_mark.line + 1
                lines.update(_key_lines(value, f"{prefix}{key.value}."))
    return lines


def _unknown(keys: Iterable[Any], known: list[str], lines: Mapping[str, int], prefix: str) -> str:
    """Unknown `keys` named for a message (after `prefix`), each with its line and the known
    name closest to it: 'select_token (line 40; did you mean select_tokens?)'."""
    named = []
    for key in sorted(keys, key=str):
        dotted = prefix + str(key)
        notes = [f"line {lines[dotted]}"] if dotted in lines else []
        close = difflib.get_close_matches(str(key), known, 1, SUGGEST_CUTOFF)
        notes += [f"did you mean {prefix}{close[0]}?"] if close else []
        named.append(prefix + key_name(key) + (f" ({'; '.join(notes)})" if notes else ""))
    return ", ".join(named)


@dataclasses.dataclass(frozen=True)
class ParamsFile:
    """A params file as read: its top-level mapping and the line of each key by its dotted
    name (`train_splat.model.near`), for the messages."""

    path: Path
    data: dict[str, Any]
    lines: dict[str, int]

    def within(self, section: str) -> dict[str, int]:
        """The lines of the keys in `section`, by their names inside it (`model.near`)."""
        inside = f"{section}."
        return {k[len(inside) :]: n for k, n in self.lines.items() if k.startswith(inside)}


def parse_params(raw: bytes, path: Path) -> ParamsFile:
    """The bytes `raw` of params file `path`, read and checked as the module docstring says:
    UTF-8, YAML without duplicates or aliases, a mapping of known top-level names."""
    try:
        text = raw.decode("utf-8-sig")  # drops a BOM
    except UnicodeDecodeError as err:
        line = raw.count(b"\n", 0, err.start) + 1
        problem = f"line {line}: not UTF-8 text (byte 0x{raw[err.start]:02x})"
        raise InputError(path, problem) from err
    node, data = _compose(text, path)
    if not isinstance(data, dict):
        raise InputError(path, "expected a mapping of stage sections at the top level")
    lines = _key_lines(node)
    if unknown := set(data) - TOP_LEVEL:
        names = _unknown(unknown, sorted(TOP_LEVEL), lines, "")
        raise InputError(path, f"unknown section(s) or top-level key(s) {names}")
    return ParamsFile(path, data, lines)


def read_params(path: Path) -> ParamsFile:
    """Params file `path`, read and checked (`parse_params`); not there is an error."""
    if path.is_dir():
        raise InputError(path, "a folder, not a params file")
    if not path.is_file():
        raise InputError(path, "params file not found")
    return parse_params(path.read_bytes(), path)


def read_yaml(path: Path) -> dict[str, Any]:
    """The top-level mapping of params file `path`, read and checked (`read_params`)."""
    return read_params(path).data


def from_mapping(
    cls: type[P],
    values: Any,
    where: str,
    prefix: str = "",
    lines: Mapping[str, int] | None = None,
) -> P:
    """Build params dataclass `cls` from `values`, checked; unknown keys are an error (named
    with their line in `lines`, by dotted name), missing keys use defaults. `prefix` names a
    nested section inside `where` ('model.')."""
    if not isinstance(values, dict):
        what = prefix[:-1] or "the content"
        raise InputError(where, f"{what} must be a mapping, not {shown(values)}")
    specs = field_specs(cls)
    if unknown := set(values) - set(specs):
        names = _unknown(unknown, list(specs), lines or {}, prefix)
        raise InputError(where, f"unknown parameter(s) {names}")
    built = {}
    for name, value in values.items():
        kind, limits = specs[name]
        if _is_params(kind):
            built[name] = from_mapping(kind, value, where, f"{prefix}{name}.", lines)
        else:
            check_value(kind, limits, value, prefix + name, where)
            built[name] = value
    params = cls(**built)
    check(params, where, prefix)
    return params


def section_of(params: ParamsFile, cls: type[P], section: str) -> P:
    """Section `section` of a params file as a checked `cls`; it must be there and a mapping
    (`{}` for the defaults)."""
    if section not in params.data:
        raise InputError(
            params.path, f"section '{section}' is missing (`{section}: {{}}` gives its defaults)"
        )
    values = params.data[section]
    if not isinstance(values, dict):
        line = f" (line {params.lines[section]})" if section in params.lines else ""
        problem = f"section '{section}'{line} must be a mapping, not {shown(values)}"
        raise InputError(params.path, problem)
    return from_mapping(cls, values, f"{params.path} [{section}]", lines=params.within(section))


def top_level_of(params: ParamsFile, cls: type[P]) -> P:
    """The top-level keys of a params file that are fields of `cls`, as a checked `cls` (a
    key it lacks takes its default)."""
    values = {name: params.data[name] for name in field_specs(cls) if name in params.data}
    return from_mapping(cls, values, str(params.path), lines=params.lines)


def check_complete(path: Path, sections: Mapping[str, type], top_level: Iterable[type]) -> None:
    """Check all of params file `path`: each of `sections` (name -> params dataclass) through
    its dataclass, and the top-level keys through the `top_level` dataclasses."""
    params = read_params(path)
    for section, cls in sections.items():
        section_of(params, cls, section)
    for cls in top_level:
        top_level_of(params, cls)


def override_value(kind: Any, text: Any) -> Any:
    """A CLI override as the field takes it: the text for a string field, else the text read
    as JSON, so `--seed 3` is 3 and `--seed abc` stays "abc" (and is then reported)."""
    if not isinstance(text, str) or type_ok(kind, text):
        return text
    try:
        return json.loads(text)
    except (ValueError, RecursionError):  # too deep to parse: reported as the text it is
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
    """The `section` of the params file as a checked `cls` (`section_of`), then the CLI's
    `overrides`; the defaults only when there is no params file at the default path."""
    where = f"{path} [{section}]"
    if params_file_given(path):
        params = section_of(read_params(path), cls, section)
    else:
        params = from_mapping(cls, {}, where)
    return with_overrides(params, overrides or {}, where)


def load_top_level(
    cls: type[P], path: Path = DEFAULT_PARAMS, overrides: dict[str, Any] | None = None
) -> P:
    """The top-level keys of the params file that are fields of `cls` (`top_level_of`),
    then the CLI's `overrides`."""
    if params_file_given(path):
        params = top_level_of(read_params(path), cls)
    else:
        params = from_mapping(cls, {}, str(path))
    return with_overrides(params, overrides or {}, str(path))
