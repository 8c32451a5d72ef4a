r"""The control-barrier-function QP safety filter (the paper's QP eq:qp; reference 2.7).

Given the estimated positions :math:`\hat p` (N x 2), the robots' covariance and the
planner's :math:`u_{des}`, solve with Clarabel

.. math:: \min_u \tfrac12 |u - u_{des}|^2 + \rho \textstyle\sum_k s_k

subject to, each CBF row with a slack :math:`s_k \ge 0` under an exact L1 penalty,

- connectivity: :math:`\beta^T u \ge -\gamma_c (\lambda_2 - \epsilon)` on the pessimistic
  graph, whose weights are evaluated at :math:`d_{ij} + m_{ij}`;
- collision, every pair that could bind this step, form ``discrete``:
  :math:`2 (p_i - p_j)^T (u_i - u_j) \ge -\gamma_d h_{ij}`,
  :math:`h_{ij} = |p_i - p_j|^2 - (d_{min} + m_{ij})^2`; because
  :math:`|p + u|^2 \ge |p|^2 + 2 p^T u` this guarantees
  :math:`h_{ij}(t) \ge (1 - \gamma_d) h_{ij}(t-1)` for the planned configuration.
  Form ``paper``: :math:`(p_i - p_j)^T (u_i - u_j) + \tfrac12 h_{ij}^3 \ge 0`;
- speed: :math:`|u_i| \le u_{max}` as second-order cones (no slack: u = 0 satisfies them).

Margins: :math:`m_{ij} = \min(\kappa s_{ij}, m_{cap})`, :math:`s_{ij}` the square root of the
largest eigenvalue of :math:`\mathrm{Cov}(p_i - p_j)`. kappa = 0 and eps = 1e-5 give the
paper's filter.

:math:`\lambda_2` is not concave, so after the solve it is checked at
:math:`\hat p + \alpha u` for alpha = 1, 1/2, ..., 0; scaling keeps the collision and speed
rows satisfied and alpha = 0 keeps the current configuration. When the current estimate
is outside the safe set the same rows steer it back; a disconnected pessimistic graph
falls back to the nominal one, and a disconnected nominal graph to a row that draws the
closest pair of robots of different components together.

The filter knows nothing of the estimator: it sees positions and a covariance.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from functools import lru_cache

import clarabel
import numpy as np
from scipy import sparse

from safetrack.config import SafetyConfig
from safetrack.geometry import (
    DISCONNECTED,
    algebraic_connectivity,
    closest_pair_between_components,
    laplacian_lambda2,
    pairwise_distances,
    weights,
)
from safetrack.safety.connectivity import connectivity

# Penalty per unit of slack on a unit-gradient row: far above any multiplier these
# problems reach (|u - u_des| is a few metres), so slacks are zero whenever rows are feasible.
SLACK_PENALTY = 1e4
# A slack above this counts as a relaxed row.
SLACK_TOLERANCE = 1e-6
# A row within this of equality counts as active.
ACTIVE_TOLERANCE = 1e-6
# Backtracking tries alpha = 1, 1/2, ..., 2^-BACKTRACKS, then 0.
BACKTRACKS = 10
# When reconnecting two components, aim the closest pair at this fraction of r_c.
RECONNECT_FRACTION = 0.8
# Bisection steps for the stretch a shared filter's links may take (2 u_max / 2^12).
STRETCH_BISECTIONS = 12


class QPStatus(enum.Enum):
    SOLVED = "solved"  # every row holds without slack
    RELAXED = "relaxed"  # solved, but some rows needed slack (infeasible as posed)
    FALLBACK = "fallback"  # the solver failed: zero input
    DISABLED = "disabled"  # safety off: u = u_des


class ConnectivityMode(enum.Enum):
    PESSIMISTIC = "pessimistic"  # the margin-inflated graph (the normal case)
    NOMINAL = "nominal"  # the pessimistic graph is disconnected: recover on the nominal one
    RECONNECT = "reconnect"  # even the nominal graph is disconnected: draw a pair together
    NONE = "none"  # a single robot


@dataclass(frozen=True)
class SafetyResult:
    """u: (N, 2) the filtered input; ``scale`` the backtracking factor applied to it."""

    u: np.ndarray
    status: QPStatus
    mode: ConnectivityMode
    active: tuple[str, ...]
    lambda2: float  # lambda_2 of the filter's graph at the planned configuration
    scale: float
    slack_max: float
    time_ms: float


def margins(robot_cov: np.ndarray, kappa: float, cap: float) -> np.ndarray:
    """m_ij = min(kappa sqrt(lambda_max(Cov(p_i - p_j))), cap), (N, N), zero diagonal."""
    n = robot_cov.shape[0] // 2
    if kappa == 0.0:
        return np.zeros((n, n))
    blocks = robot_cov.reshape(n, 2, n, 2).transpose(0, 2, 1, 3)  # (N, N, 2, 2) P_ij
    diagonal = blocks[np.arange(n), np.arange(n)]  # (N, 2, 2) P_ii
    cov_diff = (
        diagonal[:, None] + diagonal[None, :] - blocks - np.swapaxes(blocks, 0, 1)
    )  # P_ii + P_jj - P_ij - P_ji
    # The largest eigenvalue of each symmetric 2 x 2 [[a, b], [b, c]], in closed form
    # (a batched eigvalsh of N^2 tiny matrices costs more than the QP's assembly).
    a, c = cov_diff[..., 0, 0], cov_diff[..., 1, 1]
    b = 0.5 * (cov_diff[..., 0, 1] + cov_diff[..., 1, 0])
    largest = 0.5 * (a + c) + np.hypot(0.5 * (a - c), b)
    m = np.minimum(kappa * np.sqrt(np.maximum(largest, 0.0)), cap)
    np.fill_diagonal(m, 0.0)
    return m


def dense_to_csc(A: np.ndarray) -> sparse.csc_array:
    """A small dense matrix as CSC, built directly (scipy's converter costs more than the
    QP solve at these sizes)."""
    cols, rows = np.nonzero(A.T)  # column-major order
    indptr = np.zeros(A.shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=A.shape[1]), out=indptr[1:])
    return sparse.csc_array((A[rows, cols], rows, indptr), shape=A.shape)


@lru_cache(maxsize=256)
def _objective_matrix(n_inputs: int, slacks: int) -> sparse.csc_array:
    """The QP's P: the identity on the inputs, zero on the slacks (cached: a filter
    solves a few sizes over and over, and building a CSC array costs as much as a small
    solve; Clarabel copies it, nothing writes to it)."""
    indptr = np.r_[np.arange(n_inputs + 1), np.full(slacks, n_inputs)]
    shape = (n_inputs + slacks, n_inputs + slacks)
    return sparse.csc_array((np.ones(n_inputs), np.arange(n_inputs), indptr), shape=shape)


def _rows(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """No rows, for a team of n robots."""
    return np.zeros((0, 2 * n)), np.zeros(0), np.zeros(0, dtype=str)


class SafetyFilter:
    r"""The CBF-QP of reference 2.7 for a team with speed limit ``u_max`` (m per step).

    ``shared``: the filter of one robot among others that each filter on their own
    beliefs (team mode under consensus, reference 7.4): every collision row is split into
    each robot's share, 2 d^T u_i >= -gamma h / 2 and -2 d^T u_j >= -gamma h / 2 (the
    shared responsibility of Wang, Ames and Egerstedt, "Safety barrier certificates for
    collisions-free multirobot systems", IEEE Trans. Robotics 33(3), 2017). The two
    shares add up to the pair's row, so the pair stays safe whatever input the other
    robot's own filter chose, as long as it kept its share (on estimates that agree), where
    the joint row lets this robot's plan count on the other robot moving away.
    u = 0 keeps every share of a safe pair (h >= 0), and so does any scaling of u.

    Connectivity is shared the same way, link by link, once the joint row has planned
    :math:`\hat p + u` (``filter(..., own=i)``): a robot that counted on its neighbours
    following its plan could leave them, and it did when their filters covered other
    robots than its own (paper-n4m5 under consensus fell apart). Let
    :math:`D_{ij}` be the planned length of link ij plus the largest stretch s in
    [0, 2 u_max] at which the planned graph, every link s longer, keeps lambda_2 at or above
    what the plan must keep. Robot i then moves so that
    :math:`|\hat p_i - \hat p_j + 2 u_i| \le D_{ij}` for each of its links (a cone row in
    u_i, with slack). As :math:`d' = \tfrac12 (d + 2 u_i) + \tfrac12 (d - 2 u_j)`, the link is
    at most the mean of the two robots' D long whatever each does within its own rows:
    where their plans agree every link keeps its budget, the weights are at least the
    budget graph's and lambda_2 (monotone in the weights) at least what was required. At
    s = 2 u_max no row can bind (|u_i + u_j| <= 2 u_max), and robot i keeps its plan.
    """

    def __init__(self, config: SafetyConfig, u_max: float, shared: bool = False):
        self.config = config
        self.u_max = u_max
        self.shared = shared
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        # Tighter than the defaults: the slack penalty makes the objective's scale large,
        # and the defaults then leave errors of ~1e-5 m in u.
        self.settings.tol_gap_abs = self.settings.tol_gap_rel = 1e-10
        self.settings.tol_feas = 1e-10

    def filter(
        self,
        positions: np.ndarray,
        robot_cov: np.ndarray,
        u_des: np.ndarray,
        own: int | None = None,
    ) -> SafetyResult:
        """Filter u_des (N, 2) at estimated positions (N, 2) with covariance (2N, 2N).
        ``own``: with ``shared``, the robot whose input this filter decides: its row of u
        keeps its share of every planned link (see the class); the other rows are the
        plan this robot made for its neighbours."""
        start = time.perf_counter()
        if not self.config.enabled:
            return SafetyResult(
                u_des.copy(),
                QPStatus.DISABLED,
                ConnectivityMode.NONE,
                (),
                float("nan"),
                1.0,
                0.0,
                1e3 * (time.perf_counter() - start),
            )
        cfg = self.config
        m = margins(robot_cov, cfg.margin_sigmas, cfg.margin_cap)
        # Rows a . u >= c as arrays: gradients (R, 2N), bounds (R,), names (R,).
        mode, graph_margins, lambda2_now, connect = self._connectivity_row(positions, m)
        collide = self._collision_rows(positions, m)
        rows = tuple(np.concatenate(parts) for parts in zip(connect, collide, strict=True))
        u, status, slack_max, active = self._solve(u_des, *rows)

        scale, lambda2_planned = 1.0, lambda2_now
        if mode in (ConnectivityMode.PESSIMISTIC, ConnectivityMode.NOMINAL):
            # Safe now: the plan must stay at or above eps. Outside: lambda_2 must not fall.
            required = min(cfg.eps, lambda2_now)
            scale, lambda2_planned = self._backtrack(positions, u, graph_margins, required)
            u = scale * u
            if self.shared and own is not None and status is not QPStatus.FALLBACK:
                u, kept, links_active, links_slack = self._keep_links(
                    positions, u, own, m, graph_margins, required, collide
                )
                if links_active or not kept:  # its input moved: the plan with it
                    lambda2_planned = algebraic_connectivity(
                        positions + u, cfg.comm_range, graph_margins
                    )
                active += links_active
                slack_max = max(slack_max, links_slack)
                if not kept and status is QPStatus.SOLVED:
                    status = QPStatus.RELAXED
        elif mode is ConnectivityMode.RECONNECT:
            lambda2_planned = algebraic_connectivity(positions + u, cfg.comm_range)
        return SafetyResult(
            u,
            status,
            mode,
            active,
            lambda2_planned,
            scale,
            slack_max,
            1e3 * (time.perf_counter() - start),
        )

    # -- rows -----------------------------------------------------------------------------
    def _connectivity_row(self, positions, m):
        """(mode, margins of the graph used, its lambda_2 now, (a, c, names) of 0-1 rows)."""
        cfg = self.config
        n = positions.shape[0]
        if n < 2:
            return ConnectivityMode.NONE, 0.0, 0.0, _rows(n)
        graph = connectivity(positions, cfg.comm_range, m)
        mode, graph_margins = ConnectivityMode.PESSIMISTIC, m
        if graph.lambda2 <= DISCONNECTED:
            graph = connectivity(positions, cfg.comm_range)
            mode, graph_margins = ConnectivityMode.NOMINAL, 0.0
        if graph.lambda2 <= DISCONNECTED:
            i, j = closest_pair_between_components(positions, graph.adjacency)
            target = RECONNECT_FRACTION * cfg.comm_range
            d = positions[i] - positions[j]
            a = np.zeros((1, n, 2))
            a[0, i], a[0, j] = -2 * d, 2 * d  # -d/dt |p_i - p_j|^2 >= -gamma (r^2 - |d|^2)
            c = -cfg.gamma_connectivity * (target**2 - d @ d)
            row = (a.reshape(1, -1), np.array([c]), np.array([f"reconnect({i},{j})"]))
            return ConnectivityMode.RECONNECT, 0.0, graph.lambda2, row
        c = -cfg.gamma_connectivity * (graph.lambda2 - cfg.eps)
        row = (graph.beta.reshape(1, -1), np.array([c]), np.array(["connectivity"]))
        return mode, graph_margins, graph.lambda2, row

    def _collision_rows(self, positions, m):
        """(a, c, names) of the collision rows of every pair that could bind this step."""
        cfg = self.config
        n = positions.shape[0]
        i, j = np.triu_indices(n, 1)
        d = positions[i] - positions[j]  # (P, 2)
        dist2 = np.einsum("pk,pk->p", d, d)
        h = dist2 - (cfg.d_min + m[i, j]) ** 2
        reach = 4.0 * np.sqrt(dist2) * self.u_max  # the largest |2 d . (u_i - u_j)|
        if cfg.collision_form == "discrete":
            scale, c = 2.0, -cfg.gamma_collision * h
            binds = cfg.gamma_collision * h <= reach
        else:  # the paper's cubic form
            scale, c = 1.0, -0.5 * h**3
            binds = 0.5 * h**3 <= reach / 2
        i, j, d, c = i[binds], j[binds], d[binds], c[binds]
        rows = np.arange(len(i))
        names = [f"collision({p},{q})" for p, q in zip(i, j, strict=True)]
        if self.shared:  # robot i's share, then robot j's
            a = np.zeros((2 * len(i), n, 2))
            a[rows, i], a[len(i) + rows, j] = scale * d, -scale * d
            c = np.concatenate([c, c]) / 2
            names = [f"{name}[{p}]" for name, p in zip(names * 2, [*i, *j], strict=True)]
        else:
            a = np.zeros((len(i), n, 2))
            a[rows, i], a[rows, j] = scale * d, -scale * d
        return a.reshape(len(a), 2 * n), c, np.array(names, dtype=str).reshape(len(a))

    # -- QP -------------------------------------------------------------------------------
    def _solve(self, u_des, a, c, names, norm_rows=None):
        """min |u - u_des|^2 / 2 + rho sum(s) over the rows a . u + s >= c, the speed cones
        and ``norm_rows`` = (G (K, 2, 2N), e (K, 2), r (K,), names (K,)), each
        |e_k + G_k u| <= r_k + s_k; every slack s >= 0."""
        n2 = u_des.size
        norms = np.linalg.norm(a, axis=1)
        posed = norms > 1e-12
        # A row with a vanishing gradient cannot be helped by u; it is reported, not posed.
        infeasible = bool(np.any(~posed & (c > 0)))
        G, h, names = a[posed] / norms[posed, None], c[posed] / norms[posed], names[posed]
        r = len(h)
        if norm_rows is None:
            norm_rows = (np.zeros((0, 2, n2)), np.zeros((0, 2)), np.zeros(0), names[:0])
        cone_G, cone_e, cone_r, cone_names = norm_rows
        # Rows scaled to a unit gain, so that one slack penalty fits them all.
        gain = np.sqrt(np.einsum("kij,kij->k", cone_G, cone_G) / 2)  # 2 I -> 2
        cone_G, cone_e = cone_G / gain[:, None, None], cone_e / gain[:, None]
        cone_r = cone_r / gain
        k = len(cone_r)
        slacks = r + k
        n_robots = n2 // 2
        # Variables x = (u, s_rows, s_norm). Rows, each "b - A x in cone":
        #   a . u + s >= c  ->  -a . u - s <= -c   (nonnegative cone)
        #   s >= 0                                  (nonnegative cone)
        #   (r_k + s_k, e_k + G_k u)                (second-order cone, one per norm row)
        #   (u_max, u_i)                            (second-order cone, one per robot)
        A = np.zeros((r + slacks + 3 * k + 3 * n_robots, n2 + slacks))
        A[:r, :n2] = -G
        A[:r, n2 : n2 + r] = -np.eye(r)
        A[r : r + slacks, n2:] = -np.eye(slacks)
        b = np.zeros(A.shape[0])
        b[:r] = -h
        norm = r + slacks + 3 * np.arange(k)
        A[norm, n2 + r + np.arange(k)] = -1.0
        b[norm] = cone_r
        for axis in (1, 2):
            A[norm + axis, :n2] = -cone_G[:, axis - 1]
            b[norm + axis] = cone_e[:, axis - 1]
        soc = r + slacks + 3 * k + 3 * np.arange(n_robots)
        A[soc + 1, 2 * np.arange(n_robots)] = -1.0
        A[soc + 2, 2 * np.arange(n_robots) + 1] = -1.0
        b[soc] = self.u_max
        cones = [clarabel.NonnegativeConeT(r + slacks)] if slacks else []
        cones += [clarabel.SecondOrderConeT(3)] * (k + n_robots)
        P = _objective_matrix(n2, slacks)
        q = np.concatenate([-u_des.ravel(), np.full(slacks, SLACK_PENALTY)])
        A = dense_to_csc(A)
        try:
            solver = clarabel.DefaultSolver(P, q, A, b, cones, self.settings)
            solution = solver.solve()
            ok = solution.status in (
                clarabel.SolverStatus.Solved,
                clarabel.SolverStatus.AlmostSolved,
            )
            x = np.asarray(solution.x)
        except Exception:  # noqa: BLE001 - any solver failure becomes the zero-input fallback
            ok, x = False, np.full(n2 + slacks, np.nan)
        if not ok or not np.all(np.isfinite(x)):
            return np.zeros_like(u_des), QPStatus.FALLBACK, float("nan"), ()
        u = x[:n2].reshape(u_des.shape)
        s = x[n2:]
        slack_max = float(s.max()) if slacks else 0.0
        residual = G @ x[:n2] + s[:r] - h
        active = tuple(names[residual < ACTIVE_TOLERANCE])
        if k:
            lengths = np.linalg.norm(cone_e + cone_G @ x[:n2], axis=1)
            active += tuple(cone_names[lengths > cone_r + s[r:] - ACTIVE_TOLERANCE])
        speed = np.linalg.norm(u, axis=1) > self.u_max - ACTIVE_TOLERANCE
        active += tuple(f"speed({i})" for i in np.flatnonzero(speed))
        relaxed = slack_max > SLACK_TOLERANCE or infeasible
        return u, QPStatus.RELAXED if relaxed else QPStatus.SOLVED, slack_max, active

    def _keep_links(self, positions, u, own, m, graph_margins, required, collide):
        """Robot ``own``'s input, moved so that it keeps its share of every link of the
        planned graph (see the class): (u, whether every row held, active rows, slack).
        ``m``: the margins; ``graph_margins`` those of the graph the plan kept (zero when
        recovering on the nominal graph)."""
        comm_range, n = self.config.comm_range, positions.shape[0]
        planned = pairwise_distances(positions + u)
        inflated = np.broadcast_to(graph_margins, planned.shape)

        def holds(stretch: float) -> bool:
            return laplacian_lambda2(weights(planned + inflated + stretch, comm_range)) >= required

        top = 2.0 * self.u_max
        # Outside the safe set (lambda_2 below eps) the robots' plans, made on different
        # beliefs, may each drop a different link of a graph that has none to spare: each
        # plan kept the team connected through links another plan dropped (seen in
        # team-n20m20-range with the target pass at L = 10: several links broke at once and
        # the true team split). There no robot drops a link of the graph it plans on now: each
        # stays within its budget or r_c - m, which holds it while the estimates are
        # within their margins.
        recovering = required < self.config.eps
        others = np.delete(np.arange(n), own)
        now = np.linalg.norm(positions[own] - positions[others], axis=1)
        kept_now = recovering & (now + inflated[own, others] < comm_range)
        low = top
        if holds(top):  # |d + 2 u_i| <= |d + u_i - u_j| + |u_i + u_j|: no row binds
            if not kept_now.any():
                return u, True, (), 0.0
        else:
            low, high = 0.0, top  # holds(0): the plan keeps what is required
            for _ in range(STRETCH_BISECTIONS):
                middle = 0.5 * (low + high)
                low, high = (middle, high) if holds(middle) else (low, middle)
        budget = planned[own, others] + low
        linked = budget + inflated[own, others] < comm_range  # the budget graph's links
        linked |= kept_now
        others, budget, now = others[linked], budget[linked], now[linked]
        # A link the budget keeps stays within r_c - m (the margin of its estimate), or no
        # longer than now where it is longer already: on the nominal graph (margins 0) the
        # budget would otherwise take it to r_c, and the estimate's error past it
        # (seen in team-n20m20-range at L = 10: a robot recovering on the nominal graph and
        # its neighbours on the pessimistic one broke both its links in one step).
        budget = np.minimum(budget, np.maximum(comm_range - m[own, others], now))
        k = len(others)
        gains = np.zeros((k, 2, 2))
        gains[:, [0, 1], [0, 1]] = 2.0
        norm_rows = (
            gains,
            positions[own] - positions[others],
            budget,
            np.array([f"link({own},{j})[{own}]" for j in others], dtype=str),
        )
        # The collision shares this robot holds: the rows with a gradient on its input only.
        a, c, names = collide
        a = a.reshape(len(c), n, 2)
        mine = np.abs(a[:, own]).sum(axis=1) > 0
        rows = (a[mine, own], c[mine], names[mine])
        u_own, status, slack, active = self._solve(u[own : own + 1], *rows, norm_rows)
        kept = status is QPStatus.SOLVED
        if status is QPStatus.RELAXED and np.any(budget < now):
            # Its shares cannot all hold: two budgets below their links' lengths can ask
            # for opposite moves (seen in team-n20m20-range with the paper's target update
            # at L = 10: the relaxed rows broke a link). It then gives up the
            # plan's lambda_2 for what it can keep alone: each link no longer than the
            # longer of its budget and its length now, which u_i = 0 meets (as it does the
            # collision shares, when safe now). Reported as relaxed: the plan's rows were
            # infeasible.
            norm_rows = (*norm_rows[:2], np.maximum(budget, now), norm_rows[3])
            u_own, status, slack, active = self._solve(u[own : own + 1], *rows, norm_rows)
        u = u.copy()
        u[own] = u_own[0]
        links = tuple(name for name in active if name.startswith("link("))
        return u, kept, links, 0.0 if np.isnan(slack) else slack

    def _backtrack(self, positions, u, graph_margins, required):
        comm_range = self.config.comm_range
        scale = 1.0
        for _ in range(BACKTRACKS + 1):
            lambda2 = algebraic_connectivity(positions + scale * u, comm_range, graph_margins)
            if lambda2 >= required:
                return scale, lambda2
            scale *= 0.5
        return 0.0, algebraic_connectivity(positions, comm_range, graph_margins)
