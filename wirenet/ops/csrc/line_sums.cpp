// The plumb-line detector's sums along lines from band sums, as one loop, for CPU tensors.
//
// wirenet.plumb's second look sums its response along every line x = x0 + t (v - v_mid) by
// bands of rows: a line's sum over a stretch of the height is the sum of its parts in the bands
// of that stretch, each part one row of the band sums (for the line's band tilt and half-pixel
// phase) read from the line's offset at the band's centre. The tensor implementation
// (wirenet.plumb._sum_along_lines_tensor) adds one such slice per line and band, a few thousand
// small tensor operations per look; this loop does the same float32 additions in the same order
// (within a stretch the bands in ascending order, starting from zero), so the sums are equal to
// the bit. Only pybind11 is included, as in hough_lines_p.cpp; buffers come in through the
// buffer protocol (numpy views of tensors).

#include <pybind11/pybind11.h>

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>

#include "buffers.h"

namespace py = pybind11;
using wirenet::checked;

namespace {

// phases (L, K, 2, nbands, Wp) float32; band_tilt (T,), offsets and phase (T, nbands), group_of
// (nbands,) int64; out (L, T, G, W) float32, zeros: out[l, i, g] += the parts of line i in the
// bands of stretch g
void sum_along_lines(const py::buffer& phases, const py::buffer& band_tilt, const py::buffer& offsets,
                     const py::buffer& phase, const py::buffer& group_of, const py::buffer& out) {
  const std::string f32 = py::format_descriptor<float>::format();
  const std::string i64 = "q";
  const py::buffer_info src = checked(phases, "phases", f32, 5);
  const py::buffer_info tilt_info = checked(band_tilt, "band_tilt", i64, 1);
  const py::buffer_info offset_info = checked(offsets, "offsets", i64, 2);
  const py::buffer_info phase_info = checked(phase, "phase", i64, 2);
  const py::buffer_info group_info = checked(group_of, "group_of", i64, 1);
  py::buffer_info dst = checked(out, "out", f32, 4);
  if (dst.readonly) throw std::invalid_argument("out must be writable");
  const py::ssize_t lead = src.shape[0], n_band_tilts = src.shape[1], nbands = src.shape[3], padded = src.shape[4];
  const py::ssize_t n_tilts = tilt_info.shape[0], n_groups = dst.shape[2], width = dst.shape[3];
  if (src.shape[2] != 2 || dst.shape[0] != lead || dst.shape[1] != n_tilts || offset_info.shape[0] != n_tilts ||
      offset_info.shape[1] != nbands || phase_info.shape[0] != n_tilts || phase_info.shape[1] != nbands ||
      group_info.shape[0] != nbands) {
    throw std::invalid_argument("phases, band_tilt, offsets, phase, group_of and out do not agree in shape");
  }
  const auto* k_of = static_cast<const int64_t*>(tilt_info.ptr);
  const auto* start = static_cast<const int64_t*>(offset_info.ptr);
  const auto* half = static_cast<const int64_t*>(phase_info.ptr);
  const auto* group = static_cast<const int64_t*>(group_info.ptr);
  for (py::ssize_t i = 0; i < n_tilts; ++i) {
    if (k_of[i] < 0 || k_of[i] >= n_band_tilts) throw std::invalid_argument("band_tilt out of range");
    for (py::ssize_t j = 0; j < nbands; ++j) {
      const py::ssize_t at = i * nbands + j;
      if (start[at] < 0 || start[at] + width > padded || (half[at] != 0 && half[at] != 1)) {
        throw std::invalid_argument("offsets or phase out of range");
      }
    }
  }
  for (py::ssize_t j = 0; j < nbands; ++j) {
    if (group[j] < 0 || group[j] >= n_groups) throw std::invalid_argument("group_of out of range");
  }
  const auto* in = static_cast<const float*>(src.ptr);
  auto* sums = static_cast<float*>(dst.ptr);
  py::gil_scoped_release release;
  for (py::ssize_t l = 0; l < lead; ++l) {
    for (py::ssize_t i = 0; i < n_tilts; ++i) {
      for (py::ssize_t j = 0; j < nbands; ++j) {  // ascending: the order of the additions
        const py::ssize_t at = i * nbands + j;
        const float* part = in + (((l * n_band_tilts + k_of[i]) * 2 + half[at]) * nbands + j) * padded + start[at];
        float* total = sums + ((l * n_tilts + i) * n_groups + group[j]) * width;
        for (py::ssize_t x = 0; x < width; ++x) total[x] += part[x];
      }
    }
  }
}

// response (B, R, W) float32; low (K, R) int64, frac and keep (K, R) float32 (keep = 1 - frac, as
// float32); band (R,) int64; out (B, K, nbands, W) float32, zeros: for each band tilt k, row r
// read at x + low + frac by linear interpolation (keep * response[x + low] + frac * response[x +
// low + 1], 0 where either lies outside the row) and added to out[b, k, band[r]], the rows of a
// band in ascending order: wirenet.plumb._shift_rows and index_add_ to the bit
void band_sums(const py::buffer& response, const py::buffer& low, const py::buffer& frac, const py::buffer& keep,
               const py::buffer& band, const py::buffer& out) {
  const std::string f32 = py::format_descriptor<float>::format();
  const py::buffer_info src = checked(response, "response", f32, 3);
  const py::buffer_info low_info = checked(low, "low", "q", 2);
  const py::buffer_info frac_info = checked(frac, "frac", f32, 2);
  const py::buffer_info keep_info = checked(keep, "keep", f32, 2);
  const py::buffer_info band_info = checked(band, "band", "q", 1);
  py::buffer_info dst = checked(out, "out", f32, 4);
  if (dst.readonly) throw std::invalid_argument("out must be writable");
  const py::ssize_t batch = src.shape[0], rows = src.shape[1], width = src.shape[2];
  const py::ssize_t n_band_tilts = low_info.shape[0], nbands = dst.shape[2];
  if (low_info.shape[1] != rows || frac_info.shape[0] != n_band_tilts || frac_info.shape[1] != rows ||
      keep_info.shape[0] != n_band_tilts || keep_info.shape[1] != rows || band_info.shape[0] != rows ||
      dst.shape[0] != batch || dst.shape[1] != n_band_tilts || dst.shape[3] != width) {
    throw std::invalid_argument("response, low, frac, keep, band and out do not agree in shape");
  }
  const auto* whole = static_cast<const int64_t*>(low_info.ptr);
  const auto* f = static_cast<const float*>(frac_info.ptr);
  const auto* g = static_cast<const float*>(keep_info.ptr);
  const auto* band_of = static_cast<const int64_t*>(band_info.ptr);
  for (py::ssize_t r = 0; r < rows; ++r) {
    if (band_of[r] < 0 || band_of[r] >= nbands) throw std::invalid_argument("band out of range");
  }
  const auto* in = static_cast<const float*>(src.ptr);
  auto* sums = static_cast<float*>(dst.ptr);
  py::gil_scoped_release release;
  for (py::ssize_t b = 0; b < batch; ++b) {
    for (py::ssize_t k = 0; k < n_band_tilts; ++k) {
      for (py::ssize_t r = 0; r < rows; ++r) {  // ascending: the order of the additions
        const py::ssize_t at = k * rows + r;
        const int64_t w = whole[at];
        const float* row = in + (b * rows + r) * width;
        float* total = sums + ((b * n_band_tilts + k) * nbands + band_of[r]) * width;
        // x + w >= 0 and x + w + 1 <= width - 1; elsewhere the part is 0 (and adding it changes nothing)
        const int64_t first = std::max<int64_t>(0, -w);
        const int64_t last = std::min<int64_t>(width, width - 1 - w);  // exclusive
        for (int64_t x = first; x < last; ++x) total[x] += row[x + w] * g[at] + row[x + w + 1] * f[at];
      }
    }
  }
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "wirenet.plumb's sums along lines from band sums for CPU tensors (see wirenet.plumb._sum_along_lines)";
  m.def("sum_along_lines", &sum_along_lines, py::arg("phases"), py::arg("band_tilt"), py::arg("offsets"),
        py::arg("phase"), py::arg("group_of"), py::arg("out"));
  m.def("band_sums", &band_sums, py::arg("response"), py::arg("low"), py::arg("frac"), py::arg("keep"),
        py::arg("band"), py::arg("out"));
}
