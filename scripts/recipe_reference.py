"""Write ``docs/recipe_reference.md``: every recipe key, one table per section, generated from the
schema in ``torchrl_veronica/config/schema.py``.

* **key, type, default**: the dataclass fields of ``RecipeConfig`` and its sections, their
  annotations and defaults;
* **allowed**: what the recipe validation refuses, read from it: every key is set to values it
  may refuse (an unknown name, NaN, a very negative number, an empty string) and the message of
  the first refusal is shown (``must be 'raw' or 'standardized'``); a key no probe makes fail
  says "any <type>";
* **meaning**: the section's ``Attributes:`` docstring entry (``name[, name]: text``).

A field without a docstring entry, or an entry that names no field, is an error.

Usage::

    python scripts/recipe_reference.py           # rewrite docs/recipe_reference.md
    python scripts/recipe_reference.py --check   # exit 1 when the file is not what it generates
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import sys
import types
import typing
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUTPUT = ROOT / "docs" / "recipe_reference.md"
sys.path.insert(0, str(ROOT))

from torchrl_veronica import config  # noqa: E402

HEADER = """# Recipe reference

Every key a recipe (`veronica train RECIPE.yaml`) or a `key=value` override may set, one table per
section. **Generated** from the schema in `torchrl_veronica/config/schema.py` by
`python scripts/recipe_reference.py` (do not edit by hand: `tests/test_recipe_reference.py`
fails when this file and the schema disagree). *Allowed* is what the recipe validation accepts,
read from its error messages; a wrong key, type or value is an error naming the key before any
solve (exit code 2). `recipes/quick.yaml` is a complete small recipe.
"""


def _attributes(cls: type) -> dict[str, str]:
    """``{field: text}`` from the ``Attributes:`` section of ``cls``'s docstring (an entry
    ``a, b: text`` documents both fields; continuation lines are indented deeper)."""
    doc = inspect.cleandoc(cls.__doc__ or "")
    match = re.search(r"^Attributes:\n((?:[ \t]+.*\n?|\n)*)", doc, flags=re.M)
    if not match:
        raise ValueError(f"{cls.__name__} has no Attributes: section in its docstring")
    entries: dict[str, str] = {}
    names: list[str] = []
    for line in match.group(1).splitlines():
        head = re.match(r"^ {4}(\w+(?:, \w+)*): (.*)$", line)
        if head:
            names = head.group(1).split(", ")
            for name in names:
                if name in entries:
                    raise ValueError(f"{cls.__name__}: {name!r} is documented twice")
                entries[name] = head.group(2).strip()
        elif line.strip() and names:
            for name in names:
                entries[name] += " " + line.strip()
    return entries


def _markdown(text: str) -> str:
    """Sphinx roles and double backticks as Markdown code; ``|`` escaped for the tables."""
    text = re.sub(
        r":\w+:`~?([\w.\s]+)`", lambda m: f"`{m.group(1).rsplit('.', 1)[-1].strip()}`", text
    )
    return text.replace("``", "`").replace("|", "\\|")


def _type_name(tp) -> str:
    if tp is type(None):
        return "null"
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " \\| ".join(_type_name(a) for a in args)
    if origin is tuple:
        return f"list[{_type_name(args[0])}]"
    if tp is dict or origin is dict:
        return "mapping"
    return tp.__name__


def _yaml(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_yaml(v)}" for k, v in value.items()) + "}"
    return str(value)


def _default(f: dataclasses.Field):
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def _probes(tp) -> list:
    """Values of type ``tp`` that a validation rule of a key of that type may refuse."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return [p for a in args if a is not type(None) for p in _probes(a)]
    if origin is tuple:
        return [[p] for p in _probes(args[0])] + [[]]
    return {
        str: ["\x00probe", " "],
        int: [-(2**70), 2**70],
        float: [float("nan")],
        bool: [],
    }.get(tp, [])


def _allowed(key: str, tp) -> str:
    """The first refusal of a probe value for ``key`` by ``load_config``, as Markdown."""
    section, _, name = key.rpartition(".")
    for probe in _probes(tp):
        data = {section: {name: probe}} if section else {name: probe}
        try:
            config.load_config(data)
        except ValueError as err:
            message = str(err)
            head = re.match(rf"^{re.escape(key)}(\[\d+\])? must (?:be )?(.*), got .*$", message)
            if not head:
                raise ValueError(f"{key}={probe!r}: unexpected refusal {message!r}") from None
            text = head.group(2)
            text = re.sub(r"^one of \[(.*)\]$", r"\1", text)
            text = re.sub(r"'([^']*)'", r"`\1`", text)
            if type(None) in typing.get_args(tp) and "null" not in text:
                text = f"null or {text}"
            return ("each entry " if head.group(1) else "") + _markdown(text)
    if dataclasses.is_dataclass(tp):  # pragma: no cover - sections are not keys
        raise ValueError(key)
    return f"any {_type_name(tp)}"


def _rows(cls: type, prefix: str) -> list[str]:
    docs = _attributes(cls)
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if not dataclasses.is_dataclass(hints[f.name])]
    sections = {f.name for f in dataclasses.fields(cls)} - {f.name for f in fields}
    stray = sorted(set(docs) - {f.name for f in fields} - sections)
    missing = [f.name for f in fields if f.name not in docs]
    if stray or missing:
        raise ValueError(
            f"{cls.__name__}'s Attributes: {missing} undocumented, {stray} name no field"
        )
    rows = ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    for f in fields:
        key = f"{prefix}{f.name}"
        tp = hints[f.name]
        allowed = "task options, see `task.name`" if tp is dict else _allowed(key, tp)
        rows.append(
            f"| `{key}` | {_type_name(tp)} | `{_yaml(_default(f))}` | {allowed} "
            f"| {_markdown(docs[f.name])} |"
        )
    return rows


def _summary(cls: type) -> str:
    return _markdown(inspect.cleandoc(cls.__doc__ or "").split("\n\n")[0].replace("\n", " "))


def render() -> str:
    """The whole of ``docs/recipe_reference.md``."""
    out = [HEADER, "## Top level", "", _summary(config.RecipeConfig), ""]
    out += [*_rows(config.RecipeConfig, ""), ""]
    hints = typing.get_type_hints(config.RecipeConfig)
    for f in dataclasses.fields(config.RecipeConfig):
        cls = hints[f.name]
        if dataclasses.is_dataclass(cls):
            out += [f"## `{f.name}`", "", _summary(cls), ""]
            out += [*_rows(cls, f"{f.name}."), ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only compare, exit 1 on a change")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        if not OUTPUT.is_file() or OUTPUT.read_text() != text:
            print(f"{OUTPUT.relative_to(ROOT)} is stale: run python scripts/recipe_reference.py")
            return 1
        return 0
    OUTPUT.write_text(text)
    print(f"wrote {OUTPUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
