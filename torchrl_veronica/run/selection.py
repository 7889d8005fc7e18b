"""When an ADMM chain stops and which of its iterations' policies it keeps (``admm.select``,
``admm.patience``, ``admm.max_iterations``)."""

from __future__ import annotations

from ..config import RecipeConfig

__all__ = ["PREFIX_SELECT", "SCORED_KEYS", "SELECT_SCORE", "chain_stopped", "chain_stops"]

#: ``admm.select`` → the score of an iteration's record (lower is kept; ties keep the earlier
#: iteration, except ``last``, whose score falls with the iteration).
SELECT_SCORE = {
    "q_bc": lambda r: r["q_bc"],
    "last": lambda r: -r["iteration"],
    "validation": lambda r: r["validation_cost_mean"],
}
#: the record entries a chain's ``best`` keeps, so that every rule can score it
SCORED_KEYS = ("iteration", "q_bc", "validation_cost_mean")


def chain_stopped(cfg: RecipeConfig, chain: dict, p: int) -> bool:
    """Whether the chain ends after iteration ``p`` (its record already scored)."""
    return p >= cfg.admm.max_iterations or (
        cfg.admm.select == "q_bc" and chain["since_best"] >= cfg.admm.patience
    )


def chain_stops(cfg: RecipeConfig, chain: dict, record: dict) -> bool:
    """Whether the chain will end after the iteration of ``record`` (known once its policy
    update is scored, before its primal PL update): :func:`chain_stopped` with the
    ``since_best`` that scoring ``record`` will give."""
    best = chain["best"]
    score = SELECT_SCORE[cfg.admm.select]
    since_best = 0 if best is None or score(record) < score(best) else chain["since_best"] + 1
    return chain_stopped(cfg, {**chain, "since_best": since_best}, int(record["iteration"]))


#: ``admm.select`` rules whose chains run every iteration (no early stop), so that the first K
#: iterations of a longer chain are the K-iteration chain.
PREFIX_SELECT = ("last", "validation")
