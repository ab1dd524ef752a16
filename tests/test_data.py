import os

import cv2
import numpy as np
import pytest

from wirenet.data import DataError, ImageError, infer_session, infer_view, iter_image_files, read_gray


@pytest.fixture
def image():
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (30, 40), dtype=np.uint8)


def _write(path, array, ext=None):
    ok, buf = cv2.imencode(ext or path.suffix, array)
    assert ok
    path.parent.mkdir(parents=True, exist_ok=True)
    buf.tofile(path)
    return path


def test_discovery_is_recursive_sorted_and_filters_extensions(tmp_path, image):
    for name in ["b/2.PNG", "b/1.jpg", "a/x.tif", "a/deep/y.bmp", "a/notes.txt", "c.jpeg"]:
        if name.endswith(".txt"):
            (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / name).write_text("hi")
        else:
            _write(tmp_path / name, image)
    found = [p.relative_to(tmp_path).as_posix() for p in iter_image_files([tmp_path])]
    # a folder's own files first, then its subfolders depth first, each level in name order
    assert found == ["c.jpeg", "a/x.tif", "a/deep/y.bmp", "b/1.jpg", "b/2.PNG"]
    # the same file named twice (directly and through its folder) comes once
    again = list(iter_image_files([tmp_path / "c.jpeg", tmp_path]))
    assert len(again) == 5


def test_discovery_order_is_stable(tmp_path, image):
    for name in ["z/1.png", "a/2.png", "m/3.png"]:
        _write(tmp_path / name, image)
    assert list(iter_image_files([tmp_path])) == list(iter_image_files([tmp_path]))
    assert [p.parent.name for p in iter_image_files([tmp_path])] == ["a", "m", "z"]


def test_symlink_loop_ends(tmp_path, image):
    _write(tmp_path / "d/img.png", image)
    os.symlink(tmp_path / "d", tmp_path / "d/loop")
    assert [p.name for p in iter_image_files([tmp_path])] == ["img.png"]


def test_missing_path_and_empty_folder(tmp_path):
    with pytest.raises(DataError, match="no such file or folder"):
        list(iter_image_files([tmp_path / "nope"]))
    (tmp_path / "empty").mkdir()
    empty = []
    assert list(iter_image_files([tmp_path / "empty"], on_empty_folder=empty.append)) == []
    assert empty == [tmp_path / "empty"]


@pytest.mark.parametrize("ext", [".png", ".bmp", ".tif", ".jpg"])
def test_read_gray_formats(tmp_path, image, ext):
    out = read_gray(_write(tmp_path / f"im{ext}", image))
    assert out.dtype == np.uint8 and out.shape == image.shape
    if ext != ".jpg":
        np.testing.assert_array_equal(out, image)


def test_read_gray_colour_16bit_rgba(tmp_path, image):
    colour = np.dstack([image, 255 - image, image // 2])
    np.testing.assert_array_equal(read_gray(_write(tmp_path / "c.png", colour)), cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY))
    rgba = np.dstack([colour, np.full_like(image, 7)])
    np.testing.assert_array_equal(read_gray(_write(tmp_path / "a.png", rgba)), cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY))
    wide = image.astype(np.uint16) * 257
    np.testing.assert_array_equal(read_gray(_write(tmp_path / "w.png", wide)), image)
    wide[0, 0] = 128  # rounds to 0; 129 would round to 1
    assert read_gray(_write(tmp_path / "w2.png", wide))[0, 0] == 0


def test_read_gray_bad_files(tmp_path, image):
    (tmp_path / "zero.jpg").write_bytes(b"")
    with pytest.raises(ImageError, match=r"zero\.jpg: empty file"):
        read_gray(tmp_path / "zero.jpg")
    (tmp_path / "text.jpg").write_text("this is not an image")
    with pytest.raises(ImageError, match=r"text\.jpg: not a decodable image"):
        read_gray(tmp_path / "text.jpg")
    full = _write(tmp_path / "full.jpg", image).read_bytes()
    (tmp_path / "cut.jpg").write_bytes(full[: len(full) // 2])
    with pytest.raises(ImageError, match=r"cut\.jpg: truncated JPEG"):
        read_gray(tmp_path / "cut.jpg")
    png = _write(tmp_path / "full.png", image).read_bytes()
    (tmp_path / "cut.png").write_bytes(png[: len(png) // 2])
    with pytest.raises(ImageError, match=r"cut\.png"):
        read_gray(tmp_path / "cut.png")


def test_read_gray_unicode_and_spaces(tmp_path, image):
    path = _write(tmp_path / "séance 3" / "bild ä.png", image)
    np.testing.assert_array_equal(read_gray(path), image)


def test_read_gray_permission_denied(tmp_path, image, monkeypatch):
    path = _write(tmp_path / "locked.png", image)
    path.chmod(0)
    if os.geteuid() == 0:  # root reads whatever the mode bits say: make the read fail as it would for a user
        def denied(*args, **kwargs):
            raise PermissionError(13, "Permission denied")
        monkeypatch.setattr(np, "fromfile", denied)
    with pytest.raises(ImageError, match=r"locked\.png: permission denied"):
        read_gray(path)


def test_infer_view_and_session():
    assert infer_view("root/session3/LtoR/00001.jpg") == "LtoR"
    assert infer_view("root/session3/rtor/sub/00001.jpg") == "RtoR"
    assert infer_view("root/other/00001.jpg") is None
    assert infer_session("root/session3/LtoR/00001.jpg") == 3
    assert infer_session("root/Session_12/x.jpg") == 12
    assert infer_session("x.jpg") is None
