"""Typed configuration of the learning layer: feature sets, decoders, architecture and training runs.

Plain dataclasses with no torch import, so the command line shows every default from here
(one source for each) without loading the network.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from twin.errors import TwinError

#: edge feature sets of the bearing graph (see :mod:`twin.learn.graph`)
FEATURE_SETS = ("paper", "improved")
#: node features of the bearing graph (:mod:`twin.learn.graph`): pos (2), vel (2), f_ext (2), one-hot type (3)
NODE_FEATURES = 9
#: edge features per feature set
EDGE_FEATURES = {"paper": 3, "improved": 2}
#: characteristic contact overlap (m) that scales the improved edge features: about the per-contact
#: approach of the most loaded roller at 13 kN (8 um), so features stay O(1) from 0 to ~70 kN
OVERLAP_SCALE = 1.0e-5
#: epsilon of the network's LayerNorms (torch's default, stated so the fused pass uses the same)
LAYER_NORM_EPS = 1e-5
#: decoders of :class:`twin.learn.model.LearnedBearingModel`
DECODERS = ("mlp", "power")
#: F0 (N) of the training-Z trajectories held out for validation by default
DEFAULT_VAL_LOADS = (11000.0,)
#: (Z, F0 in N) of the evaluation's unseen configurations (never trained on), paper profile
GENERALISATION = ((12, 13000.0), (18, 13000.0), (15, 3000.0), (15, 30000.0))
#: (Z, F0 in N, shaft speed in rpm, run-up) of the evaluation's turning bearings, paper profile, never
#: trained on (Z = 15, and faster than the data set's rotating set, 0-3000 rpm): the shaft at a constant
#: speed, or with ``run-up`` linear from 0 at the first sample to that speed at the last
ROTATING = ((15, 13000.0, 4500.0, False), (15, 13000.0, 6000.0, True))


@dataclass(frozen=True)
class DiagnosisCase:
    """A damaged bearing the evaluation shows the diagnosis residual of (true minus predicted ring net
    force): Z = ``n_rollers`` under a constant downward ``load`` (N) at ``rpm``, with one dent of
    ``depth`` and arc ``length`` (m) on the ``kind`` raceway ("outer" or "inner") centred at ``angle``
    (rad, at t = 0 for the inner race, which turns with the shaft)."""

    name: str
    kind: str
    n_rollers: int = 15
    load: float = 13000.0
    rpm: float = 3000.0
    depth: float = 5.0e-6
    length: float = 1.0e-3
    angle: float = 1.5707963267948966  # top dead centre, in the loaded zone under a downward load


#: the diagnosis figures' cases: a 1 mm long, 5 um deep dent at the top of the outer race, and one on
#: the inner race (at the top at t = 0), 13 kN, 3000 rpm
DIAGNOSIS = (DiagnosisCase("outer_dent", "outer"), DiagnosisCase("inner_dent", "inner"))


@dataclass(frozen=True)
class GNNConfig:
    """Sizes of :class:`twin.learn.network.EncodeProcessDecode`: input/output features and latent, hidden,
    layer and block counts."""

    node_in: int
    edge_in: int
    latent: int = 64
    hidden: int = 64
    #: hidden layers per MLP
    mlp_layers: int = 2
    #: processor blocks M
    blocks: int = 2
    edge_out: int = 2
    node_out: int = 2


@dataclass(frozen=True)
class ModelSpec:
    """Architecture hyper-parameters (everything needed to rebuild the network)."""

    feature_set: str = "improved"
    decoder: str = "power"
    latent: int = 64
    hidden: int = 64
    mlp_layers: int = 2
    blocks: int = 2

    def __post_init__(self) -> None:
        if self.feature_set not in FEATURE_SETS:
            raise TwinError(f"unknown feature set {self.feature_set!r}; choose one of {', '.join(FEATURE_SETS)}")
        if self.decoder not in DECODERS:
            raise TwinError(f"unknown decoder {self.decoder!r}; choose one of {', '.join(DECODERS)}")
        if self.decoder == "power" and self.feature_set != "improved":
            raise TwinError("the power decoder needs the improved feature set (its gate is the edge overlap)")
        for name in ("latent", "hidden", "mlp_layers", "blocks"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise TwinError(f"{name} must be a positive integer, got {v!r}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelSpec:
        """The spec of a model file's ``spec`` entry; TwinError on unknown keys or bad values."""
        known = {f.name for f in fields(cls)}
        if not isinstance(d, dict) or set(d) - known:
            raise TwinError(f"bad model spec {d!r}; keys must be among {sorted(known)}")
        return cls(**d)

    def network(self) -> GNNConfig:
        """The sizes of the network this spec builds (one edge output for the power decoder's log-load)."""
        return GNNConfig(node_in=NODE_FEATURES, edge_in=EDGE_FEATURES[self.feature_set], latent=self.latent,
                         hidden=self.hidden, mlp_layers=self.mlp_layers, blocks=self.blocks,
                         edge_out=1 if self.decoder == "power" else 2, node_out=2)


@dataclass(frozen=True)
class AugmentSpec:
    """Extra training data, for the training roller counts only."""

    #: simulated trajectories per training Z, random profile, load F0 and direction
    trajectories: int = 0
    samples: int = 2500
    #: largest F0 (N); the paper profile doubles it
    max_load: float = 35000.0
    #: static states per training Z: outer ring at the origin, inner ring displaced, at rest
    static_states: int = 0
    #: largest inner-ring displacement of the static states (m)
    static_range: float = 1.0e-4
    seed: int = 1


@dataclass(frozen=True)
class LossWeights:
    """Weights of the training loss terms (dimensionless)."""

    #: squared log error of loaded contacts (power decoder): the relative error of every loaded roller
    log_load: float = 1.0
    #: squared edge force error / load scale (mlp decoder: class-balanced loaded/unloaded)
    edge: float = 1.0
    #: squared net force error per node / its scale
    node: float = 1.0


@dataclass(frozen=True)
class TrainConfig:
    """Every hyper-parameter of a run (written to RUN_DIR/config.json)."""

    data: str
    out: str
    model: ModelSpec = field(default_factory=ModelSpec)
    augment: AugmentSpec = field(default_factory=AugmentSpec)
    loss: LossWeights = field(default_factory=LossWeights)
    steps: int = 20000
    batch_size: int = 64
    lr: float = 1e-3
    lr_final: float = 1e-5
    seed: int = 0
    threads: int = 2
    #: F0 values (N) of the training-Z trajectories held out for validation
    val_loads: tuple[float, ...] = DEFAULT_VAL_LOADS
    #: train (and validate) on the data set's rotating set too, where it has one
    rotating: bool = True
    val_every: int = 1000
    val_samples: int = 3000
    checkpoint_every: int = 1000

    def to_dict(self) -> dict[str, Any]:
        """Every field as plain JSON-ready values (nested dataclasses as dicts)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """The config of a run's config.json; TwinError on unknown keys or bad values."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise TwinError(f"unknown training config key(s) {unknown}")
        d = dict(d)
        try:
            d["model"] = ModelSpec.from_dict(d.get("model", {}))
            d["augment"] = AugmentSpec(**d.get("augment", {}))
            d["loss"] = LossWeights(**d.get("loss", {}))
            d["val_loads"] = tuple(float(v) for v in d.get("val_loads", DEFAULT_VAL_LOADS))
            return cls(**d)
        except TypeError as exc:
            raise TwinError(f"bad training config: {exc}") from exc


