"""wirenet.learn: the trainable pipeline, its loss, projection, checkpoints, params files, ``detect --params``."""

import csv
import json
import math

import cv2
import numpy as np
import pytest
import torch

from wirenet import learn
from wirenet.camera import CameraModel
from wirenet.cli import main

W, H = 64, 48


@pytest.fixture(autouse=True)
def _eager(monkeypatch):
    monkeypatch.setenv("WIRENET_COMPILE", "0")


def _frame(x: int | None, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    image = rng.normal(100, 4, (H, W)).clip(0, 255)
    if x is not None:
        image[:, x] += 140  # a bright vertical line, one pixel wide (edges above Canny's 100 after the blur)
    return image.astype(np.uint8)


def _labelled(folder, xs, *, view="RtoR", tilt=False):
    """A labelled folder: VIEW/NNN.png and labels.csv (blank x: no wire; ``tilt``: a tilt column of 0)."""
    (folder / view).mkdir(parents=True, exist_ok=True)
    rows = []
    for k, x in enumerate(xs):
        name = f"{view}/{k:03d}.png"
        cv2.imwrite(str(folder / name), _frame(x, k))
        rows.append({"file": name, "x": "" if x is None else f"{x:.1f}", **({"tilt": "0"} if tilt else {})})
    with open(folder / "labels.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["file", "x"] + (["tilt"] if tilt else []))
        writer.writeheader()
        writer.writerows(rows)
    return folder


def _camera():
    return CameraModel(fx=80.0, fy=80.0, cx=(W - 1) / 2, cy=(H - 1) / 2, width=W, height=H)


def _batch(xs):
    images = torch.from_numpy(np.stack([_frame(x, k) for k, x in enumerate(xs)]))[:, None]
    return images, torch.tensor([math.nan if x is None else float(x) for x in xs], dtype=torch.float64)


def _loss(pipe, images, truth):
    out, acc, grid, frame = learn.forward_parts(pipe, images)
    return learn.detection_loss(out, acc, grid, frame, truth, pipe.head.min_votes_at(frame.width))[0]


@pytest.mark.parametrize("preset", ["gch", "gsch", "fch"])
def test_one_step_lowers_the_loss_on_a_fixed_batch(preset):
    pipe = learn.build_learnable(preset, "RtoR", _camera())
    learn._freeze_fixed(pipe)
    images, truth = _batch([20, 41, None, 30])
    optimizer = learn._optimizer(pipe, 0.2)
    before = _loss(pipe, images, truth)
    optimizer.zero_grad()
    before.backward()
    optimizer.step()
    learn.project_(pipe)
    with torch.no_grad():
        after = _loss(pipe, images, truth)
    assert float(after) < float(before.detach())


@pytest.mark.parametrize("preset", ["gch", "gsch", "gech", "fch"])
def test_values_stay_in_their_ranges_after_any_step(preset):
    pipe = learn.build_learnable(preset, "RtoR", _camera())
    learn._freeze_fixed(pipe)
    images, truth = _batch([20, None])
    optimizer = learn._optimizer(pipe, 500.0)  # absurd steps: only the projection keeps the values valid
    for _ in range(3):
        optimizer.zero_grad()
        _loss(pipe, images, truth).backward()
        optimizer.step()
        learn.project_(pipe)
        values = learn.get_values(pipe)
        for key, (lo, hi) in learn.RANGES.items():
            if key in values:
                assert lo <= values[key] <= hi, key
        assert values["canny_low"] <= values["canny_high"]
        if "blur_ksize" in values:
            assert values["blur_ksize"] % 2 == 1
        if "fourier_radius" in values:
            assert values["fourier_radius"] > 0


def test_projection_repairs_swapped_thresholds_and_out_of_range_values():
    pipe = learn.build_learnable("fch", "RtoR", _camera())
    learn.set_values_(pipe, {"canny_low": 80.0, "canny_high": 20.0, "fourier_radius": -3.0, "band_deg": 40.0,
                             "temperature": 1e-9})
    values = learn.get_values(learn.project_(pipe))
    assert values["canny_low"] == values["canny_high"] == 50.0
    assert values["fourier_radius"] == 1.0 and values["band_deg"] == learn.MAX_BAND_DEG
    assert values["temperature"] == pytest.approx(0.01)


def test_band_mask_is_exact_forward_and_has_a_gradient():
    votes = learn.BandVotes(band_deg=2.0)
    edges = torch.zeros(1, 1, 30, 40)
    edges[0, 0, :, 10] = 255
    acc, _ = votes(edges, learn.Frame(30, 40))
    kept = votes.deviation_deg <= 2.0 + 1e-9
    assert bool((acc[0, ~kept] == 0).all()) and bool((acc[0, kept].sum(1) > 0).all())
    acc.sum().backward()
    assert votes.band_deg.grad is not None and float(votes.band_deg.grad) != 0


def test_resume_continues_where_it_stopped(tmp_path):
    train_dir = _labelled(tmp_path / "train", [20, 33, None, 41])
    val_dir = _labelled(tmp_path / "val", [25, None])
    options = {"preset": "gch", "epochs": 3, "patience": 5, "batch_size": 2, "progress": False, "log": lambda m: None,
               "plot": None}
    whole = learn.train(train_dir, val_dir, out=tmp_path / "whole.json", **options)
    assert learn.train(train_dir, val_dir, out=tmp_path / "part.json", stop_after_epochs=1, **options) == {}
    assert (tmp_path / "part.json.ckpt.pt").exists() and not (tmp_path / "part.json").exists()
    resumed = learn.train(train_dir, val_dir, out=tmp_path / "part.json", **options)
    assert resumed["views"] == whole["views"]
    strip = [{k: h[k] for k in ("epoch", "train_loss", "val_rate", "val_loss")}
             for h in resumed["training"]["RtoR"]["history"]]
    assert strip == whole["training"]["RtoR"]["history"]
    assert len(strip) == 4  # epoch 0 (hand-set) and three epochs
    assert resumed["training"]["RtoR"]["evaluations"] == whole["training"]["RtoR"]["evaluations"] == 12


def test_early_stopping_waits_while_the_validation_loss_falls(tmp_path, monkeypatch):
    # A net that starts by reporting nothing scores the frames without a wire as right; its first
    # trained epochs score lower while their loss falls. Scripted validations (rate %, loss) per epoch:
    script = iter([(50.0, 30.0), (33.0, 20.0), (33.0, 10.0), (17.0, 5.0), (67.0, 4.0), (50.0, 4.5), (50.0, 6.0),
                   (100.0, 0.1)])
    monkeypatch.setattr(learn, "evaluate", lambda *a, **k: dict(zip(("rate", "loss"), next(script))))
    train_dir = _labelled(tmp_path / "train", [20, None])
    logged = []
    result = learn.train(train_dir, train_dir, out=tmp_path / "p.json", epochs=7, patience=2, batch_size=2,
                         progress=False, log=logged.append, plot=None)
    info = result["training"]["RtoR"]
    # the rate alone would have stopped after epoch 2; the falling loss keeps it going until
    # epochs 5 and 6 improve neither, and the parameters kept are those of the best rate
    assert [h["epoch"] for h in info["history"]] == [0, 1, 2, 3, 4, 5, 6]
    assert info["best_epoch"] == 4 and info["val_rate"] == 67.0
    assert any("stopped after epoch 6" in m for m in logged)
    assert not any("no epoch beat epoch 0" in m for m in logged)


def test_a_run_that_never_beats_epoch_0_says_what_it_kept(tmp_path, monkeypatch):
    script = iter([(50.0, 30.0), (33.0, 40.0), (17.0, 50.0)])
    monkeypatch.setattr(learn, "evaluate", lambda *a, **k: dict(zip(("rate", "loss"), next(script))))
    train_dir = _labelled(tmp_path / "train", [20, None])
    logged = []
    result = learn.train(train_dir, train_dir, out=tmp_path / "p.json", epochs=2, batch_size=2, progress=False,
                         log=logged.append, plot=None)
    assert result["training"]["RtoR"]["best_epoch"] == 0
    assert any("no epoch beat epoch 0" in m and "the hand-set values are kept" in m for m in logged)


def test_an_epoch_improves_by_its_rate_first_or_by_a_lower_loss():
    vs = {"best": {"val_rate": 50.0, "val_loss": 3.0}, "lowest_val_loss": 2.0, "history": []}
    assert learn._epoch_improves({"rate": 67.0, "loss": 9.0}, vs) == (True, False)
    assert learn._epoch_improves({"rate": 50.0, "loss": 2.5}, vs) == (True, False)  # same rate, lower loss than the pick's
    assert learn._epoch_improves({"rate": 33.0, "loss": 1.0}, vs) == (False, True)
    assert learn._epoch_improves({"rate": 50.0, "loss": 3.0}, vs) == (False, False)
    # a checkpoint without the lowest loss: taken from the history before this epoch
    old = {"best": vs["best"], "history": [{"val_loss": 3.0}, {"val_loss": 1.5}, {"val_loss": 9.9}]}
    assert learn._epoch_improves({"rate": 0.0, "loss": 1.6}, old) == (False, False)
    assert learn._epoch_improves({"rate": 0.0, "loss": 1.4}, old) == (False, True)


def test_out_in_a_folder_not_made_yet(tmp_path):
    train_dir = _labelled(tmp_path / "train", [20, None])
    out = tmp_path / "runs" / "new" / "p.json"
    learn.train(train_dir, train_dir, out=out, epochs=1, progress=False, log=lambda m: None, plot=None)
    assert out.is_file() and out.with_name("p.json.ckpt.pt").is_file()


def test_a_checkpoint_of_another_configuration_is_refused(tmp_path):
    train_dir = _labelled(tmp_path / "train", [20, None])
    options = {"epochs": 2, "progress": False, "log": lambda m: None, "plot": None}
    learn.train(train_dir, train_dir, out=tmp_path / "p.json", preset="gch", stop_after_epochs=1, **options)
    with pytest.raises(ValueError, match="another configuration"):
        learn.train(train_dir, train_dir, out=tmp_path / "p.json", preset="fch", **options)


def test_random_search_has_the_same_budget_and_starts_from_the_hand_set_values(tmp_path):
    train_dir = _labelled(tmp_path / "train", [20, 33, None])
    result = learn.train(train_dir, train_dir, out=tmp_path / "r.json", search="random", epochs=2, progress=False,
                         log=lambda m: None, plot=None)
    info = result["training"]["RtoR"]
    assert info["evaluations"] == 2 * 3 and len(info["history"]) == 3
    assert result["name"] == "gch-random"


def test_params_json_round_trip(tmp_path):
    pipe = learn.build_learnable("gsch", "LtoL", _camera())
    learn.set_values_(pipe, {"canny_low": 12.5, "canny_high": 77.0, "sharpen_amount": 0.7, "blur_sigma": 0.9})
    params = {"format": learn.PARAMS_FORMAT, "name": "mine", "preset": "gsch", "frontend": "paper",
              "views": {"LtoL": learn.get_values(pipe)}}
    learn.save_params(tmp_path / "p.json", params)
    assert json.loads((tmp_path / "p.json").read_text()) == params  # plain, readable JSON
    loaded = learn.load_params(tmp_path / "p.json")
    assert loaded == params
    again = learn.build_learnable("gsch", "LtoL", _camera(), values=loaded["views"]["LtoL"])
    assert learn.get_values(again) == pytest.approx(learn.get_values(pipe))


def _params_file(path, **values):
    entry = {"blur_ksize": 5, "blur_sigma": 1.1, "canny_low": 1.0, "canny_high": 100.0, "band_deg": 5.0,
             "min_votes": 100.0, "temperature": 0.1}
    entry.update(values)
    learn.save_params(path, {"format": learn.PARAMS_FORMAT, "name": "gch-test", "preset": "gch", "frontend": "paper",
                             "views": {"RtoR": entry}})
    return path


def _camera_file(folder):
    """:func:`_camera` as a camera file."""
    path = folder / "camera.json"
    path.write_text(json.dumps({"fx": 80.0, "fy": 80.0, "cx": (W - 1) / 2, "cy": (H - 1) / 2,
                                "k1": 0, "k2": 0, "p1": 0, "p2": 0, "k3": 0, "width": W, "height": H}))
    return path


def test_detect_params_uses_them(tmp_path, capsys):
    images = _labelled(tmp_path / "images", [20, 33])
    camera = _camera_file(tmp_path)
    rows = {}
    for name, min_votes in (("easy", 100.0), ("strict", 1e5)):
        params = _params_file(tmp_path / f"{name}.json", min_votes=min_votes)
        out = tmp_path / f"{name}.csv"
        assert main(["detect", str(images), "--params", str(params), "--camera", str(camera), "--out", str(out),
                     "--no-progress"]) == 0
        with open(out, newline="") as handle:
            rows[name] = list(csv.DictReader(handle))
    assert [r["preset"] for r in rows["easy"]] == ["gch-test", "gch-test"]
    assert [r["found"] for r in rows["easy"]] == ["true", "true"]
    assert [abs(float(r["x"]) - x) < 1.0 for r, x in zip(rows["easy"], (20, 33))] == [True, True]
    assert [r["found"] for r in rows["strict"]] == ["false", "false"]  # the file's threshold was used


@pytest.mark.parametrize("change, key", [
    ({"canny_high": -5.0}, "views.RtoR.canny_high"),
    ({"canny_low": 90.0, "canny_high": 80.0}, "views.RtoR.canny_low"),
    ({"blur_ksize": 4}, "views.RtoR.blur_ksize"),
    ({"cany_low": 3.0}, "views.RtoR.cany_low"),
])
def test_a_bad_params_file_names_the_file_and_the_key(tmp_path, capsys, change, key):
    good = _params_file(tmp_path / "good.json")
    params = json.loads(good.read_text())
    params["views"]["RtoR"].update(change)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(params))
    with pytest.raises(ValueError, match=f"bad.json: {key}"):
        learn.load_params(bad)
    with pytest.raises(SystemExit) as exit_info:
        main(["detect", str(tmp_path), "--params", str(bad), "--out", str(tmp_path / "r.csv")])
    assert exit_info.value.code == 2
    assert str(bad) in capsys.readouterr().err


def test_a_params_file_that_is_not_json_or_misses_keys(tmp_path):
    path = tmp_path / "p.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="p.json: not JSON"):
        learn.load_params(path)
    path.write_text(json.dumps({"format": learn.PARAMS_FORMAT, "preset": "gch"}))
    with pytest.raises(ValueError, match="p.json: views"):
        learn.load_params(path)
    with pytest.raises(ValueError, match="missing.json: cannot read"):
        learn.load_params(tmp_path / "missing.json")


def test_load_labelled_names_a_missing_image(tmp_path):
    folder = _labelled(tmp_path / "d", [20])
    with open(folder / "labels.csv", "a") as handle:
        handle.write("RtoR/999.png,12\n")
    with pytest.raises(ValueError, match="999.png: no such image file"):
        learn.load_labelled(folder)


def _crack_and_faint_wire(contrast: float):
    rng = np.random.default_rng(3)
    image = rng.normal(100, 2, (H, W))
    image[:, 12] += 140
    image[:, 40] += contrast
    return torch.from_numpy(image.clip(0, 255).astype(np.uint8))[None, None], torch.tensor([40.0], dtype=torch.float64)


def _high_threshold_gradient(images, truth, canny_width: float | None = None) -> float:
    pipe = learn.build_learnable("gch", "RtoR", _camera())
    learn._freeze_fixed(pipe)
    if canny_width is not None:
        pipe.front_end.canny.relative_temperature = canny_width
    with torch.no_grad():
        out, _, _, _ = learn.forward_parts(pipe, images)
    assert abs(float(out.x[0]) - 12) < 2  # the crack wins with the hand-set values
    _loss(pipe, images, truth).backward()
    return float(pipe.front_end.canny.high.grad)


def test_a_wire_below_the_high_threshold_pulls_it_down_although_a_crack_wins():
    # a crack (strong line) beats a faint wire that hysteresis drops: the loss's way out must be
    # "reveal the wire" (a lower high threshold), not "fewer edges everywhere" (a higher one)
    assert _high_threshold_gradient(*_crack_and_faint_wire(45)) > 0


def test_the_training_width_feels_a_wire_far_below_the_threshold():
    # contrast 20: the wire's gradient magnitude is about a quarter of the high threshold (100);
    # the op's own width (5 % of it) no longer feels it, the training width (50 %) does
    images, truth = _crack_and_faint_wire(20)
    narrow = _high_threshold_gradient(images, truth)
    wide = _high_threshold_gradient(images, truth, learn.DEFAULT_CANNY_WIDTH)
    assert wide > 0.1 and abs(narrow) < 1e-4  # measured: 0.30 against 2.7e-5
    with pytest.raises(ValueError, match="--canny-width"):
        learn.train(".", ".", out="x.json", canny_width=0.0)


def test_exposure_scales_rounds_and_clips():
    images = torch.tensor([[[[0, 3, 100, 200]]], [[[0, 3, 100, 200]]]], dtype=torch.uint8)
    out = learn.exposure(images, torch.tensor([0.5, 2.0]))
    assert out.dtype == torch.uint8
    assert out[0].flatten().tolist() == [0, 2, 50, 100] and out[1].flatten().tolist() == [0, 6, 200, 255]


@pytest.mark.parametrize("search", ["gradient", "random"])
def test_exposure_augmentation_validates_on_a_copy_at_another_exposure(tmp_path, search):
    train_dir = _labelled(tmp_path / "train", [20, 33, None])
    result = learn.train(train_dir, train_dir, out=tmp_path / "a.json", search=search, epochs=1, progress=False,
                         augment="exposure", log=lambda m: None, plot=None)
    info = result["training"]["RtoR"]
    assert info["augment"] == "exposure" and info["val_images"] == 6
    with pytest.raises(ValueError, match="--augment 'blur'"):
        learn.train(train_dir, train_dir, out=tmp_path / "b.json", augment="blur", progress=False)
    # another augmentation is another configuration: its checkpoint is not resumed
    with pytest.raises(ValueError, match="another configuration"):
        learn.train(train_dir, train_dir, out=tmp_path / "a.json", search=search, epochs=2, progress=False,
                    log=lambda m: None, plot=None)


def test_a_label_outside_the_crop_keeps_the_gradients_finite():
    # no accumulator cell lies within 3 px of x = 5000: the true line's soft maximum is over nothing
    pipe = learn.build_learnable("gch", "RtoR", _camera())
    learn._freeze_fixed(pipe)
    images, _ = _batch([20, 41])
    loss = _loss(pipe, images, torch.tensor([20.0, 5000.0], dtype=torch.float64))
    loss.backward()
    assert math.isfinite(float(loss.detach()))
    grads = [p.grad for p in pipe.parameters() if p.grad is not None]
    assert grads and all(bool(torch.isfinite(g).all()) for g in grads)


def test_the_cnn_learns_from_its_dense_term_and_the_head_from_the_detection_loss(tmp_path):
    train_dir = _labelled(tmp_path / "train", [20, 33, None, 41], tilt=True)
    assert [s.tilt for s in learn.load_labelled(train_dir)] == [0.0] * 4
    options = {"frontend": "cnn", "epochs": 1, "batch_size": 2, "cnn_channels": 2, "progress": False,
               "log": lambda m: None, "plot": None}
    start = learn.build_learnable("gch", "RtoR", _camera(), frontend="cnn", cnn_channels=2, seed=0)
    start_weights = {k: v.clone() for k, v in start.front_end.net.state_dict().items()}

    def trained(name, **extra):
        result = learn.train(train_dir, train_dir, out=tmp_path / f"{name}.json", camera=_camera(), **options, **extra)
        # the last epoch's weights (the checkpoint's), not the best epoch's (which may be the start)
        model = torch.load(tmp_path / f"{name}.json.ckpt.pt", weights_only=True)["views"]["RtoR"]["model"]
        moved = any(not torch.equal(model[f"front_end.net.{k}"], start_weights[k]) for k in start_weights)
        assert not torch.equal(model["head.log_min_votes"], start.head.log_min_votes.detach())
        return result, moved

    # no dense term and no gradient through the accumulator: the network is left as it was, the head learns
    frozen, moved = trained("frozen", ridge_weight=0.0, end_to_end=0.0)
    assert not moved
    history = frozen["training"]["RtoR"]["history"]
    assert frozen["training"]["RtoR"]["ridge_weight"] == 0.0 and len(history) == 2
    taught, moved = trained("taught")  # the defaults: the dense term, weight 1
    assert moved
    _, moved = trained("end-to-end", ridge_weight=0.0, end_to_end=1.0)
    assert moved
    for name, value in (("ridge_weight", -1.0), ("end_to_end", math.nan)):
        with pytest.raises(ValueError, match=f"--{name.replace('_', '-')} must be"):
            learn.train(train_dir, train_dir, out=tmp_path / "bad.json", **options, **{name: value})


def test_learn_command_passes_the_cnn_options_and_names_a_bad_one(tmp_path, capsys):
    train_dir = _labelled(tmp_path / "train", [20, None], tilt=True)
    out = tmp_path / "cnn.json"
    code = main(["learn", "--train", str(train_dir), "--val", str(train_dir), "--frontend", "cnn", "--epochs", "1",
                 "--out", str(out), "--ridge-weight", "2", "--end-to-end", "0.5", "--no-progress"])
    assert code == 0
    info = json.loads(out.read_text())["training"]["RtoR"]
    assert (info["ridge_weight"], info["end_to_end"]) == (2.0, 0.5)
    for flag in ("--ridge-weight", "--end-to-end"):
        with pytest.raises(SystemExit) as exit_info:
            main(["learn", "--train", str(train_dir), "--val", str(train_dir), "--frontend", "cnn",
                  "--out", str(tmp_path / "bad.json"), flag, "-1"])
        assert exit_info.value.code == 2
        assert f"argument {flag}: must be a finite number >= 0, got -1" in capsys.readouterr().err


# ----------------------------------------------------------------------------- thresholds in mean gradients


def _reference_median_mean_gradient(folder) -> float:
    """The median over the folder's images of the mean ``|dx| + |dy|`` (cv2.Sobel) of what GCH's
    Canny sees, ``cv2.GaussianBlur(undistorted, (5, 5), 1.1)`` (the learnable blur starts from
    OpenCV's sigma for the size, see ``PaperFrontEnd``): the unit ``train`` converts the paper's
    thresholds with."""
    camera = _camera()
    scales = []
    for sample in learn.load_labelled(folder):
        image = cv2.imread(str(sample.path), cv2.IMREAD_GRAYSCALE)
        seen = cv2.GaussianBlur(cv2.undistort(image, camera.K, camera.dist_coeffs), (5, 5), 1.1)
        dx = cv2.Sobel(seen, cv2.CV_64F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
        dy = cv2.Sobel(seen, cv2.CV_64F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
        scales.append(float((np.abs(dx) + np.abs(dy)).mean()))
    return float(torch.tensor(scales, dtype=torch.float64).median())  # the lower middle, as torch's


@pytest.mark.parametrize("search", ["gradient", "random"])
def test_thresholds_in_mean_gradients_start_from_the_papers_and_reach_detect(tmp_path, search):
    train_dir = _labelled(tmp_path / "train", [20, 33, None, 41])
    val_dir = _labelled(tmp_path / "val", [25, None])
    out = tmp_path / "p.json"
    code = main(["learn", "--train", str(train_dir), "--val", str(val_dir), "--out", str(out), "--search", search,
                 "--epochs", "2", "--batch-size", "2", "--canny-units", "mean_gradient", "--no-progress",
                 "--camera", str(_camera_file(tmp_path))])
    assert code == 0
    params = learn.load_params(out)
    assert params["canny_units"] == "mean_gradient"
    info = params["training"]["RtoR"]
    s = _reference_median_mean_gradient(train_dir)
    assert info["mean_gradient_median"] == s
    # epoch 0 (in the checkpoint's history) holds the paper's thresholds (1, 100) over s
    start = torch.load(str(out) + ".ckpt.pt", weights_only=True)["views"]["RtoR"]["history"][0]["values"]
    assert (start["canny_low"], start["canny_high"]) == pytest.approx((1.0 / s, 100.0 / s), rel=1e-12)
    assert params["views"]["RtoR"]["canny_high"] < 100.0 / 4  # counted in s (about 15), not in gradient units
    # detect --params runs the pipeline in these units: the same detections as built by hand
    engine = learn.params_engine(out)
    images = [_frame(x, k) for k, x in enumerate([20, 33])]
    pipe = learn.build_learnable("gch", "RtoR", _camera(), values=params["views"]["RtoR"],
                                 canny_units="mean_gradient").eval()
    with torch.no_grad():
        by_hand = pipe(torch.from_numpy(np.stack(images))[:, None]).detections()
    assert engine(images, _camera(), "RtoR") == by_hand
    assert pipe.front_end.canny_units == "mean_gradient"


def test_one_step_in_mean_gradients_lowers_the_loss_and_keeps_the_values_valid():
    pipe = learn.build_learnable("gch", "RtoR", _camera(), canny_units="mean_gradient")
    learn.set_values_(pipe, {"canny_low": 0.07, "canny_high": 7.0})
    learn._freeze_fixed(pipe)
    images, truth = _batch([20, 41, None, 30])
    optimizer = learn._optimizer(pipe, 0.2, canny_unit=1 / 15)
    before = _loss(pipe, images, truth)
    optimizer.zero_grad()
    before.backward()
    assert all(bool(torch.isfinite(getattr(pipe.front_end.canny, k).grad)) for k in ("low", "high"))
    optimizer.step()
    learn.project_(pipe)
    with torch.no_grad():
        after = _loss(pipe, images, truth)
    assert float(after) < float(before.detach())
    values = learn.get_values(pipe)
    assert 0 <= values["canny_low"] <= values["canny_high"]


def test_canny_units_are_checked(tmp_path):
    good = json.loads(_params_file(tmp_path / "good.json").read_text())
    for units, match in (("percent", "canny_units: must be one of gradient, mean_gradient"),):
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({**good, "canny_units": units}))
        with pytest.raises(ValueError, match=f"bad.json: {match}"):
            learn.load_params(bad)
    with pytest.raises(ValueError, match="--canny-units 'percent'"):
        learn.train(".", ".", out=tmp_path / "x.json", canny_units="percent")
    with pytest.raises(ValueError, match="a CNN front-end has no Canny"):
        learn.train(".", ".", out=tmp_path / "x.json", frontend="cnn", canny_units="mean_gradient")
