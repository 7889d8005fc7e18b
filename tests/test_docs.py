"""The documentation stays in the repository and describes the package as built."""

import re
from pathlib import Path

import torchrl_veronica
from torchrl_veronica.tasks import TASKS

ROOT = Path(__file__).resolve().parents[1]
ARCHITECTURE = ROOT / "docs" / "architecture.md"
OUTSIDE = ("../" + "shared", "DESIGN" + ".md", "veronica" + ".tex")  # not in a user's clone


def _text_files():
    yield from ROOT.glob("*.md")
    yield ROOT / "pyproject.toml"
    for folder in ("torchrl_veronica", "tests", "scripts", "benchmarks", "recipes", "docs", ".ci"):
        for path in (ROOT / folder).rglob("*"):
            if path.is_file() and (
                path.suffix in (".md", ".py", ".yaml", ".sh") or folder == ".ci"
            ):
                yield path


def test_no_reference_to_files_outside_the_repository():
    hits = [
        f"{path.relative_to(ROOT)}:{n}"
        for path in _text_files()
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1)
        if any(word in line for word in OUTSIDE)
    ]
    assert not hits, hits


def test_docs_link_each_other_and_exist():
    for doc in ("README.md", "CONTRIBUTING.md"):
        text = (ROOT / doc).read_text()
        assert "docs/architecture.md" in text and "docs/interfaces.md" in text, doc
    assert "architecture.md" in (ROOT / "docs" / "interfaces.md").read_text()
    assert "interfaces.md" in ARCHITECTURE.read_text()


def test_architecture_names_every_task_and_top_level_module():
    text = ARCHITECTURE.read_text()
    assert TASKS and all(f"`{name}`" in text for name in TASKS), TASKS
    package = Path(torchrl_veronica.__file__).parent
    modules = [p.name for p in package.iterdir() if p.suffix == ".py" and p.name != "__init__.py"]
    packages = [f"{p.name}/" for p in package.iterdir() if (p / "__init__.py").is_file()]
    missing = [m for m in modules + packages if f"`{m}`" not in text]
    assert not missing, missing


def test_architecture_api_block_imports():
    blocks = re.findall(r"```python\n(.*?)```", ARCHITECTURE.read_text(), flags=re.S)
    assert blocks
    for block in blocks:
        exec(compile(block, "docs/architecture.md", "exec"), {})
