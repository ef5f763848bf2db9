"""Steady states of the engine: the mean-value equilibrium at a throttle and the throttle
for a speed (the march's default start)."""
