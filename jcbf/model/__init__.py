"""The model: geometry, barrier functions, the per-agent CLF-CBF QP, the controller, the
environment (DESIGN 1). Everything here is written for one environment; callers vmap.

* :mod:`~jcbf.model.graph`: neighbourhoods within sigma, fixed-size edge arrays;
* :mod:`~jcbf.model.cbf`: barriers, class-K function, one agent's CLF and CBF rows;
* :mod:`~jcbf.model.qp`: one interface, ``solve(CLFCBFQP, SolverConfig)``, two solvers
  (``exact``, the default, and jaxopt BoxOSQP, the reference) and their KKT gradients;
* :mod:`~jcbf.model.neighbours`, :mod:`~jcbf.model.tables`: each agent's K neighbours
  of smallest clearance (dense top_k or a cell list), one table per step shared by the
  capped QP (``ControllerConfig.qp_agent_rows``), the policy and the collision check;
* :mod:`~jcbf.model.controller`: graph + rows + QP -> every agent's control;
* :mod:`~jcbf.model.env`: EnvParams/EnvState, reset (seeded perturbation), step, reward.

Paper-equation index
--------------------
Each equation of the seed paper (Gao, Yang and Prorok, *Online Control Barrier Functions
for Decentralized Multi-Agent Navigation*), by its LaTeX label, and the one function that
implements it; "DESIGN" marks where ``DESIGN.md`` pins down or corrects the paper.

=========================== ==============================================================
``eq:dynamicSystem``,        :func:`jcbf.model.env.step` (``p(t+1) = p(t) + dt u(t)``):
``eq:linearsystemdynamics``  single integrators, the Euler step of dt = 0.05 s (DESIGN 1);
                             the velocity of an agent is its last applied control.
``eq:decentralizedControl``  :func:`jcbf.model.controller.clf_cbf_controls`: agent i's
``Policy``                   control depends on its neighbours only
                             (:func:`jcbf.model.graph.agent_neighbours`,
                             :func:`~jcbf.model.graph.obstacle_neighbours`; sigma = 2 m).
                             Capped variant (documented approximation): the K nearest
                             by clearance, :func:`jcbf.model.tables.step_tables`, each
                             solve certified by
                             :func:`~jcbf.model.controller.dropped_row_violations`.
``eq:CLF``, ``eq:CLF_robots`` :func:`jcbf.model.cbf.agent_qp` (the CLF row), with
                             ``V_i = ||p_i - d_i||^2`` and the slack on the right-hand side.
``eq:CBF_robots_obs``        :func:`jcbf.model.cbf.barrier`:
                             ``h = ||p_i - p_j||^2 - (R_i + R_j)^2``.
``eq:CBFConstraints``        :func:`jcbf.model.cbf.class_k`: ``alpha(h) = zeta max(h, 0)^eta``
                             (the clamp at h <= 0 is DESIGN's: finite gradients).
``eq:nu_CBF``                :func:`jcbf.model.cbf.agent_qp` (the agent and obstacle rows);
                             ``neighbour_model="reciprocal"`` is a documented, switchable
                             variant (README, Safety).
``eq:ECBF-ZCBF-QP``          :func:`jcbf.model.qp.solve` on :class:`jcbf.model.qp.CLFCBFQP`
                             (``||u||^2 + xi delta^2``; DESIGN writes the squared norm the
                             paper means); box ``|u_k| <= u_max`` (DESIGN 1).
``eq:CBFControlset``,        :func:`jcbf.model.qp.inequality_form` (the rows and the box);
``eq:feasible_condtion``     the verdict ``INFEASIBLE`` is exact in
                             :func:`jcbf.model.qp.exact.solve_inequality_form`; then u = 0.
``eq:safety1``,              :func:`jcbf.model.env.in_collision` and
``eq:safety2``,              :func:`jcbf.rollout.metrics.episode_metrics` (collisions, min
``eq:safety``                clearance) with full radii ``R_i + R_j`` (DESIGN 1; the paper's
                             ``(R_i + R_j)/2`` is a slip).
``eq:convergence``           :func:`jcbf.model.env.step` (``reached`` within goal_tol) and
                             the metrics ``success``, ``spl`` (DESIGN 2).
``eq:cbf_policy``            :class:`jcbf.policies.OnlineCBF`: theta_i from agent i's local
                             view; :mod:`jcbf.policies.distribution` is the distribution.
``eq:GNN``                   :class:`jcbf.policies.gnn.GNNTrunk` over
                             :func:`jcbf.policies.features.local_graph` (the rich features
                             are a documented variant; ``ego_features=False`` is the paper's).
``eq:reward``                :func:`jcbf.model.env.agent_reward` (DESIGN 1 fixes the sign
                             of the navigation term; the collision penalty is optional).
``eq:expectedDiscounted``    :func:`jcbf.train.returns.compute_gae` and
                             :func:`jcbf.train.ppo.losses.ppo_loss` (PPO on the discounted
                             return). Deviation: each agent's own return and critic, and
                             the time cap cut without a bootstrap, where the paper and
                             DESIGN 1 use the team return with truncation (README,
                             Training, says why; a later change adds the team objective).
=========================== ==============================================================
"""
