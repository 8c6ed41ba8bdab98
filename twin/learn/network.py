"""Encode-process-decode graph network (Battaglia et al. 2018; Sanchez-Gonzalez et al. 2020).

Works on dense batches of graphs that share one topology (see :mod:`twin.learn.graph`): node latents
``(B, N, L)``, edge latents ``(B, E, L)``, and one sender/receiver index list. Each processor block
follows PyG's vocabulary: ``message`` (edge update from edge, sender and receiver latents),
``aggregate`` (sum of incoming messages per receiver) and ``update`` (node update from node latent
and aggregate), both with residual connections; blocks do not share weights.
"""

from __future__ import annotations

import torch
from torch import nn

from twin.learn.config import LAYER_NORM_EPS, GNNConfig


def mlp(n_in: int, hidden: int, n_out: int, layers: int, layer_norm: bool) -> nn.Sequential:
    """An MLP ``(*, n_in) -> (*, n_out)`` with ``layers`` ReLU hidden layers, optionally LayerNorm-ed output."""
    mods: list[nn.Module] = []
    width = n_in
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.ReLU(inplace=True)]
        width = hidden
    mods.append(nn.Linear(width, n_out))
    if layer_norm:
        mods.append(nn.LayerNorm(n_out, eps=LAYER_NORM_EPS))
    return nn.Sequential(*mods)


class ProcessorBlock(nn.Module):
    """One message-passing block: edge update, sum aggregation, node update, both residual."""

    def __init__(self, c: GNNConfig):
        super().__init__()
        self.edge_mlp = mlp(3 * c.latent, c.hidden, c.latent, c.mlp_layers, layer_norm=True)
        self.node_mlp = mlp(2 * c.latent, c.hidden, c.latent, c.mlp_layers, layer_norm=True)

    def message(self, edges: torch.Tensor, nodes: torch.Tensor, senders: torch.Tensor,
                receivers: torch.Tensor) -> torch.Tensor:
        """Edge-latent increments (B, E, L) = edge_mlp([edge, sender, receiver]).

        The first layer is split so the sender and receiver parts are applied per node (N per graph)
        before gathering, not per edge (4Z), with no concat.
        """
        first = self.edge_mlp[0]
        n = edges.shape[-1]
        w = first.weight
        h = torch.addmm(first.bias, edges.reshape(-1, n), w[:, :n].t()).view(*edges.shape[:-1], -1)
        h = h + (nodes @ w[:, n:2 * n].t())[:, senders] + (nodes @ w[:, 2 * n:].t())[:, receivers]
        return self.edge_mlp[1:](h)

    @staticmethod
    def aggregate(messages: torch.Tensor, receivers: torch.Tensor, n_nodes: int) -> torch.Tensor:
        """Sum of incoming messages per node: (B, E, L) -> (B, N, L)."""
        out = messages.new_zeros(messages.shape[0], n_nodes, messages.shape[-1])
        return out.index_add_(1, receivers, messages)

    def update(self, nodes: torch.Tensor, aggregated: torch.Tensor) -> torch.Tensor:
        """node_mlp([node, aggregate]): (B, N, L) node-latent increments."""
        return self.node_mlp(torch.cat([nodes, aggregated], dim=-1))

    def forward(self, nodes: torch.Tensor, edges: torch.Tensor, senders: torch.Tensor,
                receivers: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Updated node latents (B, N, L) and edge latents (B, E, L)."""
        edges = edges + self.message(edges, nodes, senders, receivers)
        nodes = nodes + self.update(nodes, self.aggregate(edges, receivers, nodes.shape[1]))
        return nodes, edges


class EncodeProcessDecode(nn.Module):
    """Returns the per-edge and per-node decoder outputs and the final node latents."""

    def __init__(self, c: GNNConfig):
        super().__init__()
        self.config = c
        self.node_encoder = mlp(c.node_in, c.hidden, c.latent, c.mlp_layers, layer_norm=True)
        self.edge_encoder = mlp(c.edge_in, c.hidden, c.latent, c.mlp_layers, layer_norm=True)
        self.processor = nn.ModuleList(ProcessorBlock(c) for _ in range(c.blocks))
        self.edge_decoder = mlp(c.latent, c.hidden, c.edge_out, c.mlp_layers, layer_norm=False)
        self.node_decoder = mlp(c.latent, c.hidden, c.node_out, c.mlp_layers, layer_norm=False)

    def forward(self, nodes: torch.Tensor, edges: torch.Tensor, senders: torch.Tensor,
                receivers: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Edge outputs (B, E, edge_out), node outputs (B, N, node_out), final node latents (B, N, L)."""
        h_n = self.node_encoder(nodes)
        h_e = self.edge_encoder(edges)
        for block in self.processor:
            h_n, h_e = block(h_n, h_e, senders, receivers)
        return self.edge_decoder(h_e), self.node_decoder(h_n), h_n
