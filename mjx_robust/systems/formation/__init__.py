"""Drone formation control in wind (scenarios ``formation-5``, ``formation-10``).

* :mod:`~mjx_robust.systems.formation.model`: the drones, the wind MLP, the comm graph and the
  cost (:class:`FormationEnv`, which is also the scenarios' parameters);
* :mod:`~mjx_robust.systems.formation.setup`: the problem of a parameter set;
* :mod:`~mjx_robust.systems.formation.scenarios`: the registered scenarios;
* :mod:`~mjx_robust.systems.formation.record`: the rerun drawing.
"""
