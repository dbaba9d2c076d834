"""``toy-gaussian``: a system whose failure and repair posteriors are Gaussian in closed form.

* :mod:`~mjx_robust.systems.toy.model`: parameters, the problem and the closed forms;
* :mod:`~mjx_robust.systems.toy.scenarios`: the registered scenario;
* :mod:`~mjx_robust.systems.toy.record`: its rerun drawing.
"""
