"""The cranking engine: the reduced FPEM mechanism turned by a starter against the
compression of motored cylinders (spark plugs in or out) and the friction at cranking speed.

- :mod:`fpem.engine.cranking.starter`: ``[starter]``, the DC starter's torque on the crank;
- :mod:`fpem.engine.cranking.cylinder`: ``[cranking]``, the motored cylinder's gas exchange,
  wall heat and the low-speed friction;
- :mod:`fpem.engine.cranking.kernel`: the compiled right-hand side and RK4;
- :mod:`fpem.engine.cranking.simulation`: the model, its run and its result;
- :mod:`fpem.engine.cranking.metrics`: mean speed, ripple, dips and spin-up of a run or a
  capture's teeth;
- :mod:`fpem.engine.cranking.command`: ``fpem cranking simulate``.
"""
