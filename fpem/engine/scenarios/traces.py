"""The CSV of one run's traces (``traces.csv`` of a scenario folder)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from fpem.engine.march.result import EngineResult
from fpem.engine.scenarios.common import _reactions_at

__all__ = ["MAX_CSV_ROWS"]

#: A CSV holds at most this many rows; longer runs are written at every k-th node
#: (the stride is in ``summary.json``).
MAX_CSV_ROWS = 20000


def _write_csv(path: Path, r: EngineResult) -> int:
    """Write the traces of one run; returns the stride (every k-th grid node)."""
    n = r.time.size
    stride = max(1, math.ceil(n / MAX_CSV_ROWS))
    sl = slice(None, None, stride)
    cols = {"time_s": r.time, "crank_angle_rad": r.crank_angle, "speed_rad_s": r.speed,
            "manifold_pressure_pa": r.manifold_pressure, "fuel_film_kg": r.fuel_film,
            "throttle_deg": r.throttle_deg, "crank_torque_nm": r.crank_torque,
            "delivered_air_fuel_ratio": r.delivered_air_fuel_ratio}
    n_cyl = r.engine.n_cylinders
    per = {}
    if r.cylinder_pressure is not None:
        per["cylinder_pressure_pa"] = r.cylinder_pressure
    if r.piston_force is not None:
        per["piston_force_n"] = r.piston_force
    heads = list(cols)
    data = [np.asarray(v)[sl] for v in cols.values()]
    for key, arr in per.items():
        stem, unit = key.rsplit("_", 1)
        for b in range(n_cyl):
            heads.append(f"{stem}_{b + 1}_{unit}")
            data.append(arr[sl, b])
    if r.realization != "mvem":
        idx = np.arange(n)[sl]
        reac = _reactions_at(r, idx)
        pos = r.piston_position[sl]
        for b in range(n_cyl):
            heads.append(f"rod_tension_{b + 1}_n")
            data.append(reac.rod_tension[:, b])
        for b in range(n_cyl):
            heads.append(f"piston_position_{b + 1}_m")
            data.append(pos[:, b])
    fired = r.fired[sl]
    for b in range(n_cyl):
        heads.append(f"fired_{b + 1}")
        data.append(fired[:, b].astype(int))
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(heads)
        cols_text = [np.char.mod("%d", d) if d.dtype.kind in "iub" else
                     np.char.mod("%.9g", d) for d in data]
        w.writerows(zip(*cols_text))
    return stride
