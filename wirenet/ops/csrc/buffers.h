// Shared by wirenet's C++ loops: buffers checked on the way in, work spread over threads, and
// row loops compiled for wider vectors (see wirenet/ops/_native.py).
#pragma once

#include <pybind11/pybind11.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <exception>
#include <string>
#include <thread>
#include <vector>

// A row loop in wider vectors where the CPU has them (the default build targets the x86-64
// baseline, 16-byte vectors): GCC compiles each variant and picks one when the module loads.
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define WIRENET_VECTOR_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define WIRENET_VECTOR_CLONES
#endif

namespace wirenet {

// `buffer` as a C-contiguous `ndim`-d buffer of struct-module `format`, or std::invalid_argument
// naming it; "q" (int64) also takes "l", which numpy reports for int64 where long is 64 bits
inline pybind11::buffer_info checked(const pybind11::buffer& buffer, const char* name, const std::string& format,
                                     int ndim) {
  pybind11::buffer_info info = buffer.request();
  const bool same = info.format == format || (format == "q" && info.format == "l" && info.itemsize == 8);
  if (!same || info.ndim != ndim) {
    throw std::invalid_argument(std::string(name) + " must be a " + std::to_string(ndim) + "-d buffer of format '" +
                                format + "', got " + std::to_string(info.ndim) + "-d '" + info.format + "'");
  }
  pybind11::ssize_t expected = info.itemsize;
  for (int d = ndim - 1; d >= 0; --d) {
    if (info.strides[d] != expected && info.shape[d] > 1) {
      throw std::invalid_argument(std::string(name) + " must be C-contiguous");
    }
    expected *= info.shape[d];
  }
  return info;
}

// task(k) for every k in [0, count), on at most `threads` threads, the calling thread among them;
// each takes the next k not taken yet, so tasks of uneven work (maps that differ tenfold) even
// out. Call it without the GIL. An exception (out of memory) must not escape a thread, where it
// would end the process: the first one is raised after the join.
template <typename Task>
void run_parallel(int64_t count, int threads, const Task& task) {
  const int workers = static_cast<int>(std::clamp<int64_t>(threads, 1, std::max<int64_t>(count, 1)));
  std::vector<std::exception_ptr> failed(workers);
  std::atomic<int64_t> next{0};
  auto share = [&](int worker) {
    try {
      for (int64_t k = next++; k < count; k = next++) task(k);
    } catch (...) {
      failed[worker] = std::current_exception();
    }
  };
  std::vector<std::thread> pool;
  for (int w = 1; w < workers; ++w) pool.emplace_back(share, w);
  share(0);
  for (auto& thread : pool) thread.join();
  for (auto& error : failed) {
    if (error) std::rethrow_exception(error);
  }
}

}  // namespace wirenet
