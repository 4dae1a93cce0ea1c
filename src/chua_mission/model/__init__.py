"""The paper's model in pure numpy: oscillator, schedule, graphs, laws, simulation, predictor.

No I/O, no asyncio, no MAVLink may be imported here. Modules (equation labels of the paper):

* :mod:`.oscillator` - eq:chua: ``ChuaParams``, ``chua_rhs``, ``ChuaStepper`` (RK4, also the
  xi_1 stage values), ``state_bank`` (Section V-A), ``extend_bank``.
* :mod:`.schedule` - eq:schedule, eq:band, eq:windows: ``RateParams``, ``rate`` (the only
  place the progress rate is computed), ``band``, ``windows``.
* :mod:`.graphs` - ``Graph`` (edge lists), Laplacians, Lemma 1 (``unanchored_components``),
  ``leader_matrix`` (M_L), ``follower_matrices`` (K_F, C_F), ``lambda_min``.
* :mod:`.formation` - ``ring_offsets``, ``r_geom`` (eq:geom), ``route``, ``reference``
  (eq:reference).
* :mod:`.laws` - eq:leader and eq:follower_law per agent (``leader_velocity``,
  ``follower_acceleration``) and stacked; ``Gains``.
* :mod:`.trials` - ``InitialState``, the paper's random-trial recipe (``draw_ensemble``), the
  ``[initial]`` run (``explicit_state``), timing-ensemble states.
* :mod:`.simulation` - ``simulate`` (fast RK4 of the closed loop), ``run_metrics``;
  :mod:`.swarm_stepper` its swarm step; :mod:`.direct` - ``simulate_direct`` (its direct
  transcription); :mod:`.timing` - ``simulate_timing``; :mod:`.convergence` -
  ``convergence_demo``.
* :mod:`.predictor` - the constant-velocity predictor of Section V-B.
* :mod:`.experiment` - ``run_experiment`` / ``run_timing`` and JSON-ready ``summary``.
* :mod:`.sampled` - the sampled-data closed loop used by the feasibility check.
* :mod:`.lookahead` - delay-compensated law inputs: each agent's state predicted over the
  delay to its command from its identified inner loop and the commands already sent.
"""
