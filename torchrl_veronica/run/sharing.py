"""Cross-run sharing (``run_recipe(share_from=)``, ``veronica sweep``): the finished stages an
earlier run computed under the same settings are linked into a new run instead of recomputed."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable
from pathlib import Path

from .._utils import atomic_torch_save, load_checkpoint, make_temp_dir
from ..config import RecipeConfig, load_config
from .folder import RunFolder, log, stage_variant
from .selection import PREFIX_SELECT, SELECT_SCORE
from .settings import stage_settings

__all__ = ["adopt_stages", "derive_shorter_chain", "link_or_copy"]


def link_or_copy(src: Path, dst: Path) -> None:
    """Hard-link (else copy) ``src`` (a file or a folder) to ``dst``, appearing atomically."""

    def one(a, b):
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(dst)
    try:
        if src.is_dir():
            shutil.copytree(src, tmp / "x", copy_function=one)
        else:
            one(src, tmp / "x")
        os.replace(tmp / "x", dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def adopt_stages(
    cfg: RecipeConfig, run_dir: str | os.PathLike, donors: Iterable[str | os.PathLike]
) -> dict[str, str]:
    """Link into ``run_dir`` every finished shareable stage (:func:`stage_settings`) that it
    lacks and a donor run computed under the same settings; return ``{stage: donor}``.

    Checkpoints are replaced atomically, never written into, so the links stay independent.
    """
    run_dir = Path(run_dir)
    mine, folder = stage_settings(cfg), RunFolder(run_dir)
    adopted: dict[str, str] = {}
    for donor in (Path(d) for d in donors):
        if not RunFolder(donor).config.is_file() or donor.resolve() == run_dir.resolve():
            continue
        try:
            theirs = stage_settings(load_config(RunFolder(donor).config))
        except ValueError:  # a donor this version cannot read shares nothing
            continue
        for stage, settings in mine.items():
            files, donor_files = folder.stage_files(stage), RunFolder(donor).stage_files(stage)
            if settings is None or stage in adopted:
                continue
            if all(f.exists() for f in files):
                continue
            if theirs.get(stage) != settings:
                if stage_variant(stage) is not None and derive_shorter_chain(
                    settings, theirs.get(stage), donor_files[0], files[0]
                ):
                    adopted[stage] = (
                        f"{donor} (its first {settings['admm']['max_iterations']} ADMM iterations)"
                    )
                continue
            if not all(f.exists() for f in donor_files):
                continue
            for src, dst in zip(donor_files, files, strict=True):
                if not dst.exists():
                    link_or_copy(src, dst)
            adopted[stage] = str(donor)
    if adopted:
        log(f"reused from earlier runs: {adopted}")
    return adopted


#: record entries of work a chain's last iteration does not do (relabeling; PL and dual updates)
_LAST_ITERATION_SKIPS = ("relabel_", "q_bc_pl", "pl_iterations", "residual_")


def derive_shorter_chain(mine: dict, theirs: dict | None, donor_final: Path, final: Path) -> bool:
    """Write ``final`` as the first ``K = mine.admm.max_iterations`` iterations of a donor chain
    (finished, or stopped after at least K iterations: its ``chain.pt``) whose settings differ
    only in a larger ``max_iterations`` (``select`` ``last`` or ``validation``): every stage
    re-seeds from ``(seed, variant, iteration, stage)`` and ``max_iterations`` only decides
    whether the last iteration relabels (DAgger) and when the chain stops, so iterations 1..K
    are those of a K-iteration run. The kept policy is the rule's choice over those K records.
    Returns whether it wrote ``final``."""
    if theirs is None or mine.get("admm", {}).get("select") not in PREFIX_SELECT:
        return False
    k, m = mine["admm"]["max_iterations"], theirs["admm"]["max_iterations"]
    source = donor_final if donor_final.is_file() else donor_final.with_name("chain.pt")
    if m <= k or not source.is_file():  # a stopped chain (chain.pt) serves as far as it ran
        return False
    strip = {**mine, "admm": {**mine["admm"], "max_iterations": None}}
    if {**theirs, "admm": {**theirs["admm"], "max_iterations": None}} != strip:
        return False
    donor = load_checkpoint(source)
    policies = donor.get("iteration_policies", {})
    history = [dict(h) for h in donor["history"][:k]]
    if len(history) < k or any(p not in policies for p in range(1, k + 1)):
        return False
    # a K-iteration chain does not relabel after its last policy update, nor run its PL and
    # dual updates (they would only feed a primal TO update that never comes)
    history[-1] = {
        key: v for key, v in history[-1].items() if not key.startswith(_LAST_ITERATION_SKIPS)
    }
    history[-1]["primal_pl_skipped"] = True
    score = SELECT_SCORE[mine["admm"]["select"]]
    best = min(history, key=score)["iteration"]
    final.parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save(
        {
            "policy": policies[best],
            "best_iteration": best,
            "history": history,
            "iteration_policies": {p: policies[p] for p in range(1, k + 1)},
            "derived_from": {
                "run": str(source.parents[2]),
                "file": source.name,
                "max_iterations": m,
            },
            "settings": mine,
        },
        final,
    )
    return True
