"""Canny: bit-exact parity with the installed cv2, hysteresis bounds, surrogate and soft gradients."""

import math

import cv2
import numpy as np
import pytest
import skimage.data
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

import wirenet.ops.canny as canny_module
import wirenet.ops.filter2d as filter2d_module
from wirenet.ops._native import native_available
from wirenet.ops.canny import (Canny, canny, gradient_magnitude, hysteresis, mean_gradient, non_max_suppression,
                               sobel)
from budget import examples


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """These images are small: on a shared CPU, intra-op thread hand-offs cost more than they save."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
KINDS = ("random", "constant", "binary", "checker", "ramp", "blurred", "sparse", "stripes")


def _reference_opencv_canny(img: np.ndarray, low, high, aperture_size=3, l2_gradient=False) -> np.ndarray:
    """What the installed OpenCV says (uint8 0/255)."""
    return cv2.Canny(img, float(low), float(high), apertureSize=aperture_size, L2gradient=l2_gradient)


def _reference_hysteresis(candidates: np.ndarray, strong: np.ndarray) -> np.ndarray:
    """8-connected components of the candidates that hold a strong pixel (scipy labelling)."""
    labels, n = ndimage.label(candidates, structure=np.ones((3, 3), bool))
    keep = np.zeros(n + 1, bool)
    keep[np.unique(labels[strong & candidates])] = True
    keep[0] = False
    return keep[labels]


def _make_image(kind: str, h: int, w: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if kind == "random":
        return rng.integers(0, 256, (h, w), dtype=np.uint8)
    if kind == "constant":
        return np.full((h, w), rng.integers(0, 256), np.uint8)
    if kind == "binary":
        return (rng.integers(0, 2, (h, w)) * 255).astype(np.uint8)
    if kind == "checker":
        ii, jj = np.indices((h, w))
        return (((ii + jj) % 2) * 255).astype(np.uint8)
    if kind == "ramp":
        ii, jj = np.indices((h, w))
        a, b = rng.uniform(-40, 40, 2)
        return np.clip(a * ii + b * jj + rng.uniform(0, 255), 0, 255).astype(np.uint8)
    if kind == "blurred":
        return cv2.GaussianBlur(rng.integers(0, 256, (h, w), dtype=np.uint8), (5, 5), 0)
    if kind == "sparse":
        img = np.zeros((h, w), np.uint8)
        img[rng.random((h, w)) < 0.05] = 255
        return img
    if kind == "stripes":
        jj = np.indices((h, w))[1]
        return np.where((jj // max(1, int(rng.integers(1, 4)))) % 2 == 0, 0, 255).astype(np.uint8)
    raise ValueError(kind)


def _grey(name: str) -> np.ndarray:
    img = getattr(skimage.data, name)()
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def _check_against_opencv(images, low, high, *, dtype=torch.uint8, device="cpu", edge_dtype=None, **options):
    """Run :func:`canny` and :class:`Canny` on one batch and compare every image with cv2."""
    batch = torch.from_numpy(np.stack(images))[:, None].to(device=device, dtype=dtype)
    out_fn = canny(batch, low, high, dtype=edge_dtype, **options)
    out_mod = Canny(low, high, learnable=False, **options)(batch, dtype=edge_dtype)
    expected_dtype = edge_dtype or (dtype if dtype.is_floating_point else torch.float32)
    for out in (out_fn, out_mod):
        assert out.shape == batch.shape and out.dtype == expected_dtype
        for b, img in enumerate(images):
            ref = _reference_opencv_canny(img, low, high, options.get("aperture_size", 3),
                                          options.get("l2_gradient", False))
            got = out[b, 0].cpu().numpy()
            assert set(np.unique(got)) <= {0.0, 255.0}
            differing = int((got.astype(np.uint8) != ref).sum())
            assert differing == 0, f"{differing} pixels differ from cv2 (image {b}, {img.shape})"


@st.composite
def _images(draw, max_side=64):
    h, w = draw(st.integers(1, max_side)), draw(st.integers(1, max_side))
    return _make_image(draw(st.sampled_from(KINDS)), h, w, draw(st.integers(0, 2**32 - 1)))


_thresholds = st.one_of(st.floats(0, 600, allow_nan=False), st.integers(0, 600).map(float))


@settings(max_examples=examples(60), deadline=None)
@given(img=_images(), t1=_thresholds, t2=_thresholds, aperture=st.sampled_from([3, 5, 7]),
       scale=st.sampled_from([1, 16]), l2=st.booleans(), edge_dtype=st.sampled_from([None, torch.uint8]))
def test_parity_random_images(img, t1, t2, aperture, scale, l2, edge_dtype):
    # aperture 7 divides the thresholds by 16: scale them up half of the time to keep them useful
    if aperture == 7:
        t1, t2 = t1 * scale, t2 * scale
    _check_against_opencv([img], t1, t2, aperture_size=aperture, l2_gradient=l2, edge_dtype=edge_dtype)


@settings(max_examples=examples(30), deadline=None)
@given(kinds=st.lists(st.sampled_from(KINDS), min_size=1, max_size=3), h=st.integers(1, 300), w=st.integers(1, 90),
       seed=st.integers(0, 2**32 - 1), t1=_thresholds, t2=_thresholds, l2=st.booleans(),
       threads=st.sampled_from([1, 2, 3]))
def test_loop_equals_the_tensor_stages_and_cv2(kinds, h, w, seed, t1, t2, l2, threads):
    """The C++ loop (aperture 3, ``use_compile=None`` on a CPU) gives the eager tensor stages'
    edges and cv2's, per image thresholds included, on images tall enough for several stripes
    of rows per thread."""
    assert native_available("canny")  # this machine builds it; CI too
    images = [_make_image(kind, h, w, seed + k) for k, kind in enumerate(kinds)]
    batch = torch.from_numpy(np.stack(images))[:, None]
    low = torch.tensor([t1 + 7 * k for k in range(len(images))])
    high = torch.tensor([t2 + 3 * k for k in range(len(images))])
    threads_before = torch.get_num_threads()
    torch.set_num_threads(threads)  # the loop splits the rows among torch's thread count
    try:
        loop = canny(batch, low, high, l2_gradient=l2, dtype=torch.uint8)
    finally:
        torch.set_num_threads(threads_before)
    tensor = canny(batch, low, high, l2_gradient=l2, dtype=torch.uint8, use_compile=False)
    assert torch.equal(loop, tensor)
    for k, img in enumerate(images):
        expected = _reference_opencv_canny(img, float(low[k]), float(high[k]), 3, l2)
        assert np.array_equal(loop[k, 0].numpy(), expected)


@settings(max_examples=examples(15), deadline=None)
@given(img=_images(max_side=24), t1=_thresholds, t2=_thresholds, aperture=st.sampled_from([3, 5, 7]),
       l2=st.booleans(), dtype=st.sampled_from([torch.float32, torch.float64]))
def test_parity_float_input(img, t1, t2, aperture, l2, dtype):
    _check_against_opencv([img], t1, t2, dtype=dtype, aperture_size=aperture, l2_gradient=l2)


@pytest.mark.parametrize("shape", [(1, 1), (1, 2), (2, 1), (1, 9), (9, 1), (2, 2), (3, 3), (2, 7), (7, 2), (4, 4)])
@pytest.mark.parametrize("aperture", [3, 5, 7])
@pytest.mark.parametrize("l2", [False, True])
def test_parity_tiny_images(shape, aperture, l2):
    images = [_make_image(kind, *shape, seed) for seed, kind in enumerate(("random", "binary", "checker", "ramp"))]
    for t1, t2 in ((1, 100), (100, 1), (0, 0), (10, 20)):
        _check_against_opencv(images, t1 * (16 if aperture == 7 else 1), t2, aperture_size=aperture, l2_gradient=l2)


@pytest.mark.parametrize("value", [0, 1, 128, 255])
def test_constant_image_has_no_edges(value):
    img = np.full((7, 9), value, np.uint8)
    _check_against_opencv([img], 0, 0)
    assert not canny(torch.from_numpy(img)[None, None], 0, 0).any()


@pytest.mark.parametrize("name,crop", [("camera", (100, 228, 150, 310)), ("coins", (40, 160, 60, 220)),
                                       ("astronaut", (0, 128, 200, 360)), ("moon", (200, 320, 180, 300)),
                                       ("text", (0, 100, 0, 200)), ("brick", (0, 96, 0, 130))])
@pytest.mark.parametrize("aperture,l2", [(3, False), (3, True), (5, False), (7, True)])
def test_parity_photographs(name, crop, aperture, l2):
    y0, y1, x0, x1 = crop
    img = np.ascontiguousarray(_grey(name)[y0:y1, x0:x1])
    blurred = cv2.GaussianBlur(img, (5, 5), 0)  # the paper's front-end blurs before Canny
    scale = 16 if aperture == 7 else 1
    for t1, t2 in ((1, 100), (50, 150), (150.5, 99.9)):
        _check_against_opencv([img, blurred], t1 * scale, t2 * scale, aperture_size=aperture, l2_gradient=l2)


def test_parity_full_photograph():
    img = _grey("camera")
    _check_against_opencv([img], 1, 100)


@pytest.mark.parametrize("t1,t2", [(1.5, 99.9), (1.0, 99.0), (1.999999, 100.000001), (99.9, 1.5), (0.5, 0.5),
                                   (-5, 100), (-1e12, 50), (10, 3e9), (10, math.inf), (-math.inf, 100),
                                   (40000, 50000)])
@pytest.mark.parametrize("aperture,l2", [(3, False), (3, True), (7, False), (7, True)])
def test_threshold_rule(t1, t2, aperture, l2):
    img = _make_image("blurred", 40, 48, 7)
    _check_against_opencv([img, _make_image("random", 40, 48, 8)], t1, t2, aperture_size=aperture, l2_gradient=l2)


@pytest.mark.parametrize("int_min", [False, True], ids=["opencv-5-saturates", "opencv-4-int-min"])
@pytest.mark.parametrize("aperture,high", [(3, 3e9), (3, math.inf), (7, 1e12)])
def test_thresholds_beyond_int32_follow_the_installed_opencv(monkeypatch, int_min, aperture, high):
    """A floored threshold beyond int32 keeps no edge where OpenCV saturates it (5.x) and every
    candidate where it becomes INT_MIN (4.x); both rules are run, and the installed cv2's against cv2."""
    monkeypatch.setattr(canny_module, "overflow_gives_int_min", lambda: int_min)
    img = _make_image("blurred", 40, 48, 7)
    batch = torch.from_numpy(img)[None, None]
    got = canny(batch, 10, high, aperture_size=aperture)[0, 0].numpy()
    every_candidate = canny(batch, 10, 10, aperture_size=aperture)[0, 0].numpy()
    assert every_candidate.any()
    np.testing.assert_array_equal(got, every_candidate if int_min else np.zeros_like(got))
    if int_min == (int(cv2.__version__.split(".")[0]) < 5):
        np.testing.assert_array_equal(got.astype(np.uint8), _reference_opencv_canny(img, 10, high, aperture, False))


@pytest.mark.parametrize("aperture", [3, 5])
def test_l2_threshold_at_exact_square_roots(aperture):
    # A threshold t with t*t right at a magnitude dx^2+dy^2 is where float and integer rules could part.
    img = _make_image("blurred", 48, 48, 3)
    dx = cv2.Sobel(img, cv2.CV_64F, 1, 0, ksize=aperture, borderType=cv2.BORDER_REPLICATE)
    dy = cv2.Sobel(img, cv2.CV_64F, 0, 1, ksize=aperture, borderType=cv2.BORDER_REPLICATE)
    mags = np.unique(dx * dx + dy * dy)
    for v in mags[1:: max(1, len(mags) // 12)]:
        r = math.sqrt(v)
        for t in (r, np.nextafter(r, 0), np.nextafter(r, math.inf)):
            _check_against_opencv([img], t, t, aperture_size=aperture, l2_gradient=True)
            _check_against_opencv([img], 0.5, t, aperture_size=aperture, l2_gradient=True)


def test_batch_mixing_very_different_images():
    h, w = 45, 61
    images = [_make_image("random", h, w, 1), _make_image("constant", h, w, 2), _make_image("checker", h, w, 3),
              np.ascontiguousarray(_grey("camera")[200:245, 200:261]), _make_image("sparse", h, w, 4)]
    batch = torch.from_numpy(np.stack(images))[:, None]
    together = canny(batch, 20, 80)
    for b in range(len(images)):
        assert torch.equal(together[b:b + 1], canny(batch[b:b + 1], 20, 80))
    _check_against_opencv(images, 20, 80)


def test_per_image_thresholds():
    images = [np.ascontiguousarray(_grey("coins")[50:110, 50:130]) for _ in range(3)]
    batch = torch.from_numpy(np.stack(images))[:, None]
    lows, highs = torch.tensor([1.0, 50.0, 300.0]), torch.tensor([100.0, 150.0, 20.0])
    out = canny(batch, lows, highs)
    for b in range(3):
        ref = _reference_opencv_canny(images[b], lows[b].item(), highs[b].item())
        assert np.array_equal(out[b, 0].numpy().astype(np.uint8), ref)


# --------------------------------------------------------------------------- building blocks


@settings(max_examples=examples(30), deadline=None)
@given(img=_images(max_side=40), ksize=st.sampled_from([1, 3, 5, 7]))
def test_sobel_matches_cv2(img, ksize):
    dx, dy = sobel(torch.from_numpy(img)[None, None], ksize=ksize)
    for got, (ox, oy) in ((dx, (1, 0)), (dy, (0, 1))):
        ref = cv2.Sobel(img, cv2.CV_64F, ox, oy, ksize=ksize, borderType=cv2.BORDER_REPLICATE)
        assert got.dtype == torch.float32
        np.testing.assert_array_equal(got[0, 0].numpy(), ref)


@settings(max_examples=examples(30), deadline=None)
@given(img=_images(max_side=40), aperture=st.sampled_from([3, 5]), l2=st.booleans())
def test_non_max_suppression_matches_cv2(img, aperture, l2):
    # With both thresholds at 0 every survivor is strong (survivors have m > 0), so cv2.Canny
    # returns exactly the NMS mask.
    dx, dy = sobel(torch.from_numpy(img)[None, None], ksize=aperture)
    keep = non_max_suppression(gradient_magnitude(dx, dy, l2_gradient=l2), dx, dy)
    ref = _reference_opencv_canny(img, 0, 0, aperture, l2) > 0
    assert keep.dtype == torch.bool
    np.testing.assert_array_equal(keep[0, 0].numpy(), ref)


@settings(max_examples=examples(30), deadline=None)
@given(img=_images(max_side=40), aperture=st.sampled_from([3, 5]), l2=st.booleans(), low=st.floats(0, 400))
def test_surrogate_marks_are_the_survivors_and_the_candidates(img, aperture, l2, low):
    # The surrogate reads the NMS survivors and the candidates off the exact forward's first two
    # stages run with the thresholds (-1, low): bit 0 must be cv2's NMS mask (see above), bit 1
    # the survivors above low.
    x = torch.from_numpy(img)[None, None]
    low_i, _ = canny_module._integer_thresholds(torch.tensor([low], dtype=torch.float64),
                                                torch.tensor([low], dtype=torch.float64), aperture, l2)
    marked = canny_module._dense_integer(x, torch.full_like(low_i, -1), low_i, aperture, l2, False, link=False)
    interior = marked[0, 0, 1:-1, 1:-1]
    assert not bool(marked[0, 0, [0, -1]].any()) and not bool(marked[0, 0, :, [0, -1]].any())
    survivors = _reference_opencv_canny(img, 0, 0, aperture, l2) > 0
    np.testing.assert_array_equal((interior & 1).numpy() != 0, survivors)
    dx, dy = sobel(x, ksize=aperture)
    above = (gradient_magnitude(dx, dy, l2_gradient=l2) > int(low_i))[0, 0].numpy()
    np.testing.assert_array_equal((interior & 2).numpy() != 0, survivors & above)


@settings(max_examples=examples(40), deadline=None)
@given(h=st.integers(1, 48), w=st.integers(1, 48), density=st.floats(0.05, 0.9), strong_density=st.floats(0, 0.1),
       seed=st.integers(0, 2**32 - 1), batch=st.integers(1, 3))
def test_hysteresis_matches_labelling(h, w, density, strong_density, seed, batch):
    rng = np.random.default_rng(seed)
    cand = rng.random((batch, 1, h, w)) < density
    strong = cand & (rng.random((batch, 1, h, w)) < strong_density)
    for method in ("auto", "flood", "labelling"):
        got, stats = hysteresis(torch.from_numpy(cand), torch.from_numpy(strong), method=method, return_stats=True)
        assert method == "auto" or stats["method"] == method
        for b in range(batch):
            np.testing.assert_array_equal(got[b, 0].numpy(), _reference_hysteresis(cand[b, 0], strong[b, 0]))


def test_hysteresis_flood_gives_way_to_labelling_on_long_paths():
    # A 16,000-pixel spiral seeded at its far end: the flood needs one step per pixel, so "auto"
    # stops it after max(64, candidates / 1024) steps and labels instead; both are exact.
    mask = _spiral(181)
    strong = np.zeros_like(mask)
    ys, xs = np.nonzero(mask)
    strong[ys[-1], xs[-1]] = True
    cand_t, strong_t = torch.from_numpy(mask)[None, None], torch.from_numpy(strong)[None, None]
    auto, stats = hysteresis(cand_t, strong_t, return_stats=True)
    assert stats["method"] == "labelling" and stats["flood_steps"] == 64, stats
    flood, flood_stats = hysteresis(cand_t, strong_t, method="flood", return_stats=True)
    assert flood_stats["method"] == "flood" and flood_stats["nodes"] == int(mask.sum())
    assert flood_stats["steps"] > 64
    assert torch.equal(auto, cand_t) and torch.equal(flood, cand_t)
    # Seeded beside the centre too, the flood of a short image finishes within the bound.
    row = torch.zeros(1, 1, 1, 50, dtype=torch.bool)
    row[..., 10:40] = True
    seed = torch.zeros_like(row)
    seed[..., 25] = True
    edges, short = hysteresis(row, seed, return_stats=True)
    assert short == {"method": "flood", "steps": 15, "nodes": 30} and torch.equal(edges, row)


def _serpentine(n: int, vertical: bool) -> np.ndarray:
    """A one-pixel path snaking through an n x n image (rows, or columns when ``vertical``)."""
    mask = np.zeros((n, n), bool)
    for k in range(0, n, 2):
        mask[k, :] = True
        if k + 1 < n:
            mask[k + 1, n - 1 if (k // 2) % 2 == 0 else 0] = True
    return mask.T.copy() if vertical else mask


def _spiral(n: int) -> np.ndarray:
    """A square spiral with a one-pixel gap between turns, from the border inwards."""
    mask = np.zeros((n, n), bool)
    top, left, bottom, right = 0, 0, n - 1, n - 1
    while top <= bottom and left <= right:
        mask[top, left:right + 1] = True
        mask[top:bottom + 1, right] = True
        if bottom > top:
            mask[bottom, left:right + 1] = True
        if right > left + 2:
            mask[top + 2:bottom + 1, left] = True
        mask[top + 2, left:left + 2] = True
        top, left, bottom, right = top + 2, left + 2, bottom - 2, right - 2
    return mask


def _zigzag(length: int, period: int) -> np.ndarray:
    """A ``length``-pixel zigzag joined only through diagonal neighbours (no two pixels share a side)."""
    mask = np.zeros((period + 1, length), bool)
    for j in range(length):
        phase = j % (2 * period)
        mask[phase if phase < period else 2 * period - phase, j] = True
    return mask


@pytest.mark.parametrize("shape_name", ["serpentine_rows", "serpentine_columns", "spiral", "zigzag", "spiral_big"])
def test_hysteresis_long_winding_paths_need_few_rounds(shape_name):
    if shape_name.startswith("serpentine"):
        mask = _serpentine(64, vertical=shape_name.endswith("columns"))
    elif shape_name == "spiral":
        mask = _spiral(64)
    elif shape_name == "spiral_big":
        mask = _spiral(181)  # a path of about 16,000 pixels
    else:
        mask = _zigzag(4096, 40)  # a 4096-pixel edge with diagonal steps only
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), bool))
    assert n == 1, "the test shape must be one 8-connected path"
    # Seed one end of the path only, the far end in raster order: the flood must cross it all.
    strong = np.zeros_like(mask)
    ys, xs = np.nonzero(mask)
    last = np.argmax(ys * mask.shape[1] + xs)
    strong[ys[last], xs[last]] = True
    cand_t, strong_t = torch.from_numpy(mask)[None, None], torch.from_numpy(strong)[None, None]
    out, stats = hysteresis(cand_t, strong_t, method="labelling", return_stats=True)
    assert torch.equal(out[0, 0], cand_t[0, 0])
    pixels = int(mask.sum())
    bound = math.ceil(math.log2(pixels))
    assert stats["rounds"] <= bound, (stats, pixels)
    assert stats["jumps"] <= stats["rounds"] * (bound + 1) + bound + 1, (stats, pixels)
    # Unseeded, nothing survives; seeded in a second image of the batch only that one does.
    batch_c = torch.cat([cand_t, cand_t])
    batch_s = torch.cat([torch.zeros_like(strong_t), strong_t])
    out2 = hysteresis(batch_c, batch_s)
    assert not out2[0].any() and torch.equal(out2[1], cand_t[0])


def test_hysteresis_round_counts_are_logarithmic():
    # The bound holds from a 100-pixel to a 16,000-pixel spiral, seeded at the centre and the end.
    for n in (15, 31, 63, 127, 181):
        mask = _spiral(n)
        strong = np.zeros_like(mask)
        strong[n // 2, n // 2] = mask[n // 2, n // 2]
        ys, xs = np.nonzero(mask)
        strong[ys[-1], xs[-1]] = True
        _, stats = hysteresis(torch.from_numpy(mask)[None, None], torch.from_numpy(strong)[None, None],
                              method="labelling", return_stats=True)
        assert stats["rounds"] <= math.ceil(math.log2(mask.sum())), (n, stats)


def test_hysteresis_rejects_unknown_methods():
    mask = torch.ones(1, 1, 2, 2, dtype=torch.bool)
    with pytest.raises(ValueError, match="method must be one of auto, flood, labelling"):
        hysteresis(mask, mask, method="bfs")


def test_hysteresis_accepts_01_masks_and_rejects_others():
    cand = torch.tensor([[[[1, 1, 0, 1]]]], dtype=torch.float32)
    strong = torch.tensor([[[[1, 0, 0, 0]]]], dtype=torch.uint8)
    assert hysteresis(cand, strong)[0, 0, 0].tolist() == [True, True, False, False]
    with pytest.raises(ValueError, match="candidates"):
        hysteresis(cand * 2, strong)
    with pytest.raises(ValueError, match="one shape"):
        hysteresis(cand, strong[..., :2])


# --------------------------------------------------------------------------- gradients


def _camera_crop(dtype=torch.float64):
    img = cv2.GaussianBlur(np.ascontiguousarray(_grey("camera")[120:184, 180:260]), (5, 5), 0)
    return torch.from_numpy(img)[None, None].to(dtype)


def test_soft_path_gradcheck():
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.uniform(0, 255, (1, 1, 5, 6))).requires_grad_(True)
    low = torch.tensor(20.0, dtype=torch.float64, requires_grad=True)
    high = torch.tensor(80.0, dtype=torch.float64, requires_grad=True)
    for l2 in (False, True):
        def fn(x, low, high):
            return canny(x, low, high, soft=True, temperature=10.0, l2_gradient=l2, soft_iterations=3)
        assert torch.autograd.gradcheck(fn, (x, low, high), eps=1e-6, atol=1e-5, rtol=1e-3)


def test_exact_forward_keeps_values_and_gives_threshold_gradients():
    x = _camera_crop().requires_grad_(True)
    low = torch.tensor(20.0, dtype=torch.float64, requires_grad=True)
    high = torch.tensor(60.0, dtype=torch.float64, requires_grad=True)
    out = canny(x, low, high)
    ref = _reference_opencv_canny(x.detach()[0, 0].numpy().astype(np.uint8), 20, 60)
    assert np.array_equal(out.detach()[0, 0].numpy().astype(np.uint8), ref)
    out.sum().backward()
    for g in (low.grad, high.grad, x.grad):
        assert g is not None and bool(torch.isfinite(g).all())
    # Raising either threshold removes edges, and the surrogate gradient says so.
    assert high.grad.item() < 0 and low.grad.item() < 0
    assert x.grad.abs().sum().item() > 0
    with torch.no_grad():
        count = lambda lo, hi: canny(x, lo, hi).sum().item()
        assert count(20, 80) < count(20, 60) and count(35, 60) < count(20, 60)


@pytest.mark.parametrize("low,high", [(1, 100), (100, 200), (300, 600)])
def test_threshold_gradients_follow_the_edge_count(low, high):
    """d(edge count)/d(threshold) on a realistic image (camera, 512 x 512, blurred 5 x 5): finite,
    negative (raising a threshold removes edges) and not negligible: at least 1e-6 of the edge
    count per threshold unit (the former surrogate gave -6.8e-4 for ``high`` at (300, 600), with
    1125 edges, and exactly 0 in float32 at thresholds in the thousands). For ``high`` it is
    within a factor 2 of the finite difference over +-10 % of ``high`` (measured ratio
    0.87-1.16 on these three pairs): hysteresis drops a whole chain when ``high`` passes its
    largest magnitude, and the surrogate counts the chain's pixels."""
    x = torch.from_numpy(cv2.GaussianBlur(_grey("camera"), (5, 5), 0))[None, None].float()
    lo = torch.tensor(float(low), dtype=torch.float64, requires_grad=True)
    hi = torch.tensor(float(high), dtype=torch.float64, requires_grad=True)
    edges = canny(x, lo, hi) / 255
    assert np.array_equal((edges.detach()[0, 0].numpy() * 255).astype(np.uint8),
                          _reference_opencv_canny(x[0, 0].numpy().astype(np.uint8), low, high))
    count = edges.sum()
    count.backward()
    for grad in (lo.grad, hi.grad):
        assert bool(torch.isfinite(grad)) and grad.item() < 0
        assert abs(grad.item()) > 1e-6 * count.item()
    with torch.no_grad():
        finite_difference = ((canny(x, low, 1.1 * high) - canny(x, low, 0.9 * high)).sum().item()
                             / 255 / (0.2 * high))
    assert finite_difference < 0
    assert 0.5 < hi.grad.item() / finite_difference < 2.0


def test_temperature_options():
    """``temperature`` is absolute (as before, the same for every image); by default the width is
    ``max(relative_temperature * high, 1)`` per image, which is what the gradients show."""
    x = _camera_crop()
    highs = torch.tensor([60.0, 200.0], dtype=torch.float64)

    def grads(**kwargs):
        lo = torch.tensor(20.0, dtype=torch.float64, requires_grad=True)
        hi = highs.clone().requires_grad_(True)
        canny(torch.cat([x, x]), lo, hi, **kwargs).sum().backward()
        return hi.grad

    default = grads()
    assert torch.equal(default, grads(relative_temperature=canny_module.DEFAULT_RELATIVE_TEMPERATURE))
    # image by image, the default is an absolute width of 0.05 * high
    for b, high in enumerate(highs.tolist()):
        hi = torch.tensor(high, dtype=torch.float64, requires_grad=True)
        canny(x, 20.0, hi, temperature=0.05 * high).sum().backward()
        assert torch.allclose(hi.grad, default[b], rtol=1e-12)
    assert not torch.allclose(grads(temperature=2.0), default)
    module = Canny(20.0, 60.0, temperature=3.0)
    assert module.temperature == 3.0 and Canny(20.0, 60.0).temperature is None
    for kwargs in ({"temperature": -1.0}, {"relative_temperature": 0.0}, {"relative_temperature": None},
                   {"temperature": float("inf")}):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            canny(x, 20, 60, **kwargs)
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            Canny(20.0, 60.0, **kwargs)


def test_soft_path_gradcheck_with_relative_temperature():
    """In soft mode the default width follows ``high``; the gradient includes that dependence."""
    rng = np.random.default_rng(1)
    x = torch.from_numpy(rng.uniform(0, 255, (1, 1, 5, 6))).requires_grad_(True)
    low = torch.tensor(20.0, dtype=torch.float64, requires_grad=True)
    high = torch.tensor(80.0, dtype=torch.float64, requires_grad=True)

    for l2 in (False, True):
        def fn(x, low, high, l2=l2):
            return canny(x, low, high, soft=True, l2_gradient=l2, soft_iterations=3)  # width 0.05 * 80
        assert torch.autograd.gradcheck(fn, (x, low, high), eps=1e-6, atol=1e-5, rtol=1e-3)


def test_soft_mode_gradients_point_the_right_way():
    x = _camera_crop(torch.float32).requires_grad_(True)
    module = Canny(20.0, 60.0, soft=True, temperature=4.0)
    out = module(x)
    assert out.dtype == torch.float32 and out.min().item() >= 0 and out.max().item() <= 255
    out.sum().backward()
    assert module.high.grad.item() < 0 and module.low.grad.item() < 0
    assert bool(torch.isfinite(x.grad).all()) and x.grad.abs().sum().item() > 0


def test_soft_mode_follows_the_exact_edges():
    x = _camera_crop(torch.float32)
    exact = canny(x, 20, 60) > 0
    soft = canny(x, 20, 60, soft=True, temperature=1.0)
    # Soft edge strength is on average far higher on OpenCV's edges than off them.
    assert soft[exact].mean() > 4 * soft[~exact].mean()


def test_module_is_a_thin_wrapper_and_learns():
    x = _camera_crop(torch.float32)
    module = Canny(10.0, 90.0, aperture_size=5, l2_gradient=True)
    assert isinstance(module.low, torch.nn.Parameter) and module.low.dtype == torch.float64
    assert torch.equal(module(x), canny(x, 10.0, 90.0, aperture_size=5, l2_gradient=True))
    module(x).mean().backward()
    assert module.low.grad is not None and module.high.grad is not None
    frozen = Canny(10.0, 90.0, learnable=False)
    assert not list(frozen.parameters()) and set(dict(frozen.named_buffers())) == {"low", "high"}
    assert "low=10" in repr(module)


# --------------------------------------------------------------------------- thresholds in units of the mean gradient


def _reference_opencv_mean_gradient(img: np.ndarray, aperture_size: int = 3) -> float:
    """The mean of ``|dx| + |dy|`` of ``cv2.Sobel`` (exact in float64, BORDER_REPLICATE as Canny's)."""
    dx = cv2.Sobel(img, cv2.CV_64F, 1, 0, ksize=aperture_size, borderType=cv2.BORDER_REPLICATE)
    dy = cv2.Sobel(img, cv2.CV_64F, 0, 1, ksize=aperture_size, borderType=cv2.BORDER_REPLICATE)
    return float((np.abs(dx) + np.abs(dy)).mean())


@settings(max_examples=examples(30), deadline=None)
@given(h=st.integers(1, 40), w=st.integers(1, 40), kinds=st.lists(st.sampled_from(KINDS), min_size=1, max_size=3),
       seed=st.integers(0, 2**32 - 1), aperture=st.sampled_from([3, 5, 7]),
       dtype=st.sampled_from([torch.uint8, torch.float32]))
def test_mean_gradient_equals_opencv(h, w, kinds, seed, aperture, dtype):
    images = [_make_image(kind, h, w, seed + k) for k, kind in enumerate(kinds)]
    got = mean_gradient(torch.from_numpy(np.stack(images))[:, None].to(dtype), aperture_size=aperture)
    assert got.dtype == torch.float64 and got.shape == (len(images),)
    assert got.tolist() == [_reference_opencv_mean_gradient(img, aperture) for img in images]  # bit for bit


@pytest.mark.parametrize("aperture", [3, 7])
def test_scaled_thresholds_equal_opencv_at_the_scaled_values(aperture):
    images = [np.ascontiguousarray(_grey(name)[100:180, 100:220]) for name in ("camera", "coins", "moon")]
    batch = torch.from_numpy(np.stack(images))[:, None]
    scale = mean_gradient(batch, aperture_size=aperture)
    low, high = 0.4, 2.5
    out = Canny(low, high, aperture_size=aperture, learnable=False)(batch, scale=scale)
    for b, img in enumerate(images):
        s = _reference_opencv_mean_gradient(img, aperture)
        ref = _reference_opencv_canny(img, low * s, high * s, aperture)
        assert int((out[b, 0].numpy().astype(np.uint8) != ref).sum()) == 0


@pytest.mark.parametrize("name", ["camera", "coins", "astronaut"])
@pytest.mark.parametrize("factor", [0.25, 0.5])
def test_scaled_thresholds_keep_the_edges_of_a_darker_frame(name, factor):
    """Shown 2 or 4 times darker (rounded to 8 bits, then blurred 5 x 5), a photograph keeps
    more of its Canny edges with thresholds counted in its mean gradient than with fixed ones
    (20, 60). Measured intersection over union with the original's edges, fixed / scaled:
    camera 0.40 / 0.77 and 0.20 / 0.66 (x 0.5, x 0.25), coins 0.71 / 0.87 and 0.36 / 0.79,
    astronaut 0.66 / 0.81 and 0.44 / 0.71."""
    base = _grey(name).astype(np.float64)
    images = [cv2.GaussianBlur(np.clip(np.round(base * f), 0, 255).astype(np.uint8), (5, 5), 0) for f in (1.0, factor)]
    batch = torch.from_numpy(np.stack(images))[:, None]
    scale = mean_gradient(batch)
    fixed = canny(batch, 20.0, 60.0) > 0
    scaled = Canny(20.0 / scale[0].item(), 60.0 / scale[0].item(), learnable=False)(batch, scale=scale) > 0
    assert torch.equal(scaled[0], fixed[0])  # the same thresholds on the original frame

    def overlap(edges):
        return (edges[0] & edges[1]).sum().item() / (edges[0] | edges[1]).sum().item()

    assert overlap(scaled) > overlap(fixed) + 0.1


def test_scaled_thresholds_learn_through_the_scale():
    """With ``scale=s`` the gradient in a threshold ``k`` is ``s`` times that in the threshold
    ``k s`` it stands for (chain rule), finite and negative for the edge count."""
    x = _camera_crop(torch.float32)
    s = mean_gradient(x)
    module = Canny(0.5, 2.0)
    module(x, scale=s).sum().backward()
    low = torch.tensor(0.5 * s.item(), dtype=torch.float64, requires_grad=True)
    high = torch.tensor(2.0 * s.item(), dtype=torch.float64, requires_grad=True)
    canny(x, low, high).sum().backward()
    for k, absolute in ((module.low, low), (module.high, high)):
        assert bool(torch.isfinite(k.grad)) and k.grad.item() < 0
        assert k.grad.item() == pytest.approx(s.item() * absolute.grad.item(), rel=1e-6)


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize("bad,kwargs,exc,match", [
    (torch.zeros(4, 4), {}, ValueError, "shape"),
    (torch.zeros(1, 3, 4, 4), {}, ValueError, "one channel"),
    (torch.zeros(1, 1, 0, 4), {}, ValueError, "empty"),
    (torch.full((1, 1, 4, 4), float("nan")), {}, ValueError, "NaN"),
    (torch.full((1, 1, 4, 4), 0.5), {}, ValueError, "8-bit"),
    (torch.full((1, 1, 4, 4), 300.0), {}, ValueError, "8-bit"),
    (torch.zeros(1, 1, 4, 4), {"aperture_size": 4}, ValueError, "aperture_size"),
    (torch.zeros(1, 1, 4, 4), {"aperture_size": 1}, ValueError, "aperture_size"),
    (torch.zeros(1, 1, 4, 4), {"aperture_size": 9}, ValueError, "aperture_size"),
    (torch.zeros(1, 1, 4, 4), {"temperature": 0.0}, ValueError, "temperature"),
    ([[0]], {}, TypeError, "torch.Tensor"),
])
def test_bad_input_is_refused_clearly(bad, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        canny(bad, 1, 100, **kwargs)


def test_uint8_edges_are_refused_where_they_cannot_carry_gradients():
    img = torch.zeros(1, 1, 8, 8)
    assert canny(img, 1, 100, dtype=torch.uint8).dtype == torch.uint8
    with pytest.raises(ValueError, match="dtype.*with gradients"):
        canny(img.requires_grad_(), 1, 100, dtype=torch.uint8)
    with pytest.raises(ValueError, match="dtype"):
        canny(torch.zeros(1, 1, 8, 8), 1, 100, dtype=torch.uint8, soft=True)
    with pytest.raises(ValueError, match="dtype"):
        canny(torch.zeros(1, 1, 8, 8), 1, 100, dtype=torch.int16)


def test_bad_thresholds_are_refused_clearly():
    img = torch.zeros(2, 1, 4, 4)
    with pytest.raises(ValueError, match="low is NaN"):
        canny(img, float("nan"), 100)
    with pytest.raises(ValueError, match="high"):
        canny(img, 1, torch.tensor([1.0, 2.0, 3.0]))
    with pytest.raises(TypeError, match="low"):
        canny(img, "1", 100)
    with pytest.raises(TypeError, match="high"):
        canny(img, 1, True)
    with pytest.raises(ValueError, match="ksize"):
        sobel(img, ksize=2)


def test_soft_mode_takes_any_float_values():
    x = torch.rand(1, 1, 8, 8) * 255
    out = canny(x, 10, 50, soft=True)
    assert out.shape == x.shape and bool(torch.isfinite(out).all())
    assert torch.equal(out, canny(x, 10, 50, exact=False))


@pytest.mark.parametrize("device", DEVICES)
def test_runs_on_the_input_device(device):
    img = _make_image("blurred", 33, 47, 5)
    _check_against_opencv([img], 5, 40, device=device)
    _check_against_opencv([img], 5, 40, device=device, dtype=torch.float32, aperture_size=7, l2_gradient=True)


# --------------------------------------------------------------------------- slow


@pytest.mark.slow
@pytest.mark.parametrize("widen", [False, True], ids=["uint8-taps", "float32-taps"])
def test_compiled_kernel_matches_eager_and_cv2(monkeypatch, widen):
    """The compiled stages, reading the image and the marks as uint8 (AVX-512) and as float32 (AVX2)."""
    monkeypatch.setattr(filter2d_module, "WIDEN_8BIT_TAPS", widen)
    img = _grey("astronaut")
    batch = torch.from_numpy(np.stack([img, cv2.GaussianBlur(img, (5, 5), 0)]))[:, None]
    for aperture, l2 in ((3, False), (5, True), (7, False)):
        out = canny(batch, 1, 100 * (16 if aperture == 7 else 1), aperture_size=aperture, l2_gradient=l2,
                    use_compile=True)
        assert not canny_module._compile_broken, "the compiled stages fell back to eager"
        for b in range(2):
            ref = _reference_opencv_canny(batch[b, 0].numpy(), 1, 100 * (16 if aperture == 7 else 1), aperture, l2)
            assert np.array_equal(out[b, 0].numpy().astype(np.uint8), ref)


@pytest.mark.slow
def test_parity_at_paper_resolution():
    # 4000 x 3000 with noise and the paper's 5x5 blur, Canny(1, 100) as in Table VII.
    rng = np.random.default_rng(0)
    big = cv2.resize(_grey("astronaut"), (4000, 3000), interpolation=cv2.INTER_LINEAR)
    big = cv2.GaussianBlur(np.clip(big + rng.normal(0, 3, big.shape), 0, 255).astype(np.uint8), (5, 5), 0)
    _check_against_opencv([big], 1, 100)


@pytest.mark.slow
@settings(max_examples=examples(300), deadline=None)
@given(img=_images(max_side=96), t1=_thresholds, t2=_thresholds, aperture=st.sampled_from([3, 5, 7]),
       scale=st.sampled_from([1, 16]), l2=st.booleans())
def test_parity_random_images_many(img, t1, t2, aperture, scale, l2):
    if aperture == 7:
        t1, t2 = t1 * scale, t2 * scale
    _check_against_opencv([img], t1, t2, aperture_size=aperture, l2_gradient=l2)


def test_l2_magnitude_of_float_sobel_is_exact():
    """A 5 x 5 Sobel of 0/255 pixels squares past float32's exact integers (2**24): found by hypothesis."""
    img = np.array([[255, 255, 255, 0, 0, 0, 0, 0, 0, 255, 255, 255, 255, 255, 255, 255, 255, 255, 255],
                    [255, 0, 255, 255, 0, 0, 255, 255, 0, 255, 255, 255, 0, 0, 255, 0, 255, 0, 0],
                    [0, 0, 0, 0, 0, 0, 0, 255, 255, 255, 0, 255, 255, 0, 0, 255, 255, 255, 0]], np.uint8)
    dx, dy = sobel(torch.from_numpy(img)[None, None], ksize=5)
    keep = non_max_suppression(gradient_magnitude(dx, dy, l2_gradient=True), dx, dy)
    np.testing.assert_array_equal(keep[0, 0].numpy(), _reference_opencv_canny(img, 0, 0, 5, True) > 0)
