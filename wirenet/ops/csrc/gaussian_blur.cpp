// cv2.GaussianBlur's 8-bit fixed-point path, as one loop over the rows, for CPU tensors.
//
// wirenet.ops.gaussian_blur reproduces it with integer kernels kx, ky that each sum to 256:
// h = sum_j kx_j src (horizontal, at most 255 * 256), acc = sum_i ky_i h (16 fractional bits), out
// = (acc + 2^15) >> 16, BORDER_REFLECT_101 on both axes (the caller passes the reflected source
// index of every padded column and row, reflected as often as a kernel larger than the image
// needs). The tensor path sums in float32, exact since every partial sum is an integer below 2^24;
// this loop sums in int32, so the values are equal to the bit. A stripe of rows at a time: its
// horizontal sums stay in the cache instead of going through memory as a full image. Only
// pybind11 is included, as in the other loops.

#include <pybind11/pybind11.h>

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <stdexcept>
#include <string>
#include <vector>

#include "buffers.h"

namespace py = pybind11;
using wirenet::checked;
using wirenet::run_parallel;

namespace {

// h[x] = sum_j kx[j] * padded[x + j], x < width; in 16 bits, since the kernel's taps are
// non-negative and sum to at most 256 (checked by the caller): h <= 255 * 256
WIRENET_VECTOR_CLONES void horizontal(const uint8_t* __restrict__ padded, const uint16_t* __restrict__ kx, int64_t nx,
                                      int64_t width, uint16_t* __restrict__ h) {
  std::fill(h, h + width, 0);
  for (int64_t j = 0; j < nx; ++j) {
    const uint16_t k = kx[j];
    if (k == 0) continue;
    const uint8_t* src = padded + j;
    for (int64_t x = 0; x < width; ++x) h[x] = static_cast<uint16_t>(h[x] + k * src[x]);
  }
}

// out[x] = (sum_i ky[i] * rows[i][x] + 2^15) >> 16
template <typename Out>
WIRENET_VECTOR_CLONES void vertical(const uint16_t* const* rows, const int32_t* __restrict__ ky, int64_t ny,
                                    int64_t width, int32_t* __restrict__ acc, Out* __restrict__ out) {
  std::fill(acc, acc + width, 1 << 15);
  for (int64_t i = 0; i < ny; ++i) {
    const int32_t k = ky[i];
    if (k == 0) continue;
    const uint16_t* __restrict__ h = rows[i];
    for (int64_t x = 0; x < width; ++x) acc[x] += k * h[x];
  }
  for (int64_t x = 0; x < width; ++x) out[x] = static_cast<Out>(acc[x] >> 16);
}

struct Plan {
  const uint8_t* pixels;  // (B, H, W)
  int64_t height, width;
  const uint16_t* kx;  // as 16-bit taps
  int64_t nx;
  const int32_t* ky;
  int64_t ny;
  const int64_t* columns;  // (W + nx - 1,) source column of each padded column
  const int64_t* rows;     // (H + ny - 1,) source row of each padded row
  bool identity_inside;    // columns[nx / 2 + x] == x: the padded row's middle is a plain copy
};

template <typename Out>
void blur_rows(const Plan& plan, int64_t b, int64_t y0, int64_t y1, Out* out) {
  const int64_t w = plan.width, padded_width = w + plan.nx - 1, n_rows = y1 - y0 + plan.ny - 1;
  const int64_t rx = plan.nx / 2;
  std::vector<uint8_t> padded(padded_width);
  std::vector<uint16_t> sums(static_cast<size_t>(n_rows) * w);
  std::vector<int32_t> acc(w);
  std::vector<const uint16_t*> taps(plan.ny);
  const uint8_t* image = plan.pixels + b * plan.height * w;
  for (int64_t p = 0; p < n_rows; ++p) {  // padded rows y0 .. y1 + ny - 2 hold the horizontal sums
    const uint8_t* row = image + plan.rows[y0 + p] * w;
    if (plan.identity_inside) {  // the reflected borders by index, the middle in one copy
      for (int64_t c = 0; c < rx; ++c) padded[c] = row[plan.columns[c]];
      std::copy(row, row + w, padded.data() + rx);
      for (int64_t c = rx + w; c < padded_width; ++c) padded[c] = row[plan.columns[c]];
    } else {
      for (int64_t c = 0; c < padded_width; ++c) padded[c] = row[plan.columns[c]];
    }
    horizontal(padded.data(), plan.kx, plan.nx, w, sums.data() + p * w);
  }
  for (int64_t y = y0; y < y1; ++y) {
    for (int64_t i = 0; i < plan.ny; ++i) taps[i] = sums.data() + (y - y0 + i) * w;
    vertical(taps.data(), plan.ky, plan.ny, w, acc.data(), out + (b * plan.height + y) * w);
  }
}

// image (B, H, W) uint8; kx (nx,), ky (ny,) int32, non-negative, each summing to at most 256; columns (W + nx - 1,) and
// rows (H + ny - 1,) int64 reflected source indices; out (B, H, W) uint8 or float32
void gaussian_blur_fixed_point(const py::buffer& image, const py::buffer& kx, const py::buffer& ky,
                               const py::buffer& columns, const py::buffer& rows, const py::buffer& out,
                               int threads) {
  const py::buffer_info src = checked(image, "image", "B", 3);
  const py::buffer_info kx_info = checked(kx, "kx", "i", 1);
  const py::buffer_info ky_info = checked(ky, "ky", "i", 1);
  const py::buffer_info column_info = checked(columns, "columns", "q", 1);
  const py::buffer_info row_info = checked(rows, "rows", "q", 1);
  py::buffer_info dst = out.request();
  const bool to_float = dst.format == py::format_descriptor<float>::format();
  dst = checked(out, "out", to_float ? py::format_descriptor<float>::format() : "B", 3);
  if (dst.readonly) throw std::invalid_argument("out must be writable");
  const int64_t batch = src.shape[0], height = src.shape[1], width = src.shape[2];
  const int64_t nx = kx_info.shape[0], ny = ky_info.shape[0];
  if (dst.shape[0] != batch || dst.shape[1] != height || dst.shape[2] != width || nx < 1 || ny < 1 ||
      column_info.shape[0] != width + nx - 1 || row_info.shape[0] != height + ny - 1) {
    throw std::invalid_argument("image, kx, ky, columns, rows and out do not agree in shape");
  }
  const auto* kx_values = static_cast<const int32_t*>(kx_info.ptr);
  const auto* ky_values = static_cast<const int32_t*>(ky_info.ptr);
  int64_t weight = 0, weight_y = 0;
  std::vector<uint16_t> kx16(nx);
  for (int64_t j = 0; j < nx; ++j) {
    if (kx_values[j] < 0) throw std::invalid_argument("kx must be non-negative");
    weight += kx_values[j];
    kx16[j] = static_cast<uint16_t>(std::min<int32_t>(kx_values[j], 256));
  }
  for (int64_t i = 0; i < ny; ++i) {
    if (ky_values[i] < 0) throw std::invalid_argument("ky must be non-negative");
    weight_y += ky_values[i];
  }
  if (weight > 256 || weight_y > 256) throw std::invalid_argument("kx and ky must each sum to at most 256");
  const auto* column_index = static_cast<const int64_t*>(column_info.ptr);
  bool identity = true;
  for (int64_t x = 0; x < width && identity; ++x) identity = column_index[nx / 2 + x] == x;
  const Plan plan{static_cast<const uint8_t*>(src.ptr), height, width, kx16.data(), nx, ky_values, ny,
                  column_index, static_cast<const int64_t*>(row_info.ptr), identity};
  for (int64_t c = 0; c < width + nx - 1; ++c) {
    if (plan.columns[c] < 0 || plan.columns[c] >= width) throw std::invalid_argument("columns out of range");
  }
  for (int64_t r = 0; r < height + ny - 1; ++r) {
    if (plan.rows[r] < 0 || plan.rows[r] >= height) throw std::invalid_argument("rows out of range");
  }
  void* target = dst.ptr;
  py::gil_scoped_release release;
  const int64_t stripe = 64;
  const int64_t stripes = (height + stripe - 1) / stripe, tasks = batch * stripes;
  run_parallel(tasks, threads, [&](int64_t k) {
    const int64_t b = k / stripes, y0 = (k % stripes) * stripe, y1 = std::min(height, y0 + stripe);
    if (to_float) {
      blur_rows(plan, b, y0, y1, static_cast<float*>(target));
    } else {
      blur_rows(plan, b, y0, y1, static_cast<uint8_t*>(target));
    }
  });
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "wirenet.ops.gaussian_blur's 8-bit fixed-point blur for CPU tensors (see _blur_fixed_point)";
  m.def("gaussian_blur_fixed_point", &gaussian_blur_fixed_point, py::arg("image"), py::arg("kx"), py::arg("ky"),
        py::arg("columns"), py::arg("rows"), py::arg("out"), py::arg("threads"));
}
