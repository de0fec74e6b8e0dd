"""Reading a rig file: bounded bytes, UTF-8, safe YAML without duplicate keys or deep nesting, the schema;
every failure one ConfigError naming the file and the dotted key."""

from __future__ import annotations

import os
import re
import stat
import typing
from importlib import resources
from pathlib import Path

import yaml
from pydantic import BaseModel, ValidationError
from yaml.nodes import MappingNode, ScalarNode, SequenceNode

from .errors import ConfigError
from .schema import Rig

# The paper rig is 8 KB and 7 levels deep with about 400 YAML nodes; these bounds leave room for comments
# and bigger rigs, and keep a hostile file (huge, a FIFO, an alias bomb, [[[[...]]]]) from hanging or
# exhausting the loader.
MAX_FILE_BYTES = 1 << 20
MAX_DEPTH = 32
MAX_NODES = 100_000
PACKAGED = "paper-rig.yaml (packaged)"


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads 2.1e11 and 5e7 as numbers (YAML 1.1 wants a dot and a signed exponent) and stops
    composing past MAX_DEPTH levels (PyYAML's composer recurses: [[[[...]]]] ends in RecursionError)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        if self._depth >= MAX_DEPTH:
            raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels",
                                              self.peek_event().start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_CLoader = None
if getattr(yaml, "__with_libyaml__", False):
    class _CLoader(yaml.CSafeLoader):  # noqa: N801 (a loader class, named like PyYAML's)
        """libyaml's parser and composer (some eight times faster than PyYAML's own on a rig file) with the same
        resolvers and constructor; read_yaml uses it only for text it reads without any error."""

for _cls in (_Loader, _CLoader):
    if _cls is not None:
        _cls.add_implicit_resolver(
            "tag:yaml.org,2002:float",
            re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
            |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
            |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
            |[-+]?\.(?:inf|Inf|INF)
            |\.(?:nan|NaN|NAN))$""", re.X),
            list("-+0123456789."),
        )

_MERGE = "tag:yaml.org,2002:merge"


def _join(path: str, key) -> str:
    return f"{path}.{key}" if path else str(key)


def _check_tree(root, file) -> None:
    """Duplicate keys (YAML would keep the last silently) and, with aliases expanded, size and depth bounds.

    Walks the composed graph once: an alias points at an earlier, already measured node (memo), so this
    is linear in the file and recurses no deeper than the composer did."""
    memo: dict[int, tuple[int, int]] = {}
    active: set[int] = set()

    def walk(node, path: str) -> tuple[int, int]:
        k = id(node)
        if k in memo:
            return memo[k]
        if k in active:
            raise ConfigError(file, path or "<top>", f"recursive alias (line {node.start_mark.line + 1})")
        active.add(k)
        count, depth = 1, 1
        children: list[tuple[object, str]] = []
        if isinstance(node, SequenceNode):
            children = [(c, f"{path}[{i}]") for i, c in enumerate(node.value)]
        elif isinstance(node, MappingNode):
            first_line: dict[tuple[str, str], int] = {}
            for kn, vn in node.value:
                name = kn.value if isinstance(kn, ScalarNode) else "?"
                if isinstance(kn, ScalarNode) and kn.tag != _MERGE:
                    line = kn.start_mark.line + 1
                    if (kn.tag, name) in first_line:
                        raise ConfigError(file, _join(path, name),
                                          f"duplicate key (line {first_line[kn.tag, name]} and line {line})")
                    first_line[kn.tag, name] = line
                children += [(kn, path), (vn, _join(path, name))]
        for child, sub in children:
            c, d = walk(child, sub)
            count += c
            depth = max(depth, d + 1)
        active.discard(k)
        memo[k] = (count, depth)
        return count, depth

    count, depth = walk(root, "")
    if depth > MAX_DEPTH:
        raise ConfigError(file, "<yaml>", f"nested deeper than {MAX_DEPTH} levels (aliases expanded)")
    if count > MAX_NODES:
        raise ConfigError(file, "<yaml>", f"more than {MAX_NODES} values (aliases expanded)")


_NESTS = (yaml.MappingStartEvent, yaml.SequenceStartEvent)
_ENDS = (yaml.MappingEndEvent, yaml.SequenceEndEvent)


def _read_fast(text: str, file):
    """The document as libyaml reads it, or None when it cannot: no libyaml, a character YAML does not allow,
    nesting past MAX_DEPTH (measured on libyaml's event stream first, which does not recurse: its composer
    does, in C), or any error at all. None sends the text through the Python loader, which raises what is
    wrong with the messages read_yaml has always given; so this can only make a valid file load faster."""
    if _CLoader is None or yaml.reader.Reader.NON_PRINTABLE.search(text):
        return None
    loader = None
    try:
        loader = _CLoader(text)
        depth = 0
        while (event := loader.get_event()) is not None:
            if isinstance(event, _NESTS):
                depth += 1
                if depth > MAX_DEPTH:
                    return None
            elif isinstance(event, _ENDS):
                depth -= 1
        loader.dispose()
        loader = _CLoader(text)
        node = loader.get_single_node()
        if node is None:
            return None
        _check_tree(node, file)
        return (loader.construct_document(node),)
    except Exception:  # noqa: BLE001 (the Python loader below says what it is)
        return None
    finally:
        if loader is not None:
            loader.dispose()


def read_yaml(text: str, file: str | Path | None = None):
    """Parse YAML safely (exponent floats as numbers); malformed YAML, duplicate keys, nesting past MAX_DEPTH
    or more than MAX_NODES values are a ConfigError."""
    fast = _read_fast(text, file)
    if fast is not None:
        return fast[0]
    loader = None
    try:
        loader = _Loader(text)  # checks the characters already
        node = loader.get_single_node()
        if node is None:
            return None
        _check_tree(node, file)
        return loader.construct_document(node)
    except yaml.reader.ReaderError as exc:  # a control character, which YAML does not allow
        line = text.count("\n", 0, exc.position) + 1
        raise ConfigError(file, f"line {line}", f"not valid YAML: character #x{exc.character:04x} is not allowed") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1} column {mark.column + 1}" if mark else "<yaml>"
        raise ConfigError(file, where, f"not valid YAML: {_one_line(getattr(exc, 'problem', None) or exc)}") from None
    except ConfigError:
        raise
    except (ValueError, OverflowError, RecursionError) as exc:  # e.g. a 5000-digit integer, a 13th month
        raise ConfigError(file, "<yaml>", f"unreadable value: {_one_line(exc)}") from None
    finally:
        if loader is not None:
            loader.dispose()


# --------------------------------------------------------------------------------------------
# pydantic's errors as the one-line "dotted.key: problem" this package has always given.


def _one_line(x, limit: int = 200) -> str:
    s = " ".join(str(x).split())
    return s if len(s) <= limit else s[:limit] + "..."


def _show(v) -> str:
    try:
        s = repr(v)
    except ValueError:  # an integer past Python's digit limit
        return f"an integer of {v.bit_length()} bits"
    return s if len(s) <= 60 else s[:57] + "..."


def _num(x) -> str:
    return str(int(x)) if isinstance(x, float) and x.is_integer() else str(x)


def _dotted(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, str) and not (part.isprintable() and part.strip() == part):
            part = repr(part)  # a key with a newline or padding still makes a one-line, readable error
        out = f"{out}[{part}]" if isinstance(part, int) else _join(out, part)
    return out


def _walk(loc) -> tuple[object, tuple[int, ...]]:
    """The type that validates the value at `loc` (from the field annotations; None past a wrong key), and the
    position of `loc` in the file's order: each key's index among its model's fields, -1 for an unknown key."""
    tp: object = Rig
    order: list[int] = []
    for part in loc:
        tp = _unwrap(tp)
        if isinstance(part, str) and isinstance(tp, type) and issubclass(tp, BaseModel):
            names = list(tp.model_fields)
            order.append(names.index(part) if part in names else -1)
            tp = tp.model_fields[part].annotation if part in names else None
        elif isinstance(part, int) and typing.get_origin(tp) is tuple:
            order.append(part)
            args = typing.get_args(tp)
            tp = args[0] if args[-1] is Ellipsis else (args[part] if part < len(args) else None)
        else:
            order.append(-1)
            tp = None
    return _unwrap(tp), tuple(order)


def _model_at(loc) -> type[BaseModel] | None:
    """The model class that validates the mapping at `loc`."""
    tp, _ = _walk(loc)
    return tp if isinstance(tp, type) and issubclass(tp, BaseModel) else None


def _unwrap(tp):
    if typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    args = typing.get_args(tp)
    if type(None) in args:  # X | None
        (tp,) = [a for a in args if a is not type(None)]
    return tp


_BOUNDS = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"), "less_than": ("<", "lt"),
           "less_than_equal": ("<=", "le")}


def _translate(err: dict) -> tuple[str, str]:
    """(dotted key, problem) of one pydantic error."""
    t, loc, inp, ctx = err["type"], err["loc"], err.get("input"), err.get("ctx") or {}
    key = _dotted(loc)
    kind = type(inp).__name__
    if t == "rig_rule":
        sub = ctx["key"]
        return (f"{key}.{sub}" if key else sub), ctx["problem"]
    if t == "extra_forbidden":
        model = _model_at(loc[:-1])
        allowed = f" (allowed: {', '.join(model.model_fields)})" if model else ""
        return key, "unknown key" + allowed
    if t == "missing":
        return key, "missing key"
    if t in ("model_type", "model_attributes_type", "dict_type"):
        return key, f"expected a mapping, got {kind}"
    if t in ("tuple_type", "list_type"):
        return key, f"expected a list, got {kind}"
    if t in ("float_type", "float_parsing"):
        return key, f"expected a number, got {kind} {_show(inp)}"
    if t == "finite_number":
        return key, f"must be finite, got {_show(inp)}"
    if t in ("int_type", "int_parsing", "int_from_float"):
        return key, f"expected an integer, got {kind} {_show(inp)}"
    if t == "bool_type":
        return key, f"expected true or false, got {_show(inp)}"
    if t == "string_type":
        return key, f"expected a string, got {kind} {_show(inp)}"
    if t == "literal_error":
        return key, f"must be {ctx.get('expected')}, got {_show(inp)}"
    if t in _BOUNDS:
        op, name = _BOUNDS[t]
        return key, f"must be {op} {_num(ctx.get(name))}, got {_show(inp)}"
    if t == "too_short":
        return key, f"expected at least {ctx.get('min_length')} items, got {ctx.get('actual_length')}"
    if t == "too_long":
        return key, f"expected at most {ctx.get('max_length')} items, got {ctx.get('actual_length')}"
    return key, _one_line(err.get("msg", t))  # our own PydanticCustomError texts, and anything unforeseen


# Errors of a value's range or of a rule across keys; everything else is of the file's structure and types.
_VALUE_ERRORS = {*_BOUNDS, "rig_rule", "literal_error", "schema_version", "rig_id", "mesh_size"}


def _precedence(err: dict):
    """The old validator's order: structure and types first (an unknown key before the known keys of its
    mapping, then the keys in schema order, depth first), then values and rules."""
    return err["type"] in _VALUE_ERRORS, _walk(err["loc"])[1]


def config_error(exc: ValidationError, file) -> ConfigError:
    """The first of pydantic's errors (in _precedence order) as a ConfigError."""
    key, problem = _translate(min(exc.errors(include_url=False), key=_precedence))
    return ConfigError(file, key or "<top>", _one_line(problem, 300))


# --------------------------------------------------------------------------------------------


def parse_rig(text: str, file: str | Path | None = None) -> Rig:
    """Validate a rig file's text; `file` names it in errors (and becomes rig.source_file)."""
    if len(text) > MAX_FILE_BYTES:
        raise ConfigError(file, "<file>", f"larger than {MAX_FILE_BYTES} bytes (a rig file is a few KB)")
    data = read_yaml(text, file)
    try:
        rig = Rig.model_validate(data)
    except ValidationError as exc:
        raise config_error(exc, file) from None
    rig._source_file = str(file) if file else "<memory>"
    rig._source_text = text
    return rig


def _read_text(path: Path) -> str:
    """At most MAX_FILE_BYTES of a regular file as UTF-8; a FIFO or device is refused without blocking."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror or exc}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            what = ("a directory" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode)
                    else "a socket" if stat.S_ISSOCK(mode) else "a device")
            raise ConfigError(path, "<file>", f"cannot read: not a regular file ({what})")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(path, "<file>", f"larger than {MAX_FILE_BYTES} bytes (a rig file is a few KB)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError(path, "<file>", f"not UTF-8 text: byte 0x{data[exc.start]:02x} at line {line} "
                                          f"(byte offset {exc.start})") from None


def load_rig(path: str | Path | None = None) -> Rig:
    """Load and validate a rig file; None loads the packaged paper rig."""
    if path is None:
        return parse_rig(packaged_rig_text(), PACKAGED)
    p = Path(path)
    return parse_rig(_read_text(p), p)


def packaged_rig_text() -> str:
    return (resources.files("rigconfig") / "rigs" / "paper-rig.yaml").read_text(encoding="utf-8")


def to_dict(obj: BaseModel) -> dict:
    """A rig (or one of its sections) as plain dicts and lists, without where it was read from."""

    def fix(v):
        if isinstance(v, tuple | list):
            return [fix(x) for x in v]
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        return v

    return fix(obj.model_dump())


def rig_text(rig: Rig) -> str:
    """The YAML the rig was loaded from (embedded in recordings so that a replay needs nothing else)."""
    return rig.source_text or yaml.safe_dump(to_dict(rig), sort_keys=False)
