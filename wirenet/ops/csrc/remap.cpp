// OpenCV's fixed-point bilinear remap of 8-bit images (cv2.undistort's), as one loop, for CPU tensors.
//
// wirenet.ops.undistort turns cv2's CV_16SC2 + CV_16UC1 maps into a plan: per output pixel the
// flat index of its top-left tap, its fractions a (rows) and b (columns) in 1/32 pixel and which
// of its four taps lie inside the source. The tensor kernel (_bilinear_fixed_point) gathers the
// four taps of every pixel as whole-image tensors; this loop reads them where they are, the
// plan once for all images of the batch, in the same integer arithmetic, so the results are
// equal to the bit: ((t00 (32 - b) + t01 b) (32 - a) + (t10 (32 - b) + t11 b) a + 2^9) >> 10,
// taps outside the source counting 0. Only pybind11 is included, as in the other loops.

#include <pybind11/pybind11.h>

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#define WIRENET_REMAP_AVX2 1
#endif

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "buffers.h"

namespace py = pybind11;
using wirenet::checked;
using wirenet::run_parallel;

namespace {

constexpr int kInterBits = 5;
constexpr int kInterTab = 1 << kInterBits;
constexpr int kTapBits = 10;  // bits 10..13 of a code: taps (0,0), (0,1), (1,0), (1,1) inside
constexpr int kAllTaps = 0xF;

template <typename Out>
void remap_range(const uint8_t* source, int64_t batch, int64_t src_size, int64_t width, const int32_t* index,
                 const int16_t* code, int64_t begin, int64_t end, Out* out, int64_t out_size) {
  for (int64_t i = begin; i < end; ++i) {
    const int c = static_cast<uint16_t>(code[i]);
    const int a = (c >> kInterBits) & (kInterTab - 1), b = c & (kInterTab - 1);
    const int taps = (c >> kTapBits) & kAllTaps;
    const int64_t base = index[i];
    // all four inside: no clamping, no flags (most pixels); a plan whose index would read outside
    // the source takes the clamped reading below, so no entry can read out of bounds
    if (taps == kAllTaps && base >= 0 && base + width + 1 < src_size) {
      for (int64_t k = 0; k < batch; ++k) {
        const uint8_t* s = source + k * src_size + base;
        const int top = s[0] * (kInterTab - b) + s[1] * b;
        const int bottom = s[width] * (kInterTab - b) + s[width + 1] * b;
        out[k * out_size + i] = static_cast<Out>((top * (kInterTab - a) + bottom * a + (1 << 9)) >> 10);
      }
      continue;
    }
    // the tensor kernel's reading: index + offset clamped into the source, times the tap's flag
    const int64_t last = src_size - 1;
    const int64_t at[4] = {std::clamp<int64_t>(base, 0, last), std::clamp<int64_t>(base + 1, 0, last),
                           std::clamp<int64_t>(base + width, 0, last), std::clamp<int64_t>(base + width + 1, 0, last)};
    for (int64_t k = 0; k < batch; ++k) {
      const uint8_t* s = source + k * src_size;
      int t[4];
      for (int j = 0; j < 4; ++j) t[j] = ((taps >> j) & 1) ? s[at[j]] : 0;
      const int top = t[0] * (kInterTab - b) + t[1] * b;
      const int bottom = t[2] * (kInterTab - b) + t[3] * b;
      out[k * out_size + i] = static_cast<Out>((top * (kInterTab - a) + bottom * a + (1 << 9)) >> 10);
    }
  }
}

#ifdef WIRENET_REMAP_AVX2
// Eight pixels at a time where all eight have their four taps inside and a 4-byte read at
// base + width + 1 stays in the source: two 32-bit gathers per image bring each pixel's two
// taps of the upper and of the lower row; the rest goes through remap_range. The arithmetic is
// the scalar loop's, lane by lane.
template <typename Out>
__attribute__((target("avx2"))) void remap_range_avx2(const uint8_t* source, int64_t batch, int64_t src_size,
                                                      int64_t width, const int32_t* index, const int16_t* code,
                                                      int64_t begin, int64_t end, Out* out, int64_t out_size) {
  const __m256i fraction_mask = _mm256_set1_epi32(kInterTab - 1), taps_mask = _mm256_set1_epi32(kAllTaps);
  const __m256i thirty_two = _mm256_set1_epi32(kInterTab), half = _mm256_set1_epi32(1 << 9);
  const __m256i byte = _mm256_set1_epi32(0xFF), row = _mm256_set1_epi32(static_cast<int32_t>(width));
  // the last base for which base + width + 4 <= src_size (the gather reads four bytes)
  const __m256i last_base = _mm256_set1_epi32(static_cast<int32_t>(std::min<int64_t>(src_size - width - 4, INT32_MAX)));
  int64_t i = begin;
  for (; i + 8 <= end; i += 8) {
    const __m256i base = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(index + i));
    const __m256i c = _mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(code + i)));
    const __m256i taps = _mm256_and_si256(_mm256_srli_epi32(c, kTapBits), taps_mask);
    const __m256i inside = _mm256_and_si256(
        _mm256_and_si256(_mm256_cmpeq_epi32(taps, taps_mask), _mm256_cmpgt_epi32(base, _mm256_set1_epi32(-1))),
        _mm256_cmpgt_epi32(_mm256_add_epi32(last_base, _mm256_set1_epi32(1)), base));
    if (_mm256_movemask_epi8(inside) != -1) {
      remap_range(source, batch, src_size, width, index, code, i, i + 8, out, out_size);
      continue;
    }
    const __m256i a = _mm256_and_si256(_mm256_srli_epi32(c, kInterBits), fraction_mask);
    const __m256i b = _mm256_and_si256(c, fraction_mask);
    const __m256i not_a = _mm256_sub_epi32(thirty_two, a), not_b = _mm256_sub_epi32(thirty_two, b);
    const __m256i below = _mm256_add_epi32(base, row);
    for (int64_t k = 0; k < batch; ++k) {
      const int* s = reinterpret_cast<const int*>(source + k * src_size);
      const __m256i upper = _mm256_i32gather_epi32(s, base, 1);
      const __m256i lower = _mm256_i32gather_epi32(s, below, 1);
      const __m256i top = _mm256_add_epi32(_mm256_mullo_epi32(_mm256_and_si256(upper, byte), not_b),
                                           _mm256_mullo_epi32(_mm256_and_si256(_mm256_srli_epi32(upper, 8), byte), b));
      const __m256i bottom = _mm256_add_epi32(_mm256_mullo_epi32(_mm256_and_si256(lower, byte), not_b),
                                              _mm256_mullo_epi32(_mm256_and_si256(_mm256_srli_epi32(lower, 8), byte), b));
      const __m256i value = _mm256_srli_epi32(
          _mm256_add_epi32(_mm256_add_epi32(_mm256_mullo_epi32(top, not_a), _mm256_mullo_epi32(bottom, a)), half), 10);
      Out* target = out + k * out_size + i;
      if constexpr (sizeof(Out) == 1) {
        const __m128i words = _mm_packus_epi32(_mm256_castsi256_si128(value), _mm256_extracti128_si256(value, 1));
        _mm_storel_epi64(reinterpret_cast<__m128i*>(target), _mm_packus_epi16(words, words));
      } else {
        _mm256_storeu_ps(reinterpret_cast<float*>(target), _mm256_cvtepi32_ps(value));
      }
    }
  }
  remap_range(source, batch, src_size, width, index, code, i, end, out, out_size);
}
#endif

// source (B, S) uint8; index (N,) int32; code (N,) int16; out (B, N) uint8 or float32; width the
// source's row length; threads: how many threads share the pixels
void remap_fixed_point(const py::buffer& source, const py::buffer& index, const py::buffer& code, int64_t width,
                       const py::buffer& out, int threads) {
  const py::buffer_info src = checked(source, "source", "B", 2);
  const py::buffer_info index_info = checked(index, "index", "i", 1);
  const py::buffer_info code_info = checked(code, "code", "h", 1);
  py::buffer_info dst = out.request();
  const bool to_float = dst.format == py::format_descriptor<float>::format();
  dst = checked(out, "out", to_float ? py::format_descriptor<float>::format() : "B", 2);
  if (dst.readonly) throw std::invalid_argument("out must be writable");
  const int64_t batch = src.shape[0], src_size = src.shape[1], n = index_info.shape[0];
  if (code_info.shape[0] != n || dst.shape[0] != batch || dst.shape[1] != n) {
    throw std::invalid_argument("source, index, code and out do not agree in shape");
  }
  if (width <= 0 || src_size % width != 0) throw std::invalid_argument("width does not divide the source");
  const auto* idx = static_cast<const int32_t*>(index_info.ptr);
  const auto* codes = static_cast<const int16_t*>(code_info.ptr);
  const auto* in = static_cast<const uint8_t*>(src.ptr);
  void* target = dst.ptr;
  const int workers = static_cast<int>(std::clamp<int64_t>(threads, 1, std::max<int64_t>(1, n / 65536)));
  py::gil_scoped_release release;
#ifdef WIRENET_REMAP_AVX2
  const bool avx2 = __builtin_cpu_supports("avx2") && src_size >= width + 4 && src_size <= INT32_MAX;
#else
  const bool avx2 = false;
#endif
  auto run = [&](int64_t begin, int64_t end) {
#ifdef WIRENET_REMAP_AVX2
    if (avx2) {
      if (to_float) {
        remap_range_avx2(in, batch, src_size, width, idx, codes, begin, end, static_cast<float*>(target), n);
      } else {
        remap_range_avx2(in, batch, src_size, width, idx, codes, begin, end, static_cast<uint8_t*>(target), n);
      }
      return;
    }
#endif
    if (to_float) {
      remap_range(in, batch, src_size, width, idx, codes, begin, end, static_cast<float*>(target), n);
    } else {
      remap_range(in, batch, src_size, width, idx, codes, begin, end, static_cast<uint8_t*>(target), n);
    }
  };
  const int64_t step = (n + workers - 1) / workers;  // one contiguous range of pixels per thread
  run_parallel(workers, workers, [&](int64_t k) { run(std::min(n, k * step), std::min(n, (k + 1) * step)); });
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "wirenet.ops.undistort's fixed-point bilinear remap for CPU tensors (see _bilinear_fixed_point)";
  m.def("remap_fixed_point", &remap_fixed_point, py::arg("source"), py::arg("index"), py::arg("code"),
        py::arg("width"), py::arg("out"), py::arg("threads"));
}
