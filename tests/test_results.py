import csv

import pytest

from wirenet.results import RESULT_COLUMNS, ResultsFile, format_row


def test_format_row():
    assert format_row(path="a", found=False, x=3.0, score=0)["x"] == ""
    row = format_row(path="a", found=True, x=3.14159, score=2.5, error="two\nlines", view="LtoL")
    assert row == {"path": "a", "found": "true", "x": "3.1416", "score": "2.5", "error": "two lines", "view": "LtoL"}


def test_append_resume_and_partial_line(tmp_path):
    out = tmp_path / "r.csv"
    with ResultsFile(out) as results:
        results.append([format_row(path="a", found=True, x=1, score=1), format_row(path="b, with comma")])
    # a kill in the middle of the next write leaves a partial line
    with open(out, "a") as handle:
        handle.write("c,tr")
    resumed = ResultsFile(out)
    assert resumed.done == {"a", "b, with comma"}
    resumed.append([format_row(path="c", found=False)])
    resumed.close()
    with open(out, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [r["path"] for r in rows] == ["a", "b, with comma", "c"]
    assert tuple(rows[0]) == RESULT_COLUMNS


def test_refuses_foreign_csv(tmp_path):
    out = tmp_path / "r.csv"
    out.write_text("name,value\nx,1\n")
    with pytest.raises(ValueError, match="not a wirenet results file"):
        ResultsFile(out)
