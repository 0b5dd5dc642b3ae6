#include "bla_drone/common/clock.h"

#include <cerrno>
#include <cmath>
#include <ctime>
#include <sstream>
#include <string>

#include "bla_drone/common/error.h"

namespace bla::common {

namespace {

std::string format_number(double v) {
  std::ostringstream out;
  out.precision(6);
  out << v;
  return out.str();
}

}  // namespace

std::int64_t SteadyClock::now_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1000000000LL + ts.tv_nsec;
}

bool SteadyClock::sleep_until_ns(std::int64_t t) {
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(t / 1000000000LL);
  ts.tv_nsec = static_cast<long>(t % 1000000000LL);
  // An absolute deadline: a signal only makes us sleep again towards the same instant.
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
  return true;
}

Pacer::Pacer(Clock& clock, double sample_rate, double speed) : clock_(clock), speed_(speed) {
  if (!(sample_rate > 0) || !std::isfinite(sample_rate))
    throw CommonError("pacer: sample rate must be positive, got " + format_number(sample_rate));
  if (!(speed >= 0) || !std::isfinite(speed))
    throw CommonError("speed must be >= 0 (0 = as fast as possible), got " + format_number(speed));
  ns_per_sample_ = speed > 0 ? 1e9 / (sample_rate * speed) : 0.0;
}

void Pacer::start() { t0_ = clock_.now_ns(); }

std::int64_t Pacer::due_ns(std::int64_t stream_sample) const {
  // long double keeps the product exact to the nanosecond for years of samples.
  return t0_ + static_cast<std::int64_t>(
                   std::llround(static_cast<long double>(stream_sample) * ns_per_sample_));
}

std::int64_t Pacer::wait_for(std::int64_t stream_sample, bool* interrupted) {
  if (interrupted) *interrupted = false;
  if (!paced()) return 0;
  const std::int64_t due = due_ns(stream_sample);
  if (!clock_.sleep_until_ns(due)) {
    if (interrupted) *interrupted = true;
    return -1;
  }
  return clock_.now_ns() - due;
}

std::int64_t Pacer::drop_backlog(std::int64_t stream_sample, std::int64_t max_lag_ns) {
  if (!paced()) return 0;
  const std::int64_t lag = clock_.now_ns() - due_ns(stream_sample);
  if (lag <= max_lag_ns) return 0;
  t0_ += lag;
  return lag;
}

}  // namespace bla::common
