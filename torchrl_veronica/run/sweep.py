"""``veronica sweep RECIPE key=v1,v2,...``: one training per value of one recipe key.

The paper's ε sweep (Appendix, Fig. cum_cost_percentile_eps: VERONICA-SAR on 3-DOF reaching with
ε ∈ {0, 0.005, 0.01, 0.025, 0.05}) is ``veronica sweep recipes/kuka3_reach.yaml
loss.epsilon=0,0.005,0.01,0.025,0.05 loss.variants=[stackelberg]``; any recipe key can be swept.
The override whose value has a comma outside ``[...]``/``{...}``/quotes is the swept one
(``policy.hidden=[64, 64]`` is one value; ``policy.hidden=[32, 32],[64, 64]`` sweeps two).

Every value is a full run (:func:`~torchrl_veronica.run.run_recipe`) in
``DIR/<key>=<value>/``. A later point reuses, by hard links, what an earlier one computed under
the same settings (:func:`~torchrl_veronica.run.adopt_stages`): the first primal TO update
and the TO baseline (they depend on the task, the teacher and the seeds only) and the finished
ADMM chains of the variants whose loss does not read the swept key (``none`` and ``gaussian``
do not read ε). ``--resume`` skips finished points and resumes the interrupted one. At the end
``DIR/sweep.md``, ``DIR/sweep.json`` and ``DIR/plots/cost_percentiles.png`` compare the values
(:mod:`torchrl_veronica.evaluation.sweep_report`).

ε = 0: r(x, W, 0) = ‖π(x) − π(x)‖² = 0, so AR and SAR at ε = 0 *are* the unregularized
objective ("ε = 0 is equivalent to the policy trained without perturbation", paper Appendix). A
point with ε = 0 therefore trains ``none`` in their place (once, however many of them the recipe
names) and the sweep reports it in their rows, marked as such.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

from .._utils import atomic_write
from ..config import config_to_dict, load_config, parse_yaml_value
from ..evaluation.sweep_report import build_sweep_report, write_sweep_report
from .folder import default_run_dir, log
from .recipe import run_recipe, seed_config
from .settings import stage_settings

__all__ = [
    "EPSILON_VARIANTS",
    "parse_sweep",
    "point_overrides",
    "report_sweep",
    "run_sweep",
    "split_values",
]

#: Variants whose loss reads ``loss.epsilon`` (at ε = 0 they equal ``none``).
EPSILON_VARIANTS = ("adversarial", "stackelberg")
SPEC_FILE = "sweep_spec.json"


def split_values(text: str) -> list[str]:
    """Split ``text`` at the commas outside brackets, braces and quotes.

    Examples:
        >>> split_values("0,0.005, 0.01")
        ['0', '0.005', '0.01']
        >>> split_values("[64, 64],[32, 32]")
        ['[64, 64]', '[32, 32]']
        >>> split_values("{horizon: 15, position_weight: 1}")
        ['{horizon: 15, position_weight: 1}']
    """
    parts, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i].strip())
            start = i + 1
    parts.append(text[start:].strip())
    return parts


def parse_sweep(overrides: Iterable[str]) -> tuple[str, list[str], list[str]]:
    """``(swept key, its value texts, the other overrides)`` of ``veronica sweep``'s overrides.

    Raises:
        ValueError: an override without ``=``, no swept key, several, an empty or a repeated
            value.
    """
    overrides = [o.strip() for o in overrides]
    bad = [o for o in overrides if "=" not in o]
    if bad:
        raise ValueError(f"overrides must look like section.key=value, got {bad}")
    swept = [o for o in overrides if len(split_values(o.split("=", 1)[1])) > 1]
    if not swept:
        raise ValueError(
            "veronica sweep needs one override with comma-separated values, e.g. "
            f"loss.epsilon=0,0.005,0.01; got {overrides}"
        )
    if len(swept) > 1:
        raise ValueError(
            f"only one key can be swept, got {[o.split('=', 1)[0] for o in swept]} (a comma "
            "inside [...] or {...} does not split a value: policy.hidden=[64, 64] is one value)"
        )
    key, text = swept[0].split("=", 1)
    key, values = key.strip(), split_values(text)
    if any(not v for v in values):
        raise ValueError(f"{key}: empty value in the swept list {text!r}")
    parsed = [parse_yaml_value(v) for v in values]
    repeated = [v for i, v in enumerate(values) if parsed[i] in parsed[:i]]
    if repeated:
        raise ValueError(f"{key}: value(s) {repeated} repeated in the swept list {text!r}")
    return key, values, [o for o in overrides if o is not swept[0]]


def point_overrides(recipe, fixed: list[str], key: str, value: str) -> tuple[list[str], dict]:
    """The overrides of one sweep point and ``{variant: variant trained in its place}``.

    With ε = 0 the ε-variants (:data:`EPSILON_VARIANTS`) are replaced by ``none`` (module
    docstring); otherwise every variant is trained as itself.
    """
    base = load_config(recipe, fixed)
    eps = parse_yaml_value(value) if key == "loss.epsilon" else base.loss.epsilon
    variants = list(base.loss.variants)
    if key == "loss.variants":
        variants = list(parse_yaml_value(value))
    over = [*fixed, f"{key}={value}"]
    aliases = {v: v for v in variants}
    if isinstance(eps, (int, float)) and not isinstance(eps, bool) and eps == 0:
        trained = list(dict.fromkeys("none" if v in EPSILON_VARIANTS else v for v in variants))
        if trained != variants:
            aliases = {v: ("none" if v in EPSILON_VARIANTS else v) for v in variants}
            over.append(f"loss.variants=[{', '.join(trained)}]")
    return over, aliases


def _point_dir(run_dir: Path, key: str, value: str) -> Path:
    return run_dir / f"{key}={''.join(value.split()).replace('/', '_')}"


def _check_spec(run_dir: Path, spec: dict, resume: bool) -> None:
    path = run_dir / SPEC_FILE
    if not resume:
        if path.exists():
            raise FileExistsError(
                f"sweep folder {str(run_dir)!r} already holds a sweep; pass --resume or choose "
                "another --run-dir"
            )
        text = json.dumps(spec, indent=1)
        atomic_write(path, lambda p: p.write_text(text))
        return
    if not path.is_file():
        raise FileNotFoundError(
            f"cannot resume: {str(path)!r} does not exist (start without --resume)"
        )
    old = json.loads(path.read_text())
    diff = [k for k in spec if old.get(k) != spec[k]]
    if diff:
        raise ValueError(f"cannot resume {str(run_dir)!r}: the sweep differs from it in {diff}")


def run_sweep(
    recipe: str | os.PathLike | dict,
    overrides: Iterable[str],
    *,
    run_dir: str | os.PathLike | None = None,
    resume: bool = False,
    progress: bool | None = None,
) -> dict:
    """Train and evaluate one run per swept value, then write the sweep's table and plot.

    Args:
        recipe: recipe YAML path or dict.
        overrides: ``key=value`` strings, exactly one of them ``key=v1,v2,...`` (the sweep).
        run_dir: sweep folder (default ``runs/sweep-<recipe>-<key>-<time>``; with ``resume``
            and no folder, the latest such folder).
        resume: skip the finished points of ``run_dir`` and resume the interrupted one.
        progress: progress bars (default: the recipe's ``learner.progress``).

    Returns:
        The sweep report (also in ``sweep.json``).
    """
    key, values, fixed = parse_sweep(overrides)
    plan = _plan(recipe, fixed, key, values)  # every point's recipe is checked first
    if run_dir is None:
        stem = Path(recipe).stem if isinstance(recipe, (str, os.PathLike)) else "recipe"
        run_dir = default_run_dir(f"sweep-{stem}-{key}", resume)
    run_dir = Path(run_dir)
    spec = {
        "key": key,
        "values": values,
        "recipe": config_to_dict(load_config(recipe, fixed)),
    }
    _check_spec(run_dir, spec, resume)
    done: list[Path] = []
    for point in plan:
        value, sub = point["value"], _point_dir(run_dir, key, point["value"])
        if resume and (sub / "report.json").is_file():
            log(f"sweep {key}={value}: finished earlier ({sub})")
        else:
            log(f"sweep {key}={value}: {sub}")
            run_recipe(
                recipe,
                run_dir=sub,
                resume=resume and (sub / "config.yaml").is_file(),
                overrides=point["overrides"],
                progress=progress,
                share_from=done,
            )
        done.append(sub)
    report = _write(run_dir, key, plan)
    log(f"done: {run_dir / 'sweep.md'}")
    return report


def _plan(recipe, fixed: list[str], key: str, values: list[str]) -> list[dict]:
    """Per value: its overrides, aliases, config and which point first computes each of its
    shareable stages (the later points link to it)."""
    plan = []
    for v in values:
        over, aliases = point_overrides(recipe, fixed, key, v)
        cfg = load_config(recipe, over)
        one = seed_config(cfg, cfg.seeds[0]) if cfg.seeds else cfg
        plan.append(
            {"value": v, "overrides": over, "aliases": aliases, "settings": stage_settings(one)}
        )
    for point in plan:
        point["shared"] = {
            stage: next(q["value"] for q in plan if q["settings"].get(stage) == st)
            for stage, st in point["settings"].items()
            if st is not None
        }
    return plan


def _write(run_dir: Path, key: str, plan: list[dict]) -> dict:
    points = [
        {
            "value": p["value"],
            "run_dir": str(_point_dir(run_dir, key, p["value"])),
            "aliases": p["aliases"],
            "shared": p["shared"],
        }
        for p in plan
    ]
    report = build_sweep_report(key, points)
    write_sweep_report(report, run_dir)
    return report


def report_sweep(run_dir: str | os.PathLike) -> dict:
    """Rewrite ``sweep.md``, ``sweep.json`` and the plot of a sweep folder from its points."""
    run_dir = Path(run_dir)
    path = run_dir / SPEC_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{str(run_dir)!r} is not a sweep folder (no {SPEC_FILE})")
    spec = json.loads(path.read_text())
    return _write(run_dir, spec["key"], _plan(spec["recipe"], [], spec["key"], spec["values"]))
