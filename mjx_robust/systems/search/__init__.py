"""Multi-robot search-evasion (scenarios ``search-3v5``, ``search-6v10``, ``search-12v20``).

* :mod:`~mjx_robust.systems.search.model`: the game (:class:`SearchEnv`, its parameters,
  rollout and cost);
* :mod:`~mjx_robust.systems.search.setup`: the problem of a parameter set;
* :mod:`~mjx_robust.systems.search.scenarios`: the registered scenarios;
* :mod:`~mjx_robust.systems.search.record`: the rerun drawing of seekers and predicted hiders.
"""
