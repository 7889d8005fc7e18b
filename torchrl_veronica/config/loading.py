"""Loading a recipe: YAML (a malformed file is one error line naming the file, line and column),
``key=value`` overrides (dotted keys, YAML-typed values), the typed build (an unknown key lists
the valid ones) and the checks; and writing a resolved recipe back."""

from __future__ import annotations

import dataclasses
import difflib
import os
import re
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from .._utils import atomic_write
from .schema import RecipeConfig
from .validation import validate_recipe, validate_task

__all__ = ["apply_overrides", "config_to_dict", "dump_config", "load_config", "parse_yaml_value"]


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` (no dot) as a float, as YAML 1.2 does."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _construct_mapping(loader: _Loader, node: yaml.MappingNode, deep: bool = False) -> dict:
    """A mapping that refuses a key given twice (PyYAML silently keeps the last one)."""
    seen: dict = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"key {key!r} is given twice (first at line {seen[key] + 1})",
                key_node.start_mark,
            )  # fmt: skip
        seen[key] = key_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def parse_yaml_value(text: str) -> Any:
    """Parse one override value as YAML (``3`` → int, ``1e-3`` → float, ``[8, 8]`` → list).

    Raises:
        ValueError: ``text`` is not valid YAML (the message names the column).
    """
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.MarkedYAMLError as err:
        col = f" at column {err.problem_mark.column + 1}" if err.problem_mark else ""
        raise ValueError(f"invalid YAML value {text!r}{col}: {err.problem}") from None


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, key: str) -> Any:
    """Check/convert ``value`` to the annotated type ``tp``; raise naming ``key``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None

        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key)
            except ValueError:
                pass
        raise ValueError(f"{key} must be {_type_name(tp)}, got {value!r}")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{key} must be a list of {_type_name(args[0])}, got {value!r}")
        return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{key} must be a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{key} must be a bool (true/false), got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key} must be an int, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{key} must be a float, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{key} must be a str, got {value!r}")
        return value
    raise TypeError(f"unsupported annotation {tp!r} for {key}")  # pragma: no cover


def _unknown_key(key: str, valid: list[str], where: str) -> ValueError:
    close = difflib.get_close_matches(key.rsplit(".", 1)[-1], valid, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ValueError(f"unknown key {key!r} in {where}{hint}; valid keys: {', '.join(valid)}")


def _build(cls: type, data: Any, prefix: str) -> Any:
    where = prefix or "recipe"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a mapping of keys to values, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    valid = list(fields)
    kwargs = {}
    for key, value in data.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if key not in fields:
            raise _unknown_key(full, valid, where)
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            kwargs[key] = _build(tp, value, full)
        else:
            kwargs[key] = _convert(value, tp, full)
    obj = cls.__new__(cls)
    for name, f in fields.items():
        if name in kwargs:
            val = kwargs[name]
        elif f.default_factory is not dataclasses.MISSING:
            val = f.default_factory()
        else:
            val = f.default
        object.__setattr__(obj, name, val)
    return obj


def config_to_dict(cfg: RecipeConfig) -> dict:
    """Plain nested dict (tuples as lists) suitable for YAML/JSON."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return {k: plain(v) for k, v in dataclasses.asdict(cfg).items()}


def _set_dotted(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    cls: Any = RecipeConfig
    for i, part in enumerate(parts[:-1]):
        prefix = ".".join(parts[: i + 1])
        if cls is not None:
            names = [f.name for f in dataclasses.fields(cls)]
            if part not in names:
                raise _unknown_key(prefix, names, ".".join(parts[:i]) or "recipe")
            tp = typing.get_type_hints(cls)[part]
            cls = tp if dataclasses.is_dataclass(tp) else None
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise ValueError(f"cannot override {key!r}: {prefix!r} is not a section")
        node = child
    if cls is not None:
        names = [f.name for f in dataclasses.fields(cls)]
        if parts[-1] not in names:
            raise _unknown_key(key, names, ".".join(parts[:-1]) or "recipe")
    node[parts[-1]] = value


def apply_overrides(data: dict, overrides: typing.Iterable[str]) -> dict:
    """Apply ``section.key=value`` strings (value parsed as YAML) to a nested dict copy."""
    import copy

    data = copy.deepcopy(data) if data else {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like section.key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ValueError(f"override {item!r} has an empty key")
        try:
            value = parse_yaml_value(text)
        except ValueError as err:
            raise ValueError(f"override {item!r}: {err}") from None
        _set_dotted(data, key, value)
    return data


def load_config(
    source: str | os.PathLike | dict | RecipeConfig | None = None,
    overrides: typing.Iterable[str] = (),
) -> RecipeConfig:
    """Load a recipe from a YAML path, a dict or a config, then apply ``key=value`` overrides.

    Raises:
        FileNotFoundError: the recipe path does not exist.
        ValueError: an unknown key (the message lists the valid ones), a wrong type or an
            out-of-range value (the message names the key).
    """
    if isinstance(source, RecipeConfig):
        data = config_to_dict(source)
    elif isinstance(source, dict):
        data = source
    elif source is None:
        data = {}
    else:
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"recipe file not found: {str(path)!r}")
        data = _resolve_recipe_urdf(_read_yaml(path), path)
    data = apply_overrides(data, overrides)
    cfg = _build(RecipeConfig, data, "")
    validate_recipe(cfg)
    validate_task(cfg)
    return cfg


def _resolve_recipe_urdf(data: dict, path: Path) -> dict:
    """A relative ``task.options.urdf`` that names a file beside the recipe, as an absolute
    path (so the resolved ``config.yaml`` of a run folder still finds it); other relative
    paths are left to the task (current directory, then pybullet_data)."""
    task = data.get("task")
    options = task.get("options") if isinstance(task, dict) else None
    urdf = options.get("urdf") if isinstance(options, dict) else None
    if isinstance(urdf, str) and urdf and not os.path.isabs(os.path.expanduser(urdf)):
        beside = path.resolve().parent / urdf
        if beside.is_file():
            options["urdf"] = str(beside)
    return data


def _yaml_problem(err: yaml.MarkedYAMLError) -> str:
    """``line L, column C: invalid YAML: <problem> (<context> at line l, column c)``."""

    def at(mark) -> str:
        return f"line {mark.line + 1}, column {mark.column + 1}"

    mark = err.problem_mark or err.context_mark
    text = (f"{at(mark)}: " if mark else "") + f"invalid YAML: {err.problem or err.context}"
    if err.problem and err.context:
        where = f" at {at(err.context_mark)}" if err.context_mark else ""
        text += f" ({err.context}{where})"
    return text


def _read_yaml(path: Path) -> dict:
    """The mapping in a recipe file; a malformed file is one ``ValueError`` line naming the
    file, line and column (1-based, as editors count) instead of PyYAML's traceback."""
    try:
        with open(path) as f:
            data = yaml.load(f, Loader=_Loader)
    except yaml.MarkedYAMLError as err:
        raise ValueError(f"recipe {str(path)!r}, {_yaml_problem(err)}") from None
    except yaml.YAMLError as err:
        raise ValueError(f"recipe {str(path)!r}: invalid YAML: {err}") from None
    if data is None:  # an empty file (or only comments) would silently train the defaults
        raise ValueError(
            f"recipe {str(path)!r} is empty: give at least task.name (see recipes/quick.yaml)"
        )
    if not isinstance(data, dict):
        raise ValueError(
            f"recipe {str(path)!r} must be a YAML mapping of sections, got a "
            f"{type(data).__name__}: {data!r}"
        )
    return data


def dump_config(cfg: RecipeConfig, path: str | os.PathLike) -> Path:
    """Write the resolved recipe as YAML (atomically)."""
    text = yaml.safe_dump(config_to_dict(cfg), sort_keys=False)
    return atomic_write(path, lambda p: p.write_text(text))
