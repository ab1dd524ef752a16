// cv2.Canny on 8-bit images with the 3 x 3 aperture, as one pass over the rows and a flood, for CPU tensors.
//
// wirenet.ops.canny's tensor path writes the int32 magnitude, the sector, the marks and a link
// code as full-size images (about 100 MB at 4000 x 3000) and floods with tensor operations. This
// loop computes the same integers a few rows at a time (three rows of magnitude, in the cache)
// and marks each pixel: 1 an NMS survivor with m > low, 2 one also with m > high. Then a
// depth-first flood from the strong pixels through 8-connected candidates sets the edges to 255
// and the rest to 0: the set of candidates connected to a strong pixel, which is what the
// tensor path's breadth-first flood (and OpenCV's stack) finds.
//
// The integers are OpenCV's (see wirenet.ops.canny for each rule): int Sobel with
// BORDER_REPLICATE, m = |dx| + |dy| or dx^2 + dy^2, 0 outside the image; the sector by x = |dx|,
// y = |dy| << 15 against x * 13573 and x * (13573 + 2^16); NMS m > previous and m >= next for the
// horizontal and vertical sectors, strict both ways on the diagonals; thresholds already floored
// and clamped by the caller. Only pybind11 is included, as in the other loops.

#include <pybind11/pybind11.h>

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "buffers.h"

namespace py = pybind11;
using wirenet::checked;
using wirenet::run_parallel;

namespace {

constexpr int32_t kTg22 = 13573;
constexpr int32_t kTg67 = kTg22 + (1 << 16);
constexpr uint8_t kCandidate = 1, kStrong = 2, kEdge = 255;  // kStrong = kCandidate + 1: the marks add them
// sector codes: horizontal 0, vertical 1, diagonal with dx, dy of one sign 2, of opposite signs 3
constexpr uint8_t kVertical = 1, kDiagonal = 2;

struct Image {
  const uint8_t* pixels;
  int64_t height, width;
};

// one pixel's magnitude and sector from its Sobel derivatives, without branches (the loops below
// vectorise only so: the sector changes from pixel to pixel and would defeat branch prediction)
__attribute__((always_inline)) inline void gradient_at(int32_t dx, int32_t dy, bool l2, int32_t& mag, uint8_t& sector) {
  const int32_t ax = dx < 0 ? -dx : dx, ay = dy < 0 ? -dy : dy;
  mag = l2 ? dx * dx + dy * dy : ax + ay;
  const int32_t ys = ay << 15;
  const int32_t horizontal = ax * kTg22 > ys, vertical = ys > ax * kTg67;
  const int32_t diagonal = 1 - (horizontal | vertical);
  const int32_t opposite = static_cast<int32_t>(static_cast<uint32_t>(dx ^ dy) >> 31);
  sector = static_cast<uint8_t>(vertical | (diagonal << 1) | (diagonal & opposite));
}

// magnitude (with a 0 on each side: mag[x + 1]) and sector of row y; a zero row outside the image
// the interior columns of one row (no border cases, no aliasing: the loop vectorises)
template <bool L2>
WIRENET_VECTOR_CLONES void gradient_interior(const uint8_t* __restrict__ up, const uint8_t* __restrict__ mid,
                                             const uint8_t* __restrict__ down, int64_t w, int32_t* __restrict__ mag,
                                             uint8_t* __restrict__ sector) {
#pragma GCC ivdep
  for (int64_t x = 1; x < w - 1; ++x) {
    const int32_t dx = (up[x + 1] - up[x - 1]) + 2 * (mid[x + 1] - mid[x - 1]) + (down[x + 1] - down[x - 1]);
    const int32_t dy = (down[x - 1] + 2 * down[x] + down[x + 1]) - (up[x - 1] + 2 * up[x] + up[x + 1]);
    gradient_at(dx, dy, L2, mag[x + 1], sector[x]);
  }
}

// magnitude (with a 0 on each side: mag[x + 1]) and sector of row y; a zero row outside the image
void gradient_row(const Image& im, int64_t y, bool l2, int32_t* mag, uint8_t* sector) {
  const int64_t w = im.width;
  if (y < 0 || y >= im.height) {
    std::fill(mag, mag + w + 2, 0);
    return;
  }
  const uint8_t* up = im.pixels + std::max<int64_t>(y - 1, 0) * w;
  const uint8_t* mid = im.pixels + y * w;
  const uint8_t* down = im.pixels + std::min<int64_t>(y + 1, im.height - 1) * w;
  mag[0] = mag[w + 1] = 0;
  auto at = [&](int64_t x, int64_t l, int64_t r) {  // l, r: the neighbours' columns (BORDER_REPLICATE)
    const int32_t dx = (up[r] - up[l]) + 2 * (mid[r] - mid[l]) + (down[r] - down[l]);
    const int32_t dy = (down[l] + 2 * down[x] + down[r]) - (up[l] + 2 * up[x] + up[r]);
    gradient_at(dx, dy, l2, mag[x + 1], sector[x]);
  };
  at(0, 0, std::min<int64_t>(1, w - 1));
  if (l2) {
    gradient_interior<true>(up, mid, down, w, mag, sector);
  } else {
    gradient_interior<false>(up, mid, down, w, mag, sector);
  }
  if (w > 1) at(w - 1, w - 2, w - 1);
}

// the marks of one row from the magnitude of it and its neighbours and its sector
WIRENET_VECTOR_CLONES void mark_row(const int32_t* __restrict__ pv, const int32_t* __restrict__ cu,
                                    const int32_t* __restrict__ nx, const uint8_t* __restrict__ sc, int64_t w,
                                    int32_t low, int32_t high, uint8_t* __restrict__ marks) {
#pragma GCC ivdep
  for (int64_t x = 0; x < w; ++x) {
    const int32_t m = cu[x + 1];
    const int32_t s = sc[x];
    const int32_t keep_h = (m > cu[x]) & (m >= cu[x + 2]);            // left, right
    const int32_t keep_v = (m > pv[x + 1]) & (m >= nx[x + 1]);        // up, down
    const int32_t keep_same = (m > pv[x]) & (m > nx[x + 2]);          // up-left, down-right
    const int32_t keep_opposite = (m > pv[x + 2]) & (m > nx[x]);      // up-right, down-left
    const int32_t keep = ((s == 0) & keep_h) | ((s == kVertical) & keep_v) | ((s == kDiagonal) & keep_same) |
                         ((s == (kDiagonal | 1)) & keep_opposite);
    const int32_t candidate = keep & (m > low);
    marks[x] = static_cast<uint8_t>(candidate + (candidate & (m > high)));  // 1, or 2 when strong
  }
}

// marks of rows [y0, y1) of one image into out (its own rows)
void mark_rows(const Image& im, int64_t y0, int64_t y1, bool l2, int32_t low, int32_t high, uint8_t* out) {
  const int64_t w = im.width;
  std::vector<int32_t> rows(3 * (w + 2));
  std::vector<uint8_t> sectors(2 * w);
  int32_t* prev = rows.data();
  int32_t* cur = prev + (w + 2);
  int32_t* next = cur + (w + 2);
  uint8_t* sector_cur = sectors.data();
  uint8_t* sector_next = sector_cur + w;
  gradient_row(im, y0 - 1, l2, prev, sector_next);
  gradient_row(im, y0, l2, cur, sector_cur);
  gradient_row(im, y0 + 1, l2, next, sector_next);
  for (int64_t y = y0; y < y1; ++y) {
    mark_row(prev, cur, next, sector_cur, w, low, high, out + y * w);
    std::swap(prev, cur);
    std::swap(cur, next);
    std::swap(sector_cur, sector_next);
    gradient_row(im, y + 2, l2, next, sector_next);
  }
}

// candidates connected to a strong pixel -> 255, every other pixel -> 0 (one image)
void flood(uint8_t* marks, int64_t height, int64_t width) {
  const int64_t n = height * width;
  std::vector<int64_t> stack;
  uint8_t* at = marks;
  uint8_t* const end = marks + n;
  while ((at = static_cast<uint8_t*>(std::memchr(at, kStrong, static_cast<size_t>(end - at)))) != nullptr) {
    *at = kEdge;
    stack.push_back(at - marks);
    while (!stack.empty()) {
      const int64_t p = stack.back();
      stack.pop_back();
      const int64_t y = p / width, x = p - y * width;
      for (int64_t dy = -1; dy <= 1; ++dy) {
        const int64_t yy = y + dy;
        if (yy < 0 || yy >= height) continue;
        for (int64_t dx = -1; dx <= 1; ++dx) {
          const int64_t xx = x + dx;
          if (xx < 0 || xx >= width) continue;
          uint8_t& q = marks[yy * width + xx];
          if (q == kCandidate || q == kStrong) {
            q = kEdge;
            stack.push_back(yy * width + xx);
          }
        }
      }
    }
    ++at;
  }
  for (int64_t i = 0; i < n; ++i) marks[i] = marks[i] == kEdge ? kEdge : 0;
}

// image (B, H, W) uint8; low, high (B,) int32 (OpenCV's floored thresholds in the magnitude's
// units, at least -1); out (B, H, W) uint8: cv2.Canny(image, ..., apertureSize=3, L2gradient=l2)
void canny_edges(const py::buffer& image, const py::buffer& low, const py::buffer& high, bool l2,
                 const py::buffer& out, int threads) {
  const py::buffer_info src = checked(image, "image", "B", 3);
  const py::buffer_info low_info = checked(low, "low", "i", 1);
  const py::buffer_info high_info = checked(high, "high", "i", 1);
  py::buffer_info dst = checked(out, "out", "B", 3);
  if (dst.readonly) throw std::invalid_argument("out must be writable");
  const int64_t batch = src.shape[0], height = src.shape[1], width = src.shape[2];
  if (dst.shape[0] != batch || dst.shape[1] != height || dst.shape[2] != width || low_info.shape[0] != batch ||
      high_info.shape[0] != batch) {
    throw std::invalid_argument("image, low, high and out do not agree in shape");
  }
  const auto* pixels = static_cast<const uint8_t*>(src.ptr);
  const auto* lows = static_cast<const int32_t*>(low_info.ptr);
  const auto* highs = static_cast<const int32_t*>(high_info.ptr);
  auto* marks = static_cast<uint8_t*>(dst.ptr);
  const int64_t plane = height * width;
  py::gil_scoped_release release;
  // stripes of rows: enough for every thread, each recomputing the magnitude of one row above and below
  const int64_t stripe = std::max<int64_t>(64, (height + 2 * threads - 1) / std::max(1, 2 * threads));
  const int64_t stripes = (height + stripe - 1) / stripe;
  run_parallel(batch * stripes, threads, [&](int64_t k) {
    const int64_t b = k / stripes, y0 = (k % stripes) * stripe;
    const Image im{pixels + b * plane, height, width};
    mark_rows(im, y0, std::min(height, y0 + stripe), l2, lows[b], highs[b], marks + b * plane);
  });
  run_parallel(batch, threads, [&](int64_t b) { flood(marks + b * plane, height, width); });
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "wirenet.ops.canny's exact Canny (aperture 3) for CPU tensors (see wirenet.ops.canny._canny_exact)";
  m.def("canny_edges", &canny_edges, py::arg("image"), py::arg("low"), py::arg("high"), py::arg("l2"),
        py::arg("out"), py::arg("threads"));
}
