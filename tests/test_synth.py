import csv
import os
import signal
import subprocess
import sys
import time
import math

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy import special

from wirenet import paper
from wirenet.camera import CameraModel
from wirenet.synth import (LABEL_COLUMNS, _band_fraction, add_wire, frame_indices, frame_size, frames_without_wire,
                           render_frame, render_twin, view_camera)
from budget import examples

REQUIRED_COLUMNS = ("file", "x", "tilt", "session", "view", "camera", "width", "height", "wire_width_px", "index")


def _reference_opencv_wire_profile(view, session, index, *, scale, seed=0, contrast=120.0):
    """The wire as ``cv2.undistort`` shows it, row by row.

    Renders the frame with and without the wire (noise and distractors off, a fixed contrast),
    undistorts both with the installed cv2 and the Table II camera scaled to the frame, and
    measures per undistorted row, near the label line ``x + tilt (y - (H - 1) / 2)``, the
    intensity-weighted centroid of the wire's contrast and its integral divided by ``contrast``
    (the wire's width in px). Rows where the undistorted frame reaches outside the raw image
    (so the wire is cut) are left out.

    Returns:
        truth, label x per kept row, centroid per kept row, width per kept row.
    """
    options = dict(scale=scale, seed=seed, noise=False, distractors=False, contrast=contrast)
    with_wire, truth = render_frame(view, session, index, **options)
    without, _ = render_frame(view, session, index, with_wire=False, **options)
    height, width = with_wire.shape
    camera = CameraModel.preset(paper.VIEW_CAMERA[view]).scaled(width, height)
    diff = (cv2.undistort(with_wire, camera.K, camera.dist_coeffs).astype(np.float64)
            - cv2.undistort(without, camera.K, camera.dist_coeffs).astype(np.float64))
    if truth["x"] is None:
        return truth, None, None, None
    rows = np.arange(height)
    label = truth["x"] + truth["tilt"] * (rows - (height - 1) / 2)
    cols = np.floor(label).astype(int)[:, None] + np.arange(-5, 7)
    inside = (cols.min(axis=1) >= 0) & (cols.max(axis=1) < width)
    rows, label, cols = rows[inside], label[inside], cols[inside]
    window = diff[rows[:, None], cols]
    mass = window.sum(axis=1)
    keep = mass > 0.5 * contrast * truth["wire_width_px"]
    centroid = (window * cols).sum(axis=1)[keep] / mass[keep]
    return truth, label[keep], centroid, mass[keep] / contrast


def _check_wire_geometry(view, session, index, *, scale, seed=0):
    truth, label, centroid, widths = _reference_opencv_wire_profile(view, session, index, scale=scale, seed=seed)
    assert truth["x"] is not None, f"{view} session {session} frame {index} holds no wire: pick another frame"
    height = truth["height"]
    error = centroid - label
    # The wire is there along (nearly) its whole length, within 0.5 px of its label in every
    # row, and without a systematic offset.
    assert len(error) >= 0.97 * height, f"{view}: wire found in only {len(error)} of {height} rows"
    assert np.abs(error).max() < 0.5, f"{view}: max |centroid - label| = {np.abs(error).max():.3f} px"
    assert abs(error.mean()) < 0.05, f"{view}: mean centroid - label = {error.mean():.4f} px"
    # Its width in the undistorted frame is fx * 0.2 mm / Z of the scaled camera.
    expected = paper.wire_width_px(view, CameraModel.preset(paper.VIEW_CAMERA[view]).fx) * width_scale(scale)
    expected *= math.hypot(1.0, truth["tilt"])  # a row crosses a tilted band on the slant
    assert widths.mean() == pytest.approx(expected, rel=0.01)
    return np.abs(error).max(), error.mean(), widths.mean() / expected - 1


def width_scale(scale):
    return frame_size(scale)[0] / paper.PAPER_IMAGE_SIZE[0]


# ----------------------------------------------------------------------------- geometry and width
@pytest.mark.parametrize("view", paper.VIEWS)
def test_wire_sits_on_its_label_after_cv2_undistort(view):
    # Measured (seed 0, session 1, frame 100, scale 0.5): max |error| 0.17-0.22 px per row,
    # mean error below 0.005 px, width within 0.2 % of fx * 0.2 / Z.
    _check_wire_geometry(view, 1, 100, scale=0.5)


@settings(max_examples=examples(6), deadline=None)
@given(view=st.sampled_from(paper.VIEWS), session=st.sampled_from(paper.SESSIONS),
       index=st.integers(0, 800), seed=st.integers(0, 2 ** 32 - 1))
def test_wire_geometry_random_frames(view, session, index, seed):
    assume(render_frame(view, session, index, scale=0.004, seed=seed)[1]["has_wire"])  # ~3 % hold none
    _check_wire_geometry(view, session, index, scale=0.5, seed=seed)


@pytest.mark.slow
@pytest.mark.parametrize("view", paper.VIEWS)
def test_wire_geometry_full_size(view):
    # Measured at 4000 x 3000: max |error| 0.14-0.19 px per row, mean below 0.003 px.
    _check_wire_geometry(view, 2, 450, scale=1.0)


@settings(max_examples=examples(6), deadline=None)
@given(view=st.sampled_from(paper.VIEWS), x_frac=st.floats(0.15, 0.85), tilt=st.floats(-0.01, 0.01),
       width_px=st.floats(0.1, 2.0), psf=st.floats(0.3, 0.8), contrast=st.floats(5.0, 80.0),
       level=st.integers(0, 150))
def test_add_wire_draws_the_labelled_line_on_any_background(view, x_frac, tilt, width_px, psf, contrast, level):
    # In the raw frame, each row's added mass is centred on the distorted line; undistorted by the
    # installed cv2 it lies on x + tilt (y - yc) in every row and carries contrast x width on the
    # slant, whatever lies behind it. The lens blur is kept at 0.3 px or more, as a real lens
    # has: without it a line narrower than a pixel is aliased, and its centroid per row locks to
    # the pixel grid (0.75 px wide, no blur: 0.16 px off in the raw frame, 0.3 px after the remap).
    camera = view_camera(view, scale=0.25)
    width, height = camera.size
    x = x_frac * width
    background = np.random.default_rng(level).uniform(level, level + 100, (height, width)).astype(np.float32)
    drawn = add_wire(background, camera, x, contrast=contrast, tilt=tilt, width_px=width_px, psf_sigma=psf)
    assert drawn.dtype == np.float32 and drawn.shape == background.shape
    added = (drawn - background).astype(np.float64)
    v = np.linspace(-0.2 * height, 1.2 * height, 20 * height)  # the line, sampled densely and distorted
    xd, yd = camera.distort_pixels(x + tilt * (v - (height - 1) / 2), v)
    raw_rows = np.arange(5, height - 5)
    raw_x = np.interp(raw_rows, yd, xd)
    raw_error = (added[raw_rows] * np.arange(width)).sum(axis=1) / added[raw_rows].sum(axis=1) - raw_x
    assert np.abs(raw_error).max() < 0.25 and abs(raw_error.mean()) < 0.05, (np.abs(raw_error).max(), raw_error.mean())
    diff = cv2.undistort(added, camera.K, camera.dist_coeffs)
    rows = np.arange(height)
    label = x + tilt * (rows - (height - 1) / 2)
    cols = np.floor(label).astype(int)[:, None] + np.arange(-6, 8)
    inside = (cols.min(axis=1) >= 0) & (cols.max(axis=1) < width)
    window = diff[rows[inside][:, None], cols[inside]]
    mass = window.sum(axis=1)
    keep = mass > 0.5 * contrast * width_px
    assert keep.sum() >= 0.95 * height, f"the wire shows in only {keep.sum()} of {height} rows"
    centroid = (window * cols[inside]).sum(axis=1)[keep] / mass[keep]
    error = centroid - label[inside][keep]
    assert np.abs(error).max() < 0.5 and abs(error.mean()) < 0.05, (np.abs(error).max(), error.mean())
    assert np.median(mass[keep]) / contrast == pytest.approx(width_px * math.hypot(1, tilt), rel=0.02)


def test_add_wire_contrast_per_row_and_bad_arguments():
    camera = view_camera("RtoR", scale=0.1)
    width, height = camera.size
    flat = np.zeros((height, width), np.uint8)
    profile = np.linspace(0.0, 20.0, height)  # a wire that brightens down the frame
    added = add_wire(flat, camera, width / 2, contrast=profile, width_px=0.5).sum(axis=1)
    assert added[5] < added[height // 2] < added[-5]
    assert added[height // 2] == pytest.approx(profile[height // 2] * 0.5, rel=0.05)
    with pytest.raises(ValueError, match="image is 300 x 400 .* but camera C2 is 400 x 300"):
        add_wire(flat.T, camera, 10.0, contrast=5.0)
    # the full-size camera is scaled to the image; a blur of 1e-300 px is no blur
    full = add_wire(flat, view_camera("RtoR"), width / 2, contrast=profile, width_px=0.5)
    assert np.array_equal(full, add_wire(flat, camera, width / 2, contrast=profile, width_px=0.5))
    sharp = add_wire(flat, camera, 100.3, contrast=5.0, psf_sigma=1e-300)
    assert np.isfinite(sharp).all() and np.array_equal(sharp, add_wire(flat, camera, 100.3, contrast=5.0, psf_sigma=0))
    with pytest.raises(ValueError, match=r"contrast must be a finite number or an array of shape \(300,\)"):
        add_wire(flat, camera, 10.0, contrast=np.ones(5))
    with pytest.raises(ValueError, match="width_px must be > 0"):
        add_wire(flat, camera, 10.0, contrast=5.0, width_px=0)
    with pytest.raises(ValueError, match="x must be a finite number"):
        add_wire(flat, camera, float("nan"), contrast=5.0)
    with pytest.raises(ValueError, match=r"image must be an \(H, W\) real grey image"):
        add_wire(np.zeros((height, width, 3)), camera, 10.0, contrast=5.0)


@pytest.mark.parametrize("scale", [0.25, 0.5])
def test_downscaled_wire_is_fainter_not_wider(scale):
    # The integrated contrast (the width) scales with the resolution, but the profile's spread
    # stays within a pixel or two: a sub-pixel line loses contrast, not sharpness.
    truth, label, centroid, widths = _reference_opencv_wire_profile("RtoR", 1, 0, scale=scale)
    expected = paper.wire_width_px("RtoR", CameraModel.preset("C2").fx) * scale * math.hypot(1, truth["tilt"])
    assert widths.mean() == pytest.approx(expected, rel=0.01)
    assert widths.mean() < 0.5


def test_wire_width_label_is_the_pinhole_width():
    for view in paper.VIEWS:
        _, truth = render_frame(view, 1, 0, scale=0.25)
        assert truth["wire_width_px"] == pytest.approx(paper.wire_width_px(view, view_camera(view, scale=0.25).fx))
        assert truth["wire_width_px"] == pytest.approx(
            paper.wire_width_px(view, CameraModel.preset(paper.VIEW_CAMERA[view]).fx) * 0.25)


def _reference_band_fraction(d0, gx, gy, width, sigma, n=300):
    """Midpoint rule over the pixel footprint (``n x n``), PSF applied pointwise via the normal CDF."""
    offsets = (np.arange(n) + 0.5) / n - 0.5
    dx, dy = np.meshgrid(offsets, offsets)
    d = d0 + gx * dx + gy * dy
    s = sigma * math.hypot(gx, gy)
    return float(np.mean(special.ndtr((width / 2 - d) / s) - special.ndtr((-width / 2 - d) / s)))


@settings(max_examples=examples(40), deadline=None)
@given(d0=st.floats(-3, 3), gx=st.floats(-2, 2), gy=st.floats(-0.5, 0.5), width=st.floats(0.01, 2),
       sigma=st.floats(0.15, 1.0))
def test_band_fraction_is_the_exact_integral(d0, gx, gy, width, sigma):
    assume(abs(gx) > 0.3)
    got = _band_fraction(np.array([d0]), np.array([gx]), np.array([gy]), width, sigma)[0]
    assert got == pytest.approx(_reference_band_fraction(d0, gx, gy, width, sigma), abs=2e-4)


@settings(max_examples=examples(40), deadline=None)
@given(d0=st.floats(-2, 2), gx=st.floats(0.3, 2), gy=st.floats(-0.5, 0.5), width=st.floats(0.01, 2))
def test_band_fraction_without_psf_is_the_covered_area(d0, gx, gy, width):
    # For each footprint row the covered x-interval is exact; integrate over rows (midpoint, 20k).
    dy = (np.arange(20000) + 0.5) / 20000 - 0.5
    lo = (-width / 2 - d0 - gy * dy) / gx
    hi = (width / 2 - d0 - gy * dy) / gx
    area = np.clip(np.minimum(np.maximum(lo, hi), 0.5) - np.maximum(np.minimum(lo, hi), -0.5), 0, None).mean()
    got = _band_fraction(np.array([d0]), np.array([gx]), np.array([gy]), width, 0.0)[0]
    assert got == pytest.approx(area, abs=1e-6)


# ----------------------------------------------------------------------------- frames
@settings(max_examples=examples(20), deadline=None)
@given(scale=st.floats(0.004, 0.03), view=st.sampled_from(paper.VIEWS), session=st.sampled_from(paper.SESSIONS),
       index=st.integers(0, 800), seed=st.integers(0, 2 ** 32 - 1))
def test_frames_tiny_and_odd_sizes(scale, view, session, index, seed):
    image, truth = render_frame(view, session, index, scale=scale, seed=seed)
    width, height = frame_size(scale)
    assert image.shape == (height, width) and image.dtype == np.uint8
    assert (truth["width"], truth["height"], truth["camera"]) == (width, height, paper.VIEW_CAMERA[view])
    if truth["x"] is not None:
        assert 0.25 * width < truth["x"] < 0.75 * width
        assert abs(truth["tilt"]) <= 0.01
    again, _ = render_frame(view, session, index, scale=scale, seed=seed)
    np.testing.assert_array_equal(image, again)


def test_switching_parts_off_changes_only_those_parts():
    full, truth = render_frame("LtoR", 1, 40, scale=0.2, seed=5)
    plain, _ = render_frame("LtoR", 1, 40, scale=0.2, seed=5, distractors=False)
    clean, _ = render_frame("LtoR", 1, 40, scale=0.2, seed=5, distractors=False, noise=False)
    assert truth["ropes"] >= 3 and truth["x"] is not None
    changed = (full != plain).mean()
    assert 0.005 < changed < 0.5  # the ropes (and whatever else) cover part of the frame only
    noise = plain.astype(float) - clean
    assert 0.2 < noise.std() < 3  # sensor noise at scale 0.2 (it scales with the resolution)


def test_session_3_is_dark_with_clipped_glare():
    bright, _ = render_frame("RtoR", 1, 10, scale=0.1, distractors=False)
    dark, truth = render_frame("RtoR", 3, 10, scale=0.1, distractors=False)
    glare, glare_truth = render_frame("RtoR", 3, 10, scale=0.1)
    assert np.median(dark) < 0.5 * np.median(bright)
    assert truth["glare"] == 0 and (dark == 255).sum() == 0
    assert glare_truth["glare"] == 1 and (glare == 255).sum() > 0


def test_shot_noise_grows_with_the_signal():
    # Variance of (noisy - noise-free) against the noise-free level: a line whose slope is the
    # gain times scale^2 (shot noise), plus a small intercept (read noise and 8-bit rounding).
    scale = 0.5
    noisy, _ = render_frame("RtoR", 1, 3, scale=scale, distractors=False)
    clean, _ = render_frame("RtoR", 1, 3, scale=scale, distractors=False, noise=False)
    diff = noisy.astype(float) - clean
    levels = np.arange(60, 180, 10)
    variance = [diff[(clean >= a) & (clean < a + 10)].var() for a in levels]
    slope = np.polyfit(levels + 4.5, variance, 1)[0]
    assert slope == pytest.approx(0.06 * scale ** 2, rel=0.05)  # measured: 1.6 % off


# ----------------------------------------------------------------------------- the twin
def _read_labels(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_twin_layout_and_labels(tmp_path):
    labels = render_twin(tmp_path, scale=0.05, per_cell=3, sessions=(1, 3), views=("LtoL", "LtoR"),
                         progress=False, workers=1)
    assert labels == tmp_path / "labels.csv"
    with open(labels, newline="", encoding="utf-8") as handle:
        header = next(csv.reader(handle))
    assert tuple(header) == LABEL_COLUMNS and header[:len(REQUIRED_COLUMNS)] == list(REQUIRED_COLUMNS)
    rows = _read_labels(labels)
    assert len(rows) == 2 * 2 * 3
    width, height = frame_size(0.05)
    for row in rows:
        session, view, index = int(row["session"]), row["view"], int(row["index"])
        assert row["file"] == f"session{session}/{view}/{index:05d}.jpg"
        assert index in frame_indices(session, per_cell=3)
        image = cv2.imread(str(tmp_path / row["file"]), cv2.IMREAD_UNCHANGED)
        assert image.shape == (height, width)  # grey, one channel
        assert (row["camera"], int(row["width"]), int(row["height"])) == (paper.VIEW_CAMERA[view], width, height)
        _, truth = render_frame(view, session, index, scale=0.05)
        assert (row["x"] == "") == (truth["x"] is None) == (row["tilt"] == "")
        if truth["x"] is not None:
            assert float(row["x"]) == pytest.approx(truth["x"], abs=1e-4)
            assert float(row["tilt"]) == pytest.approx(truth["tilt"], abs=1e-6)
        assert float(row["wire_width_px"]) == pytest.approx(truth["wire_width_px"], abs=1e-4)
    assert not list(tmp_path.rglob("*.part"))


def test_twin_is_reproducible_in_parallel_and_depends_on_the_seed(tmp_path):
    options = dict(scale=0.03, per_cell=3, sessions=(2, 3), views=("RtoL", "RtoR"), progress=False)
    serial = render_twin(tmp_path / "a", seed=7, workers=1, **options).parent
    parallel = render_twin(tmp_path / "b", seed=7, workers=2, **options).parent
    other = render_twin(tmp_path / "c", seed=8, workers=1, **options).parent
    files = sorted(p.relative_to(serial) for p in serial.rglob("*") if p.is_file())
    assert len(files) == 2 * 2 * 3 + 1
    for file in files:
        assert (serial / file).read_bytes() == (parallel / file).read_bytes(), file
    assert all((serial / f).read_bytes() != (other / f).read_bytes() for f in files if f.suffix == ".jpg")
    xs = [row["x"] for row in _read_labels(serial / "labels.csv")]
    assert xs != [row["x"] for row in _read_labels(other / "labels.csv")]


def test_sequence_drifts_smoothly_with_a_few_wireless_frames(tmp_path):
    labels = render_twin(tmp_path, scale=0.004, full=True, sessions=(1,), views=("RtoR",), progress=False,
                         workers=1, seed=3)
    rows = _read_labels(labels)
    assert [int(r["index"]) for r in rows] == list(range(paper.IMAGES_PER_SESSION[1]))
    present = np.array([r["x"] != "" for r in rows])
    assert 0.02 <= 1 - present.mean() <= 0.05
    # Consecutive frames: the wire moves by a small fraction of the width.
    x = np.array([float(r["x"]) if r["x"] else np.nan for r in rows])
    assert np.nanmax(np.abs(np.diff(x))) < 0.002 * frame_size(0.004)[0]
    # A frame without a wire is that frame rendered with the wire left out, byte for byte.
    absent = int(np.flatnonzero(~present)[0])
    image, truth = render_frame("RtoR", 1, absent, scale=0.004, seed=3)
    wireless, _ = render_frame("RtoR", 1, absent, scale=0.004, seed=3, with_wire=False)
    assert truth["x"] is None and truth["has_wire"] is False
    np.testing.assert_array_equal(image, wireless)
    ok, encoded = cv2.imencode(".jpg", wireless, [cv2.IMWRITE_JPEG_QUALITY, 92])
    assert (tmp_path / rows[absent]["file"]).read_bytes() == encoded.tobytes()


def test_frame_counts_are_the_papers():
    assert 4 * sum(len(frame_indices(s, full=True)) for s in paper.SESSIONS) == 12980
    assert frame_indices(2, per_cell=5) == [0, 200, 400, 600, 800]
    assert frame_size(1.0) == (4000, 3000) and frame_size(0.1) == (400, 300)


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs, match", [
    (dict(view="LtoX"), "view must be one of"),
    (dict(session=5), "session must be one of"),
    (dict(index=-1), r"index must be an integer in \[0, 828\)"),
    (dict(index=828), r"index must be an integer in \[0, 828\)"),
    (dict(index=3, n_frames=0), "n_frames must be a positive integer"),
    (dict(scale=0.0), r"scale must be a number in \(0, 2\]"),
    (dict(scale=float("nan")), r"scale must be a number in \(0, 2\]"),
    (dict(scale=0.001), "at least 16 x 12"),
    (dict(seed=-1), "seed must be a non-negative integer"),
    (dict(contrast="bright"), "contrast must be None"),
])
def test_render_frame_rejects_bad_arguments(kwargs, match):
    args = dict(view="RtoR", session=1, index=0) | kwargs
    view, session, index = args.pop("view"), args.pop("session"), args.pop("index")
    with pytest.raises(ValueError, match=match):
        render_frame(view, session, index, **args)


@pytest.mark.parametrize("kwargs, match", [
    (dict(per_cell=0), "per_cell must be an integer from 1 to 828"),
    (dict(per_cell=900, sessions=(2,)), "per_cell must be an integer from 1 to 801"),
    (dict(jpeg_quality=0), "jpeg_quality must be an integer from 1 to 100"),
    (dict(workers=0), "workers must be a positive integer"),
    (dict(sessions=()), "sessions must be a non-empty sequence"),
    (dict(views="RtoR"), "views must be a non-empty sequence"),
    (dict(views=("RtoR", "RtoR")), "must not repeat"),
    (dict(scale=-1), r"scale must be a number in \(0, 2\]"),
])
def test_render_twin_rejects_bad_arguments(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        render_twin(tmp_path, progress=False, **kwargs)
    assert not (tmp_path / "labels.csv").exists()


def _descendants(pid: int) -> set[int]:
    parents: dict[int, int] = {}
    for entry in os.scandir("/proc"):
        if entry.name.isdigit():
            try:
                with open(f"/proc/{entry.name}/stat") as handle:
                    parents[int(entry.name)] = int(handle.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    found, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_render_workers_do_not_outlive_a_killed_run(tmp_path):
    command = [sys.executable, "-m", "wirenet", "synth", str(tmp_path / "twin"), "--scale", "0.25", "--per-cell", "40",
               "--workers", "2", "--no-progress"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list((tmp_path / "twin").rglob("*.jpg")):
        time.sleep(0.05)
    workers = _descendants(process.pid)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert workers, "the run rendered without worker processes"
    deadline = time.monotonic() + 20  # each worker looks for its parent every second
    while any(_running(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in workers if _running(pid)], "render workers outlived the killed run"


def test_frames_without_wire_are_the_frames_rendered_without_one():
    absent = frames_without_wire("RtoL", 2, seed=5)
    assert absent and len(absent) < 0.06 * paper.IMAGES_PER_SESSION[2]
    before = absent[0] - 1
    assert before >= 0 and before not in absent
    assert not render_frame("RtoL", 2, absent[0], scale=0.05, seed=5)[1]["has_wire"]
    assert render_frame("RtoL", 2, before, scale=0.05, seed=5)[1]["has_wire"]
    with pytest.raises(ValueError):
        frames_without_wire("LtoX", 2)


def test_a_script_without_a_main_guard_is_told_what_to_change(tmp_path):
    """The rendering workers import the main script; one that renders at import time without
    ``if __name__ == "__main__":`` breaks them. wirenet synth then says so and exits non-zero,
    rather than ending in the pool's traceback."""
    script = tmp_path / "run.py"
    script.write_text("import sys\nfrom wirenet.cli import main\n"
                      f"sys.argv = ['wirenet', 'synth', {str(tmp_path / 'twin')!r}, '--scale', '0.05', "
                      "'--per-cell', '1', '--workers', '2', '--no-progress']\nmain()\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert 'under `if __name__ == "__main__":`' in done.stderr and "workers=1" in done.stderr
    assert not (tmp_path / "twin" / "labels.csv").exists()
