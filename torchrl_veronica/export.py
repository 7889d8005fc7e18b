"""``veronica export``: a trained policy as a file that runs without this package.

The policy of a finished run (:func:`~torchrl_veronica.load_policy`) is written as a TorchScript
module (``torch.jit.load``, needs only torch) or an ONNX model (``onnxruntime``, needs neither
torch nor this package; the ``export`` extra): input ``observation [B, obs_dim]``, output
``action [B, nu]`` in the task's units, the standardization (``policy.normalize``) inside. The
actions are not clipped: clip them into the torque limits, as the evaluation's simulator does.
A sidecar ``FILE.json`` says what the entries are (:meth:`Task.observation_layout`), the units,
``dt``, the torque limits, the dtype, the variant and the run's config.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import warnings
from pathlib import Path

import torch

from .config import config_to_dict
from .run import load_policy, resolve_run, run_task

__all__ = ["FORMATS", "export_metadata", "export_policy"]

#: Export formats and their file suffixes.
FORMATS = {"torchscript": ".pt", "onnx": ".onnx"}


class _Policy(torch.nn.Module):
    """``action = net(observation)``: the policy network with its names for the exporters."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.net(observation)


def export_metadata(task, cfg, variant: str, fmt: str, seed: int | None) -> dict:
    """The sidecar's content: observation and action layout, units, ``dt``, limits, config."""
    from . import __version__

    dtype = str(task.dtype).removeprefix("torch.")
    return {
        "format": fmt,
        "variant": variant,
        "seed": cfg.seed if seed is None else int(seed),
        "task": task.name,
        "input": {"name": "observation", "shape": ["batch", task.obs_dim], "dtype": dtype},
        "output": {"name": "action", "shape": ["batch", task.control_dim], "dtype": dtype},
        "observation": task.observation_layout(),
        "action": task.action_layout(),
        "dt": float(task.dt),
        "horizon": int(task.horizon),
        "torque_limits": {
            "low": task.control_low.double().tolist(),
            "high": task.control_high.double().tolist(),
            "note": "the policy's actions are not clipped; clip them into [low, high] "
            "(the evaluation's simulator does)",
        },
        "standardization": "inside the exported policy" if cfg.policy.normalize else "none",
        "config": config_to_dict(cfg),
        "commit": None,  # run folders do not record the code's commit
        "torchrl_veronica_version": __version__,
        "torch_version": torch.__version__,
    }


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {sorted(FORMATS)}, got {fmt!r}")


def export_policy(
    run_dir: str | os.PathLike,
    variant: str,
    *,
    format: str = "torchscript",
    seed: int | None = None,
    out: str | os.PathLike | None = None,
) -> dict:
    """Write ``variant``'s policy of a finished run to ``out`` and ``out + ".json"``.

    Args:
        run_dir: the run folder.
        variant: a trained variant of the run.
        format: ``"torchscript"`` or ``"onnx"`` (needs ``pip install -e ".[export]"``).
        seed: the seed of a multi-seed run (required there).
        out: the file (default ``RUN/exports/<variant>[_seed<k>].pt`` or ``.onnx``).

    Returns:
        ``{"path", "metadata_path", "metadata"}``.

    Raises:
        ValueError: unknown format (lists the allowed ones), variant or seed.
        FileNotFoundError: no such run folder or no final checkpoint of ``variant``.
        ImportError: ``format="onnx"`` without the ``onnx`` / ``onnxscript`` packages.

    Examples:
        >>> export_policy("runs/any", "none", format="tflite")
        Traceback (most recent call last):
        ...
        ValueError: format must be one of ['onnx', 'torchscript'], got 'tflite'
    """
    _check_format(format)
    _, cfg = resolve_run(run_dir, variant, seed=seed)  # the seed's own config
    task = run_task(cfg)
    policy = load_policy(run_dir, variant, seed=seed)
    net = _Policy(copy.deepcopy(policy.module)).requires_grad_(False).eval()
    example = torch.zeros(2, task.obs_dim, dtype=task.dtype)
    if out is None:
        tag = f"_seed{int(seed)}" if seed is not None else ""
        out = Path(run_dir) / "exports" / f"{variant}{tag}{FORMATS[format]}"
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = export_metadata(task, cfg, variant, format, seed)
    if format == "torchscript":
        with warnings.catch_warnings():  # torch 2.13 deprecates torch.jit; it still runs
            warnings.simplefilter("ignore", DeprecationWarning)
            traced = torch.jit.trace(net, (example,))
            torch.jit.save(traced, str(out), _extra_files={"metadata.json": json.dumps(meta)})
    else:
        _export_onnx(net, example, out)
    meta_path = out.with_name(out.name + ".json")
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    return {"path": out, "metadata_path": meta_path, "metadata": meta}


def _export_onnx(net: torch.nn.Module, example: torch.Tensor, out: Path) -> None:
    """``torch.onnx.export`` (the ``torch.export`` based exporter), batch size dynamic."""
    import importlib.util

    missing = [m for m in ("onnx", "onnxscript") if importlib.util.find_spec(m) is None]
    if missing:
        raise ImportError(
            f"format 'onnx' needs {missing}: pip install -e '.[export]' (or format torchscript)"
        )
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # "torchvision is not installed" notes of the registry
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(
                net,
                (example,),
                str(out),
                input_names=["observation"],
                output_names=["action"],
                dynamic_shapes=({0: torch.export.Dim("batch")},),
                dynamo=True,
                external_data=False,
                verbose=False,
            )
    finally:
        quiet.setLevel(level)
