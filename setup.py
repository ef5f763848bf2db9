"""Package list for setuptools; everything else is in pyproject.toml.

The code packages are found as usual; ``fpem._models`` is mapped onto the repository's
``models/`` folder (the one copy of the shipped engines and their URDF / MJCF), whose files
``[tool.setuptools.package-data]`` in pyproject.toml selects.
"""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["fpem", "fpem.*", "reference_sims", "reference_sims.*"])
    + ["fpem._models"],
    py_modules=["fpem_entry"],         # the console script (Ctrl-C before fpem is imported)
    package_dir={"fpem._models": "models"},
)
