"""Typed YAML loading: dataclasses built from YAML nodes, errors naming file, line, column and key path.

Unknown keys are errors. Types come from the dataclass annotations (float, int, bool, str,
fixed and variable tuples, optional values, nested dataclasses); value checks come from
each dataclass's ``__post_init__`` or ``validate()`` raising ValueError("field.sub[i]: reason"), pointed
at that node. Before anything is built the nesting depth and the size with every alias expanded are
bounded; every float is finite; every YAML, tag and construction error is a MissionError.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import sys
import types
import typing
from pathlib import Path
from typing import Any, Callable

import yaml

from hal.ranges import show


MAX_FILE_CHARS = 1_000_000
MAX_DEPTH = 32  # nesting of lists and mappings (a mission needs 6)
MAX_NODES = 20_000  # values, keys and collections, with every alias expanded
EXPONENT_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")
YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when built in: same nodes, 20 x faster


class MissionError(ValueError):
    """One-line error: ``file:line:col: key.path: reason``."""

    def __init__(self, file: str, line: int | None, column: int | None, key_path: str, reason: str) -> None:
        self.file, self.line, self.column, self.key_path, self.reason = file, line, column, key_path, reason
        where = f"{file}:{line}:{column}" if line is not None else file
        super().__init__(f"{where}: {key_path or '<top>'}: {reason}")


PluginResolver = Callable[[str, str], type]
"""(group, name) -> plugin class; raises LookupError with a one-line reason."""


@dataclasses.dataclass(frozen=True)
class PluginSection:
    """A plugin chosen by name with its own parameter dataclass (the plugin's `Params`)."""

    name: str
    params: Any = None


class Loader:
    """Builds dataclasses from the nodes of one YAML document."""

    def __init__(self, file: str, resolve_plugin: PluginResolver | None = None,
                 base_dir: Path | None = None) -> None:
        self.file = file
        self.base_dir = base_dir or Path(".")
        self.resolve_plugin = resolve_plugin
        self._constructor = yaml.constructor.SafeConstructor()

    # -- entry points ----------------------------------------------------------------------
    def compose(self, text: str) -> yaml.Node:
        """The document's node graph, its nesting and its size with every alias expanded within budget."""
        if len(text) > MAX_FILE_CHARS:
            raise MissionError(self.file, None, None, "", f"the file is over {MAX_FILE_CHARS} characters")
        try:
            self._check_nesting(text)
            node = yaml.compose(text, Loader=YAML_LOADER)
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            line, col = (mark.line + 1, mark.column + 1) if mark else (None, None)
            reason = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
            raise MissionError(self.file, line, col, "", f"invalid YAML: {reason}") from None
        except yaml.YAMLError as exc:
            raise MissionError(self.file, None, None, "", f"invalid YAML: {' '.join(str(exc).split())}") from None
        if node is None:
            raise MissionError(self.file, 1, 1, "", "the file is empty")
        self._check_expanded_size(node)
        return node

    def _check_nesting(self, text: str) -> None:
        """Refuse nesting deeper than MAX_DEPTH from the parser's events, before anything recursive runs."""
        depth = 0
        for event in yaml.parse(text, Loader=YAML_LOADER):
            if isinstance(event, yaml.CollectionStartEvent):
                depth += 1
                if depth > MAX_DEPTH:
                    raise MissionError(self.file, event.start_mark.line + 1, event.start_mark.column + 1, "",
                                       f"nesting deeper than {MAX_DEPTH} levels")
            elif isinstance(event, yaml.CollectionEndEvent):
                depth -= 1

    def _check_expanded_size(self, root: yaml.Node) -> None:
        """Count the nodes the document stands for with every alias expanded (a billion-laughs file is refused
        here, before anything is built); an alias to a node that contains it is refused too."""
        sizes: dict[int, int] = {}
        on_path: set[int] = set()
        stack: list[tuple[yaml.Node, bool]] = [(root, False)]
        while stack:
            node, children_done = stack.pop()
            children = _children(node)
            if children_done:
                on_path.discard(id(node))
                sizes[id(node)] = 1 + sum(sizes[id(c)] for c in children)
                if sizes[id(node)] > MAX_NODES:
                    raise self.error(node, "", f"the file expands to more than {MAX_NODES} values through its "
                                               "aliases (*name) and anchors (&name)")
                continue
            if id(node) in sizes:
                continue
            on_path.add(id(node))
            stack.append((node, True))
            for child in children:
                if id(child) in on_path:
                    raise self.error(child, "", "an alias refers to a node that contains it")
                if id(child) not in sizes:
                    stack.append((child, False))

    def build(self, cls: type, node: yaml.Node, path: str = "") -> Any:
        """A `cls` instance from a mapping node, every field checked."""
        return self._value(cls, node, path)

    # -- helpers ------------------------------------------------------------------------------
    def error(self, node: yaml.Node | None, path: str, reason: str) -> MissionError:
        if node is None:
            return MissionError(self.file, None, None, path, reason)
        return MissionError(self.file, node.start_mark.line + 1, node.start_mark.column + 1, path, reason)

    def _scalar(self, node: yaml.Node, path: str) -> Any:
        if not isinstance(node, yaml.ScalarNode):
            raise self.error(node, path, f"expected a single value, got a {_kind(node)}")
        try:
            return self._constructor.construct_object(node, deep=True)
        except yaml.YAMLError as exc:
            reason = getattr(exc, "problem", None) or str(exc)
            raise self.error(node, path, f"bad value: {' '.join(reason.split())}") from None
        except (ValueError, TypeError, OverflowError):  # e.g. `!!int 1.5`, `!!timestamp 2020-13-45`
            tag = node.tag.replace("tag:yaml.org,2002:", "!!")
            raise self.error(node, path, f"bad value: {_short(node.value)} cannot be read as {tag}") from None

    def _value(self, tp: Any, node: yaml.Node, path: str) -> Any:
        origin = typing.get_origin(tp)
        if origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null":
                return None
            return self._value(args[0], node, path)
        if dataclasses.is_dataclass(tp):
            return self._dataclass(tp, node, path)
        if origin is tuple:
            return self._tuple(tp, node, path)
        if tp is float:
            value = self._scalar(node, path)
            if isinstance(value, str) and not node.style and EXPONENT_NUMBER.fullmatch(value):
                value = float(value)  # `1e-3`: a number to the reader, text to YAML 1.1 (which wants `1.0e-3`)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.error(node, path, f"expected a number, got {_short(value)}")
            number = float(value) if isinstance(value, float) or abs(value) <= sys.float_info.max else math.inf
            if not math.isfinite(number):
                raise self.error(node, path, f"expected a finite number, got {show(value)}")
            return number
        if tp is int:
            value = self._scalar(node, path)
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.error(node, path, f"expected an integer, got {_short(value)}")
            return value
        if tp is bool:
            value = self._scalar(node, path)
            if not isinstance(value, bool):
                raise self.error(node, path, f"expected true or false, got {_short(value)}")
            return value
        if tp is str:
            value = self._scalar(node, path)
            if not isinstance(value, str):
                raise self.error(node, path, f"expected text, got {_short(value)}")
            return value
        raise self.error(node, path, f"unsupported field type {tp!r}")

    def _existing_file(self, value: str, node: yaml.Node, path: str) -> str:
        """A file path field, resolved against the mission's directory; it must exist."""
        try:
            candidate = Path(value) if Path(value).is_absolute() else self.base_dir / value
            found = candidate.is_file()
        except (OSError, ValueError) as exc:  # a NUL byte, a name too long for the file system
            raise self.error(node, path, f"not a usable file name: {_short(value)} ({exc})") from None
        if not found:
            raise self.error(node, path, f"file not found: {_name(value)} (looked for {_name(str(candidate))})")
        return str(candidate)

    def _tuple(self, tp: Any, node: yaml.Node, path: str) -> tuple:
        args = typing.get_args(tp)
        if not isinstance(node, yaml.SequenceNode):
            raise self.error(node, path, f"expected a list, got a {_kind(node)}")
        items = node.value
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(self._value(args[0], item, f"{path}[{i}]") for i, item in enumerate(items))
        if len(items) != len(args):
            raise self.error(node, path, f"expected a list of {len(args)} values, got {len(items)}")
        return tuple(self._value(a, item, f"{path}[{i}]") for i, (a, item) in enumerate(zip(args, items)))

    def _dataclass(self, cls: type, node: yaml.Node, path: str) -> Any:
        if isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null":
            node = yaml.MappingNode("tag:yaml.org,2002:map", [], node.start_mark, node.end_mark)
        if not isinstance(node, yaml.MappingNode):
            raise self.error(node, path, f"expected a mapping of keys, got a {_kind(node)}")
        hints = _type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        kwargs: dict[str, Any] = {}
        key_nodes: dict[str, yaml.Node] = {}
        for key_node, value_node in node.value:
            key = self._scalar(key_node, path)
            sub = f"{path}.{_name(key)}" if path else _name(key)
            if key not in fields:
                known = ", ".join(sorted(fields)) or "none"
                raise self.error(key_node, sub, f"unknown key (known keys: {known})")
            if key in kwargs:
                raise self.error(key_node, sub, "duplicate key")
            key_nodes[key] = key_node
            if cls is PluginSection and key == "params":
                continue
            kwargs[key] = self._value(hints[key], value_node, sub)
            if fields[key].metadata.get("file") and kwargs[key] not in fields[key].metadata.get("builtin", ()):
                kwargs[key] = self._existing_file(kwargs[key], value_node, sub)
        if cls is PluginSection:
            params_node = dict(node.value).get(key_nodes["params"]) if "params" in key_nodes else None
            return self._plugin_section(node, path, kwargs, params_node, key_nodes)
        missing = [name for name, f in fields.items() if name not in kwargs
                   and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        if missing:
            raise self.error(node, path, f"missing required key(s): {', '.join(missing)}")
        try:
            obj = cls(**kwargs)
            validate = getattr(obj, "validate", None)
            if callable(validate):
                validate()
        except (ValueError, TypeError, ArithmeticError) as exc:
            raise self._field_error(node, path, str(exc)) from None
        return obj

    def _plugin_section(self, node: yaml.Node, path: str, kwargs: dict, params_node: yaml.Node | None,
                        key_nodes: dict[str, yaml.Node]) -> PluginSection:
        """`name` picks the plugin from the group named by the path; `params` is built against its Params."""
        if "name" not in kwargs:
            raise self.error(node, path, "missing required key(s): name")
        group = path.split(".")[-1]
        try:
            plugin = self.resolve_plugin(group, kwargs["name"]) if self.resolve_plugin else None
        except LookupError as exc:
            raise self.error(key_nodes["name"], f"{path}.name", str(exc)) from None
        params_cls = getattr(plugin, "Params", None)
        if params_cls is None:
            if params_node is not None and not (isinstance(params_node, yaml.MappingNode) and not params_node.value):
                raise self.error(params_node, f"{path}.params", f"{kwargs['name']} takes no parameters")
            return PluginSection(name=kwargs["name"], params=None)
        if params_node is None:
            params_node = yaml.MappingNode("tag:yaml.org,2002:map", [], node.start_mark, node.end_mark)
        return PluginSection(name=kwargs["name"], params=self._value(params_cls, params_node, f"{path}.params"))

    def _field_error(self, node: yaml.MappingNode, path: str, message: str) -> MissionError:
        """Point a dataclass's "field.sub[i]: reason" ValueError at the deepest node of that path in the file."""
        message = " ".join(message.split())
        head, sep, rest = message.partition(": ")
        if not sep or not re.fullmatch(r"[A-Za-z_]\w*(\.\w+|\[\d+\])*", head):
            return self.error(node, path, message)
        target, inside = node, node
        for key, index in re.findall(r"(\w+)|\[(\d+)\]", head):
            found = _child(inside, key, index)
            if found is None:
                break
            target, inside = found
        return self.error(target, f"{path}.{head}" if path else head, rest)


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return list(node.value) if isinstance(node, yaml.SequenceNode) else []


def _child(node: yaml.Node, key: str, index: str) -> tuple[yaml.Node, yaml.Node] | None:
    """(where to point, what to look inside next) for `key` of a mapping (its key node, its value) or item
    `index` of a list (the item, twice); None when the file has neither."""
    if key and isinstance(node, yaml.MappingNode):
        return next(((k, v) for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == key), None)
    if index and isinstance(node, yaml.SequenceNode) and int(index) < len(node.value):
        return node.value[int(index)], node.value[int(index)]
    return None


def _short(value: Any) -> str:
    """A value for an error message: numbers via `show`, anything else cut to 60 characters."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return show(value)
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _name(value: Any) -> str:
    """A key or a file name as written, unless it is not short printable text."""
    return value if isinstance(value, str) and len(value) <= 200 and value.isprintable() else _short(value)


@functools.lru_cache(maxsize=None)
def _type_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _kind(node: yaml.Node) -> str:
    return {yaml.MappingNode: "mapping", yaml.SequenceNode: "list", yaml.ScalarNode: "value"}.get(type(node), "node")


def load_file(path: str | Path, cls: type, resolve_plugin: PluginResolver | None = None) -> Any:
    """Read and validate a YAML file into `cls`; raises MissionError (one line) on any problem."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(file, None, None, "", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(file, None, None, "", f"cannot read: {exc}") from None
    return load_text(text, file, cls, resolve_plugin, Path(path).parent)


def load_text(text: str, file: str, cls: type, resolve_plugin: PluginResolver | None = None,
              base_dir: Path | None = None) -> Any:
    """Validate YAML text into `cls`; `file` names it in errors, `base_dir` resolves relative paths."""
    loader = Loader(file, resolve_plugin, base_dir)
    return loader.build(cls, loader.compose(text))
