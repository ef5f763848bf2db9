"""The gas side of the crank-angle integrator for realizations a and MVEM: the cycle-mean
torques of the quasi-steady charge at the grid nodes (realization b's is
:class:`fpem.engine.march.cycle_forcing.GasForcing`; the same interface)."""

from __future__ import annotations

import numpy as np

from fpem.engine.commands.inputs import EngineInputs
from fpem.engine.march.crank_grid import CrankGrid
from fpem.engine.params import EngineParams

__all__ = ["MeanForcing"]


class MeanForcing:
    """``dE/dtheta`` of realizations a and MVEM: the cycle-mean ``tau_i - tau_p`` of the
    quasi-steady charge at each node."""

    direct = False

    def __init__(self, params: EngineParams, inputs: EngineInputs, grid: CrankGrid):
        self.params, self.inputs, self.grid = params, inputs, grid
        self.healthy = inputs.misfire.is_healthy

    def segment(self, idx: np.ndarray, theta: np.ndarray, j=None) -> dict:
        fired = None
        if not self.healthy:
            fired = self.inputs.misfire.fired(self.params.engine, theta)
            if fired.all():
                fired = None
        return dict(j=idx % self.grid.n if j is None else j, fired=fired, theta=theta)

    def gas_term(self, seg: dict, p_man, omega, t) -> np.ndarray:
        fired = np.ones((p_man.size, self.params.engine.n_cylinders), bool) \
            if seg["fired"] is None else seg["fired"]
        ti, tp = self.params.indicated_torques(self.inputs, p_man, fired, omega, t)
        if self.grid.gravity_torque is not None:       # [world] gravity: the weights' work
            return ti - tp + self.grid.gravity_torque[seg["j"]]
        return ti - tp

    def commit(self, seg: dict) -> None:
        pass
