"""Geometry of a team, pure and with no safetrack imports: distances between positions, the
weighted adjacency of the communication graph (reference 2.7) and its algebraic
connectivity lambda_2. The configuration's checks, the safety filter, the metrics and the
figures all use it.

Weighted adjacency of the paper's section IV-B, evaluated at a (possibly inflated)
distance d' = d + m: a_ij = exp((r_c^2 - d'^2)^2 / sigma) - 1 if d' <= r_c, else 0, with
sigma = r_c^4 / ln 2, so that 0 <= a_ij <= 1, a_ij = 1 at d' = 0 and the weight falls
smoothly (with zero slope) to 0 at r_c.
"""

from __future__ import annotations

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
