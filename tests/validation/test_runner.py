"""``fpem validate``: the run, its four report files, exit codes 0 / 1 / 2.

The run is exercised on the single-cylinder engine with reduced sizes
(:meth:`fpem.validation.state.Sizes.quick`), which keeps every check of the full run but with fewer
states and 50 ms trajectories.  One run is shared by the tests that only read its output.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import fpem
from fpem.validation import pointwise, runner as validation, state
from fpem.validation.runner import whole_engine_checks
from fpem.cli import main as cli_main
from fpem.definition import EngineDefinitionError
from fpem.modelfiles.files import build_mjcf_string, build_urdf_string
from fpem.outputs import JSON_DIGITS
from metrics_schema import validate_metrics_file

ENGINES_DIR = Path(__file__).resolve().parents[2] / "models" / "engines"

SMALL = ENGINES_DIR / "single_offset.toml"
FILES = ("report.md", "report.html", "metrics.json", "junit.xml")
CHECK_KEYS = {"name", "reference", "passed", "max_abs_error", "max_rel_error", "tolerance",
              "unit"}
PUBLISHED_KEYS = {"name", "verdict", "max_rel_error", "diagnosis"}
#: metrics.json holds each float to JSON_DIGITS significant digits (half a unit of the last
#: digit, 5e-12 relative); a tolerance compared with a sum of its rounded terms differs by up to
#: that for each side, so three of them.
JSON_REL = 3 * 0.5 * 10.0 ** (1 - JSON_DIGITS)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One quick run of the single-offset engine: (exit code, output folder)."""
    out = tmp_path_factory.mktemp("validation") / "report"
    code = validation.run_cli([SMALL], out, sizes=state.Sizes.quick())
    return code, out


def _metrics(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text(encoding="utf-8"))


def test_quick_run_passes_and_writes_four_files(quick_run):
    code, out = quick_run
    assert code == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES + ("models",))
    # nothing half-written left beside the folder
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.tmp")]


def test_metrics_follow_the_schema(quick_run):
    _, out = quick_run
    m = validate_metrics_file(out / "metrics.json")      # docs/metrics.schema.json
    assert m["schema"] == 1
    assert m["engine"] == "single-offset"
    assert isinstance(m["checks"], list) and m["checks"]
    for c in m["checks"]:
        assert CHECK_KEYS <= set(c), c
        assert isinstance(c["passed"], bool)
        for key in ("max_abs_error", "max_rel_error", "tolerance"):
            assert isinstance(c[key], float) and math.isfinite(c[key]), (c["name"], key)
        assert c["tolerance_reason"], c["name"]
    for row in m["published"]:
        assert PUBLISHED_KEYS <= set(row)
        assert row["verdict"] in ("agrees", "disagrees")
    names = {(c["name"], c["reference"]) for c in m["checks"]}
    refs = ("pinocchio-urdf", "pinocchio-mjcf", "mujoco-soft", "mujoco-exact")
    for ref in refs:
        assert ("crank-acceleration", ref) in names
        assert ("reaction-piston-pin", ref) in names
    for ref in ("pinocchio-urdf", "pinocchio-mjcf", "mujoco-soft"):
        for check in ("fluctuation-count", "fluctuation-amplitude", "trajectory-free-spin",
                      "trajectory-zero-input", "energy-drift-zero-input",
                      "trajectory-gas-force"):
            assert (check, ref) in names, (check, ref)
    # the count is informational (no 0.1 % error changes it); the amplitude is required
    by_name = {(c["name"], c["reference"]): c for c in m["checks"]}
    assert not by_name[("fluctuation-count", "mujoco-soft")]["required"]
    assert by_name[("fluctuation-amplitude", "mujoco-soft")]["required"]
    # MuJoCo's trajectory tolerances are derived for the run: the sum of their terms
    for check in ("trajectory-free-spin", "trajectory-zero-input", "trajectory-gas-force"):
        x = by_name[(check, "mujoco-soft")]["extra"]
        assert by_name[(check, "mujoco-soft")]["tolerance"] == pytest.approx(
            x["theta_e_fpem"] + 6 * x["theta_e_step"] + x["theta_e_wide"], rel=JSON_REL)
    x = by_name[("trajectory-gas-force-speed", "mujoco-soft")]["extra"]
    assert x["theta_e_fpem"] == 0.0            # the FPEM runs the same RK4 steps
    assert by_name[("trajectory-gas-force-speed", "mujoco-soft")]["tolerance"] == \
        pytest.approx(6 * x["omega_e_step"] + x["omega_e_wide"], rel=JSON_REL)
    for ref in ("pinocchio-urdf", "mujoco-soft"):
        x = by_name[("fluctuation-amplitude", ref)]
        assert x["tolerance"] == pytest.approx(x["extra"]["amplitude_tolerance_derived"],
                                               rel=JSON_REL)
        assert x["tolerance"] > x["max_abs_error"]
    # tolerances are the documented floors times the reference's own scale; MuJoCo soft's
    # is its floor measured against mujoco-exact at the same states plus exact's tolerance
    by = {(c["name"], c["reference"]): c for c in m["checks"]}
    for c in m["checks"]:
        if c["name"] == "crank-acceleration":
            rel = {"pinocchio-urdf": 1e-9, "pinocchio-mjcf": 1e-9, "mujoco-soft": None,
                   "mujoco-exact": 1e-10}[c["reference"]]
            if rel is None:
                floor = c["extra"]["soft_floor"]
                assert 3e-5 < floor / c["scale"] < 1e-3
                assert c["tolerance"] == pytest.approx(floor + 1e-10 * c["scale"], rel=JSON_REL)
                assert by[("mujoco-soft-floor", "mujoco-soft")]["max_abs_error"] == floor
            else:
                assert c["tolerance"] == pytest.approx(rel * c["scale"], rel=JSON_REL)


def test_junit_parses_one_case_per_check(quick_run):
    _, out = quick_run
    root = ET.parse(out / "junit.xml").getroot()
    m = _metrics(out)
    cases = root.findall(".//testcase")
    assert len(cases) == len(m["checks"]) + len(m["published"])
    assert root.get("failures") == "0"
    published = [c for c in cases if c.get("name").startswith("published:")]
    assert all(c.find("failure") is None for c in published)


def test_markdown_and_html_read_as_reports(quick_run):
    _, out = quick_run
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "**PASS**" in md.splitlines()[2]
    assert "| crank-acceleration | pinocchio-urdf |" in md
    assert "Published expressions" in md
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "What is checked and why" in page
    assert page.count("data:image/png;base64,") >= 4       # self-contained figures
    assert "<script src" not in page and "<link" not in page


def test_duplicate_file_names_and_no_files_are_bad_input(tmp_path):
    twin = tmp_path / "single_offset.toml"
    twin.write_text(SMALL.read_text(encoding="utf-8"), encoding="utf-8")
    out = tmp_path / "out"
    with pytest.raises(EngineDefinitionError, match="single_offset"):
        validation.run_cli([SMALL, twin], out)
    with pytest.raises(EngineDefinitionError):
        validation.run_cli([], out)
    assert not out.exists()
    out.write_text("not a folder", encoding="utf-8")
    with pytest.raises(NotADirectoryError):       # at once, not after the run
        validation.run_cli([SMALL], out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "single_offset.toml"]


def test_wrong_fpem_fails_a_check_and_exits_1(tmp_path, monkeypatch):
    """An FPEM 0.1 % off must fail the crank-acceleration checks of every reference."""
    real = pointwise.crank_acceleration
    monkeypatch.setattr(pointwise, "crank_acceleration",
                        lambda *a, **k: 1.001 * real(*a, **k))
    sizes = state.Sizes(n_states=200, n_reaction_states=20, free_spin_revolutions=2.5,
                             zero_input_duration=0.01, gas_duration=0.01, render=False,
                             whole_engine=False)
    out = tmp_path / "bad"
    code = validation.run_cli([SMALL], out, sizes=sizes)
    assert code == 1
    m = _metrics(out)
    failed = {(c["name"], c["reference"]) for c in m["checks"] if not c["passed"]}
    for ref in ("pinocchio-urdf", "pinocchio-mjcf", "mujoco-soft", "mujoco-exact"):
        assert ("crank-acceleration", ref) in failed
    root = ET.parse(out / "junit.xml").getroot()
    assert int(root.get("failures")) >= 4
    assert "**FAIL**" in (out / "report.md").read_text(encoding="utf-8")


def test_missing_engine_file_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(EngineDefinitionError):
        validation.run_cli([tmp_path / "no_such_engine.toml"], out)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
    code = cli_main(["validate", "--engine", str(tmp_path / "no_such_engine.toml"),
                     "--out", str(out)])
    assert code == 2
    assert "no_such_engine.toml" in capsys.readouterr().err
    assert not out.exists()


def test_invalid_engine_file_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.read_text(encoding="utf-8").replace("radius = 0.0275",
                                                             "radius = -0.0275"))
    out = tmp_path / "out"
    assert cli_main(["validate", "--engine", str(bad), "--out", str(out)]) == 2
    assert not out.exists()


def test_several_engines_give_one_folder_each_and_a_summary(tmp_path):
    paths = [SMALL, ENGINES_DIR / "thesis_lumped.toml"]
    sizes = state.Sizes(n_states=100, n_reaction_states=10, zero_input_duration=0.01,
                             gas_duration=0.01, render=False, whole_engine=False)
    out = tmp_path / "all"
    assert validation.run_cli(paths, out, sizes=sizes, jobs=1) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        list(FILES) + ["single_offset", "thesis_lumped"])
    for stem in ("single_offset", "thesis_lumped"):
        assert sorted(p.name for p in (out / stem).iterdir()) == sorted(FILES + ("models",))
    m = _metrics(out)
    assert m["passed"] is True
    assert [e["engine"] for e in m["engines"]] == ["single-offset", "thesis-lumped"]
    assert all(CHECK_KEYS <= set(c) for e in m["engines"] for c in e["checks"])
    root = ET.parse(out / "junit.xml").getroot()
    assert len(root.findall("testsuite")) == 2
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "single_offset/report.md" in md and "**PASS**" in md


def test_unmeasured_figures_and_control_characters_still_give_valid_files(tmp_path):
    """A check that could not run (NaN figures, an error message with terminal colour codes
    and a NUL) must still give strict JSON and well-formed junit XML."""
    from fpem.validation import report
    from fpem.validation.checks import CheckResult
    engine = fpem.load_engine(SMALL)
    broken = state.failed_check("crank-acceleration", "mujoco-soft", "rad/s^2", "floor",
                                RuntimeError("\x1b[31mboom\x1b[0m\x00 in the solver"))
    informational = CheckResult.from_errors("loop-gap", "mujoco-soft", float("inf"), 1.0,
                                            1e-9, "m", required=False)
    result = state.ValidationResult(
        engine=engine, source=str(SMALL), checks=[broken, informational],
        published=[{"name": "appendix-B", "verdict": "disagrees", "max_rel_error": None,
                    "diagnosis": "NaN in the printed expression"}],
        sizes=state.Sizes.quick())
    report.write_engine_reports(result, tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text(encoding="utf-8"),
                   parse_constant=lambda name: pytest.fail(f"{name} in metrics.json"))
    assert m["passed"] is False
    assert m["checks"][0]["max_abs_error"] is None and m["checks"][1]["max_abs_error"] is None
    root = ET.parse(tmp_path / "junit.xml").getroot()
    assert root.get("failures") == "1"
    assert "boom" in (tmp_path / "report.md").read_text(encoding="utf-8")


def test_whole_engine_checks_that_come_back_empty_fail_the_run(monkeypatch):
    from dataclasses import replace
    from fpem.validation import whole_engine
    engine = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml")
    assert engine.sections.get("combustion")
    monkeypatch.setattr(whole_engine, "engine_cross_validation", lambda e, refs: [])
    run = state.RunState(engine, "thesis_i4.toml",
                          replace(state.Sizes.quick(), whole_engine=True), (),
                          state.Progress(engine.name, lambda line: None))
    run.refs["pinocchio-urdf"] = object()
    whole_engine_checks(run)
    assert [c.name for c in run.result.checks] == ["engine-cross-validation"]
    assert not run.result.passed


def test_the_report_folder_holds_the_models_the_references_ran_on(quick_run):
    """models/ beside report.md: exactly what the definition generates, named in
    metrics.json and in both reports."""
    _, out = quick_run
    engine = fpem.load_engine(SMALL)
    assert (out / "models" / "single_offset.urdf").read_text() == build_urdf_string(engine)
    assert (out / "models" / "single_offset.xml").read_text() == build_mjcf_string(engine)
    m = _metrics(out)
    assert m["models"] == {"urdf": "models/single_offset.urdf", "mjcf": "models/single_offset.xml"}
    for name in ("report.md", "report.html"):
        assert "models/single_offset.xml" in (out / name).read_text()


def test_the_check_families_say_what_ran_and_what_was_skipped(quick_run):
    _, out = quick_run
    fams = {f["name"]: f for f in _metrics(out)["families"]}
    assert list(fams) == list(validation.FAMILIES)
    for name in ("crank-acceleration", "joint-reactions", "trajectories"):
        assert fams[name]["ran"] and fams[name]["n_checks"] > 0 and not fams[name]["reason"]
    # the quick sizes switch the whole-engine checks and the picture off: said so
    reason = fams["whole-engine"]["reason"]
    assert not fams["whole-engine"]["ran"] and "--quick leaves the whole-engine checks out" \
        in reason and "Sizes." not in reason
    assert not fams["render"]["ran"] and fams["render"]["reason"]
    md = (out / "report.md").read_text()
    assert ("- whole-engine: skipped (fpem validate --quick leaves the whole-engine checks "
            "out)") in md and "- trajectories: ran," in md


def test_an_engine_without_combustion_says_why_there_are_no_whole_engine_checks():
    data = fpem.load_engine(ENGINES_DIR / "flat_twin.toml").to_dict()
    for section in ("combustion", "intake", "fuel", "friction", "load", "assumptions"):
        data.pop(section, None)
    engine = fpem.engine_from_dict(data)
    result = validation.validate_engine(engine, state.Sizes.quick(), progress=lambda line: None,
                                        references=())
    fam = {f["name"]: f for f in result.families}["whole-engine"]
    assert not fam["ran"] and "no [combustion] section" in fam["reason"]


def test_an_engine_file_anywhere_validates_on_models_it_generates(tmp_path, capsys):
    """Issue 8: a file outside models/engines/ (no committed models) is validated on
    freshly generated files, which the report folder keeps."""
    mine = tmp_path / "elsewhere" / "my_single.toml"
    mine.parent.mkdir()
    mine.write_text(SMALL.read_text().replace('name = "single-offset"', 'name = "my-single"'))
    out = tmp_path / "rep"
    assert validation.run_cli([mine], out, sizes=state.Sizes.quick()) == 0
    assert sorted(p.name for p in (out / "models").iterdir()) == ["my_single.urdf",
                                                                  "my_single.xml"]
    assert _metrics(out)["engine"] == "my-single"


def test_a_stale_committed_model_is_bad_input_with_the_regenerate_command(tmp_path, capsys,
                                                                          monkeypatch):
    """An engine of models/engines/ whose committed MJCF is not what it generates: exit 2,
    the message names the file and the command, nothing is written."""
    from fpem import shipped
    from fpem.modelfiles import files as modelfiles
    engines = tmp_path / "models" / "engines"
    urdf_dir, mjcf_dir = tmp_path / "models" / "urdf", tmp_path / "models" / "mjcf"
    for d in (engines, urdf_dir, mjcf_dir):
        d.mkdir(parents=True)
    path = engines / "single_offset.toml"
    path.write_text(SMALL.read_text())
    engine = fpem.load_engine(path)
    (urdf_dir / "single_offset.urdf").write_text(build_urdf_string(engine))
    (mjcf_dir / "single_offset.xml").write_text(build_mjcf_string(engine).replace(
        "<worldbody>", "<!-- edited -->\n<worldbody>", 1))
    monkeypatch.setattr(shipped, "engines_dir", lambda: engines)
    monkeypatch.setattr(modelfiles, "urdf_dir", lambda: urdf_dir)
    monkeypatch.setattr(modelfiles, "mjcf_dir", lambda: mjcf_dir)
    out = tmp_path / "rep"
    assert cli_main(["validate", "--engine", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "single_offset.xml" in err and "stale" in err
    assert "python scripts/generate_models.py" in err and err.count("\n") == 1
    assert not out.exists()


def test_a_folder_given_as_engine_is_bad_input(tmp_path, capsys):
    assert cli_main(["validate", "--engine", str(ENGINES_DIR), "--out",
                     str(tmp_path / "r")]) == 2
    assert "is a folder, not an engine file" in capsys.readouterr().err


def test_an_engine_whose_cylinders_cannot_fire_in_index_order_is_bad_input(tmp_path, capsys):
    """Found as a new user: an inline six without a firing order whose throws do not let the
    cylinders fire in index order within 720 deg failed four checks with NaN; the gas-force
    checks need a phasing, so it is bad input that says what to give."""
    data = fpem.load_engine(ENGINES_DIR / "thesis_i4.toml").to_dict()
    keep = {k: data[k] for k in ("schema", "crankshaft", "rod", "piston")}
    cylinders = [{"throw_deg": t, "axial_position": 0.09 * i}
                 for i, t in enumerate((0.0, 120.0, 240.0, 240.0, 120.0, 0.0))]
    lines = ['schema = 1', 'name = "six"', 'title = "inline six"']
    for section in ("crankshaft", "rod", "piston"):
        lines.append(f"[{section}]")
        lines += [f"{k} = {v!r}" for k, v in keep[section].items()]
    for c in cylinders:
        lines += ["[[cylinder]]"] + [f"{k} = {v!r}" for k, v in c.items()]
    path = tmp_path / "six.toml"
    path.write_text("\n".join(lines) + "\n")
    assert cli_main(["validate", "--engine", str(path), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "firing_order" in err and "give a firing_order that fits" in err
    assert "2: 240/600" in err and not (tmp_path / "r").exists()
