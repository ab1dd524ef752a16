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

The reported x is contract 3's: the line's x at the middle row ``(H - 1) / 2`` of the frame that
``cv2.undistort(img, K, D)`` produces.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

import wirenet.camera as camera_module
import wirenet.ops.thin_ridge as thin_ridge_module
from wirenet.cache import stored
from wirenet.camera import CameraModel
from wirenet.detection import Detection
from wirenet.ops._checks import check_image_batch
from wirenet.ops._native import native_available, native_module
from wirenet.ops.impulse_pixels import _fill_values, _find
from wirenet.ops.thin_ridge import KERNEL_TAPS, thin_ridge

__all__ = ["PlumbParams", "plumb_line", "row_blocks", "column_pattern", "column_gain", "plumb_line_from_blocks",
           "line_sum_look", "PlumbLineDetector", "detect_plumb"]

#: :func:`column_pattern` counts the stripes of the width in which a column pattern shows.
_COLUMN_PATTERN_STRIPES = 40
#: and takes off each column's offset less a Gaussian of this many pixels of the offsets: the
#: detector's kernels read 1-8 px, so the column noise left, smoothed over 3 px, is too smooth for them.
_COLUMN_PATTERN_SMOOTHING = 3.0
#: and leaves a column as it is where the offset found exceeds this many times the median offset of
#: the columns that showed the pattern, and this many robust deviations of all the offsets: a
#: sensor's are alike across the frame, a structure's stand out.
_COLUMN_PATTERN_LIMIT = 4.0
_COLUMN_PATTERN_SPREAD_LIMIT = 4.5
#: :func:`row_blocks` looks for hot and dead pixels in every ``_IMPULSE_SAMPLE_STEP``-th row from
#: ``_IMPULSE_SAMPLE_FIRST`` first and repairs the frames where it finds ``_IMPULSE_SAMPLE_MIN`` or more.
_IMPULSE_SAMPLE_FIRST, _IMPULSE_SAMPLE_STEP, _IMPULSE_SAMPLE_MIN = 8, 16, 2
#: :func:`row_blocks` takes a spot for a stuck site of a colour camera's mosaic where its centre stands
#: out by this many times the range of the ring two pixels out (``PlumbParams.hot_spot_min``).
_HOT_SPOT_SPREAD = 3.0
#: :func:`column_gain` leaves out columns darker than this many grey levels (their relative values are noise).
_COLUMN_GAIN_DARK = 2.0
#: and finds a gain pattern in a stripe where the two halves agree in sign on this share of its columns.
_COLUMN_GAIN_AGREEMENT = 0.7
#: A frame in which both find a pattern is taken as gains where its halves' fine-scale values, relative
#: to their columns' levels, disagree by less than this share of their disagreement in grey levels.
_COLUMN_GAIN_FIT = 0.8


@dataclasses.dataclass(frozen=True)
class PlumbParams:
    """Settings of :func:`plumb_line`; lengths are pixels at 4000 px width unless said otherwise.

    Attributes:
        block_rows: rows averaged into one block (at 4000 px width; scaled, at least 1).
        guard: flank distance of the thin-ridge response, in pixels of the image.
        isolation: how far (pixels at 4000 px width, scaled) the surroundings of a ridge point
            must be free of steps larger than the ridge (see :func:`~wirenet.ops.thin_ridge.thin_ridge`).
        isolated_sides: on how many sides: 1, so that a wire running a few pixels beside a rope's
            border answers (2, both sides, missed 6 of 16 such LtoR frames of one twin sequence);
            the thin gap between two ropes has steps on both sides and still does not. It applies
            where the surround reaches at least 3 px past the guard (images 3000 px wide and
            more); in smaller images such a border lies inside the guard, and one side only lets
            more clutter vote (880 against 890 of 1,298 twin frames at 1000 x 750).
        halo: with one quiet side, a ridge point must also exceed this share of the largest step
            on the other side (:func:`~wirenet.ops.thin_ridge.thin_ridge`'s ``halo``). JPEG and
            in-camera sharpening leave a ripple a few pixels beside a sharp step, a few per cent of
            it, which lines up over the height as well as the step does. Measured: on the twin's
            LtoR wires beside ropes (twin-1-256), 99 % of the ridge points that one quiet side
            lets through exceed 9 % of that step, and 0.1 lost one of those wires; ripple lines
            taken for wires beside the clean walls' steps (``bench/clean_walls.py``) had medians of
            4-12 %. 0.05 took those false detections from 6 to 2 of 96 frames (seeds 1 and 2),
            and found the same wires on twin-1-256 and on photographed walls (docs/detector.md, "The halo
            beside a step").
        point_snr: a ridge point votes when its response exceeds this many noise units.
        saturation_snr: votes are ``tanh(response / (saturation_snr * noise))``.
        max_tilt: largest ``|dx/dy|`` of the wire in the undistorted frame (0.035 is 2 degrees
            of camera roll).
        z_min: the line's votes must stand this many standard deviations above the rest of the
            frame's vote profile.
        support_min: and the fraction of blocks along the line holding a ridge point must be at least
            this (the 1,454 wires the votes found on the twins measured had 0.07 or more; lines of
            scattered noise points just over ``z_min``, 0.037).
        support_quarter_share: and no quarter of the height may hold more than this share of
            those blocks: a wire spans the frame (fading, perhaps), while the thin gap where two
            ropes nearly touch, the line most often taken for a wire in LtoR, is a ridge over a
            short stretch (measured: every such false detection had 0.92-1.0 of its blocks in one
            quarter, the wires found at most 0.82).
        point_concentration: and at least this share of the weight of the points within 1 px of
            the line must lie within 0.5 px of it. A taut wire is straight, so its points scatter
            by their localisation error alone (every line the votes found on 256 twin frames:
            0.88 or more; wires on photographed walls, ``bench/real_texture.py``: 0.88 or more),
            while a thin crack that wanders about a straight line over part of the height, whose
            points fill the band evenly, gave 0.42-0.75 there. Not asked of a line looked for in
            a window (``window_z_min``): the few points of a faint wire where the last one was
            scatter more (0.72 for one of ``tests/test_detect.py``'s faint frames).
        refine_halfwidth: points within this distance (image pixels) of the line refine it.
        segments: the height is cut into this many bands; a line's score is the sum over bands of
            ``tanh(votes in the band / (segment_saturation * blocks per band))``, so a line must be
            seen along the height (a wire) rather than strongly over a short stretch (the gap
            between two ropes where they cross, a crack, a glare streak).
        segment_saturation: see ``segments``.
        window_z_min: ``z_min`` for a line looked for in a given window of x (see
            :func:`plumb_line_from_blocks`), e.g. a few pixels around the wire of the frame before.
        window_support_min: and ``support_min`` there: a faint wire where the last one was may
            hold ridge points in only a few blocks.
        line_z_min: the second look, for a frame where the votes found no wire: the signed
            thin-ridge response summed along every candidate line over the whole height
            (:func:`line_sum_look`), in robust standard deviations of that profile; the strongest
            line that answers along the height (``line_quarter_share``, ``line_top_share``) is the
            wire if it is at least this high. Measured: over 960 twin frames without a wire and
            256 photographed walls without one, that line reached at most z 13.0; 14 (16 while
            the strongest line of all was taken and then checked) found 10 more wires of 256 on
            the walls and 2 more of 246 on the twin, and on fresh sets (320 twin frames without
            a wire, 96 with, 192 walls) 8 more of 192 wires and no other detection.
            ``None``: no second look.
        line_kernel: the second look's response: ``"laplace"`` (the votes' kernel; the only one
            before), ``"blurred"`` (:func:`~wirenet.ops.thin_ridge.thin_ridge`'s kernel that keeps
            a line blurred over two pixels and ignores smooth curvature), or ``"both"``: each
            kernel's look, and the line that clears its bar by most. The wire, about half a pixel
            wide behind a lens blur of 0.5-0.8 px, puts a third to a half of its height on the
            pixels beside its centre, which the Laplacian subtracts: on the frames the votes miss
            (twin seeds 4242, 9, 90210, 2027 and 11-13, mostly session 3) the blurred kernel
            raised the wire's z 1.3-1.6x (e.g. 10.5 -> 17.3, 13.8 -> 20.4, 28.9 -> 38.0). On walls
            whose grain is a few pixels across (gravel, brick) it is the Laplacian that sees a
            sharp wire (docs/detector.md, "The second look's kernel"). ``line_z_min`` and
            ``line_noise_z_min`` are each look's. A Laplacian two pixels out, tried first, raised
            the wires as much but also smooth bumps in the shading of ropes (z 14-17 on 4 of 800
            frames without a wire).
        line_narrowness: with the blurred kernel, the line's sum in the Laplacian over its sum in
            the blurred kernel (each row read on the line, each band in the sign the line gave it,
            in grey levels) must be at least this, for a line that reaches its bar. A wire's is
            0.36-0.75 (5th percentile to maximum, lines of z 14 and more); a line three or more
            pixels wide gives the blurred kernel its height and the Laplacian little (the
            strands of a rope and the gaps between them: 0.0-0.2 on the LtoR ropes of 800 twin
            frames without a wire, where they reach z 87 in the blurred kernel). Wires that run
            beside a rope can fall below it (3 of the 71 wires' lines of z 14 and more). 0: not asked.
        line_flank_ratio: a line of the second look that reaches its bar must be a ridge in the
            block means averaged along it (:func:`_ridge_in_mean`): a peak within a pixel of the
            line, whose contrast there is at least the difference between the two sides 3 px out
            over this. The look's response forgives flank differences of a few noise units in
            every block, and along the corner where a rope's or a cable's border meets the wall
            those add up over the height to a line that the mean across it does not show
            (docs/detector.md, "A ridge in the mean"): on photographed
            walls (seeds 15-19, 41-43, 768 frames) such lines made 4 of the 5 wrong lines and 6 of
            the 9 false detections, and those along a rope's or a cable's border had sides 4.02-4.77
            times the contrast apart; the wires' lines of z 9 and more there and on seed 44, 2.05
            at most, and on 1,024 twin frames 3.86 (a wire on a glare's ramp). ``None``: not asked
            (nor ``line_shoulder_ratio``).
        line_shoulder_ratio: and where the mean keeps falling away from the line on both sides
            from 2 to 4 px out, the smaller fall may be at most this times the contrast: the crown
            of a mound or trough several pixels wide (a round cable's body or its highlight, which
            the Laplacian kernel answers at its middle) is not a wire. Photographed walls: cables'
            middles at 1.39, 1.61 and 1.70; the wires' lines, 0.93 at most (twin: 0.88). ``None``:
            not asked.
        line_tolerance: the second look's ridge response forgives flank differences and steps up
            to this many robust standard deviations of the row's pixel-to-pixel steps (the votes'
            response forgives none, so that faint ridges in noise give no points at all).
        line_quarter_share: and no quarter of the height may hold more than this share of the
            line's sum, and at most one quarter may be against it: a wire answers along the height
            (fading, perhaps), a crack, a cable's end or a glare streak over part of it. Measured on
            480 rendered twin frames without a wire: the lines reaching ``line_z_min`` (rope gaps)
            put 0.94-1.0 of their sum in one quarter; fading wires that 0.65 rejected, 0.69-0.74.
        line_top_share: nor may the quarter of the height's bands (of 8 block rows) with the
            largest parts, wherever they are: a crack across a quarter's border.
        line_sign_changes: 1: the second look also tries every line with its sign changed once,
            at one of the 7 borders between eighths of the height, and takes the likelier of the
            two hypotheses (each in robust standard deviations of its own profile over the frame).
            Steel is specular: a wire can be brighter than the wall where it catches the light
            and darker lower down, and then its signed sum cancels. Off (0) by default: measured
            on cached twin and wall frames, it found 5 more of 436 twin wires (none lost) and the
            same wires on 448 photographed walls, but it also took a rope scene without a wire
            for one (LtoR session 3, z 51.4) in 1,920 twin frames without a wire, where one sign
            takes none of them (docs/detector.md, "A wire whose sign changes").
        line_changed_z_min: the bar for a line whose sign changes (with ``line_sign_changes=1``):
            it is one of 8 tried per x0, so noise reaches higher on it. Sharing ``line_z_min``'s
            14, two of 320 twin frames without a wire gave such a line at z 14.1 and 15.2; the
            wires it found reached 19.7 or more.
        line_noise_z_min: and the second look's line must stand this many robust standard
            deviations above the frame's lines when each line's sum is measured in units of its own
            noise (:func:`_line_noise`). The lines read the response between pixel columns in
            different ways, and a line read on pixel centres all the way down (a plumb line near
            the principal point) has up to 2.4x the noise of one read between them, so against one
            yardstick for all the lines, noise along pixel columns can reach ``line_z_min``: twin
            seed 2024, LtoL session 3, frame 51 has no wire and a noise line at z 14.9, noise z 3.7.
            8 was fixed before it was tried on frames, from white noise through the LtoL and RtoR
            cameras (60 frames each: no line above 6.6 and 7.4; the LtoR and RtoL cameras, measured
            after, 7.1 and 8.4, where a noise line would also need ``line_z_min``). On 3,264 cached
            twin and wall frames it removed one line (walls seed 10, z 14.0, noise z 4.6: a false
            detection, and a wrong line where the scene has its wire) and no wire (the lowest
            noise z of the 132 wires the look found: 8.4, a plumb wire near the principal point).
            It is the reported line's: where :func:`_placed_as_turned` moves the line, the turned
            line's. ``None``: not asked.
        line_side_lobe: with the blurred kernel, the line's response summed along it 2 px to its
            left and to its right (each band in the sign the line gave it), the larger of the two,
            may be at most this share of its sum on the line. The kernel's taps 2 px out are
            -1/2: it answers a line as thin as a wire with the opposite sign there, and summed
            along a straight line's whole length that stays so. A line whose answer spreads 2 px
            or more to a side along its length (a crack or a mortar joint that strays from
            straight, a structure that is not thin) fills the place with its own sign. Measured on
            the frames the votes miss (twin seeds 4242, 9, 90210, 2027 and 11-13; photographed
            walls seed 1): the wires' lines -0.13 to -0.6; the other lines that reach the bar and
            answer along the height as loosely as ``line_fading_top_share`` allows, -0.06 and up
            (0.27 for the one the stricter rules took, a line on a wall without a wire); the only
            ones below -0.1 put 0.94 or more of their sum in their strongest quarter of bands.
            A line that passes may fade along the height (``line_fading_top_share``); one that does
            not is not taken. ``None``: not asked, and no line may fade (the releases before).
        line_fading_top_share, line_fading_quarter_share: the along-the-height rules for a line
            that passes ``line_side_lobe``, instead of ``line_top_share`` and
            ``line_quarter_share``; two quarters may be against it instead of one, and its
            largest eighth of the height must be the first or the last. A wire lit from beyond
            one end of the frame fades toward the other: 5 of the development twin's wires
            (z 16-40) that the stricter rules rejected put 0.72-0.84 of their sum in their
            strongest quarter of bands and 0.71-0.88 in one quarter of the height, the top one;
            a line over a short
            stretch (the gap where two ropes nearly touch) 0.94-1.0, and its x at the middle row
            would be a guess. A line strongest between the ends that fades both ways is what a
            crack over part of the height does (a photographed wall of seed 12, scene 35: a line
            of z 17.5, side lobe -0.3, 0.79 and 0.76 of its sum, strongest below the middle). A
            thin straight line that only starts at an end (a line over the top 30 %,
            ``tests/test_plumb.py``) looks like a wire that fades out, and is taken for one.
        line_agreed_z_min, line_agreed_other_z_min: with both kernels (``line_kernel="both"``), a
            line with one sign all the way down needs only ``line_agreed_z_min`` instead of
            ``line_z_min`` where the other kernel's look also has a line within 1 px that passes
            its own rules (along the height, the strongest within the guard; in the blurred
            kernel thin, straight and narrow) and reaches ``line_agreed_other_z_min``. The
            kernels read a wire differently (the Laplacian its centre, the blurred kernel its
            two-pixel spread and the negative lobes beside it) and a wire passes both; the lines
            of frames without a wire that reach z 9-14 in one kernel (rope gaps, strands and
            shading, grain) fail the rules in the other. Measured with the bar at 9 for every
            line, on cached twin and wall frames whose votes found nothing: of the lines reported
            at z 9-14 on frames without a wire (5 twin, 6 photographed walls) or away from the
            wire (1 twin), one had the other kernel's agreement, a straight line along a rope on
            a wall of seed 1 (z 13.0); the wires gained had it at z 5.4-13.3 (docs/detector.md, "Both
            kernels at once"). ``None``: every line needs ``line_z_min`` (the releases before).
        line_agreed_noise_z_min: the noise check's bar (``line_noise_z_min``) for such a line, one
            the other kernel agrees with. On white noise through the four cameras a line reaches
            noise z 6.6-8.4 in one kernel (see ``line_noise_z_min``), but it must also pass both
            kernels' rules at z 9 and 5. Measured on the cached frames the votes miss (twin and
            photographed walls, 2,663 frames): the wires the bar of 8 rejected had the agreement
            and noise z 7.4-7.9 (six, all on photographed walls), the line nearest them without a
            wire 6.8 (a twin frame without one, seed 342, RtoR session 3). ``None``:
            ``line_noise_z_min`` for every line (the releases before).
        votes_confirm_z_max: a line of votes under this z must be confirmed by the second
            look's lines, also where ``line_z_min=None`` turns that look off (as ``wirenet
            detect``'s first pass over a sequence does): within 2 px of it a line that passes the
            rules of either kernel, or the blurred kernel's strongest line there thin (its side
            lobes negative) and the strongest within the guard, or a strong line seen along the
            height in both kernels (``votes_confirm_strong_z``). A line not confirmed goes to the
            second look, as a frame without votes does. On the cached twin and wall frames
            (3,456) the votes took 7 lines under z 14 that are not the wire (5 false detections,
            2 wrong lines) and 111 wires; the rule rejects all 7 and keeps every wire. On fresh
            sets (1,440 twin frames without a wire, three twins, walls, two sequences) it removed
            two false detections (seed 402; a frame of sequence seed 60221) and changed nothing
            else (docs/detector.md, "Faint lines of votes"). ``None``: every line of votes that reaches
            ``z_min`` is taken (the releases before).
        votes_confirm_strong_z, votes_confirm_strong_top_share: the confirmation's last clause:
            the strongest line within 2 px reaches ``votes_confirm_strong_z`` in one kernel, and
            in both kernels it is the strongest within the guard with at most
            ``votes_confirm_strong_top_share`` of its sum in its strongest quarter of bands. A
            bright wire whose light varies along it can fail every rule of the second look (twin
            seed 16180, RtoL session 4: lines of z 78-92, 0.73-0.85 of their sums in that quarter,
            positive side lobes) while the rope gaps that faint votes find put 0.95-1.0 there in at
            least one kernel (seeds 335, 364, 402, with lines of z 30-231). The share decides; the
            bar only asks for a line clearly there. It was 50 first, and a fresh sequence (seed
            57721, LtoR session 1, frame 27) lost a wire of votes z 11.8 whose lines reach z 40 and
            47.5, 0.78-0.85 of their sums in that quarter. ``inf``: no such clause.
        votes_span_support_max, votes_span_top_share: a line of votes at ``votes_confirm_z_max``
            or more (at any z where that is None) that fewer than ``votes_span_support_max`` of the
            height's blocks support is
            summed along the height as well; where the strongest second-look line within 2 px
            holds more than ``votes_span_top_share`` of its sum in its strongest quarter of bands
            in either kernel, it is a short structure and goes to the second look like a frame
            without votes. The votes count blocks with a point on the line, the share weighs them:
            the gap where two ropes nearly touch (twin seed 622, LtoR session 2, no wire) has
            points over enough of the height for the votes (z 19.5, support 0.17) and 1.00 of its
            sum in that quarter in both kernels; the 674 wires the votes find at z 14 or more on
            the cached twin and wall frames hold at most 0.91 (supports from 0.10). Checking
            only the sparse lines keeps the cost (both looks, about 0.3 s) to a tenth of the
            frames with a wire. ``None``: no check (the releases before).
        subpixel: how each ridge point's x is taken between pixels: ``"gaussian"``, the vertex of
            a parabola through the logarithms of its three background-subtracted values (see
            :func:`_gaussian_offset`), or ``"parabola"``, through the discrete Laplacian (the
            releases before; up to 0.2 px off for a wire plumb in the raw image, where every row
            puts it at the same sub-pixel phase). On twin-1-256, median error 0.012 -> 0.007 px.
        column_pattern_stripes, column_pattern_z: a camera's column fixed-pattern noise (every
            pixel column offset by its own fraction of a grey level, the same in every row, as
            column amplifiers and converters leave it) sums along a pixel column as a wire's
            contrast does, and near the principal point, where undistortion leaves a column
            straight, such a column is a plumb line. Each frame is checked for it
            (:func:`column_pattern`): the Laplacian across x of the blocks' mean over the top half
            and over the bottom half must agree on a column, both beyond ``column_pattern_z``
            robust deviations of their difference, in at least ``column_pattern_stripes`` of 40
            stripes of the width. A wire, a rope or a step bends with the distortion and stays on
            one pixel column in a stripe or two at most, so the pattern is a sensor's; where it is
            found, each column's offset is taken off every block before anything else. Measured
            (docs/detector.md, "Column fixed-pattern noise"): 1,264 twin and wall frames without
            such noise reach 7 stripes; with 0.35 grey levels of it before the JPEG, 35 or more;
            on the twin's 320 frames without a wire of ``bench/no_wire.py`` with 0.2 / 0.35 grey
            levels of it, 120 / 313 false detections without the check and 1 / 5 with it; where
            no pattern is found, the answers are those without the check. Each frame is checked
            for column gains as well (:func:`column_gain`: odd and even readout channels, or every
            column, scaled by its own factor; its halves' offsets differ where they are lit
            differently): the halves' Laplacians relative to each column's level must agree in
            sign on 70 % of the columns of ``column_pattern_stripes`` stripes; where found and no
            offsets are, or both are and the halves' values agree better relative to their levels
            than in grey levels, the blocks are divided by each half's gains. ``None``: neither.
        hot_pixel_min, hot_spot_min: a sensor's hot and dead pixels are filled in before the
            rows are averaged (:func:`row_blocks`): a pixel at least ``hot_pixel_min`` grey
            levels above all eight neighbours, or below them
            (:func:`~wirenet.ops.impulse_pixels.impulse_pixels`), takes the mean of the pixels
            above and below; a spot up to 3 px across, as a colour camera's demosaicing leaves a
            stuck site of its mosaic (a centre at least ``hot_spot_min`` above, or below, every
            pixel of the ring two pixels out, and 3 times that ring's range:
            :func:`~wirenet.ops.impulse_pixels.impulse_spots`), takes the line between the
            pixels two rows above and two below in each of its columns. Each stuck pixel is a
            thin bump in its row block, so thousands of them vote all over the frame and drown a
            faint wire's votes. Only frames that show them are filled: every 16th row (from row
            8) is checked first, and a frame where 2 or more are found there is filled (fewer
            than about 30 in a 4000 x 3000 frame are left: the twin's wires lost 1 of 125 to
            600). The 1,024 twin frames measured have none. ``None`` turns a test off
            (docs/detector.md, "Hot and dead pixels").
    """

    block_rows: int = 16
    guard: int = 3
    isolation: int = 8
    isolated_sides: int = 1
    halo: float = 0.05
    point_snr: float = 1.5
    saturation_snr: float = 6.0
    max_tilt: float = 0.035
    z_min: float = 8.0
    support_min: float = 0.05
    support_quarter_share: float = 0.9
    point_concentration: float = 0.8
    refine_halfwidth: float = 1.5
    segments: int = 8
    segment_saturation: float = 0.05
    window_z_min: float = 5.0
    window_support_min: float = 0.03
    line_z_min: float | None = 14.0
    line_tolerance: float = 3.0
    line_kernel: str = "both"
    line_narrowness: float = 0.3
    line_quarter_share: float = 0.8
    line_top_share: float = 0.7
    line_sign_changes: int = 0
    line_changed_z_min: float = 18.0
    subpixel: str = "gaussian"
    line_noise_z_min: float | None = 8.0
    line_side_lobe: float | None = -0.1
    line_flank_ratio: float | None = 4.0
    line_shoulder_ratio: float | None = 1.3
    line_fading_top_share: float = 0.85
    line_fading_quarter_share: float = 0.9
    line_agreed_z_min: float | None = 9.0
    line_agreed_other_z_min: float = 5.0
    line_agreed_noise_z_min: float | None = 7.0
    votes_confirm_z_max: float | None = 14.0
    votes_confirm_strong_z: float = 30.0
    votes_confirm_strong_top_share: float = 0.9
    votes_span_support_max: float | None = 0.3
    votes_span_top_share: float = 0.95
    column_pattern_stripes: int | None = 12
    column_pattern_z: float = 4.0
    hot_pixel_min: float | None = 60.0
    hot_spot_min: float | None = 30.0

    def __post_init__(self) -> None:
        if not 0 <= self.halo <= 1:
            raise ValueError(f"halo must be a share between 0 and 1, got {self.halo!r}")
        if self.subpixel not in ("gaussian", "parabola"):
            raise ValueError(f"subpixel must be 'gaussian' or 'parabola', got {self.subpixel!r}")
        if self.line_sign_changes not in (0, 1) or isinstance(self.line_sign_changes, bool):
            raise ValueError(f"line_sign_changes must be 0 or 1, got {self.line_sign_changes!r}")
        if self.line_kernel not in (*KERNEL_TAPS, "both"):
            raise ValueError(f"line_kernel must be one of {', '.join(map(repr, (*KERNEL_TAPS, 'both')))}, "
                             f"got {self.line_kernel!r}")
        if not 0 <= self.line_narrowness <= 1:
            raise ValueError(f"line_narrowness must be a share between 0 and 1, got {self.line_narrowness!r}")
        for name in ("line_flank_ratio", "line_shoulder_ratio"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not (
                    isinstance(value, (int, float)) and math.isfinite(value) and value > 0)):
                raise ValueError(f"{name} must be a finite number > 0 or None, got {value!r}")
        if self.line_side_lobe is not None and not -1 <= self.line_side_lobe <= 1:
            raise ValueError(f"line_side_lobe must be a share between -1 and 1 or None, got {self.line_side_lobe!r}")
        for name in ("line_fading_top_share", "line_fading_quarter_share"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must be a share in (0, 1], got {getattr(self, name)!r}")
        if self.line_agreed_z_min is not None and not math.isfinite(self.line_agreed_z_min):
            raise ValueError(f"line_agreed_z_min must be a finite z or None, got {self.line_agreed_z_min!r}")
        if self.line_agreed_noise_z_min is not None and not math.isfinite(self.line_agreed_noise_z_min):
            raise ValueError(f"line_agreed_noise_z_min must be a finite z or None, got {self.line_agreed_noise_z_min!r}")
        if self.votes_confirm_z_max is not None and not math.isfinite(self.votes_confirm_z_max):
            raise ValueError(f"votes_confirm_z_max must be a finite z or None, got {self.votes_confirm_z_max!r}")
        if math.isnan(self.votes_confirm_strong_z):
            raise ValueError(f"votes_confirm_strong_z must be a z (inf: no line is strong enough), "
                             f"got {self.votes_confirm_strong_z!r}")
        if not 0 < self.votes_confirm_strong_top_share <= 1:
            raise ValueError(f"votes_confirm_strong_top_share must be a share in (0, 1], "
                             f"got {self.votes_confirm_strong_top_share!r}")
        if self.votes_span_support_max is not None and not 0 < self.votes_span_support_max <= 1:
            raise ValueError(f"votes_span_support_max must be a share in (0, 1] or None, "
                             f"got {self.votes_span_support_max!r}")
        if not 0 < self.votes_span_top_share <= 1:
            raise ValueError(f"votes_span_top_share must be a share in (0, 1], got {self.votes_span_top_share!r}")
        if not math.isfinite(self.line_agreed_other_z_min):
            raise ValueError(f"line_agreed_other_z_min must be a finite z, got {self.line_agreed_other_z_min!r}")
        stripes = self.column_pattern_stripes
        if stripes is not None and (isinstance(stripes, bool) or not isinstance(stripes, int)
                                    or not 1 <= stripes <= _COLUMN_PATTERN_STRIPES):
            raise ValueError(f"column_pattern_stripes must be a count of stripes from 1 to {_COLUMN_PATTERN_STRIPES} "
                             f"or None, got {stripes!r}")
        if not (math.isfinite(self.column_pattern_z) and self.column_pattern_z > 0):
            raise ValueError(f"column_pattern_z must be a finite z > 0, got {self.column_pattern_z!r}")
        if self.hot_pixel_min is not None and (isinstance(self.hot_pixel_min, bool) or not (
                isinstance(self.hot_pixel_min, (int, float)) and math.isfinite(self.hot_pixel_min)
                and self.hot_pixel_min > 0)):
            raise ValueError(f"hot_pixel_min must be a finite number of grey levels > 0 or None, "
                             f"got {self.hot_pixel_min!r}")
        if self.hot_spot_min is not None and (isinstance(self.hot_spot_min, bool) or not (
                isinstance(self.hot_spot_min, (int, float)) and math.isfinite(self.hot_spot_min)
                and self.hot_spot_min > 0)):
            raise ValueError(f"hot_spot_min must be a finite number of grey levels > 0 or None, "
                             f"got {self.hot_spot_min!r}")


@lru_cache(maxsize=16)
def _block_coordinates(camera: CameraModel | None, height: int, width: int, block: int) -> tuple[np.ndarray, ...]:
    """Undistorted (u, v) of each block centre at integer columns, and their x-derivatives.

    The exact inverse is evaluated every 4th column and interpolated linearly in between: at
    most 0.002 px from the exact map over the whole 4000 x 3000 frame of C1 (the strongest
    distortion of Table II), and the first frame of a camera 4x cheaper.
    """
    rows = (np.arange(height // block) + 0.5) * block - 0.5
    columns = np.arange(width, dtype=np.float64)
    if camera is None:
        uu, vv = np.meshgrid(columns, rows)
    else:
        coarse = np.unique(np.append(np.arange(0, width, 4), width - 1)).astype(np.float64)
        cv, cu = np.meshgrid(rows, coarse, indexing="ij")
        cuu, cvv = camera.undistort_pixels(cu, cv)
        uu = np.stack([np.interp(columns, coarse, r) for r in cuu])
        vv = np.stack([np.interp(columns, coarse, r) for r in cvv])
    duu = np.gradient(uu, axis=1) if width > 1 else np.ones_like(uu)
    dvv = np.gradient(vv, axis=1) if width > 1 else np.zeros_like(vv)
    return uu, vv, duu, dvv


def plumb_line(images: torch.Tensor, camera: CameraModel | None = None, *,
               params: PlumbParams = PlumbParams()) -> dict[str, torch.Tensor]:
    """Find one thin, near-vertical straight line per image.

    Args:
        images: ``(B, 1, H, W)`` raw (distorted) images on the 0-255 scale, uint8 or floating.
        camera: the images' camera (matched to their size with :meth:`CameraModel.for_image`);
            ``None`` for images without distortion.
        params: see :class:`PlumbParams`.

    Returns:
        A dict of ``(B,)`` tensors: ``x`` (at the middle row of the undistorted frame; NaN where
        nothing was found), ``tilt`` (dx/dy), ``z`` (the line's votes in standard deviations of
        the profile), ``support`` (fraction of blocks with a ridge point on the line) and
        ``found`` (bool), and ``line_z``, the second look's z (NaN where it did not run: the votes
        found the wire, a window was given, or ``params.line_z_min`` is ``None``); where the second
        look found the wire, ``z`` is its z. ``x`` carries gradients to floating ``images``.

    Notes:
        Votes go to lines ``x = x0 + t (v - (H - 1) / 2)`` in the undistorted frame, on a grid of
        1-px ``x0`` bins (each vote split between the two nearest) and tilts ``t`` spaced so that
        a line moves by at most half a pixel at the top and bottom rows.

    Example:
        >>> image = torch.full((1, 1, 300, 400), 120.0) + torch.randn(1, 1, 300, 400)
        >>> image[..., 211] += 12.0
        >>> out = plumb_line(image)
        >>> bool(out["found"][0]), round(float(out["x"][0]))
        (True, 211)
    """
    check_image_batch(images, "images")
    return plumb_line_from_blocks(row_blocks(images, params=params), height=images.shape[-2], camera=camera,
                                  params=params)


def _row_median(x: torch.Tensor) -> torch.Tensor:
    """``x.median(dim=1).values`` of a ``(B, N)`` tensor (the lower median).

    On the CPU, for float32 and float64 without gradients and NaNs, it is NumPy's selection
    instead: the same element, about five times faster than ``torch.median`` on the detector's
    750 k values per image.
    """
    if (x.device.type != "cpu" or x.dtype not in (torch.float32, torch.float64) or x.requires_grad
            or x.shape[1] == 0 or bool(torch.isnan(x).any())):
        return x.median(dim=1).values
    k = (x.shape[1] - 1) // 2
    return torch.from_numpy(np.partition(x.numpy(), k, axis=1)[:, k].copy())


def _block_size(width: int, params: PlumbParams) -> int:
    return max(1, round(params.block_rows * width / 4000))


def _isolation(width: int, params: PlumbParams) -> int:
    return max(params.guard + 1, round(params.isolation * width / 4000)) if params.isolation else 0


def _ridge_response(means: torch.Tensor, params: PlumbParams, *, tolerance=0.0, signed: bool = False,
                    kernel: str = "laplace") -> torch.Tensor:
    """:func:`~wirenet.ops.thin_ridge.thin_ridge` of row blocks with the detector's guard and isolation."""
    isolation = _isolation(means.shape[-1], params)
    # one quiet side only where the surround is 3 px or more: narrower, it adds clutter and no wires
    sides = params.isolated_sides if isolation - params.guard >= 3 else 2
    return thin_ridge(means, guard=params.guard, isolation=isolation, isolated_sides=sides,
                      halo=params.halo if sides == 1 else 0.0, tolerance=tolerance, signed=signed, kernel=kernel)


def row_blocks(images: torch.Tensor, *, params: PlumbParams = PlumbParams()) -> torch.Tensor:
    """The detector's first stage: rows averaged in blocks of ``params.block_rows`` (scaled to the width).

    The wire is plumb, so averaging along the rows leaves it untouched and lowers the noise by the
    square root of the block height; the data shrinks by the same factor, which is why a batch
    run does this where the image is decoded (see :mod:`wirenet.detect`).

    Args:
        images: ``(B, 1, H, W)``, uint8 or floating.

    Hot and dead pixels and spots are filled in first, in the frames that show them
    (``params.hot_pixel_min``, ``params.hot_spot_min``).

    Returns:
        ``(B, 1, H // block, W)`` float32 (floating input keeps its dtype and its gradients); the
        rows below the last whole block are dropped. For uint8 input the sums are exact integers,
        so the result equals ``images.float()`` averaged the same way, bit for bit.

    Example:
        >>> row_blocks(torch.full((1, 1, 3000, 4000), 7, dtype=torch.uint8)).shape
        torch.Size([1, 1, 187, 4000])
    """
    check_image_batch(images, "images")
    batch, _, height, width = images.shape
    block = _block_size(width, params)
    blocks = height // block
    if blocks < 2 or width <= 2 * params.guard + 2:
        raise ValueError(f"images of {width} x {height} are too small for the plumb-line detector")
    rows = images[:, :, :blocks * block].reshape(batch, 1, blocks, block, width)
    if images.is_floating_point():
        means = rows.mean(dim=3)
    elif images.dtype != torch.uint8:
        means = rows.float().mean(dim=3)
    else:
        # integer sums row by row instead of a float copy of the whole image: 4x less memory traffic
        total = rows[:, :, :, 0].to(torch.int16 if block <= 128 else torch.int32)
        for r in range(1, block):
            total += rows[:, :, :, r]
        means = total.float() / block
    if params.hot_pixel_min is None and params.hot_spot_min is None:
        return means
    # spots centred up to row blocks * block change the last block's rows: their test reads 2 rows below
    frames, change = _impulse_changes(images[:, :, :min(height, blocks * block + 3)], means.dtype, block, blocks,
                                      params)
    if frames.numel() == 0:
        return means
    # the sums with the changes added, then divided: the blocks of the repaired image to the bit
    sums = total[frames].to(means.dtype) if images.dtype == torch.uint8 else rows[frames].to(means.dtype).sum(dim=3)
    return means.index_copy(0, frames, (sums + change) / block)


def _impulse_changes(images: torch.Tensor, dtype: torch.dtype, block: int, blocks: int,
                     params: PlumbParams) -> tuple[torch.Tensor, torch.Tensor]:
    """The frames that show hot or dead pixels or spots, and what filling them changes their blocks' sums by.

    ``images`` holds the rows the ``blocks`` blocks average and the rows below them that the tests
    read. Returns ``(F,)`` frame indices and ``(F, 1, blocks, W)`` changes
    (:func:`~wirenet.ops.impulse_pixels.fill_impulse_pixels`'s fills).
    """
    batch, _, height, width = images.shape
    tests = dict(single_min=params.hot_pixel_min, spot_min=params.hot_spot_min, spread=_HOT_SPOT_SPREAD)
    sampled = torch.arange(_IMPULSE_SAMPLE_FIRST, height - 1, _IMPULSE_SAMPLE_STEP, device=images.device)
    positions, _ = _find(images.detach(), sampled, **tests)
    shown = torch.bincount(positions // (height * width), minlength=batch) >= _IMPULSE_SAMPLE_MIN
    frames = shown.nonzero()[:, 0]
    change = torch.zeros((frames.numel(), 1, blocks, width), dtype=dtype, device=images.device)
    if frames.numel() == 0:
        return frames, change
    chosen = images if frames.numel() == batch else images[frames]
    positions, codes = _find(chosen.detach(), torch.arange(1, height - 1, device=images.device), **tests)
    ids, values = _fill_values(chosen, positions, codes, dtype)
    row = ids // width % height
    inside = row < blocks * block
    ids, values, row = ids[inside], values[inside], row[inside]
    frame = ids // (height * width)
    change.index_put_((frame, torch.zeros_like(frame), row // block, ids % width),
                      values - chosen.reshape(-1)[ids].to(dtype), accumulate=True)
    return frames, change


def column_pattern(means: torch.Tensor, *, params: PlumbParams = PlumbParams()) -> torch.Tensor:
    """A sensor's column fixed-pattern noise in row blocks: each column's offset, or zeros where a frame shows none.

    Column amplifiers and converters give every pixel column of a sensor its own small offset, the
    same in every row. Summed along a column over the height, as the detector sums a wire's
    contrast, a fraction of a grey level of it stands out like a faint wire, and near the principal
    point, where undistortion leaves a pixel column straight, the column is a plumb line. Scene
    structure does not do that across the frame: a wire, a rope or a step that is plumb in the world
    bends with the distortion, so it stays on one pixel column in a stripe or two near the
    principal point at most.

    Args:
        means: ``(B, 1, Hb, W)`` row blocks (:func:`row_blocks`), two rows of blocks or more.
        params: ``column_pattern_stripes`` and ``column_pattern_z`` (see :class:`PlumbParams`).

    Returns:
        ``(B, W)`` in ``means``' floating dtype, without gradients: the offset to take off each
        column of every block, zeros for a frame in which no pattern is found (and for every frame
        when ``params.column_pattern_stripes`` is ``None``).

    Notes:
        Found: the Laplacian across x (``L = p - (p_left + p_right) / 2``) of the blocks' mean over
        the top half and over the bottom half agree on a column (the same sign, both beyond
        ``column_pattern_z`` times the robust standard deviation of their difference over the
        columns where they are not both 0, divided by the square root of 2) in at least
        ``column_pattern_stripes`` of 40 stripes of the width.

        The offset, from each half of the height: the mean of the middle half of each column's
        blocks there (so a wire that crosses the column over less than a quarter of them does
        not enter it), less a 3-px Gaussian of those means across x (what is left of the pattern
        is too smooth for the detector's kernels, which read 1-8 px); then of the two halves'
        values the one nearer zero where they have the same sign, else zero; and zero where
        that exceeds both four times the median offset of the columns that showed the pattern
        and 4.5 robust standard deviations of all the offsets. A sensor's offset is the
        same in both halves and like the other columns'; the border or the gap of a rope that
        stays near one column (near the principal point) changes along the height or stands
        out, and taking its mean off every block would draw a line of its own there. A wire
        that stays on one pixel column over more than a quarter of the height, in a frame with
        such noise, is taken off with the pattern if it is as faint as the pattern's offsets:
        the frame cannot tell the two apart there.

    Example:
        >>> means = 100 + torch.randn(1, 1, 200, 800) * 0.2
        >>> means += torch.randn(800) * 0.5  # every column offset, the same in every row
        >>> offsets = column_pattern(means)
        >>> bool(offsets.abs().amax() > 0), float((means - offsets[:, None, None]).mean(dim=2).std()) < 0.2
        (True, True)
    """
    check_image_batch(means, "means")
    batch, _, blocks, width = means.shape
    dtype = means.dtype if means.is_floating_point() else torch.float32
    offsets = torch.zeros(batch, width, dtype=dtype, device=means.device)
    if params.column_pattern_stripes is None or blocks < 2 or width < 3:
        return offsets
    with torch.no_grad():
        y = means[:, 0].detach().to(dtype)
        half = blocks // 2
        top, bottom = (_across_laplacian(part.mean(dim=1)) for part in (y[:, :half], y[:, half:2 * half]))
        found, agreed = _pattern_shown(top, bottom, params)
        if bool(found.any()):
            # each half's level of every column (its middle half of blocks), its fine-scale part
            halves = [_middle_mean(part[found]) for part in (y[:, :half], y[:, half:])]
            upper, lower = (level - _gaussian_across(level, _COLUMN_PATTERN_SMOOTHING) for level in halves)
            offsets[found] = _pattern_value(upper, lower, agreed[found])
    return offsets


def column_gain(means: torch.Tensor, *, params: PlumbParams = PlumbParams()) -> torch.Tensor:
    """A sensor's column gain pattern in row blocks: each column's gain less 1, or zeros where a frame shows none.

    Some sensors read their odd and even columns (or every column) through amplifiers of slightly
    different gain: each column is then scaled by its own factor, so its offset from its
    neighbours grows with the light on it. Near the principal point such a column is as much a
    plumb line as an offset one is (:func:`column_pattern`), but where the top of the frame is lit
    and the bottom is not, the two halves' offsets differ and :func:`column_pattern` does not find
    the pattern; relative to each column's level, the halves agree.

    Args:
        means: ``(B, 1, Hb, W)`` row blocks (:func:`row_blocks`), two rows of blocks or more.
        params: ``column_pattern_stripes`` (see :class:`PlumbParams`), as for :func:`column_pattern`.

    Returns:
        ``(B, Hb, W)`` in ``means``' floating dtype, without gradients: ``g``, each block's gain
        less 1 (the blocks divided by ``1 + g`` have none; the top half's blocks share one value per
        column, the bottom half's another), zeros for a frame in which no pattern is found (and
        for every frame when ``params.column_pattern_stripes`` is ``None``; where no frame of the
        batch shows one, a read-only view of one row of zeros).

    Notes:
        Each half's mean profile is divided by its 3-px Gaussian across x (its level; columns
        darker than 2 grey levels there are left out). Found: the Laplacians across x of the two
        halves' relative profiles have the same sign on 70 % or more of the columns of at least
        ``column_pattern_stripes`` of 40 stripes of the width (noise and texture: about half; in
        1,264 twin and wall frames without such a pattern, one stripe at most reached 70 %). A
        share of signs, not a size: a JPEG keeps a pattern on every column unevenly, more in one
        half than in the other, which leaves :func:`column_pattern`'s test (sizes beyond the
        spread of the halves' difference) short of it. Each half's ``g`` per column: the mean of
        its middle half of blocks relative to its 3-px Gaussian, less 1, and zero where that stands
        far beyond the values of the columns that agreed (:func:`column_pattern`'s limit). Each
        half keeps its own: where a JPEG rounded the pattern away over a stretch of one half's
        columns, the smaller of the two halves' values would leave the other's as a line.

        The detector divides the gains out where :func:`column_pattern` finds no offsets, and
        where it finds them too but the two halves' fine-scale values agree better relative to
        their columns' levels than in grey levels (a strong gain pattern in a frame lit evenly
        enough passes the offsets' test as well; an offset stays the same whatever the light).

    Example:
        >>> light = torch.linspace(40, 160, 200)[:, None]  # the top dark, the bottom lit
        >>> odd_even = 1 + 0.01 * (-1) ** torch.arange(800)  # odd and even columns' gains 1 -+ 0.01
        >>> means = (light + torch.randn(1, 1, 200, 800) * 0.2) * odd_even
        >>> gains = column_gain(means)
        >>> gains.shape, float((means[0, 0] / (1 + gains[0])).mean(dim=0).diff().abs().mean()) < 0.05
        (torch.Size([1, 200, 800]), True)
    """
    check_image_batch(means, "means")
    batch, _, blocks, width = means.shape
    dtype = means.dtype if means.is_floating_point() else torch.float32
    # no pattern: zeros as a view of one row, so that the check costs no 3 MB of zeros per frame
    none = torch.zeros(batch, 1, width, dtype=dtype, device=means.device).expand(batch, blocks, width)
    if params.column_pattern_stripes is None or blocks < 2 or width < 3:
        return none
    with torch.no_grad():
        y = means[:, 0].detach().to(dtype)
        half = blocks // 2
        top, bottom = (_across_laplacian(_relative(part.mean(dim=1))) for part in (y[:, :half], y[:, half:2 * half]))
        # the share of each stripe's columns on which the halves agree in sign: a half of them
        # for noise and texture (the two halves are different parts of the wall), nearly all for
        # a pattern on every column, however unevenly a JPEG has kept it in the two halves
        both = (top != 0) & (bottom != 0)
        agreed = (torch.sign(top) == torch.sign(bottom)) & both
        stripes = min(_COLUMN_PATTERN_STRIPES, width)
        step = width // stripes
        share = (agreed[:, :stripes * step].reshape(batch, stripes, step).sum(dim=2)
                 / both[:, :stripes * step].reshape(batch, stripes, step).sum(dim=2).clamp_min(1))
        found = (share >= _COLUMN_GAIN_AGREEMENT).sum(dim=1) >= params.column_pattern_stripes
        if not bool(found.any()):
            return none
        gains = torch.zeros(batch, blocks, width, dtype=dtype, device=means.device)
        # each half its own gains: a JPEG keeps the pattern over a stretch of columns in one half
        # and rounds it away in the other, and the smaller of the two would leave a line there
        upper, lower = (_limited(_relative(_middle_mean(part[found])), agreed[found])
                        for part in (y[:, :half], y[:, half:]))
        gains[found] = torch.cat([upper[:, None].expand(-1, half, -1),
                                  lower[:, None].expand(-1, blocks - half, -1)], dim=1)
    return gains


def _gains_fit_better(means: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """Whether each of ``frames`` (``(B,)`` bool) of ``means`` ``(B, 1, Hb, W)`` holds a column pattern
    that gains tell better than offsets: its two halves' fine-scale column values (the middle half
    of each half's blocks less their 3-px Gaussian across x) agree more closely relative to each
    column's level than in grey levels, by a margin (``_COLUMN_GAIN_FIT``). An offset is the same
    in both halves whatever their light; a gain's grows with it."""
    chosen = torch.zeros_like(frames)
    y = means[frames, 0].detach()
    y = y if y.dtype == torch.float64 else y.float()
    half = y.shape[1] // 2
    fine, relative = [], []
    for part in (y[:, :half], y[:, half:]):
        level = _middle_mean(part)
        smooth = _gaussian_across(level, _COLUMN_PATTERN_SMOOTHING)
        fine.append(level - smooth)
        relative.append((level - smooth) / smooth.clamp_min(_COLUMN_GAIN_DARK))

    def mismatch(upper: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:  # (N,): median |u - v| / (|u| + |v|)
        total = upper.abs() + lower.abs()
        share = torch.where(total > 0, (upper - lower).abs() / torch.where(total > 0, total, 1), torch.nan)
        return share.nanmedian(dim=1).values

    chosen[frames] = mismatch(*relative) < _COLUMN_GAIN_FIT * mismatch(*fine)
    return chosen


def _relative(profile: torch.Tensor) -> torch.Tensor:
    """``(B, W)`` profiles divided by their 3-px Gaussian across x, less 1; 0 where that is under 2 grey levels."""
    level = _gaussian_across(profile, _COLUMN_PATTERN_SMOOTHING)
    lit = level >= _COLUMN_GAIN_DARK
    return torch.where(lit, profile / torch.where(lit, level, torch.ones_like(level)) - 1, torch.zeros_like(level))


def _pattern_shown(top: torch.Tensor, bottom: torch.Tensor, params: PlumbParams) -> tuple[torch.Tensor, torch.Tensor]:
    """Whether the halves' Laplacians ``(B, W)`` agree on a column in enough stripes: ``found (B,)``
    and ``agreed (B, W)``."""
    batch, width = top.shape
    # each half's own noise, over the columns that have any (not a stretch clipped to black)
    difference = torch.where((top != 0) | (bottom != 0), top - bottom, torch.nan)
    deviation = (difference - difference.nanmedian(dim=1, keepdim=True).values).abs()
    spread = 1.4826 * deviation.nanmedian(dim=1).values.nan_to_num(0.0) / math.sqrt(2)
    bar = params.column_pattern_z * spread.clamp_min(torch.finfo(top.dtype).tiny)[:, None]
    agreed = (torch.sign(top) == torch.sign(bottom)) & (top.abs() > bar) & (bottom.abs() > bar)
    stripes = min(_COLUMN_PATTERN_STRIPES, width)
    step = width // stripes
    shown = agreed[:, :stripes * step].reshape(batch, stripes, step).any(dim=2).sum(dim=1)
    return shown >= params.column_pattern_stripes, agreed


def _pattern_value(upper: torch.Tensor, lower: torch.Tensor, agreed: torch.Tensor) -> torch.Tensor:
    """Each column's pattern from the two halves' fine-scale values ``(B, W)``: of the two the one
    nearer zero where they agree in sign (a sensor's pattern is the same in both, a rope's or a
    step's border near the principal point is not), else zero; and zero where that stands far beyond
    the values of the columns that showed the pattern (``agreed``)."""
    agree = torch.sign(upper) == torch.sign(lower)
    value = torch.where(agree, torch.sign(upper) * torch.minimum(upper.abs(), lower.abs()), torch.zeros_like(upper))
    return _limited(value, agreed)


def _limited(value: torch.Tensor, agreed: torch.Tensor) -> torch.Tensor:
    """``value`` ``(B, W)``, zero where it stands far beyond the values of the columns that showed the
    pattern (``agreed``)."""
    # a value far beyond those of the columns that showed the pattern is a structure's (a rope's
    # border or gap that stays on one column near the principal point): left in place (after a
    # JPEG most columns' values are rounded away and those that showed it are the pattern;
    # without one, the pattern is on every column, and its spread tells)
    shown_level = torch.where(agreed, value.abs(), torch.nan).nanmedian(dim=1, keepdim=True).values
    spread_level = 1.4826 * value.abs().median(dim=1, keepdim=True).values
    limit = torch.maximum(_COLUMN_PATTERN_LIMIT * shown_level, _COLUMN_PATTERN_SPREAD_LIMIT * spread_level)
    return torch.where(value.abs() <= limit, value, torch.zeros_like(value))


def _middle_mean(blocks: torch.Tensor) -> torch.Tensor:
    """The mean of the middle half of each column's values, ``(B, N, W) -> (B, W)``: a wire that
    crosses the column over under a quarter of them does not enter it.

    On the CPU it is NumPy's selection (the same values, summed in another order: within float
    round-off of the sort), twice as fast as sorting every column.
    """
    count = blocks.shape[1]
    quarter = count // 4
    columns = blocks.transpose(1, 2)
    if blocks.device.type == "cpu" and not blocks.requires_grad and count > 1:
        chosen = np.partition(columns.contiguous().numpy(), [quarter, count - quarter - 1], axis=-1)
        middle = chosen[..., quarter:count - quarter].mean(axis=-1, dtype=np.float64)
        return torch.from_numpy(middle).to(blocks.dtype)
    return columns.sort(dim=-1).values[..., quarter:count - quarter].mean(dim=-1)


def _across_laplacian(profile: torch.Tensor) -> torch.Tensor:
    """``p - (p_left + p_right) / 2`` of ``(B, W)`` profiles, the ends repeated."""
    padded = torch.nn.functional.pad(profile[:, None], (1, 1), mode="replicate")[:, 0]
    return profile - 0.5 * (padded[:, :-2] + padded[:, 2:])


def _gaussian_across(profile: torch.Tensor, sigma: float) -> torch.Tensor:
    """``(B, W)`` profiles smoothed by a Gaussian of ``sigma`` pixels across x, the ends repeated."""
    reach = math.ceil(4 * sigma)
    taps = torch.arange(-reach, reach + 1, dtype=profile.dtype, device=profile.device)
    kernel = torch.exp(-0.5 * (taps / sigma) ** 2)
    kernel = kernel / kernel.sum()
    padded = torch.nn.functional.pad(profile[:, None], (reach, reach), mode="replicate")
    return torch.nn.functional.conv1d(padded, kernel.view(1, 1, -1))[:, 0]


def plumb_line_from_blocks(means: torch.Tensor, *, height: int, camera: CameraModel | None = None,
                           params: PlumbParams = PlumbParams(),
                           window: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """:func:`plumb_line` after :func:`row_blocks`: ``means`` is its ``(B, 1, Hb, W)`` output for images ``height`` rows high.

    ``window``: an optional ``(B, 2)`` tensor of ``[low, high]`` x ranges (middle row of the
    undistorted frame; NaN for none): the line is then looked for only there, and, being told where
    to look, it needs only ``params.window_z_min`` standard deviations (the chance that noise
    reaches a level within a few pixels is that much smaller than anywhere in the frame).
    """
    check_image_batch(means, "means")
    batch, _, blocks, width = means.shape
    if window is not None:
        window = torch.as_tensor(window, dtype=torch.float32)
        if window.shape != (batch, 2):
            raise ValueError(f"window must have shape ({batch}, 2), got {tuple(window.shape)}")
    block = _block_size(width, params)
    if height // block != blocks:
        raise ValueError(f"means holds {blocks} rows of blocks, but images {height} rows high give "
                         f"{height // block} blocks of {block} rows")
    if camera is not None:
        camera = camera.for_image(width, height)
    device = means.device
    y = means if means.is_floating_point() else means.float()
    offsets = column_pattern(y, params=params)  # a sensor's column noise, where a frame shows it
    # or its column gains, which column_pattern misses where the halves are lit unevenly
    gains = column_gain(y, params=params)
    if bool(gains.any()):
        both = offsets.any(dim=1) & gains.flatten(1).any(dim=1)
        if bool(both.any()):  # a strong gain pattern shows as offsets too: taken as what fits it
            offsets[both & _gains_fit_better(y, both)] = 0
        gains = torch.where(offsets.any(dim=1)[:, None, None], torch.zeros_like(gains), gains)
        y = y / (1 + gains[:, None])
    if bool(offsets.any()):
        y = y - offsets[:, None, None, :]

    response = _ridge_response(y, params)[:, 0]  # (B, Hb, W)
    laplace = torch.zeros_like(y[:, 0])
    laplace[..., 1:-1] = y[:, 0, :, 1:-1] - 0.5 * (y[:, 0, :, :-2] + y[:, 0, :, 2:])
    # the frame's noise in L: a robust scale over all of it (the wire is a negligible share)
    noise = 1.4826 * _row_median(laplace[..., 1:-1].abs().flatten(1)).clamp_min(1e-3)  # (B,)

    # one point per ridge across x: the local maximum of the response, above the noise
    left = torch.nn.functional.pad(response, (1, 0))[..., :-1]
    right = torch.nn.functional.pad(response, (0, 1))[..., 1:]
    keep = (response > left) & (response >= right) & (response > params.point_snr * noise[:, None, None])
    b, row, col = torch.nonzero(keep, as_tuple=True)

    # sub-pixel x of each point, in the polarity of its centre
    sign = torch.sign(laplace[b, row, col])
    if params.subpixel == "gaussian":
        delta = _gaussian_offset(y[:, 0], b, row, col, sign, params.guard)
    else:  # a parabola through L
        lm, lc, lp = (laplace[b, row, (col + k).clamp(0, width - 1)] * sign for k in (-1, 0, 1))
        curvature = lm - 2 * lc + lp
        delta = torch.where(curvature < 0, 0.5 * (lm - lp) / curvature.clamp_max(-1e-6), torch.zeros_like(lc))
    delta = delta.clamp(-0.5, 0.5)
    weight = torch.tanh(response[b, row, col] / (params.saturation_snr * noise[b]))

    uu, vv, duu, dvv = (torch.as_tensor(a, dtype=torch.float32, device=device)
                        for a in _block_coordinates(camera, height, width, block))
    u = uu[row, col] + delta * duu[row, col]
    v = vv[row, col] + delta * dvv[row, col]
    y_mid = (height - 1) / 2

    # votes on (tilt, x0): tilt steps move a line by half a pixel at the frame's top and bottom
    steps = max(1, math.ceil(params.max_tilt * (height / 2) / 0.5))
    tilts = torch.linspace(-params.max_tilt, params.max_tilt, 2 * steps + 1, device=device)
    pad = math.ceil(params.max_tilt * height) + 2
    bins = width + 2 * pad
    segments = max(1, min(params.segments, blocks))
    segment = row * segments // blocks
    saturation = params.segment_saturation * blocks / segments
    scores = _vote_scores(b, segment, u, v, weight, tilts, batch=batch, segments=segments, bins=bins, pad=pad,
                          y_mid=y_mid, saturation=saturation)

    profile, best_tilt = scores.max(dim=1)  # (B, bins)
    profile[:, :pad] = 0  # the wire crosses the middle row inside the frame
    profile[:, pad + width:] = 0
    z_min = torch.full((batch,), params.z_min, device=device)
    support_min = torch.full((batch,), params.support_min, device=device)
    search = profile
    if window is not None:
        window = window.to(device)
        bounded = ~torch.isnan(window).any(dim=1)
        offsets = torch.arange(bins, device=device)[None, :] - pad
        outside = (offsets < window[:, :1].floor()) | (offsets > window[:, 1:].ceil())
        search = torch.where(bounded[:, None] & outside, torch.full_like(profile, -1.0), profile)
        z_min = torch.where(bounded, torch.full_like(z_min, params.window_z_min), z_min)
        support_min = torch.where(bounded, torch.full_like(support_min, params.window_support_min), support_min)
    peak_value, peak_bin = search.max(dim=1)
    offsets = torch.arange(bins, device=device)[None, :]
    away = (offsets - peak_bin[:, None]).abs() > 10  # the rest of the profile, the line's surroundings excluded
    rest_mean = (profile * away).sum(1) / away.sum(1).clamp_min(1)
    rest_var = (((profile - rest_mean[:, None]) ** 2) * away).sum(1) / away.sum(1).clamp_min(1)
    z = (peak_value - rest_mean) / rest_var.sqrt().clamp_min(1e-6)

    tilt0 = tilts[best_tilt.gather(1, peak_bin[:, None])[:, 0]]
    x_line = peak_bin.to(torch.float32) - pad
    # centroid of the peak's three bins: the sub-bin start of the refinement
    near = torch.stack([profile.gather(1, (peak_bin + k).clamp(0, bins - 1)[:, None])[:, 0] for k in (-1, 0, 1)], 1)
    x_line = x_line + (near[:, 2] - near[:, 0]) / near.sum(1).clamp_min(1e-6)

    xs, ts, support, share, concentration = [], [], [], [], []
    for image in range(batch):
        mine = b == image
        xi, ti, si, qi, ci = _refine(u[mine], v[mine] - y_mid, weight[mine], row[mine], x_line[image],
                                     tilt0[image], params.refine_halfwidth, blocks)
        xs.append(xi)
        ts.append(ti)
        support.append(si)
        share.append(qi)
        concentration.append(ci)
    x_mid = torch.stack(xs)
    tilt = torch.stack(ts)
    support_t = torch.stack(support)
    straight = torch.stack(concentration) >= params.point_concentration
    if window is not None:
        straight |= bounded  # told where to look: a faint wire's few points there scatter more
    found = ((z >= z_min) & (support_t >= support_min) & (torch.stack(share) <= params.support_quarter_share)
             & straight & torch.isfinite(x_mid))
    looked: list[tuple[torch.Tensor, list[dict]]] = []  # the frames the checks below look at, and their looks
    if params.votes_confirm_z_max is not None:
        # A faint line of votes is near what a rope's edge or a stretch of grain gives; the wire's
        # line there is what the second look takes for one (docs/detector.md, "Faint lines of votes").
        faint = found & (z < params.votes_confirm_z_max)
        if window is not None:
            faint &= ~bounded  # told where to look
        if bool(faint.any()):
            found = found.clone()
            states = _both_looks(y[faint], height, camera, params, block)
            found[faint] = _confirmed_by_looks(states, params, x_mid[faint])
            looked.append((torch.nonzero(faint, as_tuple=True)[0], states))
    if params.votes_span_support_max is not None:
        # A strong line of votes from few blocks may be a short structure whose points line up
        # (the gap where two ropes nearly touch): its sum along the height then sits in a quarter
        # of the bands, where a wire's spreads (docs/detector.md, "Sparse lines of votes").
        sparse = found & (support_t < params.votes_span_support_max)
        if params.votes_confirm_z_max is not None:
            sparse &= z >= params.votes_confirm_z_max  # the fainter ones were confirmed above
        if window is not None:
            sparse &= ~bounded  # told where to look
        if bool(sparse.any()):
            found = found.clone()
            states = _both_looks(y[sparse], height, camera, params, block)
            found[sparse] = ~_short_along_height(states, params, x_mid[sparse])
            looked.append((torch.nonzero(sparse, as_tuple=True)[0], states))
    again = ~found
    if window is not None:
        again &= ~bounded  # a windowed look has its own, lower threshold
    line_z = torch.full_like(z, float("nan"))
    if params.line_z_min is not None and bool(again.any()):
        index = torch.nonzero(again, as_tuple=True)[0]
        look = _second_look_reusing(y, index, looked, height, camera, params, block)
        hit = look["found"]
        x_mid, tilt, z = x_mid.clone(), tilt.clone(), z.clone()
        x_mid[index] = torch.where(hit, look["x"], x_mid[index])
        tilt[index] = torch.where(hit, look["tilt"], tilt[index])
        z[index] = torch.where(hit, look["z"], z[index])
        line_z[index] = look["z"].to(line_z.dtype)
        found = found.clone()
        found[index] = hit
    return {"x": torch.where(found, x_mid, torch.full_like(x_mid, float("nan"))), "tilt": tilt, "z": z,
            "support": support_t, "found": found, "line_z": line_z}


def _vote_scores(b: torch.Tensor, segment: torch.Tensor, u: torch.Tensor, v: torch.Tensor, weight: torch.Tensor,
                 tilts: torch.Tensor, *, batch: int, segments: int, bins: int, pad: int, y_mid: float,
                 saturation: float) -> torch.Tensor:
    """``(B, T, bins)``: the votes of the points ``(N,)`` (image ``b``, height band ``segment``,
    undistorted ``u``, ``v``, ``weight``; in ``torch.nonzero``'s order) for the lines ``x0 + t (v -
    y_mid)`` at ``tilts`` ``(T,)`` and ``x0`` bins offset by ``pad``, each point's vote split
    between the two nearest bins, saturated per band (``tanh(votes / saturation)``) and summed
    over the ``segments`` bands.

    For float32 CPU tensors without autograd, wirenet's C++ loop (``csrc/votes.cpp``, built on
    first use) votes one band and tilt at a time and saturates only the cells that got a vote; elsewhere,
    or where it cannot be built, :func:`_vote_scores_tensor` fills the whole grid. The scores are
    equal to the bit either way.
    """
    points = (u, v, weight)
    if (u.device.type == "cpu" and all(p.dtype == torch.float32 for p in points)
            and not (torch.is_grad_enabled() and any(p.requires_grad for p in points))
            and bool(torch.isfinite(torch.stack(points)).all()) and native_available("votes")
            and bool(((b * segments + segment).diff() >= 0).all())):  # the loop reads each band's points at once
        n_tilts = tilts.numel()
        counts = torch.bincount(b * segments + segment, minlength=batch * segments)
        starts = torch.cat([counts.new_zeros(1), counts.cumsum(0)])
        # each band's distinct cells: at most two per point and tilt, and at most the band's grid
        cap = int(torch.clamp(2 * counts * n_tilts, max=n_tilts * bins).sum())
        cap_padded = -(-cap // 64) * 64  # tanh_ below takes only whole vectors (bits as on the grid)
        positions = torch.empty(cap_padded, dtype=torch.int32)
        values = torch.empty(cap_padded)
        scratch = torch.zeros(bins)
        votes = native_module("votes")
        written = votes.collect_votes(u.detach().contiguous().numpy(), v.detach().contiguous().numpy(),
                                      weight.detach().contiguous().numpy(), starts.numpy(),
                                      tilts.contiguous().numpy(), float(y_mid), int(pad), int(bins), int(segments),
                                      float(saturation), scratch.numpy(), positions.numpy(), values.numpy())
        whole = -(-written // 64) * 64
        values[written:whole] = 0
        values[:whole].tanh_()
        scores = torch.zeros(batch * n_tilts * bins)
        votes.add_saturated(positions[:written].numpy(), values[:written].numpy(), scores.numpy())
        return scores.view(batch, n_tilts, bins)
    return _vote_scores_tensor(b, segment, u, v, weight, tilts, batch=batch, segments=segments, bins=bins,
                               pad=pad, y_mid=y_mid, saturation=saturation)


def _vote_scores_tensor(b: torch.Tensor, segment: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
                        weight: torch.Tensor, tilts: torch.Tensor, *, batch: int, segments: int, bins: int,
                        pad: int, y_mid: float, saturation: float) -> torch.Tensor:
    """:func:`_vote_scores` in tensor operations, on the whole ``(B, segments, T, bins)`` grid (any device)."""
    x0 = u[:, None] - tilts[None, :] * (v[:, None] - y_mid) + pad  # (N, T)
    low = torch.floor(x0)
    frac = x0 - low
    inside = (low >= 0) & (low <= bins - 2)  # lines through the point that leave the grid get no vote
    low = low.long().clamp(0, bins - 2)
    frac = frac * inside
    base = ((b * segments + segment)[:, None] * tilts.numel()
            + torch.arange(tilts.numel(), device=u.device)[None, :]) * bins
    votes = torch.zeros(batch * segments * tilts.numel() * bins, device=u.device, dtype=weight.dtype)
    votes.index_add_(0, (base + low).flatten(), (weight[:, None] * (inside.float() - frac)).flatten())
    votes.index_add_(0, (base + low + 1).flatten(), (weight[:, None] * frac).flatten())
    saturated = votes.view(batch, segments, tilts.numel(), bins).div_(saturation).tanh_()  # in place: the grid is large
    # the bands added in ascending order (Tensor.sum's order depends on the shape and the threads)
    scores = saturated[:, 0].clone()
    for band in range(1, segments):
        scores += saturated[:, band]
    return scores


def _second_look_reusing(y: torch.Tensor, index: torch.Tensor, looked: list[tuple[torch.Tensor, list[dict]]],
                         height: int, camera: CameraModel | None, params: PlumbParams,
                         block: int) -> dict[str, torch.Tensor]:
    """:func:`_second_look` of the images ``index`` ``(N,)`` of ``y``, in that order, where the
    votes' checks already looked at some of them (``looked``: their image indices and
    :func:`_both_looks`' states of them): those looks are taken again, not computed again."""
    parts, order = [], []
    rest = torch.ones(index.numel(), dtype=torch.bool, device=index.device)
    for images, states in looked:
        position = torch.nonzero(images[:, None] == index[None, :], as_tuple=True)  # (in images, in index)
        if position[0].numel() == 0:
            continue
        parts.append(_second_look(y[index[position[1]]], height, camera, params, block,
                                  looked=[_state_rows(state, position[0]) for state in states]))
        order.append(position[1])
        rest[position[1]] = False
    if bool(rest.any()):
        parts.append(_second_look(y[index[rest]], height, camera, params, block))
        order.append(torch.nonzero(rest, as_tuple=True)[0])
    if len(parts) == 1:
        return parts[0]
    where = torch.cat(order).argsort()
    return {key: torch.cat([part[key] for part in parts])[where] for key in parts[0]}


def _second_look(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams,
                 block: int, *, looked: list[dict] | None = None) -> dict[str, torch.Tensor]:
    """:func:`_line_sum_look` with each kernel of ``params.line_kernel``, and where a look finds a
    line with one sign all the way down (the default), that line placed by :func:`_placed_as_turned`;
    with both kernels, per image the found line that clears ``line_z_min`` (or
    ``line_changed_z_min``) by most. ``looked``: :func:`_both_looks`' states of these images,
    taken instead of computing a kernel's look again where it holds the same lines and rules
    (:func:`_as_second_look`)."""
    # Both kernels: the blurred one sees a wire spread over two pixels, the Laplacian a sharp one on
    # a wall whose grain is a few pixels across (docs/detector.md, "The second look's kernel").
    kernels = ("laplace", "blurred") if params.line_kernel == "both" else (params.line_kernel,)
    each = [dataclasses.replace(params, line_kernel=kernel) for kernel in kernels]
    agreeing = len(kernels) == 2 and params.line_agreed_z_min is not None
    narrow_from = min(params.line_agreed_z_min, params.line_agreed_other_z_min) if agreeing else None
    states = []
    for p in each:  # the Laplacian's first: the blurred look measures narrowness in its response
        laplace = states[0] if states and kernels[0] == "laplace" else None
        earlier = None if looked is None else _as_second_look(looked, p, narrow_from)
        states.append(earlier if earlier is not None else
                      _look_lines(y, height, camera, p, block, narrow_from=narrow_from, laplace=laplace))
    agreed = _agreement(states, params) if agreeing else [None] * len(states)
    looks = []
    for state, p, agreed_lines in zip(states, each, agreed):
        look = _chosen_line(state, p, agreed_lines)
        if params.line_sign_changes == 0 and bool(look["stands_out"].any()):
            laplace = states[0] if kernels[0] == "laplace" and state is not states[0] else None
            look = _placed_as_turned(look, state, p, laplace=laplace)
        looks.append(look)
    if len(looks) == 1:
        return looks[0]
    # Between the kernels, by the margin over the bar each line has without the other kernel's
    # agreement: a line found in both keeps the kernel it had before that rule.
    margins = torch.stack([torch.where(look["found"], look["z"] - torch.where(
        look["sign_changed"], params.line_changed_z_min, params.line_z_min), torch.full_like(look["z"], -math.inf))
        for look in looks])
    take = margins.argmax(dim=0)  # the Laplacian's where neither finds a line
    return {key: torch.where(take.bool(), looks[1][key], looks[0][key]) for key in looks[0]}


#: A line of the second look counts as there for the votes' checks from this z on (the blurred
#: kernel's narrowness is measured from here too).
_LOOKS_FROM_Z = 5.0


def _both_looks(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams,
                block: int) -> list[dict]:
    """Both kernels' lines of the second look (:func:`_look_lines`), the Laplacian's first, each
    passing its rules from z ``_LOOKS_FROM_Z`` on: only which lines pass is asked, not their bars
    (``line_z_min`` may be None: the look is off)."""
    states: list[dict] = []
    for kernel in ("laplace", "blurred"):
        p = dataclasses.replace(params, line_kernel=kernel, line_z_min=_LOOKS_FROM_Z)
        states.append(_look_lines(y, height, camera, p, block, narrow_from=_LOOKS_FROM_Z,
                                  laplace=states[0] if states else None))
    return states


def _as_second_look(looked: list[dict], params: PlumbParams, narrow_from: float | None) -> dict | None:
    """The look of ``looked`` (:func:`_both_looks`) with ``params.line_kernel``, as the second
    look's own of the same images with ``params`` and ``narrow_from`` would be: the same sums and
    rules, its bars this look's. None where this look would measure the narrowness from another z
    (then its lines may pass differently)."""
    state = next(s for s in looked if s["kernel"] == params.line_kernel)
    if params.line_kernel != "laplace" and params.line_narrowness > 0:
        def reach(z_min: float) -> float:
            return z_min if narrow_from is None else min(z_min, narrow_from)
        if (reach(params.line_z_min), reach(params.line_changed_z_min)) != (
                _LOOKS_FROM_Z, min(params.line_changed_z_min, _LOOKS_FROM_Z)):
            return None
    bar = torch.where(state["changed"].bool(), params.line_changed_z_min, params.line_z_min).to(state["z_all"].dtype)
    return dict(state, bar=bar)


def _state_rows(state: dict, index: torch.Tensor) -> dict:
    """A look's ``state`` (:func:`_look_lines`) of the images ``index`` only."""
    if index.numel() == state["z_all"].shape[0] and bool(
            (index == torch.arange(index.numel(), device=index.device)).all()):
        return state  # all of them, in order
    out = dict(state)
    for key, value in state.items():
        if key in ("scores", "strength"):  # (changes, B, ...)
            out[key] = value[:, index]
        elif key == "lines":
            out[key] = value._replace(sums=value.sums[index], phases=value.phases[index])
        elif isinstance(value, torch.Tensor):
            out[key] = value[index]
    return out


def _strongest_near(state: dict, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The x0s within 2 px of each image's ``x`` ``(B,)``, ``(B, 5)``, and the strongest of them ``(B, 1)``."""
    width = state["z_all"].shape[1]
    near = (torch.round(x).long()[:, None] + torch.arange(-2, 3, device=x.device)[None, :]).clamp(0, width - 1)
    return near, near.gather(1, state["z_all"].gather(1, near).argmax(dim=1, keepdim=True))


def _confirmed_by_looks(states: list[dict], params: PlumbParams, x: torch.Tensor) -> torch.Tensor:
    """Whether the second look (``states``: :func:`_both_looks` of the images) confirms each
    image's line of votes at ``x`` ``(B,)``: within 2 px
    of it a line passes the rules of either kernel (:func:`_look_lines`; in the blurred kernel from
    z 5 on), or the blurred kernel's strongest line there is thin, its side lobes negative, and
    the strongest within the guard, or the strongest lines there are strong in one kernel
    (``votes_confirm_strong_z``) and, in both kernels, seen along the height (at most
    ``votes_confirm_strong_top_share`` of the sum in the strongest quarter of bands) and the
    strongest within the guard."""
    confirmed = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
    both_span = torch.ones_like(confirmed)
    strong_z: list[torch.Tensor] = []
    for state in states:
        near, strongest = _strongest_near(state, x)
        confirmed |= state["passing"].gather(1, near).any(dim=1)
        if state["side_lobe"] is not None:
            thin = (state["side_lobe"] < 0) & state["peak"]
            confirmed |= thin.gather(1, strongest)[:, 0]
        spanning = state["peak"] & (state["top_share"] <= params.votes_confirm_strong_top_share)
        strong_z.append(state["z_all"].gather(1, strongest)[:, 0])
        both_span &= spanning.gather(1, strongest)[:, 0]
    # A bright wire whose light varies along it can fail every rule but this: strong, and seen
    # along the height in both kernels (0.73-0.85 of its sum in its strongest quarter of bands),
    # where a rope gap is a short stretch in at least one of them (0.95-1.0).
    confirmed |= both_span & (torch.stack(strong_z).amax(dim=0) >= params.votes_confirm_strong_z)
    return confirmed


def _short_along_height(states: list[dict], params: PlumbParams, x: torch.Tensor) -> torch.Tensor:
    """Whether, in either kernel of the second look (``states``: :func:`_both_looks` of the
    images), the strongest line within 2 px of each image's ``x`` ``(B,)`` holds more than
    ``votes_span_top_share`` of its sum in its strongest quarter of bands: a short structure whose
    ridge points line up, not a wire that spans the frame."""
    short = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
    for state in states:
        _, strongest = _strongest_near(state, x)
        short |= state["top_share"].gather(1, strongest)[:, 0] > params.votes_span_top_share
    return short


def _agreement(states: list[dict], params: PlumbParams) -> list[torch.Tensor]:
    """Which of both kernels' lines (:func:`_look_lines`) the other kernel agrees with ``(B, W)``:
    a line with one sign all the way down that passes its own rules, where the other kernel also
    has a passing line within 1 px that reaches ``line_agreed_other_z_min``. Such a line needs
    ``line_agreed_z_min`` instead of its bar, and ``line_agreed_noise_z_min`` in the noise check.

    The two kernels read the same wire differently (the Laplacian its centre, the blurred kernel
    its two-pixel spread and the negative lobes beside it), and a wire passes the along-the-height
    rules in both; a crack, a rope's strand or a stretch of grain that one kernel takes for a line
    fails them in the other (docs/detector.md, "Both kernels at once").
    """
    seconds = [torch.nn.functional.max_pool1d(
        (state["passing"] & (state["z_all"] >= params.line_agreed_other_z_min)).to(state["z_all"].dtype)[:, None],
        3, 1, 1)[:, 0] > 0 for state in states]
    return [state["passing"] & seconds[1 - i] & ~state["changed"].bool() for i, state in enumerate(states)]


def _placed_as_turned(look: dict[str, torch.Tensor], state: dict, params: PlumbParams, *,
                      laplace: dict | None = None) -> dict[str, torch.Tensor]:
    """``look``'s lines (found with one sign all the way down) with the x and tilt of the line whose
    sign changes once, where that hypothesis finds a line within 2 px that stands out more.

    A specular wire bright at the top and dark lower down still sums to a line with one sign
    when one part outweighs the other, but the sum is largest on a line tilted through the wire
    where it is bright and through its side lobe (the other sign, a pixel beside it) where it is
    dark: 1 px off at the middle row. The hypothesis with one change of sign takes both parts in
    their own sign. Only the place moves: whether the line stands out, and its z, stay one sign's
    (a change of sign is one of 8 tried per line, so noise reaches higher with it: docs/detector.md, "A wire
    whose sign changes"); the noise check (``line_noise_z_min``) is the reported line's, so a
    one-sign line that stands out but fails it is found where its turned line passes it (twin
    seed 4242, LtoR session 3, frame 402: one sign plumb at noise z 7.98 and 1.0 px off, turned
    18.6 and 0.03 px off). Measured: on twin-1-256, 6 of the second
    look's lines moved, all closer to the wire (mean error 0.86 -> 0.15 px); on seed 4242, 2 (1.02 and
    1.58 -> 0.03 and 0.19 px); on seed 2027, none.

    ``state`` is the look's :func:`_look_lines` state, whose response and band sums the turned
    look reuses, and ``laplace`` the Laplacian look's state of the same images, for the
    narrowness (computed again where not given).
    """
    hit = torch.nonzero(look["stands_out"], as_tuple=True)[0]
    turned_params = dataclasses.replace(params, line_sign_changes=1)
    turned = _chosen_line(_look_lines(state["y"][hit], state["height"], state["camera"], turned_params, state["block"],
                                      laplace=None if laplace is None else _state_rows(laplace, hit),
                                      like=_state_rows(state, hit)), turned_params)
    better = (turned["found"] & turned["sign_changed"] & ((turned["x"] - look["x"][hit]).abs() <= 2)
              & (turned["z"] > look["z"][hit]))
    out = dict(look)
    # The noise check (line_noise_z_min) is the reported line's: the turned one where it is taken.
    out["found"] = look["found"].clone()
    out["found"][hit] |= better
    out["noise_z"] = look["noise_z"].clone()
    out["noise_z"][hit] = torch.where(better, turned["noise_z"].to(look["noise_z"].dtype), look["noise_z"][hit])
    for key in ("x", "tilt"):
        out[key] = look[key].clone()
        out[key][hit] = torch.where(better, turned[key].to(look[key].dtype), look[key][hit])
    return out


@lru_cache(maxsize=16)
def _rectified_sources(camera: CameraModel | None, height: int, width: int,
                       block: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each block row and column of the undistorted frame lies in the raw block image:
    its column ``u`` and block row, ``(Hb, W)`` float64 each; and the rows' undistorted v ``(Hb,)``."""
    blocks = height // block
    rows = (np.arange(blocks) + 0.5) * block - 0.5
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), rows)
    if camera is not None:
        uu, vv = camera.distort_pixels(uu, vv)
    return uu, (vv + 0.5) / block - 0.5, rows


@lru_cache(maxsize=16)
def _rectifying_grid(camera: CameraModel | None, height: int, width: int,
                     block: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_rectified_sources` as ``grid_sample`` coordinates ``(1, Hb, W, 2)`` in [-1, 1]; and the rows' v."""
    uu, block_row, rows = _rectified_sources(camera, height, width, block)
    blocks = block_row.shape[0]
    grid = np.stack([uu / max(width - 1, 1) * 2 - 1, block_row / max(blocks - 1, 1) * 2 - 1], axis=-1)
    return grid[None].astype(np.float32), rows.astype(np.float32)


def _shift_rows(a: torch.Tensor, shift: torch.Tensor, *, padded: torch.Tensor | None = None,
                before: int = 0) -> torch.Tensor:
    """``a`` ``(..., R, W)`` with row ``r`` read at ``x + shift[r]`` (linear interpolation; 0 where
    either neighbour lies outside the row). ``padded``: ``a`` already padded with ``before``
    columns on the left and enough on the right, for repeated calls.

    The shifts are a few pixels at most, so the rows are grouped by their whole-pixel shift and
    each group is read as two shifted slices: contiguous reads, about twice as fast as a gather.
    """
    width = a.shape[-1]
    low = torch.floor(shift)
    frac = (shift - low).to(a.dtype)
    low = low.long()
    first_shift, last_shift = int(low.min()), int(low.max())
    if padded is None or before < -first_shift or padded.shape[-1] - before - width < last_shift + 1:
        before = max(0, -first_shift)
        padded = torch.nn.functional.pad(a, (before, max(0, last_shift + 1)))
    out = torch.empty_like(a)
    for whole in range(first_shift, last_shift + 1):
        rows = torch.nonzero(low == whole, as_tuple=True)[0]
        if rows.numel() == 0:
            continue
        f = frac[rows][:, None]
        group = padded.index_select(-2, rows)
        start = before + whole
        part = group[..., start:start + width] * (1 - f) + group[..., start + 1:start + 1 + width] * f
        part[..., :max(0, -whole)] = 0  # x + whole < 0
        part[..., max(0, min(width, width - 1 - whole)):] = 0  # x + whole + 1 > width - 1
        out.index_copy_(-2, rows, part)
    return out


class _LineGeometry(NamedTuple):
    """How :func:`_line_sums` composes lines from band sums (see there)."""
    band: torch.Tensor  # (R,): each row's band of band_rows rows
    centre: torch.Tensor  # (nbands,): the bands' mean v
    band_taus: list[float]  # the band tilts, spaced so that a row moves by at most half a pixel within its band
    reach: int  # how far a band tilt moves a row, in whole pixels, plus a margin
    tilts: torch.Tensor  # (T,)
    pad: int  # columns padded on each side of the band sums
    band_tilt: torch.Tensor  # (T,): per tilt, its band tilt k
    offsets: torch.Tensor  # (T, nbands): per tilt and band, the slice start in the padded band sums
    phase: torch.Tensor  # (T, nbands): per tilt and band, 0 (on the band sum) or 1 (half a pixel on)


def _line_geometry(rows_v: torch.Tensor, *, y_mid: float, max_tilt: float, band_rows: int = 8) -> _LineGeometry:
    """The bands, band tilts, line tilts and each line's part in each band, for rows at ``rows_v``."""
    rows = rows_v.shape[0]
    device, dtype = rows_v.device, rows_v.dtype
    nbands = math.ceil(rows / band_rows)
    band = torch.arange(rows, device=device) // band_rows
    count = torch.bincount(band, minlength=nbands).to(dtype)
    centre = torch.zeros(nbands, device=device, dtype=dtype).index_add_(0, band, rows_v) / count
    spread = (rows_v - centre[band]).abs().max().item()
    step = 0.5 / (spread + 1e-6)
    k_max = math.ceil(max_tilt / step)
    reach = math.ceil(k_max * step * spread) + 2
    band_taus = (torch.arange(-k_max, k_max + 1, device=device) * step).tolist()
    half_height = max((rows_v.max() - y_mid).item(), (y_mid - rows_v.min()).item(), 1.0)
    n_tilts = max(1, math.ceil(max_tilt * half_height))
    tilts = torch.linspace(-max_tilt, max_tilt, 2 * n_tilts + 1, device=device)
    pad = math.ceil(max_tilt * (centre - y_mid).abs().max().item()) + 2
    band_tilt = torch.round(tilts / step + k_max).long().clamp(0, 2 * k_max)
    half_pixels = torch.round(2 * tilts[:, None] * (centre[None, :] - y_mid)).long()  # (T, nbands)
    offsets = torch.div(half_pixels, 2, rounding_mode="floor") + pad
    return _LineGeometry(band, centre, band_taus, reach, tilts, pad, band_tilt, offsets, half_pixels % 2)


def _sum_along_lines(phases: torch.Tensor, geometry: _LineGeometry, groups: int, width: int) -> torch.Tensor:
    """``(..., T, G, W)``: each line's band parts from ``phases`` ``(..., K, 2, nbands, W + 2 pad)``,
    added up in ``groups`` stretches of the height (the bands of each in ascending order).

    For float32 CPU tensors without autograd, wirenet's C++ loop (``csrc/line_sums.cpp``, built on
    first use) makes the same additions in the same order; elsewhere, or where it cannot be
    built, :func:`_sum_along_lines_tensor` does: the sums are equal to the bit either way.
    """
    nbands = phases.shape[-2]
    n_groups = min(groups, nbands)
    if (phases.device.type == "cpu" and phases.dtype == torch.float32
            and not (phases.requires_grad and torch.is_grad_enabled()) and native_available("line_sums")):
        flat = phases.detach().contiguous().reshape(-1, *phases.shape[-4:])
        sums = torch.zeros(flat.shape[0], geometry.tilts.numel(), n_groups, width)
        group_of = torch.tensor([g for g in range(n_groups)
                                 for _ in range(math.ceil(g * nbands / n_groups), math.ceil((g + 1) * nbands / n_groups))])
        native_module("line_sums").sum_along_lines(
            flat.numpy(), geometry.band_tilt.contiguous().numpy(), geometry.offsets.contiguous().numpy(),
            geometry.phase.contiguous().numpy(), group_of.numpy(), sums.numpy())
        return sums.reshape(*phases.shape[:-4], *sums.shape[1:])
    return _sum_along_lines_tensor(phases, geometry, groups, width)


def _sum_along_lines_tensor(phases: torch.Tensor, geometry: _LineGeometry, groups: int, width: int) -> torch.Tensor:
    """:func:`_sum_along_lines` in tensor operations: one slice added per line and band (any device)."""
    nbands = phases.shape[-2]
    n_groups = min(groups, nbands)
    sums = phases.new_zeros(*phases.shape[:-4], geometry.tilts.numel(), n_groups, width)
    for i, (k, offset_i, phase_i) in enumerate(zip(geometry.band_tilt.tolist(), geometry.offsets.tolist(),
                                                  geometry.phase.tolist())):
        for g in range(n_groups):
            total = sums[..., i, g, :]  # a view, added to in place
            for j in range(math.ceil(g * nbands / n_groups), math.ceil((g + 1) * nbands / n_groups)):
                total += phases[..., k, phase_i[j], j, offset_i[j]:offset_i[j] + width]
    return sums


class _LineSums(NamedTuple):
    sums: torch.Tensor  # (B, T, G, W): the response summed along each line x0 + t (v - y_mid), per group of bands
    tilts: torch.Tensor  # (T,)
    phases: torch.Tensor  # (B, K, 2, nbands, W + 2 pad): band sums per band tilt, at 0 and 0.5 px
    band_tilt: torch.Tensor  # (T,): per tilt, its band tilt k
    offsets: torch.Tensor  # (T, nbands): per tilt and band, the slice start in phases (pad included)
    phase: torch.Tensor  # (T, nbands): per tilt and band, 0 or 1


def _line_sums(response: torch.Tensor, rows_v: torch.Tensor, *, y_mid: float, max_tilt: float,
               band_rows: int = 8, groups: int = 8, phases: torch.Tensor | None = None) -> _LineSums:
    """Sums of ``response`` ``(B, R, W)`` along the lines ``x = x0 + t (v - y_mid)`` for every ``x0``
    and tilts up to ``max_tilt`` (spaced so that a line moves by at most a pixel at the top and
    bottom rows), in ``groups`` stretches of the height; ``rows_v`` ``(R,)`` holds the rows' ``v``
    (the response is rectified: straight lines of the frame are straight in it). The band sums
    it keeps give any line's part in each band (:func:`_band_parts`).

    Two stages, a coarse-to-fine Radon transform: each band of ``band_rows`` rows is summed for a
    few tilts (spaced so that a row moves by at most half a pixel within the band, with linear
    interpolation along x), then a line's part in a band is that band's sum, shifted by the line's
    offset at the band's centre rounded to half a pixel (the band sums hold both phases). That is
    ``O(B R W)`` work per band tilt plus ``O(B T nbands W)`` reads, instead of ``O(B T R W)``
    interpolations.

    ``phases``: the band sums of an earlier call on the same response and rows (its
    ``_LineSums.phases``), which depend on neither ``groups`` nor the lines: only the lines are summed.
    """
    batch, rows, width = response.shape
    geometry = _line_geometry(rows_v, y_mid=y_mid, max_tilt=max_tilt, band_rows=band_rows)
    if phases is None:
        band_sums = _band_sums(response, rows_v, geometry)  # (B, K, nbands, W)
        halves = torch.zeros_like(band_sums)
        halves[..., :-1] = 0.5 * (band_sums[..., :-1] + band_sums[..., 1:])
        phases = torch.nn.functional.pad(torch.stack([band_sums, halves], dim=2), (geometry.pad, geometry.pad))
    sums = _sum_along_lines(phases, geometry, groups, width)
    return _LineSums(sums, geometry.tilts, phases, geometry.band_tilt, geometry.offsets, geometry.phase)


def _band_sums(response: torch.Tensor, rows_v: torch.Tensor, geometry: _LineGeometry) -> torch.Tensor:
    """``(B, K, nbands, W)``: ``response`` ``(B, R, W)``'s rows summed by bands of
    ``geometry``, each row read shifted by each band tilt's offset at its distance from the band's
    centre (:func:`_shift_rows`), the rows of a band added in ascending order.

    For float32 CPU tensors without autograd, wirenet's C++ loop (``csrc/line_sums.cpp``) makes
    the same products and additions in the same order: the sums are equal to the bit.
    """
    batch, _, width = response.shape
    band, centre = geometry.band, geometry.centre
    if (response.device.type == "cpu" and response.dtype == torch.float32 and rows_v.dtype == torch.float32
            and not (response.requires_grad and torch.is_grad_enabled()) and native_available("line_sums")):
        shift = torch.stack([tau * (rows_v - centre[band]) for tau in geometry.band_taus])  # as _shift_rows takes them
        nbands = centre.shape[0]
        low = torch.floor(shift)
        frac = shift - low
        sums = torch.zeros(batch, shift.shape[0], nbands, width)
        native_module("line_sums").band_sums(response.detach().contiguous().numpy(), low.long().numpy(), frac.numpy(),
                                             (1 - frac).numpy(), band.contiguous().numpy(), sums.numpy())
        return sums
    return _band_sums_tensor(response, rows_v, geometry)


def _band_sums_tensor(response: torch.Tensor, rows_v: torch.Tensor, geometry: _LineGeometry) -> torch.Tensor:
    """:func:`_band_sums` in tensor operations (any device)."""
    batch, _, width = response.shape
    band, centre, reach = geometry.band, geometry.centre, geometry.reach
    padded = torch.nn.functional.pad(response, (reach, reach))  # once for every band tilt
    return torch.stack([
        torch.zeros(batch, centre.shape[0], width, device=response.device, dtype=response.dtype).index_add_(
            1, band, _shift_rows(response, tau * (rows_v - centre[band]), padded=padded, before=reach))
        for tau in geometry.band_taus], dim=1)


@lru_cache(maxsize=16)
def _line_noise(camera: CameraModel | None, height: int, width: int, block: int, max_tilt: float,
                kernel: str = "laplace") -> torch.Tensor:
    """``(T, W)`` float32: the standard deviation of each line's sum in :func:`_line_sum_look`
    when its response is a wall's noise, in units of the response's own (see
    :func:`_computed_line_noise`), kept in this process and in the folder of
    :func:`wirenet.cache.stored`, which a later process reads instead of computing it again."""
    numbers = None if camera is None else {field.name: repr(getattr(camera, field.name))
                                           for field in dataclasses.fields(camera) if field.name != "name"}
    key = {"camera": numbers, "height": height, "width": width, "block": block, "max_tilt": repr(max_tilt),
           "taps": sorted((offset, repr(weight)) for offset, weight in KERNEL_TAPS[kernel].items())}
    return stored("line-noise", key, lambda: _computed_line_noise(camera, height, width, block, max_tilt, kernel),
                  sources=(sys.modules[__name__], camera_module, thin_ridge_module))


def _computed_line_noise(camera: CameraModel | None, height: int, width: int, block: int, max_tilt: float,
                         kernel: str) -> torch.Tensor:
    """``(T, W)`` float32: the standard deviation of each line's sum in :func:`_line_sum_look`
    when its response is a wall's noise, in units of the response's own.

    Each line reads the response between columns three times (the rectifying ``grid_sample``, the
    band tilts' shifts, the half-pixel phase), and interpolating averages neighbours whose noise
    is anticorrelated: a row read half a pixel between columns keeps 1/6 of the variance of one
    read on a column. So lines differ in noise by up to ~2.4x, and with one yardstick for all the lines of a frame, noise lines that
    run along pixel columns (plumb ones near the principal point, where undistortion barely moves
    a column) stand out: they were 82 % of the strongest lines on frames of white noise.

    On a wall's noise the look's tolerance forgives the flanks, which leaves the response the
    discrete Laplacian ``y[x] - (y[x - 1] + y[x + 1]) / 2`` of independent block means (measured
    on white noise: correlations -0.666 and 0.166 at lags 1 and 2 columns, below 0.002 beyond).

    Computed (2-3 s per kernel at 4000 x 3000 on two cores, 0.2 s at 1000 x 750; :func:`_line_noise`
    keeps the result) from the same geometry as the sums: each row's weights over raw columns, composed from the
    three interpolations, and the variance of that weighted sum of Laplacian noise (``|L * w|^2``);
    neighbouring rows that the rectification reads from one raw block row add their covariance.
    Per band tilt and phase, these add up along the lines like the sums. Rows count as equally
    noisy. ``tests/test_plumb.py`` measures the prediction against 200 frames of noise.
    """
    centre_taps = KERNEL_TAPS[kernel]
    margin = max(centre_taps)  # columns of margin each side of a row's weights: the response's reach
    uu, block_row, rows = _rectified_sources(camera, height, width, block)
    blocks = block_row.shape[0]
    u, b_row = torch.from_numpy(uu), torch.from_numpy(block_row)  # float64: exact floors
    raw_col = torch.floor(u).long()
    raw_frac = (u - raw_col).float()
    top = torch.floor(b_row).long()
    g = (b_row - top).float()
    rows_v = torch.from_numpy(rows).float()
    geometry = _line_geometry(rows_v, y_mid=(height - 1) / 2, max_tilt=max_tilt)
    band, centre = geometry.band, geometry.centre
    nbands = centre.shape[0]
    x = torch.arange(width)
    row_index = torch.arange(blocks)[:, None]
    # raw columns one row's weights span: 3 rectified columns, 2 raw ones each
    taps = int((raw_col[:, 2:] - raw_col[:, :-2]).max()) + 2 if width > 2 else 2
    band_var = torch.zeros(len(geometry.band_taus), 2, nbands, width)
    for k, tau in enumerate(geometry.band_taus):
        shift = tau * (rows_v - centre[band])
        low = torch.floor(shift)
        f2 = (shift - low)[:, None]
        base = x[None, :] + low.long()[:, None]  # (R, W): the rectified column each band-sum column reads first
        at = base.clamp(0, width - 1)
        anchor = raw_col[row_index, at]
        # grid_sample's two raw block rows under each sample, and their weights (0 outside the image)
        t0, gv = top[row_index, at], g[row_index, at]
        vertical = ((t0, (1 - gv) * ((t0 >= 0) & (t0 < blocks))), (t0 + 1, gv * ((t0 + 1 >= 0) & (t0 + 1 < blocks))))
        vertical_var = sum(w * w for _, w in vertical)  # a sample's variance over its raw rows
        shared = sum(wa[:-1] * wb[1:] * (ra[:-1] == rb[1:]) for ra, wa in vertical for rb, wb in vertical)
        # Rows of one band are read at its band-sum column x and move by a pixel or two from row to
        # row; the last row of a band and the first of the next are read at the line's offsets in
        # each, which the band sums do not know: that pair takes the covariance of the pair above.
        within = band[1:] == band[:-1]
        border = torch.nonzero(~within[1:] & within[:-1], as_tuple=True)[0] + 1
        lone = ~within & ~torch.nn.functional.pad(within[:-1], (1, 0))  # a band of one row
        step = torch.where(within[:, None], anchor[1:] - anchor[:-1], torch.zeros_like(anchor[1:]))
        slots = torch.arange(taps + 2 * margin)[None, None, :] - step[..., None]  # row i's slots in row i + 1's kernel
        aligned = (slots >= 0) & (slots <= taps + 2 * margin - 1)
        slots = slots.clamp(0, taps + 2 * margin - 1)
        # the raw columns under the three rectified columns a row may read, and their shares
        reads = []
        for a in range(3):
            column = base + a
            valid = (column >= 0) & (column <= width - 1)
            column = column.clamp(0, width - 1)
            col0, frac = raw_col[row_index, column], raw_frac[row_index, column]
            for e, share in ((0, 1 - frac), (1, frac)):
                raw = col0 + e
                ok = valid & (raw >= 0) & (raw <= width - 1)
                reads.append((a, ((raw - anchor).clamp(0, taps - 1) + margin)[..., None], (share * ok)[..., None]))
        for phase, weights in enumerate(((1 - f2, f2, torch.zeros_like(f2)), (0.5 * (1 - f2), torch.full_like(f2, 0.5), 0.5 * f2))):
            weights_w = torch.zeros(blocks, width, taps + 2 * margin)
            for a, slot, share in reads:
                weights_w.scatter_add_(2, slot, weights[a][..., None] * share)
            lap = torch.zeros_like(weights_w)  # the weights as seen by the response's noise: L * w
            for offset, weight in centre_taps.items():
                if offset >= 0:
                    lap[..., offset:] += weight * weights_w[..., :weights_w.shape[-1] - offset]
                else:
                    lap[..., :offset] += weight * weights_w[..., -offset:]
            variance = (lap * lap).sum(-1) * vertical_var
            # a raw row read by two neighbouring rows of the frame: their covariance, kernels aligned on raw columns
            inner = (lap[:-1] * lap[1:].gather(2, slots) * aligned).sum(-1)
            inner[border] = inner[border - 1]
            inner[lone] = 0
            variance[:-1] += 2 * shared * inner
            variance /= sum(w * w for w in centre_taps.values())  # in units of the response's own variance
            band_var[k, phase] = torch.zeros(nbands, width).index_add_(0, band, variance)
    phases = torch.nn.functional.pad(band_var, (geometry.pad, geometry.pad))
    line_var = _sum_along_lines(phases, geometry, 1, width)[:, 0]  # (T, W)
    return line_var.clamp_min(1e-12).sqrt()


def _sum_along(image: torch.Tensor, b: torch.Tensor, at: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``(N,)``: the sums over rows of ``image[b[n], r, at[n, r]]`` ``(B, R, W)``, read between columns by
    linear interpolation (0 outside), times ``weight`` ``(N, R)``."""
    width = image.shape[-1]
    low = torch.floor(at)
    frac = (at - low).to(image.dtype)
    low = low.long()
    rows = torch.arange(at.shape[1], device=at.device)[None, :]

    def read(col: torch.Tensor) -> torch.Tensor:
        inside = (col >= 0) & (col < width)
        return image[b[:, None], rows, col.clamp(0, width - 1)] * inside

    return ((read(low) * (1 - frac) + read(low + 1) * frac) * weight).sum(dim=1)


def _band_parts(lines: _LineSums, tilt_index: torch.Tensor, shift: int = 0) -> torch.Tensor:
    """``(B, nbands, W)``: each band's part of the line through every ``x0 + shift`` at tilt
    ``tilt_index[b, x0]`` (``x0 + shift`` kept within the frame)."""
    batch, _, _, nbands, padded = lines.phases.shape
    width = tilt_index.shape[1]
    device = tilt_index.device
    band = torch.arange(nbands, device=device)[None, :]
    # (T, nbands): where each line's slice of each band starts in the flattened phases (per tilt:
    # a small table, indexed once per x0 rather than computed for every x0 and band)
    start = ((lines.band_tilt[:, None] * 2 + lines.phase) * nbands + band) * padded + lines.offsets
    x0 = (torch.arange(width, device=device) + shift).clamp(0, width - 1)
    flat = start[tilt_index].transpose(1, 2) + x0  # (B, nbands, W)
    return lines.phases.reshape(batch, -1).gather(1, flat.reshape(batch, -1)).reshape(batch, nbands, width)


def _split_scores(parts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A line's scores from its parts down the height ``(..., G, W)``: ``|sum|``, and the best
    ``|sum above| + |sum below|`` over the parts' borders (the line's sign may change once).
    ``(..., W)`` each."""
    prefix = parts.cumsum(dim=-2)
    total = prefix[..., -1:, :]
    # amax, not max: the border is not wanted here, and finding it costs max five times the sums
    return total[..., 0, :].abs(), (prefix.abs() + (total - prefix).abs()).amax(dim=-2)


def _split_border(parts: torch.Tensor) -> torch.Tensor:
    """``(..., W)``: after which of its parts ``(..., G, W)`` a line's sign changes for
    :func:`_split_scores`'s best score (the first such border; ``G - 1``: it does not change)."""
    prefix = parts.cumsum(dim=-2)
    total = prefix[..., -1:, :]
    return (prefix.abs() + (total - prefix).abs()).max(dim=-2).indices


def line_sum_look(means: torch.Tensor, *, height: int, camera: CameraModel | None = None,
                  params: PlumbParams = PlumbParams()) -> dict[str, torch.Tensor]:
    """The detector's second look on its own: :func:`row_blocks` output ``(B, 1, Hb, W)`` of images
    ``height`` rows high -> ``(B,)`` tensors ``x``, ``tilt``, ``z`` (of the line sum) and ``found``.

    The line is the strongest one that answers along the height (see :class:`PlumbParams`,
    ``line_quarter_share`` and ``line_top_share``), so that a crack, a rope gap or a glare streak
    with a larger sum does not hide a wire elsewhere; where no line does, the strongest line
    (not found). With both kernels (``line_kernel="both"``, the default), a line that the other
    kernel's look also passes needs only ``line_agreed_z_min``. ``strongest_z`` is the z of the
    strongest line of all, whether or not it answers along the height; ``sign_changed`` says whether the line taken changes its sign once down the
    height (see :class:`PlumbParams`, ``line_sign_changes``); ``amplitude`` is the line's mean
    response along it, in grey levels of the block means; ``noise_z`` its z with each line in
    units of its own noise (``line_noise_z_min``; NaN where the check is off, or where no line of
    the batch stood out: the lines' noise is then not predicted for nothing).

    :func:`plumb_line_from_blocks` runs it on the frames its votes miss (see
    :class:`PlumbParams`, ``line_z_min``); this is for callers that order the looks themselves
    (:class:`wirenet.detect.PlumbEngine` looks near the previous frame's wire first).

    Example:
        >>> image = torch.full((1, 1, 600, 800), 100.0) + 3 * torch.randn(1, 1, 600, 800)
        >>> image[..., 400] -= 2.0  # far below what a ridge point needs, summed over 600 rows
        >>> look = line_sum_look(row_blocks(image), height=600)
        >>> bool(look["found"][0]), round(float(look["x"][0]))
        (True, 400)
    """
    check_image_batch(means, "means")
    if params.line_z_min is None:
        raise ValueError("params.line_z_min is None: the second look is turned off")
    width = means.shape[-1]
    block = _block_size(width, params)
    if height // block != means.shape[2]:
        raise ValueError(f"means holds {means.shape[2]} rows of blocks, but images {height} rows high give "
                         f"{height // block} blocks of {block} rows")
    if camera is not None:
        camera = camera.for_image(width, height)
    return _second_look(means if means.is_floating_point() else means.float(), height, camera, params, block)


#: The second look measures a line against at least this many lines with some response.
_MIN_PROFILE_LINES = 32


def _line_profile_scale(strength: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Median and robust spread (1.4826 MAD) of each row of line strengths ``(N, W)``, over the
    lines with any response at all.

    A line through a stretch of the frame that is exactly flat (clipped to black or white, or
    featureless) sums to exactly 0 and says nothing about the noise of a line's sum: where such
    lines are over half the frame, a median over all of them is 0 with no spread, and any line
    elsewhere, noise included, would stand out without bound. Rows with fewer than
    ``_MIN_PROFILE_LINES`` such lines get an infinite spread (no line stands out).
    """
    informative = strength != 0
    values = torch.where(informative, strength, torch.full_like(strength, float("nan")))
    if bool(informative.all()):
        median = _row_median(strength)
        spread = 1.4826 * _row_median((strength - median[:, None]).abs())
    else:
        median = values.nanmedian(dim=1).values
        spread = 1.4826 * (values - median[:, None]).abs().nanmedian(dim=1).values
    enough = informative.sum(dim=1) >= _MIN_PROFILE_LINES
    median = torch.where(enough, median, torch.zeros_like(median))
    spread = torch.where(enough, spread.clamp_min(1e-6), torch.full_like(spread, math.inf))
    return median, spread


def _line_sum_look(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams,
                   block: int) -> dict[str, torch.Tensor]:
    """The second look with one kernel: the signed thin-ridge response, rectified, summed along every line."""
    return _chosen_line(_look_lines(y, height, camera, params, block), params)


def _look_lines(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams, block: int, *,
                narrow_from: float | None = None, laplace: dict | None = None, like: dict | None = None) -> dict:
    """Every x0's line of the second look with one kernel, for :func:`_chosen_line` to pick from.

    Its z ``(B, W)`` (``z_all``), whether it may be the wire (``passing``: it answers along the
    height, is the strongest within the response's guard and, in the blurred kernel, is thin,
    straight and narrow), and the bar it must reach (``bar``). The narrowness is measured for the
    passing lines that reach their bar, or ``narrow_from`` where that is lower, in the Laplacian's
    response: ``laplace``'s (the Laplacian look's state of the same images) where given.
    ``like``: an earlier look's state of these images with this kernel (:func:`_state_rows`),
    whose response and band sums are taken instead of computed again (they are the same: only
    the sums along the lines depend on ``line_sign_changes``).
    """
    if params.line_kernel not in KERNEL_TAPS:
        raise ValueError(f"one look takes one kernel, got line_kernel={params.line_kernel!r}")
    if like is not None and like["kernel"] != params.line_kernel:
        raise ValueError(f"like holds the {like['kernel']!r} look, not the {params.line_kernel!r} one")
    batch, _, blocks, width = y.shape
    device = y.device
    isolation = _isolation(width, params)
    grid, rows_v = (torch.as_tensor(a, device=device) for a in _rectifying_grid(camera, height, width, block))

    def rectified_response(kernel: str) -> tuple[torch.Tensor, torch.Tensor]:
        """The signed response in units of the frame's noise in the kernel's centre term ``L``,
        rectified; and that noise."""
        steps = (y[..., 1:] - y[..., :-1]).abs().flatten(1)
        step_noise = 1.4826 * _row_median(steps)
        response = _ridge_response(y, params, tolerance=params.line_tolerance * step_noise, signed=True,
                                   kernel=kernel)
        taps = KERNEL_TAPS[kernel]
        reach = max(taps)
        centre = sum(w * y[:, 0, :, reach + o:y.shape[-1] - reach + o] for o, w in taps.items())
        noise = 1.4826 * _row_median(centre.abs().flatten(1)).clamp_min(1e-3)
        rectified = torch.nn.functional.grid_sample(response / noise[:, None, None, None],
                                                    grid.expand(batch, -1, -1, -1), mode="bilinear",
                                                    padding_mode="zeros", align_corners=True)[:, 0]
        return rectified, noise

    rectified, noise = (like["rectified"], like["noise"]) if like is not None else rectified_response(params.line_kernel)
    y_mid = (height - 1) / 2
    # the sign may change at a border between eighths of the height: sums by eighth where it may
    lines = _line_sums(rectified, rows_v, y_mid=y_mid, max_tilt=params.max_tilt,
                       groups=8 if params.line_sign_changes else 1, phases=None if like is None else like["lines"].phases)
    tilts = lines.tilts
    n_tilts = tilts.numel()
    changes = params.line_sign_changes + 1
    scores = torch.empty(changes, batch, n_tilts, width, device=device, dtype=rectified.dtype)
    chunk = max(1, 2 ** 20 // (batch * lines.sums.shape[2] * width))  # tilts at a time: 4 MB of group sums
    for first in range(0, n_tilts, chunk):
        groups = lines.sums[:, first:first + chunk]
        if changes == 1:
            scores[0, :, first:first + chunk] = groups.sum(dim=2).abs()
        else:
            scores[:, :, first:first + chunk] = torch.stack(_split_scores(groups))
    # Each hypothesis (one sign all the way down; one change of sign) in standard deviations of
    # its own profile over the frame; a line takes the likelier.
    strength, tilt_of = scores.detach().max(dim=2)  # (changes, B, W)
    edge = max(params.guard, isolation) + 2
    median, spread = _line_profile_scale(strength[..., edge:width - edge].flatten(0, 1))
    z_of = (strength - median.view(changes, batch, 1)) / spread.view(changes, batch, 1)
    z_all, changed = z_of.max(dim=0)  # (B, W)
    best_tilt = tilt_of.gather(0, changed[None])[0]
    z_all[:, :edge] = -math.inf
    z_all[:, width - edge:] = -math.inf
    # Along the height, for every x0's line: the bands' parts of its sum, each in the sign of its
    # side of the line's sign change. The quarter of the bands with the largest parts must not
    # hold most of it, wherever they are (a crack spans a few); no quarter of the height may hold
    # most of it, and at most one quarter be against it.
    part = _band_parts(lines, best_tilt).detach()  # (B, nbands, W)
    nbands, n_groups = part.shape[1], lines.sums.shape[2]
    group = torch.arange(nbands, device=device) * n_groups // nbands
    grouped = torch.zeros(batch, n_groups, width, device=device, dtype=part.dtype).index_add_(1, group, part)
    split = torch.where(changed.bool(), _split_border(grouped), torch.full_like(changed, n_groups - 1))
    prefix = grouped.cumsum(dim=1)
    above = prefix.gather(1, split[:, None])  # (B, 1, W)
    below = prefix[:, -1:] - above
    band_index = group[None, :, None]
    signs = torch.where(band_index <= split[:, None], torch.sign(above), torch.sign(below))  # (B, nbands, W)
    part = part * signs
    positive = part.clamp_min(0).sum(dim=1).clamp_min(1e-9)
    top_share = part.topk(max(1, nbands // 4), dim=1).values.sum(dim=1) / positive
    quarter = torch.arange(nbands, device=device) * 4 // nbands
    quarters = torch.zeros(batch, 4, width, device=device, dtype=part.dtype).index_add_(1, quarter, part)
    quarter_share = quarters.max(dim=1).values / quarters.clamp_min(0).sum(dim=1).clamp_min(1e-9)
    along_all = ((top_share <= params.line_top_share) & (quarter_share <= params.line_quarter_share)
                 & ((quarters <= 0).sum(dim=1) <= 1))
    side_lobe = None
    if params.line_kernel != "laplace" and params.line_side_lobe is not None:
        # Across the line: the blurred kernel answers a line as thin as a wire with negative lobes
        # 2 px to either side (its taps there are -1/2), and summed along a straight line's whole
        # length they stay negative; a line whose answer spreads 2 px or more to a side fills them.
        # Such a thin straight line may fade toward one end of the frame (lit from beyond the
        # other), so it is strongest at the other end: its largest eighth of the height is the
        # first or the last. One strongest in between, that fades both ways, is what a crack or
        # a stretch of cable does.
        on = part.sum(dim=1)
        side = torch.stack([(_band_parts(lines, best_tilt, shift).detach() * signs).sum(dim=1)
                            for shift in (-2, 2)]).amax(dim=0)
        thin_straight = side <= params.line_side_lobe * on
        side_lobe = side / on
        eighth = torch.arange(nbands, device=device) * 8 // nbands
        largest = torch.zeros(batch, 8, width, device=device, dtype=part.dtype).index_add_(1, eighth, part).argmax(dim=1)
        fading = ((top_share <= params.line_fading_top_share) & (quarter_share <= params.line_fading_quarter_share)
                  & ((quarters <= 0).sum(dim=1) <= 2) & ((largest == 0) | (largest == 7)))
        along_all = (along_all | fading) & thin_straight
    # The strongest line that answers along the height: a rope gap or a crack that outscores the
    # wire must not hide it. Where no line does, the strongest line (reported as not found). Only
    # lines stronger than their neighbours within the response's guard compete: beside a strong
    # streak, a line at another tilt that crosses it takes part of its sum without being a line.
    peak = z_all >= torch.nn.functional.max_pool1d(z_all[:, None], 2 * params.guard + 1, 1, params.guard)[:, 0]
    # A line with its sign changed is one of several tried per x0, so noise reaches higher on it:
    # it has its own bar, and the line taken is the one that clears its bar by most.
    bar = torch.where(changed.bool(), params.line_changed_z_min, params.line_z_min).to(z_all.dtype)
    if params.line_kernel != "laplace" and params.line_narrowness > 0:
        # As narrow as a wire: the same line in the Laplacian keeps a share of its sum that a line
        # three or more pixels wide (a rope's strand, the gap between two) does not. Asked of the
        # lines that reach the bar (a few per frame), each summed along its rows directly.
        reaching = along_all & peak & (z_all >= (bar if narrow_from is None else bar.clamp_max(narrow_from)))
        if bool(reaching.any()):
            narrow, narrow_noise = ((laplace["rectified"], laplace["noise"]) if laplace is not None
                                    else rectified_response("laplace"))
            b, x0 = torch.nonzero(reaching, as_tuple=True)
            row_band = _line_geometry(rows_v, y_mid=y_mid, max_tilt=params.max_tilt).band
            row_sign = signs[b[:, None], row_band[None, :], x0[:, None]]  # (N, R): each band in the line's sign
            at = x0[:, None] + tilts[best_tilt[b, x0]][:, None] * (rows_v[None, :] - y_mid)  # (N, R)
            ratio = (_sum_along(narrow.detach(), b, at, row_sign) * narrow_noise[b]
                     / (_sum_along(rectified.detach(), b, at, row_sign) * noise[b]).clamp_min(1e-9))
            along_all = along_all.clone()
            along_all[b, x0] = ratio >= params.line_narrowness
    in_mean = torch.ones_like(along_all)
    if params.line_flank_ratio is not None:
        # A ridge in the mean: the block means averaged along the line must show it as a ridge
        # on a wall whose two sides, 3 px out, are at one level. The response forgives flank
        # differences of a few noise units in every block, and along a rope's or a cable's border
        # or a round cable's middle those add up over the height to a line (docs/detector.md,
        # "A ridge in the mean").
        reaching = (along_all & peak & ~changed.bool()
                    & (z_all >= (bar if narrow_from is None else bar.clamp_max(narrow_from))))
        if bool(reaching.any()):
            b, x0 = torch.nonzero(reaching, as_tuple=True)
            at = x0[:, None] + tilts[best_tilt[b, x0]][:, None] * (rows_v[None, :] - y_mid)  # (N, R)
            in_mean = in_mean.clone()
            in_mean[b, x0] = _ridge_in_mean(y, grid, b, at, signs[b, 0, x0], params.line_flank_ratio,
                                           params.line_shoulder_ratio)
    return {"y": y, "height": height, "camera": camera, "block": block, "kernel": params.line_kernel, "z_all": z_all,
            "passing": along_all & peak, "peak": peak, "bar": bar, "best_tilt": best_tilt, "changed": changed, "signs": signs, "lines": lines, "scores": scores,
            "strength": strength, "noise": noise, "rectified": rectified, "edge": edge, "side_lobe": side_lobe,
            "top_share": top_share, "in_mean": in_mean}


#: A ridge in the mean stands above both its sides 2 px out, each by this share of its contrast at
#: least: a wire on a wall that slopes by a third of its contrast per pixel keeps a third; the
#: corner where a rope's or a cable's border meets the wall stands above one side only.
_BOTH_SIDES_SHARE = 0.1


def _ridge_in_mean(y: torch.Tensor, grid: torch.Tensor, b: torch.Tensor, at: torch.Tensor, sign: torch.Tensor,
                   flank_ratio: float, shoulder_ratio: float | None) -> torch.Tensor:
    """Whether each line ``n`` is a thin ridge of ``sign[n]`` in the mean of the block means ``y``
    ``(B, 1, Hb, W)`` along it (``at`` ``(N, R)``: its x in each row of the rectified block image
    that ``grid`` maps, of image ``b[n]``): ``(N,)`` bool.

    The mean across the line ``P(d)`` (``d`` pixels beside it) must have a peak in the line's
    sign at an offset ``k`` of -1, 0 or 1 (``P(k)`` beyond both neighbours; of several, the one
    that stands out most from its nearer neighbour). There the line's contrast,
    ``c = sign (P(k) - (P(k-2) + P(k+2)) / 2)``, must be at least the flanks' difference
    ``|P(k-3) - P(k+3)|`` over ``flank_ratio``; and where the mean keeps falling away from the
    line from 2 to 4 px out on both sides (the crown of a wider mound or trough), the smaller fall,
    ``sign min(P(k-2) - P(k-4), P(k+2) - P(k+4))``, at most ``shoulder_ratio c``.
    """
    reach = 5
    profile = _mean_profile(y, grid, b, at, reach) * sign[:, None].to(y.dtype)  # (N, 11)

    def at_k(offset: int) -> torch.Tensor:
        return profile.gather(1, k + offset)[:, 0]

    centre = torch.arange(reach - 1, reach + 2, device=y.device)  # k = -1, 0, 1
    margin = torch.minimum(profile[:, centre] - profile[:, centre - 1], profile[:, centre] - profile[:, centre + 1])
    best, index = margin.max(dim=1)
    k = centre[index][:, None]
    left, right = at_k(0) - at_k(-2), at_k(0) - at_k(2)
    contrast = 0.5 * (left + right)
    thin = ((best > 0) & (torch.minimum(left, right) >= _BOTH_SIDES_SHARE * contrast)
            & ((at_k(-3) - at_k(3)).abs() <= flank_ratio * contrast))
    if shoulder_ratio is not None:
        shoulders = torch.minimum(at_k(-2) - at_k(-4), at_k(2) - at_k(4))
        thin &= shoulders <= shoulder_ratio * contrast
    return thin


def _mean_profile(y: torch.Tensor, grid: torch.Tensor, b: torch.Tensor, at: torch.Tensor, reach: int) -> torch.Tensor:
    """``(N, 2 reach + 1)``: the mean along each line ``n`` of the rectified block means (``y``
    ``(B, 1, Hb, W)`` through ``grid``, of image ``b[n]``) ``d`` = -reach ... reach pixels beside
    it (``at`` ``(N, R)``: its x in each rectified row), read between columns by linear
    interpolation, rows outside the raw image weighing nothing.

    Only the strip of columns each line reads is rectified (``grid_sample`` at those grid points
    alone gives the same values, to the bit, as rectifying the whole block image, which added a
    fifth to a frame's time where the second look runs).
    """
    rows, width = grid.shape[1], grid.shape[2]
    span = 2 * reach + 4  # floor(at + d) lies within floor(at) -/+ (reach + 1), and each read takes two columns
    start = torch.floor(at).long() - reach - 1  # (N, R)
    cols = start[:, :, None] + torch.arange(span, device=at.device)  # (N, R, S)
    inside = (cols >= 0) & (cols < width)
    points = grid[0][torch.arange(rows, device=at.device)[None, :, None], cols.clamp(0, width - 1)]  # (N, R, S, 2)
    means = torch.empty(cols.shape, dtype=y.dtype, device=y.device)
    cover = torch.empty_like(means)
    ones = y.new_ones((1, 1) + tuple(y.shape[-2:]))
    for image in torch.unique(b).tolist():
        lines = b == image
        where = points[lines].reshape(1, -1, span, 2)
        for out, source in ((means, y[image:image + 1]), (cover, ones)):
            out[lines] = torch.nn.functional.grid_sample(source, where, mode="bilinear", padding_mode="zeros",
                                                         align_corners=True)[0, 0].reshape(-1, rows, span)
    # Read as _sum_along reads the whole rectified image, every offset at once: (N, 2 reach + 1, R).
    shifted = at[:, None, :] + torch.arange(-reach, reach + 1, device=at.device, dtype=at.dtype)[None, :, None]
    low = torch.floor(shifted)
    frac = (shifted - low).to(y.dtype)
    index = low.long() - start[:, None, :]

    def along(strip: torch.Tensor) -> torch.Tensor:
        strip = (strip * inside).transpose(1, 2)  # (N, S, R)
        return (strip.gather(1, index) * (1 - frac) + strip.gather(1, index + 1) * frac).sum(dim=2)

    return along(means) / along(cover).clamp_min(1e-6)


def _chosen_line(state: dict, params: PlumbParams, agreed: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The line of :func:`_look_lines`'s ``state`` that the second look takes, placed between
    pixels and checked against its own noise; ``agreed`` ``(B, W)``: the lines the other kernel
    agrees with (:func:`_agreement`), which have the agreed bars."""
    y, height, camera, block = state["y"], state["height"], state["camera"], state["block"]
    z_all, best_tilt, changed, signs, lines = (state[key] for key in ("z_all", "best_tilt", "changed", "signs", "lines"))
    scores, strength, noise, edge = state["scores"], state["strength"], state["noise"], state["edge"]
    bar = state["bar"] if agreed is None else torch.where(agreed, state["bar"].clamp_max(params.line_agreed_z_min),
                                                          state["bar"])
    batch, width = z_all.shape
    device = z_all.device
    tilts = lines.tilts
    changes = scores.shape[0]
    margin = torch.where(state["passing"] & state["in_mean"], z_all - bar, torch.full_like(z_all, -math.inf))
    along = torch.isfinite(margin).any(dim=1)
    strongest_z = z_all.max(dim=1).values
    best_margin, x0 = torch.where(along[:, None], margin, z_all).max(dim=1)
    z = z_all.gather(1, x0[:, None])[:, 0]
    tilt_index = best_tilt.gather(1, x0[:, None])[:, 0]
    # Sub-pixel: the lines beside it at its tilt, each band in the sign the line gave it (linear in
    # the response, so the parabola is not pulled by each neighbour's own choice of sign change).
    beside = _band_parts(lines, tilt_index[:, None].expand(batch, width))  # (B, nbands, W)
    line_signs = signs.gather(2, x0[:, None, None].expand(batch, signs.shape[1], 1))  # (B, nbands, 1)
    line = (beside * line_signs).sum(dim=1)  # (B, W)
    near = torch.stack([line.gather(1, (x0 + k).clamp(0, width - 1)[:, None])[:, 0] for k in (-1, 0, 1)], dim=1)
    curvature = near[:, 0] - 2 * near[:, 1] + near[:, 2]
    delta = torch.where(curvature.abs() > 1e-9, 0.5 * (near[:, 0] - near[:, 2]) / curvature,
                        torch.zeros_like(curvature))
    x = x0.to(y.dtype) + delta.clamp(-0.5, 0.5)
    sign_changed = changed.gather(1, x0[:, None])[:, 0].bool()
    found = (best_margin >= 0) & along & torch.isfinite(x)
    stands_out = found.clone()  # before the noise check: the line that _placed_as_turned may move
    noise_z = torch.full_like(z, float("nan"))
    if params.line_noise_z_min is not None and bool(found.any()):
        # The same line against the frame's lines each in units of its own noise (lines differ
        # in noise by up to ~2.4x, see _line_noise): a noise line along pixel columns must not
        # pass for a wire by standing out against lines that read between them.
        scale = _line_noise(camera, height, width, block, params.max_tilt,
                            params.line_kernel).to(device=device, dtype=scores.dtype)
        own = scores.detach() / scale
        own_median, own_spread = _line_profile_scale(own.amax(dim=2)[..., edge:width - edge].flatten(0, 1))
        own_median, own_spread = own_median.view(changes, batch), own_spread.view(changes, batch)
        at_x0 = changed.gather(1, x0[:, None])[:, 0]
        images = torch.arange(batch, device=device)
        noise_z = (own[at_x0, images, tilt_index, x0] - own_median[at_x0, images]) / own_spread[at_x0, images]
        noise_bar = torch.full_like(noise_z, params.line_noise_z_min)
        if agreed is not None and params.line_agreed_noise_z_min is not None:
            noise_bar = torch.where(agreed.gather(1, x0[:, None])[:, 0], params.line_agreed_noise_z_min, noise_bar)
        found &= noise_z >= noise_bar
    # the line's mean response along it, in grey levels (noise cancels: the sums are of response / noise)
    amplitude = strength.gather(0, changed[None])[0].gather(1, x0[:, None])[:, 0] * noise / state["rectified"].shape[1]
    return {"x": x, "tilt": tilts[tilt_index], "z": z, "found": found, "strongest_z": strongest_z,
            "sign_changed": sign_changed, "amplitude": amplitude, "noise_z": noise_z, "stands_out": stands_out}


def _gaussian_offset(y: torch.Tensor, b: torch.Tensor, row: torch.Tensor, col: torch.Tensor, sign: torch.Tensor,
                     guard: int) -> torch.Tensor:
    """Sub-pixel offset of each ridge point ``(b, row, col)`` of ``y`` ``(B, Hb, W)`` from its column.

    The vertex of the parabola through the logarithms of the three values around the point, each
    less the background (the straight line through the two flanks ``guard`` pixels away) and
    times the point's polarity ``sign``: exact for a Gaussian profile on a sloped wall, which a
    thin wire blurred by the lens and the pixel is close to. Where one of the three is not above
    the background (noise, a faint wire), the parabola through the values themselves.

    Notes:
        The three-point parabola through the discrete Laplacian, used before, pulls a 0.46 px
        wire blurred by a 0.5 px PSF toward pixel centres by up to 0.16 px (in 1-D, without
        noise); the Gaussian three-point estimator by under 0.03 px. The bias matters where
        every row puts the wire at the same phase: a wire that is plumb in the raw image.

    References:
        Fisher, R. B. and Naidu, D. K., "A comparison of algorithms for subpixel peak detection",
        in Image Technology, Springer, 1996.
    """
    width = y.shape[-1]

    def at(k: int) -> torch.Tensor:
        return y[b, row, (col + k).clamp(0, width - 1)]

    left, right = at(-guard), at(guard)
    slope = (right - left) / (2 * guard)
    middle = 0.5 * (left + right)
    vm, vc, vp = ((at(k) - (middle + k * slope)) * sign for k in (-1, 0, 1))
    positive = (vm > 0) & (vc > 0) & (vp > 0)
    gm, gc, gp = (torch.log(v.clamp_min(1e-12)) for v in (vm, vc, vp))
    log_curvature = gm - 2 * gc + gp
    curvature = vm - 2 * vc + vp
    gauss = 0.5 * (gm - gp) / log_curvature.clamp_max(-1e-6)
    parabola = 0.5 * (vm - vp) / curvature.clamp_max(-1e-6)
    return torch.where(positive & (log_curvature < 0), gauss,
                       torch.where(curvature < 0, parabola, torch.zeros_like(vc)))


def _refine(u: torch.Tensor, dv: torch.Tensor, w: torch.Tensor, row: torch.Tensor, x0: torch.Tensor,
            t0: torch.Tensor, halfwidth: float, blocks: int) -> tuple[torch.Tensor, ...]:
    """Weighted least squares of ``u = x0 + t dv`` over the points near the line; the fraction of
    blocks holding a point within 1 px of it, the largest share of those in one quarter of the height,
    and the share of those points' weight within 0.5 px of the line."""
    x, t = x0, t0
    for shrink in (1.0, 0.75):
        near = (u - (x + t * dv)).abs() <= halfwidth * shrink
        wn = w * near
        total = wn.sum()
        if total <= 0:
            zero = torch.zeros((), device=u.device)
            return x, t, zero, zero, zero
        mean_dv = (wn * dv).sum() / total
        mean_u = (wn * u).sum() / total
        var_dv = (wn * (dv - mean_dv) ** 2).sum() / total
        cov = (wn * (dv - mean_dv) * (u - mean_u)).sum() / total
        t = torch.where(var_dv > 1e-6, cov / var_dv.clamp_min(1e-6), t)
        x = mean_u - t * mean_dv
    residual = (u - (x + t * dv)).abs()
    near = residual <= 1.0
    rows_hit = torch.zeros(blocks, device=u.device)
    rows_hit[row[near]] = 1.0
    quarters = torch.stack([part.sum() for part in rows_hit.tensor_split(4)])
    wn = w * near
    concentration = (wn * (residual <= 0.5)).sum() / wn.sum().clamp_min(1e-12)
    return x, t, rows_hit.mean(), quarters.max() / quarters.sum().clamp_min(1.0), concentration


class PlumbLineDetector(nn.Module):
    """Module form of :func:`plumb_line` for one camera.

    Example:
        >>> detector = PlumbLineDetector(None)
        >>> image = torch.full((2, 1, 200, 300), 90.0) + torch.randn(2, 1, 200, 300)
        >>> image[1, ..., 150] -= 10.0
        >>> detector(image)["found"].tolist()
        [False, True]
    """

    def __init__(self, camera: CameraModel | None, params: PlumbParams = PlumbParams()) -> None:
        super().__init__()
        self.camera, self.params = camera, params

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        return plumb_line(images, self.camera, params=self.params)


def detect_plumb(images, camera: CameraModel | None, params: PlumbParams = PlumbParams()) -> list[Detection]:
    """:func:`plumb_line` as :class:`Detection` objects; ``images`` is ``(B, H, W)`` or ``(B, 1, H, W)`` uint8."""
    tensor = torch.as_tensor(np.asarray(images)) if not isinstance(images, torch.Tensor) else images
    if tensor.dim() == 3:
        tensor = tensor[:, None]
    with torch.no_grad():
        out = plumb_line(tensor, camera, params=params)
    return [Detection(bool(f), float(x) if f else None, float(z))
            for f, x, z in zip(out["found"].tolist(), out["x"].tolist(), out["z"].tolist())]
