"""wirenet.frontends: the CNN front-end in the pipeline, its gradients, torch.save round trip, params files."""

import math

import numpy as np
import pytest
import torch

from wirenet import learn
from wirenet.camera import CameraModel
from wirenet.frontends import (
    CNNFrontEnd,
    RidgeNet,
    load_frontend,
    ridge_cnn,
    save_frontend,
)

W, H = 64, 48


@pytest.fixture(autouse=True)
def _eager(monkeypatch):
    monkeypatch.setenv("WIRENET_COMPILE", "0")


def _camera():
    return CameraModel(fx=80.0, fy=80.0, cx=(W - 1) / 2, cy=(H - 1) / 2, width=W, height=H)


def _batch(xs):
    frames = []
    for k, x in enumerate(xs):
        image = np.random.default_rng(k).normal(100, 4, (H, W))
        if x is not None:
            image[:, x] += 60
        frames.append(image.clip(0, 255).astype(np.uint8))
    truth = torch.tensor([math.nan if x is None else float(x) for x in xs], dtype=torch.float64)
    return torch.from_numpy(np.stack(frames))[:, None], truth


def test_weights_count_and_map_shape_and_range():
    net = RidgeNet(channels=16)
    assert sum(p.numel() for p in net.parameters()) == 9 * 16 * 16 + 36 * 16 + 1
    images, _ = _batch([20, None])
    out = CNNFrontEnd(_camera(), net=net)(images)
    assert out.shape == images.shape and out.dtype == torch.float32
    assert float(out.detach().min()) >= 0 and float(out.detach().max()) <= 255
    kept = (out > 0).float().mean()
    assert 0 < float(kept) <= 0.05 + 1e-6  # sparse: the accumulator's cost follows the non-zero pixels


def test_ridge_cnn_rejects_a_bad_fraction():
    with pytest.raises(ValueError, match="keep_fraction"):
        ridge_cnn(torch.zeros(1, 1, 4, 4), RidgeNet(channels=2), keep_fraction=0.0)


def test_a_saturated_net_still_gives_a_sparse_map():
    # every logit far above 0: the sigmoid is 255 everywhere, the logits still order the pixels
    images, _ = _batch([20, None])
    out = ridge_cnn(images, RidgeNet(channels=4, seed=2, bias=40.0), keep_fraction=0.05)
    assert float(out.detach().max()) == 255.0
    assert 0 < float((out > 0).float().mean()) <= 0.05 + 1e-6


def test_a_pixel_left_out_of_the_map_still_gets_a_gradient():
    net = RidgeNet(channels=2, seed=0)
    images, _ = _batch([20])
    out = ridge_cnn(images, net, keep_fraction=0.01)
    left_out = out.detach() == 0
    assert bool(left_out.any())
    (out * left_out).sum().backward()  # the value there is 0, its gradient is that of the net's output
    assert float((out * left_out).detach().abs().max()) == 0.0
    assert all(bool(p.grad.abs().sum() > 0) for p in net.parameters())


def test_the_cnn_plugs_into_the_pipeline_and_learns():
    pipe = learn.build_learnable("gch", "RtoR", _camera(), frontend="cnn", cnn_channels=4, seed=1)
    learn._freeze_fixed(pipe)
    images, truth = _batch([20, 41, None, 30])
    optimizer = learn._optimizer(pipe, 0.05)  # one small step: the sparse selection stays put

    def loss():
        out, acc, grid, frame = learn.forward_parts(pipe, images)
        return learn.detection_loss(out, acc, grid, frame, truth, pipe.head.min_votes_at(frame.width))[0]

    before = loss()
    optimizer.zero_grad()
    before.backward()
    assert all(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in pipe.front_end.net.parameters())
    optimizer.step()
    learn.project_(pipe)
    with torch.no_grad():
        assert float(loss()) < float(before.detach())


def test_round_trip_through_torch_save(tmp_path):
    net = RidgeNet(channels=4, seed=3)
    with torch.no_grad():
        net.conv2.weight.add_(0.01)  # not the initial weights
    save_frontend(net, tmp_path / "w.pt", view="RtoR")
    loaded = load_frontend(tmp_path / "w.pt")
    images, _ = _batch([20, None])
    with torch.no_grad():
        a = CNNFrontEnd(_camera(), net=net)(images)
        b = CNNFrontEnd(_camera(), net=loaded)(images)
    assert torch.equal(a, b)
    assert all(torch.equal(x, y) for x, y in zip(net.state_dict().values(), loaded.state_dict().values()))


def test_a_bad_weights_file_names_the_file(tmp_path):
    with pytest.raises(ValueError, match="missing.pt: CNN front-end weights file not found"):
        load_frontend(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="junk.pt: not a readable"):
        load_frontend(tmp_path / "junk.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt: not a wirenet CNN front-end file"):
        load_frontend(tmp_path / "other.pt")


def test_a_cnn_params_file_runs_through_the_detect_engine(tmp_path):
    net = RidgeNet(channels=4, seed=0)
    save_frontend(net, tmp_path / "p.RtoR.cnn.pt")
    params = {"format": learn.PARAMS_FORMAT, "name": "cnn", "preset": "gch", "frontend": "cnn",
              "views": {"RtoR": {"band_deg": 5.0, "min_votes": 100.0, "temperature": 0.1,
                                 "cnn_weights": "p.RtoR.cnn.pt"}}}
    learn.save_params(tmp_path / "p.json", params)
    engine = learn.params_engine(tmp_path / "p.json")
    images, _ = _batch([20, None])
    detections = engine(list(images[:, 0].numpy()), _camera(), "RtoR")
    expected = learn.build_learnable("gch", "RtoR", _camera(), frontend=CNNFrontEnd(_camera(), net=net),
                                     values=params["views"]["RtoR"])
    with torch.no_grad():
        assert detections == expected(images).detections()
    del params["views"]["RtoR"]["cnn_weights"]
    with pytest.raises(ValueError, match="views.RtoR.cnn_weights"):
        learn.save_params(tmp_path / "q.json", params)
