"""The learned bearing model around the graph network: normalisation, decoders, model files.

:class:`LearnedBearingModel` normalises graph features (statistics stored in the checkpoint), runs
:class:`~twin.learn.network.EncodeProcessDecode` and turns its outputs into forces in N:

* ``decoder="mlp"`` (the paper): a free 2D contact force per edge (with the frame-invariant
  improved features: its normal and tangential components in the edge's frame) and a free 2D net
  force per node.
* ``decoder="power"`` (improved): the contact force of an edge is a non-negative normal load along
  the contact normal, ``Q = Q_s exp(h) max(s, 0)^p`` with ``s`` the edge's overlap feature, ``h`` the
  edge decoder output (a log-space correction) and ``p`` a learned exponent, so there is no force
  without overlap and loads extrapolate as a power law instead of an MLP's flat tail. A ring's net
  force is the sum of its incoming contact forces plus a learned ground term (linear in the node
  features, a spring-damper fitted by least squares on the training data, plus the node decoder's
  residual scaled to what that fit leaves unexplained) plus the external force, so load steps and
  transients show up in the ring forces.

Both enforce Newton's third law by averaging each edge with its reverse (the two directions of a
pair give opposite forces). The inference API around it is :class:`twin.learn.estimator.BearingEstimator`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.learn.checkpoint import save_checkpoint
from twin.learn.config import NODE_FEATURES, ModelSpec
from twin.learn.graph import GraphBatch, Topology
from twin.learn.model_file import FORMAT, ModelFile, Normalization, read_model_file
from twin.learn.network import EncodeProcessDecode


def _rms(x: torch.Tensor, floor: float) -> float:
    """Root mean square of ``x``, at least ``floor``."""
    v = float(torch.sqrt(torch.mean(x.double() ** 2))) if x.numel() else 0.0
    return v if v > floor else floor


def fit_normalization(samples: list[tuple[GraphBatch, torch.Tensor, torch.Tensor]]) -> Normalization:
    """Normalisation statistics pooled over training graphs of any mix of Z and their targets.

    ``samples`` holds one (graphs, edge forces (B, E, 2) N, node forces (B, N, 2) N) per roller count.
    """
    rings, edges, loads, edge_f = [], [], [], []
    # per ring type (1 inner, 2 outer): net forces, ground forces and [x, y, vx, vy]
    node_f: dict[int, list[torch.Tensor]] = {1: [], 2: []}
    ground_f: dict[int, list[torch.Tensor]] = {1: [], 2: []}
    ring_state: dict[int, list[torch.Tensor]] = {1: [], 2: []}
    for g, ef, nf in samples:
        topo = g.topo
        rings.append(g.nodes[:, topo.n_rollers:, :].reshape(-1, NODE_FEATURES))
        edges.append(g.edges.reshape(-1, g.edges.shape[-1]))
        q = (ef * g.normals).sum(-1)
        loads.append(q[q > 0])
        edge_f.append(ef.reshape(-1, 2))
        ground = nf - _incoming(topo, ef)
        ground[:, topo.outer] -= g.f_ext
        nt = torch.as_tensor(topo.node_type)
        for t in (1, 2):
            node_f[t].append(nf[:, nt == t].reshape(-1, 2))
            ground_f[t].append(ground[:, nt == t].reshape(-1, 2))
            ring_state[t].append(g.nodes[:, nt == t, 0:4].reshape(-1, 4))
    r, e, q = torch.cat(rings), torch.cat(edges), torch.cat(loads)
    node_std = [1.0] * NODE_FEATURES
    for lo, floor in ((0, 1e-9), (2, 1e-9), (4, 1e-6)):
        s = _rms(r[:, lo:lo + 2], floor)
        node_std[lo:lo + 2] = [s, s]
    if e.shape[-1] == 3:  # paper: vector (isotropic, zero mean) + length
        vs = _rms(e[:, 0:2], 1e-12)
        edge_mean, edge_std = [0.0, 0.0, float(e[:, 2].mean())], [vs, vs, max(float(e[:, 2].std()), 1e-12)]
    else:  # improved: overlap / OVERLAP_SCALE is O(1) already; scale it to unit RMS
        s = _rms(e[:, 0], 1e-6)
        edge_mean, edge_std = [0.0, 0.0], [s, s]
    load_scale = float(q.mean()) if q.numel() else 1.0
    nfs = [load_scale] + [_rms(torch.cat(node_f[t]), 1e-3) for t in (1, 2)]
    coeffs, gs = [], [load_scale]
    for t in (1, 2):  # linear spring-damper per ring, least squares on physically scaled columns
        a, b = torch.cat(ring_state[t]), torch.cat(ground_f[t])
        col = torch.tensor([node_std[0]] * 2 + [node_std[2]] * 2, dtype=torch.float64)
        w = torch.linalg.lstsq(a / col, b).solution / col[:, None]
        coeffs += w.flatten().tolist()
        gs.append(_rms(b - a @ w, 1e-3 * _rms(b, 1.0)))
    return Normalization((0.0,) * NODE_FEATURES, tuple(node_std), tuple(edge_mean), tuple(edge_std),
                         _rms(torch.cat(edge_f), 1e-3), load_scale, (nfs[0], nfs[1], nfs[2]), (gs[0], gs[1], gs[2]),
                         tuple(coeffs))


def _incoming(topo: Topology, edge_force: torch.Tensor) -> torch.Tensor:
    """Sum of the forces on each node from its incoming edges, (B, N, 2)."""
    out = edge_force.new_zeros(edge_force.shape[0], topo.n_nodes, 2)
    return out.index_add_(1, topo.index("receivers"), edge_force)


@dataclass
class ModelOutput:
    """What :class:`LearnedBearingModel` returns for a batch of B graphs (forces in N)."""

    edge_forces: torch.Tensor  # (B, E, 2) N, force of sender on receiver
    node_forces: torch.Tensor  # (B, N, 2) N, net force
    #: (B, E) N, normal load of each contact (power decoder) or the normal component (mlp)
    edge_loads: torch.Tensor
    #: (B, E) natural log of the normal load where the overlap is positive (power decoder), else None
    log_loads: torch.Tensor | None


class LearnedBearingModel(nn.Module):
    """The GNN between normalised graph features and forces in N (decoder per :class:`ModelSpec`)."""

    def __init__(self, spec: ModelSpec, norm: Normalization):
        super().__init__()
        self.spec, self.norm = spec, norm
        power = spec.decoder == "power"
        self.gnn = EncodeProcessDecode(spec.network())
        if power:
            self.exponent = nn.Parameter(torch.tensor(1.0))
            nn.init.zeros_(self.gnn.node_decoder[-1].weight)  # the ground residual starts at zero
            nn.init.zeros_(self.gnn.node_decoder[-1].bias)
        f64 = torch.float64
        self.register_buffer("node_mean", torch.tensor(norm.node_mean, dtype=f64), persistent=False)
        self.register_buffer("node_std", torch.tensor(norm.node_std, dtype=f64), persistent=False)
        self.register_buffer("edge_mean", torch.tensor(norm.edge_mean, dtype=f64), persistent=False)
        self.register_buffer("edge_std", torch.tensor(norm.edge_std, dtype=f64), persistent=False)
        self.register_buffer("node_force_scale", torch.tensor(norm.node_force_scale), persistent=False)
        self.register_buffer("ground_scale", torch.tensor(norm.ground_scale), persistent=False)
        self.register_buffer("ground_coeffs", torch.tensor(norm.ground_coeffs, dtype=f64).reshape(2, 4, 2),
                             persistent=False)

    def forward(self, g: GraphBatch) -> ModelOutput:
        """Edge forces (B, E, 2), node forces (B, N, 2), edge loads (B, E) in N for the graphs ``g``."""
        topo = g.topo
        senders, receivers = topo.index("senders"), topo.index("receivers")
        reverse, node_type = topo.index("reverse"), topo.index("node_type")
        x = ((g.nodes - self.node_mean) / self.node_std).float()
        e = ((g.edges - self.edge_mean) / self.edge_std).float()
        edge_out, node_out, _ = self.gnn(x, e, senders, receivers)
        normals = g.normals.float()  # (B, E, 2), per sample: the rollers turn with the cage
        if self.spec.decoder == "mlp":
            f = edge_out * self.norm.edge_force_scale
            if self.spec.feature_set == "improved":  # frame-invariant features: decode in the edge's frame
                tangents = torch.stack([-normals[..., 1], normals[..., 0]], dim=-1)  # (B, E, 2)
                f = f[..., 0:1] * normals + f[..., 1:2] * tangents
            f = 0.5 * (f - f[:, reverse])  # third law: f(s->r) = -f(r->s)
            node_forces = node_out * self.node_force_scale[node_type][:, None]
            return ModelOutput(f, node_forces, (f * normals).sum(-1), None)
        s = g.overlap.float()
        loaded = s > 0
        log_s = torch.log(torch.where(loaded, s, torch.ones_like(s)))
        log_q = math.log(self.norm.load_scale) + edge_out[..., 0] + self.exponent * log_s
        q = torch.where(loaded, torch.exp(log_q), torch.zeros_like(log_q))
        q = 0.5 * (q + q[:, reverse])  # both directions of a pair carry the same normal load
        log_loads = torch.log(torch.where(loaded, q, torch.ones_like(q)))
        f = q[..., None] * normals
        # ground: fitted linear spring-damper of each ring (float64) plus the learned residual
        z = topo.n_rollers
        lin = torch.einsum("brk,rkc->brc", g.nodes[:, z:, 0:4], self.ground_coeffs).float()
        node_forces = _incoming(topo, f)
        residual = node_out[:, z:] * self.ground_scale[1:][:, None]
        node_forces[:, z:] = node_forces[:, z:] + lin + residual
        node_forces[:, topo.outer] = node_forces[:, topo.outer] + g.f_ext.float()
        return ModelOutput(f, node_forces, q, log_loads)


def roller_outputs(topo: Topology, out: ModelOutput, normals: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-roller readout of a model output (N): contact force on the outer ring (B, Z, 2), roller
    load (B, Z) along e_j, inner-ring and outer-ring net force (B, 2) each; ``normals`` is the graphs'
    (B, E, 2) (:attr:`GraphBatch.normals`).

    The contact force averages the roller's two contacts (roller->outer and minus roller->inner).
    """
    z = topo.n_rollers
    f = out.edge_forces
    contact = 0.5 * (f[:, 2 * z:3 * z] - f[:, 0:z])  # roller->outer, minus roller->inner
    loads = (contact * normals[:, 2 * z:3 * z].to(contact.dtype)).sum(-1)
    return contact, loads, out.node_forces[:, topo.inner], out.node_forces[:, topo.outer]


def save_model(model: LearnedBearingModel, directory: str | Path, base_config: BearingConfig,
               card: dict[str, Any]) -> Path:
    """Write ``model.safetensors`` + ``model.json`` (spec, normalisation, bearing, card) to ``directory``."""
    meta = {"format": FORMAT, "spec": asdict(model.spec), "normalization": asdict(model.norm),
            "base_config": base_config.to_dict(), "card": card}
    return save_checkpoint(directory, model.state_dict(), meta, stem="model")


def load_model(path: str | Path) -> tuple[LearnedBearingModel, dict[str, Any]]:
    """The model (eval mode) and its JSON sidecar from a model directory; TwinError if bad or corrupted."""
    f = read_model_file(path)
    return model_from(f), f.meta


def model_from(f: ModelFile) -> LearnedBearingModel:
    """The torch model (eval mode) of a read model file; TwinError if its weights do not fit its spec."""
    model = LearnedBearingModel(f.spec, f.norm)
    try:
        model.load_state_dict({k: torch.from_numpy(v) for k, v in f.weights.items()}, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise TwinError(f"{f.path}: weights do not match the architecture in model.json: {first}") from exc
    model.eval()
    return model
