"""The compiled form (numba) of consensus's per-neighbour linear algebra (reference 7.4).

With ``team.horizon`` every neighbour holds other bodies than the robot, so each round
takes each neighbour's pairs on the robots both hold (a Schur complement,
``consensus._schur``) and adds them into the robot's own at scattered rows. The matrices
are small (2R x 2R for the R robots near it, a few tens of rows), so numpy's per-call
cost, not arithmetic, set the time: a neighbour took some 25 numpy calls. Here the
gathering, the products and the scattered additions are one call each; the products are
BLAS gemm as numpy's, and the solve stays LAPACK's gesv, called from scipy (numba's own
``np.linalg.solve`` takes long to compile), so the results are numpy's bit for bit. The
formulas and the papers they come from are in :mod:`safetrack.team.consensus`; tests pin
the marginal to its definition (the inverse of the covariance's sub-block).

``cache=True`` keeps the compiled code beside the module: only the first use on a
machine compiles; a node loads it in its warm-up, before the clock starts
(``consensus.warm_up``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# A dropped direction of a novel pair with less information than this, relative to the
# pair's largest entry, is rounding noise: the pseudo-inverse cuts it.
PSEUDO_INVERSE_CUT = 1e-9


@njit(cache=True)
def gather(omega, vector, keep, drop, definite):
    """The blocks of a Schur complement of a symmetric pair (n, n), (n,) on the rows
    ``keep``, the rows ``drop`` marginalised out: (Omega_kk, q_k, Omega_dd, (Omega_dk |
    q_d)). Not ``definite`` (a novel pair): only the dropped rows with an entry take part
    (the others add nothing)."""
    k = keep.size
    marginal = np.empty((k, k))
    marginal_vector = np.empty(k)
    for a in range(k):
        marginal_vector[a] = vector[keep[a]]
        for b in range(k):
            marginal[a, b] = omega[keep[a], keep[b]]
    if not definite:
        informed = np.zeros(drop.size, dtype=np.bool_)
        for a in range(drop.size):
            for b in range(omega.shape[1]):
                if omega[drop[a], b] != 0.0:
                    informed[a] = True
                    break
        drop = drop[informed]
    d = drop.size
    block = np.empty((d, d))
    rhs = np.empty((d, k + 1))
    for a in range(d):
        for b in range(d):
            block[a, b] = omega[drop[a], drop[b]]
        for b in range(k):
            rhs[a, b] = omega[drop[a], keep[b]]
        rhs[a, k] = vector[drop[a]]
    return marginal, marginal_vector, block, rhs


@njit(cache=True)
def reduce(marginal, marginal_vector, rhs, gain, shift):
    """(Omega_kk - Omega_kd G, q_k - Omega_kd s), the matrix symmetrised (the two halves'
    rounding differs), with (G | s) = Omega_dd^+ (Omega_dk | q_d); in place of the first
    two."""
    k = marginal.shape[0]
    cross = np.ascontiguousarray(rhs[:, :k].T)  # Omega_kd
    update = cross @ np.ascontiguousarray(gain)
    update_vector = cross @ np.ascontiguousarray(shift)
    for a in range(k):
        marginal_vector[a] -= update_vector[a]
        for b in range(k):
            marginal[a, b] -= update[a, b]
    for a in range(k):
        for b in range(a + 1, k):
            mean = 0.5 * (marginal[a, b] + marginal[b, a])
            marginal[a, b] = mean
            marginal[b, a] = mean
    return marginal, marginal_vector


@njit(cache=True)
def pseudo_inverse(block, reference):
    """Omega_dd^+ of a symmetric block: the directions with eigenvalues above
    :data:`PSEUDO_INVERSE_CUT` times ``reference`` (the whole pair's largest entry: a
    dropped robot the readings hardly inform has a block of rounding noise, which must
    count as zero)."""
    values, vectors = np.linalg.eigh(block)
    kept = values > PSEUDO_INVERSE_CUT * reference
    basis = np.ascontiguousarray(vectors[:, kept])
    return (basis / values[kept]) @ np.ascontiguousarray(basis.T)


@njit(cache=True)
def add_block(omega, vector, rows, scale, block, block_vector):
    """omega[rows, rows] += scale * block and vector[rows] += scale * block_vector, in
    place (``rows`` distinct)."""
    for a in range(rows.size):
        vector[rows[a]] += scale * block_vector[a]
        for b in range(rows.size):
            omega[rows[a], rows[b]] += scale * block[a, b]
