"""The sensitivity self-test (fpem.validation.sensitivity): perturbed engines, the claim
rule, the table and the run's verdict."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import fpem
from fpem.cli import main as cli_main
from fpem.definition import EngineDefinitionError
from fpem.validation import runner, sensitivity, state
from fpem.validation.checks import CheckResult
from metrics_schema import validate_metrics_file
from shipped_paths import ENGINES_DIR

I4 = ENGINES_DIR / "thesis_i4.toml"


@pytest.fixture(scope="module")
def i4():
    return fpem.load_engine(I4)


def test_perturbations_change_what_they_say(i4):
    by = {p.name: p.apply(i4) for p in sensitivity.PERTURBATIONS[:5]}
    # five of the mechanism, four of the engine half, gravity (engines with gravity only)
    assert len(sensitivity.PERTURBATIONS) == 10
    assert not [p for p in sensitivity.PERTURBATIONS if p.name == "gravity-x1.01"][0] \
        .applies_to(i4)
    a, b = i4.arrays, {k: e.arrays for k, e in by.items()}
    np.testing.assert_allclose(b["piston-mass-x1.001"].piston_mass, 1.001 * a.piston_mass)
    np.testing.assert_allclose(b["rod-inertia-x1.01"].rod_inertia, 1.01 * a.rod_inertia)
    assert by["crank-inertia-x1.001"].crankshaft.inertia == pytest.approx(
        1.001 * i4.crankshaft.inertia)
    com = [c.rod.com_from_big_end for c in by["rod-com+0.1%"].cylinders]
    np.testing.assert_allclose(com, [c.rod.com_from_big_end + 1e-3 * c.rod.length
                                     for c in i4.cylinders])
    throws = [c.throw_deg for c in by["throw-2+0.01deg"].cylinders]
    assert throws == pytest.approx([c.throw_deg + (0.01 if c.index == 2 else 0.0)
                                    for c in i4.cylinders])
    # each changes only its own parameter
    for name, e in by.items():
        assert e.name == i4.name and e.sections == i4.sections
        changed = [k for k in ("piston_mass", "rod_inertia", "rod_com", "throw")
                   if not np.array_equal(getattr(e.arrays, k), getattr(a, k))]
        changed += ["crank"] if e.crankshaft != i4.crankshaft else []
        assert len(changed) == 1, (name, changed)
    single = fpem.load_engine(ENGINES_DIR / "single_offset.toml")
    assert not [p for p in sensitivity.PERTURBATIONS if p.name.startswith("throw")][0] \
        .applies_to(single)
    # the engine half: each scales one key of its section and nothing else
    half = {"manifold-volume-x1.01": ("intake", "manifold_volume", 1.01),
            "discharge-coefficient-x1.01": ("intake", "discharge_coefficient", 1.01),
            "compression-exponent+0.5%": ("combustion", "polytropic_compression", 1.005),
            "compression-ratio+0.5%": ("combustion", "compression_ratio", 1.005)}
    for p in sensitivity.PERTURBATIONS[5:9]:         # gravity-x1.01 is tested on its own
        section, key, factor = half[p.name]
        e = p.apply(i4)
        assert e.section(section)[key] == pytest.approx(factor * i4.section(section)[key],
                                                        rel=1e-15)
        assert {k for k in i4.section(section) if e.section(section)[k] !=
                i4.section(section)[k]} == {key}
        assert e.crankshaft == i4.crankshaft and e.cylinders == i4.cylinders
    bare = fpem.load_engine(ENGINES_DIR / "thesis_lumped.toml")
    assert all(p.applies_to(bare) == bool(bare.sections.get(p.section))
               for p in sensitivity.PERTURBATIONS[5:])


def _check(name, reference, err, tol):
    return CheckResult(name=name, reference=reference, passed=err <= tol, max_abs_error=err,
                       max_rel_error=err, tolerance=tol, unit="-")


def test_claim_rule():
    """Claimed when the FPEM moves by more than twice the tolerance; reference-only checks
    claim nothing; a claim that is not detected fails the run."""
    p = sensitivity.PERTURBATIONS[0]
    base = _check("crank-acceleration", "pinocchio-urdf", 0.1, 1.0)
    row = sensitivity._row(_check("crank-acceleration", "pinocchio-urdf", 2.5, 1.0), base, 2.4, p)
    assert row["claimed"] and row["detected"] and row["error_over_tolerance"] == 2.5
    row = sensitivity._row(_check("crank-acceleration", "mujoco-soft", 1.5, 1.0), base, 1.9, p)
    assert not row["claimed"] and row["detected"]
    missed = sensitivity._row(_check("crank-acceleration", "x", 0.9, 1.0), base, 2.1, p)
    assert missed["claimed"] and not missed["detected"]
    ref_only = sensitivity._row(_check("energy-drift-zero-input", "x", 0.1, 1.0), base, 5.0, p)
    assert not ref_only["claimed"] and ref_only["move"] == 0.0
    assert sensitivity.sensitivity_passed([row, ref_only])
    assert not sensitivity.sensitivity_passed([row, missed])
    header, rows = sensitivity.sensitivity_table([row, missed, ref_only])
    assert header == ["Check", "Reference", p.name]
    assert [r[2].split()[0] for r in rows] == ["yes", "MISSED", "-"]
    result = state.ValidationResult(engine=None, source="", checks=[base])
    assert result.passed
    result.sensitivity = [row, missed]
    assert not result.passed and result.missed == [missed]


def test_an_unmeasurable_move_fails():
    """A move that cannot be measured (NaN) used to claim nothing silently; now the cell
    breaks a rule and the run fails."""
    p = sensitivity.PERTURBATIONS[0]
    base = _check("crank-acceleration", "pinocchio-urdf", 0.1, 1.0)
    row = sensitivity._row(_check("crank-acceleration", "pinocchio-urdf", 0.5, 1.0), base,
                           float("nan"), p)
    assert not row["claimed"] and row["failed_rule"]
    assert not sensitivity.sensitivity_passed([row])
    assert sensitivity.sensitivity_table([row])[1][0][2].startswith("RULE")
    result = state.ValidationResult(engine=None, source="", checks=[base])
    result.sensitivity = [row]
    assert not result.passed and result.missed == [row]


def test_pinned_claims_fail_a_loosened_tolerance():
    """thesis_i4's pinned cells: claimed with their margin they pass; the same move against
    a tolerance 30 times looser (still claimed: 205 / 30 > 2) breaks the pin; a pinned
    check that did not run adds a failing row."""
    p = next(q for q in sensitivity.PERTURBATIONS if q.name == "throw-2+0.01deg")
    base = _check("trajectory-free-spin", "pinocchio-urdf", 0.1, 1.0)
    ok = sensitivity._row(_check("trajectory-free-spin", "pinocchio-urdf", 205.0, 1.0),
                          base, 205.0, p)
    loose = sensitivity._row(_check("trajectory-free-spin", "pinocchio-urdf", 205.0 / 30,
                                    1.0), base, 205.0 / 30, p)
    assert ok["claimed"] and loose["claimed"]
    rows = [ok]
    sensitivity._apply_pins("thesis-i4", rows, [p])
    assert not rows[0].get("failed_rule")
    # every other pinned cell of this perturbation did not run here: each adds a failing row
    assert all(r["failed_rule"] == "a pinned claim's check did not run" for r in rows[1:])
    assert len(rows) > 10
    rows = [loose]
    sensitivity._apply_pins("thesis-i4", rows, [p])
    assert "pinned claim" in rows[0]["failed_rule"]
    assert not sensitivity.sensitivity_passed(rows)
    # another engine has no pins
    rows = [dict(loose)]
    rows[0].pop("failed_rule", None)
    sensitivity._apply_pins("v6-60", rows, [p])
    assert rows == [loose] or not rows[0].get("failed_rule")


def test_quick_sensitivity_run(tmp_path, capsys, monkeypatch):
    """thesis_i4 with quick sizes through the CLI path: every cell written to metrics.json
    with the issue's keys, each tolerance-claimed detection made (Pinocchio and the exact
    path see every perturbation in every FPEM-comparing family), the table in report.md.
    The references keep the true engine: each of their runs (at dt, dt/2 or 2 dt, the
    doubled time constant) is computed once, in the ordinary run, and the five perturbed
    reruns compute only the true engine's FPEM in a reference's place."""
    computed: list[tuple[str, tuple]] = []
    phase = ["ordinary"]
    cached = state.RunState.cached

    def counting(self, key, compute):
        if key not in self.cache:
            computed.append((phase[0], key))
        return cached(self, key, compute)
    rows_of = sensitivity.sensitivity_rows

    def rerun(*args, **kw):
        phase[0] = "sensitivity"
        return rows_of(*args, **kw)
    monkeypatch.setattr(state.RunState, "cached", counting)
    monkeypatch.setattr(sensitivity, "sensitivity_rows", rerun)
    out = tmp_path / "sens"
    sizes = state.Sizes(**{**state.Sizes.quick().__dict__, "sensitivity": True})
    code = runner.run_cli([I4], out, sizes=sizes)
    keys = [k for _, k in computed]
    assert len(keys) == len(set(keys))
    assert ("zero-input", "mujoco-soft", "half") in keys
    assert ("free-spin", "pinocchio-urdf", "double") in keys
    again = [k for p, k in computed if p == "sensitivity"]
    assert again and all(sensitivity.FPEM_TRUE.name in k for k in again), again
    m = validate_metrics_file(out / "metrics.json")        # docs/metrics.schema.json
    rows = m["sensitivity"]
    assert code == 0 and m["passed"]
    assert rows and all({"check", "reference", "perturbation", "detected"} <= set(r)
                        for r in rows)
    applied = [p for p in sensitivity.PERTURBATIONS if p.applies_to(fpem.load_engine(I4))]
    assert {r["perturbation"] for r in rows} == {p.name for p in applied}
    assert not [r for r in rows if r["claimed"] and not r["detected"]]
    # the fluctuation count is informational (it never changes for these errors); the
    # thesis's count of Figure 4.3 claims nothing
    assert "fluctuation-count" not in {r["check"] for r in rows}
    blind = {"fluctuation-count-figure-4.3"} | set(sensitivity.REFERENCE_ONLY)
    mechanism = {p.name for p in sensitivity.PERTURBATIONS[:5]}
    for r in rows:
        if r["reference"] in ("pinocchio-urdf", "mujoco-exact") and r["check"] not in blind \
                and r["perturbation"] in mechanism:
            assert r["detected"] and r["claimed"], r
        # the engine half does not move the mechanism: nothing here claims or sees it (the
        # whole-engine checks that do are off at these sizes)
        if r["perturbation"] not in mechanism:
            assert not r["claimed"] and not r["detected"], r
    # MuJoCo's soft loops: the derived trajectory tolerances (and the fluctuation
    # amplitude) see every perturbation of these short runs
    trajectory = {"trajectory-free-spin", "fluctuation-amplitude", "trajectory-zero-input",
                  "trajectory-gas-force", "trajectory-gas-force-speed"}
    soft = [r for r in rows if r["reference"] == "mujoco-soft" and r["check"] in trajectory
            and r["perturbation"] in mechanism]
    assert len(soft) == len(trajectory) * len(mechanism)
    assert all(r["detected"] and r["claimed"] for r in soft), \
        [(r["check"], r["perturbation"]) for r in soft if not r["claimed"]]
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "### Sensitivity self-test" in md and "| crank-acceleration | mujoco-soft |" in md


def test_cli_flag(monkeypatch, tmp_path, capsys):
    seen = {}

    def fake(paths, out, sizes=None, jobs=None, sensitivity_for=None):
        seen.update(paths=paths, sizes=sizes, only=sensitivity_for)
        return 0
    monkeypatch.setattr(runner, "run_cli", fake)
    assert cli_main(["validate", "--sensitivity", "--out", str(tmp_path / "o")]) == 0
    assert seen["sizes"].sensitivity and seen["only"] is None
    assert cli_main(["validate", "--out", str(tmp_path / "o")]) == 0
    assert seen["sizes"] is None and seen["only"] is None
    # --all with the self-test on one engine: every engine validated, the self-test on i4
    assert cli_main(["validate", "--all", "--sensitivity", "thesis_i4",
                     "--out", str(tmp_path / "o")]) == 0
    assert len(seen["paths"]) > 1 and seen["sizes"] is None
    assert [p.resolve() for p in seen["only"]] == [Path(I4).resolve()]
    # an engine the run does not validate: a usage error naming it, nothing run
    seen.clear()
    assert cli_main(["validate", "--engine", "single_offset", "--sensitivity", "thesis_i4",
                     "--out", str(tmp_path / "o")]) == 2
    assert not seen and "--sensitivity thesis_i4" in capsys.readouterr().err


def test_sensitivity_for_one_engine_of_several(tmp_path, monkeypatch):
    """run_validation's ``sensitivity_for``: the self-test is switched on for the named
    engine's run only (test_quick_sensitivity_run runs a real one); a path outside the run is
    refused before anything is written."""
    from fpem.validation import report
    i4_copy = tmp_path / "i4_copy.toml"
    i4_copy.write_bytes(I4.read_bytes())
    other = ENGINES_DIR / "single_offset.toml"
    out = tmp_path / "out"
    with pytest.raises(EngineDefinitionError, match="not validated in this run"):
        runner.run_cli([other], out, sizes=state.Sizes.quick(), sensitivity_for=[i4_copy])
    assert not out.exists()
    seen = {}

    def worker(path, folder, sizes):
        seen[Path(path).name] = sizes
        return {"passed": True}
    monkeypatch.setattr(runner, "_worker", worker)
    monkeypatch.setattr(report, "write_summary", lambda *a, **k: None)
    quick = state.Sizes.quick()
    assert runner.run_cli([i4_copy, other], out, sizes=quick, jobs=1,
                          sensitivity_for=[i4_copy]) == 0
    assert seen["i4_copy.toml"] == dataclasses.replace(quick, sensitivity=True)
    assert seen["single_offset.toml"] == quick


def test_gravity_perturbation_scales_gravity():
    eng = fpem.load_engine(Path(__file__).resolve().parents[2] / "models" / "engines"
                           / "msl_engine1b.toml")
    p = next(p for p in sensitivity.PERTURBATIONS if p.name == "gravity-x1.01")
    assert p.applies_to(eng)
    assert p.apply(eng).gravity == pytest.approx(tuple(1.01 * g for g in eng.gravity))


def test_gravity_and_rod_com_errors_are_seen_on_a_gravity_engine():
    """The self-test on msl_engine1b (gravity along the cylinder, issue 21), pointwise
    families at quick sizes (3 s; thesis_i4, which CI's self-test runs, has no gravity, so
    nothing else runs ``gravity-x1.01``): Pinocchio (both paths) and MuJoCo's exact path
    detect and claim gravity x 1.01 and the rod's centre of mass + 0.1 % in the crank
    acceleration and every reaction (measured 460 to 9e4 tolerances for gravity), none
    claimed is missed, and the perturbations that need what this engine lacks are skipped
    with the reason."""
    eng = fpem.load_engine(ENGINES_DIR / "msl_engine1b.toml")
    logged: list[str] = []
    run = state.RunState(eng, str(eng.source), state.Sizes.quick(), runner.REFERENCES,
                         runner.Progress(eng.name, logged.append), None)
    run.build_references()
    steps = [s for s in runner.CHECK_STEPS if s[0] in ("pointwise", "reactions")]
    runner.run_steps(run, steps)
    assert run.result.required and all(c.passed for c in run.result.required)
    rows = sensitivity.sensitivity_rows(run, steps, runner.run_steps)
    assert sensitivity.sensitivity_passed(rows)
    exact = ("pinocchio-urdf", "pinocchio-mjcf", "mujoco-exact")
    checks = {"crank-acceleration"} | {f"reaction-{q}" for q in (
        "piston-pin", "crank-pin", "side-thrust", "rod-tension", "rod-axial-force",
        "main-bearing")}
    for pert in ("gravity-x1.01", "rod-com+0.1%"):
        cells = {(r["check"], r["reference"]): r for r in rows if r["perturbation"] == pert}
        for check in checks:
            for ref in exact:
                r = cells[(check, ref)]
                assert r["detected"] and r["claimed"], (pert, check, ref)
    text = "\n".join(logged)
    assert "throw-2+0.01deg does not apply to a 1-cylinder engine" in text
    assert "manifold-volume-x1.01 does not apply to an engine without [intake]" in text
