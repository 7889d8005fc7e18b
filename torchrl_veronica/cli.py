"""The ``veronica`` console script.

``veronica train RECIPE [--run-dir DIR] [--resume] [key=value ...]`` trains, evaluates and reports
(:func:`torchrl_veronica.pipeline.run_recipe`); ``veronica evaluate RUN_DIR`` re-runs the PyBullet
evaluation of a trained run and rewrites its report (``veronica evaluate RUN_DIR
evaluation.sensor_noise_zeta=0.05`` evaluates under other settings into
``RUN_DIR/evaluations/sensor_noise_zeta=0.05/``); ``veronica report RUN_DIR`` rewrites
``report.md``, ``report.json`` and ``plots/`` from the saved evaluation; ``veronica report --compare
RUN [RUN ...] [--out compare.md]`` tabulates the median task error of several finished runs by
task (paper Table 2, :mod:`torchrl_veronica.evaluation.compare`); ``veronica sweep RECIPE
loss.epsilon=0,0.005,0.01 [--run-dir DIR] [--resume] [key=value ...]`` trains one run per value
and compares them (:mod:`torchrl_veronica.run.sweep`); ``veronica render RUN_DIR [--variant V]
[--condition C] [--start I] [--out F]`` writes a GIF of the TO baseline beside a policy
(:mod:`torchrl_veronica.run.render`); ``veronica export RUN_DIR --variant V --format
torchscript|onnx [--seed K] [--out FILE]`` writes a policy that runs without this package
(:mod:`torchrl_veronica.export`).

Examples:
    >>> main(["train", "no_such_recipe.yaml"])
    2
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of the ``veronica`` command."""
    parser = argparse.ArgumentParser(
        prog="veronica",
        description="Smooth robust neural control policies from trajectory optimization "
        "(VERONICA): train, evaluate and report.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train every variant of a recipe, evaluate, report")
    train.add_argument("recipe", help="recipe YAML file (e.g. recipes/quick.yaml)")
    train.add_argument("overrides", nargs="*", metavar="key=value", help="recipe overrides")
    train.add_argument(
        "--run-dir",
        default=None,
        help="run folder (default runs/<recipe>-<time>; with --resume, the latest one)",
    )
    train.add_argument(
        "--resume", action="store_true", help="continue the interrupted run in --run-dir"
    )
    train.add_argument(
        "--share-from",
        action="append",
        default=[],
        metavar="RUN_DIR",
        help="an earlier run folder whose finished first solve, TO baseline and variant chains "
        "computed under the same settings this run reuses (e.g. variants trained in parallel "
        "in other folders); repeat for several",
    )
    train.add_argument("--no-progress", action="store_true", help="hide progress bars")
    ev = sub.add_parser(
        "evaluate",
        help="re-run the PyBullet evaluation of a trained run; with evaluation.<key>=<value> "
        "overrides, into RUN/evaluations/<overrides>/ (the run's own report is kept)",
    )
    ev.add_argument("run_dir")
    ev.add_argument("overrides", nargs="*", metavar="evaluation.key=value")
    ev.add_argument("--no-progress", action="store_true", help="hide progress output")
    sw = sub.add_parser(
        "sweep",
        help="one training per value of one recipe key (key=v1,v2,...), then a table and a "
        "cost-percentile plot across the values (e.g. loss.epsilon=0,0.005,0.01,0.025,0.05)",
    )
    sw.add_argument("recipe", help="recipe YAML file")
    sw.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="recipe overrides; exactly one of them key=v1,v2,... (the swept key)",
    )
    sw.add_argument(
        "--run-dir",
        default=None,
        help="sweep folder (default runs/sweep-<recipe>-<key>-<time>; with --resume, the latest)",
    )
    sw.add_argument(
        "--resume", action="store_true", help="skip finished values, resume the interrupted one"
    )
    sw.add_argument("--no-progress", action="store_true", help="hide progress bars")
    ren = sub.add_parser(
        "render",
        help="animated GIF of a PyBullet rollout of a trained run: the TO baseline beside a "
        "policy (RUN/videos/, linked from report.md)",
    )
    ren.add_argument("run_dir")
    ren.add_argument("--variant", default=None, help="default: stackelberg if trained")
    ren.add_argument("--condition", default="undisturbed", help="evaluation condition")
    ren.add_argument("--start", type=int, default=0, help="index of the held-out start")
    ren.add_argument(
        "--out",
        default=None,
        help="GIF path (default RUN/videos/<variant>_<condition>_start<I>.gif)",
    )
    ren.add_argument("--stride", type=int, default=5, help="render every stride-th time step")
    ren.add_argument("--width", type=int, default=240, help="width of each panel (pixels)")
    ren.add_argument("--height", type=int, default=180, help="height of each panel (pixels)")
    exp = sub.add_parser(
        "export",
        help="write a trained policy as a TorchScript or ONNX file that runs without this "
        "package (observation [B, obs_dim] -> action [B, nu]), with FILE.json describing it",
    )
    exp.add_argument("run_dir")
    exp.add_argument("--variant", required=True, help="a trained variant, e.g. stackelberg")
    exp.add_argument("--format", default="torchscript", help="torchscript (default) or onnx")
    exp.add_argument("--seed", type=int, default=None, help="the seed of a multi-seed run")
    exp.add_argument(
        "--out", default=None, help="file (default RUN/exports/<variant>[_seed<k>].pt|.onnx)"
    )
    rep = sub.add_parser(
        "report",
        help="rewrite report.md/report.json/plots of a run (sweep.md/json/plots of a sweep "
        "folder); with --compare RUN [RUN ...], the "
        "median task error of several finished runs in one table (paper Table 2)",
    )
    rep.add_argument("run_dir", nargs="?", default=None)
    rep.add_argument(
        "--compare", nargs="+", metavar="RUN", default=None, help="finished runs to tabulate"
    )
    rep.add_argument(
        "--out",
        default="compare.md",
        help="with --compare: the Markdown file (the JSON goes beside it; default compare.md)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 bad input)."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    flags = [x for x in extra if x.startswith("-")]
    if flags or (extra and args.command not in ("train", "evaluate", "sweep")):
        parser.error(f"unrecognized arguments: {' '.join(flags or extra)}")
    if args.command in ("train", "evaluate", "sweep"):
        args.overrides = [*args.overrides, *extra]  # key=value given after the flags
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # storage-allocation chatter
    from . import pipeline
    from ._utils import RunFolderError, describe_os_error

    try:
        if args.command == "train":
            bad = [o for o in args.overrides if "=" not in o]
            if bad:
                raise ValueError(f"overrides must look like section.key=value, got {bad}")
            pipeline.run_recipe(
                args.recipe,
                run_dir=args.run_dir,
                resume=args.resume,
                overrides=args.overrides,
                progress=False if args.no_progress else None,
                share_from=args.share_from,
            )
        elif args.command == "sweep":
            from .run import run_sweep

            run_sweep(
                args.recipe,
                args.overrides,
                run_dir=args.run_dir,
                resume=args.resume,
                progress=False if args.no_progress else None,
            )
        elif args.command == "render":
            from .run.render import render_rollout

            made = render_rollout(
                args.run_dir,
                variant=args.variant,
                condition=args.condition,
                start=args.start,
                out=args.out,
                stride=args.stride,
                width=args.width,
                height=args.height,
            )
            errors = ", ".join(f"{k} {v:.3g} m" for k, v in made["task_error"].items())
            print(f"{made['path']}: {made['frames']} frames; final task error {errors}")
        elif args.command == "export":
            from .export import export_policy

            try:
                made = export_policy(
                    args.run_dir, args.variant, format=args.format, seed=args.seed, out=args.out
                )
            except ImportError as err:  # the onnx format without the export extra
                raise ValueError(str(err)) from err
            print(f"{made['path']} (described in {made['metadata_path']})")
        elif args.command == "evaluate":
            pipeline.evaluate_run(
                args.run_dir, overrides=args.overrides, progress=not args.no_progress
            )
            if not args.overrides:
                pipeline.report_run(args.run_dir)
        elif args.command == "report" and args.compare is not None:
            if args.run_dir is not None:
                raise ValueError(
                    f"give either RUN_DIR or --compare RUN [RUN ...], not both "
                    f"(got RUN_DIR {args.run_dir!r})"
                )
            from .evaluation.compare import compare_runs, render_compare_markdown, write_compare

            comparison = compare_runs(args.compare)
            md, js = write_compare(comparison, args.out)
            print(render_compare_markdown(comparison), end="")
            print(f"written: {md}, {js}", file=sys.stderr)
        else:
            if args.run_dir is None:
                raise ValueError("veronica report needs RUN_DIR (or --compare RUN [RUN ...])")
            from .run.sweep import SPEC_FILE, report_sweep

            if (Path(args.run_dir) / SPEC_FILE).is_file():  # a `veronica sweep` folder
                report_sweep(args.run_dir)
            else:
                pipeline.report_run(args.run_dir)
    except (FileNotFoundError, FileExistsError, ValueError, KeyError, RunFolderError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"veronica {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except OSError as err:  # permission, read-only or full filesystem, a file in the path, ...
        print(f"veronica {args.command}: error: {describe_os_error(err)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
