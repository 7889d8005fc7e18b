"""The package's layer table (docs/architecture.md, "Layers"), checked on the source: no module
imports one of a higher layer, there are no import cycles, and no private name crosses from
one package to another (lazy imports and ``TYPE_CHECKING`` imports included)."""

import ast
import pathlib

import torchrl_veronica

ROOT = pathlib.Path(torchrl_veronica.__file__).parent

#: Layers, lowest first: a module may import its own layer and the ones before it. A name is a
#: module or a package (all its modules); the longest name that matches a module decides.
LAYERS = [
    ("keys", "_utils"),
    ("systems",),
    ("tasks",),
    ("objectives",),
    ("teacher",),
    ("data",),
    ("envs",),
    ("modules",),
    # the components: metrics, reports and plots; rollouts and their evaluation; training
    ("evaluation",),
    ("collectors",),  # disturbed rollouts, the TO baseline's, sharded, validation
    ("training",),  # the learners, DAgger and PPO
    ("config",),  # the recipe schema: reads the components' vocabularies, never the reverse
    # a run of a recipe and what reads finished run folders (evaluation.compare: Table 2)
    ("run", "pipeline", "export", "evaluation.compare", ""),
    ("cli",),
]
#: Cycles kept for now, by their modules (none).
KNOWN_CYCLES: list[set[str]] = []
#: Private names imported across packages, kept for now (none).
KNOWN_PRIVATE: set[tuple[str, str]] = set()
#: Private names imported from another module of the same package, kept for now (none).
KNOWN_PRIVATE_IN_PACKAGE: set[tuple[str, str]] = set()


def _name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _resolve(name: str) -> str:
    """The module a dotted name under ``torchrl_veronica.`` is (or is in)."""
    name = name.removeprefix("torchrl_veronica").removeprefix(".")
    while name not in MODULES and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


def _imports(module: str) -> list[tuple[str, str | None]]:
    """``(imported module, imported name or None)`` of every torchrl_veronica import."""
    path = MODULES[module]
    package = ["torchrl_veronica", *module.split(".")] if module else ["torchrl_veronica"]
    if path.name != "__init__.py":
        package = package[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names if a.name.startswith("torchrl_veronica")]
            out += [(_resolve(name), None) for name in names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join([*base, *([node.module] if node.module else [])])
            if not mod.startswith("torchrl_veronica"):
                continue
            for alias in node.names:
                full = _resolve(f"{mod}.{alias.name}")
                if full != _resolve(mod):  # a submodule
                    out.append((full, None))
                else:
                    out.append((full, alias.name))
    return [(m, n) for m, n in out if m in MODULES]


def _layer(module: str) -> int:
    best, layer = -1, None
    for i, names in enumerate(LAYERS):
        for name in names:
            hit = module == name or module.startswith(name + ".") or (name == "" == module)
            if hit and len(name) > best:
                best, layer = len(name), i
    assert layer is not None, f"{module!r} is in no layer of the table"
    return layer


def _package(module: str) -> str:
    """The subpackage a module belongs to (a top-level module is a package of its own)."""
    path = MODULES[module]
    if path.name == "__init__.py":
        return module
    return module.rsplit(".", 1)[0] if "." in module else module


def test_every_module_is_in_the_layer_table():
    for module in MODULES:
        _layer(module)


def test_no_module_imports_a_higher_layer():
    bad = {
        module: sorted(m for m, _ in _imports(module) if _layer(m) > _layer(module))
        for module in MODULES
    }
    assert {k: v for k, v in bad.items() if v} == {}


def test_no_import_cycles():
    graph = {m: {i for i, _ in _imports(m) if i != m} for m in MODULES}
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(comp)

    for v in graph:
        if v not in index:
            visit(v)
    assert [c for c in cycles if c not in KNOWN_CYCLES] == []


def test_no_private_name_crosses_packages():
    bad = set()
    for module in MODULES:
        for target, name in _imports(module):
            private = name is not None and name.startswith("_") and not name.startswith("__")
            if private and _package(target) != _package(module):
                bad.add((module, f"{target}.{name}"))
    assert bad - KNOWN_PRIVATE == set()


def test_no_private_name_crosses_modules():
    """Within a package too: a name one module imports from another is public there (a private
    module, ``_smoothness_base``, may hold such names: the package's face does not export them)."""
    bad = set()
    for module in MODULES:
        for target, name in _imports(module):
            private = name is not None and name.startswith("_") and not name.startswith("__")
            if private and target != module:
                bad.add((module, f"{target}.{name}"))
    assert bad - KNOWN_PRIVATE - KNOWN_PRIVATE_IN_PACKAGE == set()


def test_the_checks_see_what_they_check():
    """The parser resolves relative and lazy imports; the table orders config above the
    components and the run above config."""
    assert ("teacher.box_ddp", "BoxDDP") in _imports("teacher.solver_factory")
    assert ("collectors", "evaluate_policies") in _imports("run.evaluate")  # lazy
    assert _layer("collectors") < _layer("config") < _layer("run.chain") < _layer("cli")
    assert _layer("evaluation.report") < _layer("config") < _layer("evaluation.compare")
    assert _package("run.chain") == "run" and _package("keys") == "keys"


def test_config_reads_the_components_vocabularies():
    """The recipe's allowed values are the components' own (``config.CONDITIONS``, the default
    of ``evaluation.conditions``, is the collectors'), not copies of them."""
    from torchrl_veronica import collectors, config, training
    from torchrl_veronica.config import vocabulary
    from torchrl_veronica.evaluation import report
    from torchrl_veronica.objectives.veronica import REGULARIZERS
    from torchrl_veronica.teacher.admm_teacher import PL_METHODS

    assert config.CONDITIONS is collectors.CONDITIONS
    assert config.EvaluationConfig().conditions is collectors.CONDITIONS
    assert config.BASELINE_MODES is collectors.BASELINE_MODES
    assert vocabulary.ROLLOUT_ENVS is collectors.ROLLOUT_ENVS
    assert vocabulary.WARM_STARTS is training.WARM_STARTS
    assert vocabulary.PL_METHODS is PL_METHODS
    assert config.VARIANTS == tuple(REGULARIZERS)
    assert config.VARIANT_LABELS is report.VARIANT_LABELS
