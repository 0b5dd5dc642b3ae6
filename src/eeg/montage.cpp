// Channel selection by label and band-limited resampling: how recordings of other montages
// and rates (PhysioNet EEGMMI at 160 Hz, BioSemi at 512 Hz, ...) become the 22-channel
// 250 Hz input of the BCI IV 2a encoders.
#include "bla_drone/eeg/montage.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <string>
#include <vector>

#include "bla_drone/eeg/bci_iv_2a.h"

namespace bla::eeg {

namespace {

std::string where_of(const Recording& rec) {
  return rec.source.empty() ? std::string("recording") : rec.source;
}

// Reference suffixes of bipolar-looking labels ("EEG FZ-REF", "C3-LE", "Cz-A1", "Fz-M1"):
// the electrode is the part before the last '-'.
std::string strip_reference(const std::string& label) {
  const std::size_t dash = label.rfind('-');
  if (dash == std::string::npos || dash == 0) return label;
  const std::string ref = normalize_label(label.substr(dash + 1));
  static const char* kRefs[] = {"ref", "le", "re", "ar", "avg", "a1", "a2", "m1", "m2", "lm", "rm"};
  for (const char* r : kRefs)
    if (ref == r) return label.substr(0, dash);
  return label;
}

// Old 10-20 names of the temporal/parietal electrodes that 10-10 renamed.
std::string modern_name(const std::string& normalized) {
  if (normalized == "t3") return "t7";
  if (normalized == "t4") return "t8";
  if (normalized == "t5") return "p7";
  if (normalized == "t6") return "p8";
  return normalized;
}

// Index of the channel for `label`: exact, then normalize_label (case, punctuation, "EEG-"
// prefix: "C3..", "Fc3.", "EEG-C3" all match "C3"/"FC3"), then with a reference suffix
// removed and old 10-20 names mapped; -1 if none.
int find_label(const Recording& rec, const std::string& label) {
  const int direct = rec.find_channel(label);
  if (direct >= 0) return direct;
  const std::string wanted = modern_name(normalize_label(strip_reference(label)));
  for (int i = 0; i < rec.n_channels(); ++i)
    if (modern_name(normalize_label(strip_reference(rec.channels[i].label))) == wanted) return i;
  return -1;
}

// The channels `indices` of `rec`, relabelled `labels`; everything else is kept.
Recording pick(const Recording& rec, const std::vector<int>& indices,
               const std::vector<std::string>& labels) {
  Recording out;
  out.source = rec.source;
  out.patient_id = rec.patient_id;
  out.recording_id = rec.recording_id;
  out.start_unix_seconds = rec.start_unix_seconds;
  out.sample_rate = rec.sample_rate;
  out.events = rec.events;
  out.samples.resize(rec.n_samples(), static_cast<Eigen::Index>(indices.size()));  // (n, picked)
  for (std::size_t c = 0; c < indices.size(); ++c) {
    Channel ch = rec.channels[indices[c]];
    ch.label = labels[c];
    out.channels.push_back(ch);
    out.samples.col(static_cast<Eigen::Index>(c)) = rec.samples.col(indices[c]);
  }
  return out;
}

// The distributed BCI IV 2a GDF files label most electrodes by number ("EEG-Fz", "EEG-0",
// ..., "EEG-C3", "EEG-6", "EEG-Cz", ..., "EEG-Pz", "EEG-15", "EEG-16"), and the reference
// notes that the label "EEG-Pz" at position 22 is really POz. Such a recording (exactly 22
// EEG channels whose labels are the 2a names, numbers, or "Pz" at position 22) is mapped by
// position, not by name, so that POz is not mistaken for Pz.
bool is_bci2a_numbered_layout(const Recording& rec, std::vector<int>& eeg) {
  eeg.clear();
  for (int i = 0; i < rec.n_channels(); ++i)
    if (rec.channels[i].kind == ChannelKind::Eeg) eeg.push_back(i);
  if (eeg.size() != static_cast<std::size_t>(bci2a::kNumEegChannels)) return false;
  bool any_unnamed = false;
  for (int i = 0; i < bci2a::kNumEegChannels; ++i) {
    const std::string have = normalize_label(rec.channels[eeg[i]].label);
    const std::string want = normalize_label(bci2a::kEegChannels[i]);
    if (have == want) continue;
    const bool number = !have.empty() && std::all_of(have.begin(), have.end(),
                                                     [](unsigned char c) { return std::isdigit(c); });
    const bool pz_for_poz = i == bci2a::kNumEegChannels - 1 && have == "pz";
    if (!number && !pz_for_poz) return false;
    any_unnamed = true;
  }
  return any_unnamed;
}

// ------------------------------------------------------------------ resampling

// Zeroth-order modified Bessel function of the first kind (power series; converges fast
// for the beta of the Kaiser window).
double bessel_i0(double x) {
  double sum = 1, term = 1;
  const double q = x * x / 4;
  for (int k = 1; k < 200; ++k) {
    term *= q / (static_cast<double>(k) * k);
    sum += term;
    if (term < sum * 1e-17) break;
  }
  return sum;
}

// The resampling kernel. Continuous-time: an ideal low-pass at `cutoff` Hz, Kaiser-windowed
// over +-half_width seconds, evaluated at input-sample spacing. Zero phase (symmetric about
// the output instant), so there is no group delay to correct: output sample n is centred on
// input time n / target_rate and the events keep their times.
struct Kernel {
  double fin = 0;         // input rate, Hz
  double cutoff = 0;      // Hz
  double half_width = 0;  // s
  double beta = 0;
  double i0_beta = 1;
  int reach = 0;          // input samples either side that can carry weight

  // Weights of input samples q + j, j = -reach .. reach + 1, for an output instant at input
  // position q + frac (0 <= frac < 1); normalised to unit sum so that DC passes exactly.
  void weights(double frac, std::vector<double>& w) const {
    w.assign(2 * reach + 2, 0.0);
    double sum = 0;
    for (int j = -reach; j <= reach + 1; ++j) {
      const double tau = (j - frac) / fin;  // s from the output instant
      const double u = tau / half_width;
      if (std::fabs(u) >= 1) continue;
      const double arg = 2 * cutoff * tau;
      const double sinc = std::fabs(arg) < 1e-12 ? 1.0 : std::sin(M_PI * arg) / (M_PI * arg);
      const double window = bessel_i0(beta * std::sqrt(1 - u * u)) / i0_beta;
      const double value = sinc * window;
      w[j + reach] = value;
      sum += value;
    }
    if (sum != 0)
      for (double& v : w) v /= sum;
  }
};

// Whether fout / fin = L / M with small integers (exact polyphase tables), e.g. 160 -> 250
// gives 25 / 16, 512 -> 250 gives 125 / 256.
bool rational_ratio(double fin, double fout, std::int64_t& L, std::int64_t& M) {
  for (double scale : {1.0, 1000.0}) {
    const double a = fin * scale, b = fout * scale;
    if (std::fabs(a - std::round(a)) > 1e-9 * scale || std::fabs(b - std::round(b)) > 1e-9 * scale)
      continue;
    const std::int64_t ia = std::llround(a), ib = std::llround(b);
    if (ia <= 0 || ib <= 0) continue;
    const std::int64_t g = std::gcd(ia, ib);
    L = ib / g;
    M = ia / g;
    return L <= 20000 && M <= 1000000;
  }
  return false;
}

// Input samples outside the recording are continued by odd reflection about the end samples
// (x[-k] = 2 x[0] - x[k], as filtfilt pads): slope and level continue, so a sine or a drift
// meets no step or kink at the edges. Beyond one reflection its last value is held.
struct EdgeTap {
  std::int64_t index;  // sample to take
  double sign;         // +1 inside; -1 for a reflected sample (plus 2 x the end sample)
  std::int64_t end;    // the end sample of the reflection, -1 inside
};

EdgeTap edge_tap(std::int64_t k, std::int64_t n) {
  if (k >= 0 && k < n) return {k, 1.0, -1};
  if (k < 0) return {std::min<std::int64_t>(-k, n - 1), -1.0, 0};
  return {std::max<std::int64_t>(2 * (n - 1) - k, 0), -1.0, n - 1};
}

}  // namespace

Recording select_channels(const Recording& rec, const std::vector<std::string>& labels) {
  std::vector<int> indices;
  std::vector<std::string> missing;
  for (const std::string& label : labels) {
    const int i = find_label(rec, label);
    if (i < 0) missing.push_back(label);
    indices.push_back(i);
  }
  if (!missing.empty()) {
    std::string msg = where_of(rec) + ": missing channel" + (missing.size() > 1 ? "s " : " ");
    for (std::size_t i = 0; i < missing.size(); ++i) msg += (i ? ", " : "") + missing[i];
    msg += " (have: ";
    for (int i = 0; i < rec.n_channels(); ++i) msg += (i ? ", " : "") + rec.channels[i].label;
    msg += ")";
    throw EegError(msg);
  }
  return pick(rec, indices, labels);
}

Recording resample(const Recording& rec, double target_rate) {
  rec.validate();
  if (!(target_rate > 0) || !std::isfinite(target_rate))
    throw EegError(where_of(rec) + ": cannot resample to " + std::to_string(target_rate) + " Hz");
  const double fin = rec.sample_rate, fout = target_rate;
  if (std::fabs(fin - fout) <= 1e-9 * fin) {
    Recording same = rec;
    same.sample_rate = fout;
    return same;
  }

  // Kaiser design: cutoff at 0.9 x the lower Nyquist, transition 0.4 .. 0.5 of the lower
  // rate, 80 dB stop band: beta = 0.1102 (A - 8.7) and a length of (A - 8) / (2.285 * 2 pi
  // * df) = 50 / f_low seconds, i.e. +-26 samples of the lower rate (with a little margin).
  const double f_low = std::min(fin, fout);
  Kernel kernel;
  kernel.fin = fin;
  kernel.cutoff = 0.45 * f_low;
  kernel.half_width = 26.0 / f_low;
  kernel.beta = 0.1102 * (80.0 - 8.7);
  kernel.i0_beta = bessel_i0(kernel.beta);
  kernel.reach = static_cast<int>(std::ceil(kernel.half_width * fin)) + 1;

  const std::int64_t n_in = rec.n_samples();
  std::int64_t L = 0, M = 0;
  const bool rational = rational_ratio(fin, fout, L, M);
  const std::int64_t n_out =
      n_in == 0 ? 0
      : rational ? (n_in * L + M - 1) / M
                 : static_cast<std::int64_t>(std::ceil(n_in * fout / fin - 1e-9));

  Recording out = rec;
  out.sample_rate = fout;
  out.samples.resize(n_out, rec.n_channels());  // (n_out, channels)

  // Rational ratios: one weight table per phase (L of them), built when first needed.
  std::vector<std::vector<double>> tables(rational ? static_cast<std::size_t>(L) : 0);
  std::vector<double> direct;
  Eigen::RowVectorXd acc(rec.n_channels());
  for (std::int64_t n = 0; n < n_out; ++n) {
    std::int64_t q;
    const std::vector<double>* w;
    if (rational) {
      // Input position n * M / L, exactly.
      q = (n * M) / L;
      const std::int64_t phase = (n * M) % L;
      std::vector<double>& table = tables[static_cast<std::size_t>(phase)];
      if (table.empty()) kernel.weights(static_cast<double>(phase) / L, table);
      w = &table;
    } else {
      const double x = n * fin / fout;
      q = static_cast<std::int64_t>(std::floor(x));
      kernel.weights(x - q, direct);
      w = &direct;
    }
    acc.setZero();
    for (int j = -kernel.reach; j <= kernel.reach + 1; ++j) {
      const double weight = (*w)[j + kernel.reach];
      if (weight == 0) continue;
      const EdgeTap tap = edge_tap(q + j, n_in);
      acc.noalias() += (weight * tap.sign) * rec.samples.row(tap.index).cast<double>();
      if (tap.end >= 0) acc.noalias() += (2 * weight) * rec.samples.row(tap.end).cast<double>();
    }
    out.samples.row(n) = acc.cast<float>();
  }

  const double scale = fout / fin;
  for (Event& e : out.events) {
    e.sample = std::clamp<std::int64_t>(std::llround(e.sample * scale), 0, n_out);
    e.duration = std::llround(e.duration * scale);
  }
  return out;
}

Recording to_bci2a_montage(const Recording& rec, bool keep_eog) {
  std::vector<std::string> labels(bci2a::kEegChannels.begin(), bci2a::kEegChannels.end());
  std::vector<int> indices;
  if (!is_bci2a_numbered_layout(rec, indices)) {
    indices.clear();
    for (const std::string& label : labels) indices.push_back(find_label(rec, label));
    if (std::find(indices.begin(), indices.end(), -1) != indices.end())
      (void)select_channels(rec, labels);  // throws, listing every missing channel
  }
  if (keep_eog)
    for (int i = 0; i < rec.n_channels(); ++i)
      if (rec.channels[i].kind == ChannelKind::Eog) {
        indices.push_back(i);
        labels.push_back(rec.channels[i].label);
      }
  Recording out = pick(rec, indices, labels);
  for (int c = 0; c < bci2a::kNumEegChannels; ++c) out.channels[c].kind = ChannelKind::Eeg;
  if (std::fabs(out.sample_rate - bci2a::kSampleRate) > 1e-9) out = resample(out, bci2a::kSampleRate);
  return out;
}

}  // namespace bla::eeg
