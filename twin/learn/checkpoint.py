"""Checkpoint files: safetensors for tensors plus a JSON sidecar for everything else.

No pickles anywhere: loading parses JSON and a safetensors header and never executes code from
the file. The sidecar records the SHA-256 of the tensor file, so a truncated or swapped file is
reported as corrupted instead of silently loading other weights.

A model directory holds ``model.safetensors`` + ``model.json``; a training run's resume state adds
``state.safetensors`` + ``state.json`` (optimizer moments, RNG states, step counter).
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from twin.errors import TwinError
from twin.hashing import sha256_file

if TYPE_CHECKING:
    import torch


def _atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def save_checkpoint(directory: str | Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any],
                    stem: str = "model") -> Path:
    """Write ``<stem>.safetensors`` and ``<stem>.json`` (meta plus the tensor file's SHA-256)."""
    from safetensors.torch import save_file

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    weights = d / f"{stem}.safetensors"
    tmp = weights.with_name(weights.name + ".tmp")
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, weights)
    meta = {**meta, "weights_file": weights.name, "weights_sha256": sha256_file(weights)}
    _atomic_write_text(d / f"{stem}.json", json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return d


def resolve_dir(path: str | Path, stem: str = "model") -> Path:
    """Accept a model directory, its ``.json`` or its ``.safetensors`` file."""
    p = Path(path)
    if p.suffix in (".json", ".safetensors"):
        p = p.parent
    if not p.is_dir():
        what = "resume checkpoint" if stem == "state" else "model"
        raise TwinError(f"{what} not found: {path} (expected a directory with {stem}.safetensors and {stem}.json)")
    return p


def read_meta(path: str | Path, stem: str = "model") -> tuple[Path, dict[str, Any]]:
    """The tensor file and the JSON sidecar of ``<stem>``, its SHA-256 checked; TwinError if missing or corrupted."""
    d = resolve_dir(path, stem)
    meta_path, weights = d / f"{stem}.json", d / f"{stem}.safetensors"
    for f in (meta_path, weights):
        if not f.is_file():
            raise TwinError(f"model file missing: {f}")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TwinError(f"{meta_path} is corrupted (not valid JSON): {exc}") from exc
    if not isinstance(meta, dict):
        raise TwinError(f"{meta_path} is corrupted: expected a JSON object")
    expected = meta.get("weights_sha256")
    if expected is not None and sha256_file(weights) != expected:
        raise TwinError(f"{weights} is corrupted: its SHA-256 does not match {meta_path.name}")
    return weights, meta


def load_arrays(path: str | Path, stem: str = "model") -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The tensors of ``<stem>`` as numpy arrays (no torch) and its JSON sidecar; the errors of :func:`read_meta`."""
    from safetensors.numpy import load_file

    weights, meta = read_meta(path, stem)
    return _parse(load_file, weights), meta


def load_checkpoint(path: str | Path, stem: str = "model") -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The tensors and JSON sidecar of ``<stem>``; TwinError if missing, corrupted or not safetensors."""
    from safetensors.torch import load_file

    weights, meta = read_meta(path, stem)
    return _parse(load_file, weights), meta


def _parse(load_file: Callable[[str], dict[str, Any]], weights: Path) -> dict[str, Any]:
    """``load_file(weights)``, a safetensors loader's errors as TwinError."""
    try:
        return load_file(str(weights))
    except Exception as exc:  # safetensors raises its own error types for bad headers
        raise TwinError(f"{weights} is corrupted (not a safetensors file): {exc}") from exc


def platform_info() -> dict[str, str]:
    """This machine's CPU model and library versions, for model cards (training is bit-reproducible on the same)."""
    import torch

    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu or platform.processor() or platform.machine(), "machine": platform.machine(),
            "python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__}


def optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Flatten an optimizer state dict into safetensors-compatible tensors and JSON."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, float]] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if hasattr(v, "detach"):  # a tensor
                tensors[f"optim.{pid}.{k}"] = v
            else:
                scalars.setdefault(str(pid), {})[k] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def restore_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    """Load into ``opt`` the state flattened by :func:`optimizer_tensors`; TwinError if it does not fit."""
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        if key.startswith("optim."):
            _, pid, name = key.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    for pid, st in meta.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(st)
    try:
        opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    except (KeyError, ValueError) as exc:
        raise TwinError(f"resume state does not match this optimizer: {exc}") from exc
