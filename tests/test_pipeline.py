"""The torch pipeline of the paper's methods against the reference engine (wirenet.reference).

Every stage of the presets is bit-exact, the segments included (``segments="opencv"`` replays
cv2.HoughLinesP's visiting order), so their detections must equal the reference's exactly. The
faster ``segments="tensor"`` gives every edge pixel to its strongest line instead; its parity is
measured against OpenCV's order-to-order agreement: in cluttered frames OpenCV's own answer moves
when its order changes (one more edge pixel in a corner is enough), so where OpenCV's averaged x
does not depend on its order the tensor segments must give it, and overall they must agree with
OpenCV about as often as OpenCV agrees with itself under another order.
"""

import cv2
import numpy as np
import pytest
import skimage.data
import torch
from torch import nn

from wirenet import paper, reference, synth
from wirenet.camera import CameraModel
from wirenet.detection import Detection
from wirenet.heads import SoftArgmax, SoftDetections
from wirenet.pipeline import (PaperAverage, PaperFrontEnd, PaperSegments, Pipeline, VoteAccumulator,
                              build_pipeline, detect_batch)


@pytest.fixture(autouse=True)
def _eager(monkeypatch):
    """Small images: compiling kernels would cost more than it saves."""
    monkeypatch.setenv("WIRENET_COMPILE", "0")


def _reference_opencv_detect(raw: np.ndarray, camera: CameraModel, params: reference.ReferenceParams, *,
                             extra_pixels: int = 0) -> Detection:
    """reference.detect, optionally with ``extra_pixels`` isolated edge pixels added in the bottom-right
    corner of the edge map before HoughLinesP: another point count, hence another visiting order
    (and one or two votes in a corner, far from any line)."""
    height, width = raw.shape
    camera = camera.for_image(width, height)
    p = params.for_width(width)
    undistorted = cv2.undistort(raw, camera.K, camera.dist_coeffs)
    x0, y0, w, h = reference.valid_roi(camera, width, height) if p.crop_roi else (0, 0, width, height)
    edges = cv2.Canny(reference.preprocess(undistorted[y0:y0 + h, x0:x0 + w], p), p.canny_low, p.canny_high)
    for k in range(extra_pixels):
        edges[-1, -1 - 3 * k] = 255
    lines = cv2.HoughLinesP(edges, p.hough_rho, p.hough_theta, p.hough_threshold, minLineLength=p.min_line_length,
                            maxLineGap=p.max_line_gap)
    segments = reference.segments_array(lines) + np.array([x0, y0, x0, y0], np.int32)
    return reference.hough_average(segments, image_height=height, image_width=width, params=params)


def _detect_both(pipeline: Pipeline, images: np.ndarray) -> list[Detection]:
    """detect_batch and the module's own forward on the same batch; they must agree."""
    got = detect_batch(pipeline, images)
    with torch.no_grad():
        direct = pipeline(torch.from_numpy(images)[:, None])
    assert list(direct) == got
    return got


def _agree(a: Detection, b: Detection) -> bool:
    return a.found == b.found and (not a.found or abs(a.x - b.x) <= 1.0)


def _twin_frames(view: str, scale: float, count: int, seed: int = 0) -> np.ndarray:
    frames = []
    for k in range(count):
        session = 1 + k % 4
        index = (31 * session + 97 * k) % paper.IMAGES_PER_SESSION[session]
        frames.append(synth.render_frame(view, session, index, scale=scale, seed=seed)[0])
    return np.stack(frames)


def _parity(scale: float, per_view: int, presets=paper.METHODS, views=paper.VIEWS, other_orders: int = 2,
            segments: str = "tensor"):
    """Per (preset, view, frame): (torch agrees with OpenCV, OpenCV's answer is the same under
    ``other_orders`` other visiting orders, fraction of those other orders agreeing with it,
    torch's detection equals OpenCV's exactly)."""
    rows = []
    for view in views:
        frames = _twin_frames(view, scale, per_view)
        camera = synth.view_camera(view)  # full size: the pipeline scales it to the frames
        for preset in presets:
            params = reference.paper_params(preset, view)
            got = _detect_both(build_pipeline(preset, view, camera, segments=segments), frames)
            for frame, detection in zip(frames, got):
                expected = reference.detect(frame, camera, params)
                assert _agree(_reference_opencv_detect(frame, camera, params), expected)  # the helper is the reference
                others = [_reference_opencv_detect(frame, camera, params, extra_pixels=k + 1)
                          for k in range(other_orders)]
                self_agreement = [_agree(o, expected) for o in others]
                rows.append((preset, view, _agree(detection, expected), all(self_agreement),
                             float(np.mean(self_agreement)) if others else 1.0, detection == expected))
    return rows


def _summary(rows) -> str:
    agree = sum(r[2] for r in rows)
    stable = [r for r in rows if r[3]]
    return (f"x within 1 px and found equal on {agree} of {len(rows)}, equal detections on "
            f"{sum(r[5] for r in rows)}; on OpenCV's order-stable frames {sum(r[2] for r in stable)} of "
            f"{len(stable)}; OpenCV under other orders agrees with itself {np.mean([r[4] for r in rows]):.3f}")


# --------------------------------------------------------------------------------------------- bit-exact front-end


@pytest.mark.parametrize("with_gradients", [False, True], ids=["uint8-handover", "float-handover"])
@pytest.mark.parametrize("preset", paper.METHODS)
def test_front_end_edges_equal_reference(preset, with_gradients):
    # Without gradients the stages hand each other uint8; with them, float tensors carrying the graph.
    view = "RtoL"
    frames = _twin_frames(view, 0.1, 2)
    params = reference.paper_params(preset, view)
    front = PaperFrontEnd(synth.view_camera(view), params)
    images = torch.from_numpy(frames)[:, None]
    if with_gradients:
        edges = front(images.float().requires_grad_())
        assert edges.requires_grad
        edges = edges.detach()
    else:
        with torch.no_grad():
            edges = front(images)
    for frame, got in zip(frames, edges):
        _, debug = reference.detect(frame, synth.view_camera(view), params, return_debug=True)
        assert int(((got[0].numpy() > 0) != (debug.edges > 0)).sum()) == 0
        assert set(torch.unique(got).tolist()) <= {0.0, 255.0}


@pytest.mark.parametrize("with_gradients", [False, True], ids=["uint8-handover", "float-handover"])
@pytest.mark.parametrize("preset", paper.METHODS)
def test_front_end_thresholds_in_mean_gradients_equal_opencv(preset, with_gradients):
    """``canny_units="mean_gradient"``: the edges are ``cv2.Canny(pre, k_low s, k_high s)`` on the
    reference's pre-processed image, ``s`` its mean ``|dx| + |dy|`` from ``cv2.Sobel``."""
    view = "LtoR"
    frames = _twin_frames(view, 0.1, 2, seed=3)
    params = reference.paper_params(preset, view)
    front = PaperFrontEnd(synth.view_camera(view), params, canny_units="mean_gradient")
    with torch.no_grad():
        front.canny.low.fill_(0.3)
        front.canny.high.fill_(3.0)
    images = torch.from_numpy(frames)[:, None]
    if with_gradients:
        edges = front(images.float().requires_grad_()).detach()
    else:
        with torch.no_grad():
            edges = front(images)
    for frame, got in zip(frames, edges):
        _, debug = reference.detect(frame, synth.view_camera(view), params, return_debug=True)
        pre = debug.preprocessed
        dx = cv2.Sobel(pre, cv2.CV_64F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
        dy = cv2.Sobel(pre, cv2.CV_64F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
        s = float((np.abs(dx) + np.abs(dy)).mean())
        expected = cv2.Canny(pre, 0.3 * s, 3.0 * s)
        x0, y0, w, h = debug.roi
        assert int(((got[0, y0:y0 + h, x0:x0 + w].numpy() > 0) != (expected > 0)).sum()) == 0
        assert expected.any()
    with pytest.raises(ValueError, match="canny_units"):
        PaperFrontEnd(synth.view_camera(view), params, canny_units="percent")


@pytest.mark.parametrize("name", ["camera", "astronaut"])
def test_front_end_edges_equal_reference_on_photographs(name):
    image = getattr(skimage.data, name)()
    image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    image = np.ascontiguousarray(image[:300, :400])
    camera = CameraModel(fx=420.0, fy=410.0, cx=201.0, cy=148.0, k1=-0.3, k2=0.1, p1=0.001, p2=-0.002)
    for preset in paper.METHODS:
        params = reference.paper_params(preset, "LtoL")
        with torch.no_grad():
            edges = PaperFrontEnd(camera, params)(torch.from_numpy(image)[None, None])[0, 0].numpy()
        _, debug = reference.detect(image, camera, params, return_debug=True)
        assert int(((edges > 0) != (debug.edges > 0)).sum()) == 0, preset


def test_cropping_camera_reports_the_uncropped_frame():
    """Pincushion distortion leaves black corners that the reference crops away: the pipeline's
    front-end filters the same rectangle (its edges equal the reference's there, 0 outside), and
    both engines report x in the uncropped frame."""
    camera = CameraModel(fx=300.0, fy=300.0, cx=199.5, cy=149.5, k1=0.4, width=400, height=300)
    image = np.full((1, 300, 400), 90, np.uint8)
    image[0, 100:200, 300] = 200  # straight enough after undistortion near the centre row
    params = reference.paper_params("gch", "RtoR")
    x0, y0, w, h = reference.valid_roi(camera, 400, 300)
    assert x0 > 5 and y0 > 5
    pipe = build_pipeline("gch", "RtoR", camera)
    with torch.no_grad():
        edges = pipe.front_end(torch.from_numpy(image)[:, None])[0, 0].numpy()
    expected, debug = reference.detect(image[0], camera, params, return_debug=True)
    assert np.array_equal(edges[y0:y0 + h, x0:x0 + w] > 0, debug.edges > 0)
    assert edges.sum() == edges[y0:y0 + h, x0:x0 + w].sum()
    got = _detect_both(pipe, image)[0]
    assert expected.found and got.found and abs(got.x - expected.x) <= 1.0


# --------------------------------------------------------------------------------------------- parity


def test_presets_equal_the_reference_on_twin_frames():
    """Every preset and view on one twin frame each at 800 x 600 (16 detections): found, x and
    score equal to the reference engine's, exactly."""
    rows = _parity(0.2, 1, other_orders=0, segments="opencv")
    assert all(r[5] for r in rows), _summary(rows)


def test_tensor_segments_agree_with_opencv_as_it_agrees_with_itself():
    """Every preset and view on two twin frames each at 800 x 600 (32 detections) with
    segments="tensor". Measured: see the assertion message; OpenCV's agreement with itself under
    four other visiting orders is the yardstick, and where OpenCV's answer does not move with its
    order ours must equal it."""
    rows = _parity(0.2, 2, other_orders=4)
    message = _summary(rows)
    print(message)
    assert all(r[2] for r in rows if r[3]), message
    assert all(r[2] for r in rows if r[1] == "RtoR"), message  # the clean view
    assert np.mean([r[2] for r in rows]) >= np.mean([r[4] for r in rows]) - 0.1, message


@pytest.mark.slow
def test_parity_with_reference_large():
    """64 twin frames at 2000 x 1500 (16 per view), all presets: 256 detections, equal to the
    reference's with the default segments; with segments="tensor" see the assertion message (and
    the figures in wirenet.ops.segments.hough_segments' notes)."""
    exact = _parity(0.5, 16, other_orders=0, segments="opencv")
    assert all(r[5] for r in exact), _summary(exact)
    rows = _parity(0.5, 16, other_orders=4)
    message = _summary(rows)
    print(message)
    stable = [r for r in rows if r[3]]
    assert sum(r[2] for r in stable) >= 0.95 * len(stable), message
    assert np.mean([r[2] for r in rows]) >= np.mean([r[4] for r in rows]) - 0.1, message


# --------------------------------------------------------------------------------------------- composition, gradients


class _TinyEdgeNet(nn.Module):
    """A learned front-end stand-in: two convolutions, ReLU, output on the 0-255 scale."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(1, 4, 3, padding=1), nn.ReLU(), nn.Conv2d(4, 1, 3, padding=1))
        with torch.no_grad():  # start as a horizontal-gradient detector
            self.net[0].weight.zero_()
            self.net[0].bias.zero_()
            self.net[0].weight[0, 0, 1] = torch.tensor([-1.0, 0.0, 1.0])
            self.net[0].weight[1, 0, 1] = torch.tensor([1.0, 0.0, -1.0])
            self.net[2].weight.zero_()
            self.net[2].bias.zero_()
            self.net[2].weight[0, :2, 1, 1] = 1.0

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images.float())


def test_any_front_end_module_drops_in():
    images = np.full((2, 60, 80), 50, np.uint8)
    images[0, :, 30] = 200
    images[1, :, 55] = 200
    net = _TinyEdgeNet()
    pipe = Pipeline(net, VoteAccumulator(band_deg=3.0, value_scale=1 / 150), SoftArgmax(min_votes=20.0))
    out = pipe(torch.from_numpy(images)[:, None].float())
    assert isinstance(out, SoftDetections)
    assert out.x.detach().tolist() == pytest.approx([30.0, 55.0], abs=0.05) and out.found.all()
    out.x.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
    assert any(float(p.grad.abs().sum()) > 0 for p in net.parameters())
    # with the paper's segments and averaging after it
    params = reference.paper_params("gch", "RtoR")
    segments_pipe = Pipeline(net, PaperSegments(params), PaperAverage(params))
    with torch.no_grad():
        found = segments_pipe(torch.from_numpy(images)[:, None].float())
    assert [d.found for d in found] == [True, True]


@pytest.mark.parametrize("preset", paper.METHODS)
def test_gradients_reach_the_image_and_every_stage(preset):
    view = "RtoR"
    frame = _twin_frames(view, 0.1, 1)[0].astype(np.float32)
    frame[:, 150:152] += 60  # a clear wire, so the head has a line to hold on to
    pipe = build_pipeline(preset, view, synth.view_camera(view), head="soft", learn_blur_sigma=True)
    image = torch.from_numpy(np.clip(frame, 0, 255).round())[None, None].requires_grad_()
    out = pipe(image)
    assert bool(out.found[0])
    out.x.sum().backward()
    front = pipe.front_end
    learnable = {"image": image, "canny.low": front.canny.low, "canny.high": front.canny.high,
                 "temperature": pipe.head.log_temperature}
    if front.blur is not None:
        learnable["blur.sigma"] = front.blur.log_sigma
    if preset == "gsch":
        learnable["sharpen.amount"] = front.filter.amount
    if preset == "fch":
        learnable["fft.radius"] = front.highpass.radius
    for name, tensor in learnable.items():
        assert tensor.grad is not None, name
        assert bool(torch.isfinite(tensor.grad).all()), name
        assert float(tensor.grad.abs().sum()) > 0, name


# --------------------------------------------------------------------------------------------- batches, errors


def test_camera_scales_to_the_batch_and_batches_are_independent():
    view = "LtoL"
    frames = _twin_frames(view, 0.1, 3)
    pipe = build_pipeline("gch", view, synth.view_camera(view))
    together = _detect_both(pipe, frames)
    assert together == [detect_batch(pipe, f[None])[0] for f in frames]


@pytest.mark.parametrize("head", ["subpixel", "soft"])
def test_vote_heads_find_a_clear_wire(head):
    image = np.full((1, 300, 400), 100, np.uint8)
    image[0, :, 200] = 220
    camera = CameraModel(fx=400.0, fy=400.0, cx=199.5, cy=149.5, width=400, height=300)
    pipe = build_pipeline("gch", "RtoR", camera, head=head)
    got = detect_batch(pipe, image)[0]
    assert got.found and abs(got.x - 200.0) < 1.0
    assert not detect_batch(pipe, np.full((1, 300, 400), 100, np.uint8))[0].found


def test_bad_input_is_named():
    camera = CameraModel.preset("C2")
    with pytest.raises(ValueError, match="preset"):
        build_pipeline("wirenet", "RtoR", camera)
    with pytest.raises(ValueError, match="view"):
        build_pipeline("gch", "up", camera)
    with pytest.raises(ValueError, match="head"):
        build_pipeline("gch", "RtoR", camera, head="max")
    with pytest.raises(TypeError, match="camera"):
        build_pipeline("gch", "RtoR", "C2")
    pipe = build_pipeline("gch", "RtoR", camera)
    with pytest.raises(TypeError, match="uint8"):
        detect_batch(pipe, np.zeros((1, 30, 40), np.float32))
    with pytest.raises(ValueError, match="shape"):
        detect_batch(pipe, np.zeros((1, 30, 40, 3), np.uint8))
    with pytest.raises(ValueError, match="aspect|size"):
        detect_batch(pipe, np.zeros((1, 30, 90), np.uint8))
    with pytest.raises(TypeError, match="front_end"):
        Pipeline("canny", VoteAccumulator(), SoftArgmax(min_votes=1.0))


@pytest.mark.parametrize("camera, width, height", [
    (CameraModel(fx=800.0, fy=800.0, cx=399.5, cy=299.5, k1=0.1, width=800, height=600, name="pincushion"), 800, 600),
    (CameraModel(fx=500.0, fy=520.0, cx=311.0, cy=233.0, k1=0.25, k2=0.05, p1=0.002, width=640, height=479), 640, 479),
    (CameraModel.preset("C1"), 400, 300),
    (CameraModel.preset("C4"), 1000, 750),
])
def test_the_torch_engines_valid_region_is_the_references(camera, width, height):
    """The pipeline crops with torch's undistortion of a white frame, not cv2's: the same rectangle."""
    from wirenet.pipeline import _roi

    expected = reference.valid_roi(camera, width, height)
    assert _roi(camera.for_image(width, height), True, width, height) == expected
    if camera.k1 > 0:
        assert expected[2] < width and expected[3] < height  # a real crop, not the whole frame
