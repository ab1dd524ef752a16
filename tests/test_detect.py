"""``wirenet.detect.run_detect`` at scale: decode workers, order, bad input, crashes, SIGKILL and resume."""

import csv
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from wirenet.camera import CameraModel
from wirenet.data import DataError
from wirenet.detect import PlumbEngine, run_detect
from wirenet.detection import Detection
from wirenet.plumb import PlumbParams, detect_plumb
from wirenet.synth import render_twin

REPO = Path(__file__).resolve().parents[1]


def _rows(path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def _wire_image(width=400, height=300, x=211, seed=0, channels=None, depth=np.uint8) -> np.ndarray:
    rng = np.random.default_rng(seed)
    image = 100 + rng.normal(0, 1.5, (height, width))
    image[:, x] += 25
    image = np.clip(image, 0, 255)
    if depth == np.uint16:
        image = image * 257
    image = image.astype(depth)
    if channels == 4:
        image = np.dstack([image, image, image, np.full_like(image, 255 if depth == np.uint8 else 65535)])
    return image


CAMERA = CameraModel(fx=400.0, fy=400.0, cx=199.5, cy=149.5, name="flat", width=400, height=300)


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    root = tmp_path_factory.mktemp("twin")
    render_twin(root, scale=0.1, per_cell=2, seed=11, progress=False, workers=1)
    return root


@pytest.fixture(scope="module")
def reference_rows(twin, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "r.csv"
    run_detect([twin], out=out, workers=0, progress=False, log=lambda m: None)
    return _rows(out)


@pytest.mark.parametrize("workers", [1, 2])
def test_workers_give_the_rows_of_a_run_in_this_process_in_the_same_order(twin, reference_rows, tmp_path, workers):
    out = tmp_path / "r.csv"
    run_detect([twin], out=out, workers=workers, batch_size=3, progress=False, log=lambda m: None)
    assert _rows(out) == reference_rows
    assert len(reference_rows) == 32 and all(r["error"] == "" for r in reference_rows)


def test_plumb_engine_equals_the_detector_on_whole_images():
    images = np.stack([_wire_image(seed=s, x=100 + 40 * s) for s in range(3)])
    engine = PlumbEngine()
    import torch

    prepared = [engine.prepare(torch.from_numpy(image)) for image in images]
    assert all(p[2] is None for p in prepared)  # no camera: the engine's call detects
    assert engine(prepared, CAMERA, "RtoR") == detect_plumb(images, CAMERA)
    assert [round(d.x) for d in engine(prepared, CAMERA, "RtoR")] == [100, 140, 180]


class _BatchesOnly(PlumbEngine):
    """The default engine with every frame detected in its call, on the batch (none in the workers)."""

    prepare_takes_camera = False


@pytest.mark.parametrize("track", [True, False])
def test_frames_detected_alone_in_the_workers_give_the_rows_of_batches(twin, tmp_path, track):
    quiet = dict(workers=2, batch_size=4, progress=False, log=lambda m: None)
    run_detect([twin], out=tmp_path / "alone.csv", detector=PlumbEngine(track=track), **quiet)
    run_detect([twin], out=tmp_path / "batches.csv", detector=_BatchesOnly(track=track), **quiet)
    assert _rows(tmp_path / "alone.csv") == _rows(tmp_path / "batches.csv")


@pytest.fixture(scope="module")
def bad_folder(tmp_path_factory):
    """One folder holding every kind of bad input next to good images, run once with two workers."""
    root = tmp_path_factory.mktemp("bad")
    good = _wire_image()
    cv2.imwrite(str(root / "good.png"), good)
    cv2.imwrite(str(root / "good.jpg"), good, [cv2.IMWRITE_JPEG_QUALITY, 95])
    (root / "zero.jpg").write_bytes(b"")
    data = (root / "good.jpg").read_bytes()
    (root / "truncated.jpg").write_bytes(data[: len(data) // 2])
    (root / "text.jpg").write_text("this is not an image\n")
    cv2.imwrite(str(root / "deep16.png"), _wire_image(depth=np.uint16))
    cv2.imwrite(str(root / "rgba.png"), _wire_image(channels=4))
    cv2.imwrite(str(root / "half size.png"), cv2.resize(good, (200, 150), interpolation=cv2.INTER_AREA))
    cv2.imwrite(str(root / "square.png"), good[:, :300])
    (root / "nothing here").mkdir()
    (root / "loop").mkdir()
    (root / "loop" / "back").symlink_to(root, target_is_directory=True)
    cv2.imwrite(str(root / "loop" / "ünïcode bild.png"), good)
    out = root.parent / "bad.csv"
    messages: list[str] = []
    summary = run_detect([root], out=out, camera=CAMERA, workers=2, batch_size=4, progress=False,
                         log=messages.append)
    return {Path(r["path"]).name: r for r in _rows(out)}, summary, messages, root


def test_every_input_file_gets_exactly_one_row(bad_folder):
    rows, summary, _, root = bad_folder
    assert set(rows) == {"good.png", "good.jpg", "zero.jpg", "truncated.jpg", "text.jpg", "deep16.png", "rgba.png",
                         "half size.png", "square.png", "ünïcode bild.png"}
    assert summary.files == 10 and summary.errors == 4


@pytest.mark.parametrize("name, message", [
    ("zero.jpg", "empty file (0 bytes)"),
    ("truncated.jpg", "truncated JPEG"),
    ("text.jpg", "not a decodable image"),
    ("square.png", "not the same camera"),
])
def test_bad_file_gets_an_error_row_naming_it(bad_folder, name, message):
    row = bad_folder[0][name]
    assert message in row["error"] and name in row["error"]
    assert row["found"] == "false" and row["x"] == ""


@pytest.mark.parametrize("name", ["good.png", "good.jpg", "deep16.png", "rgba.png", "ünïcode bild.png"])
def test_usable_images_are_used_whatever_their_depth_channels_or_name(bad_folder, name):
    row = bad_folder[0][name]
    assert row["error"] == "" and row["found"] == "true"
    assert abs(float(row["x"]) - 211) < 0.5


def test_an_image_at_another_resolution_of_the_camera_is_scaled(bad_folder):
    row = bad_folder[0]["half size.png"]
    assert row["error"] == "" and (row["width"], row["height"]) == ("200", "150")
    assert row["found"] == "true" and abs(float(row["x"]) - 105.25) < 0.5  # 211 in the 400-px frame


def test_empty_folders_are_named_and_symlink_loops_end(bad_folder):
    _, summary, messages, root = bad_folder
    assert any("nothing here" in m and "no image files" in m for m in messages)
    assert str(root / "nothing here") in summary.empty_folders


def test_a_folder_without_images_is_a_clear_error(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "notes.txt").write_text("x")
    with pytest.raises(DataError, match="no image files under"):
        run_detect([tmp_path / "a"], out=tmp_path / "r.csv", progress=False, log=lambda m: None)


def test_unreadable_file_gets_an_error_row(tmp_path, monkeypatch):
    cv2.imwrite(str(tmp_path / "a.png"), _wire_image())
    cv2.imwrite(str(tmp_path / "locked.png"), _wire_image())
    (tmp_path / "locked.png").chmod(0)
    if os.geteuid() == 0:  # root reads whatever the mode bits say: fail the read as it would for a user
        real = np.fromfile

        def fromfile(path, *args, **kwargs):
            if Path(path).name == "locked.png":
                raise PermissionError(13, "Permission denied")
            return real(path, *args, **kwargs)
        monkeypatch.setattr(np, "fromfile", fromfile)
    out = tmp_path / "r.csv"
    run_detect([tmp_path], out=out, camera=CAMERA, workers=0, progress=False)  # in-process: the patch applies
    rows = {Path(r["path"]).name: r for r in _rows(out)}
    assert "locked.png: permission denied" in rows["locked.png"]["error"] and rows["a.png"]["error"] == ""


class CrashingEngine:
    """Kills the decode worker on 13-pixel-wide images; otherwise reports the image's width as x."""

    def prepare(self, image):
        if image.shape[1] == 13:
            os._exit(3)
        return image

    def __call__(self, images, camera, view):
        return [Detection(True, float(image.shape[1]), 1.0) for image in images]


def test_a_worker_crash_costs_one_error_row_and_the_run_goes_on(tmp_path):
    for i, width in enumerate([20, 20, 13, 20, 20, 20]):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((10, width), 50, np.uint8))
    out = tmp_path / "r.csv"
    messages: list[str] = []
    run_detect([tmp_path], out=out, workers=2, batch_size=2, progress=False, log=messages.append,
               detector=CrashingEngine(), camera=CameraModel(fx=20.0, fy=20.0, cx=9.5, cy=4.5))  # any size
    rows = _rows(out)
    assert [Path(r["path"]).name for r in rows] == [f"{i}.png" for i in range(6)]
    assert "crashed on this file" in rows[2]["error"] and "2.png" in rows[2]["error"]
    assert all(r["error"] == "" and r["x"] == "20.0000" for i, r in enumerate(rows) if i != 2)


def test_a_script_without_a_main_guard_writes_each_row_once(tmp_path):
    """The decode workers are fresh interpreters that import the main script, so a script that
    starts the run at import time starts it again in each of them. There the run returns at once
    with a hint, and the workers go on to decode: one row per file, not one per process."""
    images = tmp_path / "images"
    images.mkdir()
    for i in range(4):
        cv2.imwrite(str(images / f"{i}.png"), np.full((30, 40), 50 + i, np.uint8))
    out = tmp_path / "r.csv"
    script = tmp_path / "run.py"
    script.write_text("import sys\nfrom wirenet.cli import main\n"
                      f"sys.argv = ['wirenet', 'detect', {str(images)!r}, '--camera', 'C1', '--out', {str(out)!r}, "
                      "'--workers', '2', '--no-progress']\nmain()\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert sorted(Path(r["path"]).name for r in _rows(out)) == [f"{i}.png" for i in range(4)]
    assert done.stderr.count("not run again in a decode worker") == 2, done.stderr
    assert done.stdout.count("files in") == 1, done.stdout


class _LoaderLosingAnImage:
    """Stands in for the DataLoader of ``wirenet.detect``: yields the dataset's items in the
    sampler's order, but raises ``failure`` when it comes to one of ``losing`` (each time that
    index comes up with workers, as often as it is listed): what the loader raises when a worker
    dies with a decoded image still in the queue and the run reads it. (torch's loader calls it
    "exited unexpectedly" where it has seen the worker die by then; where it has not, the error
    of the read itself comes out: EOFError or ConnectionResetError.)"""

    losing: list[int] = []
    failure: type[Exception] = EOFError

    def __init__(self, dataset, *, sampler, num_workers, **_):
        self.dataset, self.sampler, self.num_workers = dataset, sampler, num_workers

    def __iter__(self):
        for index in self.sampler:
            if self.num_workers and index in self.losing:
                self.losing.remove(index)
                raise self.failure("the worker that decoded it is gone")
            yield self.dataset[index]


@pytest.mark.parametrize("failure", [EOFError, ConnectionResetError])
def test_an_image_lost_with_its_worker_is_decoded_again_or_gets_an_error_row(tmp_path, monkeypatch, failure):
    """File 2's image is lost once (decoded again: every row is right), file 4's twice, the
    second time with nothing else in flight (that file gets an error row, the rest go on)."""
    import wirenet.detect

    for i in range(7):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((10, 20), 50, np.uint8))
    monkeypatch.setattr(wirenet.detect, "DataLoader", _LoaderLosingAnImage)
    monkeypatch.setattr(_LoaderLosingAnImage, "losing", [2, 4, 4])
    monkeypatch.setattr(_LoaderLosingAnImage, "failure", failure)
    out = tmp_path / "r.csv"
    messages: list[str] = []
    run_detect([tmp_path], out=out, workers=2, batch_size=2, progress=False, log=messages.append,
               detector=CrashingEngine(), camera=CameraModel(fx=20.0, fy=20.0, cx=9.5, cy=4.5))
    rows = _rows(out)
    assert [Path(r["path"]).name for r in rows] == [f"{i}.png" for i in range(7)]
    assert "crashed on this file" in rows[4]["error"] and "4.png" in rows[4]["error"]
    assert all(r["error"] == "" and r["x"] == "20.0000" for i, r in enumerate(rows) if i != 4)
    assert sum("retrying from there" in m for m in messages) == 2


def test_a_second_run_on_a_finished_output_does_nothing(twin, reference_rows, tmp_path):
    out = tmp_path / "r.csv"
    run_detect([twin], out=out, workers=0, progress=False, log=lambda m: None)
    before = out.read_bytes()
    messages: list[str] = []
    summary = run_detect([twin], out=out, workers=2, progress=False, log=messages.append)
    assert out.read_bytes() == before and summary.files == 0 and summary.skipped == 32
    assert any("nothing to do" in m for m in messages)


def _detect_command(twin, out) -> list[str]:
    return [sys.executable, "-m", "wirenet", "detect", str(twin), "--out", str(out), "--batch-size", "2",
            "--workers", "1", "--no-progress"]


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.scandir("/proc"):
        if entry.name.isdigit():
            try:
                with open(f"/proc/{entry.name}/stat") as handle:
                    if int(handle.read().rsplit(")", 1)[1].split()[1]) == pid:
                        found.append(int(entry.name))
            except (OSError, ValueError, IndexError):
                continue
    return found


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _kill_after(twin, out, rows_before_kill: int) -> None:
    """Start ``wirenet detect``, SIGKILL it once ``out`` holds that many data rows, and check that
    its decode workers do not outlive it."""
    process = subprocess.Popen(_detect_command(twin, out), cwd=REPO, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if out.exists() and out.read_bytes().count(b"\n") - 1 >= rows_before_kill:
            break
        time.sleep(0.01)
    workers = _children(process.pid)
    process.send_signal(signal.SIGKILL)
    process.wait()
    deadline = time.monotonic() + 30  # a worker checks on its parent every 5 s
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in workers if _alive(pid)], "decode workers outlived the killed run"


@pytest.mark.parametrize("rows_before_kill", [5])
def test_sigkill_then_resume_gives_every_input_exactly_one_row(twin, reference_rows, tmp_path, rows_before_kill):
    out = tmp_path / "r.csv"
    _kill_after(twin, out, rows_before_kill)
    written = len(_rows(out))
    assert rows_before_kill <= written < 32  # killed mid-way
    subprocess.run(_detect_command(twin, out), cwd=REPO, check=True, capture_output=True)
    rows = _rows(out)
    assert sorted(r["path"] for r in rows) == sorted(r["path"] for r in reference_rows)  # none lost, none twice
    key = {r["path"]: r for r in reference_rows}
    assert all(r == key[r["path"]] for r in rows)  # and each the row an uninterrupted run writes


@pytest.mark.slow
@pytest.mark.parametrize("rows_before_kill", [0, 1, 9, 17, 25])
def test_sigkill_at_many_moments(twin, reference_rows, tmp_path, rows_before_kill):
    test_sigkill_then_resume_gives_every_input_exactly_one_row(twin, reference_rows, tmp_path, rows_before_kill)


@pytest.mark.parametrize("which, expected", [("missed", {"blank"}), ("all", {"blank", "wire"}), ("*/wire.png", {"wire"})])
def test_overlays_for_missed_all_or_chosen_images(tmp_path, which, expected):
    cv2.imwrite(str(tmp_path / "wire.png"), _wire_image())
    cv2.imwrite(str(tmp_path / "blank.png"), _wire_image() * 0 + 100)
    folder = tmp_path / "overlays"
    summary = run_detect([tmp_path / "wire.png", tmp_path / "blank.png"], out=tmp_path / "r.csv", camera=CAMERA,
                         workers=0, progress=False, overlays=folder, overlay_which=which)
    written = sorted(p.name for p in folder.iterdir()) if folder.exists() else []
    assert summary.overlays == len(expected) == len(written)
    assert {stem for stem in ("blank", "wire") for name in written if f"_{stem}-wirenet-" in name} == expected
    for name in written:
        assert cv2.imread(str(folder / name)) is not None


def test_images_of_two_sizes_under_a_camera_without_size_are_batched_apart(tmp_path):
    for i, (width, height) in enumerate([(400, 300), (400, 300), (300, 200), (400, 300)]):
        cv2.imwrite(str(tmp_path / f"{i}.png"), _wire_image(width, height, x=150))
    out = tmp_path / "r.csv"
    run_detect([tmp_path], out=out, camera=CameraModel(fx=400.0, fy=400.0, cx=199.5, cy=149.5), workers=0,
               batch_size=8, progress=False)
    rows = _rows(out)
    assert [r["error"] for r in rows] == [""] * 4
    assert all(r["found"] == "true" and abs(float(r["x"]) - 150) < 0.5 for r in rows)


def _faint_frame(amplitude: float, seed: int, x: float = 400.3) -> np.ndarray:
    """800 x 600 noise of 3 grey levels with a blurred line of ``amplitude`` grey levels times pixels."""
    rng = np.random.default_rng(seed)
    line = np.exp(-0.5 * ((np.arange(800) - x) / 0.6) ** 2)
    image = 100 + rng.normal(0, 3, (600, 800)) + amplitude * line / line.sum()
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


FLAT_800 = CameraModel(fx=800.0, fy=800.0, cx=399.5, cy=299.5, name="flat", width=800, height=600)


def test_frames_detected_alone_in_prepare_give_the_answers_of_the_call():
    """Given the file's camera, prepare (in a decode worker) detects the frame on its own; the
    engine's call takes those answers only for the same camera and the same order of looks."""
    import torch

    # clear; found by the second look only; no wire (each off the centre, where distortion moves it)
    frames = [_faint_frame(14.0, 100, x=150.3), _faint_frame(7.0, 0, x=150.3), _faint_frame(0.0, 20)]
    images = np.stack(frames)
    distorted = replace(FLAT_800, k1=-0.3, name="distorted")
    want = detect_plumb(images, FLAT_800)
    assert [d.found for d in want] == [True, True, False]
    assert detect_plumb(images, distorted) != want
    paths = [f"seq/{i:05d}.png" for i in range(3)]
    for track in (False, True):
        engine = PlumbEngine(track=track)
        alone = [engine.prepare(torch.from_numpy(frame), FLAT_800) for frame in frames]
        assert all(p[2] is not None and p[2].camera == FLAT_800 for p in alone)
        assert engine(alone, FLAT_800, "RtoR") == want  # without paths: no prior, the whole detector
        assert engine(alone, distorted, "RtoR") == detect_plumb(images, distorted)
        batches = _BatchesOnly(track=track)
        assert engine(alone, FLAT_800, "RtoR", paths) == batches([batches.prepare(torch.from_numpy(frame))
                                                                  for frame in frames], FLAT_800, "RtoR", paths)


def test_sequence_prior_finds_faint_frames_after_a_clear_one_and_resumes_exactly(tmp_path):
    # Frame 0 shows the wire clearly; frames 1-3 only faintly (votes z 5.4-7.7: below z_min = 8 anywhere,
    # above window_z_min = 5 near frame 0's wire); 4-5 have none; 20 is faint but 17 frames on.
    # The prior is measured on the votes alone: the second look (the line sum) finds the faint
    # frames by itself, as the end of this test shows.
    frames = {0: (14.0, 100), 1: (7.0, 0), 2: (7.0, 3), 3: (7.0, 7), 4: (0.0, 20), 5: (0.0, 21), 20: (7.0, 8)}
    folder = tmp_path / "sequence"
    folder.mkdir()
    for number, (amplitude, seed) in frames.items():
        cv2.imwrite(str(folder / f"{number:05d}.png"), _faint_frame(amplitude, seed))
    quiet = dict(camera=FLAT_800, workers=0, batch_size=2, progress=False, log=lambda m: None)
    votes_only = PlumbParams(line_z_min=None)
    run_detect([folder], out=tmp_path / "track.csv", detector=PlumbEngine(params=votes_only), **quiet)
    run_detect([folder], out=tmp_path / "alone.csv", detector=PlumbEngine(track=False, params=votes_only), **quiet)
    tracked, alone = _rows(tmp_path / "track.csv"), _rows(tmp_path / "alone.csv")
    assert [r["found"] for r in tracked] == ["true"] * 4 + ["false"] * 3
    assert [r["found"] for r in alone] == ["true"] + ["false"] * 6
    assert all(abs(float(r["x"]) - 400.3) < 0.5 for r in tracked[:4])
    assert tracked[0] == alone[0]
    # A run stopped after 2 rows takes the prior up from the rows already written.
    with open(tmp_path / "track.csv", encoding="utf-8") as handle:
        head = handle.readlines()[:3]
    (tmp_path / "resumed.csv").write_text("".join(head), encoding="utf-8")
    run_detect([folder], out=tmp_path / "resumed.csv", detector=PlumbEngine(params=votes_only), **quiet)
    assert _rows(tmp_path / "resumed.csv") == tracked
    # The default detector's second look finds every faint frame, frame 20 included, without the prior.
    run_detect([folder], out=tmp_path / "default.csv", track=False, **quiet)
    assert [r["found"] for r in _rows(tmp_path / "default.csv")] == ["true"] * 4 + ["false"] * 2 + ["true"]


def test_with_the_prior_a_missed_frame_is_looked_at_near_the_last_wire_before_the_second_look(tmp_path):
    """Frame 1 holds a faint line where frame 0's wire was (the windowed votes find it) and a
    stronger faint line elsewhere (the second look, summing the whole frame, prefers that one)."""
    rng = np.random.default_rng(0)
    columns = np.arange(800)
    image = 100 + rng.normal(0, 3, (600, 800))
    for amplitude, x in ((6.0, 400.3), (7.0, 600.2)):
        line = np.exp(-0.5 * ((columns - x) / 0.6) ** 2)
        image += amplitude * line / line.sum()
    folder = tmp_path / "sequence"
    folder.mkdir()
    cv2.imwrite(str(folder / "00000.png"), _faint_frame(14.0, 100))
    cv2.imwrite(str(folder / "00001.png"), np.clip(np.rint(image), 0, 255).astype(np.uint8))
    quiet = dict(camera=FLAT_800, workers=0, batch_size=2, progress=False, log=lambda m: None)
    run_detect([folder], out=tmp_path / "track.csv", **quiet)
    run_detect([folder], out=tmp_path / "alone.csv", track=False, **quiet)
    tracked, alone = _rows(tmp_path / "track.csv"), _rows(tmp_path / "alone.csv")
    assert abs(float(tracked[1]["x"]) - 400.3) < 1 and abs(float(alone[1]["x"]) - 600.2) < 1
