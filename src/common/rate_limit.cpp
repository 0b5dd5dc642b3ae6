#include "bla_drone/common/rate_limit.h"

#include <string>

#include "bla_drone/common/error.h"

namespace bla::common {

RateLimiter::RateLimiter(int max_events, std::int64_t window_ns) : max_events_(max_events), window_ns_(window_ns) {
  if (max_events < 0) throw CommonError("rate limit: the event count must be >= 0, got " + std::to_string(max_events));
  if (window_ns <= 0) throw CommonError("rate limit: the window must be > 0 ns, got " + std::to_string(window_ns));
}

bool RateLimiter::allow(std::int64_t now_ns) {
  if (max_events_ == 0) return true;
  while (!allowed_.empty() && now_ns - allowed_.front() >= window_ns_) allowed_.pop_front();
  if (static_cast<int>(allowed_.size()) >= max_events_) return false;
  allowed_.push_back(now_ns);
  return true;
}

LogThrottle::LogThrottle(std::int64_t repeat_ns, int max_per_second)
    : repeat_ns_(repeat_ns), budget_(max_per_second, 1'000'000'000) {
  if (repeat_ns < 0) throw CommonError("log throttle: the repeat period must be >= 0 ns, got " + std::to_string(repeat_ns));
}

bool LogThrottle::allow(const std::string& text, std::int64_t now_ns) {
  const bool news = !logged_once_ || text != last_ || now_ns - last_ns_ >= repeat_ns_;
  if (!news || !budget_.allow(now_ns)) {
    ++suppressed_;
    return false;
  }
  logged_once_ = true;
  last_ = text;
  last_ns_ = now_ns;
  suppressed_ = 0;
  return true;
}

}  // namespace bla::common
