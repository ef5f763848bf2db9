"""Steady states of the engine: the mean-value equilibrium, the operating point of
``fpem steady`` and the spark map calibrated on the model."""
