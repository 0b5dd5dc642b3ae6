// Assertions shared by the tests of the LM files and runtime: the text of an LmError.
#pragma once

#include <gtest/gtest.h>

#include <string>

#include "bla_drone/io/safetensors.h"

#define EXPECT_CONTAINS(haystack, needle) \
  EXPECT_NE(std::string(haystack).find(needle), std::string::npos) << "message: " << (haystack)

namespace bla::test {

// The LmError message `f` throws; a test failure (and "") when it throws nothing.
template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const bla::Error& e) {  // LmError, or the policy's and encoder's own errors
    return e.what();
  }
  ADD_FAILURE() << "expected a bla::Error";
  return "";
}

}  // namespace bla::test
