"""Pure-JAX multi-robot environments and the pieces they share.

* :mod:`~mjx_robust.envs.bezier`: Bernstein-form Bezier curves (one matrix product per rollout);
* :mod:`~mjx_robust.envs.integrators`: saturated single-integrator and PD double-integrator tracking (``lax.scan``);
* :mod:`~mjx_robust.envs.smooth`: the paper's smooth min/max and a norm with a finite gradient at 0;
* :mod:`~mjx_robust.envs.graph`: soft adjacency, Laplacian, ``lambda_2`` with a gradient that stays finite at repeated eigenvalues;
* :mod:`~mjx_robust.envs.search`: the search-evasion game (scenarios ``search-*``);
* :mod:`~mjx_robust.envs.formation`: drones in wind keeping a connected formation (scenarios ``formation-*``).

Each environment is a frozen dataclass of plain parameters with ``rollout(x, y)`` and
``cost(x, y)`` for one design and one exogenous sample; the engine vmaps them.
"""
