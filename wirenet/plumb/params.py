"""The default detector's settings, :class:`PlumbParams`: every field with its default, the
measurement that chose it (``docs/detector.md``) and its validation."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

from wirenet.ops.thin_ridge import KERNEL_TAPS

#: :func:`column_pattern` counts the stripes of the width in which a column pattern shows.
_COLUMN_PATTERN_STRIPES = 40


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
            this; a sparser line is left to the second look, which must then find it on its own
            (the 1,802 wires the votes find on the sixteen fresh twin seeds have 0.075 or more;
            lines of scattered noise points just over ``z_min``, 0.037, and the sparse lines the
            second look confirmed on frames without a wire, 0.053-0.059).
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
        line_clip: the Laplacian's look of the second look clips its response at this many
            robust standard deviations of the frame's centre term ``L`` before summing it along
            the lines: the sum of clipped values is a Huber-type estimate of the line's mean
            response, which a few blocks of strong grain cannot swing as they swing a plain sum
            (a wire on the cameraman photograph's grain went from z 4.8 to 18.0; in
            white noise it keeps 0.97 of it). The blurred kernel's look is not clipped: its rules
            on the line's side lobes and narrowness were measured on plain sums, and clipped
            they lost strong twin wires. ``None`` (the default): not clipped (docs/detector.md,
            "Clipping the second look's response").
        line_quarter_share: and no quarter of the height may hold more than this share of the
            line's sum, and at most one quarter may be against it: a wire answers along the height
            (fading, perhaps), a crack, a cable's end or a glare streak over part of it. Measured on
            480 rendered twin frames without a wire: the lines reaching ``line_z_min`` (rope gaps)
            put 0.94-1.0 of their sum in one quarter; fading wires that 0.65 rejected, 0.69-0.74.
        line_top_share: nor may the quarter of the height's bands (of 8 block rows) with the
            largest parts, wherever they are: a crack across a quarter's border.
        line_sign_changes: 1: where the second look with one sign all the way down finds no
            line, it looks again, trying every line also with its sign changed once, at one of
            the 7 borders between eighths of the height, each line the likelier of its two
            hypotheses (each in robust standard deviations of its own profile over the frame),
            and takes a line whose sign changes. Steel is specular: a wire can be brighter than
            the wall where it catches the light and darker lower down, and then its signed sum
            cancels. Every line the default finds stays as it is. Off (0) by default: measured
            on cached twin and wall frames, it found 5 more of 436 twin wires and the same wires
            on 448 photographed walls, but it also took a rope scene without a wire for one
            (LtoR session 3, z 51.4) in 1,920 twin frames without a wire, where one sign takes
            none of them (docs/detector.md, "A wire whose sign changes", and "A change of sign
            only where one sign finds nothing" for the fallback's figures).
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
    support_min: float = 0.065
    support_quarter_share: float = 0.9
    point_concentration: float = 0.8
    refine_halfwidth: float = 1.5
    segments: int = 8
    segment_saturation: float = 0.05
    window_z_min: float = 5.0
    window_support_min: float = 0.03
    line_z_min: float | None = 14.0
    line_tolerance: float = 3.0
    line_clip: float | None = None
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
        for name in ("line_flank_ratio", "line_shoulder_ratio", "line_clip"):
            _check_positive_or_none(name, getattr(self, name), "number")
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
        for name in ("hot_pixel_min", "hot_spot_min"):
            _check_positive_or_none(name, getattr(self, name), "number of grey levels")


def _check_positive_or_none(name: str, value: object, what: str) -> None:
    """``value`` is None or a finite real number > 0 (not a bool, not a string)."""
    if value is not None and (isinstance(value, bool) or not (
            isinstance(value, (int, float)) and math.isfinite(value) and value > 0)):
        raise ValueError(f"{name} must be a finite {what} > 0 or None, got {value!r}")


def plumb_overrides(items: Iterable[str]) -> dict[str, object]:
    """``NAME=VALUE`` settings, as typed on a command line, as :class:`PlumbParams` fields.

    Each value is read as its field's default is typed (a whole number, a number or a word; a
    field whose default is None takes a number) and ``None`` as None, so ``["line_sign_changes=1", "hot_pixel_min=None"]`` gives ``{"line_sign_changes":
    1, "hot_pixel_min": None}``. The settings are checked together as :class:`PlumbParams` checks them.

    Raises:
        ValueError: an item that is not ``NAME=VALUE``, a name that is not a field, a value
            that does not read as the field's type, or settings :class:`PlumbParams` refuses;
            the message names the item (or the field).

    Example:
        >>> plumb_overrides(["line_sign_changes=1", "hot_pixel_min=None"])
        {'line_sign_changes': 1, 'hot_pixel_min': None}
    """
    fields = [f.name for f in dataclasses.fields(PlumbParams)]
    defaults = PlumbParams()
    out: dict[str, object] = {}
    for item in items:
        name, equals, text = item.partition("=")
        if not equals or name not in fields or not text:
            raise ValueError(f"{item!r}: expected NAME=VALUE with NAME one of {', '.join(fields)}")
        default = getattr(defaults, name)
        kind = float if default is None else type(default)
        if text == "None":
            out[name] = None
        else:
            try:
                out[name] = kind(text)
            except ValueError:
                what = {int: "whole number", float: "number"}.get(kind, kind.__name__)
                raise ValueError(f"{item!r}: {text!r} is not a {what}") from None
    PlumbParams(**out)  # the settings' own checks, with their messages
    return out
