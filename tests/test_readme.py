"""The README's API tour must run as written."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_python_examples():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index, capsys):
    exec(compile(BLOCKS[index], f"README.md[python block {index}]", "exec"), {})
    assert capsys.readouterr().out  # every block prints something it computed


def test_readme_quickstart_commands_exist():
    text = README.read_text()
    quick = re.search(r"## Quickstart\n\n```bash\n(.*?)```", text, flags=re.S).group(1)
    lines = [line.split("#")[0].split() for line in quick.strip().splitlines()]
    assert [words[:2] for words in lines] == [
        ["bash", "scripts/veronica.sh"],
        ["bash", "scripts/test.sh"],
    ]
    root = README.parent
    for words in lines:
        assert (root / words[1]).is_file()
    assert (root / "recipes" / "quick.yaml").is_file()
    ci = (root / ".ci" / "run").read_text()
    assert "scripts/test.sh" in ci
    assert "VERONICA_SLOW=1 bash scripts/test.sh" in ci  # CI runs the slow tests too
