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
from scipy.sparse.csgraph import connected_components

# lambda_2 at or below this is treated as a disconnected graph (rounding of eigvalsh).
DISCONNECTED = 1e-9


def pairwise_distances(positions: np.ndarray) -> np.ndarray:
    """(N, N) distances between positions (N, 2)."""
    delta = positions[:, None, :] - positions[None, :, :]
    return np.sqrt(np.einsum("ijk,ijk->ij", delta, delta))


def min_distance(positions: np.ndarray) -> float:
    """The smallest distance between two of the positions (N, 2); inf for one robot."""
    n = positions.shape[0]
    if n < 2:
        return float("inf")
    d = pairwise_distances(positions)
    return float(d[np.triu_indices(n, 1)].min())


def weights(distances: np.ndarray, comm_range: float) -> np.ndarray:
    """The adjacency (N, N) of a graph whose links have the given lengths (N, N); zero
    diagonal. Nonincreasing in every length."""
    d = distances
    sigma = comm_range**4 / np.log(2.0)
    inside = np.minimum(d, comm_range)  # keeps exp finite where the weight is 0 anyway
    a = np.where(d <= comm_range, np.expm1((comm_range**2 - inside**2) ** 2 / sigma), 0.0)
    np.fill_diagonal(a, 0.0)
    return a


def adjacency(
    positions: np.ndarray, comm_range: float, margins: np.ndarray | float = 0.0
) -> np.ndarray:
    """Weighted adjacency A (N, N) at distances d_ij + margins_ij."""
    return weights(pairwise_distances(positions) + margins, comm_range)


def laplacian_lambda2(A: np.ndarray) -> float:
    """lambda_2 of the Laplacian D - A of a weighted adjacency (N, N); 0 for one robot."""
    if A.shape[0] < 2:
        return 0.0
    return float(np.linalg.eigvalsh(np.diag(A.sum(axis=1)) - A)[1])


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


def algebraic_connectivity(
    positions: np.ndarray, comm_range: float, margins: np.ndarray | float = 0.0
) -> float:
    """lambda_2 alone (N, 2) -> float; 0 for a single robot."""
    return laplacian_lambda2(adjacency(positions, comm_range, margins))


def closest_pair_between_components(
    positions: np.ndarray, adjacency_matrix: np.ndarray
) -> tuple[int, int]:
    """The closest two robots that lie in different connected components."""
    _, labels = connected_components(adjacency_matrix > 0, directed=False)
    d = pairwise_distances(positions)
    d = np.where(labels[:, None] != labels[None, :], d, np.inf)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    return int(i), int(j)
