"""The command line end to end on a tiny twin, and its answers to bad arguments."""

import csv
import json
import os

import cv2
import numpy as np
import pytest

from wirenet.cli import main


def _rows(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    root = tmp_path_factory.mktemp("twin")
    assert main(["synth", str(root), "--scale", "0.15", "--per-cell", "1", "--seed", "7", "--no-progress"]) == 0
    return root


def test_synth_layout(twin):
    labels = _rows(twin / "labels.csv")
    assert len(labels) == 16
    assert {(r["file"].split("/")[0], r["file"].split("/")[1]) for r in labels} == {
        (f"session{s}", v) for s in range(1, 5) for v in ("LtoL", "LtoR", "RtoL", "RtoR")}
    for row in labels:
        assert (twin / row["file"]).is_file()


def test_detect_evaluate_and_resume(twin, tmp_path, capsys):
    out = tmp_path / "results.csv"
    assert main(["detect", str(twin), "--out", str(out), "--preset", "gch", "--engine", "opencv", "--no-progress"]) == 0
    rows = _rows(out)
    assert len(rows) == 16
    assert set(rows[0]) >= {"path", "found", "x", "score", "error"}
    assert all(r["found"] in ("true", "false") and r["error"] == "" for r in rows)
    assert all((r["x"] == "") == (r["found"] == "false") for r in rows)
    assert {r["view"] for r in rows} == {"LtoL", "LtoR", "RtoL", "RtoR"}
    assert {(r["view"], r["camera"]) for r in rows} == {("LtoL", "C3"), ("LtoR", "C1"), ("RtoL", "C4"), ("RtoR", "C2")}
    before = out.read_bytes()
    # a second run on a finished output does nothing
    assert main(["detect", str(twin), "--out", str(out), "--preset", "gch", "--engine", "opencv", "--no-progress"]) == 0
    assert out.read_bytes() == before
    # a run that lost its last rows redoes exactly those
    lines = before.decode().splitlines(keepends=True)
    out.write_text("".join(lines[:-3]) + lines[-3][:7])
    assert main(["detect", str(twin), "--out", str(out), "--preset", "gch", "--engine", "opencv", "--no-progress"]) == 0
    again = _rows(out)
    assert sorted(r["path"] for r in again) == sorted(r["path"] for r in rows)
    capsys.readouterr()
    table = tmp_path / "table.md"
    cells = tmp_path / "cells.csv"
    assert main(["evaluate", str(out), str(twin / "labels.csv"), "--markdown", str(table), "--csv", str(cells)]) == 0
    printed = capsys.readouterr().out
    assert "| LtoR | gch |" in printed and "(36.3)" in printed  # the paper's LtoR session-1 GCH rate beside ours
    assert table.read_text() in printed
    assert len(_rows(cells)) == 16


def test_detect_torch_engine_gives_the_opencv_engines_rows(twin, tmp_path):
    """The paper's preset in torch, default segments (cv2.HoughLinesP bit for bit): the same found,
    x and score as the reference engine on every file; --segments tensor runs too."""
    fields = ("path", "found", "x", "score", "error", "view", "camera", "width", "height")
    rows = {}
    for engine, extra in (("opencv", []), ("torch", []), ("tensor", ["--segments", "tensor"])):
        out = tmp_path / f"{engine}.csv"
        argv = ["detect", str(twin), "--out", str(out), "--preset", "gech", "--no-progress",
                "--engine", "opencv" if engine == "opencv" else "torch", *extra]
        assert main(argv) == 0
        rows[engine] = [{k: r[k] for k in fields} for r in _rows(out)]
    assert len(rows["opencv"]) == 16 and rows["torch"] == rows["opencv"]
    assert [r["path"] for r in rows["tensor"]] == [r["path"] for r in rows["opencv"]]
    assert all(r["error"] == "" for r in rows["tensor"])
    with pytest.raises(SystemExit):
        main(["detect", str(twin), "--out", str(tmp_path / "o.csv"), "--preset", "gch", "--segments", "exact"])


def test_detect_default_preset_is_wirenet_on_torch(twin, tmp_path):
    out = tmp_path / "results.csv"
    assert main(["detect", str(twin), "--out", str(out), "--no-progress", "--batch-size", "3"]) == 0
    rows = _rows(out)
    assert len(rows) == 16 and {r["preset"] for r in rows} == {"wirenet"}
    assert all(r["error"] == "" for r in rows)
    with pytest.raises(SystemExit):
        main(["detect", str(twin), "--out", str(tmp_path / "o.csv"), "--engine", "opencv"])  # wirenet needs torch


def test_detect_plumb_settings_are_the_detectors(twin, tmp_path):
    """``--plumb NAME=VALUE`` runs the default detector with those settings: its rows are
    :func:`wirenet.plumb.detect_plumb`'s with the same :class:`PlumbParams`, and differ from the
    defaults' where a setting matters (every line's bar out of reach: nothing found)."""
    import torch

    from wirenet.plumb import PlumbParams, detect_plumb
    from wirenet.synth import view_camera

    settings = ["line_sign_changes=1", "line_kernel=blurred", "hot_pixel_min=None"]
    out = tmp_path / "set.csv"
    assert main(["detect", str(twin), "--out", str(out), "--no-progress", "--no-track", "--plumb", *settings]) == 0
    params = PlumbParams(line_sign_changes=1, line_kernel="blurred", hot_pixel_min=None)
    for row in _rows(out):
        image = cv2.imread(row["path"], cv2.IMREAD_GRAYSCALE)
        expected, = detect_plumb(torch.from_numpy(image)[None], view_camera(row["view"]), params)
        assert (row["found"] == "true") == expected.found, row
        if expected.found:
            assert abs(float(row["x"]) - expected.x) < 1e-3, row
    unreachable = tmp_path / "none.csv"
    assert main(["detect", str(twin), "--out", str(unreachable), "--no-progress", "--no-track",
                 "--plumb", "z_min=1e9", "line_z_min=None"]) == 0
    assert not any(r["found"] == "true" for r in _rows(unreachable))
    default = tmp_path / "default.csv"
    assert main(["detect", str(twin), "--out", str(default), "--no-progress", "--no-track"]) == 0
    assert any(r["found"] == "true" for r in _rows(default))


@pytest.mark.parametrize("argv, message", [
    (["--plumb", "nope=1"], "--plumb 'nope=1': expected NAME=VALUE with NAME one of block_rows"),
    (["--plumb", "z_min"], "--plumb 'z_min': expected NAME=VALUE"),
    (["--plumb", "block_rows=x"], "--plumb 'block_rows=x': 'x' is not a whole number"),
    (["--plumb", "line_sign_changes=2"], "line_sign_changes must be 0 or 1, got 2"),
    (["--preset", "gch", "--plumb", "z_min=5"], "--plumb sets the wirenet preset's detector; it does not go with "
                                                "--preset gch"),
])
def test_bad_plumb_settings_give_clear_messages(twin, tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        main(["detect", str(twin), "--out", str(tmp_path / "r.csv"), "--no-progress", *argv])
    assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "r.csv").exists()


def test_detect_bad_files_get_error_rows(tmp_path):
    good = (np.random.default_rng(0).random((75, 100)) * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "good.png"), good)
    (tmp_path / "empty.jpg").write_bytes(b"")
    (tmp_path / "text.jpg").write_text("not an image")
    cv2.imwrite(str(tmp_path / "square.png"), good[:, :75])  # wrong aspect ratio for the camera
    out = tmp_path / "r.csv"
    assert main(["detect", str(tmp_path), "--camera", "C2", "--out", str(out), "--no-progress"]) == 0
    rows = {os.path.basename(r["path"]): r for r in _rows(out)}
    assert rows["good.png"]["error"] == ""
    assert "empty file" in rows["empty.jpg"]["error"]
    assert "not a decodable image" in rows["text.jpg"]["error"]
    assert "not the same camera" in rows["square.png"]["error"]


def test_camera_none_takes_an_undistorted_image_of_any_size(tmp_path):
    """An image already undistorted, 16:9, with a plumb line at x 611.4: the view's camera (4:3)
    refuses it with the reason in its row; ``--camera none`` takes it as it is and finds the line."""
    rng = np.random.default_rng(3)
    columns = np.arange(960)
    line = np.exp(-0.5 * ((columns - 611.4) / 0.6) ** 2)
    image = 100 + rng.normal(0, 3, (540, 960)) + 40 * line / line.sum()
    cv2.imwrite(str(tmp_path / "plumb.png"), np.clip(np.rint(image), 0, 255).astype(np.uint8))
    refused, taken = tmp_path / "refused.csv", tmp_path / "taken.csv"
    assert main(["detect", str(tmp_path / "plumb.png"), "--out", str(refused), "--no-progress"]) == 0
    assert "not the same camera" in _rows(refused)[0]["error"]
    assert main(["detect", str(tmp_path / "plumb.png"), "--camera", "none", "--out", str(taken), "--no-progress"]) == 0
    row = _rows(taken)[0]
    assert row["error"] == "" and row["found"] == "true" and row["camera"] == "none"
    assert abs(float(row["x"]) - 611.4) < 0.1


def test_bad_arguments_give_clear_messages(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["detect", str(tmp_path / "missing"), "--out", str(tmp_path / "r.csv")])
    assert exc.value.code == 2 and "missing: no such file or folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        main(["detect", str(tmp_path / "empty"), "--out", str(tmp_path / "r.csv")])
    assert "no image files" in capsys.readouterr().err
    bad_camera = tmp_path / "cam.json"
    bad_camera.write_text(json.dumps({"fx": 1, "fy": 1, "cx": 0, "cy": 0, "k1": 0, "k2": 0, "p1": 0, "p2": 0}))
    with pytest.raises(SystemExit):
        main(["detect", str(tmp_path), "--camera", str(bad_camera), "--out", str(tmp_path / "r.csv")])
    assert "missing required key(s) k3" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["detect", str(tmp_path), "--camera", "C7", "--out", str(tmp_path / "r.csv")])
    assert "neither a preset" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", str(tmp_path / "nope.csv"), str(tmp_path / "labels.csv")])
    assert "nope.csv: no such file" in capsys.readouterr().err
