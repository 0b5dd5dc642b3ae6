// splitmix64: a tiny, fully specified generator for every choice the project makes from a
// seed (trial splits, held-out mappings, phrasings, epoch shuffles, sensor noise, the
// synthetic subjects' stream keys), so that the same seed gives the same numbers on every
// machine and standard library (std::normal_distribution and std::shuffle are not specified
// bit for bit).
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <utility>
#include <vector>

namespace bla::common {

class SplitMix64 {
 public:
  explicit SplitMix64(std::uint64_t seed = 0) : state_(seed) {}

  // One step of the generator on an external state: the next output, the state advanced.
  static std::uint64_t step(std::uint64_t& state) {
    std::uint64_t z = (state += 0x9e3779b97f4a7c15ULL);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    return z ^ (z >> 31);
  }
  std::uint64_t next() { return step(state_); }
  // Uniform enough for the small n used here (modulo bias below 2^-50).
  std::size_t below(std::size_t n) { return static_cast<std::size_t>(next() % n); }
  // In [0, 1), from the top 53 bits.
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
  // In (0, 1): the midpoints of the 2^53 cells, safe for a logarithm.
  double uniform_open() { return (static_cast<double>(next() >> 11) + 0.5) * 0x1.0p-53; }
  // Standard normal: Box-Muller on two open uniforms, one of the pair.
  double normal() {
    const double u1 = uniform_open(), u2 = uniform_open();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586476925286766559 * u2);
  }
  template <class T>
  const T& pick(const std::vector<T>& v) { return v[below(v.size())]; }
  // Fisher-Yates.
  template <class T>
  void shuffle(std::vector<T>& v) {
    for (std::size_t i = v.size(); i > 1; --i) std::swap(v[i - 1], v[below(i)]);
  }

 private:
  std::uint64_t state_;
};

}  // namespace bla::common
