"""Overlay pictures: the drawn curve sits on the wire in the raw frame, names are safe and unique, errors are clear."""

import cv2
import numpy as np
import pytest

from wirenet.camera import CameraModel
from wirenet.data import ImageError
from wirenet.detection import Detection
from wirenet.overlay import (
    DETECTION_BGR,
    FULL_VIEW_WIDTH,
    HEADER_PX,
    LABEL_BGR,
    Evidence,
    OverlayError,
    compute_evidence,
    overlay_name,
    render_overlay,
    write_overlay,
)
from wirenet.plumb import detect_plumb

SHAPE = (300, 400)


def _camera(width=400, height=300):
    # C2 at a tenth of its size: strong barrel distortion, so a wire near the left edge is visibly curved
    return CameraModel.preset("C2").for_image(width, height)


def wire_image(camera, x_mid, *, shape=SHAPE, seed=0, contrast=60.0):
    """A noisy frame holding a one-pixel wire at ``x = x_mid`` of the undistorted frame, drawn in the raw frame."""
    rng = np.random.default_rng(seed)
    h, w = shape
    image = rng.normal(100.0, 2.0, shape)
    v = np.linspace(-0.2 * h, 1.2 * h, 20 * h)
    ud, vd = camera.distort_pixels(np.full_like(v, x_mid), v)
    inside = (vd > -0.5) & (vd < h - 0.5) & (ud > -0.5) & (ud < w - 0.5)
    image[np.round(vd[inside]).astype(int), np.round(ud[inside]).astype(int)] += contrast
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def _coloured(picture, row, colour, columns=slice(None)):
    """Columns of ``row`` (of the frame part) drawn in exactly ``colour``."""
    line = picture[HEADER_PX + row, columns]
    return np.flatnonzero((line == np.array(colour)).all(axis=1))


@pytest.fixture(scope="module")
def wire():
    camera = _camera()
    image = wire_image(camera, 60.3)
    detection = detect_plumb(image[None], camera)[0]
    return camera, image, detection


def test_detected_curve_lies_on_the_wire_in_the_raw_frame(wire):
    camera, image, detection = wire
    assert detection.found and abs(detection.x - 60.3) < 0.3
    picture = render_overlay(image, camera=camera, detection=detection, preset="wirenet", view="RtoR",
                             label_x=90.0)
    assert picture.dtype == np.uint8 and picture.ndim == 3
    width = SHAPE[1]
    for row in (5, 40, 149, 150, 260, 294):  # the curve bends by ~9 px between the middle and the top
        wire_column = int(np.argmax(image[row].astype(int)))  # the drawn wire is the brightest pixel of its row
        red = _coloured(picture, row, DETECTION_BGR, slice(0, width))
        assert red.size, f"no red pixel at row {row}"
        assert abs(red.mean() - wire_column) <= 1.0, (row, red, wire_column)
    # the middle row: at the camera's raw position of the detected x
    expected = camera.distort_pixels(np.array([detection.x]), np.array([149.5]))[0][0]
    assert abs(_coloured(picture, 149, DETECTION_BGR, slice(0, width)).mean() - expected) <= 1.0
    # the label in cyan, where x = 90 of the undistorted frame maps on the middle row
    expected_label = camera.distort_pixels(np.array([90.0]), np.array([149.5]))[0][0]
    cyan = _coloured(picture, 149, LABEL_BGR, slice(0, width))
    assert cyan.size and abs(cyan.mean() - expected_label) <= 1.0
    # a vertical line at x would be off by pixels at the top: the curve follows the distortion
    top = _coloured(picture, 5, DETECTION_BGR, slice(0, width)).mean()
    assert top - _coloured(picture, 149, DETECTION_BGR, slice(0, width)).mean() > 4


def test_not_found_draws_no_detection_and_zooms_on_the_label(wire):
    camera, image, _ = wire
    picture = render_overlay(image, camera=camera, detection=Detection.none(2.0), preset="wirenet", label_x=60.3)
    frame = picture[HEADER_PX:HEADER_PX + SHAPE[0], :SHAPE[1]]
    assert not (frame == np.array(DETECTION_BGR)).all(axis=2).any()
    assert (frame == np.array(LABEL_BGR)).all(axis=2).any()
    # the zoom (right of the frame) holds the label's curve in its top quarter, near its centre
    zoom_top = picture[HEADER_PX + 5, SHAPE[1]:]
    cyan = np.flatnonzero((zoom_top == np.array(LABEL_BGR)).all(axis=1))
    assert cyan.size and abs(cyan.mean() - zoom_top.shape[0] / 2) < 40


def test_evidence_peaks_at_the_wire(wire):
    camera, image, detection = wire
    ridge = compute_evidence(image, camera=camera, preset="wirenet")
    counts, edges = np.histogram(ridge.xs, bins=400, range=(-0.5, 399.5), weights=ridge.weights)
    assert abs(edges[np.argmax(counts)] + 0.5 - detection.x) <= 1
    segments = compute_evidence(image, camera=camera, preset="gch", view="RtoR")
    assert segments.xs.size and segments.window is not None
    lo, hi = segments.window
    assert lo - 2 <= 60.3 <= hi + 2  # the densest window of the segments' x holds the wire
    with pytest.raises(ValueError, match="preset 'nope'"):
        compute_evidence(image, camera=camera, preset="nope")


def test_the_wirenet_evidence_follows_the_detectors_settings(wire):
    """``plumb`` (``wirenet detect --plumb``) reaches the ridge points the picture shows: a higher
    bar for a point leaves fewer of them, and the defaults' evidence is that of ``PlumbParams()``."""
    from wirenet.plumb import PlumbParams

    camera, image, _ = wire
    default = compute_evidence(image, camera=camera, preset="wirenet")
    same = compute_evidence(image, camera=camera, preset="wirenet", plumb=PlumbParams())
    assert np.array_equal(default.xs, same.xs) and np.array_equal(default.weights, same.weights)
    stricter = PlumbParams(point_snr=3 * PlumbParams().point_snr)
    strict = compute_evidence(image, camera=camera, preset="wirenet", plumb=stricter)
    assert 0 < strict.xs.size < default.xs.size


def test_full_size_frame_is_downscaled_and_the_file_small(tmp_path):
    camera = _camera(2000, 1500)
    image = wire_image(camera, 600.0, shape=(1500, 2000), contrast=40)
    evidence = Evidence(np.array([600.0, 600.2]), np.ones(2), (599.0, 609.0), 0.0, "given")
    picture = render_overlay(image, camera=camera, detection=Detection(True, 600.0, 5.0), preset="gch",
                             evidence=evidence)
    scale = FULL_VIEW_WIDTH / 2000
    assert picture.shape[1] < FULL_VIEW_WIDTH + 250
    ud, vd = camera.distort_pixels(np.array([600.0]), np.array([749.5]))
    row, col = round((vd[0] + 0.5) * scale - 0.5), (ud[0] + 0.5) * scale - 0.5
    red = _coloured(picture, row, DETECTION_BGR, slice(0, FULL_VIEW_WIDTH))
    assert red.size and abs(red.mean() - col) <= 1.0
    out = write_overlay(tmp_path, tmp_path / "big.png", image, camera=camera, detection=Detection(True, 600.0, 5.0),
                        preset="gch", evidence=evidence)
    assert out.suffix == ".jpg" and out.stat().st_size < 300_000
    decoded = cv2.imdecode(np.fromfile(out, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == picture.shape
    # 4:4:4 JPEG keeps a one-pixel red line red
    b, g, r = decoded[HEADER_PX + row, round(col)].astype(int)
    assert r > 150 and r - max(b, g) > 80


def test_names_are_unique_safe_and_paths_with_spaces_and_non_ascii_work(tmp_path, wire):
    camera, image, detection = wire
    folders = [tmp_path / "run a" / "séssion 1" / "RtoR", tmp_path / "run b" / "séssion 1" / "RtoR"]
    written = []
    for folder in folders:
        folder.mkdir(parents=True)
        path = folder / "ünïcode frame.png"
        cv2.imencode(".png", image)[1].tofile(str(path))
        out_dir = tmp_path / "över lays"
        written.append(write_overlay(out_dir, path, camera=camera, detection=detection, preset="wirenet"))
    assert written[0] != written[1] and all(p.is_file() for p in written)
    for p in written:
        assert p.name.isascii() and " " not in p.name
        assert p.name.startswith("session_1_RtoR_unicode_frame-wirenet-")
    assert overlay_name(folders[0] / "x.jpg", preset="gch") != overlay_name(folders[0] / "x.jpg", preset="fch")
    assert overlay_name(folders[0] / "x.jpg") == overlay_name(folders[0] / "x.jpg")


def test_errors_name_the_file(tmp_path, wire):
    camera, image, detection = wire
    missing = tmp_path / "no such.jpg"
    with pytest.raises(ImageError, match="no such.jpg"):
        write_overlay(tmp_path, missing, camera=camera, detection=detection, preset="gch")
    junk = tmp_path / "junk.jpg"
    junk.write_bytes(b"not an image at all")
    with pytest.raises(ImageError, match="junk.jpg"):
        write_overlay(tmp_path, junk, camera=camera, detection=detection, preset="gch")
    blocker = tmp_path / "a file"
    blocker.write_text("x")
    with pytest.raises(OverlayError, match="cannot write the overlay of .*frame.png"):
        write_overlay(blocker / "sub", tmp_path / "frame.png", image, camera=camera, detection=detection,
                      preset="gch")
    with pytest.raises(OverlayError, match="frame.png: .*aspect"):
        write_overlay(tmp_path, tmp_path / "frame.png", image[:, :200], camera=camera, detection=detection,
                      preset="gch")
    with pytest.raises(OverlayError, match="preset 'canny'"):
        render_overlay(image, camera=camera, detection=detection, preset="canny")
    with pytest.raises(OverlayError, match="Detection"):
        render_overlay(image, camera=camera, detection=(True, 3.0), preset="gch")


def test_evidence_failure_is_written_not_raised(monkeypatch):
    from wirenet import overlay

    calls = []
    monkeypatch.setattr(overlay, "compute_evidence", lambda *a, **k: calls.append(1) or 1 / 0)
    tiny = np.full((6, 8), 100, np.uint8)  # a failing evidence pass: the picture says why instead of raising
    picture = render_overlay(tiny, camera=CameraModel(fx=8.0, fy=8.0, cx=3.5, cy=2.5), detection=Detection.none(),
                             preset="wirenet")
    assert calls and picture.ndim == 3 and picture.shape[0] > HEADER_PX + 6
