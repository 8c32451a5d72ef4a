r"""Algebraic connectivity of the communication graph and its gradient (reference 2.7).

Weighted adjacency of the paper's section IV-B, evaluated at a (possibly inflated)
distance :math:`d'_{ij} = d_{ij} + m_{ij}`:

.. math:: a_{ij} = \exp\big((r_c^2 - d'^2_{ij})^2 / \sigma\big) - 1 \ \text{if } d'_{ij} \le r_c,
          \text{ else } 0, \qquad \sigma = r_c^4 / \ln 2,

so that :math:`0 \le a_{ij} \le 1`, :math:`a_{ij} = 1` at :math:`d' = 0` and the weight falls
smoothly (with zero slope) to 0 at :math:`r_c`. With :math:`L = D - A`, :math:`\lambda_2(L)`
and its unit eigenvector :math:`v_2`,

.. math:: \beta_i = \frac{\partial \lambda_2}{\partial p_i}
          = \sum_j \frac{\partial a_{ij}}{\partial p_i} (v_{2,i} - v_{2,j})^2,

valid where :math:`\lambda_2` is a simple eigenvalue; the margins m are held constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The graph's geometry lives in the leaf safetrack.geometry (the configuration checks it
# too); its names stay importable from here, beside the gradient the filter needs.
from safetrack.geometry import (  # noqa: F401
    DISCONNECTED,
    adjacency,
    algebraic_connectivity,
    closest_pair_between_components,
    laplacian_lambda2,
    min_distance,
    pairwise_distances,
)


@dataclass(frozen=True)
class Connectivity:
    """lambda_2, its unit eigenvector v2 (N,), the adjacency A (N, N) and beta (N, 2)."""

    lambda2: float
    v2: np.ndarray
    adjacency: np.ndarray
    beta: np.ndarray


def connectivity(
    positions: np.ndarray, comm_range: float, margins: np.ndarray | float = 0.0
) -> Connectivity:
    """lambda_2 of the graph at positions (N, 2), and its gradient beta (N, 2)."""
    n = positions.shape[0]
    A = adjacency(positions, comm_range, margins)
    if n < 2:
        return Connectivity(0.0, np.ones(n), A, np.zeros((n, 2)))
    L = np.diag(A.sum(axis=1)) - A
    values, vectors = np.linalg.eigh(L)
    lambda2, v2 = float(values[1]), vectors[:, 1]
    # d a_ij / d p_i = da/dd' * (p_i - p_j) / d_ij,  da/dd' = -4 d' (r^2 - d'^2) e^g / sigma
    delta = positions[:, None, :] - positions[None, :, :]
    d = np.sqrt(np.einsum("ijk,ijk->ij", delta, delta))
    d_inflated = d + margins
    sigma = comm_range**4 / np.log(2.0)
    inside = (d_inflated <= comm_range) & (d > 0)
    g = (comm_range**2 - np.minimum(d_inflated, comm_range) ** 2) ** 2 / sigma
    da_dd = np.where(
        inside, -4.0 * d_inflated * (comm_range**2 - d_inflated**2) * np.exp(g) / sigma, 0.0
    )
    unit = np.divide(delta, d[..., None], out=np.zeros_like(delta), where=d[..., None] > 0)
    gap = (v2[:, None] - v2[None, :]) ** 2
    beta = np.einsum("ij,ijk->ik", da_dd * gap, unit)
    return Connectivity(lambda2, v2, A, beta)
