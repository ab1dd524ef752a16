import csv
import math

import pytest

from wirenet import metrics


def _labels(tmp_path, rows):
    path = tmp_path / "labels.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["file", "x", "width", "session", "view"])
        writer.writeheader()
        writer.writerows(rows)
    return path


def _result(path, found, x="", preset="gch", error=""):
    return {"path": path, "found": "true" if found else "false", "x": x, "score": "1", "error": error,
            "preset": preset}


def test_hand_made_results(tmp_path):
    labels = metrics.load_labels(_labels(tmp_path, [
        {"file": "session1/RtoR/0.jpg", "x": "100.0", "width": 4000, "session": 1, "view": "RtoR"},
        {"file": "session1/RtoR/1.jpg", "x": "200.0", "width": 4000, "session": 1, "view": "RtoR"},
        {"file": "session1/RtoR/2.jpg", "x": "300.0", "width": 4000, "session": 1, "view": "RtoR"},
        {"file": "session1/RtoR/3.jpg", "x": "", "width": 4000, "session": 1, "view": "RtoR"},
        {"file": "session1/RtoR/4.jpg", "x": "", "width": 4000, "session": 1, "view": "RtoR"},
        {"file": "session2/RtoR/0.jpg", "x": "50.0", "width": 1000, "session": 2, "view": "RtoR"},
    ]))
    results = [
        _result("twin/session1/RtoR/0.jpg", True, "102.9"),   # right: 2.9 <= 3
        _result("twin/session1/RtoR/1.jpg", True, "203.5"),   # wrong: 3.5 > 3
        _result("twin/session1/RtoR/2.jpg", False),           # missed
        _result("twin/session1/RtoR/3.jpg", False),           # right: no wire, none found
        _result("twin/session1/RtoR/4.jpg", True, "10"),      # false detection
        _result("twin/session2/RtoR/0.jpg", True, "50.8"),    # wrong at 1000 px: 0.8 > 0.75
        _result("twin/elsewhere.jpg", True, "1"),             # no label
    ]
    pairs = metrics.match_labels(results, labels)
    assert pairs[-1][1] is None
    cells = metrics.score_cells(pairs)
    s1 = next(c for c in cells if c.session == 1)
    assert (s1.images, s1.right, s1.no_wire, s1.false_detections) == (5, 2, 2, 1)
    assert s1.detection_rate == pytest.approx(40.0)
    assert s1.median_error == pytest.approx(3.2)  # of 2.9 and 3.5
    assert s1.paper_rate == 98.31
    s2 = next(c for c in cells if c.session == 2)
    assert s2.right == 0 and s2.errors_px == [pytest.approx(0.8)]
    table = metrics.table_ix_markdown(cells)
    assert "| RtoR | gch | 40.0 (98.3) | 0.0 (96.1) |" in table
    assert "1/2" in table  # false detections over no-wire frames


def test_error_rows_count_as_not_found(tmp_path):
    labels = metrics.load_labels(_labels(tmp_path, [{"file": "a.jpg", "x": "5", "width": 4000, "session": 1,
                                                     "view": "LtoL"}]))
    cell, = metrics.score_cells(metrics.match_labels([_result("a.jpg", True, "5", error="broken")], labels))
    assert cell.right == 0 and cell.unreadable == 1 and math.isnan(cell.median_error)


def test_labels_root_beats_suffix(tmp_path):
    labels = metrics.load_labels(_labels(tmp_path, [
        {"file": "s1/x.jpg", "x": "1", "width": "", "session": "", "view": ""},
        {"file": "s2/x.jpg", "x": "2", "width": "", "session": "", "view": ""}]))
    (tmp_path / "s2").mkdir()
    pairs = metrics.match_labels([_result(str(tmp_path / "s2" / "x.jpg"), True, "2")], labels, labels_root=tmp_path)
    assert pairs[0][1].x == 2.0
    # an ambiguous suffix ("x.jpg" alone) matches nothing rather than the wrong label
    assert metrics.match_labels([_result("x.jpg", True, "2")], labels)[0][1] is None


def test_bad_label_files(tmp_path):
    path = tmp_path / "l.csv"
    path.write_text("name,pos\na,1\n")
    with pytest.raises(ValueError, match="missing file, x"):
        metrics.load_labels(path)
    path.write_text("file,x\na,abc\n")
    with pytest.raises(ValueError, match="line 2"):
        metrics.load_labels(path)
