"""The whole engine in time: its state and right-hand side, the crank-angle grid and
integrator of a run or a batch, the compiled segment sweeps, the result, and the force law
of a held operating point."""
