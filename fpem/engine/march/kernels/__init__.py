"""The march's compiled kernels (numba): what runs node by node or sweep by sweep.

* :mod:`~fpem.engine.march.kernels.step_kernel`: the default march, node by node
  (fourth-order Adams-Moulton), of every realization and charge;
* :mod:`~fpem.engine.march.kernels.sweep_kernel`: the fixed-point sweeps of one segment
  (realization b, the conserved charge) and the spark look-up both marches share;
* :mod:`~fpem.engine.march.kernels.kink_kernel`: the quadrature's correction at a throttle
  profile's breakpoints, for both marches;
* :mod:`~fpem.engine.march.kernels.mean_kernel`: the quasi-steady charge at one node
  (realizations a and MVEM, and b's quasi-steady charge);
* :mod:`~fpem.engine.march.kernels.segment_kernels`: a segment's first guess, recorded
  cylinder pressures and fuel film, and a run's cycle work;
* :mod:`~fpem.engine.march.kernels.input_calls`: the inputs' Python callables, called from
  the step march.

The modules around them in :mod:`fpem.engine.march` pack the kernels' arrays
(:mod:`~fpem.engine.march.segment_sweep`, :mod:`~fpem.engine.march.mean_step`) and keep the
run's bookkeeping (:mod:`~fpem.engine.march.integrator`).
"""
