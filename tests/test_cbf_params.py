"""The typed CBF parameters (jcbf.model.cbf_params): named gains, declared outputs.

* The gains by name are the DESIGN-4 array's columns, both ways.
* The QP rows read them by name: a CBFParams and the same gains [N, 4] give the same
  controls bit for bit, and swapping two named gains changes the rows they belong to.
* A declared output reaches the rollout file under its DESIGN-4 key and is validated
  there; the radius margin is read by the QP (a zero margin changes nothing bit for bit,
  a positive one keeps agent i that much further from what it avoids); an output the rows
  do not read is refused, not ignored.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_params, make_scenario
from flax import struct

from jcbf.common.errors import InputError
from jcbf.model import cbf, env
from jcbf.model.cbf_params import CBFParams, OutputField, as_cbf_params
from jcbf.rollout.records import validate_record
from jcbf.rollout.scan import rollout, to_record

# One agent driving at an obstacle straight ahead: its obstacle row binds.
SCENARIO = make_scenario([[-2.0, 0.0], [0.0, 2.5]], [[2.0, 0.0], [0.0, -2.5]],
                         [[0.0, 0.0]], max_steps=120)
THETA = jnp.array([[1.0, 0.5, 1.0, 1.0], [2.0, 1.0, 1.5, 1.2]])


def test_named_gains_are_the_design_columns():
    p = CBFParams.from_array(THETA)
    np.testing.assert_array_equal(p.zeta_a, THETA[:, 0])
    np.testing.assert_array_equal(p.zeta_o, THETA[:, 1])
    np.testing.assert_array_equal(p.eta_a, THETA[:, 2])
    np.testing.assert_array_equal(p.eta_o, THETA[:, 3])
    np.testing.assert_array_equal(p.to_array(), THETA)
    assert as_cbf_params(p) is p
    with pytest.raises(InputError, match="cbf_params"):
        as_cbf_params(jnp.ones((2, 3)))


def test_rows_read_gains_by_name():
    """agent_qp's obstacle rows use zeta_o and eta_o: hand values of alpha(h)."""
    p_i, goal = jnp.array([-2.0, 0.0]), jnp.array([2.0, 0.0])
    gains = CBFParams(zeta_a=jnp.float32(3.0), zeta_o=jnp.float32(0.5),
                      eta_a=jnp.float32(1.0), eta_o=jnp.float32(2.0))
    rows = cbf.agent_qp(p_i, goal, 0.15, jnp.zeros((1, 2)) + 9.0, jnp.zeros((1, 2)),
                        jnp.array([0.15]), jnp.array([False]), jnp.zeros((1, 2)),
                        jnp.array([0.5]), jnp.array([True]), gains, eps=1.0, u_max=0.5,
                        xi=10.0)
    h = 4.0 - 0.65 ** 2
    np.testing.assert_allclose(rows.cbf_h[1], 0.5 * h ** 2, rtol=1e-6)  # zeta_o h^eta_o


class MarginPolicy(struct.PyTreeNode):
    """Fixed gains and a fixed radius margin per agent, declared as an output."""

    gains: jax.Array
    margin: jax.Array
    output_fields = (OutputField("radius_margins", unit="m",
                                 description="added to R_i in agent i's rows"),)

    def __call__(self, key, state, sensed=None, tables=None):
        n = state.positions.shape[0]
        return CBFParams.from_array(jnp.broadcast_to(self.gains, (n, 4)),
                                    extras={"radius_margins": jnp.broadcast_to(
                                        self.margin, (n,))})


def _play(policy, steps=120):
    params = make_params(SCENARIO, pad=False)
    return params, jax.jit(lambda k: rollout(k, params, policy, steps))(jax.random.PRNGKey(0))


def test_zero_margin_is_the_plain_gains_bit_for_bit_and_is_recorded(tmp_path):
    gains = jnp.array([1.0, 1.0, 1.0, 1.0])
    params, plain = _play(lambda key, state, *a, **k: jnp.broadcast_to(
        gains, (state.positions.shape[0], 4)))
    _, marked = _play(MarginPolicy(gains, jnp.float32(0.0)))
    np.testing.assert_array_equal(np.asarray(plain.positions), np.asarray(marked.positions))
    record = to_record(marked, params)
    validate_record(record)
    assert record["radius_margins"].shape == record["feasible"].shape
    assert "radius_margins" not in to_record(plain, params)
    # The plot picks the declared output up: one more panel, the margins traced.
    from matplotlib.image import imread

    from jcbf.plot.rollout import output_trace, plot_rollout
    values, label = output_trace(record, "radius_margins")
    assert label == "radius margins"
    active = ~record["reached"][:-1]
    np.testing.assert_array_equal(values[active], 0.0)
    assert np.all(np.isnan(values[~active]))
    tall = imread(plot_rollout(record, tmp_path / "marked.png")).shape[0]
    plain_png = plot_rollout(to_record(plain, params), tmp_path / "plain.png")
    assert tall > imread(plain_png).shape[0]
    bad = dict(record, radius_margins=record["radius_margins"][:, :1])
    with pytest.raises(InputError, match="radius_margins"):
        validate_record(bad)


def test_a_margin_keeps_the_agent_that_much_further_away():
    gains = jnp.array([1.0, 1.0, 1.0, 1.0])
    params, plain = _play(MarginPolicy(gains, jnp.float32(0.0)))
    _, wide = _play(MarginPolicy(gains, jnp.float32(0.2)))
    obstacle = np.asarray(params.obstacles)[0]
    gap = lambda t: np.min(np.linalg.norm(np.asarray(t.positions)[:, 0] - obstacle, axis=-1))
    # The CBF keeps h >= 0 up to the discretisation: clearance of the inflated radius.
    assert gap(plain) > 0.65 - 0.02
    assert gap(wide) > 0.85 - 0.02 and gap(wide) > gap(plain) + 0.15


def test_an_output_no_row_reads_is_refused():
    params = make_params(SCENARIO, pad=False)
    state = env.reset(jax.random.PRNGKey(0), params)
    theta = CBFParams.from_array(THETA, extras={"clf_targets": jnp.zeros((2, 2))})
    with pytest.raises(InputError, match="clf_targets"):
        env.step(state, theta, params)
    with pytest.raises(InputError, match="key"):
        OutputField("my_output")
    with pytest.raises(InputError, match="shape"):
        OutputField("clf_targets", shape=())
