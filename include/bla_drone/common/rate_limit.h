// At most N events per sliding window of time: instruction changes in mapping_server.
#pragma once

#include <cstdint>
#include <deque>
#include <string>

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

// Which lines of a stream of warnings to log, so that a flood of bad messages cannot flood the
// log while each new kind of problem still gets its line: a line is logged when its text
// differs from the last logged one or `repeat_ns` has passed since that one, and never more
// than `max_per_second` a second (0: no such limit). Throws CommonError for a negative
// repeat or count.
class LogThrottle {
 public:
  LogThrottle(std::int64_t repeat_ns, int max_per_second);

  // Whether to log `text` at `now_ns` (non-decreasing across calls).
  bool allow(const std::string& text, std::int64_t now_ns);
  // Lines not logged since the last logged one (reset by each allowed line).
  std::int64_t suppressed() const { return suppressed_; }

 private:
  std::int64_t repeat_ns_;
  RateLimiter budget_;
  std::string last_;
  std::int64_t last_ns_ = 0;
  bool logged_once_ = false;
  std::int64_t suppressed_ = 0;
};

}  // namespace bla::common
