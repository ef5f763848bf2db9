"""The Cantera family: the FPEM's cylinder against the first-law cylinder."""

import pytest

import fpem
from fpem.definition import engine_from_dict
from fpem.validation import cantera_checks
from shipped_paths import ENGINES_DIR


@pytest.fixture(scope="module")
def i4():
    return fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")


@pytest.mark.slow
def test_rows_of_one_point_and_a_gross_error(i4):
    """Part load of thesis_i4: every row present with a derived tolerance; the figures
    within their box (measured: peak 33.3 against 34.8 bar, reach 2.3 bar; closed-part
    IMEP 6.55 against 6.43 bar, reach 1.2 bar); the exponents outside the reference's
    ranges (the finding of docs/validation.md); the FPEM's heating value x 1.5 (the
    reference keeps the truth) puts peak pressure and IMEP outside the box."""
    cache = {}
    point = cantera_checks.compare_point(i4, i4, "part-load", *cantera_checks.PART_LOAD,
                                         cache=cache)
    rows = {r.name: r for r in cantera_checks.cantera_rows(point)}
    assert set(rows) == {f"cantera-part-load-{k}" for k in (
        "compression-exponent", "expansion-exponent", "peak-pressure", "peak-angle-deg",
        "closed-imep", "residual-fraction")}
    assert all(not r.required for r in rows.values())
    assert rows["cantera-part-load-peak-pressure"].passed
    assert rows["cantera-part-load-closed-imep"].passed
    assert not rows["cantera-part-load-compression-exponent"].passed
    assert 1.28 < point["compression"]["lo"] < point["compression"]["hi"] < 1.36
    data = i4.to_dict()
    data["combustion"]["heating_value"] *= 1.5
    wrong = engine_from_dict(data)
    bad = {r.name: r for r in cantera_checks.cantera_rows(cantera_checks.compare_point(
        i4, wrong, "part-load", *cantera_checks.PART_LOAD, cache=cache))}
    assert not bad["cantera-part-load-peak-pressure"].passed
    assert not bad["cantera-part-load-closed-imep"].passed


def test_an_engine_without_spark_is_compared_at_its_calibrated_spark():
    """No [spark] and no combustion.spark_advance_deg: the family takes the spark the runs
    take (the map calibrated on the model), not a missing constant."""
    from fpem.engine.params import EngineParams, calibrated_spark_map
    from fpem.validation.cantera_checks import _spark_deg
    data = fpem.load_engine(ENGINES_DIR / "single_offset.toml").to_dict()
    data.pop("spark")
    data["combustion"].pop("spark_advance_deg", None)
    data["assumptions"] = {k: v for k, v in data.get("assumptions", {}).items()
                           if not k.startswith("spark.")}
    eng = fpem.engine_from_dict(data, source="single_offset without spark")
    want = float(calibrated_spark_map(EngineParams.from_engine(eng))(0.0, 150.0, 60e3))
    assert _spark_deg(eng, 60e3, 150.0) == want        # the same map evaluated: exact
