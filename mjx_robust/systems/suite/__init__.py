"""Scenes on the MJX builder (:mod:`mjx_robust.mjx`): ``cartpole-lqr``, ``walker-stand``, ``finger-turn``, ``push-box``.

Modules: :mod:`~mjx_robust.systems.suite.scenes` (the cart-pole and the walker: models,
controllers, priors, failures), :mod:`~mjx_robust.systems.suite.contact` (the two contact-rich
scenes: dm-control's finger turning its spinner, a paddle pushing a box),
:mod:`~mjx_robust.systems.suite.setup` (parameters and problems),
:mod:`~mjx_robust.systems.suite.scenarios` (registration),
:mod:`~mjx_robust.systems.suite.record` (rerun drawing), :mod:`~mjx_robust.systems.suite.validate`
(``mjx-robust validate --backend cpu``). The MJX episode, its gradients and the CPU MuJoCo replay
are the builder's, not this family's.
"""
