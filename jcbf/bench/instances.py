"""What the benchmarks and the QP tests run on: problem instances and environments.

* :func:`realistic_problems` (JAX): batches of per-agent CLF-CBF QPs from random local
  states, their rows built by :func:`jcbf.model.cbf.agent_qp` itself; the ``qp`` bench
  and the ``qp_batch`` gate solve them.
* :func:`random_problems` (NumPy, float64 then cast): QPs in the inequality form of
  :func:`jcbf.model.qp.inequality_form`, realistic ones (rows built from random states as
  ``agent_qp`` builds them, but by independent NumPy code) mixed with the degenerate and
  infeasible kinds of :data:`KINDS`. The QP tests and ``experiments/qp_audit.py`` check
  the solvers on them against :mod:`jcbf.bench.clarabel_qp`; the rates the tests pin
  were measured on fixed seeds, so the draws must not change for a given seed.
* The environments of the rollout, reference and train benches: :func:`env_params`,
  :func:`episode_keys`, :func:`real_agents` and the fixed CBF parameters
  :data:`FIXED_THETA`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jcbf.common.errors import InputError
from jcbf.config import ControllerConfig, SolverConfig
from jcbf.model import cbf, env
from jcbf.scenarios import Scenario

NUM_AGENTS = 4  # the agent itself and 3 others: its own row is masked, as in the env
NUM_OBSTACLES = 8
# The fixed-CBF parameters of the env bench and the reference: (zeta, eta) = (1, 1).
FIXED_THETA = (1.0, 1.0, 1.0, 1.0)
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


# --- environments ------------------------------------------------------------------

def env_params(scenario: Scenario, solver: SolverConfig) -> env.EnvParams:
    """The scenario's environment with the paper's controller and `solver`."""
    return env.make_env_params(scenario, ControllerConfig(solver=solver))


def real_agents(params: env.EnvParams) -> int:
    """The number of agents that are not padding."""
    return int(np.sum(np.asarray(params.agent_mask)))


def episode_keys(seed: int, num_envs: int) -> jax.Array:
    """The episode keys of environments 0..num_envs-1 for `seed`."""
    return jax.random.split(jax.random.PRNGKey(seed), num_envs)


# --- JAX: realistic per-agent QPs --------------------------------------------------

def realistic_problems(key: jax.Array, batch: int, config: ControllerConfig | None = None,
                       num_agents: int = NUM_AGENTS, num_obstacles: int = NUM_OBSTACLES):
    """`batch` per-agent QPs from random local states; a CLFCBFQP with leading axis batch.

    The agent sits in a 6 m square arena, its goal up to 7.5 m away, the other agents
    within 3 m (moving at up to u_max per axis), obstacle centres 0.55-3.5 m away;
    neighbours are those within sigma, as in jcbf.model.graph. CBF parameters are uniform in
    their ranges (zeta in [0.1, 10], eta in [1, 2]). `config` defaults to the paper's.
    """
    config = ControllerConfig() if config is None else config

    def one(k):
        ks = jax.random.split(k, 8)
        p = jax.random.uniform(ks[0], (2,), minval=-3.0, maxval=3.0)
        angle = jax.random.uniform(ks[1], (1 + num_agents + num_obstacles,),
                                   maxval=2 * math.pi)
        direction = jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)
        goal = p + jax.random.uniform(ks[2], (), maxval=7.5) * direction[0]
        dist_a = jax.random.uniform(ks[3], (num_agents,), minval=0.2, maxval=3.0)
        positions = (p + dist_a[:, None] * direction[1:1 + num_agents]).at[0].set(p)
        velocities = jax.random.uniform(ks[4], (num_agents, 2), minval=-config.u_max,
                                        maxval=config.u_max)
        dist_o = jax.random.uniform(ks[5], (num_obstacles,), minval=0.55, maxval=3.5)
        obstacles = p + dist_o[:, None] * direction[1 + num_agents:]
        zetas = jax.random.uniform(ks[6], (2,), minval=0.1, maxval=10.0)
        etas = jax.random.uniform(ks[7], (2,), minval=1.0, maxval=2.0)
        agent_radii = jnp.full((num_agents,), 0.15)
        obstacle_radii = jnp.full((num_obstacles,), 0.5)
        agent_nbr = (jnp.linalg.norm(positions - p, axis=1) <= config.sigma).at[0].set(False)
        obstacle_nbr = jnp.linalg.norm(obstacles - p, axis=1) - obstacle_radii <= config.sigma
        return cbf.agent_qp(p, goal, 0.15, positions, velocities, agent_radii, agent_nbr,
                            obstacles, obstacle_radii, obstacle_nbr,
                            jnp.concatenate([zetas, etas]), eps=config.eps,
                            u_max=config.u_max, xi=config.xi)

    return jax.jit(jax.vmap(one))(jax.random.split(key, batch))


# --- NumPy: realistic, degenerate and infeasible QPs in inequality form ------------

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
        raise InputError.for_field(
            "num_agents", f"must be in [1, k], got num_agents={num_agents}, k={k}")
    if degenerate > 0 and k < 2:
        raise InputError.for_field("k", f"must be >= 2 for degenerate instances, got {k}")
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
