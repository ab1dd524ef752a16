"""wirenet.frontends: the CNN front-end in the pipeline, its gradients, torch.save round trip, params files."""

import math

import numpy as np
import pytest
import torch

from wirenet import learn
from wirenet.camera import CameraModel
from wirenet.frontends import (
    LOCAL_COLUMNS,
    CNNFrontEnd,
    RidgeNet,
    load_frontend,
    noise_normalise,
    ridge_cnn,
    save_frontend,
    sparse_ridges,
    wire_ridge_loss,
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
    assert sum(p.numel() for p in net.parameters()) == 9 * 16 * 16 + 44 * 16 + 1 == 3009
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
    # the level is the 95th percentile of every 7th logit, so the share kept is 5 % up to that
    # estimate's sampling error and ties (3 standard errors: 3.1 % of the pixels here); dense was 47-93 %
    sampled = math.ceil(H * W / 7)
    assert 0 < float((out > 0).float().mean()) <= 0.05 + 3 * math.sqrt(0.05 * 0.95 / sampled)


def test_a_pixel_left_out_of_the_map_still_gets_a_gradient():
    net = RidgeNet(channels=2, seed=0)
    images, _ = _batch([20])
    out = ridge_cnn(images, net, keep_fraction=0.01)
    left_out = out.detach() == 0
    assert bool(left_out.any())
    (out * left_out).sum().backward()  # the value there is 0, its gradient is that of the net's output
    assert float((out * left_out).detach().abs().max()) == 0.0
    assert all(bool(p.grad.abs().sum() > 0) for p in net.parameters())


@pytest.mark.parametrize("seed", [0, 1])
def test_the_detection_loss_reaches_the_cnn_through_the_accumulator_and_points_downhill(seed):
    # the end-to-end path (train's end_to_end > 0): a loss on the head's x and votes, back through
    # the accumulator and the sparse selection to the weights
    pipe = learn.build_learnable("gch", "RtoR", _camera(), frontend="cnn", cnn_channels=4, seed=seed)
    learn._freeze_fixed(pipe)
    images, truth = _batch([20, 41, None, 30])
    net = pipe.front_end.net

    def loss():
        out, acc, grid, frame = learn.forward_parts(pipe, images)
        return learn.detection_loss(out, acc, grid, frame, truth, pipe.head.min_votes_at(frame.width))[0]

    before = loss()
    grads = torch.autograd.grad(before, list(net.parameters()))
    assert all(bool(torch.isfinite(g).all()) and bool(g.abs().sum() > 0) for g in grads)
    norm = torch.sqrt(sum((g * g).sum() for g in grads))
    with torch.no_grad():
        # a step short enough that the top-5 % selection stays put (the loss is piecewise smooth;
        # measured: 1e-4 already moves it for some seeds, and Adam's first step is far longer)
        for p, g in zip(net.parameters(), grads):
            p.sub_(1e-5 * g / norm)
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


# ----------------------------------------------------------------------------- the dense ridge term


def _line_logits(x, tilt, *, value=4.0, shape=(H, W)):
    """Logits ``value`` on the pixels nearest the line ``u = x + tilt (v - (H - 1) / 2)``, ``-value`` elsewhere."""
    height, width = shape
    logits = torch.full((1, 1, height, width), -value, dtype=torch.float64)
    for v in range(height):
        u = round(x + tilt * (v - (height - 1) / 2))
        if 0 <= u < width:
            logits[0, 0, v, u] = value
    return logits


def test_ridge_loss_is_lowest_for_the_labelled_tilted_line():
    x, tilt = torch.tensor([30.3], dtype=torch.float64), torch.tensor([0.2], dtype=torch.float64)
    for rank_weight, small in ((0.0, 0.05), (1.0, 0.06)):  # the ranking term adds log(1 + 59 e^-8) = 0.02
        def loss(logits):
            return float(wire_ridge_loss(logits, x, tilt, rank_weight=rank_weight))

        right = loss(_line_logits(30.3, 0.2))
        untilted = loss(_line_logits(30.3, 0.0))  # right at the middle row only
        shifted = loss(_line_logits(36.3, 0.2))
        assert right < small < untilted < shifted


def test_ridge_loss_gradient_raises_the_wire_and_lowers_the_rest():
    logits = torch.zeros(2, 1, H, W, dtype=torch.float64, requires_grad=True)
    x = torch.tensor([20.0, math.nan], dtype=torch.float64)
    tilt = torch.tensor([0.1, math.nan], dtype=torch.float64)  # an image without a wire needs no tilt
    wire_ridge_loss(logits, x, tilt).backward()
    g = logits.grad[:, 0]
    v = 5
    u = round(20.0 + 0.1 * (v - (H - 1) / 2))
    assert float(g[0, v, u]) < 0 < float(g[0, v, u + 5])
    assert float(g[0, v, u + 1]) > 0  # within the guard band: ranked below the wire ...
    assert bool((g[1] > 0).all())  # no wire: every pixel is background
    plain = logits.detach().clone().requires_grad_(True)
    wire_ridge_loss(plain, x, tilt, rank_weight=0.0).backward()
    assert float(plain.grad[0, 0, v, u + 1]) == 0.0  # ... but neither wire nor background to the cross-entropy


def test_ridge_loss_ranking_term_places_the_peak_on_the_wire_pixel():
    # a ridge peaking one pixel beside the labelled line (the trained nets' failure): the
    # cross-entropy cannot tell it from one peaking on the line, the ranking term can
    x, tilt = torch.tensor([20.0], dtype=torch.float64), torch.tensor([0.0], dtype=torch.float64)

    def ridge(neighbour):
        logits = torch.full((1, 1, H, W), -4.0, dtype=torch.float64)
        logits[..., 19:22] = torch.tensor([1.0, 3.0, neighbour], dtype=torch.float64)
        return logits.requires_grad_(True)

    on, beside = ridge(1.0), ridge(5.0)
    assert float(wire_ridge_loss(beside, x, tilt, rank_weight=0.0).detach()) == pytest.approx(
        float(wire_ridge_loss(on, x, tilt, rank_weight=0.0).detach()))  # the neighbour is in the guard band
    assert float(wire_ridge_loss(beside, x, tilt).detach()) > float(wire_ridge_loss(on, x, tilt).detach()) + 1.0
    wire_ridge_loss(beside, x, tilt).backward()
    g = beside.grad[0, 0, 7]
    assert float(g[20]) < 0 < float(g[21])  # raise the wire's pixel, lower the misplaced peak
    assert float(g[21]) > 10 * float(g[19])  # and mostly the peak, not the other side


def test_ridge_loss_gradcheck_float64():
    logits = torch.randn(2, 1, 6, 9, dtype=torch.float64, requires_grad=True)
    x = torch.tensor([3.4, math.nan], dtype=torch.float64)
    tilt = torch.tensor([-0.3, 0.0], dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda z: wire_ridge_loss(z, x, tilt, roi=(1, 1, 7, 5)), (logits,))


def test_ridge_loss_ranking_term_pushes_down_what_outranks_the_wire_in_its_row():
    # one background pixel (a rope's border) above the wire in one row; the rest of the row below it
    logits = torch.full((1, 1, H, W), -2.0, dtype=torch.float64)
    x, tilt = torch.tensor([20.0], dtype=torch.float64), torch.tensor([0.0], dtype=torch.float64)
    logits[..., 20] = 1.0
    logits[0, 0, 7, 40] = 3.0

    def gradient(rank_weight):
        z = logits.clone().requires_grad_(True)
        wire_ridge_loss(z, x, tilt, rank_weight=rank_weight).backward()
        return z.grad[0, 0]

    plain, ranked = gradient(0.0), gradient(1.0)
    extra = ranked - plain
    # the ranking term lowers the pixel that outranks the wire, far more than an equal background
    # pixel of another row, and raises the wire most in the row it is outranked in
    assert float(extra[7, 40]) > 0 and float(extra[7, 40]) > 50 * float(extra[8, 40].abs())
    assert float(extra[7, 20]) < float(extra[8, 20]) < 0
    # the balanced cross-entropy alone weighs that pixel like any other background pixel of its value
    assert float(plain[7, 40]) == pytest.approx(float(plain[8, 40]) * torch.sigmoid(torch.tensor(3.0)).item()
                                                / torch.sigmoid(torch.tensor(-2.0)).item())
    # the term only ranks: shifting a wire image's logits by a constant leaves it unchanged
    base = wire_ridge_loss(logits, x, tilt, rank_weight=1.0) - wire_ridge_loss(logits, x, tilt, rank_weight=0.0)
    shifted = (wire_ridge_loss(logits + 5, x, tilt, rank_weight=1.0)
               - wire_ridge_loss(logits + 5, x, tilt, rank_weight=0.0))
    assert float(base) == pytest.approx(float(shifted))


def test_ridge_loss_ranking_term_is_zero_without_a_wire_pixel_and_keeps_gradients_finite():
    logits = torch.randn(3, 1, 6, 9, dtype=torch.float64, requires_grad=True)
    x = torch.tensor([math.nan, 40.0, 4.0], dtype=torch.float64)  # no wire; a line outside the map; one
    tilt = torch.tensor([math.nan, 0.0, 0.2], dtype=torch.float64)
    loss = wire_ridge_loss(logits, x, tilt)
    loss.backward()
    assert bool(torch.isfinite(logits.grad).all())
    for k in (0, 1):  # only the background term: the same as without ranking
        assert float(wire_ridge_loss(logits[k:k + 1], x[k:k + 1], tilt[k:k + 1]).detach()) == pytest.approx(
            float(wire_ridge_loss(logits[k:k + 1], x[k:k + 1], tilt[k:k + 1], rank_weight=0.0).detach()))


def test_ridge_loss_leaves_out_wire_images_of_unknown_tilt():
    logits = torch.randn(2, 1, 6, 9, dtype=torch.float64, requires_grad=True)
    x = torch.tensor([3.0, 5.0], dtype=torch.float64)
    both = wire_ridge_loss(logits, x, torch.tensor([math.nan, 0.0], dtype=torch.float64))
    second = wire_ridge_loss(logits[1:], x[1:], torch.tensor([0.0], dtype=torch.float64))
    assert float(both.detach()) == pytest.approx(float(second.detach()))
    none = wire_ridge_loss(logits, x, torch.full((2,), math.nan, dtype=torch.float64))
    none.backward()
    assert float(none.detach()) == 0.0 and logits.grad is not None and float(logits.grad.abs().sum()) == 0.0
    with pytest.raises(ValueError, match="x and tilt must be"):
        wire_ridge_loss(logits, x[:1], x[:1])


def test_the_sparse_map_never_keeps_a_border_column():
    # a map rising towards both borders: with a replicated pad the border columns looked like ridges
    logits = (torch.arange(W, dtype=torch.float32) - (W - 1) / 2).abs().expand(1, 1, H, W).contiguous()
    out = sparse_ridges(logits, keep_fraction=0.5)
    assert float(out[..., [0, -1]].abs().max()) == 0.0


def test_one_step_on_the_ridge_term_lowers_it_on_a_fixed_batch():
    pipe = learn.build_learnable("gch", "RtoR", _camera(), frontend="cnn", cnn_channels=4, seed=1)
    learn._freeze_fixed(pipe)
    images, truth = _batch([20, 41, None, 30])
    tilt = torch.zeros(4, dtype=torch.float64)
    optimizer = learn._optimizer(pipe, 1.0)

    def loss():
        return wire_ridge_loss(pipe.front_end.logits(images), truth, tilt)

    before = loss()
    optimizer.zero_grad()
    before.backward()
    optimizer.step()
    with torch.no_grad():
        assert float(loss()) < float(before.detach())


def test_noise_normalise_gives_the_same_input_in_any_light():
    rng = np.random.default_rng(0)
    scene = torch.from_numpy(rng.normal(0, 2, (2, 1, H, W))).float()
    scene[..., 20] += 6  # a ridge three noise levels high
    bright, dark = noise_normalise(100 + 4 * scene), noise_normalise(30 + scene)
    torch.testing.assert_close(bright, dark, rtol=1e-4, atol=1e-4)
    # in units of 4 x the second differences' spread, sqrt(6) sigma for white noise: 6 / (4 sqrt(6) 2)
    height = float((dark[..., 20] - dark[..., 10]).mean())
    assert height == pytest.approx(6 / (4 * np.sqrt(6) * 2), rel=0.15)
    flat = noise_normalise(torch.full((1, 1, H, W), 80, dtype=torch.uint8))
    assert bool(torch.isfinite(flat).all()) and float(flat.abs().max()) == 0.0


def test_noise_normalise_ignores_shading_and_is_bounded():
    rng = np.random.default_rng(1)
    scene = torch.from_numpy(rng.normal(60, 2, (1, 1, H, W))).float()
    scene[..., 30] += 8
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    shaded = scene + 1.5 * u + 2.0 * v  # light falling off across the frame and down it
    inner = slice(LOCAL_COLUMNS // 2, W - LOCAL_COLUMNS // 2)  # the border columns' means are replicated
    torch.testing.assert_close(noise_normalise(shaded)[..., inner], noise_normalise(scene)[..., inner],
                               rtol=0, atol=1e-4)
    glare = scene.clone()
    glare[..., 40:] += 180  # a step of 90 noise levels: saturates, keeps its sign
    out = noise_normalise(glare)
    assert float(out.abs().max()) < 4.0
    assert float(out[..., 40].mean()) > 3.0 > -3.0 > float(out[..., 39].mean())


@pytest.mark.parametrize("shape", [(1, 1, 6, 2), (1, 6, 8), (1, 2, 6, 8)])
def test_noise_normalise_names_a_bad_shape(shape):
    with pytest.raises(ValueError, match=r"images must be \(B, 1, H, W\) with W >= 3"):
        noise_normalise(torch.zeros(shape, dtype=torch.uint8))


@pytest.mark.parametrize("stripe", [5, 16, 40])
def test_the_net_in_stripes_gives_the_whole_images_values(stripe, monkeypatch):
    """Without autograd the net runs an image and a stripe of rows at a time (with the 16 rows each
    output depends on above and below): the whole batch's logits, to the round-off by which the
    convolution library's shape-dependent kernels already split batch 1 from batch 2 of one image.
    A halo one row short gives errors ten thousand times larger."""
    import wirenet.frontends as frontends

    net = RidgeNet(channels=4, seed=3)
    assert net.halo_rows == 16  # 2 + 1 + 12 (7 taps, 4 rows apart) + 1
    x = torch.randn(2, 1, 97, 23, generator=torch.Generator().manual_seed(stripe))
    with torch.no_grad():
        whole = net._layers(x)
        kernels = float((net._layers(x[:1]) - whole[:1]).abs().max())  # the library's own spread
        monkeypatch.setattr(frontends, "_STRIPE_ROWS", stripe)
        striped = net(x)
        monkeypatch.setattr(RidgeNet, "halo_rows", 15)
        short = net(x)
    assert float((striped - whole).abs().max()) <= max(4 * kernels, 1e-5)
    assert float((short - whole).abs().max()) > 1e-2
    y = net(x.requires_grad_())  # with autograd: one pass over whole images
    assert y.requires_grad and torch.equal(y.detach(), whole)
