"""The bearing graph: Z rollers + inner ring + outer ring, 4Z directed roller-ring edges.

The topology depends only on Z, so a batch of B samples of one bearing is stored densely as
``(B, N, F)`` node and ``(B, E, F)`` edge tensors that share one sender/receiver index list; message
passing gathers and scatters along dimension 1 (no per-sample Python loop, no graph flattening).

Nodes: ``0 .. Z-1`` rollers, ``Z`` inner ring, ``Z+1`` outer ring. Edges come in four blocks of Z
(``k = block * Z + j`` for roller j): roller->inner, inner->roller, roller->outer, outer->roller;
the reverse of an edge is in the partner block (0<->1, 2<->3).

Roller j sits at angle psi_j along e_j = (cos psi_j, sin psi_j). At rest psi_j = -90 deg + 360 deg j / Z
(:meth:`BearingConfig.roller_angles`); a turning bearing carries its rollers round with the cage, so each
sample has its own angles (n, Z) and hence its own contact directions: the normals are per sample,
``(B, E, 2)``. Only the directions change with the angles, not the connectivity.

Feature sets (all SI, computed in float64):

* ``paper`` -- node: ring centre position (m) and velocity (m/s), zero for rollers; external force
  (N) on the outer ring only; one-hot type (roller, inner ring, outer ring). Edge: the 2D vector from
  the sender's point to the receiver's point, where a ring's point is its raceway point
  ``x_ring + r_ring e_j`` (along the roller's direction, from the ring's own centre) and a roller's
  point is its centre; plus the vector's length.
* ``improved`` -- same nodes; edge: the radial overlap of the contact in the edge's own frame
  (positive = compressed), ``D/2 - (c_j - p_in) . e_j - c_r/2`` for an inner-ring contact and
  ``D/2 + (c_j - p_out) . e_j - c_r/2`` for an outer-ring one (c_j the roller centre, p the raceway
  point), divided by :data:`twin.learn.config.OVERLAP_SCALE`, and its positive part. It is a scalar invariant of the
  contact, the same for any Z and any load direction, which is what lets one model serve every Z,
  and it does not change when the whole bearing (rings, load and rollers) is turned.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from twin.config import BearingConfig
from twin.errors import TwinError
from twin.learn.config import FEATURE_SETS, NODE_FEATURES, OVERLAP_SCALE


@dataclass(frozen=True)
class Topology:
    """Fixed connectivity of the Z-roller bearing graph (numpy int64 / float64 arrays of length E)."""

    n_rollers: int
    senders: np.ndarray
    receivers: np.ndarray
    roller: np.ndarray  # roller index j of each edge
    reverse: np.ndarray  # index of the same pair in the opposite direction
    #: +1 where the sender pushes the receiver along +e_j (inner->roller, roller->outer), else -1
    normal_sign: np.ndarray
    node_type: np.ndarray  # (N,) 0 roller, 1 inner ring, 2 outer ring

    def index(self, name: str) -> torch.Tensor:
        """One of the integer arrays as a cached torch tensor (the model indexes with them every call)."""
        cache = self.__dict__.setdefault("_tensors", {})
        if name not in cache:
            with torch.inference_mode(False):  # a normal tensor even when first asked for during inference
                cache[name] = torch.as_tensor(getattr(self, name))
        return cache[name]

    @property
    def n_nodes(self) -> int:
        """N = Z + 2 nodes (rollers, inner ring, outer ring)."""
        return self.n_rollers + 2

    @property
    def n_edges(self) -> int:
        """E = 4 Z directed roller-ring edges."""
        return 4 * self.n_rollers

    @property
    def inner(self) -> int:
        """Node index of the inner ring (Z)."""
        return self.n_rollers

    @property
    def outer(self) -> int:
        """Node index of the outer ring (Z + 1)."""
        return self.n_rollers + 1


@lru_cache(maxsize=64)
def topology(n_rollers: int) -> Topology:
    """The (cached) graph connectivity of a Z-roller bearing; TwinError for Z < 3."""
    z = int(n_rollers)
    if z < 3:
        raise TwinError(f"a bearing graph needs at least 3 rollers, got {z}")
    j = np.arange(z)
    ir = np.full(z, z)
    orr = np.full(z, z + 1)
    senders = np.concatenate([j, ir, j, orr])
    receivers = np.concatenate([ir, j, orr, j])
    reverse = np.concatenate([j + z, j, j + 3 * z, j + 2 * z])
    sign = np.concatenate([-np.ones(z), np.ones(z), np.ones(z), -np.ones(z)])
    node_type = np.concatenate([np.zeros(z, dtype=np.int64), [1, 2]])
    return Topology(z, senders, receivers, np.tile(j, 4), reverse, sign, node_type)


@dataclass
class GraphBatch:
    """B graphs of one bearing; float64 features (normalised later, inside the model)."""

    topo: Topology
    nodes: torch.Tensor  # (B, N, 9)
    edges: torch.Tensor  # (B, E, F_e)
    overlap: torch.Tensor  # (B, E) per-contact radial overlap / OVERLAP_SCALE (signed)
    #: (B, E, 2) unit direction of the force of sender on receiver, sign * e_j of each sample (with the
    #: default angles one (E, 2) array expanded over B, no copy)
    normals: torch.Tensor
    f_ext: torch.Tensor  # (B, 2) N

    def __len__(self) -> int:
        """B, the number of graphs."""
        return self.nodes.shape[0]

    def slice(self, lo: int, hi: int) -> GraphBatch:
        """Graphs ``lo`` to ``hi - 1`` of the batch (views, no copy)."""
        return GraphBatch(self.topo, self.nodes[lo:hi], self.edges[lo:hi], self.overlap[lo:hi], self.normals[lo:hi],
                          self.f_ext[lo:hi])


def _as_state(name: str, a: np.ndarray | torch.Tensor, n: int | None) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(a, dtype=np.float64) if not isinstance(a, torch.Tensor) else a,
                        dtype=torch.float64)
    if t.ndim != 2 or t.shape[1] != 2 or (n is not None and t.shape[0] != n):
        want = "(n, 2)" if n is None else f"({n}, 2)"
        raise TwinError(f"{name} must have shape {want}, got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise TwinError(f"{name} contains NaN or inf")
    return t


def _as_angles(a: np.ndarray | torch.Tensor, n: int, z: int) -> torch.Tensor:
    """Roller angles as a float64 (n, Z) tensor in rad; TwinError for another shape or NaN/inf."""
    t = torch.as_tensor(np.asarray(a, dtype=np.float64) if not isinstance(a, torch.Tensor) else a,
                        dtype=torch.float64)
    if t.shape != (n, z):
        raise TwinError(f"roller_angles must have shape ({n}, {z}) (samples, rollers), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise TwinError("roller_angles contains NaN or inf")
    return t


def contact_directions(cfg: BearingConfig, n: int, roller_angles: np.ndarray | torch.Tensor | None = None
                       ) -> torch.Tensor:
    """Unit vectors e_j (n, Z, 2) of ``n`` samples: from ``roller_angles`` (n, Z) rad, or with None the
    configuration's psi_j0 (:meth:`BearingConfig.roller_angles`) for every sample (one (Z, 2) array,
    expanded without copying)."""
    z = cfg.n_rollers
    if roller_angles is None:
        ang = torch.as_tensor(cfg.roller_angles(), dtype=torch.float64)
        return torch.stack([torch.cos(ang), torch.sin(ang)], dim=-1).expand(n, z, 2)
    ang = _as_angles(roller_angles, n, z)
    return torch.stack([torch.cos(ang), torch.sin(ang)], dim=-1)


def build_graph(cfg: BearingConfig, ir_pos: np.ndarray | torch.Tensor, ir_vel: np.ndarray | torch.Tensor,
                or_pos: np.ndarray | torch.Tensor, or_vel: np.ndarray | torch.Tensor,
                f_ext: np.ndarray | torch.Tensor, feature_set: str = "improved",
                roller_angles: np.ndarray | torch.Tensor | None = None) -> GraphBatch:
    """Graphs for n samples of the bearing ``cfg``.

    Each state array is (n, 2) in SI units (m, m/s, N); ``roller_angles`` (n, Z) are the rollers' angles
    psi_j of each sample in rad (a turning bearing's ``Trajectory.roller_angles``), None for the
    configuration's psi_j0 in every sample (the stationary bearing). Everything is vectorised over the
    samples; the normals are (n, E, 2). The geometry is the healthy bearing's: ``cfg.defects`` are not
    used (a model of the healthy bearing predicts the healthy loads). TwinError for bad shapes or NaN/inf.
    """
    if feature_set not in FEATURE_SETS:
        raise TwinError(f"unknown feature set {feature_set!r}; choose one of {', '.join(FEATURE_SETS)}")
    xi = _as_state("ir_pos", ir_pos, None)
    n = xi.shape[0]
    vi = _as_state("ir_vel", ir_vel, n)
    xo = _as_state("or_pos", or_pos, n)
    vo = _as_state("or_vel", or_vel, n)
    fe = _as_state("f_ext", f_ext, n)
    topo = topology(cfg.n_rollers)
    z = topo.n_rollers
    e = contact_directions(cfg, n, roller_angles)  # (n, Z, 2)

    nodes = torch.zeros(n, z + 2, NODE_FEATURES, dtype=torch.float64)
    nodes[:, z, 0:2], nodes[:, z, 2:4] = xi, vi
    nodes[:, z + 1, 0:2], nodes[:, z + 1, 2:4], nodes[:, z + 1, 4:6] = xo, vo, fe
    nodes[:, torch.arange(z + 2), 6 + torch.as_tensor(topo.node_type)] = 1.0

    # Overlap of roller surface and raceway along e_j, each contact taking half the clearance:
    # D/2 - v_in . e_j = D/2 + v_out . e_j = (x_IR - x_OR) . e_j / 2, evaluated in the cancellation-free form.
    ov = 0.5 * (((xi - xo)[:, None, :] * e).sum(-1) - cfg.clearance)  # (n, Z)
    overlap = torch.cat([ov, ov, ov, ov], dim=1) / OVERLAP_SCALE  # (n, E)

    if feature_set == "paper":
        p_in = xi[:, None, :] + cfg.inner_race_radius * e  # (n, Z, 2) raceway points
        p_out = xo[:, None, :] + cfg.outer_race_radius * e
        centre = 0.5 * (p_in + p_out)
        v_in = centre - p_in  # raceway point -> roller centre
        v_out = centre - p_out
        # sender point -> receiver point: roller->ring is -v, ring->roller is +v
        vec = torch.cat([-v_in, v_in, -v_out, v_out], dim=1)
        edges = torch.cat([vec, torch.linalg.vector_norm(vec, dim=-1, keepdim=True)], dim=-1)
    else:
        edges = torch.stack([overlap, torch.clamp(overlap, min=0.0)], dim=-1)
    sign = torch.as_tensor(topo.normal_sign)[:, None]  # (E, 1)
    if roller_angles is None:  # one (E, 2) array for every sample
        e0 = contact_directions(cfg, 1)[0]
        normals = (sign * e0[torch.as_tensor(topo.roller)]).expand(n, topo.n_edges, 2)
    else:
        normals = sign * e[:, torch.as_tensor(topo.roller)]  # (n, E, 2)
    return GraphBatch(topo=topo, nodes=nodes, edges=edges, overlap=overlap, normals=normals, f_ext=fe)


def edge_targets(topo: Topology, contact_forces: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Force of sender on receiver (B, E, 2) from ``contact_forces`` (B, Z, 2), the force of roller j
    on the outer ring: roller->inner -C, inner->roller +C, roller->outer +C, outer->roller -C."""
    c = torch.as_tensor(contact_forces, dtype=torch.float64)
    return torch.cat([-c, c, c, -c], dim=1)


def node_targets(topo: Topology, ir_force: np.ndarray | torch.Tensor,
                 or_force: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Net force per node (B, N, 2): zero for the massless rollers, m a for the rings."""
    fi = torch.as_tensor(ir_force, dtype=torch.float64)
    out = torch.zeros(fi.shape[0], topo.n_nodes, 2, dtype=torch.float64)
    out[:, topo.inner] = fi
    out[:, topo.outer] = torch.as_tensor(or_force, dtype=torch.float64)
    return out
