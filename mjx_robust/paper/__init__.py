"""The paper's experiments on top of the toolkit (Dawson & Fan, CoRL 2023).

Nothing in the core imports this package; it reads what the core writes (run folders, run
records) and judges it against the paper:

* :mod:`~mjx_robust.paper.claims`: the paper's claims as tests over run records, one verdict each;
* :mod:`~mjx_robust.paper.coverage`: the search plans' uncovered area that one claim needs;
* :mod:`~mjx_robust.paper.report`: the claims section of ``mjx-robust report --claims``;
* :mod:`~mjx_robust.paper.sanity`: the per-scenario sanity table (``mjx-robust sanity``);
* :mod:`~mjx_robust.paper.efficacy`: does the repair repair? (``mjx-robust report --efficacy``).
"""
