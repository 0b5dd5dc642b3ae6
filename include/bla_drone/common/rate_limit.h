// At most N events per sliding window of time: instruction changes in mapping_server.
#pragma once

#include <cstdint>
#include <deque>

namespace bla::common {

class RateLimiter {
 public:
  // max_events > 0 events per window_ns > 0; max_events = 0 allows everything (no limit).
  // Throws CommonError for a negative count or a window <= 0.
  RateLimiter(int max_events, std::int64_t window_ns);

  // Whether an event at `now_ns` (non-decreasing across calls) is allowed; an allowed event
  // is counted, a refused one is not (a burst does not extend its own ban).
  bool allow(std::int64_t now_ns);
  int max_events() const { return max_events_; }

 private:
  int max_events_;
  std::int64_t window_ns_;
  std::deque<std::int64_t> allowed_;  // times of the allowed events still inside the window
};

}  // namespace bla::common
