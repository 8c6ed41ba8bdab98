"""The residual a defect diagnosis reads: what the bearing does that the healthy-bearing twin does not explain.

With exact ring positions the twin's estimate of the outer ring's net force, set against the measured one
(m a from the ring's accelerometer), is the whole residual (:mod:`twin.monitor.diagnosis`). With noisy
probes the causal state estimator (:mod:`twin.physics.state_estimation`) places the rings where the healthy
contact law explains the measured force, so that term vanishes and the defect moves into the estimate's
offset from the probes: a roller losing load to a dent leaves the rings displaced by
Delta = x_true - x_est from where the healthy law puts them, and K (x_est - x_probe) ~ K (x_est - x_true) is
the contact force the dent takes away (K: the 2x2 tangent stiffness, :func:`twin.physics.contact.stiffness_matrix`).
The residual is the sum of both terms, each carrying the defect in one regime and ~0 in the other:

    r = m_OR a_OR(measured) - F_OR(twin)  +  K_block (rel_est - rel_probe)        (N, on the outer ring)

where rel = x_IR - x_OR. The probe term is linear in the probe noise (white, stationary) because K is held
over the block (its mean over the block's samples), so it adds neither the contact law's convexity bias nor a
noise level that pulses with the rollers, either of which would draw a false line at BPFO.
"""

from __future__ import annotations

import numpy as np

from twin.config import BearingConfig
from twin.physics.contact import contact_stiffness, unit_vectors


def block_stiffness(cfg: BearingConfig, rel_pos: np.ndarray, roller_angles: np.ndarray) -> np.ndarray:
    """Mean over a block of the 2x2 tangent contact stiffness (N/m) at the relative ring positions ``rel_pos``
    (n, 2) m and roller angles (n, Z) rad (healthy contact law: the twin's own model)."""
    e = unit_vectors(roller_angles)  # (n, Z, 2)
    delta = np.einsum("nk,nzk->nz", np.asarray(rel_pos), e) - cfg.clearance
    kt = contact_stiffness(delta, cfg.k_roller)
    return np.einsum("nz,nzi,nzj->ij", kt, e, e) / max(1, len(delta))


def outer_residual(cfg: BearingConfig, measured_or_acc: np.ndarray, estimated_or_force: np.ndarray,
                   probe_ir_pos: np.ndarray, probe_or_pos: np.ndarray, est_ir_pos: np.ndarray,
                   est_or_pos: np.ndarray, roller_angles: np.ndarray) -> np.ndarray:
    """The residual r (n, 2) N of one block on the outer ring (see the module): the measured net force
    m_OR a_OR minus the twin's, plus the block stiffness times the estimate's offset from the probes."""
    est_rel = np.asarray(est_ir_pos) - np.asarray(est_or_pos)
    probe_rel = np.asarray(probe_ir_pos) - np.asarray(probe_or_pos)
    k = block_stiffness(cfg, est_rel, roller_angles)
    return cfg.outer_mass * np.asarray(measured_or_acc) - np.asarray(estimated_or_force) + (est_rel - probe_rel) @ k.T

