"""Paths of the shipped engines for the tests (importable: tests/ is on pytest's path)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENGINES_DIR = ROOT / "models" / "engines"
ENGINE_FILES = sorted(ENGINES_DIR.glob("*.toml"))

#: The real crank captures (tests/data/crank-captures, rusEFI's, GPL-3.0) and their wheels
CAPTURE_DIR = ROOT / "tests" / "data" / "crank-captures"
CAPTURE_WHEELS = {"4b11-running.csv": "36-2-1",
                  "cranking_honda_k24a2_no_plugs.csv": "honda-k-12+1",
                  "6g75-withsparkplugs-cranking.csv": "36-2-1-1",
                  "6g75-without-spark-crank.csv": "36-2-1-1",
                  "kawasaki-8-1-without-spark-plug-re_18.teeth": "8-1",
                  "kawasaki-8-1-with-spark-plug-re_11.teeth": "8-1",
                  "nissan-HR12DDR-with-spark-plugs.csv": "nissan-hr",
                  "nb2-cranking-good.csv": "miata-nb"}
#: The captures' channels where the default does not do: the cam a wheel needs
CAPTURE_CAM = {"nb2-cranking-good.csv": "cam"}
