// The one error base of the core libraries. Each library throws its own subclass (EegError,
// ReplayError, SimError, LmError, ...), so a caller can tell them apart, and a boundary (a
// node, a command) can catch bla::Error for anything the project itself reports.
#pragma once

#include <stdexcept>

namespace bla {

class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

namespace common {

// Errors of the common layer: a bad argument to a helper (pacing rates, thread counts).
class CommonError : public bla::Error {
 public:
  using bla::Error::Error;
};

}  // namespace common
}  // namespace bla
