"""wirenet report: the table's numbers, the plots and overlays embedded, error rows and worst images listed."""

import base64
import csv
import html
import re

import cv2
import numpy as np
import pytest

from wirenet import metrics, report
from wirenet.camera import CameraModel
from wirenet.cli import main
from wirenet.detect import run_detect
from wirenet.overlay import DETECTION_BGR, HEADER_PX
from wirenet.report import PLOT_HINT, ReportError, split_inputs, write_report

CAMERAS = {"RtoR": "C2", "LtoL": "C3"}
#: (session, view, index): label x (None: no wire), and what the hand-written wirenet results say
FRAMES = {
    (1, "RtoR", 0): (150.0, "right"),
    (1, "RtoR", 1): (250.0, "wrong"),   # found 50 px off
    (1, "RtoR", 2): (120.0, "miss"),
    (1, "RtoR", 3): (None, "false"),
    (2, "LtoL", 0): (200.0, "right"),
    (2, "LtoL", 1): (180.0, "unreadable"),
    (2, "LtoL", 2): (220.0, "wrong20"),  # found 20 px off
}
GONE = (1, "RtoR", 9)  # labelled and in the results, but its image file is not there


def _wire_image(camera, x_mid, seed):
    rng = np.random.default_rng(seed)
    image = rng.normal(100.0, 2.0, (300, 400))
    if x_mid is not None:
        v = np.linspace(-60, 360, 6000)
        ud, vd = camera.distort_pixels(np.full_like(v, x_mid), v)
        inside = (vd > -0.5) & (vd < 299.5) & (ud > -0.5) & (ud < 399.5)
        image[np.round(vd[inside]).astype(int), np.round(ud[inside]).astype(int)] += 50
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def _file(session, view, index):
    return f"session{session}/{view}/{index:05d}.png"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("shaft")
    labels = root / "labels.csv"
    with open(labels, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["file", "x", "tilt", "session", "view", "width", "height"])
        for (s, v, i), (x, _) in list(FRAMES.items()) + [(GONE, (130.0, "wrong"))]:
            writer.writerow([_file(s, v, i), "" if x is None else x, 0.0, s, v, 400, 300])
            if (s, v, i) != GONE:
                path = root / _file(s, v, i)
                path.parent.mkdir(parents=True, exist_ok=True)
                camera = CameraModel.preset(CAMERAS[v]).for_image(400, 300)
                cv2.imwrite(str(path), _wire_image(camera, x, seed=i + 10 * s))
    results = root / "wirenet.csv"
    with open(results, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["path", "found", "x", "score", "error", "view", "camera", "preset", "width", "height"])
        for (s, v, i), (x, what) in FRAMES.items():
            path = str(root / _file(s, v, i))
            found, xx, error = {"right": (True, (x or 0) + 0.1, ""), "wrong": (True, (x or 0) + 50, ""),
                                "wrong20": (True, (x or 0) + 20, ""), "miss": (False, None, ""),
                                "false": (True, 200.0, ""),
                                "unreadable": (False, None, f"{path}: truncated JPEG (no end-of-image marker)"),
                                }[what]
            writer.writerow([path, "true" if found else "false", "" if xx is None else xx, 7.5, error, v,
                             CAMERAS[v], "wirenet", 400, 300])
        writer.writerow([str(root / _file(*GONE)), "true", 130.0 + 100, 9.0, "", "RtoR", "C2", "wirenet", 400, 300])
    gch = root / "gch.csv"
    run_detect([root / "session1", root / "session2"], out=gch, preset="gch", engine="opencv", progress=False,
               log=lambda m: None)
    return root, labels, results, gch


def _pairs(results, labels):
    table = metrics.load_labels(labels)
    pairs = []
    for file in results:
        pairs += metrics.match_labels(metrics.load_results(file), table, labels_root=labels.parent)
    return pairs


def _html_table(text, css):
    body = re.search(rf'<table class="{css}">(.*?)</table>', text, re.DOTALL).group(1)
    return [[html.unescape(c) for c in re.findall(r"<td>(.*?)</td>", row, re.DOTALL)]
            for row in re.findall(r"<tr>(.*?)</tr>", body, re.DOTALL) if "<td>" in row]


def _section(text, start, end):
    return text[text.index(start):text.index(end, text.index(start))]


def test_html_report_numbers_plots_errors_worst_and_overlays(data, tmp_path):
    _root, labels, results, gch = data
    out = write_report([results, gch, labels], out=tmp_path / "report.html", overlays=20)
    text = out.read_text(encoding="utf-8")
    # the table: wirenet evaluate's numbers, and the hand-made results' rates
    expected = metrics.table_ix_markdown(metrics.score_cells(_pairs([results, gch], labels)))
    expected_rows = [[c.strip() for c in line.strip("|").split("|")] for line in expected.splitlines()[2:]
                     if line.startswith("|")]
    rows = _html_table(text, "table-ix")
    assert rows == expected_rows and len(rows) == 4
    by = {(r[0], r[1]): r for r in rows}
    assert by[("RtoR", "wirenet")][2] == "20.0"  # one right of five (no paper rate for wirenet)
    assert by[("RtoR", "wirenet")][-1] == "1/1"  # one false detection of one wire-less frame
    assert by[("LtoL", "wirenet")][3] == "33.3"  # one right of three: a wrong pick and an unreadable file
    assert by[("RtoR", "gch")][2].endswith("(98.3)")  # the paper's rate beside ours
    # plots embedded: rates, |error| distribution, sequences
    assert text.count("data:image/png;base64,") == 3
    # error rows
    errors = _section(text, "Error rows (1)", "Worst images")
    assert "truncated JPEG" in errors and "00001.png" in errors
    # worst images, worst first
    wrong = _section(text, "Largest |error|", "Misses")
    assert wrong.index("00009.png") < wrong.index("session1/RtoR/00001.png") < wrong.index("session2/LtoL/00002.png")
    assert "session1/RtoR/00002.png" in _section(text, "Misses", "False detections")
    assert "session1/RtoR/00003.png" in _section(text, "False detections", "Overlays")
    # overlays: every listed bad image with a file (not the unreadable one), the missing file listed with why
    overlays = dict(re.findall(r'<img alt="([^"]*)" src="data:image/jpeg;base64,([A-Za-z0-9+/=]+)"', text))
    assert "00009.png: image file not found here" in text
    drawn = {re.search(r"session\d/\w+/\d+\.png", alt).group(0) for alt in overlays if alt.startswith("wirenet")}
    assert drawn == {"session1/RtoR/00001.png", "session2/LtoL/00002.png", "session1/RtoR/00002.png",
                     "session1/RtoR/00003.png"}
    [wrong_pick] = [data for alt, data in overlays.items() if alt.startswith("wirenet") and "RtoR/00001.png" in alt]
    first = cv2.imdecode(np.frombuffer(base64.b64decode(wrong_pick), np.uint8), cv2.IMREAD_COLOR)
    assert first is not None and first.shape[0] > HEADER_PX + 300
    # wirenet's next-worst pick, 00001 (found at 300): red where x = 300 lies on its middle row
    camera = CameraModel.preset("C2").for_image(400, 300)
    ud, vd = camera.distort_pixels(np.array([300.0]), np.array([149.5]))
    row = first[HEADER_PX + round(vd[0]), :400].astype(int)
    red = np.flatnonzero((row[:, 2] > 150) & (row[:, 2] - row[:, :2].max(axis=1) > 80))
    assert DETECTION_BGR == (0, 0, 255)  # what the test reads as red
    assert red.size and abs(red.mean() - ud[0]) <= 1.5


def test_markdown_report_writes_images_beside_it(data, tmp_path):
    _root, labels, results, _gch = data
    out = write_report([results], labels=labels, out=tmp_path / "sub dir" / "rëport.md", overlays=6)
    text = out.read_text(encoding="utf-8")
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(links) >= 3 + 2
    for link in links:
        assert (out.parent / link).is_file(), link
    overlay_links = [link for link in links if link.endswith(".jpg")]
    # two frames called 00000.png (session1/RtoR, session2/LtoL) get two different overlays
    zeros = [link for link in overlay_links if "00000" in link]
    assert len(set(zeros)) == len(zeros)
    assert "| LtoL | wirenet | " in text and "Error rows (1)" in text


def test_without_labels_found_rates_and_sequences(data, tmp_path):
    _, _, results, _ = data
    out = write_report([results], out=tmp_path / "r.md")
    text = out.read_text(encoding="utf-8")
    assert "| RtoR | wirenet | 80.0 |" in text  # session 1 RtoR: 4 of 5 found (00009 included), right or wrong
    assert "| LtoL | wirenet |  | 66.7 |" in text  # session 2 LtoL: the unreadable file counts as not found
    assert "sequences.png" in text and "errors.png" not in text
    assert "Worst images" not in text and "Error rows (1)" in text


def test_without_matplotlib_tables_only_and_how_to_get_plots(data, tmp_path, monkeypatch):
    _, labels, results, _ = data
    monkeypatch.setattr(report, "_matplotlib", lambda: None)
    out = write_report([results, labels], out=tmp_path / "r.html", overlays=0)
    text = out.read_text(encoding="utf-8")
    assert "data:image/png" not in text and html.escape(PLOT_HINT) in text
    assert _html_table(text, "table-ix")


def test_inputs_are_told_apart_by_header(data, tmp_path):
    _, labels, results, gch = data
    assert split_inputs([labels, results, gch]) == ([results, gch], labels)
    with pytest.raises(ReportError, match="more than one labels file"):
        split_inputs([results, labels], labels=labels)
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(ReportError, match="other.csv: neither a results file"):
        split_inputs([results, other])
    with pytest.raises(ReportError, match="missing.csv: no such file"):
        split_inputs([tmp_path / "missing.csv"])
    with pytest.raises(ReportError, match="no results CSV"):
        split_inputs([labels])


def test_cli_report(data, tmp_path, capsys):
    _, labels, results, gch = data
    out = tmp_path / "cli.html"
    assert main(["report", str(labels), str(results), str(gch), "--out", str(out), "--overlays", "1"]) == 0
    assert "wrote" in capsys.readouterr().out and out.is_file()
    assert out.read_text(encoding="utf-8").count("data:image/jpeg;base64,") == 0  # the one chosen (00009) is gone
    with pytest.raises(SystemExit) as exc:
        main(["report", str(results), "--out", str(tmp_path / "report.txt")])
    assert exc.value.code == 2 and "report.txt: the report is .html or .md" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["report", str(results), "--out", str(out), "--overlays", "-1"])
    assert "--overlays must be 0 or more" in capsys.readouterr().err
