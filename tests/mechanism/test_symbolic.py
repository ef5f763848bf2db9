"""The sympy derivation (fpem.mechanism.symbolic) against the closed form (fpem.mechanism) and the thesis.

Tolerances.  Both sides evaluate the same exact dynamics in double precision along different
operation orders; the result is a ratio of sums of O(1) terms, so agreement is limited by a
few hundred ulps of the largest term.  Measured: <= 2.2e-15 relative on the shipped engines.
The bound used, 1e-12 of max|value| over the state grid, is the one the task sets; it leaves
room for the condition number of J(theta) (<= 1.3 here) and still fails on any modelling
difference (a wrong sign or a missing term shows as 1e-3 or more).
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fpem
from fpem.mechanism import printed
from fpem.mechanism.symbolic import derivation as symbolic_derivation
from fpem.mechanism.symbolic import numeric as symbolic_numeric
from fpem.mechanism.symbolic import printing as symbolic_printing

ROOT = Path(__file__).resolve().parents[2]
RELATIVE = 1e-12          # of max|value|: see the module docstring
LENGTH_FLOOR = 1e-15      # m: rounding of sums of ~0.2 m lengths (measured 4e-17 m)


def _states(engine, count=600, seed=0):
    """Consistent states: theta over the full turn with every cylinder's dead centres,
    omega in +-400 rad/s, torque +-300 N m, piston forces +-20 kN."""
    rng = np.random.default_rng(seed)
    dead = np.concatenate([np.mod(c.bank - c.throw + np.array([0.0, math.pi]), 2 * math.pi)
                           for c in engine.cylinders])
    theta = np.concatenate([dead, np.linspace(0.0, 2 * math.pi, 73),
                            rng.uniform(0.0, 2 * math.pi, count)])
    n = theta.size
    omega = rng.uniform(-400.0, 400.0, n)
    omega[: dead.size] = 400.0
    torque = rng.uniform(-300.0, 300.0, n)
    forces = rng.uniform(-2.0e4, 2.0e4, (n, engine.n_cylinders))
    return theta, omega, torque, forces


def _relative(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b)))


# --------------------------------------------------------------------------- structure

def test_coordinate_and_constraint_counts(i4, lumped):
    """Tables 3.1 and 4.1: 7 coordinates and 6 constraints (lumped), 17 and 16 (inline four)."""
    d3, d4 = symbolic_numeric.derive(lumped), symbolic_numeric.derive(i4)
    assert (len(d3.coordinates), len(d3.constraints)) == (7, 6)
    assert (len(d4.coordinates), len(d4.constraints)) == (17, 16)
    names3 = [str(q.func) for q in d3.coordinates]
    assert names3 == ["x_c", "y_c", "theta_c", "x_1", "y_1", "theta_1", "x_s1"]   # Table 3.1
    names4 = [str(q.func) for q in d4.coordinates]
    assert names4[:4] == ["theta_c", "x_1", "y_1", "theta_1"] and names4[-1] == "x_s4"  # Table 4.1


def test_counts_follow_the_layout(engine):
    layout = symbolic_derivation.layout_of(engine)
    d = symbolic_numeric.derive(engine)
    crank = 3 if engine.crankshaft.com_distance > 0 else 1
    assert len(d.coordinates) == crank + 4 * engine.n_cylinders == layout.n_coordinates
    assert len(d.constraints) == crank - 1 + 4 * engine.n_cylinders == layout.n_constraints
    assert len(d.g_b) == engine.n_cylinders


def test_lagrange_equations_of_the_inline_four(i4):
    """Eqs. 4.11, 4.12a-c and 4.16a from the derivation, with the thesis's sign (eq. 4.1).

    Eq. 4.11 as printed has ``-lambda_3 l_c sin`` in its second row, where the derivation
    gives ``-lambda_7 l_c sin`` (lambda_3 already appears in the first row with ``+``).
    """
    d = symbolic_numeric.derive(i4)
    g = d.generic
    theta, lc = d.coordinates[0], symbolic_derivation.CRANK_RADIUS          # theta_c(t), l_c
    crank_eq = d._specialise(g.lagrange_equations[0])
    lam = g.multiplier_symbols
    expected = {1: lc * sp.sin(theta), 2: -lc * sp.cos(theta), 3: -lc * sp.sin(theta),
                4: lc * sp.cos(theta), 5: -lc * sp.sin(theta), 6: lc * sp.cos(theta),
                7: lc * sp.sin(theta), 8: -lc * sp.cos(theta)}
    for j, coefficient in expected.items():   # eq. 4.11 moved to the left, lambda_7 corrected
        assert sp.simplify(sp.diff(crank_eq, lam[j - 1]) - coefficient) == 0, j
    assert sp.diff(crank_eq, symbolic_derivation.TORQUE) == -1            # tau_N on theta_c (Table 4.2)
    rod_x = g.lagrange_equations[1]                            # eq. 4.12a: m_1 x_1'' + lambda_1
    assert sp.diff(rod_x, lam[0]) == 1 and set(rod_x.free_symbols) & set(lam) == {lam[0]}
    piston = g.lagrange_equations[13]                          # eq. 4.16a: m_s1 x_s1'' - lambda_3
    c1 = g.cylinders[0]
    assert sp.diff(piston, lam[2]) == -1
    assert sp.diff(piston, c1.force) == 1                      # = f_in1 = -F_1
    labels = [s.label for s in g.steps]
    assert labels[:4] == ["4.12a", "4.12b", "4.16a", "4.12c"]  # steps 1c, 1e, 1g, 1h
    assert labels[4:8] == ["4.13a", "4.13b", "4.16b", "4.13c"]  # step 3 (eq. 4.13c, not 4.12c)
    assert labels[-1] == "4.11"


# --------------------------------------------------------------------------- kinematics

def test_solved_coordinates_satisfy_the_constraints(engine):
    """Golden check first: the coordinates the derivation solves are consistent."""
    num = symbolic_numeric.derive(engine).numeric()
    theta = _states(engine)[0]
    residual = num.constraint_residuals(theta)
    assert np.max(np.abs(residual)) < LENGTH_FLOOR
    q = num.coordinates(theta)
    kin = fpem.kinematics(engine, theta)
    base = 3 if symbolic_derivation.layout_of(engine).crank_moves else 1
    n = engine.n_cylinders
    rods = q[:, base:base + 3 * n].reshape(-1, n, 3)
    np.testing.assert_allclose(q[:, base + 3 * n:], kin.piston_position, rtol=0, atol=LENGTH_FLOOR)
    np.testing.assert_allclose(rods[..., :2], kin.rod_com, rtol=0, atol=LENGTH_FLOOR)
    np.testing.assert_allclose(rods[..., 2], kin.rod_angle, rtol=0, atol=1e-14)  # rad


# --------------------------------------------------------------------------- dynamics

def test_crank_acceleration_matches_the_closed_form(engine):
    num = symbolic_numeric.derive(engine).numeric()
    theta, omega, torque, forces = _states(engine)
    closed = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    assert _relative(num.crank_acceleration(theta, omega, torque, forces), closed) <= RELATIVE


def test_control_affine_matches_the_closed_form(engine):
    num = symbolic_numeric.derive(engine).numeric()
    theta, omega, _, _ = _states(engine, seed=1)
    sym, closed = num.control_affine(theta, omega), fpem.control_affine(engine, theta, omega)
    assert _relative(sym.f, closed.f) <= RELATIVE
    assert _relative(sym.g_tau, closed.g_tau) <= RELATIVE
    assert _relative(sym.g_b, closed.g_b) <= RELATIVE
    inertia = fpem.effective_inertia(engine, theta)
    assert _relative(num.effective_inertia(theta), inertia) <= RELATIVE


def test_multipliers_give_the_joint_reactions(engine):
    """Rod tension (eq. 3.27, eq. 4.25 with squares), pin, wall and bearing forces."""
    num = symbolic_numeric.derive(engine).numeric()
    theta, omega, torque, forces = _states(engine, seed=2)
    closed = fpem.joint_reactions(engine, theta, omega, torque, forces)
    sym = num.joint_reactions(theta, omega, torque, forces)
    for name in ("rod_tension", "piston_pin", "crank_pin", "side_thrust", "main_bearing"):
        assert _relative(sym[name], getattr(closed, name)) <= RELATIVE, name
    np.testing.assert_array_equal(num.rod_tension(theta, omega, torque, forces), sym["rod_tension"])


def test_symbolic_multipliers_with_the_acceleration_substituted(lumped):
    """``Derivation.multipliers`` (alpha eliminated) equals the two-stage numeric path."""
    d = symbolic_numeric.derive(lumped)
    num = d.numeric()
    theta, omega, torque, forces = _states(lumped, count=50, seed=3)
    args = [symbolic_derivation.THETA, symbolic_derivation.OMEGA, symbolic_derivation.TORQUE, *d.generic.forces]
    function = sp.lambdify(args + list(d.generic.parameters), d.multipliers, cse=True)
    values = np.stack(function(theta, omega, torque, forces[:, 0],
                               *symbolic_numeric.parameter_values(lumped)), axis=-1)
    assert _relative(values, num.multipliers(theta, omega, torque, forces)) <= RELATIVE


def test_piston_force_sign_follows_conventions(lumped):
    """F > 0 pushes the piston toward the crank: after TDC (0 < theta < pi) it accelerates
    the crank, before TDC it brakes it (thesis f_in = -F along +x_s)."""
    g = symbolic_numeric.derive(lumped).numeric().control_affine(np.array([0.5, 2.0, -0.5, -2.0]), 0.0)
    assert np.all(g.g_b[:2, 0] > 0) and np.all(g.g_b[2:, 0] < 0)


# --------------------------------------------------------------------------- random layouts

@st.composite
def _random_engine(draw):
    n = draw(st.integers(1, 4))
    radius = draw(st.floats(0.02, 0.08))
    moves = draw(st.booleans())
    crank_mass = draw(st.floats(2.0, 20.0))
    com_radius = draw(st.floats(0.05, 1.0)) * radius if moves else 0.0
    crank = {"radius": radius, "mass": crank_mass, "com_radius": com_radius,
             "inertia": crank_mass * com_radius ** 2 + draw(st.floats(0.005, 0.3))}
    cylinders = []
    for i in range(n):
        offset = draw(st.floats(-0.3, 0.3)) * radius
        length = (radius + abs(offset)) * draw(st.floats(1.2, 4.0))
        rod_mass = draw(st.floats(0.1, 1.5))
        cylinders.append({
            "throw_deg": 0.0 if i == 0 else draw(st.floats(0.0, 360.0)),
            "bank_deg": 0.0 if i == 0 else draw(st.floats(-180.0, 180.0)),
            "rod": {"length": length, "mass": rod_mass,
                    "com_from_big_end": draw(st.floats(0.0, 1.0)) * length,
                    "inertia": rod_mass * length ** 2 * draw(st.floats(0.01, 0.2))},
            "piston": {"mass": draw(st.floats(0.1, 1.5)), "bore": 0.08, "pin_offset": offset},
        })
    return fpem.engine_from_dict({
        "schema": 1, "name": "random", "title": "hypothesis layout",
        "crankshaft": crank, "rod": {"length": 0.2, "mass": 0.5},
        "piston": {"mass": 0.4, "bore": 0.08}, "cylinder": cylinders,
    })


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_random_engine(), st.integers(0, 2 ** 31))
def test_random_geometries_match_the_closed_form(engine, seed):
    """N 1-4, random throws, banks, pin offsets, masses, CoM positions (one derivation per
    layout structure; the geometry enters as numbers)."""
    num = symbolic_numeric.derive(engine).numeric()
    theta, omega, torque, forces = _states(engine, count=200, seed=seed)
    closed = fpem.crank_acceleration(engine, theta, omega, torque, forces)
    assert _relative(num.crank_acceleration(theta, omega, torque, forces), closed) <= RELATIVE
    reactions = fpem.joint_reactions(engine, theta, omega, torque, forces)
    assert _relative(num.rod_tension(theta, omega, torque, forces),
                     reactions.rod_tension) <= RELATIVE
    assert np.max(np.abs(num.constraint_residuals(theta))) < LENGTH_FLOOR


# --------------------------------------------------------------------------- thesis, Appendix C

def _appendix_c(theta, omega, lc, l1, m1, ms1, jc):
    """f, k, g_1, g_2 of Appendix C exactly as printed (all four cylinders share l_1, m_1,
    m_s1): the transcription of :mod:`fpem.mechanism.printed`."""
    parameters = printed.AppendixCParameters(lc, l1, m1, ms1, jc)
    t = printed.appendix_c_terms(theta, omega, parameters)
    return t.f, t.k, t.g_1, t.g_2


def test_appendix_c_reproduced_with_its_misprints_corrected(i4):
    """Appendix C equals this derivation for J_i = 0 once k gets its missing -1 (the crank's
    own J_c/J_c) and g_1 = -1 becomes -1/J_c; without the -1 it does not."""
    engine = i4.with_changes(rod={"inertia": 1e-30})   # Appendix C has no rod inertia J_i
    num = symbolic_numeric.derive(engine).numeric()
    theta = np.linspace(0.0, 2 * math.pi, 181)
    omega = 117.0                                       # Figure 4.3's initial speed
    lc, rod, pis, jc = engine.crankshaft.radius, engine.cylinders[0].rod, \
        engine.cylinders[0].piston, engine.crankshaft.inertia
    f, k, g1, g2 = _appendix_c(theta, omega, lc, rod.length, rod.mass, pis.mass, jc)
    ours = num.control_affine(theta, omega)
    k_corrected = k - 1.0
    # theta'' = (1/k)[f + g_1 tau + g_2 F_in], F_in = -F (docs/conventions.md)
    assert _relative(f / k_corrected, ours.f) <= RELATIVE
    assert _relative((-1.0 / jc) / k_corrected, ours.g_tau) <= RELATIVE
    gains = np.stack([g2 + g1, g2 - g1, g2 - g1, g2 + g1], axis=-1) / k_corrected[:, None]
    assert _relative(-gains, ours.g_b) <= RELATIVE
    assert _relative(f / k, ours.f) > 1.0               # as printed: not even the same size


def _appendix_b(theta, omega, l1, l2, m1, m2, m3, k1):
    """Appendix B exactly as printed (the transcription of :mod:`fpem.mechanism.printed`): returns the
    torque gain -n_1/D, the f_in gain -n_2/D and f = -4 n_3 l_1^2 omega^2 / D, with
    D = d_o (d_2 l_1^2 + d_1)."""
    ca = printed.appendix_b_control_affine(
        theta, omega, printed.AppendixBParameters(l1, l2, m1, m2, m3, k1))
    return ca.g_tau, ca.g_b[..., 0], ca.f


def test_appendix_b_is_this_derivation_with_the_piston_equation_negated(lumped):
    """Appendix B (lumped cylinder, k_1 = J_1 about the crank's CoM, l_1/2 CoM radius) is
    reproduced for J_2 = 0 when m_3 enters with the opposite sign, as if eq. 3.15g had been
    entered as -m_3 x_3'' - lambda_5 = F (which flips m_3 and f_in), and with n_1, n_2
    four times too small (n_1 also carrying a spurious k_1): D = -32 R^5 J exactly."""
    engine = lumped.with_changes(rod={"inertia": 1e-30})   # Appendix B has no J_2 term
    num = symbolic_numeric.derive(engine).numeric()
    theta = np.linspace(0.0, 2 * math.pi, 181)
    omega = 117.0
    rod, pis, crank = engine.cylinders[0].rod, engine.cylinders[0].piston, engine.crankshaft
    k1 = crank.inertia_about_com
    ours = num.control_affine(theta, omega)
    torque_gain, fin_gain, f = _appendix_b(theta, omega, crank.radius, rod.length, crank.mass,
                                           rod.mass, -pis.mass, k1)
    assert _relative(f, ours.f) <= RELATIVE
    assert _relative(4.0 * fin_gain, ours.g_b[:, 0]) <= RELATIVE   # = -(f_in gain), flipped
    assert _relative(4.0 / k1 * torque_gain, ours.g_tau) <= RELATIVE
    _, _, f_printed = _appendix_b(theta, omega, crank.radius, rod.length, crank.mass,
                                  rod.mass, pis.mass, k1)
    assert _relative(f_printed, ours.f) > 0.5                    # as printed it is not f


# --------------------------------------------------------------------------- export

def test_export_text_and_latex(i4):
    text = symbolic_printing.export(i4, fmt="text")
    latex = symbolic_printing.export(i4, fmt="latex")
    for needle in ("theta_c'' = f + g_tau tau_N + g_1 F_1", "g_tau = 1 / J", "N_f", "g_4",
                   "[eq. 4.7a", "[eq. 4.11", "17 generalized coordinates, 16 constraints",
                   "m_s1*x_s2'' - lambda_7 = -F_2"):
        assert needle in text, needle
    for needle in (r"\ddot{\theta}_c", r"g_\tau", "g_{4}", r"\begin{align*}", r"\lambda_{16}"):
        assert needle in latex, needle
    with pytest.raises(ValueError, match="fmt"):
        symbolic_printing.export(i4, fmt="html")


@pytest.mark.parametrize("stem, simplify", [("thesis_i4", None), ("v6_60", False),
                                            ("single_offset", False)])
def test_printed_formulas_evaluate_to_the_closed_form(stem, simplify):
    """The J, N_f, N_b that export prints (thesis form, simplified or with subexpressions)
    give the closed-form f, g_tau, g_b with the engine's numbers."""
    engine = fpem.load_engine(ROOT / "models" / "engines" / f"{stem}.toml")
    form = symbolic_printing.reduced_form(engine, simplify=simplify)
    inertia, drift, gains = form.expanded()
    values = symbolic_numeric.derive(engine).parameters
    args = [symbolic_derivation.THETA, symbolic_derivation.OMEGA]
    evaluate = sp.lambdify(args, [e.xreplace(values) for e in (inertia, drift, *gains)])
    theta, omega, _, _ = _states(engine, count=100, seed=4)
    out = [np.broadcast_to(v, theta.shape) for v in evaluate(theta, omega)]
    closed = fpem.control_affine(engine, theta, omega)
    assert _relative(out[1] / out[0], closed.f) <= RELATIVE
    assert _relative(1.0 / out[0], closed.g_tau) <= RELATIVE
    assert _relative(np.stack(out[2:], -1) / out[0][:, None], closed.g_b) <= RELATIVE


def test_cli_derive_writes_latex(tmp_path):
    from fpem import cli
    out = tmp_path / "single.tex"
    status = cli.main(["derive", str(ROOT / "models/engines/single_offset.toml"),
                       "--format", "latex", "--out", str(out)])
    assert status == 0
    text = out.read_text()
    assert r"\ddot{\theta}_c" in text and "eq. 3.6a" in text and "7 generalized coordinates" in text


def test_numeric_path_does_not_import_sympy():
    code = ("import sys, numpy as np, fpem;"
            "e = fpem.engine_from_dict({'schema': 1, 'name': 'a', 'title': 'a',"
            " 'crankshaft': {'radius': 0.05, 'inertia': 0.1}, 'rod': {'length': 0.15, 'mass': 0.5},"
            " 'piston': {'mass': 0.5, 'bore': 0.08}, 'cylinder': [{'throw_deg': 0.0}]});"
            "fpem.crank_acceleration(e, 0.1, 100.0, 0.0, np.zeros(1));"
            "fpem.joint_reactions(e, 0.1, 100.0, 0.0, np.zeros(1));"
            "assert 'sympy' not in sys.modules, 'sympy imported by the numeric path'")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)


# --------------------------------------------------------------------------- LaTeX documents

def test_latex_units_are_typeset(lumped):
    """Units in the parameter table and the tags: thin spaces and superscripts, never the
    escaped caret of the plain-text unit (``kg m\\^{}2``)."""
    from fpem.mechanism.symbolic.printing import export
    text = export(lumped, "latex")
    assert r"\^{}" not in text
    assert r"$0.392847$~kg\,m\textsuperscript{2}" in text
    assert r"1/(kg\,m\textsuperscript{2})" in text or r"1/(kg m\textsuperscript{2})" in text


def test_standalone_document_compiles(lumped, tmp_path, capsys):
    """``fpem derive --format latex --standalone``: a whole document; pdflatex compiles it
    when a TeX installation is present (it is a system tool, not a Python dependency of
    fpem, so only the compile step is skipped without it)."""
    import shutil
    import subprocess
    from fpem.cli import main
    from shipped_paths import ENGINES_DIR
    out = tmp_path / "lumped.tex"
    assert main(["derive", str(ENGINES_DIR / "thesis_lumped.toml"), "--format", "latex",
                 "--standalone", "--out", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("\\documentclass") and text.rstrip().endswith("\\end{document}")
    assert text.count("\\begin{align*}") == text.count("\\end{align*}") >= 4
    assert main(["derive", str(ENGINES_DIR / "thesis_lumped.toml"), "--standalone"]) == 2
    assert "--format latex" in capsys.readouterr().err
    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex is not installed: the document was checked, not compiled")
    done = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error",
                           out.name], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-2000:]
    assert (tmp_path / "lumped.pdf").stat().st_size > 10_000
