"""Print the Cantera family's figures of every shipped engine with ``[combustion]`` as the
markdown table of docs/validation.md ("7. Cylinder family"), and each row's largest
error / tolerance.

    python scripts/cantera_table.py [ENGINE ...]        (about 10 s per engine)

The figures are :func:`fpem.validation.cantera_checks.compare_point`'s, the tolerances its
rows' (:func:`fpem.validation.cantera_checks.cantera_rows`): what ``fpem validate`` checks.
"""

from __future__ import annotations

import sys

from fpem.definition import load_engine
from fpem.shipped import resolve_engine
from fpem.validation import cantera_checks as cc

ENGINES = ("flat_twin", "inline3", "single_offset", "thesis_i4", "thesis_lumped", "v6_60",
           "mitsubishi_6g75")


def rows(name: str, worst: dict) -> list[str]:
    """The table's lines for engine ``name``; ``worst`` collects error / tolerance."""
    from reference_sims.cantera_cylinder import CanteraCylinder
    eng = load_engine(resolve_engine(name))
    ref = CanteraCylinder(eng)
    out = []
    for label, p, w in cc.operating_points(eng):
        pt = cc.compare_point(eng, eng, label, p, w, ref)
        checks = {r.name.split(f"cantera-{label}-")[1]: r for r in cc.cantera_rows(pt)}
        for k, r in checks.items():
            if r.required and r.tolerance > 0:
                worst[k] = max(worst.get(k, 0.0), r.max_abs_error / r.tolerance)
        c, e, n, rf = pt["compression"], pt["expansion"], pt["nominal"], pt["reference"]
        res, mot = pt["residual"], pt["motored_tdc"]
        tol = lambda key, s=1.0: checks[key].tolerance / s           # noqa: E731
        out.append(
            f"| {eng.name} | {label} ({p / 1e3:.1f} kPa, {w:.0f} rad/s, spark "
            f"{pt['spark_advance_deg']:.1f}) | {c['fpem']:.3f} / {c['lo']:.3f}-{c['hi']:.3f} "
            f"| {e['fpem']:.3f} / {e['lo']:.3f}-{e['hi']:.3f} | {n['peak_pressure'] / 1e5:.2f} / "
            f"{rf['peak_pressure'] / 1e5:.2f} (tol {tol('peak-pressure', 1e5):.2f}) | "
            f"{n['peak_angle_deg']:.1f} / {rf['peak_angle_deg']:.1f} (tol "
            f"{tol('peak-angle-deg'):.1f}) | {n['closed_imep'] / 1e5:.2f} / "
            f"{rf['closed_imep'] / 1e5:.2f} (tol {tol('closed-imep', 1e5):.2f}) | "
            f"{res['fpem']:.3f} / {res['reference']:.3f} | {mot['fpem'] / 1e5:.2f} / "
            f"{mot['reference'] / 1e5:.2f} |")
        print(f"  {name} {label} done", file=sys.stderr, flush=True)
    return out


def main(argv=None) -> int:
    names = (argv if argv is not None else sys.argv[1:]) or ENGINES
    worst: dict = {}
    lines = ["| engine | point | k_c | k_e | peak pressure | peak angle (deg ATDC) | "
             "closed-part IMEP | residual | motored p(TDC) |", "|---|---|---|---|---|---|---|---|---|"]
    for name in names:
        lines += rows(name, worst)
    print("\n".join(lines))
    print("\nlargest error / tolerance of each required row: " + ", ".join(
        f"{k} {v:.2f}" for k, v in worst.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
