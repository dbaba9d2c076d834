"""dm-control suite models on the MJX builder (:mod:`mjx_robust.mjx`): ``cartpole-lqr`` and ``walker-stand``.

Modules: :mod:`~mjx_robust.systems.suite.scenes` (the two scenes: models, controllers, priors,
failures), :mod:`~mjx_robust.systems.suite.setup` (parameters and problems),
:mod:`~mjx_robust.systems.suite.scenarios` (registration),
:mod:`~mjx_robust.systems.suite.record` (rerun drawing), :mod:`~mjx_robust.systems.suite.validate`
(``mjx-robust validate --backend cpu``). The MJX episode, its gradients and the CPU MuJoCo replay
are the builder's, not this family's.
"""
