"""Test helper: an independent float64 reference for the per-agent CLF-CBF QP.

Everything here is NumPy + Clarabel (an interior-point solver), independent of JAX and of
the project's solvers. Problems are in the inequality form of
:func:`jcbf.model.qp.inequality_form`: ``min 0.5 x^T diag(q) x  s.t.  A x <= b`` on the rows where
``mask``, x = (u_x, u_y, delta), rows ordered [CLF, K CBF rows, 4 box rows].

* :func:`reference_solve` solves the QP;
* :func:`cbf_box_feasible` / :func:`feasibility_margin` decide whether the CBF rows and the
  box have a common point (the QP's feasibility question; the CLF row has a slack);
* :func:`random_problems` draws realistic instances (rows built from random states exactly
  as :func:`jcbf.model.cbf.agent_qp` builds them) mixed with degenerate and infeasible ones.
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp

NUM_BOX_ROWS = 4

# Kinds of instance drawn by random_problems; "realistic" is the bulk.
KINDS = (
    "realistic",  # rows from a random local state, nothing forced
    "crowded",  # neighbours and obstacles close by, many rows near-active
    "duplicate",  # a CBF row copied into another slot
    "parallel",  # a scaled copy of a row with a shifted right-hand side, or its opposite
    "zero_row",  # a neighbour at the agent's own position (a = 0, b = 0)
    "at_goal",  # V = 0: the CLF row is (0, 0, -1) x <= 0
    "at_barrier",  # h = 0 for some neighbours: alpha(h) = 0
    "corner",  # a CBF row through a box corner (three rows meet at a vertex)
    "junk_mask",  # masked-out rows hold garbage that must be ignored
    "sandwich",  # two colliding neighbours closing in from opposite sides: often infeasible
    "near_parallel",  # a copy of a row turned by 1e-5..1e-2 rad, crossing it inside the box
    "sliver",  # two opposite rows leaving a strip 1e-5..1e-2 wide (or empty by as much)
    "infeasible",  # a constructed empty strip or a row beyond the box
)


def _settings(**overrides) -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = 1e-10
    s.tol_gap_rel = 1e-10
    s.tol_feas = 1e-10
    for key, value in overrides.items():
        setattr(s, key, value)
    return s


def _active_rows(a, b, mask):
    """The rows where mask, in float64. A row whose u-part has a squared norm that
    underflows in a's own dtype (|a| < ~1e-19 in float32) has that part read as zero, as
    jcbf.model.qp.kkt.normalize_rows and the solvers have it (XLA on CPU flushes subnormals)."""
    a = np.asarray(a)
    dtype = a.dtype if np.issubdtype(a.dtype, np.floating) else np.dtype(np.float64)
    with np.errstate(under="ignore"):
        norm_sq = np.sum(a[..., :2].astype(dtype) ** 2, axis=-1)
    zero_u = (norm_sq < np.finfo(dtype).tiny)[..., None] & (np.arange(a.shape[-1]) < 2)
    a = np.where(zero_u, 0.0, a.astype(np.float64))
    mask = np.asarray(mask, bool)
    return a[mask], np.asarray(b, np.float64)[mask]


def reference_solve(q, a, b, mask) -> tuple[np.ndarray | None, bool]:
    """Solve the QP in float64 with Clarabel.

    Shapes: q [3], a [R, 3], b [R], mask [R] (any float dtype; computed in float64).
    Returns (x [3] or None, feasible). ``x`` is None when the QP is infeasible or Clarabel
    did not reach an answer; in the latter case the verdict comes from the LP of
    :func:`cbf_box_feasible`.
    """
    q = np.asarray(q, np.float64)
    a_m, b_m = _active_rows(a, b, mask)
    # Clarabel wants the constraint as b - A x in the nonnegative cone.
    solver = clarabel.DefaultSolver(
        sp.csc_matrix(np.diag(q)), np.zeros(3), sp.csc_matrix(a_m), b_m,
        [clarabel.NonnegativeConeT(a_m.shape[0])], _settings(),
    )
    sol = solver.solve()
    status = sol.status
    if status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
        return np.asarray(sol.x, np.float64), True
    if status in (clarabel.SolverStatus.PrimalInfeasible,
                  clarabel.SolverStatus.AlmostPrimalInfeasible):
        return None, False
    return None, cbf_box_feasible(a, b, mask)


def feasibility_margin(a, b, mask) -> float:
    """Largest s with ``n_k . u + s <= b_k / |a_k|`` on every CBF and box row (LP, float64).

    Rows are scaled to unit normals, so s is a distance in the units of u: s > 0 means
    the CBF rows and the box have a common point with slack s, s < 0 that they have none;
    |s| tiny means a point-like or nearly empty set, whose verdict rounding can flip. A
    zero CBF row bounds no region and enters only when violated (0 <= b fails), as
    s = b. The CLF row (row 0) is ignored. Shapes: a [R, 3], b [R], mask [R].
    """
    a, b = _active_rows(np.asarray(a)[1:, :2], np.asarray(b)[1:], np.asarray(mask)[1:])
    norm = np.linalg.norm(a, axis=1)
    # A zero row is all or nothing (0 <= b): it bounds no region, so it enters the margin
    # only when it is violated.
    zero = norm == 0
    zero_margin = min(0.0, float(np.min(b[zero]))) if zero.any() else 0.0
    a, b, norm = a[~zero], b[~zero], norm[~zero]
    a_n = a / norm[:, None]
    b_n = b / norm
    # Variables (u_x, u_y, s): minimise -s subject to [a_n 1] (u, s) <= b_n.
    a_lp = np.concatenate([a_n, np.ones((a_n.shape[0], 1))], axis=1)
    solver = clarabel.DefaultSolver(
        sp.csc_matrix((3, 3)), np.array([0.0, 0.0, -1.0]), sp.csc_matrix(a_lp), b_n,
        [clarabel.NonnegativeConeT(a_lp.shape[0])], _settings(),
    )
    sol = solver.solve()
    if sol.status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
        raise RuntimeError(f"feasibility LP not solved: {sol.status}")
    margin = float(sol.x[2])
    return min(margin, zero_margin) if zero_margin < 0 else margin


def cbf_box_feasible(a, b, mask) -> bool:
    """True when the CBF rows and the box have a common point (the QP is feasible)."""
    return feasibility_margin(a, b, mask) >= 0.0


def _inequality_form(clf_a, clf_b, g, h, cbf_mask, u_max, xi):
    """NumPy twin of jcbf.model.qp.inequality_form for one problem (float64)."""
    k = g.shape[0]
    q = np.array([2.0, 2.0, 2.0 * xi])
    a = np.zeros((1 + k + NUM_BOX_ROWS, 3))
    b = np.zeros(1 + k + NUM_BOX_ROWS)
    a[0, :2], a[0, 2], b[0] = clf_a, -1.0, clf_b
    a[1:1 + k, :2], b[1:1 + k] = g, h
    a[1 + k:, :2] = [[1, 0], [-1, 0], [0, 1], [0, -1]]
    b[1 + k:] = u_max
    mask = np.concatenate([[True], cbf_mask, np.ones(NUM_BOX_ROWS, bool)])
    a[~mask] = 0.0
    b[~mask] = 1.0
    return q, a, b, mask


def _class_k(h, zeta, eta):
    return np.where(h > 0, zeta * np.maximum(h, 0.0) ** eta, 0.0)


def _random_direction(rng, size=None):
    angle = rng.uniform(0.0, 2.0 * np.pi, size)
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def _random_state(rng, num_agents, num_obstacles, crowded):
    """One agent's local view: rows as jcbf.model.cbf.agent_qp builds them (float64)."""
    r_agent, r_obstacle = 0.15, 0.5
    zeta_a, zeta_o = rng.uniform(0.1, 10.0, 2)
    eta_a, eta_o = rng.uniform(1.0, 2.0, 2)
    p = rng.uniform(-3.0, 3.0, 2)
    goal = p + rng.uniform(0.0, 7.5) * _random_direction(rng)
    # Agent 0 is the agent itself (its row is masked, as in cbf.agent_qp).
    far = 1.0 if crowded else 3.0
    dist_a = rng.uniform(0.2, far, num_agents)
    pos = p + dist_a[:, None] * _random_direction(rng, num_agents)
    pos[0] = p
    vel = rng.uniform(-0.5, 0.5, (num_agents, 2))
    dist_o = rng.uniform(0.55, 1.2 if crowded else 3.5, num_obstacles)
    obs = p + dist_o[:, None] * _random_direction(rng, num_obstacles)

    off_a = p - pos
    h_a = np.sum(off_a**2, axis=1) - (2 * r_agent) ** 2
    g_a = -2.0 * off_a
    rhs_a = -2.0 * np.sum(off_a * vel, axis=1) + _class_k(h_a, zeta_a, eta_a)
    nbr_a = np.linalg.norm(off_a, axis=1) <= 2.0
    nbr_a[0] = False
    off_o = p - obs
    h_o = np.sum(off_o**2, axis=1) - (r_agent + r_obstacle) ** 2
    g_o = -2.0 * off_o
    rhs_o = _class_k(h_o, zeta_o, eta_o)
    nbr_o = np.linalg.norm(off_o, axis=1) - r_obstacle <= 2.0

    to_goal = p - goal
    return dict(
        clf_a=2.0 * to_goal, clf_b=-1.0 * np.sum(to_goal**2),
        g=np.concatenate([g_a, g_o]), h=np.concatenate([rhs_a, rhs_o]),
        mask=np.concatenate([nbr_a, nbr_o]),
        off=np.concatenate([off_a, off_o]), vel=np.concatenate([vel, np.zeros_like(obs)]),
        num_agents=num_agents,
    )


def _degenerate(rng, kind, st, u_max):
    """Apply the degeneracy `kind` to the state dict `st` in place."""
    g, h, mask = st["g"], st["h"], st["mask"]
    k = g.shape[0]
    live = np.flatnonzero(mask)
    src = rng.choice(live) if live.size else rng.integers(k)
    dst = rng.choice([j for j in range(k) if j != src])
    if kind == "duplicate":
        g[dst], h[dst], mask[dst] = g[src], h[src], mask[src] or True
    elif kind == "parallel":
        sign = rng.choice([-1.0, 1.0])
        factor = rng.uniform(0.3, 3.0)
        g[dst] = sign * factor * g[src]
        # Opposite rows form a strip |g.u| <= ...; keep it sometimes feasible, sometimes not.
        h[dst] = factor * (sign * h[src] + rng.normal(0.0, 0.3) * np.linalg.norm(g[src]))
        mask[dst] = True
    elif kind == "zero_row":
        g[dst], h[dst], mask[dst] = 0.0, 0.0, True
    elif kind == "at_goal":
        st["clf_a"][:] = 0.0
        st["clf_b"] = 0.0
    elif kind == "at_barrier":
        # alpha(0) = 0: only the velocity term (agents) or nothing (obstacles) is left.
        for j in rng.choice(np.arange(k), size=min(3, k), replace=False):
            h[j] = -np.sum(g[j] * st["vel"][j])  # = -2 off.v (obstacles have v = 0)
            mask[j] = True
    elif kind == "corner":
        corner = u_max * rng.choice([-1.0, 1.0], 2)
        normal = _random_direction(rng) * rng.uniform(0.5, 4.0)
        g[dst], h[dst], mask[dst] = normal, normal @ corner, True
    elif kind == "junk_mask":
        mask[dst] = False  # at least one masked row; random_problems fills them with junk
    elif kind == "sandwich":
        # Two neighbours overlapping the agent (h < 0, so alpha = 0), closing in on it.
        e = _random_direction(rng)
        for j, side in ((src, 1.0), (dst, -1.0)):
            off = -side * e * rng.uniform(0.05, 0.3)  # p_i - p_j
            vel = side * e * rng.uniform(0.0, 0.5) + rng.uniform(-0.1, 0.1, 2)
            g[j], h[j], mask[j] = -2.0 * off, -2.0 * off @ vel, True
    elif kind == "near_parallel":
        angle = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-5.0, -2.0)
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        normal = g[src] if np.any(g[src]) else _random_direction(rng)
        crossing = rng.uniform(-u_max, u_max, 2)  # the two lines meet here
        g[src], h[src] = normal, normal @ crossing
        g[dst] = rot @ normal * rng.uniform(0.5, 2.0)
        h[dst], mask[src], mask[dst] = g[dst] @ crossing, True, True
    elif kind == "sliver":
        normal = _random_direction(rng) * rng.uniform(0.2, 5.0)
        centre = normal @ rng.uniform(-u_max, u_max, 2) / np.linalg.norm(normal)
        width = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-5.0, -2.0)
        scale = np.linalg.norm(normal)
        g[src], h[src] = normal, scale * (centre + width / 2)
        g[dst], h[dst] = -normal, -scale * (centre - width / 2)
        mask[src] = mask[dst] = True
    elif kind == "infeasible":
        normal = _random_direction(rng) * rng.uniform(0.2, 5.0)
        if rng.uniform() < 0.5:  # an empty strip: n.u <= -c and -n.u <= -c
            c = rng.uniform(1e-3, 0.5) * np.linalg.norm(normal)
            g[src], h[src], g[dst], h[dst] = normal, -c, -normal, -c
            mask[src] = mask[dst] = True
        else:  # a row that no point of the box satisfies
            reach = np.abs(normal).sum() * u_max
            g[dst], h[dst], mask[dst] = normal, -reach * rng.uniform(1.001, 3.0), True


def random_problems(rng: np.random.Generator, n: int, k: int = 12, *, num_agents: int = 4,
                    u_max: float = 0.5, xi: float = 10.0, degenerate: float = 0.3,
                    dtype=np.float32) -> dict[str, np.ndarray]:
    """Draw n random QPs in inequality form, with k = num_agents + num_obstacles CBF rows.

    A fraction ``1 - degenerate`` is realistic (random local states, rows exactly as
    jcbf.model.cbf.agent_qp builds them, ~a tenth of those crowded); the rest cycle through the
    degenerate and infeasible kinds of :data:`KINDS`.

    Returns a dict of arrays cast to `dtype`: q [n, 3], a [n, R, 3], b [n, R], mask [n, R]
    (R = 1 + k + 4) and kind [n] (str, an entry of KINDS). Masked-out rows are zeroed
    (A = 0, b = 1) as in jcbf.model.qp.inequality_form, except for the kind "junk_mask".
    """
    if not 0 < num_agents <= k:
        raise ValueError(f"need 0 < num_agents <= k, got num_agents={num_agents}, k={k}")
    if degenerate > 0 and k < 2:
        raise ValueError(f"degenerate instances need k >= 2 CBF rows, got k={k}")
    special = KINDS[2:]
    qs, as_, bs, masks, kinds = [], [], [], [], []
    for idx in range(n):
        if rng.uniform() < degenerate:
            kind = special[idx % len(special)]
        else:
            kind = "crowded" if rng.uniform() < 0.1 else "realistic"
        st = _random_state(rng, num_agents, k - num_agents, crowded=kind in ("crowded",))
        if kind in special:
            _degenerate(rng, kind, st, u_max)
        q, a, b, mask = _inequality_form(st["clf_a"], st["clf_b"], st["g"], st["h"],
                                         st["mask"], u_max, xi)
        if kind == "junk_mask":
            off = ~mask
            a[off] = rng.normal(0.0, 10.0, (off.sum(), 3))
            b[off] = rng.normal(0.0, 10.0, off.sum())
        qs.append(q)
        as_.append(a)
        bs.append(b)
        masks.append(mask)
        kinds.append(kind)
    return dict(
        q=np.asarray(qs, dtype), a=np.asarray(as_, dtype), b=np.asarray(bs, dtype),
        mask=np.asarray(masks, bool), kind=np.asarray(kinds),
    )
