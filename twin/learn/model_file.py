"""The model file, read without torch: ``model.json`` (format, spec, normalisation, training bearing,
card) beside ``model.safetensors`` (the weights).

:func:`read_model_file` validates the sidecar and returns the weights as numpy arrays, which is all the
fused inference pass (:mod:`twin.learn.fast`) needs; :func:`twin.learn.model.load_model` builds the
torch model from the same :class:`ModelFile`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.learn.checkpoint import load_arrays
from twin.learn.config import ModelSpec

#: the ``format`` of a model file's JSON sidecar
FORMAT = "bearing-twin-gnn-v1"


@dataclass(frozen=True)
class Normalization:
    """Feature and target scales (SI), measured on the training data and stored with the weights.

    Vector quantities use zero mean and one isotropic scale per group (x and y share it), so a
    purely vertical training load does not make the x scale degenerate.
    """

    node_mean: tuple[float, ...]
    node_std: tuple[float, ...]
    edge_mean: tuple[float, ...]
    edge_std: tuple[float, ...]
    #: N, RMS of a contact force component (mlp decoder target scale)
    edge_force_scale: float
    #: N, mean load of a loaded contact (power decoder prefactor Q_s)
    load_scale: float
    #: N, net-force scale per node type (roller: load_scale, since its truth is zero; rings: RMS)
    node_force_scale: tuple[float, float, float]
    #: N, RMS of what the linear ground fit leaves unexplained, per node type (scale of the learned residual)
    ground_scale: tuple[float, float, float]
    #: least-squares ground force of each ring, F = [x, y, vx, vy] @ W: inner W (4x2) then outer W, row-major
    ground_coeffs: tuple[float, ...]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalization:
        """The statistics of a model file's ``normalization`` entry; TwinError if missing or not positive."""
        try:
            vals = {f.name: d[f.name] for f in fields(cls)}
            out = cls(**{k: tuple(float(x) for x in v) if isinstance(v, list) else float(v) for k, v in vals.items()})
        except (KeyError, TypeError, ValueError) as exc:
            raise TwinError(f"bad normalisation statistics in model file: {exc}") from exc
        flat = [*out.node_std, *out.edge_std, out.edge_force_scale, out.load_scale, *out.node_force_scale,
                *out.ground_scale]
        if not all(math.isfinite(v) and v > 0 for v in flat):
            raise TwinError("bad normalisation statistics in model file: scales must be finite and > 0")
        if len(out.ground_coeffs) != 16 or not all(math.isfinite(v) for v in out.ground_coeffs):
            raise TwinError("bad normalisation statistics in model file: ground_coeffs must be 16 finite numbers")
        return out


@dataclass(frozen=True)
class ModelFile:
    """A validated model file: its sidecar, architecture, statistics, training bearing and weights (numpy)."""

    path: Path
    meta: dict[str, Any]
    spec: ModelSpec
    norm: Normalization
    base_config: BearingConfig
    #: the state dict's tensors by name, as in ``model.safetensors``
    weights: dict[str, np.ndarray]


def read_model_file(path: str | Path) -> ModelFile:
    """The model file of a directory (or its .json / .safetensors); TwinError if missing, bad or corrupted."""
    weights, meta = load_arrays(path, stem="model")
    if meta.get("format") != FORMAT:
        raise TwinError(f"{path}: not a {FORMAT} model file (format {meta.get('format')!r})")
    try:
        spec = ModelSpec.from_dict(meta["spec"])
        norm = Normalization.from_dict(meta["normalization"])
        base = BearingConfig.from_dict(meta["base_config"])
    except KeyError as exc:
        raise TwinError(f"{path}: model file lacks {exc}") from exc
    return ModelFile(Path(path), meta, spec, norm, base, weights)
