import json

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wirenet import paper
from wirenet.camera import REQUIRED_KEYS, CameraError, CameraModel
from budget import examples


@pytest.mark.parametrize("name", sorted(paper.CAMERAS_TABLE_II))
def test_presets_are_table_ii_at_4000x3000(name):
    cam = CameraModel.preset(name)
    assert cam.size == (4000, 3000)
    for key, value in paper.CAMERAS_TABLE_II[name].items():
        assert getattr(cam, key) == value
    np.testing.assert_array_equal(cam.dist_coeffs[[0, 1, 4]], [cam.k1, cam.k2, cam.k3])


@pytest.mark.parametrize("name", sorted(paper.CAMERAS_TABLE_II))
def test_json_round_trip(tmp_path, name):
    cam = CameraModel.preset(name)
    path = tmp_path / f"{name}.json"
    cam.save(path)
    assert set(REQUIRED_KEYS) <= set(json.loads(path.read_text()))
    assert CameraModel.load(path) == cam


def test_json_minimal_file_and_optional_keys(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({k: 0.0 for k in REQUIRED_KEYS} | {"fx": 100, "fy": 100, "k4": 0.1}))
    cam = CameraModel.load(path)
    assert cam.size is None and cam.k4 == 0.1 and cam.name == "mine"
    assert cam.for_image(123, 45) is cam  # no size: used as it is


def test_json_missing_key_is_named(tmp_path):
    path = tmp_path / "bad.json"
    data = CameraModel.preset("C1").to_dict()
    del data["p2"]
    path.write_text(json.dumps(data))
    with pytest.raises(CameraError, match=r"bad\.json.*missing required key\(s\) p2"):
        CameraModel.load(path)


@pytest.mark.parametrize("text, match", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "expected a JSON object"),
    (json.dumps({k: 1.0 for k in REQUIRED_KEYS} | {"fx": "big"}), "fx must be a number"),
    (json.dumps({k: 1.0 for k in REQUIRED_KEYS} | {"fx": -3.0}), "must be positive"),
    (json.dumps({k: 1.0 for k in REQUIRED_KEYS} | {"width": 10}), "both width and height"),
])
def test_json_bad_content(tmp_path, text, match):
    path = tmp_path / "cam.json"
    path.write_text(text)
    with pytest.raises(CameraError, match=match):
        CameraModel.load(path)


def test_resolve_preset_file_and_nonsense(tmp_path):
    assert CameraModel.resolve("c3").name == "C3"
    path = tmp_path / "x.json"
    CameraModel.preset("C4").save(path)
    assert CameraModel.resolve(str(path)).fx == paper.CAMERAS_TABLE_II["C4"]["fx"]
    with pytest.raises(CameraError, match="neither a preset .*'none' nor an existing JSON file"):
        CameraModel.resolve("C9")


@pytest.mark.parametrize("spec", ["none", "None", "NONE"])
def test_none_takes_images_as_they_are(spec):
    """``--camera none``: no distortion and no size, so any image is taken as it is and its
    pixels stay where they are."""
    camera = CameraModel.resolve(spec)
    assert camera == CameraModel.without_distortion() and camera.name == "none"
    assert not camera.dist_coeffs.any() and camera.size is None
    assert camera.for_image(1920, 1080) is camera and camera.for_image(75, 100) is camera
    u, v = np.meshgrid(np.linspace(-50.0, 4050.0, 7), np.linspace(0.0, 1079.0, 5))
    for out, expected in zip(camera.undistort_pixels(u, v), (u, v)):
        np.testing.assert_allclose(out, expected, rtol=0, atol=1e-9)
    for out, expected in zip(camera.distort_pixels(u, v), (u, v)):
        np.testing.assert_allclose(out, expected, rtol=0, atol=1e-9)


def test_scaling_matches_resized_projection():
    """A point projected at full size lands, after cv2.resize's pixel-centre mapping, where the scaled camera puts it."""
    cam = CameraModel.preset("C1")
    small = cam.for_image(1000, 750)
    assert small.size == (1000, 750)
    obj = np.array([[0.3, -0.2, 1.0], [-0.1, 0.25, 1.0]])
    full_px, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), cam.K, cam.dist_coeffs)
    small_px, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), small.K, small.dist_coeffs)
    np.testing.assert_allclose((full_px.reshape(-1, 2) + 0.5) * 0.25 - 0.5, small_px.reshape(-1, 2), atol=1e-9)
    assert cam.for_image(4000, 3000) is cam


@pytest.mark.parametrize("size", [(3000, 4000), (1000, 1000), (1920, 1080)])
def test_size_of_another_aspect_is_refused(size):
    with pytest.raises(CameraError, match=r"not the same camera at another resolution"):
        CameraModel.preset("C2").for_image(*size)


@pytest.mark.parametrize("name", sorted(paper.CAMERAS_TABLE_II))
def test_distort_pixels_matches_opencv(name):
    cam = CameraModel.preset(name)
    u, v = np.meshgrid(np.linspace(0, 3999, 9), np.linspace(0, 2999, 7))
    x = (u.ravel() - cam.cx) / cam.fx
    y = (v.ravel() - cam.cy) / cam.fy
    obj = np.stack([x, y, np.ones_like(x)], axis=1)
    expected, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), cam.K, cam.dist_coeffs)
    ud, vd = cam.distort_pixels(u.ravel(), v.ravel())
    np.testing.assert_allclose(np.stack([ud, vd], 1), expected.reshape(-1, 2), atol=1e-8)


@settings(max_examples=examples(25), deadline=None)
@given(st.sampled_from(sorted(paper.CAMERAS_TABLE_II)), st.floats(0, 3999), st.floats(0, 2999))
def test_undistort_pixels_inverts_distort_pixels(name, u, v):
    cam = CameraModel.preset(name)
    ud, vd = cam.distort_pixels(np.array([u]), np.array([v]))
    uu, vv = cam.undistort_pixels(ud, vd)
    assert abs(uu[0] - u) < 1e-7 and abs(vv[0] - v) < 1e-7
