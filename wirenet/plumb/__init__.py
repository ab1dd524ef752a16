"""The project's own wire detector: a thin plumb line, found from the physics of the wire.

What the paper's methods could not use, and this detector does:

- **Thin ridges, not edges.** The wire is about half a pixel wide: a one-to-two-pixel ridge of
  either polarity. :func:`wirenet.ops.thin_ridge.thin_ridge` answers to exactly that and not to
  step edges (ropes, bars, glare borders) or wide lines (cables), so the paper's Canny stage and
  its two thresholds are gone.
- **The whole height.** The wire is plumb and spans the frame, so rows are first averaged in blocks
  (noise down by the square root of the block height, the wire untouched), and the votes of every
  block along a candidate line are added up: a faint wire in a dark session is the sum of
  hundreds of weak answers, while a crack or a glare streak only answers over part of the height.
- **A sensor's column noise is not a wire.** A pixel column offset by a fraction of a grey level
  over the whole height sums like a faint wire, and near the principal point it is a straight
  plumb line; where a frame shows such an offset on columns across its width
  (:func:`column_pattern`), or a gain of its own on every column (:func:`column_gain`: two
  readout channels for the odd and even columns), it is taken off the blocks first. A sensor's
  hot and dead pixels, which would give thin bumps all over the blocks, are filled in before.
- **Contrast-free votes.** Each answer is measured in units of the frame's own noise and
  saturated (``tanh``), so neither a dark session nor one strong distractor dominates.
- **No remapping.** Ridge points are found in the raw (distorted) frame and only their
  coordinates are undistorted, with the camera's exact inverse model: the wire is straight there,
  and the image itself is never resampled (no interpolation blur of a sub-pixel line, and much less work).
- **Sub-pixel position.** Each ridge point is placed by a Gaussian through its three values
  less the wall behind them (a parabola through their logarithms), which a lens-blurred
  half-pixel wire is close to, so a wire plumb in the raw image, every row at the same
  sub-pixel phase, is not pulled toward pixel centres; the line is refined by weighted least
  squares over the points near it.
- **A second look at the whole line.** Where the votes find nothing, the signed thin-ridge
  response (now forgiving flank differences at the noise level) is rectified and summed along
  every candidate line over the whole height, a two-stage Radon transform: no threshold per point,
  so a line of 4 grey levels x pixels in noise of 3 grey levels (``tests/test_plumb.py``), which
  gives no ridge point at all, adds up to 21-25 standard deviations over 200 blocks (on request,
  with its sign changed once down the height: a specular wire bright where it catches the light
  and dark lower down). A line must also answer along the height (its strongest
  bands may not hold most of its sum), so a crack, a cable's end or a glare streak is not taken
  for it, unless it is as thin and straight as a wire along its length and strongest at one end
  of the frame: a wire lit from beyond that end fades toward the other. The strongest line that
  does answer along the height is taken, so a stronger streak does not hide a wire elsewhere in
  the frame. Lines read the response on pixel centres or between
  them, which changes their noise by up to 2.4x: the line must also stand out with each line
  measured against its own noise (:func:`_line_noise`), so noise along a pixel column is not a wire.
  It looks with two kernels, the Laplacian and one that reads two and four pixels out; a line that
  both take needs a lower bar than a line one of them takes alone.
- **An honest "no wire".** A wire is reported only when the line stands out from the vote
  profile of the frame (``z >= z_min``) and is supported along a fair part of the height; looked
  for only in a window of a few pixels (where the wire was a frame before, :mod:`wirenet.track`),
  ``z >= window_z_min`` is enough.

The package, one stage a module: :mod:`~wirenet.plumb.params` (every setting, with its default
and why), :mod:`~wirenet.plumb.blocks` (rows averaged in blocks, hot and dead pixels filled in),
:mod:`~wirenet.plumb.column_noise` (a sensor's column offsets and gains taken off),
:mod:`~wirenet.plumb.detector` (the votes, the decision and the entry points),
:mod:`~wirenet.plumb.placement` (sub-pixel placement and refinement),
:mod:`~wirenet.plumb.second_look` (the second look and its rules),
:mod:`~wirenet.plumb.line_sums` (the sums along lines and their noise) and
:mod:`~wirenet.plumb.ridge_in_mean` (the mean profile across a line). ``docs/detector.md`` has
the measurements behind each rule.

The reported x is contract 3's: the line's x at the middle row ``(H - 1) / 2`` of the frame that
``cv2.undistort(img, K, D)`` produces.
"""

from wirenet.plumb.blocks import row_blocks
from wirenet.plumb.column_noise import column_gain, column_pattern
from wirenet.plumb.detector import PlumbLineDetector, detect_plumb, plumb_line, plumb_line_from_blocks
from wirenet.plumb.params import PlumbParams, plumb_overrides
from wirenet.plumb.second_look import line_sum_look

__all__ = ["PlumbParams", "plumb_overrides", "plumb_line", "row_blocks", "column_pattern", "column_gain", "plumb_line_from_blocks",
           "line_sum_look", "PlumbLineDetector", "detect_plumb"]
