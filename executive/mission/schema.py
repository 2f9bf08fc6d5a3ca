"""Typed YAML loading: dataclasses built from YAML nodes, errors naming file, line, column and key path.

Unknown keys are errors. Types come from the dataclass annotations (float, int, bool, str,
fixed and variable tuples, optional values, nested dataclasses); value checks come from
each dataclass's ``__post_init__`` or ``validate()`` raising ValueError("field: reason").
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from pathlib import Path
from typing import Any, Callable

import yaml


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
        try:
            node = yaml.compose(text, Loader=yaml.SafeLoader)
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            line, col = (mark.line + 1, mark.column + 1) if mark else (None, None)
            reason = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
            raise MissionError(self.file, line, col, "", f"invalid YAML: {reason}") from None
        except yaml.YAMLError as exc:
            raise MissionError(self.file, None, None, "", f"invalid YAML: {' '.join(str(exc).split())}") from None
        if node is None:
            raise MissionError(self.file, 1, 1, "", "the file is empty")
        return node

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
            raise self.error(node, path, f"bad value: {' '.join(str(exc).split())}") from None

    def _value(self, tp: Any, node: yaml.Node, path: str) -> Any:
        origin = typing.get_origin(tp)
        if tp is Any:
            return self._constructor.construct_object(node, deep=True)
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
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.error(node, path, f"expected a number, got {value!r}")
            if math.isnan(value):
                raise self.error(node, path, "expected a number, got NaN")
            return float(value)
        if tp is int:
            value = self._scalar(node, path)
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.error(node, path, f"expected an integer, got {value!r}")
            return value
        if tp is bool:
            value = self._scalar(node, path)
            if not isinstance(value, bool):
                raise self.error(node, path, f"expected true or false, got {value!r}")
            return value
        if tp is str:
            value = self._scalar(node, path)
            if not isinstance(value, str):
                raise self.error(node, path, f"expected text, got {value!r}")
            return value
        raise self.error(node, path, f"unsupported field type {tp!r}")

    def _existing_file(self, value: str, node: yaml.Node, path: str) -> str:
        """A file path field, resolved against the mission's directory; it must exist."""
        candidate = Path(value) if Path(value).is_absolute() else self.base_dir / value
        if not candidate.is_file():
            raise self.error(node, path, f"file not found: {value} (looked for {candidate})")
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
        hints = typing.get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        kwargs: dict[str, Any] = {}
        key_nodes: dict[str, yaml.Node] = {}
        for key_node, value_node in node.value:
            key = self._scalar(key_node, path)
            sub = f"{path}.{key}" if path else str(key)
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
        except (ValueError, TypeError) as exc:
            raise self._field_error(node, path, key_nodes, str(exc)) from None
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

    def _field_error(self, node: yaml.MappingNode, path: str, key_nodes: dict[str, yaml.Node],
                     message: str) -> MissionError:
        """Point a dataclass's "field: reason" ValueError at that field's line."""
        head, sep, rest = message.partition(": ")
        field = re.split(r"[.\[]", head)[0]
        if sep and field in key_nodes:
            return self.error(key_nodes[field], f"{path}.{head}" if path else head, rest)
        return self.error(node, path, message)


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
