// The plumb-line detector's votes, saturated per height band, without the dense grid.
//
// wirenet.plumb votes each ridge point into a (frame, band, tilt, x0) grid (index_add_ of two
// float32 parts per point and tilt), saturates every cell (tanh) and sums the bands. The grid is
// 28 MB per frame and mostly zeros, and filling, saturating and summing it was half the
// detector's time on a frame the votes find. Here the votes of one (frame, band, tilt) go to a
// scratch row of bins (reused, in cache), and only its non-zero cells leave it: their positions
// and values over the band's saturation, in (frame, band) order. torch.tanh_ saturates
// that short list (the same vectorised kernel as on the grid), and add_saturated adds it up.
// Every float32 operation is the tensor code's, in its order (the points of a band in ascending
// order, all first parts before all second parts; the bands in ascending order, from zero), so
// the scores equal wirenet.plumb._vote_scores_tensor's to the bit. pybind11 alone is included,
// as in the other loops; buffers come in through the buffer protocol (numpy views of tensors).

#include <pybind11/pybind11.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "buffers.h"

namespace py = pybind11;
using wirenet::checked;

namespace {

// u, v, weight (N,) float32: the points, sorted by (frame, band); starts (B * S + 1,) int64: where
// each (frame, band)'s points begin; tilts (T,) float32; scratch (bins,) float32, zeros (and
// zeros again on return); positions (cap,) int32 and values (cap,) float32: out. Returns how many
// cells were written: their position in the (B, T, bins) scores, and their votes / saturation.
int64_t collect_votes(const py::buffer& u, const py::buffer& v, const py::buffer& weight, const py::buffer& starts,
                      const py::buffer& tilts, float y_mid, int64_t pad, int64_t bins, int64_t segments,
                      float saturation, const py::buffer& scratch, const py::buffer& positions,
                      const py::buffer& values) {
  const std::string f32 = py::format_descriptor<float>::format();
  const py::buffer_info u_info = checked(u, "u", f32, 1);
  const py::buffer_info v_info = checked(v, "v", f32, 1);
  const py::buffer_info w_info = checked(weight, "weight", f32, 1);
  const py::buffer_info start_info = checked(starts, "starts", "q", 1);
  const py::buffer_info tilt_info = checked(tilts, "tilts", f32, 1);
  py::buffer_info grid_info = checked(scratch, "scratch", f32, 1);
  py::buffer_info pos_info = checked(positions, "positions", "i", 1);
  py::buffer_info val_info = checked(values, "values", f32, 1);
  if (grid_info.readonly || pos_info.readonly || val_info.readonly) {
    throw std::invalid_argument("scratch, positions and values must be writable");
  }
  const py::ssize_t points = u_info.shape[0], n_tilts = tilt_info.shape[0], cap = pos_info.shape[0];
  if (v_info.shape[0] != points || w_info.shape[0] != points || val_info.shape[0] != cap || segments < 1 ||
      bins < 2 || (start_info.shape[0] - 1) % segments != 0 || grid_info.shape[0] != bins) {
    throw std::invalid_argument("u, v, weight, starts, tilts, scratch, positions and values do not agree in shape");
  }
  const py::ssize_t ranges = start_info.shape[0] - 1;
  const auto* start = static_cast<const int64_t*>(start_info.ptr);
  if (start[0] != 0 || start[ranges] != points) throw std::invalid_argument("starts must run from 0 to N");
  for (py::ssize_t r = 0; r < ranges; ++r) {
    if (start[r + 1] < start[r]) throw std::invalid_argument("starts must not decrease");
  }
  if (static_cast<double>(ranges / segments) * n_tilts * bins > 2147483647.0) {
    throw std::invalid_argument("the scores have more cells than int32 positions address");
  }
  const auto* pu = static_cast<const float*>(u_info.ptr);
  const auto* pv = static_cast<const float*>(v_info.ptr);
  const auto* pw = static_cast<const float*>(w_info.ptr);
  const auto* tilt = static_cast<const float*>(tilt_info.ptr);
  auto* grid = static_cast<float*>(grid_info.ptr);
  auto* out_pos = static_cast<int32_t*>(pos_info.ptr);
  auto* out_val = static_cast<float*>(val_info.ptr);
  const float last_low = static_cast<float>(bins - 2);
  const float offset = static_cast<float>(pad);
  int64_t written = 0;
  bool overflow = false;
  {
    py::gil_scoped_release release;
    int64_t most = 0;  // points in the largest band
    for (py::ssize_t r = 0; r < ranges; ++r) most = std::max(most, start[r + 1] - start[r]);
    std::vector<int64_t> lows(static_cast<size_t>(most));  // per point of a band: its cell at one tilt (-1: none)
    std::vector<float> fracs(static_cast<size_t>(most));
    for (py::ssize_t r = 0; r < ranges && !overflow; ++r) {
      const int64_t frame_base = (r / segments) * n_tilts * bins;
      const int64_t first = start[r], count = start[r + 1] - start[r];
      // one tilt at a time: its row of the grid stays in cache, and each cell still gets its
      // parts in the tensor code's order (the points ascending, first parts before second parts)
      for (py::ssize_t t = 0; t < n_tilts && !overflow; ++t) {
        float* row = grid;  // left all zeros by the tilt before
        for (int64_t i = 0; i < count; ++i) {
          const int64_t n = first + i;
          const float x0 = pu[n] - tilt[t] * (pv[n] - y_mid) + offset;
          const float floor_x0 = std::floor(x0);
          // a line that leaves the grid gets a vote of zero in the tensor code: none here
          lows[i] = (floor_x0 >= 0.0f && floor_x0 <= last_low) ? static_cast<int64_t>(floor_x0) : -1;
          fracs[i] = x0 - floor_x0;
          if (lows[i] >= 0) row[lows[i]] += pw[n] * (1.0f - fracs[i]);
        }
        for (int64_t i = 0; i < count; ++i) {
          if (lows[i] >= 0) row[lows[i] + 1] += pw[first + i] * fracs[i];
        }
        // every cell touched, once (zeroed when taken): a zero cell adds nothing to a sum
        for (int64_t i = 0; i < count && !overflow; ++i) {
          if (lows[i] < 0) continue;
          for (int64_t at = lows[i]; at <= lows[i] + 1; ++at) {
            if (row[at] == 0.0f) continue;
            if (written == cap) {
              overflow = true;
              break;
            }
            out_pos[written] = static_cast<int32_t>(frame_base + t * bins + at);
            out_val[written] = row[at] / saturation;
            row[at] = 0.0f;
            ++written;
          }
        }
      }
    }
  }
  if (overflow) throw std::invalid_argument("positions and values are too short for the votes");
  return written;
}

// scores (cells,) float32; positions (n,) int32 and values (n,) float32: scores[positions[k]] +=
// values[k] in ascending k
void add_saturated(const py::buffer& positions, const py::buffer& values, const py::buffer& scores) {
  const std::string f32 = py::format_descriptor<float>::format();
  const py::buffer_info pos_info = checked(positions, "positions", "i", 1);
  const py::buffer_info val_info = checked(values, "values", f32, 1);
  py::buffer_info out_info = checked(scores, "scores", f32, 1);
  if (out_info.readonly) throw std::invalid_argument("scores must be writable");
  if (val_info.shape[0] != pos_info.shape[0]) throw std::invalid_argument("positions and values differ in length");
  const py::ssize_t n = pos_info.shape[0], cells = out_info.shape[0];
  const auto* at = static_cast<const int32_t*>(pos_info.ptr);
  const auto* value = static_cast<const float*>(val_info.ptr);
  auto* out = static_cast<float*>(out_info.ptr);
  for (py::ssize_t k = 0; k < n; ++k) {
    if (at[k] < 0 || at[k] >= cells) throw std::invalid_argument("positions out of range");
  }
  py::gil_scoped_release release;
  for (py::ssize_t k = 0; k < n; ++k) out[at[k]] += value[k];
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "wirenet.plumb's saturated votes for CPU tensors (see wirenet.plumb._vote_scores)";
  m.def("collect_votes", &collect_votes, py::arg("u"), py::arg("v"), py::arg("weight"), py::arg("starts"),
        py::arg("tilts"), py::arg("y_mid"), py::arg("pad"), py::arg("bins"), py::arg("segments"),
        py::arg("saturation"), py::arg("scratch"), py::arg("positions"), py::arg("values"));
  m.def("add_saturated", &add_saturated, py::arg("positions"), py::arg("values"), py::arg("scores"));
}
