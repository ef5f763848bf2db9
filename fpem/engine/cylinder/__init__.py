"""The thermodynamics of the charge: the analytic cylinder pressure, heat release and wall
heat, residual gas, the trapped charge of each cylinder and cycle and its compiled lookups,
the end gas's knock and the spark map calibrated on the model."""
