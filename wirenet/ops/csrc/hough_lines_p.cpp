// cv2.HoughLinesP's sequential algorithm as one loop over the edge points, for CPU tensors.
//
// The algorithm is sequential: every walk clears pixels and takes votes out of the accumulator
// that later points read. wirenet.ops.hough_probabilistic replays it in chunks of tensor
// operations (any device); on a CPU this loop does the same work without that replay's per-step
// costs. The semantics, which both implementations follow and the tests check against cv2:
//
//  * edge points are listed row by row and visited in the order OpenCV's multiply-with-carry
//    generator (seeded 2**64 - 1) draws them, each drawn point replaced by the last remaining one;
//  * a point an earlier walk cleared is skipped; otherwise it votes once per angle n into cell
//    round(x * cos_n + y * sin_n) + (num_rho - 1) / 2 (float32 products and sum, rounded half to
//    even) and keeps the first angle with the most votes;
//  * at `threshold` votes or more it walks both ways along that angle's line in 16.16 fixed
//    point, each way until the border or more than `max_line_gap` empty steps, and clears the
//    edge pixels up to each end; when the ends lie `min_line_length` apart along x or y the
//    segment is kept and the cleared pixels' votes (all angles, visited or not) are taken out.
//
// Only pybind11 is included, so that the first build takes seconds, not the minute that
// torch/extension.h costs. Buffers come in through the buffer protocol (numpy views of tensors).

#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <climits>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "buffers.h"

namespace py = pybind11;
using wirenet::checked;
using wirenet::run_parallel;

namespace {

constexpr int kShift = 16;  // the walk's fixed point
constexpr uint64_t kGeneratorMultiplier = 4164903690ULL;

struct Grid {
  int num_angle;
  int num_rho;
  const float* tab_cos;  // cos(n theta) / rho
  const float* tab_sin;  // sin(n theta) / rho
  std::vector<int32_t> row_base;  // flat offset of angle n's row plus the offset of rho = 0
};

struct Options {
  int threshold;
  int min_line_length;
  int max_line_gap;
};

struct Point {
  int x, y;
};

// round half to even (the default rounding mode), as cvRound does: one instruction where there is
// one (std::nearbyint is a library call that keeps the floating-point flags)
inline int rounded(float value) {
#if defined(__SSE2__)
  return _mm_cvtss_si32(_mm_set_ss(value));
#else
  return static_cast<int>(std::lrintf(value));
#endif
}

// The flat accumulator cell of point (x, y) for every angle: round(x cos_n + y sin_n) plus the
// row's base, from two float32 products and their float32 sum, each rounded (the build forbids
// FMA contraction; the vector and the scalar forms compute the same).
void point_cells(const Grid& grid, int x, int y, int32_t* cells) {
  const float fx = static_cast<float>(x), fy = static_cast<float>(y);
  int n = 0;
#if defined(__SSE2__)
  const __m128 xs = _mm_set1_ps(fx), ys = _mm_set1_ps(fy);
  for (; n + 4 <= grid.num_angle; n += 4) {
    const __m128 sum = _mm_add_ps(_mm_mul_ps(xs, _mm_loadu_ps(grid.tab_cos + n)),
                                  _mm_mul_ps(ys, _mm_loadu_ps(grid.tab_sin + n)));
    const __m128i base = _mm_loadu_si128(reinterpret_cast<const __m128i*>(grid.row_base.data() + n));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(cells + n), _mm_add_epi32(_mm_cvtps_epi32(sum), base));
  }
#endif
  for (; n < grid.num_angle; ++n) {
    const float along = fx * grid.tab_cos[n];
    const float across = fy * grid.tab_sin[n];
    cells[n] = rounded(along + across) + grid.row_base[n];
  }
}

// The fixed-point walk from a point along one angle's line (direction (-sin, cos)).
struct Walk {
  bool one_column_per_step;  // |dx| > |dy|: step one column, y in 16.16
  int64_t x0, y0, dx, dy;

  Walk(const Grid& grid, int n, Point p) {
    const float a = -grid.tab_sin[n];
    const float b = grid.tab_cos[n];
    one_column_per_step = std::fabs(a) > std::fabs(b);
    const float scale = static_cast<float>(1 << kShift);
    if (one_column_per_step) {
      dx = a > 0 ? 1 : -1;
      dy = rounded(b * scale / std::fabs(a));
      x0 = p.x;
      y0 = (static_cast<int64_t>(p.y) << kShift) + (1 << (kShift - 1));
    } else {
      dy = b > 0 ? 1 : -1;
      dx = rounded(a * scale / std::fabs(b));
      x0 = (static_cast<int64_t>(p.x) << kShift) + (1 << (kShift - 1));
      y0 = p.y;
    }
  }

  // the pixel after `t` steps in direction `sign` (+1 or -1)
  inline Point at(int64_t t, int sign) const {
    const int64_t x = x0 + sign * t * dx;
    const int64_t y = y0 + sign * t * dy;
    if (one_column_per_step) return {static_cast<int>(x), static_cast<int>(y >> kShift)};
    return {static_cast<int>(x >> kShift), static_cast<int>(y)};
  }
};

// Vote is the accumulator's cell type: int16_t where no cell can leave its range (see
// votes_fit_16_bits), which halves the accumulator (5 MB at 4000 x 3000) that every vote reads
// at a scattered cell: 10-20 % less time on LtoR FCH maps, one thread (docs/speed.md); int32_t otherwise.
template <typename Vote>
void replay_image(const uint8_t* edges, int height, int width, const Grid& grid, const Options& options,
                  std::vector<int32_t>& segments) {
  // the mask of edge points not cleared yet is a copy of the map (non-zero: an edge point)
  const size_t pixels = static_cast<size_t>(height) * width;
  std::vector<uint8_t> mask(edges, edges + pixels);
  std::vector<Point> points;
  // row-major, eight bytes at a time past the zeros: a Canny map is mostly empty
  size_t at = 0;
  while (at < pixels) {
    if (at + 8 <= pixels) {
      uint64_t word;
      std::memcpy(&word, edges + at, 8);
      if (word == 0) {
        at += 8;
        continue;
      }
    }
    for (const size_t end = std::min(at + 8, pixels); at < end; ++at) {
      if (edges[at]) points.push_back({static_cast<int>(at % width), static_cast<int>(at / width)});
    }
  }
  if (points.empty()) return;
  std::vector<Vote> votes(static_cast<size_t>(grid.num_angle) * grid.num_rho, 0);
  std::vector<int32_t> cells(grid.num_angle);
  auto on_mask = [&](Point p) -> uint8_t& { return mask[static_cast<size_t>(p.y) * width + p.x]; };
  auto inside = [&](Point p) { return p.x >= 0 && p.x < width && p.y >= 0 && p.y < height; };

  uint64_t state = ~0ULL;
  for (size_t remaining = points.size(); remaining > 0; --remaining) {
    state = static_cast<uint64_t>(static_cast<uint32_t>(state)) * kGeneratorMultiplier + (state >> 32);
    const size_t drawn = static_cast<uint32_t>(state) % static_cast<uint32_t>(remaining);
    const Point point = points[drawn];
    points[drawn] = points[remaining - 1];
    if (!on_mask(point)) continue;

    int best_votes = options.threshold - 1, best_angle = 0;
    point_cells(grid, point.x, point.y, cells.data());
    for (int n = 0; n < grid.num_angle; ++n) {
      const int count = ++votes[cells[n]];
      if (best_votes < count) {
        best_votes = count;
        best_angle = n;
      }
    }
    if (best_votes < options.threshold) continue;

    const Walk walk(grid, best_angle, point);
    Point ends[2] = {point, point};
    for (int side = 0; side < 2; ++side) {
      const int sign = side == 0 ? 1 : -1;
      int gap = 0;
      for (int64_t t = 0;; ++t) {
        const Point p = walk.at(t, sign);
        if (!inside(p)) break;
        if (on_mask(p)) {
          gap = 0;
          ends[side] = p;
        } else if (++gap > options.max_line_gap) {
          break;
        }
      }
    }
    const bool kept = std::abs(ends[1].x - ends[0].x) >= options.min_line_length ||
                      std::abs(ends[1].y - ends[0].y) >= options.min_line_length;
    for (int side = 0; side < 2; ++side) {
      const int sign = side == 0 ? 1 : -1;
      for (int64_t t = 0;; ++t) {
        const Point p = walk.at(t, sign);
        uint8_t& edge = on_mask(p);
        if (edge) {
          if (kept) {
            point_cells(grid, p.x, p.y, cells.data());
            for (int n = 0; n < grid.num_angle; ++n) --votes[cells[n]];
          }
          edge = 0;
        }
        if (p.x == ends[side].x && p.y == ends[side].y) break;
      }
    }
    if (kept) segments.insert(segments.end(), {ends[0].x, ends[0].y, ends[1].x, ends[1].y});
  }
}

// Whether every cell's count stays within int16_t. A pixel adds 1 to a cell when it votes and takes
// 1 out when a kept segment clears it, once each, so a cell's count lies within +-(the pixels that
// round into it). For angle n those satisfy |x a + y b - rho| <= 1/2 with (a, b) the angle's table
// entries: where |b| >= |a|, each column holds the y of an interval 1 / |b| long, at most
// floor(1 / |b|) + 1 of them, and where |a| > |b| each row does. A spare pixel per column or row
// covers the float32 rounding of the tables.
bool votes_fit_16_bits(const Grid& grid, int height, int width) {
  double longest = 0.0;
  for (int n = 0; n < grid.num_angle; ++n) {
    const double larger = std::max(std::fabs(static_cast<double>(grid.tab_cos[n])),
                                   std::fabs(static_cast<double>(grid.tab_sin[n])));
    if (larger <= 0.0) return false;
    longest = std::max(longest, 1.0 / larger);
  }
  const double per_line = std::floor(longest) + 2.0;
  return per_line * std::max(height, width) <= static_cast<double>(INT16_MAX);
}

// (B, H, W) uint8 edge maps -> per image the segments' x1, y1, x2, y2 in a flat list
std::vector<std::vector<int32_t>> hough_lines_p(const py::buffer& edges, const py::buffer& tab_cos,
                                                const py::buffer& tab_sin, int num_rho, int threshold,
                                                int min_line_length, int max_line_gap, int threads) {
  const py::buffer_info maps = checked(edges, "edges", py::format_descriptor<uint8_t>::format(), 3);
  const py::buffer_info cos_info = checked(tab_cos, "tab_cos", py::format_descriptor<float>::format(), 1);
  const py::buffer_info sin_info = checked(tab_sin, "tab_sin", py::format_descriptor<float>::format(), 1);
  if (cos_info.shape[0] != sin_info.shape[0] || cos_info.shape[0] < 1 || num_rho < 1) {
    throw std::invalid_argument("tab_cos and tab_sin must hold the same number (>= 1) of angles, num_rho >= 1");
  }
  const int batch = static_cast<int>(maps.shape[0]);
  const int height = static_cast<int>(maps.shape[1]);
  const int width = static_cast<int>(maps.shape[2]);
  const int num_angle = static_cast<int>(cos_info.shape[0]);
  if (static_cast<int64_t>(num_angle) * num_rho > INT32_MAX) {
    throw std::invalid_argument("the accumulator must hold fewer than 2**31 cells, got " + std::to_string(num_angle) +
                                " angles x " + std::to_string(num_rho) + " distances");
  }
  Grid grid{num_angle, num_rho, static_cast<const float*>(cos_info.ptr), static_cast<const float*>(sin_info.ptr), {}};
  for (int n = 0; n < num_angle; ++n) grid.row_base.push_back(n * num_rho + (num_rho - 1) / 2);
  const Options options{threshold, min_line_length, max_line_gap};
  const auto* data = static_cast<const uint8_t*>(maps.ptr);
  std::vector<std::vector<int32_t>> found(batch);
  {
    py::gil_scoped_release release;
    // each image to the next free thread (maps differ in work by 10x and more), with its own mask
    // and accumulator: the images share nothing
    const bool narrow = votes_fit_16_bits(grid, height, width);
    run_parallel(batch, threads, [&](int64_t b) {
      const uint8_t* map = data + static_cast<size_t>(b) * height * width;
      if (narrow) {
        replay_image<int16_t>(map, height, width, grid, options, found[b]);
      } else {
        replay_image<int32_t>(map, height, width, grid, options, found[b]);
      }
    });
  }
  return found;
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "cv2.HoughLinesP's sequential loop for CPU edge maps (see wirenet.ops.hough_probabilistic)";
  m.def("hough_lines_p", &hough_lines_p, py::arg("edges"), py::arg("tab_cos"), py::arg("tab_sin"),
        py::arg("num_rho"), py::arg("threshold"), py::arg("min_line_length"), py::arg("max_line_gap"),
        py::arg("threads"));
}
