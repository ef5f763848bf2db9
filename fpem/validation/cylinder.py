"""Cylinder family of ``fpem validate``: the one pressure path at round-off
(:mod:`fpem.validation.pressure_path`) and the independent first-law cylinder on Cantera
(:mod:`fpem.validation.cantera_checks`), for engines with ``[combustion]``."""

from __future__ import annotations

from fpem.validation.cantera_checks import cantera_checks
from fpem.validation.pressure_path import pressure_path_check

__all__ = ["cylinder_checks"]


def cylinder_checks(run) -> None:
    """Both parts on ``run`` (the FPEM side on ``run.fpem_engine``)."""
    pressure_path_check(run)
    cantera_checks(run)
