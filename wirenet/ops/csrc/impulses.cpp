// A sensor's hot and dead pixels in 8-bit frames: single pixels and spots up to 3 px across.
//
// wirenet.ops.impulse_pixels finds, on chosen rows of (B, H, W) uint8 frames, the pixels that
// stand `single_min` or more above (hot) or below (dead) all eight neighbours, and the centres of
// spots: a pixel at least as bright (dark) as its eight neighbours and `spot_min` or more above
// (below) every pixel of the ring two pixels out, and `spread` times that ring's range. The
// tensor code computes the same with element-wise operations over whole rows; here each row's
// neighbourhood maxima and minima stay in small buffers in the cache, and the tests are
// branch-free loops over the row that the compiler vectorises. The answers are the same, so the
// callers' results are equal to the bit. pybind11 alone is included, as in the other loops.

#include <pybind11/pybind11.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "buffers.h"

namespace py = pybind11;
using wirenet::checked;

namespace {

// out[x] = max (min) of src[x - reach .. x + reach], for x in [reach, width - reach)
template <bool High>
inline void span(const uint8_t* __restrict__ src, int64_t width, int reach, uint8_t* __restrict__ out) {
  auto pick = [](uint8_t u, uint8_t v) { return High ? std::max(u, v) : std::min(u, v); };
  if (reach == 1) {
    for (int64_t x = 1; x < width - 1; ++x) out[x] = pick(pick(src[x - 1], src[x]), src[x + 1]);
  } else {
    for (int64_t x = 2; x < width - 2; ++x)
      out[x] = pick(pick(pick(src[x - 2], src[x - 1]), pick(src[x], src[x + 1])), src[x + 2]);
  }
}

struct Row {
  std::vector<uint8_t> near_high, near_low, far_high, far_low, a, b;
  std::vector<uint8_t> code;
  explicit Row(int64_t width)
      : near_high(width), near_low(width), far_high(width), far_low(width), a(width), b(width), code(width) {}
};

// codes of row y of one frame: 1 hot pixel, 2 dead pixel, 3 hot spot, 4 dead spot, 0 none
WIRENET_VECTOR_CLONES void codes_of_row(const uint8_t* frame, int64_t height, int64_t width, int64_t y,
                                        int single_min, int spot_min, int spread, Row& row) {
  const uint8_t* __restrict__ up = frame + (y - 1) * width;
  const uint8_t* __restrict__ mid = frame + y * width;
  const uint8_t* __restrict__ down = frame + (y + 1) * width;
  uint8_t* __restrict__ code = row.code.data();
  uint8_t* __restrict__ a = row.a.data();
  uint8_t* __restrict__ b = row.b.data();
  uint8_t* __restrict__ nh = row.near_high.data();
  uint8_t* __restrict__ nl = row.near_low.data();
  uint8_t* __restrict__ fh = row.far_high.data();
  uint8_t* __restrict__ fl = row.far_low.data();
  std::fill(code, code + width, 0);
  // the eight neighbours' maximum and minimum
  span<true>(up, width, 1, a);
  span<true>(down, width, 1, b);
  for (int64_t x = 1; x < width - 1; ++x) nh[x] = std::max(std::max(a[x], b[x]), std::max(mid[x - 1], mid[x + 1]));
  span<false>(up, width, 1, a);
  span<false>(down, width, 1, b);
  for (int64_t x = 1; x < width - 1; ++x) nl[x] = std::min(std::min(a[x], b[x]), std::min(mid[x - 1], mid[x + 1]));
  if (single_min > 0) {
    for (int64_t x = 1; x < width - 1; ++x) {
      const int p = mid[x];
      code[x] = static_cast<uint8_t>((p - nh[x] >= single_min) + 2 * (nl[x] - p >= single_min));
    }
  }
  if (spot_min <= 0 || y < 2 || y > height - 3 || width < 5) return;
  const uint8_t* __restrict__ up2 = frame + (y - 2) * width;
  const uint8_t* __restrict__ down2 = frame + (y + 2) * width;
  // the ring two pixels out: rows y -+ 2 over x - 2 .. x + 2, and rows y - 1 .. y + 1 at x -+ 2
  span<true>(up2, width, 2, a);
  span<true>(down2, width, 2, b);
  for (int64_t x = 2; x < width - 2; ++x) {
    const uint8_t sides = std::max(std::max(std::max(up[x - 2], up[x + 2]), std::max(mid[x - 2], mid[x + 2])),
                                   std::max(down[x - 2], down[x + 2]));
    fh[x] = std::max(std::max(a[x], b[x]), sides);
  }
  span<false>(up2, width, 2, a);
  span<false>(down2, width, 2, b);
  for (int64_t x = 2; x < width - 2; ++x) {
    const uint8_t sides = std::min(std::min(std::min(up[x - 2], up[x + 2]), std::min(mid[x - 2], mid[x + 2])),
                                   std::min(down[x - 2], down[x + 2]));
    fl[x] = std::min(std::min(a[x], b[x]), sides);
  }
  for (int64_t x = 2; x < width - 2; ++x) {
    const int p = mid[x];
    const int range = spread * (fh[x] - fl[x]);
    const int above = p - fh[x];
    const int below = fl[x] - p;
    const int hot = (p >= nh[x]) & (above >= spot_min) & (above >= range);
    const int dead = (p <= nl[x]) & (below >= spot_min) & (below >= range);
    const int spot = hot * 3 + dead * 4;  // never both: a hot centre is above the ring, a dead one below
    code[x] = static_cast<uint8_t>(spot ? spot : code[x]);
  }
}

// the positions of the non-zero codes of a row, eight bytes at a time (most are zero)
inline void collect(const uint8_t* code, int64_t width, int64_t base, int64_t cap, int64_t& found,
                    int64_t* out_position, uint8_t* out_code) {
  int64_t x = 0;
  for (; x + 8 <= width; x += 8) {
    uint64_t word;
    std::memcpy(&word, code + x, 8);
    if (word == 0) continue;
    for (int64_t k = x; k < x + 8; ++k) {
      if (code[k] == 0) continue;
      if (found < cap) {
        out_position[found] = base + k;
        out_code[found] = code[k];
      }
      ++found;
    }
  }
  for (; x < width; ++x) {
    if (code[x] == 0) continue;
    if (found < cap) {
      out_position[found] = base + x;
      out_code[found] = code[x];
    }
    ++found;
  }
}

// pixels (B, H, W) uint8; rows (R,) int64, each in [1, H - 2], ascending; positions (cap,) int64
// and codes (cap,) uint8: out, frame-major, then row, then x. single_min, spot_min: grey levels,
// 0 turns a test off. Returns how many were found; only the first cap are written.
int64_t find_impulses(const py::buffer& pixels, const py::buffer& rows, int single_min, int spot_min, int spread,
                      const py::buffer& positions, const py::buffer& codes) {
  const py::buffer_info image = checked(pixels, "pixels", py::format_descriptor<uint8_t>::format(), 3);
  const py::buffer_info row_info = checked(rows, "rows", py::format_descriptor<int64_t>::format(), 1);
  const py::buffer_info position_info = checked(positions, "positions", py::format_descriptor<int64_t>::format(), 1);
  const py::buffer_info code_info = checked(codes, "codes", py::format_descriptor<uint8_t>::format(), 1);
  const int64_t batch = image.shape[0], height = image.shape[1], width = image.shape[2];
  const int64_t count = row_info.shape[0], cap = position_info.shape[0];
  if (code_info.shape[0] != cap) throw std::invalid_argument("positions and codes must be as long");
  if (single_min < 0 || spot_min < 0 || spread < 0) throw std::invalid_argument("thresholds must be >= 0");
  const auto* frames = static_cast<const uint8_t*>(image.ptr);
  const auto* chosen = static_cast<const int64_t*>(row_info.ptr);
  for (int64_t k = 0; k < count; ++k) {
    if (chosen[k] < 1 || chosen[k] > height - 2 || (k > 0 && chosen[k] <= chosen[k - 1]))
      throw std::invalid_argument("rows must ascend within [1, H - 2], got " + std::to_string(chosen[k]));
  }
  auto* out_position = static_cast<int64_t*>(position_info.ptr);
  auto* out_code = static_cast<uint8_t*>(code_info.ptr);
  int64_t found = 0;
  if (width < 3) return 0;
  py::gil_scoped_release release;
  Row row(width);
  for (int64_t b = 0; b < batch; ++b) {
    const uint8_t* frame = frames + b * height * width;
    for (int64_t k = 0; k < count; ++k) {
      const int64_t y = chosen[k];
      codes_of_row(frame, height, width, y, single_min, spot_min, spread, row);
      collect(row.code.data(), width, (b * height + y) * width, cap, found, out_position, out_code);
    }
  }
  return found;
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "wirenet.ops.impulse_pixels's hot and dead pixels and spots for 8-bit CPU frames";
  m.def("find_impulses", &find_impulses, py::arg("pixels"), py::arg("rows"), py::arg("single_min"),
        py::arg("spot_min"), py::arg("spread"), py::arg("positions"), py::arg("codes"));
}
