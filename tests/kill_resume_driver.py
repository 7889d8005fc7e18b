"""Kill a ``veronica train`` run inside chosen stages, resume it, repeat (test helper).

``python tests/kill_resume_driver.py LOG.json SPEC [SPEC ...] -- train RECIPE ARGS...``

Each ``SPEC`` (``stage:n``) is one forked child process that runs ``veronica train ARGS``
(``--resume`` from the second child on) and SIGKILLs itself, as ``learner``'s
``VERONICA_KILL_AFTER_BATCHES`` hook does, right after its ``n``-th call of ``stage`` returns:
the stage's work is done in memory but none of it is saved. A last child resumes to the end.
Stages: the ADMM teacher's ``to``, ``pl`` and ``dual`` updates, the initial demonstrations'
``dumps``, the ADMM chain's ``q_bc`` (right after a policy update), the TO ``baseline`` solve and
the evaluation's ``rollout`` batches and a report's ``plot_controls`` (its second plot).
The parent only imports (no torch work before ``fork``) and writes ``LOG.json``: for every
child its wait status, the calls of every stage it made, its optimisation steps and, after it
died, what the run folder held (``initial.pt``, ``baseline.pt``, ``evaluation.pt``,
``report.json``, each variant's chain stage).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import traceback
from pathlib import Path

import torch

import torchrl_veronica.collectors as collectors
import torchrl_veronica.collectors.disturbed as disturbed
import torchrl_veronica.evaluation.plots as plots
import torchrl_veronica.run.chain as chain
import torchrl_veronica.training.learner as learner
from torchrl_veronica import cli
from torchrl_veronica.data import DemonstrationBuffer
from torchrl_veronica.teacher import ADMMTeacher

#: stage name -> (owner, attribute) of the function a kill follows.
STAGES = {
    "to": (ADMMTeacher, "primal_to_update"),
    "pl": (ADMMTeacher, "primal_pl_update"),
    "dual": (ADMMTeacher, "dual_update"),
    "dumps": (DemonstrationBuffer, "dumps"),
    "q_bc": (chain, "q_bc"),
    "baseline": (collectors, "solve_baseline"),
    "rollout": (disturbed, "rollout"),  # the evaluation's rollouts
    "plot_controls": (plots, "plot_controls"),  # the second plot of a report
}


def _child(spec: str | None, args: list[str], calls_path: Path) -> None:
    kill_stage, kill_at = (spec.split(":")[0], int(spec.split(":")[1])) if spec else (None, 0)
    calls = dict.fromkeys(STAGES, 0)

    def dump() -> None:
        calls["optimisation_steps"] = learner._BATCHES_THIS_PROCESS
        calls_path.write_text(json.dumps(calls))

    for name, (owner, attr) in STAGES.items():
        original = getattr(owner, attr)

        def wrapped(*a, _name=name, _original=original, **k):
            out = _original(*a, **k)
            calls[_name] += 1
            if _name == kill_stage and calls[_name] == kill_at:
                dump()
                os.kill(os.getpid(), signal.SIGKILL)
            return out

        setattr(owner, attr, wrapped)
    code = cli.main(args)
    dump()
    os._exit(int(code or 0))


def _snapshot(run_dir: Path) -> dict:
    ck = run_dir / "checkpoints"
    out = {
        name: path.is_file()
        for name, path in {
            "initial": ck / "initial.pt",
            "baseline": ck / "baseline.pt",
            "evaluation": run_dir / "evaluation.pt",
            "report": run_dir / "report.json",
        }.items()
    }
    chains = {}
    for vdir in sorted(p for p in ck.glob("*") if p.is_dir()):
        if (vdir / "final.pt").is_file():
            chains[vdir.name] = "final"
        elif (vdir / "chain.pt").is_file():
            chain = torch.load(vdir / "chain.pt", weights_only=False)
            chains[vdir.name] = f"{chain['iteration']}:{chain['stage']}"
    out["chains"] = chains
    return out


def main(argv: list[str]) -> int:
    log_path = Path(argv[0])
    sep = argv.index("--")
    specs, args = argv[1:sep], argv[sep + 1 :]
    run_dir = Path(args[args.index("--run-dir") + 1])
    log = []
    for i, spec in enumerate([*specs, None]):
        calls_path = log_path.with_suffix(f".calls{i}.json")
        child_args = args if i == 0 else [*args, "--resume"]
        pid = os.fork()
        if pid == 0:
            try:
                _child(spec, child_args, calls_path)
            except BaseException:
                traceback.print_exc()
            os._exit(70)  # an exception escaped cli.main
        _, status = os.waitpid(pid, 0)
        killed = os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
        entry = {
            "spec": spec,
            "killed": killed,
            "exit": os.WEXITSTATUS(status) if os.WIFEXITED(status) else None,
            "calls": json.loads(calls_path.read_text()) if calls_path.is_file() else None,
            "after": _snapshot(run_dir),
        }
        log.append(entry)
        if killed != (spec is not None):  # a kill point never reached, or a crash
            break
    log_path.write_text(json.dumps(log, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
