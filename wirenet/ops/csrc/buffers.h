// Shared by wirenet's C++ loops: buffers checked on the way in (see wirenet/ops/_native.py).
#pragma once

#include <pybind11/pybind11.h>

#include <string>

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

}  // namespace wirenet
