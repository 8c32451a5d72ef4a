r"""The planning objective f (reference 2.4), batched over candidate configurations.

For hypothetical robot positions :math:`q` (N x 2), the belief's predicted target means
:math:`m_j` and covariances:

1. predict: :math:`\bar P_R = P_R + q_r^2 I`, :math:`\bar P_{T_j} = A P_{T_j} A^T + Q`;
2. robots: :math:`\Lambda_R = \bar P_R^{-1} + \sum_i E_i^T E_i / \sigma_{gps}^2
   + \sum_{i \ne j} (E_j - E_i)^T H_{ij}^T R_{ij}^{-1} H_{ij} (E_j - E_i)`
   (for the ``relative`` sensor, :math:`H = I` and :math:`R = (\sigma_0^2 + \alpha d^2) I`);
3. targets: :math:`\Lambda_j = \bar P_{T_j}^{-1} + \sum_i H_{ij}^T R_{ij}^{-1} H_{ij}`,
   H and R of the target sensor at :math:`\Delta = m_j - q_i`;
4. :math:`f = w_R \operatorname{tr}(\Lambda_R^{-1})
   + w_T \sum_j \operatorname{tr}(\text{position block of } \Lambda_j^{-1})`.

Two identities keep it cheap. The ordered pairs (i, j) and (j, i) carry the same
information, and their sum enters :math:`\Lambda_R` as a block Laplacian. The position
block of :math:`\Lambda_j^{-1}` is :math:`(\bar P_{T_j,pp}^{-1} + \sum_i I_{ij})^{-1}`
because the measurements only inform positions (a Schur complement), so every target
costs one closed-form 2 x 2 inverse whatever its state dimension.

The information form equals the Kalman covariance update of :mod:`safetrack.estimation.ekf`
(tests check 1e-9 relative). Everything but the robot block's trace of an inverse is
elementwise arithmetic, so the same code runs on arrays of automatic-differentiation
scalars when the caller supplies ``trace_inverse``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from safetrack.estimation.belief import Belief
from safetrack.models import SystemModel
from safetrack.planning import kernels


@dataclass(frozen=True)
class ObjectiveValues:
    """f and its two parts, each (K,) for K configurations."""

    total: np.ndarray
    trace_robots: np.ndarray
    trace_targets: np.ndarray


def trace_inverse_spd(Lambda: np.ndarray) -> np.ndarray:
    """tr(Lambda^-1) of symmetric positive definite matrices (K, n, n) -> (K,): Cholesky
    Lambda = L L^T and tr(Lambda^-1) = |L^-1|_F^2, compiled
    (:func:`safetrack.planning.kernels.trace_inverse_batch`)."""
    return kernels.trace_inverse_batch(np.ascontiguousarray(Lambda))


def _value(array: np.ndarray) -> np.ndarray:
    """Float values of a float or automatic-differentiation array (for masks)."""
    if array.dtype != object:
        return array
    return np.vectorize(lambda s: s.value() if hasattr(s, "value") else float(s))(array)


class Objective:
    """f of reference 2.4 for one belief; call :meth:`evaluate` on (K, N, 2) configurations.

    Everything that does not depend on the hypothetical robot positions (the predicted
    priors and their inverses) is computed once here.

    Isotropic robot block: when the robot sensor's information is a multiple of I2 (the
    ``relative`` sensor) and the prior information is A (x) I2 (so it stays in the closed
    loop from an isotropic P_R0: GPS, the relative sensor and the process noise are all
    isotropic), Lambda_R = (A + L_w) (x) I2 and tr(Lambda_R^-1) = 2 tr((A + L_w)^-1):
    the robot block is handled as N x N matrices (``block`` = 1) instead of 2N x 2N
    (``block`` = 2), an eighth of the flops, with the same values.
    """

    def __init__(
        self,
        belief: Belief,
        model: SystemModel,
        weights: tuple[float, float] = (1.0, 1.0),
        trace_inverse: Callable[[np.ndarray], np.ndarray] = trace_inverse_spd,
        reduce_isotropic: bool = True,
    ):
        self.model = model
        self.n_robots = belief.n_robots
        self.weight_robots, self.weight_targets = weights
        self.trace_inverse = trace_inverse
        isotropic = (
            reduce_isotropic
            and model.robot_sensor.isotropic
            # P_R = A (x) I2 to 1e-13 of its largest entry (then so is its inverse)
            and kernels.is_kron_identity(belief.robot_cov, 1e-13)
        )
        self.block = b = 1 if isotropic else 2  # the size of a robot's block of Lambda_R
        robot_prior = (belief.robot_cov[::2, ::2] if isotropic else belief.robot_cov).copy()
        robot_prior.flat[:: b * self.n_robots + 1] += model.robot_process_var
        # Position-independent part of Lambda_R (bN, bN): prior information plus GPS.
        base = np.linalg.inv(robot_prior)
        base.flat[:: b * self.n_robots + 1] += (
            np.repeat(model.gps_mask(self.n_robots), b) / model.gps_var
        )
        self.robot_base_information = base
        target_mean, target_cov = model.target_motion.predict(belief.target_mean, belief.target_cov)
        self.target_positions = target_mean[:, :2]  # (M, 2) predicted means m_j
        # (M, 2, 2): inverse of the predicted position marginal (the Schur complement).
        self.target_prior_information = np.linalg.inv(target_cov[:, :2, :2])
        # tr(Lambda_R^-1) when it does not depend on the positions (None when it does).
        self.fixed_robot_trace: float | None = None
        if model.robot_sensor.position_independent and model.sensing_range is None:
            zero = np.zeros((1, self.n_robots, 2))
            self.fixed_robot_trace = float(self.trace_of(self.robot_information(zero))[0])

    # -- targets ------------------------------------------------------------------------
    def target_pair_information(self, q: np.ndarray, targets=slice(None)) -> np.ndarray:
        """Information (..., P, M, 2, 2) that robots at q (..., P, 2) give each target (or
        each of the targets indexed by ``targets``)."""
        delta = self.target_positions[targets] - q[..., :, None, :]  # (..., P, M, 2)
        information = self.model.target_sensor.information(delta)
        if self.model.sensing_range is not None:
            in_range = self.model.in_range(_value(delta)).astype(float)
            information = information * in_range[..., None, None]
        return information

    def target_traces(self, measured_information: np.ndarray) -> np.ndarray:
        """sum_j tr(position block of Lambda_j^-1), (K,), from the summed measurement
        information (K, M, 2, 2) of all robots."""
        prior = self.target_prior_information
        if measured_information.dtype == object:  # automatic differentiation: elementwise
            return kernels.trace_inverse_2x2(prior + measured_information).sum(-1)
        return kernels.target_traces(prior, np.ascontiguousarray(measured_information))

    # -- robots -------------------------------------------------------------------------
    def pair_weights(self, q: np.ndarray) -> np.ndarray:
        """W (K, N, N, b, b): the information of the ordered pairs (i, j) and (j, i)
        together, for configurations q (K, N, 2); zero on the diagonal and out of range."""
        W = self.weights_between(q[:, :, None, :], q[:, None, :, :])
        idx = np.arange(self.n_robots)
        W[:, idx, idx] = 0.0
        return W

    def weights_between(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Pair weights (..., b, b) of robots at p (..., 2) and q (..., 2), broadcast:
        info(q - p) + info(p - q), zero where the two are out of sensing range (b =
        ``block``: for an isotropic block the scalar of info = w I2)."""
        sensor = self.model.robot_sensor
        delta = q - p
        if self.block == 1:  # isotropic: information = w I2, w a function of |delta|^2
            W = 2.0 * sensor.weight(delta[..., 0] ** 2 + delta[..., 1] ** 2)[..., None, None]
        else:  # information(-delta) = information(delta) for every sensor (sensors.py)
            W = 2.0 * sensor.information(delta)
        if self.model.sensing_range is not None:
            in_range = self.model.in_range(_value(delta)).astype(float)
            W = W * in_range[..., None, None]
        return W

    def assemble(self, W: np.ndarray) -> np.ndarray:
        """Lambda_R (K, bN, bN) from pair weights W (K, N, N, b, b): the base information
        plus the block Laplacian (diagonal blocks sum_j W_ij, off-diagonal -W_ij)."""
        k, n, b = W.shape[0], self.n_robots, self.block
        laplacian = -W
        idx = np.arange(n)
        laplacian[:, idx, idx] = W.sum(axis=2)
        laplacian = laplacian.transpose(0, 1, 3, 2, 4).reshape(k, b * n, b * n)
        return self.robot_base_information + laplacian

    def robot_information(self, q: np.ndarray) -> np.ndarray:
        """Lambda_R (K, bN, bN) for configurations q (K, N, 2): with an isotropic block
        (b = 1) the N x N matrix A + L_w of Lambda_R = (A + L_w) (x) I2."""
        return self.assemble(self.pair_weights(q))

    @property
    def robot_trace_scale(self) -> int:
        """tr(Lambda_R^-1) / tr(robot_information^-1): 2 for the N x N reduction."""
        return 2 // self.block

    def trace_of(self, Lambda: np.ndarray) -> np.ndarray:
        """tr(Lambda_R^-1) from robot_information's matrices (K, bN, bN)."""
        return self.robot_trace_scale * self.trace_inverse(Lambda)

    def robot_traces(self, q: np.ndarray) -> np.ndarray:
        """tr(Lambda_R^-1), (K,), for configurations q (K, N, 2)."""
        if self.fixed_robot_trace is not None:
            return np.full(q.shape[0], self.fixed_robot_trace)
        return self.trace_of(self.robot_information(q))

    # -- f --------------------------------------------------------------------------------
    def combine(self, trace_robots: np.ndarray, trace_targets: np.ndarray) -> ObjectiveValues:
        total = self.weight_robots * trace_robots + self.weight_targets * trace_targets
        return ObjectiveValues(total, trace_robots, trace_targets)

    def evaluate(self, q: np.ndarray) -> ObjectiveValues:
        """f and both traces for configurations q (K, N, 2) -> each (K,)."""
        trace_targets = self.target_traces(self.target_pair_information(q).sum(axis=-4))
        return self.combine(self.robot_traces(q), trace_targets)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """f (K,) for configurations q (K, N, 2)."""
        return self.evaluate(q).total
