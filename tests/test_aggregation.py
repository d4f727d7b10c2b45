"""Tests of the GNN's aggregations (PolicyConfig.aggregation: sum, mean, attention).

The trunk runs on small hand-made local graphs (N = 3 agents, a few edges, some masked
with nonzero features, one agent without any real edge) and is compared with a NumPy
re-implementation of the module docstring's formulas. Narrow MLPs (hidden 8) and few
shapes keep the compiles short; parameters are perturbed away from initialisation (zero
biases, and the attention kernel starts at 0), so that the attention weights differ.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_params, make_scenario, make_state
from flax.traverse_util import flatten_dict

from jcbf import policies as policy
from jcbf.common.errors import InputError
from jcbf.config import AGGREGATIONS, PolicyConfig, TrainConfig
from jcbf.model.graph import Edges
from jcbf.policies import gnn

HIDDEN = 8
CONFIGS = {a: PolicyConfig(hidden=HIDDEN, aggregation=a) for a in AGGREGATIONS}
FA, FO, FE = CONFIGS["sum"].feature_sizes  # rich features: 6, 4, 5
N = 3


def perturbed(net, seed, scale=0.3):
    """net + scale * N(0, 1) on every leaf (numpy noise: no per-leaf compile)."""
    rng = np.random.default_rng(seed)
    return jax.tree.map(
        lambda x: x + jnp.asarray(scale * rng.standard_normal(x.shape), x.dtype), net)


def hand_graph(agent_edges, obstacle_edges, seed=0):
    """A LocalGraph from [(sender, receiver, real)] lists, with random features on every
    edge (masked ones too: the trunk must ignore them) and random ego features."""
    rng = np.random.default_rng(seed)

    def edges(spec, width):
        s, r, m = (np.asarray(x) for x in zip(*spec, strict=True))
        return (jnp.asarray(rng.standard_normal((len(spec), width)), jnp.float32),
                Edges(senders=jnp.asarray(s, jnp.int32), receivers=jnp.asarray(r, jnp.int32),
                      mask=jnp.asarray(m, bool)))

    fa, ea = edges(agent_edges, FA)
    fo, eo = edges(obstacle_edges, FO)
    return policy.LocalGraph(agent_features=fa, obstacle_features=fo, agent_edges=ea,
                             obstacle_edges=eo,
                             ego=jnp.asarray(rng.standard_normal((N, FE)), jnp.float32),
                             node_mask=jnp.ones(N, bool))


# Agent 0 sees agents 1, 2 and obstacles 0, 1; agent 1 sees agent 0 and obstacle 1; agent 2
# sees nothing (all its edges masked). Masked edges carry nonzero features.
AGENT_EDGES = [(1, 0, True), (2, 0, True), (0, 1, True), (2, 1, False), (0, 2, False),
               (1, 2, False)]
OBSTACLE_EDGES = [(0, 0, True), (1, 0, True), (0, 1, False), (1, 1, True), (0, 2, False),
                  (1, 2, False)]
GRAPH = hand_graph(AGENT_EDGES, OBSTACLE_EDGES)

trunk_apply = jax.jit(lambda config, p, g: gnn.GNNTrunk(config).apply(p, g),
                      static_argnums=0)
trunk_grad = jax.jit(jax.grad(lambda p, g, config: jnp.sum(gnn.GNNTrunk(config).apply(p, g))),
                     static_argnums=2)
TRUNK_INIT = {a: gnn.GNNTrunk(c).init(jax.random.PRNGKey(0), GRAPH) for a, c in CONFIGS.items()}
TRUNK = {a: perturbed(p, 1) for a, p in TRUNK_INIT.items()}


def trunk(aggregation, g=GRAPH, params=None):
    params = TRUNK[aggregation] if params is None else params
    return np.asarray(trunk_apply(CONFIGS[aggregation], params, g))


# --- A NumPy reference of the trunk -------------------------------------------------------


def np_mlp(p, x):
    for k in range(len(p)):
        layer = p[f"dense_{k}"]
        x = np.tanh(x @ np.asarray(layer["kernel"], np.float64)
                    + np.asarray(layer["bias"], np.float64))
    return x


def np_pool(messages, logits, receivers, mask, aggregation):
    """[N, H] per receiver, from its real edges only (a plain loop over receivers)."""
    out = np.zeros((N, messages.shape[1]))
    for i in range(N):
        real = (receivers == i) & mask
        if not real.any():
            continue
        m = messages[real]
        if aggregation == "sum":
            out[i] = m.sum(0)
        elif aggregation == "mean":
            out[i] = m.mean(0)
        else:
            w = np.exp(logits[real] - logits[real].max())
            out[i] = (w / w.sum()) @ m
    return out


def np_trunk(params, g, aggregation):
    p = params["params"]
    pooled = []
    for name, feats, e in (("F_ma", g.agent_features, g.agent_edges),
                           ("F_mo", g.obstacle_features, g.obstacle_edges)):
        messages = np_mlp(p[name], np.asarray(feats, np.float64))
        logits = (messages @ np.asarray(p[f"{name}_attention"]["kernel"], np.float64)[:, 0]
                  if aggregation == "attention" else None)
        pooled.append(np_pool(messages, logits, np.asarray(e.receivers), np.asarray(e.mask),
                              aggregation))
    return np_mlp(p["F_u"], np.concatenate(pooled + [np.asarray(g.ego, np.float64)], -1))


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_trunk_matches_numpy_reference(aggregation):
    want = np_trunk(TRUNK[aggregation], GRAPH, aggregation)
    np.testing.assert_allclose(trunk(aggregation), want, rtol=1e-5, atol=1e-5)


# --- sum: the paper form, unchanged -------------------------------------------------------

TRUNK_KEYS = {("F_ma", "dense_0"), ("F_ma", "dense_1"), ("F_mo", "dense_0"),
              ("F_mo", "dense_1"), ("F_u", "dense_0"), ("F_u", "dense_1")}


def param_paths(net):
    return {"/".join(k): v.shape for k, v in flatten_dict(net["params"]).items()}


def test_parameter_trees():
    nets = {a: policy.init(jax.random.PRNGKey(0), ENV, c) for a, c in CONFIGS.items()}
    default = param_paths(policy.init(jax.random.PRNGKey(0), ENV,
                                      PolicyConfig(hidden=HIDDEN)))
    # The checkpoint layout of the paper form: sum and mean have exactly its tree.
    want = {f"{t}/{m}/{d}/{w}" for t in ("actor", "critic") for m, d in TRUNK_KEYS
            for w in ("kernel", "bias")}
    want |= {f"{h}/{w}" for h in ("actor_mean", "critic_value", "team_hidden", "team_value")
             for w in ("kernel", "bias")} | {"log_std"}
    assert set(default) == want
    assert param_paths(nets["sum"]) == param_paths(nets["mean"]) == default
    # Attention adds one bias-free [hidden, 1] logit kernel per message MLP and trunk.
    extra = {f"{t}/{m}_attention/kernel": (HIDDEN, 1) for t in ("actor", "critic")
             for m in ("F_ma", "F_mo")}
    assert param_paths(nets["attention"]) == {**default, **extra}
    # Same key: the shared parameters are initialised identically by every aggregation.
    flat = {a: flatten_dict(n["params"]) for a, n in nets.items()}
    for k, v in flat["sum"].items():
        np.testing.assert_array_equal(flat["attention"][k], v)
        np.testing.assert_array_equal(flat["mean"][k], v)


def test_sum_equals_default_config():
    g = trunk_apply(PolicyConfig(hidden=HIDDEN), TRUNK["sum"], GRAPH)
    np.testing.assert_array_equal(trunk("sum"), np.asarray(g))


# --- mean and attention are density invariant ---------------------------------------------


def duplicated(spec):
    """Every real edge twice (the same neighbour seen twice), masked edges once."""
    return spec + [e for e in spec if e[2]]


def duplicated_graph():
    g = hand_graph(duplicated(AGENT_EDGES), duplicated(OBSTACLE_EDGES))
    # The duplicates get their originals' features (and the ego features are the same).
    ia = np.array([k for k, e in enumerate(AGENT_EDGES) if e[2]])
    io = np.array([k for k, e in enumerate(OBSTACLE_EDGES) if e[2]])
    return g.replace(
        agent_features=jnp.concatenate([GRAPH.agent_features, GRAPH.agent_features[ia]]),
        obstacle_features=jnp.concatenate([GRAPH.obstacle_features,
                                           GRAPH.obstacle_features[io]]),
        ego=GRAPH.ego)


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_duplicated_neighbours(aggregation):
    dup = trunk(aggregation, duplicated_graph())
    base = trunk(aggregation)
    if aggregation == "sum":
        # The sum doubles: agents 0 and 1 (who have neighbours) see different inputs.
        assert np.all(np.max(np.abs(dup[:2] - base[:2]), axis=1) > 1e-3)
        np.testing.assert_array_equal(dup[2], base[2])
    else:
        np.testing.assert_allclose(dup, base, rtol=1e-6, atol=1e-6)


def test_mean_of_messages_by_hand():
    # The mean of agent 0's two agent messages, and agent 2's empty mean, by hand.
    p = TRUNK["mean"]["params"]
    m = np_mlp(p["F_ma"], np.asarray(GRAPH.agent_features[:2], np.float64))
    edges = GRAPH.agent_edges
    messages = jnp.asarray(np_mlp(p["F_ma"], np.asarray(GRAPH.agent_features, np.float64))
                           * np.asarray(edges.mask)[:, None], jnp.float32)
    got = np.asarray(gnn.mean_aggregate(messages, edges, N))
    np.testing.assert_allclose(got[0], (m[0] + m[1]) / 2, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(got[1], np.asarray(messages[2]), rtol=1e-6)
    np.testing.assert_array_equal(got[2], 0.0)


# --- attention ----------------------------------------------------------------------------

attention_weights = jax.jit(gnn.attention_weights, static_argnums=2)
# d/dlogits of a weighted sum of the weights (not of their sum, which is constant).
weights_grad = jax.jit(jax.grad(lambda z, edges, n: jnp.sum(
    gnn.attention_weights(z, edges, n) * jnp.arange(z.shape[0], dtype=z.dtype))),
    static_argnums=2)


def test_attention_weights_are_a_softmax_over_real_edges():
    edges = GRAPH.agent_edges
    mask = np.asarray(edges.mask)
    receivers = np.asarray(edges.receivers)
    # Large logits (no overflow: shifted by the max), a huge one on a masked edge.
    logits = np.array([80.0, 79.0, -60.0, 1e4, 3.0, -1e4], np.float32)
    w = np.asarray(attention_weights(jnp.asarray(logits), edges, N), np.float64)
    assert np.all(np.isfinite(w))
    np.testing.assert_array_equal(w[~mask], 0.0)
    for i in range(N):
        real = (receivers == i) & mask
        if real.any():
            z = logits[real].astype(np.float64)
            want = np.exp(z - z.max()) / np.exp(z - z.max()).sum()
            np.testing.assert_allclose(w[real], want, rtol=1e-6)
            assert abs(w[real].sum() - 1.0) < 1e-6
        else:
            np.testing.assert_array_equal(w[receivers == i], 0.0)  # agent 2: all masked
    # exp of the masked edge's shifted logit (1e4 + 60) overflows in float32: the unused
    # branch must not turn the gradient into 0 * inf.
    grad = np.asarray(weights_grad(jnp.asarray(logits), edges, N))
    assert np.all(np.isfinite(grad))
    np.testing.assert_array_equal(grad[~mask], 0.0)


def test_attention_starts_as_the_mean():
    # The logit kernel is initialised at 0: uniform weights over the real edges.
    shared = dict(TRUNK["mean"]["params"])
    init = {"params": {**shared, **{k: v for k, v in TRUNK_INIT["attention"]["params"].items()
                                    if k.endswith("_attention")}}}
    np.testing.assert_allclose(trunk("attention", params=init), trunk("mean"), rtol=1e-6,
                               atol=1e-6)
    assert np.max(np.abs(trunk("attention") - trunk("mean"))) > 1e-3  # perturbed: not so


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_masked_edges_have_no_influence(aggregation):
    rng = np.random.default_rng(5)
    ma = ~np.asarray(GRAPH.agent_edges.mask)
    mo = ~np.asarray(GRAPH.obstacle_edges.mask)
    fa = np.asarray(GRAPH.agent_features).copy()
    fo = np.asarray(GRAPH.obstacle_features).copy()
    fa[ma] = 30.0 * rng.standard_normal((ma.sum(), FA))
    fo[mo] = 30.0 * rng.standard_normal((mo.sum(), FO))
    changed = GRAPH.replace(agent_features=jnp.asarray(fa), obstacle_features=jnp.asarray(fo))
    np.testing.assert_array_equal(trunk(aggregation, changed), trunk(aggregation))
    # Agent 2 has no real edge: it sees zeros from both aggregations, only its ego.
    want = np_mlp(TRUNK[aggregation]["params"]["F_u"], np.concatenate(
        [np.zeros(2 * HIDDEN), np.asarray(GRAPH.ego[2], np.float64)]))
    np.testing.assert_allclose(trunk(aggregation)[2], want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_finite_gradients_with_an_edgeless_receiver(aggregation):
    # Receiver 2 has no real edge. Its masked edges get large features; for attention, a
    # 1e3-times logit kernel as well, so that masked logits overflow exp unless handled
    # (the softmax is then one-hot: finite, but its logit gradients vanish).
    rng = np.random.default_rng(6)
    ma = ~np.asarray(GRAPH.agent_edges.mask)
    fa = np.asarray(GRAPH.agent_features).copy()
    fa[ma] = 100.0 * rng.standard_normal((ma.sum(), FA))
    g = GRAPH.replace(agent_features=jnp.asarray(fa))
    params = TRUNK[aggregation]
    cases = [params]
    if aggregation == "attention":
        cases.append(jax.tree_util.tree_map_with_path(
            lambda path, x: 1e3 * x if "_attention" in jax.tree_util.keystr(path) else x,
            params))
    for p in cases:
        assert np.all(np.isfinite(trunk(aggregation, g, p)))
        leaves = flatten_dict(trunk_grad(p, g, CONFIGS[aggregation])["params"])
        assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves.values())
        assert any(np.any(np.asarray(x) != 0) for x in leaves.values())
    if aggregation == "attention":  # at ordinary scale the logit kernels do learn
        leaves = flatten_dict(trunk_grad(params, g, CONFIGS[aggregation])["params"])
        assert all(np.any(np.asarray(leaves[(m, "kernel")]) != 0)
                   for m in ("F_ma_attention", "F_mo_attention"))


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_edge_permutation_invariance(aggregation):
    rng = np.random.default_rng(7)

    def permute(features, edges):
        perm = rng.permutation(features.shape[0])
        return features[perm], jax.tree.map(lambda x: x[perm], edges)

    fa, ea = permute(GRAPH.agent_features, GRAPH.agent_edges)
    fo, eo = permute(GRAPH.obstacle_features, GRAPH.obstacle_edges)
    g = GRAPH.replace(agent_features=fa, agent_edges=ea, obstacle_features=fo,
                      obstacle_edges=eo)
    np.testing.assert_allclose(trunk(aggregation, g), trunk(aggregation), rtol=1e-6,
                               atol=1e-6)


# --- The whole actor-critic on environment states -----------------------------------------

SCENARIO = make_scenario(starts=[[0.0, 0.0], [1.0, 0.5], [6.0, 6.0]],
                         goals=[[1.0, 1.0], [-1.0, 1.0], [6.0, -6.0]],
                         obstacles=[[0.5, -1.0], [-6.0, 6.0]])
ENV = make_params(SCENARIO)  # N = 3, M = 2, sigma = 2
NETS = {a: perturbed(policy.init(jax.random.PRNGKey(0), ENV, c), 2)
        for a, c in CONFIGS.items()}
apply = jax.jit(policy.apply, static_argnames="config")


def outputs(aggregation, positions, obstacles, velocities=None):
    state = make_state(None, positions, SCENARIO.goals, obstacles, velocities)
    out = apply(NETS[aggregation], state, ENV, config=CONFIGS[aggregation])
    return np.asarray(out.mean), np.asarray(out.value)


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_decentralisation(aggregation):
    """Agents 0 and 1 (neighbours) do not depend on agent 2 and obstacle 1 beyond sigma."""
    p = [[0.0, 0.0], [1.0, 0.5], [6.0, 6.0]]
    o = [[0.5, -1.0], [-6.0, 6.0]]
    base = outputs(aggregation, p, o)
    moved = outputs(aggregation, p[:2] + [[-5.0, 4.0]], [o[0], [5.0, -5.0]],
                    [[0.0, 0.0], [0.0, 0.0], [0.4, -0.3]])
    for x, y in zip(base, moved, strict=True):
        np.testing.assert_array_equal(x[:2], y[:2])
    # Inside agent 0's neighbourhood, agent 2 (or obstacle 1) does change its output.
    for changed in (outputs(aggregation, p[:2] + [[-1.0, 0.5]], o),
                    outputs(aggregation, p, [o[0], [-1.5, -0.5]])):
        assert np.max(np.abs(changed[0][0] - base[0][0])) > 1e-6


def test_train_flag_sets_the_aggregation():
    from jcbf.cli.train import build_parser, config_from_args
    parser = build_parser()
    for a in AGGREGATIONS:
        args = parser.parse_args(["--out", "run", "--aggregation", a])
        assert config_from_args(args, TrainConfig()).policy.aggregation == a
    args = parser.parse_args(["--out", "run"])
    assert config_from_args(args, TrainConfig()).policy == TrainConfig().policy
    with pytest.raises(InputError, match="argument --aggregation: invalid choice"):
        parser.parse_args(["--out", "run", "--aggregation", "max"])
