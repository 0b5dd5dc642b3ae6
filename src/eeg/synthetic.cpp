// Seeded synthetic look-alike of BCI Competition IV dataset 2a (see docs/synthetic_subjects.md
// and ../shared/reference/synthetic_mi.md for the physiology it encodes).
//
// Everything random comes from our own xoshiro256** streams (seeded through splitmix64), so a
// (seed, subject, session) triple gives the same samples on every standard library. The bulk
// driving noise is an integer sum of four 16-bit uniforms (no libm call), shaped afterwards by
// IIR filters, which makes it Gaussian enough by the central limit theorem and fast.
#include "bla_drone/eeg/synthetic.h"

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <stdexcept>

#include "bla_drone/common/random.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"

namespace bla::eeg {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kFs = bci2a::kSampleRate;
constexpr int kNumEeg = bci2a::kNumEegChannels;
constexpr int kNumChannels = bci2a::kNumEegChannels + bci2a::kNumEogChannels;
constexpr double kHeadRadiusCm = 9.0;

// Session layout in seconds. The EOG calibration runs are half as long as in the real files
// (2 / 1 / 1 min there): they carry no trials, and this keeps the files smaller.
constexpr double kEyesOpenSeconds = 60.0;
constexpr double kEyesClosedSeconds = 30.0;
constexpr double kEyeMovementSeconds = 30.0;
constexpr double kRunLeadIn = bci2a::kRunLeadIn;    // 32766 -> first 768 of a trial run
constexpr double kRunTail = bci2a::kRunTail;        // after the last trial's break
constexpr double kTrialActive = bci2a::kImageryEnd; // 768 .. end of imagery (duration of the 768 event)
constexpr double kBreakMin = bci2a::kBreakMin;
constexpr double kBreakMax = bci2a::kBreakMax;

// Physical ranges written to the channel headers; samples are saturated to them like an
// amplifier would, so int16 quantisation (range / 65535, about 0.008 uV for EEG) never wraps.
constexpr double kEegRangeUv = 250.0;
constexpr double kEogRangeUv = 500.0;

std::int64_t to_samples(double seconds) { return static_cast<std::int64_t>(std::llround(seconds * kFs)); }

// ------------------------------------------------------------------------------ random numbers

using bla::common::SplitMix64;

// A stream key from the seed, a number (subject, session letter) and a tag naming the use, so
// that each component draws from its own stream and retuning one leaves the others unchanged.
std::uint64_t stream_key(std::uint64_t seed, std::uint64_t a, std::uint64_t b, const char* tag) {
  std::uint64_t h = 1469598103934665603ULL;  // FNV-1a of the tag
  for (const char* p = tag; *p; ++p) {
    h ^= static_cast<unsigned char>(*p);
    h *= 1099511628211ULL;
  }
  std::uint64_t s = seed;
  std::uint64_t out = SplitMix64::step(s);
  s ^= a * 0xD1B54A32D192ED03ULL;
  out ^= SplitMix64::step(s);
  s ^= b * 0x8CB92BA72F3D8DD7ULL;
  out ^= SplitMix64::step(s);
  s ^= h;
  return out ^ SplitMix64::step(s);
}

class Rng {
 public:
  explicit Rng(std::uint64_t key) {
    for (auto& x : s_) x = SplitMix64::step(key);
  }

  std::uint64_t next() {  // xoshiro256**
    const std::uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const std::uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }

  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
  double uniform(double a, double b) { return a + (b - a) * uniform(); }
  int below(int n) { return static_cast<int>(uniform() * n); }
  bool chance(double p) { return uniform() < p; }

  // Box-Muller, for the (few) parameter draws.
  double normal() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    double u1 = uniform();
    while (u1 <= 0.0) u1 = uniform();
    const double u2 = uniform();
    const double r = std::sqrt(-2.0 * std::log(u1));
    spare_ = r * std::sin(2.0 * kPi * u2);
    has_spare_ = true;
    return r * std::cos(2.0 * kPi * u2);
  }
  double normal(double mean, double sd) { return mean + sd * normal(); }
  double clipped_normal(double mean, double sd, double limit) {
    return mean + std::clamp(sd * normal(), -limit, limit);
  }
  double exponential(double mean) { return -mean * std::log(1.0 - uniform()); }

  // Unit-variance, zero-mean noise for driving filters: a sum of four 16-bit uniforms
  // (Irwin-Hall, exact integer arithmetic), one generator call per value.
  float drive() {
    const std::uint64_t r = next();
    const std::int64_t sum = static_cast<std::int64_t>((r & 0xFFFF) + ((r >> 16) & 0xFFFF) +
                                                       ((r >> 32) & 0xFFFF) + (r >> 48));
    // mean 4 * 32767.5, variance 4 * (65536^2 - 1) / 12
    constexpr double kScale = 1.0 / 37837.22692;
    return static_cast<float>((static_cast<double>(sum) - 131070.0) * kScale);
  }

  template <typename T>
  void shuffle(std::vector<T>& v) {  // Fisher-Yates
    for (int i = static_cast<int>(v.size()) - 1; i > 0; --i) std::swap(v[i], v[below(i + 1)]);
  }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  std::array<std::uint64_t, 4> s_{};
  bool has_spare_ = false;
  double spare_ = 0.0;
};

// ------------------------------------------------------------------------------ head geometry

struct Vec3 {
  double x = 0, y = 0, z = 0;  // x to the right ear, y to the nose, z up; unit sphere
};

double distance_cm(const Vec3& a, const Vec3& b) {
  const double dx = a.x - b.x, dy = a.y - b.y, dz = a.z - b.z;
  return kHeadRadiusCm * std::sqrt(dx * dx + dy * dy + dz * dz);
}

Vec3 normalized(Vec3 v) {
  const double n = std::sqrt(v.x * v.x + v.y * v.y + v.z * v.z);
  return {v.x / n, v.y / n, v.z / n};
}

// A 10-10/10-05 site from its lateral angle along the coronal row (negative = left; C3 = -45,
// C5 = -67.5) and its anterior angle along the midline (Fz = 45, FCz = 22.5, POz = -67.5):
// rows are small circles of constant y, which keeps neighbours 3.5 cm apart in both directions
// as on a real cap.
Vec3 scalp(double lateral_deg, double anterior_deg) {
  const double a = lateral_deg * kPi / 180.0, b = anterior_deg * kPi / 180.0;
  return {std::sin(a) * std::cos(b), std::sin(b), std::cos(a) * std::cos(b)};
}

// Sites below the equator in front (the EOG electrodes): lateral angle as a great circle from
// the midline plane, then elevation measured from the vertex over the nose.
Vec3 face(double lateral_deg, double from_vertex_deg) {
  const double a = lateral_deg * kPi / 180.0, b = from_vertex_deg * kPi / 180.0;
  return {std::sin(a), std::cos(a) * std::sin(b), std::cos(a) * std::cos(b)};
}

struct Site {
  double lateral, anterior;
};

// Standard positions of the 22 BCI IV 2a electrodes in file order.
const std::array<Site, kNumEeg> kEegSites = {{
    {0, 45},                                                        // Fz
    {-45, 22.5}, {-22.5, 22.5}, {0, 22.5}, {22.5, 22.5}, {45, 22.5},  // FC3 FC1 FCz FC2 FC4
    {-67.5, 0}, {-45, 0}, {-22.5, 0}, {0, 0}, {22.5, 0}, {45, 0}, {67.5, 0},  // C5 .. C6
    {-45, -22.5}, {-22.5, -22.5}, {0, -22.5}, {22.5, -22.5}, {45, -22.5},  // CP3 .. CP4
    {-22.5, -45}, {0, -45}, {22.5, -45},                                // P1 Pz P2
    {0, -67.5},                                                         // POz
}};

std::array<Vec3, kNumChannels> electrode_positions() {
  std::array<Vec3, kNumChannels> p;
  for (int i = 0; i < kNumEeg; ++i) p[i] = scalp(kEegSites[i].lateral, kEegSites[i].anterior);
  // EOG-left / EOG-central / EOG-right around the eyes (below the outer canthi and on the
  // nasion), as in the 2a montage.
  p[kNumEeg + 0] = face(-28, 108);
  p[kNumEeg + 1] = face(0, 97);
  p[kNumEeg + 2] = face(28, 108);
  return p;
}

// The point between the eyes that ocular artefacts spread from.
const Vec3 kEyes = normalized({0.0, 0.92, -0.40});

double gaussian_kernel(double d_cm, double length_cm) {
  return std::exp(-0.5 * d_cm * d_cm / (length_cm * length_cm));
}

// Ocular propagation: vertical (blink) and horizontal components, 1 at the nearest EOG site,
// decaying exponentially with distance over the scalp (Fz about a quarter of the EOG, Cz a
// tenth, parietal sites a few percent).
struct OcularWeights {
  Eigen::VectorXf vertical = Eigen::VectorXf::Zero(kNumChannels);
  Eigen::VectorXf horizontal = Eigen::VectorXf::Zero(kNumChannels);
};

OcularWeights ocular_weights(const std::array<Vec3, kNumChannels>& pos) {
  OcularWeights w;
  const double d0 = distance_cm(pos[kNumEeg + 1], kEyes);
  constexpr double kDecayCm = 5.5;
  for (int c = 0; c < kNumChannels; ++c) {
    const double d = std::max(0.0, distance_cm(pos[c], kEyes) - d0);
    const double v = std::exp(-d / kDecayCm);
    w.vertical[c] = static_cast<float>(v);
    // Horizontal movements are a left-right dipole: opposite sign on the two sides.
    w.horizontal[c] = static_cast<float>(v * std::clamp(pos[c].x / 0.45, -1.0, 1.0));
  }
  return w;
}

// ------------------------------------------------------------------------------ filters

// 1/f^b noise: white noise through a cascade of first-order pole-zero sections, one pole per
// octave from 0.5 Hz, each zero placed so that the section tilts by -10 b dB per decade on
// average. Flat below 0.5 Hz (the 0.5 Hz high-pass of the real recordings).
struct PinkFilter {
  static constexpr int kSections = 8;
  std::array<float, kSections> p{}, q{}, x1{}, y1{};
  float gain = 1.0f;

  explicit PinkFilter(double exponent) {
    for (int k = 0; k < kSections; ++k) {
      const double fp = 0.5 * std::pow(2.0, k);
      const double fz = fp * std::pow(2.0, exponent / 2.0);
      p[k] = static_cast<float>(std::exp(-2.0 * kPi * fp / kFs));
      q[k] = static_cast<float>(std::exp(-2.0 * kPi * std::min(fz, 0.45 * kFs) / kFs));
    }
    // Unit output variance for unit input variance: energy of the impulse response.
    double energy = 0.0;
    for (int n = 0; n < 20000; ++n) {
      const double y = step(n == 0 ? 1.0f : 0.0f);
      energy += y * y;
    }
    gain = static_cast<float>(1.0 / std::sqrt(energy));
    x1.fill(0.0f);
    y1.fill(0.0f);
  }

  float step(float x) {
    for (int k = 0; k < kSections; ++k) {
      const float y = x - q[k] * x1[k] + p[k] * y1[k];
      x1[k] = x;
      y1[k] = y;
      x = y;
    }
    return x * gain;
  }
};

// A narrow-band rhythm: a two-pole resonator (AR(2)) driven by white noise, scaled to unit
// variance. The peak frequency can be retuned between trials without a discontinuity.
struct Resonator {
  double r = 0.97;
  float a1 = 0, a2 = 0, g = 1, y1 = 0, y2 = 0;

  Resonator(double freq_hz, double bandwidth_hz) : r(std::exp(-kPi * bandwidth_hz / kFs)) { tune(freq_hz); }

  void tune(double freq_hz) {
    const double p1 = 2.0 * r * std::cos(2.0 * kPi * freq_hz / kFs);
    const double p2 = -r * r;
    const double var = (1.0 - p2) / ((1.0 + p2) * ((1.0 - p2) * (1.0 - p2) - p1 * p1));
    a1 = static_cast<float>(p1);
    a2 = static_cast<float>(p2);
    g = static_cast<float>(1.0 / std::sqrt(var));
  }

  float step(float e) {
    const float y = a1 * y1 + a2 * y2 + e;
    y2 = y1;
    y1 = y;
    return y * g;
  }
};

// ------------------------------------------------------------------------------ the timeline

struct TrialInfo {
  std::int64_t start = 0;
  int label = 0;  // 0..3
  bool rejected = false;
};

struct Segment {
  std::int64_t begin = 0, end = 0;
  std::uint16_t code = 0;
};

struct Timeline {
  std::int64_t n_samples = 0;
  std::vector<Event> events;
  std::vector<TrialInfo> trials;
  std::vector<Segment> eog_segments;
};

void add_event(Timeline& tl, std::uint16_t code, std::int64_t sample, std::int64_t duration) {
  tl.events.push_back({code, sample, duration, bci2a::event_description(code)});
}

Timeline build_timeline(int n_eog_runs, int trial_runs, int trials_per_run, double rejected_fraction, Rng& rng) {
  Timeline tl;
  std::int64_t t = 0;

  // EOG calibration: eyes open, eyes closed, eye movements (A04T-style sessions keep only the
  // eye-movement run).
  std::vector<std::pair<std::uint16_t, double>> eog;
  if (n_eog_runs >= 3) {
    eog = {{bci2a::code::kEyesOpen, kEyesOpenSeconds},
           {bci2a::code::kEyesClosed, kEyesClosedSeconds},
           {bci2a::code::kEyeMovements, kEyeMovementSeconds}};
  } else if (n_eog_runs == 2) {
    eog = {{bci2a::code::kEyesOpen, kEyesOpenSeconds}, {bci2a::code::kEyeMovements, kEyeMovementSeconds}};
  } else if (n_eog_runs == 1) {
    eog = {{bci2a::code::kEyeMovements, kEyeMovementSeconds}};
  }
  for (const auto& [code, seconds] : eog) {
    add_event(tl, bci2a::code::kNewRun, t, 0);
    const std::int64_t begin = t + to_samples(1.0);
    const std::int64_t length = to_samples(seconds);
    add_event(tl, code, begin, length);
    tl.eog_segments.push_back({begin, begin + length, code});
    t = begin + length + to_samples(1.0);
  }

  // Which trials carry an artefact bad enough to be marked (1023): about rejected_fraction of
  // them, at least one when the fraction is positive.
  std::vector<bool> rejected(bci2a::kTrialsPerSession, false);
  if (rejected_fraction > 0) {
    const int count = std::clamp(
        static_cast<int>(std::lround(rejected_fraction * bci2a::kTrialsPerSession * rng.uniform(0.6, 1.4))), 1,
        bci2a::kTrialsPerSession);
    std::vector<int> order(bci2a::kTrialsPerSession);
    for (int i = 0; i < bci2a::kTrialsPerSession; ++i) order[i] = i;
    rng.shuffle(order);
    for (int i = 0; i < count; ++i) rejected[order[i]] = true;
  }

  for (int run = 0; run < trial_runs; ++run) {
    add_event(tl, bci2a::code::kNewRun, t, 0);
    t += to_samples(kRunLeadIn);
    std::vector<int> labels;
    for (int c = 0; c < bci2a::kNumClasses; ++c)
      for (int k = 0; k < trials_per_run / bci2a::kNumClasses; ++k) labels.push_back(c);
    rng.shuffle(labels);
    for (int label : labels) {
      TrialInfo trial;
      trial.start = t;
      trial.label = label;
      trial.rejected = rejected[tl.trials.size()];
      tl.trials.push_back(trial);
      t += to_samples(kTrialActive) + to_samples(rng.uniform(kBreakMin, kBreakMax));
    }
    t += to_samples(kRunTail);
  }
  tl.n_samples = t;
  return tl;
}

// ------------------------------------------------------------------------------ sources

// Rhythmic sources: sensorimotor mu and beta at five areas, and posterior alpha.
enum Area { kLeftHand, kRightHand, kFoot, kTongueLeft, kTongueRight, kNumAreas };
constexpr int kMu = 0;                  // source index = band * kNumAreas + area
constexpr int kBeta = kNumAreas;
constexpr int kAlpha = 2 * kNumAreas;
constexpr int kNumRhythms = 2 * kNumAreas + 1;

// Class patterns: target amplitude factor of the mu rhythm of each area during imagery, in
// units of the subject's ERD depth d (factor = 1 - k d; negative k = ERS). Beta follows the
// ERD part (not the ERS) at 0.8 of the depth.
//                                       LH    RH    foot  tongueL tongueR
constexpr double kPattern[4][kNumAreas] = {{0.30, 1.00, 0.10, 0.00, 0.00},     // left hand
                                           {1.00, 0.30, 0.10, 0.00, 0.00},     // right hand
                                           {-0.50, -0.50, 1.00, 0.00, 0.00},   // feet
                                           {-0.45, -0.45, 0.10, 1.00, 1.00}};  // tongue

// Smooth 0 -> 1 -> 0 window: rises over [on, on + ramp], stays, falls over [off, off + ramp].
double plateau(double t, double on, double off, double ramp) {
  if (t <= on || t >= off + ramp) return 0.0;
  if (t < on + ramp) return 0.5 - 0.5 * std::cos(kPi * (t - on) / ramp);
  if (t <= off) return 1.0;
  return 0.5 + 0.5 * std::cos(kPi * (t - off) / ramp);
}

double hann_bump(double t, double begin, double length) {
  if (t <= begin || t >= begin + length) return 0.0;
  return 0.5 - 0.5 * std::cos(2.0 * kPi * (t - begin) / length);
}

std::string subject_tag(int subject) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "A%02d", subject);
  return buf;
}

void check_subject(int subject) {
  if (subject < 1 || subject > 99)
    throw std::invalid_argument("synthetic subject " + std::to_string(subject) + " is not in 1..99");
}

}  // namespace

// ------------------------------------------------------------------------------ subjects

SyntheticSubject synthetic_subject(int subject, std::uint64_t seed) {
  check_subject(subject);
  // Ability ranks: a seeded permutation of 0..8 over subjects 1..9, so that every seed gives the
  // spread of the real data (rank 0 and, half of the time, rank 1 are non-responders). Subjects
  // beyond 9 draw a rank of their own.
  Rng rank_rng(stream_key(seed, 0, 0, "ability ranks"));
  std::vector<int> ranks(9);
  for (int i = 0; i < 9; ++i) ranks[i] = i;
  rank_rng.shuffle(ranks);
  const bool second_non_responder = rank_rng.chance(0.5);

  Rng rng(stream_key(seed, static_cast<std::uint64_t>(subject), 0, "subject"));
  const int rank = subject <= 9 ? ranks[subject - 1] : rng.below(9);
  const double ability = rank / 8.0;

  SyntheticSubject s;
  s.subject = subject;
  const bool non_responder = rank == 0 || (rank == 1 && second_non_responder);
  if (non_responder) {
    s.erd_depth = rng.uniform(0.17, 0.20);
  } else {
    s.erd_depth = std::clamp(0.22 + 0.28 * ability + rng.uniform(-0.02, 0.02), 0.05, 0.5);
  }
  s.erd_probability = std::clamp(0.75 + 0.2 * ability + rng.uniform(-0.02, 0.02), 0.7, 0.95);
  s.mu_peak_hz = rng.clipped_normal(11.7, 0.4, 0.5);
  s.beta_peak_hz = rng.uniform(19.0, 25.0);
  s.background_rms_uv = rng.uniform(11.0, 22.0);
  s.spectral_exponent = rng.uniform(1.3, 1.95);
  s.blink_rate_per_min = rng.uniform(4.5, 17.0);
  s.session_gain_shift = rng.uniform(0.03, 0.12);
  s.pattern_shift = rng.uniform(0.03, 0.12);
  s.mu_rms_uv = rng.uniform(6.5, 9.5) * (0.75 + 0.6 * ability);
  s.beta_rms_uv = s.mu_rms_uv * rng.uniform(0.35, 0.55);
  s.alpha_rms_uv = rng.uniform(4.0, 9.0);
  s.heart_rate_bpm = rng.uniform(58.0, 82.0);
  return s;
}

// ------------------------------------------------------------------------------ sessions

Recording synthesize_session(int subject, char session, const SyntheticOptions& options,
                             std::vector<int>* true_labels) {
  check_subject(subject);
  if (session == 't') session = 'T';
  if (session == 'e') session = 'E';
  if (session != 'T' && session != 'E')
    throw std::invalid_argument(std::string("synthetic session must be 'T' or 'E', got '") + session + "'");
  if (options.n_eog_runs < 0 || options.n_eog_runs > 3)
    throw std::invalid_argument("n_eog_runs must be 0..3, got " + std::to_string(options.n_eog_runs));
  if (!(options.rejected_fraction >= 0 && options.rejected_fraction <= 1))
    throw std::invalid_argument("rejected_fraction must be in [0, 1]");
  if (options.trial_runs < 1 || options.trial_runs > bci2a::kRunsPerSession)
    throw std::invalid_argument("trial_runs must be 1..6, got " + std::to_string(options.trial_runs));
  if (options.trials_per_run < bci2a::kNumClasses || options.trials_per_run > bci2a::kTrialsPerRun ||
      options.trials_per_run % bci2a::kNumClasses != 0)
    throw std::invalid_argument("trials_per_run must be a multiple of 4 in 4..48, got " +
                                std::to_string(options.trials_per_run));

  const std::uint64_t seed = options.seed;
  const SyntheticSubject subj = synthetic_subject(subject, seed);
  const auto sess = static_cast<std::uint64_t>(session);
  const auto subj_key = static_cast<std::uint64_t>(subject);

  Rng events_rng(stream_key(seed, subj_key, sess, "events"));
  Timeline tl = build_timeline(options.n_eog_runs, options.trial_runs, options.trials_per_run,
                               options.rejected_fraction, events_rng);
  const std::int64_t n = tl.n_samples;
  const auto pos = electrode_positions();

  // Subject anatomy, shared by T and E: where the areas lie and how wide they project.
  Rng anat(stream_key(seed, subj_key, 0, "anatomy"));
  std::array<Site, kNumAreas> area_sites = {{{-45, 3}, {45, 3}, {0, -6}, {-70, 10}, {70, 10}}};
  for (auto& s : area_sites) {
    s.lateral += anat.uniform(-5, 5);
    s.anterior += anat.uniform(-5, 5);
  }
  const double kernel_cm = anat.uniform(3.5, 4.5);
  std::array<double, kNumRhythms> rhythm_rms{};
  for (int a = 0; a < kNumAreas; ++a) {
    const double area_scale = a <= kRightHand ? 1.0 : (a == kFoot ? 0.7 : 0.55);
    rhythm_rms[kMu + a] = subj.mu_rms_uv * area_scale * anat.uniform(0.8, 1.2);
    rhythm_rms[kBeta + a] = subj.beta_rms_uv * area_scale * anat.uniform(0.8, 1.2);
  }
  rhythm_rms[kAlpha] = subj.alpha_rms_uv;
  std::array<double, kNumAreas> mu_freq{};
  for (int a = 0; a < kNumAreas; ++a) mu_freq[a] = subj.mu_peak_hz + anat.uniform(-0.3, 0.3);
  const double alpha_freq = subj.mu_peak_hz - anat.uniform(0.5, 1.5);

  // Session non-stationarity (E differs from T): overall gain, shifted source positions (cap
  // placement), per-electrode gain (impedance), changed rhythm strengths.
  Rng ses(stream_key(seed, subj_key, sess, "session"));
  double session_gain = 1.0;
  double depth_scale = 1.0;
  Eigen::VectorXf channel_gain = Eigen::VectorXf::Ones(kNumChannels);
  if (session == 'E') {
    const double sign = ses.chance(0.5) ? 1.0 : -1.0;
    session_gain = 1.0 + sign * subj.session_gain_shift * ses.uniform(0.6, 1.0);
    depth_scale = ses.uniform(0.9, 1.05);
    // A pattern_shift of 0.1 moves the areas by about 1.2 degrees (0.2 cm), which changes the
    // mixing weights of the neighbouring electrodes by several percent.
    for (auto& s : area_sites) {
      s.lateral += subj.pattern_shift * 12.0 * ses.normal() / std::sqrt(2.0);
      s.anterior += subj.pattern_shift * 12.0 * ses.normal() / std::sqrt(2.0);
    }
    for (int c = 0; c < kNumChannels; ++c)
      channel_gain[c] = static_cast<float>(1.0 + ses.clipped_normal(0.0, 0.2 * subj.pattern_shift, 0.1));
    for (double& r : rhythm_rms) r *= 1.0 + ses.clipped_normal(0.0, 0.3 * subj.pattern_shift, 0.1);
  } else {
    for (int c = 0; c < kNumChannels; ++c)
      channel_gain[c] = static_cast<float>(1.0 + ses.clipped_normal(0.0, 0.02, 0.05));
  }

  // (n, 25) column-major accumulator in microvolts; converted to the row-major layout at the end.
  Eigen::MatrixXf out = Eigen::MatrixXf::Zero(n, kNumChannels);

  // ---- background: spatially correlated 1/f^b noise. Sources under every electrode plus a
  // ring of neighbouring sites and one global component (the common mastoid reference),
  // blurred by a Gaussian kernel.
  {
    std::vector<Vec3> src(pos.begin(), pos.end());
    for (const Site& s : std::vector<Site>{{-45, 45}, {45, 45}, {-90 + 1e-3, 0}, {90 - 1e-3, 0},
                                           {-45, -45}, {45, -45}, {-20, -80}, {20, -80}})
      src.push_back(scalp(s.lateral, s.anterior));
    const int n_src = static_cast<int>(src.size()) + 1;  // + global
    Eigen::MatrixXf mix_t(n_src, kNumChannels);           // (sources, channels)
    Rng bg(stream_key(seed, subj_key, sess, "background"));
    for (int s = 0; s < n_src - 1; ++s) {
      const double strength = 1.0 + bg.clipped_normal(0.0, 0.2, 0.5);
      for (int c = 0; c < kNumChannels; ++c)
        mix_t(s, c) = static_cast<float>(strength * gaussian_kernel(distance_cm(src[s], pos[c]), 4.0));
    }
    for (int c = 0; c < kNumChannels; ++c) mix_t(n_src - 1, c) = 0.7f;
    double mean_var = 0.0;
    for (int c = 0; c < kNumEeg; ++c) mean_var += mix_t.col(c).squaredNorm();
    mean_var /= kNumEeg;
    mix_t *= static_cast<float>(subj.background_rms_uv / std::sqrt(mean_var));

    std::vector<PinkFilter> filters(n_src, PinkFilter(subj.spectral_exponent));
    constexpr std::int64_t kChunk = 4096;
    Eigen::MatrixXf block(kChunk, n_src);  // (chunk, sources)
    for (std::int64_t c0 = 0; c0 < n; c0 += kChunk) {
      const std::int64_t len = std::min(kChunk, n - c0);
      for (int s = 0; s < n_src; ++s)
        for (std::int64_t i = 0; i < len; ++i) block(i, s) = filters[s].step(bg.drive());
      out.middleRows(c0, len).noalias() += block.topRows(len) * mix_t;
    }
  }

  // ---- rhythms with their envelopes: slow waxing and waning, per-trial ERD/ERS, beta rebound.
  {
    Eigen::MatrixXf mix_t(kNumRhythms, kNumChannels);  // (rhythms, channels)
    for (int a = 0; a < kNumAreas; ++a) {
      const Vec3 p = scalp(area_sites[a].lateral, area_sites[a].anterior);
      // The mesial foot area lies deeper, so its field is broader on the scalp.
      const double len = a == kFoot ? 1.3 * kernel_cm : kernel_cm;
      for (int c = 0; c < kNumChannels; ++c) {
        const double w = gaussian_kernel(distance_cm(p, pos[c]), len);
        mix_t(kMu + a, c) = static_cast<float>(w);
        mix_t(kBeta + a, c) = static_cast<float>(w);
      }
    }
    {
      const Vec3 p = scalp(0, -80);
      for (int c = 0; c < kNumChannels; ++c)
        mix_t(kAlpha, c) = static_cast<float>(gaussian_kernel(distance_cm(p, pos[c]), 5.0));
    }

    Eigen::MatrixXf rhythm(n, kNumRhythms);  // (n, rhythms): envelope first, then the signal
    Rng rr(stream_key(seed, subj_key, sess, "rhythms"));

    // Slow log-amplitude fluctuation: AR(1) with a 2.5 s time constant.
    {
      const double rho = std::exp(-1.0 / (2.5 * kFs));
      const double innov = std::sqrt(1.0 - rho * rho);
      for (int s = 0; s < kNumRhythms; ++s) {
        const double sigma = s == kAlpha ? 0.4 : 0.15;
        double z = sigma * rr.normal();
        for (std::int64_t i = 0; i < n; ++i) {
          z = rho * z + innov * sigma * rr.drive();
          rhythm(i, s) = static_cast<float>(std::exp(z));
        }
      }
    }
    // Eyes closed: posterior alpha about three times stronger, mu slightly stronger.
    for (const Segment& seg : tl.eog_segments) {
      if (seg.code != bci2a::code::kEyesClosed) continue;
      const double len = static_cast<double>(seg.end - seg.begin) / kFs;
      for (std::int64_t i = seg.begin; i < seg.end; ++i) {
        const double w = plateau(static_cast<double>(i - seg.begin) / kFs, 0.0, len - 1.0, 1.0);
        rhythm(i, kAlpha) *= static_cast<float>(1.0 + 2.0 * w);
        for (int a = 0; a < kNumAreas; ++a) rhythm(i, kMu + a) *= static_cast<float>(1.0 + 0.2 * w);
      }
    }

    // Per trial: the retuned mu frequency and the class pattern.
    std::vector<std::array<double, kNumAreas>> trial_mu_freq(tl.trials.size());
    for (std::size_t k = 0; k < tl.trials.size(); ++k) {
      const TrialInfo& trial = tl.trials[k];
      for (int a = 0; a < kNumAreas; ++a) trial_mu_freq[k][a] = mu_freq[a] + rr.clipped_normal(0.0, 0.4, 1.0);
      const bool shows = rr.chance(subj.erd_probability);
      const double d = shows ? subj.erd_depth * depth_scale * rr.uniform(0.7, 1.3) : 0.0;
      const double onset = bci2a::kCueOnset + rr.uniform(0.3, 0.8) + rr.clipped_normal(0.0, 0.15, 0.3);
      const double offset = bci2a::kImageryEnd + rr.uniform(-0.1, 0.2);
      const double rebound = shows ? rr.uniform(0.5, 1.2) * d : 0.0;
      if (d <= 0.0) continue;
      const std::int64_t first = trial.start + to_samples(onset);
      const std::int64_t last = std::min(n, trial.start + to_samples(offset + 1.8));
      for (std::int64_t i = first; i < last; ++i) {
        const double t = static_cast<double>(i - trial.start) / kFs;
        const double w = plateau(t, onset, offset, 0.5);
        const double wr = hann_bump(t, offset + 0.2, 1.0);
        for (int a = 0; a < kNumAreas; ++a) {
          const double k_depth = kPattern[trial.label][a];
          const double mu = std::max(0.05, 1.0 - k_depth * d * w);
          const double beta_erd = k_depth > 0 ? 0.8 * k_depth * d : 0.0;
          const double beta = std::max(0.05, 1.0 - beta_erd * w) * (1.0 + (k_depth > 0.5 ? rebound : 0.0) * wr);
          rhythm(i, kMu + a) *= static_cast<float>(mu);
          rhythm(i, kBeta + a) *= static_cast<float>(beta);
        }
      }
    }

    // The oscillations themselves, retuned at each trial start.
    std::size_t next_trial = 0;
    std::array<Resonator, kNumRhythms> osc = {
        Resonator(mu_freq[0], 2.0), Resonator(mu_freq[1], 2.0), Resonator(mu_freq[2], 2.0),
        Resonator(mu_freq[3], 2.0), Resonator(mu_freq[4], 2.0),
        Resonator(subj.beta_peak_hz, 5.0), Resonator(subj.beta_peak_hz + 1.0, 5.0),
        Resonator(subj.beta_peak_hz - 1.0, 5.0), Resonator(subj.beta_peak_hz + 0.5, 5.0),
        Resonator(subj.beta_peak_hz - 0.5, 5.0), Resonator(alpha_freq, 1.5)};
    for (std::int64_t c0 = 0; c0 < n;) {
      std::int64_t c1 = n;
      if (next_trial < tl.trials.size()) c1 = std::min(n, tl.trials[next_trial].start);
      for (int s = 0; s < kNumRhythms; ++s) {
        const float amp = static_cast<float>(rhythm_rms[s]);
        for (std::int64_t i = c0; i < c1; ++i) rhythm(i, s) *= amp * osc[s].step(rr.drive());
      }
      c0 = c1;
      if (next_trial < tl.trials.size() && c0 == tl.trials[next_trial].start) {
        for (int a = 0; a < kNumAreas; ++a) osc[kMu + a].tune(trial_mu_freq[next_trial][a]);
        ++next_trial;
      }
    }
    out.noalias() += rhythm * mix_t;
  }

  // ---- artefacts
  const OcularWeights ocular = ocular_weights(pos);
  Rng art(stream_key(seed, subj_key, sess, "artefacts"));
  auto add_pattern = [&](std::int64_t begin, std::int64_t length, const Eigen::VectorXf& weights,
                         auto&& waveform) {
    for (std::int64_t i = std::max<std::int64_t>(0, begin); i < std::min(n, begin + length); ++i)
      out.row(i) += static_cast<float>(waveform(i - begin)) * weights.transpose();
  };
  auto blink = [&](std::int64_t at, double amplitude_uv) {
    const std::int64_t len = to_samples(art.uniform(0.2, 0.3));  // ~250 ms Hann
    add_pattern(at, len, ocular.vertical, [&](std::int64_t k) {
      return amplitude_uv * (0.5 - 0.5 * std::cos(2.0 * kPi * static_cast<double>(k) / static_cast<double>(len)));
    });
  };
  auto eye_movement = [&](std::int64_t at, double length_s, double horizontal_uv, double vertical_uv,
                          bool hold) {
    const std::int64_t len = to_samples(length_s);
    Eigen::VectorXf w = static_cast<float>(horizontal_uv) * ocular.horizontal +
                        static_cast<float>(vertical_uv) * ocular.vertical;
    add_pattern(at, len, w, [&](std::int64_t k) {
      const double t = static_cast<double>(k) / static_cast<double>(len);
      // A held fixation with 60 ms saccades at each end, or a smooth half-sine drift.
      return hold ? plateau(t * length_s, 0.0, length_s - 0.06, 0.06) : std::sin(kPi * t);
    });
  };
  auto emg_burst = [&](std::int64_t at, double length_s, double amplitude_uv, int side) {
    const std::int64_t len = to_samples(length_s);
    Eigen::VectorXf w(kNumChannels);
    for (int c = 0; c < kNumChannels; ++c) {
      // Temporal and frontal muscles: lateral sites of the chosen side(s).
      const double lateral = side == 0 ? std::abs(pos[c].x) : std::max(0.0, side * pos[c].x);
      w[c] = static_cast<float>(std::pow(lateral, 2.0) * (1.0 + 0.5 * std::max(0.0, pos[c].y)));
    }
    // Independent noise per channel (muscle fibres are not a single dipole), high-passed by a
    // first difference and low-passed by a one-pole smoother: 20-100 Hz.
    for (int c = 0; c < kNumChannels; ++c) {
      if (w[c] < 0.02f) continue;
      float prev = 0.0f, smooth = 0.0f;
      for (std::int64_t k = 0; k < len && at + k < n; ++k) {
        const float e = art.drive();
        smooth = 0.6f * smooth + 0.4f * (e - prev);
        prev = e;
        const double env = 0.5 - 0.5 * std::cos(2.0 * kPi * static_cast<double>(k) / static_cast<double>(len));
        out(at + k, c) += static_cast<float>(amplitude_uv * 1.6 * env * w[c]) * smooth;
      }
    }
  };

  // Blinks (Poisson at the subject's rate, none with the eyes closed) and slow eye movements
  // (Poisson, about 0.2 Hz, up to 500 ms) everywhere but in the eye-movement task, which has
  // its own sequence.
  auto in_segment = [&](std::int64_t i, std::uint16_t code) {
    for (const Segment& s : tl.eog_segments)
      if (s.code == code && i >= s.begin && i < s.end) return true;
    return false;
  };
  {
    const double blink_mean_s = 60.0 / subj.blink_rate_per_min;
    for (double t = art.exponential(blink_mean_s); t < static_cast<double>(n) / kFs - 1.0;
         t += art.exponential(blink_mean_s)) {
      const std::int64_t i = to_samples(t);
      if (in_segment(i, bci2a::code::kEyesClosed) || in_segment(i, bci2a::code::kEyeMovements)) continue;
      blink(i, art.uniform(50.0, 150.0));
    }
    for (double t = art.exponential(5.0); t < static_cast<double>(n) / kFs - 1.0; t += art.exponential(5.0)) {
      const std::int64_t i = to_samples(t);
      if (in_segment(i, bci2a::code::kEyeMovements)) continue;
      eye_movement(i, art.uniform(0.2, 0.5), art.uniform(-30.0, 30.0), art.uniform(-15.0, 15.0), false);
    }
    // Rare EMG bursts (jaw, swallowing): about one a minute.
    for (double t = art.exponential(60.0); t < static_cast<double>(n) / kFs - 2.0; t += art.exponential(60.0))
      emg_burst(to_samples(t), art.uniform(0.2, 1.0), art.uniform(5.0, 20.0), art.below(3) - 1);
  }
  // The eye-movement task: fixations left/right/up/down held ~1 s, and deliberate blinks.
  for (const Segment& seg : tl.eog_segments) {
    if (seg.code != bci2a::code::kEyeMovements) continue;
    for (std::int64_t i = seg.begin + to_samples(1.0); i < seg.end - to_samples(2.0);
         i += to_samples(art.uniform(1.5, 2.5))) {
      const int kind = art.below(5);
      const double amp = art.uniform(80.0, 180.0);
      if (kind == 4) {
        blink(i, art.uniform(80.0, 150.0));
      } else {
        const double h = kind == 0 ? -amp : (kind == 1 ? amp : 0.0);
        const double v = kind == 2 ? amp : (kind == 3 ? -amp : 0.0);
        eye_movement(i, art.uniform(0.8, 1.2), h, 0.6 * v, true);
      }
    }
  }
  // Rejected trials really contain what got them rejected: a strong EMG burst or a large eye
  // movement / blink volley during the cue and imagery.
  for (const TrialInfo& trial : tl.trials) {
    if (!trial.rejected) continue;
    const std::int64_t at = trial.start + to_samples(art.uniform(2.0, 4.5));
    if (art.chance(0.5)) {
      emg_burst(at, art.uniform(0.6, 1.5), art.uniform(40.0, 80.0), art.below(3) - 1);
    } else {
      eye_movement(at, art.uniform(0.6, 1.0), art.uniform(-150.0, 150.0), art.uniform(60.0, 150.0), true);
      blink(at + to_samples(1.1), art.uniform(100.0, 150.0));
    }
  }

  // ---- line noise (50 Hz is exactly 5 samples per period at 250 Hz), ECG, amplifier noise.
  {
    Rng misc(stream_key(seed, subj_key, sess, "misc"));
    for (int c = 0; c < kNumChannels; ++c) {
      const double amp = misc.uniform(0.1, 0.8);
      const double phase = misc.uniform(0.0, 2.0 * kPi);
      std::array<float, 5> period{};
      for (int k = 0; k < 5; ++k) period[k] = static_cast<float>(amp * std::sin(phase + 2.0 * kPi * k / 5.0));
      for (std::int64_t i = 0; i < n; ++i) out(i, c) += period[i % 5];
    }
    // ECG through the left-mastoid reference: a QRS-like biphasic spike (~40 ms) and a T wave,
    // 0.5-2 uV, larger towards the right side.
    Eigen::VectorXf ecg_w(kNumChannels);
    for (int c = 0; c < kNumChannels; ++c)
      ecg_w[c] = static_cast<float>(misc.uniform(0.5, 1.0) * (1.2 + 0.6 * pos[c].x) * (c < kNumEeg ? 1.0 : 0.7));
    const double rr_mean = 60.0 / subj.heart_rate_bpm;
    std::vector<float> beat(to_samples(0.45));
    for (std::size_t k = 0; k < beat.size(); ++k) {
      const double t = static_cast<double>(k) / kFs;
      const double qrs = -(t - 0.04) / 0.012 * std::exp(-0.5 * std::pow((t - 0.04) / 0.012, 2.0));
      const double tw = 0.3 * std::exp(-0.5 * std::pow((t - 0.3) / 0.05, 2.0));
      beat[k] = static_cast<float>(qrs + tw);
    }
    for (double t = misc.uniform(0.0, rr_mean); t < static_cast<double>(n) / kFs;
         t += rr_mean * (1.0 + misc.clipped_normal(0.0, 0.04, 0.1))) {
      const std::int64_t i0 = to_samples(t);
      for (std::size_t k = 0; k < beat.size() && i0 + static_cast<std::int64_t>(k) < n; ++k)
        out.row(i0 + static_cast<std::int64_t>(k)) += beat[k] * ecg_w.transpose();
    }
    for (int c = 0; c < kNumChannels; ++c) {
      const float sd = static_cast<float>(misc.uniform(0.5, 1.0));
      for (std::int64_t i = 0; i < n; ++i) out(i, c) += sd * misc.drive();
    }
  }

  // ---- session gain, saturation at the physical range, into the recording.
  for (int c = 0; c < kNumChannels; ++c) {
    const float g = static_cast<float>(session_gain) * channel_gain[c];
    const float lim = static_cast<float>(c < kNumEeg ? kEegRangeUv : kEogRangeUv);
    out.col(c) = (out.col(c) * g).cwiseMax(-lim).cwiseMin(lim);
  }

  Recording rec;
  const std::string tag = subject_tag(subject);
  rec.source = "synthetic BCI IV 2a look-alike (bla_drone synthesize_session: seed " + std::to_string(seed) +
               ", subject " + std::to_string(subject) + ", session " + session + ")";
  rec.patient_id = tag;
  rec.recording_id = tag + session;
  {
    // 2008-01-07 09:00 UTC plus a seeded day and hour; E follows T by 1-3 weeks.
    Rng clock(stream_key(seed, subj_key, 0, "dates"));
    const std::int64_t day = 86400;
    std::int64_t t0 = 1199696400 + clock.below(300) * day + clock.below(8) * 3600 + clock.below(60) * 60;
    const std::int64_t gap = (7 + clock.below(15)) * day + (clock.below(5) - 2) * 3600;
    rec.start_unix_seconds = session == 'T' ? t0 : t0 + gap;
  }
  rec.sample_rate = kFs;
  for (int c = 0; c < kNumChannels; ++c) {
    Channel ch;
    if (c < kNumEeg) {
      ch.label = std::string("EEG-") + bci2a::kEegChannels[c];
      ch.kind = ChannelKind::Eeg;
      ch.physical_min = -kEegRangeUv;
      ch.physical_max = kEegRangeUv;
    } else {
      ch.label = bci2a::kEogChannels[c - kNumEeg];
      ch.kind = ChannelKind::Eog;
      ch.physical_min = -kEogRangeUv;
      ch.physical_max = kEogRangeUv;
    }
    ch.unit = "uV";
    rec.channels.push_back(ch);
  }
  rec.samples = out;  // (n, 25) row-major

  // Events of the trials, interleaved with the run starts in time order. At one sample the
  // order is 768, 1023, as in the real files; the cue follows 2 s later.
  std::vector<Event> trial_events;
  std::vector<int> labels_1based;
  for (const TrialInfo& trial : tl.trials) {
    trial_events.push_back({bci2a::code::kTrialStart, trial.start, to_samples(kTrialActive),
                            bci2a::event_description(bci2a::code::kTrialStart)});
    if (trial.rejected)
      trial_events.push_back({bci2a::code::kRejectedTrial, trial.start, to_samples(kTrialActive),
                              bci2a::event_description(bci2a::code::kRejectedTrial)});
    const std::uint16_t cue = session == 'T' ? bci2a::cue_of_class(trial.label) : bci2a::code::kCueUnknown;
    trial_events.push_back(
        {cue, trial.start + to_samples(bci2a::kCueOnset), to_samples(bci2a::kCueDuration), bci2a::event_description(cue)});
    labels_1based.push_back(trial.label + 1);
  }
  rec.events = tl.events;
  rec.events.insert(rec.events.end(), trial_events.begin(), trial_events.end());
  std::stable_sort(rec.events.begin(), rec.events.end(),
                   [](const Event& a, const Event& b) { return a.sample < b.sample; });
  if (true_labels) *true_labels = labels_1based;
  rec.validate();
  return rec;
}

SynthWriteResult write_synthetic_dataset(const std::string& out_dir, const std::vector<int>& subjects,
                                         std::uint64_t seed, void (*progress)(const std::string& file),
                                         SynthFormats formats) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::create_directories(fs::path(out_dir) / "true_labels", ec);
  if (ec) throw EegError(out_dir + ": cannot create the output folder: " + ec.message());

  SynthWriteResult result;
  auto done = [&](const fs::path& p) {
    result.files.push_back(p.string());
    if (progress) progress(p.string());
  };
  for (int subject : subjects) {
    check_subject(subject);
    const std::string tag = subject_tag(subject);
    Rng demo(stream_key(seed, static_cast<std::uint64_t>(subject), 0, "demographics"));
    const std::string gender = demo.chance(0.5) ? "m" : "f";
    const int age = 20 + demo.below(16);
    for (char session : {'T', 'E'}) {
      SyntheticOptions opt;
      opt.seed = seed;
      // The real A04T has a single EOG run; every other session three.
      opt.n_eog_runs = (subject == 4 && session == 'T') ? 1 : 3;
      std::vector<int> labels;
      const Recording rec = synthesize_session(subject, session, opt, &labels);
      const fs::path base = fs::path(out_dir) / (tag + session);
      if (formats.gdf) {
        write_gdf(rec, base.string() + ".gdf");
        done(base.string() + ".gdf");
      }
      if (session == 'E') {
        const fs::path lab = fs::path(out_dir) / "true_labels" / (tag + "E.mat");
        write_true_labels(labels, lab.string());
        done(lab);
      }
      if (formats.mat) {
        write_bnci_mat(rec, base.string() + ".mat", session == 'E' ? labels : std::vector<int>{}, gender,
                       age);
        done(base.string() + ".mat");
      }
    }
  }
  return result;
}

}  // namespace bla::eeg
