"""Print a ``[spark]`` section at MBT (less the idle retard) for an engine definition.

    python scripts/mbt_spark_map.py ENGINE [--step-deg 0.5]

MBT is the advance of the largest gross IMEP of the engine's own cylinder-pressure model at
each speed and manifold pressure of the map (fpem/engine/cylinder/spark_calibration.py); below
150 rad/s the idle retard of thesis_i4's map is taken off (8 deg at idle, 4 deg at
100 rad/s).  Paste the output into the engine file; about 10 s per engine.
"""

from __future__ import annotations

import argparse
import sys

from fpem.definition import load_engine
from fpem.engine.params import EngineParams
from fpem.engine.cylinder.spark_calibration import mbt_spark_map, spark_section_toml
from fpem.shipped import resolve_engine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("engine", help="engine file or shipped engine name")
    ap.add_argument("--step-deg", type=float, default=0.5, help="rounding of the advance")
    args = ap.parse_args(argv)
    engine = load_engine(resolve_engine(args.engine))
    params = EngineParams.from_engine(engine)
    section = mbt_spark_map(params, step_deg=args.step_deg, progress=lambda w, row: print(
        f"  {w:g} rad/s: {', '.join(f'{a:.1f}' for a in row)}", file=sys.stderr, flush=True))
    sys.stdout.write(spark_section_toml(
        section, "MBT of this model less the idle retard (scripts/mbt_spark_map.py)"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
