"""docs/recipe_reference.md is what scripts/recipe_reference.py generates from the schema, and
its tables agree with the schema read here independently (every field, its default, and the
allowed values the validation accepts)."""

import dataclasses
import importlib.util
import re
from pathlib import Path

import pytest

from torchrl_veronica import config

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "recipe_reference.md"


def _script():
    spec = importlib.util.spec_from_file_location(
        "recipe_reference", ROOT / "scripts" / "recipe_reference.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _table_rows() -> dict[str, list[str]]:
    """``{key: [type, default, allowed, meaning]}`` of every table row of the file."""
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"^\| `([\w.]+)` \| (.*) \|$", line)
        if m:
            assert m.group(1) not in rows, m.group(1)
            rows[m.group(1)] = re.split(r" (?<!\\)\| ", m.group(2))
    return rows


def _schema_defaults() -> dict[str, object]:
    """Every key with its default, from the defaults of a ``RecipeConfig()``."""
    out = {}
    for name, value in config.config_to_dict(config.RecipeConfig()).items():
        if isinstance(value, dict) and name != "options":
            out.update({f"{name}.{k}": v for k, v in value.items()})
        else:
            out[name] = value
    return out


def test_the_file_is_what_the_script_generates():
    assert DOC.read_text() == _script().render(), (
        "docs/recipe_reference.md is stale: run python scripts/recipe_reference.py"
    )


def test_every_schema_key_has_one_row_with_its_default():
    rows, defaults = _table_rows(), _schema_defaults()
    assert sorted(rows) == sorted(defaults)
    for key, value in defaults.items():
        shown = rows[key][1].strip("`")
        want = (
            "null" if value is None
            else str(value).lower() if isinstance(value, bool)
            else "[" + ", ".join(map(str, value)) + "]" if isinstance(value, list)
            else "{}" if value == {}
            else str(value)
        )  # fmt: skip
        assert shown == want, key
        assert rows[key][3].strip(), f"{key} has no meaning"


def test_the_listed_choices_load_and_a_value_outside_them_does_not():
    """Every string choice the tables list loads; one outside them is refused naming the key."""
    rows = _table_rows()
    checked = 0
    for key, (tp, _, allowed, _) in rows.items():
        if not tp.startswith(("str", "list[str]")) or key == "task.name":
            continue
        choices = [c for c in re.findall(r"`([^`]+)`", allowed) if "<" not in c]
        if not choices:
            continue
        section, _, name = key.rpartition(".")
        for choice in choices:
            value = [choice] if tp.startswith("list") else choice
            if key == "teacher.backend" and choice == "ray":
                pytest.importorskip("ray")
            config.load_config({section: {name: value}} if section else {name: value})
            checked += 1
        bad = ["no-such-choice"] if tp.startswith("list") else "no-such-choice"
        with pytest.raises(ValueError, match=re.escape(key)):
            config.load_config({section: {name: bad}} if section else {name: bad})
    assert checked >= 30, checked
    from torchrl_veronica.tasks import TASKS

    assert re.findall(r"`([^`]+)`", rows["task.name"][2]) == list(TASKS)


def test_a_field_without_a_docstring_entry_is_refused():
    script = _script()

    @dataclasses.dataclass
    class Section:
        """A section.

        Attributes:
            a: documented.
        """

        a: int = 1
        b: int = 2

    with pytest.raises(ValueError, match=r"\['b'\] undocumented"):
        script._rows(Section, "x.")
