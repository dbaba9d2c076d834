"""push-franka: a Franka-like arm pushes a bottle-like object, simulated with contact in MuJoCo MJX.

Modules:

* :mod:`~mjx_robust.systems.push.scene`: the MJCF scene (PyMJCF composition of ``models/*.xml``), the
  pre-push configuration (mink IK), and per-object models (functional in MJX, recompiled on CPU);
* :mod:`~mjx_robust.systems.push.control`: task-space impedance and force control with gravity
  compensation, one law for both back ends;
* :mod:`~mjx_robust.systems.push.episode`: the MJX episode, its outcome and cost, and exact gradients
  (forward mode through the physics inside a ``custom_vjp``);
* :mod:`~mjx_robust.systems.push.policy`: the planning MLP (the design) and the object prior;
* :mod:`~mjx_robust.systems.push.setup`: the scenario's parameters, set-up and :class:`~mjx_robust.Problem`;
* :mod:`~mjx_robust.systems.push.scenarios`: the registered scenario;
* :mod:`~mjx_robust.systems.push.cpu`: the same episode on CPU MuJoCo;
* :mod:`~mjx_robust.systems.push.validate`: ``mjx-robust validate --backend cpu``;
* :mod:`~mjx_robust.systems.push.record`: the rerun drawing of episodes.

CPU notes (jaxlib 0.10.2, measured on the 2-core development machine):

* XLA's new CPU fusion emitters turn MJX's kinematics into code about a thousand times slower
  (1.5 s against 0.4 ms for one ``mjx.kinematics`` of this arm): set :data:`mjx_robust.xla_cpu.CPU_XLA_FLAGS`
  (``--xla_cpu_use_fusion_emitters=false``, plus two precautions against known jaxlib 0.10.2
  CPU hangs: no YNN fusion, jax-ml/jax#39257, and single-threaded Eigen) in ``XLA_FLAGS``
  before JAX creates its CPU client (:func:`mjx_robust.xla_cpu.cpu_xla_flags`).
* Batched gradient episodes hung forever: both threads of XLA's pool sat in batched LAPACK
  triangular solves (``lapack_strsm`` / ``ParallelBatchMap``) waiting for each other. The
  physics therefore avoids LAPACK where it can: the controller solves its small SPD systems
  with an unrolled Cholesky (:func:`mjx_robust.systems.push.control.solve_spd`) and MJX factorises the
  inertia sparsely (plain JAX). MJX's Newton solver still calls LAPACK on its 13 x 13 Hessian;
  batches of 700 gradient lanes (the engine's prediction step) ran without hanging.
* ``vmap`` of ``jvp`` with a shared primal ran MJX's solver 20 to 500 times slower, erratically;
  each forward-mode direction therefore gets its own lane (:mod:`mjx_robust.systems.push.episode`).

GPUs are not affected by these flags.
"""
