"""The CSV checks the log reader and the edge-file reader share (fpem.measurements.csv_columns)."""

import numpy as np
import pytest

from fpem.errors import UsageError
from fpem.measurements.csv_columns import check_increasing, number_column, read_rows
from fpem.measurements.logs import read_log
from fpem.measurements.sensor import read_edges


def test_read_rows_strips_the_header_and_names_empty_or_missing_files(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text(" t , cam\n0,1\n")
    assert read_rows(p, "edge file", "a header row") == (["t", "cam"], [["0", "1"]])
    p.write_text("")
    with pytest.raises(UsageError, match=r"a.csv: empty edge file \(need a header row 't,cam'\)"):
        read_edges(p)
    with pytest.raises(UsageError, match=r"a.csv: empty log \(need a header row\)"):
        read_log(p)
    with pytest.raises(UsageError, match="nope.csv: cannot read the edge file"):
        read_edges(tmp_path / "nope.csv")


def test_number_column_names_row_and_column():
    body = [["0.1", "1"], ["0.2", ""], ["x", "0"], ["inf", "1"], ["0.3"]]
    v, rows = number_column("f.csv", body[:2], 1, "cam", skip_empty=True)
    assert v.tolist() == [1.0] and rows.tolist() == [2]
    for sub, j, message in ((body[:2], 1, "f.csv: row 3, column cam: empty cell"),
                            (body[2:3], 0, "f.csv: row 2, column t: not a number: 'x'"),
                            (body[3:4], 0, "f.csv: row 2, column t: not a finite number"),
                            (body[4:], 1, "f.csv: row 2, column cam: empty cell")):
        with pytest.raises(UsageError, match=message):
            number_column("f.csv", sub, j, "cam" if j else "t")


def test_check_increasing_names_the_first_bad_row():
    check_increasing("f.csv", np.array([0.0, 1.0, 2.0]), np.array([2, 3, 4]), "column t")
    with pytest.raises(UsageError, match=r"f.csv: row 5, column t: time stamps must increase "
                                         r"\(1 s after 2 s\)"):
        check_increasing("f.csv", np.array([0.0, 2.0, 1.0]), np.array([3, 4, 5]), "column t")


def test_an_edge_file_with_a_short_row_or_a_bad_level(tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("t,cam\n" + "".join(f"{0.01 * k},{k % 2}\n" for k in range(10)) + "0.2\n")
    with pytest.raises(UsageError, match=r"e.csv: row 12, column 'cam': empty cell"):
        read_edges(p)
    p.write_text("t,cam\n" + "".join(f"{0.01 * k},{k % 2}\n" for k in range(9)) + "0.2,0.5\n")
    with pytest.raises(UsageError, match=r"e.csv: row 11, column 'cam': must be 0 or 1, got 0.5"):
        read_edges(p)
