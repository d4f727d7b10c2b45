"""The model: geometry, barrier functions, the per-agent CLF-CBF QP, the controller, the
environment (DESIGN 1). Everything here is written for one environment; callers vmap.

* :mod:`~jcbf.model.cbf_params`: the typed CBF parameters a policy hands the QPs;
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

============================== ===========================================================
label                          the one function that implements it
============================== ===========================================================
``eq:dynamicSystem``           :func:`jcbf.model.env.step`: the agents' system, single
                               integrators; an agent's velocity is its last control.
``eq:linearsystemdynamics``    :func:`jcbf.model.env.step`: ``p(t+1) = p(t) + dt u(t)``,
                               the Euler step of dt = 0.05 s (DESIGN 1).
``eq:decentralizedControlPolicy`` :func:`jcbf.model.controller.clf_cbf_controls`: agent
                               i's control from its neighbours within sigma only (capped
                               variant, a documented approximation: the K nearest by
                               clearance, :func:`jcbf.model.tables.step_tables`, each
                               solve certified against the rows it drops).
``eq:CLF``                     :func:`jcbf.model.cbf.agent_qp` (its CLF row):
                               ``V_i = ||p_i - d_i||^2``.
``eq:CLF_robots``              :func:`jcbf.model.cbf.agent_qp` (its CLF row with the slack
                               delta): ``2 (p_i - d_i)^T u + eps V_i <= delta``.
``eq:relative_degree``         :func:`jcbf.model.cbf.agent_qp` (the left sides of its CBF
                               rows): for single integrators ``dh/dt = 2 (p_i - p_j)^T
                               (u_i - v_j)``, relative degree one, so each row is linear
                               in u_i.
``eq:CBF_robots_obs``          :func:`jcbf.model.cbf.barrier`:
                               ``h = ||p_i - p_j||^2 - (R_i + R_j)^2``.
``eq:CBFConstraints``          :func:`jcbf.model.cbf.class_k`: ``alpha(h) = zeta
                               max(h, 0)^eta`` (the clamp at h <= 0 is DESIGN's: finite
                               gradients).
``eq:nu_CBF``                  :func:`jcbf.model.cbf.agent_qp` (the agent and obstacle
                               rows); ``neighbour_model="reciprocal"`` is a documented,
                               switchable variant.
``eq:ECBF-ZCBF-QP``            :func:`jcbf.model.qp.solve` on :class:`jcbf.model.qp.CLFCBFQP`
                               (``||u||^2 + xi delta^2``, the squared norm the paper
                               means; the box ``|u_k| <= u_max`` is DESIGN 1's).
``eq:CBFControlset``           :func:`jcbf.model.qp.inequality_form`: the rows and the box,
                               the set of admissible controls.
``eq:feasible_condtion``       :func:`jcbf.model.qp.exact.solve_inequality_form`: its
                               ``INFEASIBLE`` verdict is exact; the agent then applies
                               u = 0 (:func:`jcbf.model.controller.clf_cbf_controls`).
``eq:safety1``                 :func:`jcbf.model.env.in_collision`: agent-agent overlap
                               with the full radii ``R_i + R_j`` (the paper's
                               ``(R_i + R_j)/2`` is a slip, DESIGN 1).
``eq:safety2``                 :func:`jcbf.model.env.in_collision`: agent-obstacle
                               overlap.
``eq:safety``                  :func:`jcbf.rollout.metrics.episode_metrics`: collisions
                               and the minimum clearance of an episode (DESIGN 2).
``eq:convergence``             :func:`jcbf.model.env.step`: ``reached`` within goal_tol,
                               sticky; the metrics ``success`` and ``spl`` (DESIGN 2).
``eq:cbf_policy``              :class:`jcbf.policies.OnlineCBF`: theta_i from agent i's
                               local view, through :mod:`jcbf.policies.distribution`.
``eq:GNN``                     :class:`jcbf.policies.gnn.GNNTrunk` over
                               :func:`jcbf.policies.features.local_graph` (the rich
                               features are a documented variant; ``ego_features=False``
                               is the paper's).
``eq:reward``                  :func:`jcbf.model.env.agent_reward` (DESIGN 1 fixes the sign
                               of the navigation term; the collision penalty is optional).
``eq:expectedDiscounted``      :func:`jcbf.train.ppo.losses.ppo_loss`: PPO on the
                               discounted team return with the team critic (the default
                               ``PPOConfig.objective = "team"``, truncation bootstrapped,
                               DESIGN 1); ``"individual"`` is the documented ablation.
============================== ===========================================================
"""
