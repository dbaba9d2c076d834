"""The systems, one folder per family, all of the same shape.

Each ``mjx_robust/systems/<family>/`` holds its model code, ``setup.py`` (the frozen
parameter dataclass that is the default config, the set-up and ``make_problem``; the toy
keeps them in ``model.py``), ``scenarios.py`` (only the registered specs: each with its own
description, failure text, dimensions and the paper's run settings, naming its recorder and
validator lazily by string), ``record.py`` (the rerun drawing of failure modes) and, where it
has one, ``validate.py`` (replay on a second simulator back end). The core's registry
(:mod:`mjx_robust.scenarios`) maps each scenario name to its family's ``scenarios`` module. :mod:`~mjx_robust.systems.common` holds what the pure-JAX
families share (Bezier paths, tracking integrators, smooth min/max, graphs).

=========  ==============================================================  ===============
family     scenarios                                                       simulator
=========  ==============================================================  ===============
toy        toy-gaussian                                                    closed form
search     search-3v5, search-6v10, search-12v20                           pure JAX
formation  formation-5, formation-10                                       pure JAX
grid       grid-14, grid-57                                                pure JAX (AC flow)
f16        f16-gcas                                                        pure JAX
push       push-franka                                                     MuJoCo MJX
=========  ==============================================================  ===============
"""
