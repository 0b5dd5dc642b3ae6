// Montage mapping: channels picked by tolerant label matching (BCI2000/PhysioNet "C3..",
// "Fc3.", bipolar "-REF" labels, the numbered labels of the BCI IV 2a GDF files) and
// band-limited resampling that keeps amplitude and timing (sinusoids at known phase),
// removes what would alias, and moves the events with the samples.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/montage.h"

namespace {

using namespace bla::eeg;
namespace code = bla::eeg::bci2a::code;

// The 64 electrodes of the PhysioNet EEG Motor Movement/Imagery set (BCI2000 export), as its
// EDF files spell them: padded with dots to four characters, mixed case.
const std::vector<std::string> kPhysioNet64 = {
    "Fc5.", "Fc3.", "Fc1.", "Fcz.", "Fc2.", "Fc4.", "Fc6.", "C5..", "C3..", "C1..", "Cz..",
    "C2..", "C4..", "C6..", "Cp5.", "Cp3.", "Cp1.", "Cpz.", "Cp2.", "Cp4.", "Cp6.", "Fp1.",
    "Fpz.", "Fp2.", "Af7.", "Af3.", "Afz.", "Af4.", "Af8.", "F7..", "F5..", "F3..", "F1..",
    "Fz..", "F2..", "F4..", "F6..", "F8..", "Ft7.", "Ft8.", "T7..", "T8..", "T9..", "T10.",
    "Tp7.", "Tp8.", "P7..", "P5..", "P3..", "P1..", "Pz..", "P2..", "P4..", "P6..", "P8..",
    "Po7.", "Po3.", "Poz.", "Po4.", "Po8.", "O1..", "Oz..", "O2..", "Iz.."};

constexpr double kPi = 3.14159265358979323846;

// Channel c carries a 10 Hz sine of amplitude 10 + c uV and phase 0.1 c rad, so amplitude
// names the channel and phase shows any timing error.
double amplitude_of(int c) { return 10.0 + c; }
double phase_of(int c) { return 0.1 * c; }

Recording sine_recording(const std::vector<std::string>& labels, double rate, double seconds,
                         double freq = 10.0) {
  Recording rec;
  rec.source = "S001R04.edf";
  rec.sample_rate = rate;
  for (const std::string& l : labels) rec.channels.push_back({l, kind_from_label(l)});
  const auto n = static_cast<Eigen::Index>(std::llround(rate * seconds));
  rec.samples.resize(n, static_cast<Eigen::Index>(labels.size()));  // (n, channels)
  for (Eigen::Index i = 0; i < n; ++i)
    for (int c = 0; c < static_cast<int>(labels.size()); ++c)
      rec.samples(i, c) = static_cast<float>(amplitude_of(c) * std::sin(2 * kPi * freq * i / rate + phase_of(c)));
  return rec;
}

struct Fit {
  double amplitude = 0, phase = 0, residual_rms = 0;
};

// Least-squares fit of a sine at `freq` to samples [first, last) of a column (whole periods).
Fit fit_sine(const Recording& rec, int col, double freq, Eigen::Index first, Eigen::Index last) {
  double ss = 0, sc = 0, cc = 0, ys = 0, yc = 0;
  for (Eigen::Index i = first; i < last; ++i) {
    const double w = 2 * kPi * freq * i / rec.sample_rate;
    const double s = std::sin(w), c = std::cos(w), y = rec.samples(i, col);
    ss += s * s, sc += s * c, cc += c * c, ys += y * s, yc += y * c;
  }
  const double det = ss * cc - sc * sc;
  const double a = (ys * cc - yc * sc) / det;  // y ~ a sin + b cos = A sin(w + phi)
  const double b = (yc * ss - ys * sc) / det;
  Fit f;
  f.amplitude = std::hypot(a, b);
  f.phase = std::atan2(b, a);
  double r2 = 0;
  for (Eigen::Index i = first; i < last; ++i) {
    const double w = 2 * kPi * freq * i / rec.sample_rate;
    const double e = rec.samples(i, col) - (a * std::sin(w) + b * std::cos(w));
    r2 += e * e;
  }
  f.residual_rms = std::sqrt(r2 / static_cast<double>(last - first));
  return f;
}

double wrap(double angle) { return std::remainder(angle, 2 * kPi); }

int index_in(const std::vector<std::string>& labels, const std::string& want) {
  for (std::size_t i = 0; i < labels.size(); ++i)
    if (normalize_label(labels[i]) == normalize_label(want)) return static_cast<int>(i);
  return -1;
}

// ------------------------------------------------------------------ the montage

TEST(Montage, PhysioNet64At160HzMapsOntoThe2aMontage) {
  Recording rec = sine_recording(kPhysioNet64, 160.0, 20.0);
  rec.events = {{code::kNewRun, 0, 0, ""},
                {code::kTrialStart, 800, 0, ""},        // 5.0 s
                {code::kCueLeftHand, 1120, 200, ""},    // 7.0 s, 1.25 s
                {code::kTrialStart, 2081, 0, ""}};      // 13.00625 s
  const Recording out = to_bci2a_montage(rec);
  EXPECT_DOUBLE_EQ(out.sample_rate, 250.0);
  EXPECT_EQ(out.n_samples(), 5000);
  ASSERT_EQ(out.n_channels(), 22);  // no EOG in the source
  for (int c = 0; c < 22; ++c) {
    EXPECT_EQ(out.channels[c].label, bci2a::kEegChannels[c]);
    EXPECT_EQ(out.channels[c].kind, ChannelKind::Eeg);
    const int src = index_in(kPhysioNet64, bci2a::kEegChannels[c]);
    ASSERT_GE(src, 0) << bci2a::kEegChannels[c];
    // Away from the edges (the first and last second): amplitude within 1 %, phase within a
    // small fraction of one output sample (1 sample at 250 Hz = 0.25 rad of a 10 Hz sine).
    const Fit f = fit_sine(out, c, 10.0, 250, 4750);
    EXPECT_NEAR(f.amplitude / amplitude_of(src), 1.0, 0.01) << out.channels[c].label;
    EXPECT_LT(std::fabs(wrap(f.phase - phase_of(src))), 0.1 * 2 * kPi * 10 / 250)
        << out.channels[c].label;
    EXPECT_LT(f.residual_rms, 0.01 * amplitude_of(src)) << out.channels[c].label;
    // Sample by sample as well, up to the very ends (odd reflection continues the sine).
    for (Eigen::Index i = 0; i < 5000; i += 7)
      EXPECT_NEAR(out.samples(i, c),
                  amplitude_of(src) * std::sin(2 * kPi * 10 * i / 250.0 + phase_of(src)),
                  (i < 50 || i >= 4950 ? 0.02 : 0.002) * amplitude_of(src))
          << out.channels[c].label << " sample " << i;
  }
  ASSERT_EQ(out.events.size(), 4u);
  EXPECT_EQ(out.events[1].sample, 1250);
  EXPECT_EQ(out.events[2].sample, 1750);
  EXPECT_EQ(out.events[2].duration, 313);  // 1.25 s at 250 Hz (312.5 rounded)
  EXPECT_EQ(out.events[3].sample, 3252);   // 2081 * 250 / 160 = 3251.56
  EXPECT_EQ(out.events[2].code, code::kCueLeftHand);
}

// The same recording through an EDF+ file, as a PhysioNet/BCI2000 export would come: write
// EDF+ (16-bit, annotations for the events), read it back with read_recording, map it.
TEST(Montage, PhysioNetStyleEdfRoundTripMapsOntoThe2aMontage) {
  Recording rec = sine_recording(kPhysioNet64, 160.0, 20.0);
  for (Channel& ch : rec.channels) ch.physical_min = -200, ch.physical_max = 200;  // 6 nV steps
  rec.events = {{code::kTrialStart, 800, 0, ""}, {code::kCueRightHand, 1120, 200, ""}};
  const std::filesystem::path path =
      std::filesystem::temp_directory_path() / ("bla_test_montage_" + std::to_string(::getpid()) + ".edf");
  write_edf(rec, path.string());
  const Recording edf = read_recording(path.string());
  std::filesystem::remove(path);
  ASSERT_EQ(edf.n_channels(), 64);
  EXPECT_DOUBLE_EQ(edf.sample_rate, 160.0);

  const Recording out = to_bci2a_montage(edf);
  EXPECT_DOUBLE_EQ(out.sample_rate, 250.0);
  ASSERT_EQ(out.n_channels(), 22);
  for (int c = 0; c < 22; ++c) {
    EXPECT_EQ(out.channels[c].label, bci2a::kEegChannels[c]);
    const int src = index_in(kPhysioNet64, bci2a::kEegChannels[c]);
    const Fit f = fit_sine(out, c, 10.0, 250, out.n_samples() - 250);
    EXPECT_NEAR(f.amplitude / amplitude_of(src), 1.0, 0.01) << out.channels[c].label;
    EXPECT_LT(std::fabs(wrap(f.phase - phase_of(src))), 0.1 * 2 * kPi * 10 / 250)
        << out.channels[c].label;
  }
  auto find = [&](std::uint16_t c) {
    return std::find_if(out.events.begin(), out.events.end(), [&](const Event& e) { return e.code == c; });
  };
  ASSERT_NE(find(code::kTrialStart), out.events.end());
  EXPECT_EQ(find(code::kTrialStart)->sample, 1250);
  ASSERT_NE(find(code::kCueRightHand), out.events.end());
  EXPECT_EQ(find(code::kCueRightHand)->sample, 1750);
  EXPECT_EQ(find(code::kCueRightHand)->duration, 313);
}

TEST(Montage, EogIsKeptOnRequestAndKindsAreSet) {
  std::vector<std::string> labels = kPhysioNet64;
  labels.push_back("EOG-left");
  labels.push_back("EOG-right");
  const Recording rec = sine_recording(labels, 250.0, 4.0);
  const Recording with = to_bci2a_montage(rec, true);
  ASSERT_EQ(with.n_channels(), 24);
  EXPECT_EQ(with.channels[22].label, "EOG-left");
  EXPECT_EQ(with.channels[23].kind, ChannelKind::Eog);
  EXPECT_EQ(with.samples.col(23), rec.samples.col(65));  // same rate: copied unchanged
  const Recording without = to_bci2a_montage(rec, false);
  EXPECT_EQ(without.n_channels(), 22);
  EXPECT_EQ(without.samples.col(0), rec.samples.col(index_in(kPhysioNet64, "Fz")));
}

TEST(Montage, NumberedLabelsOfThe2aGdfFilesMapByPosition) {
  // As in the distributed A0xT.gdf files, and with POz written "EEG-Pz" (the reference's
  // note on position 22).
  std::vector<std::string> gdf = {"EEG-Fz", "EEG-0",  "EEG-1",  "EEG-2",  "EEG-3",  "EEG-4",
                                  "EEG-5",  "EEG-C3", "EEG-6",  "EEG-Cz", "EEG-7",  "EEG-C4",
                                  "EEG-8",  "EEG-9",  "EEG-10", "EEG-11", "EEG-12", "EEG-13",
                                  "EEG-14", "EEG-Pz", "EEG-15", "EEG-16", "EOG-left",
                                  "EOG-central", "EOG-right"};
  for (const char* last : {"EEG-16", "EEG-Pz"}) {
    gdf[21] = last;
    const Recording rec = sine_recording(gdf, 250.0, 2.0);
    const Recording out = to_bci2a_montage(rec);
    ASSERT_EQ(out.n_channels(), 25);
    for (int c = 0; c < 25; ++c) EXPECT_EQ(out.samples.col(c), rec.samples.col(c)) << c;
    EXPECT_EQ(out.channels[21].label, "POz");
    EXPECT_EQ(out.channels[19].label, "Pz");
    EXPECT_EQ(out.channels[24].label, "EOG-right");
  }
}

TEST(Montage, MissingChannelsAreAllListedWithTheFile) {
  std::vector<std::string> labels;
  for (const std::string& l : kPhysioNet64)
    if (l != "Cpz." && l != "Poz." && l != "Fz..") labels.push_back(l);
  const Recording rec = sine_recording(labels, 160.0, 1.0);
  try {
    to_bci2a_montage(rec);
    FAIL() << "no error";
  } catch (const EegError& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("S001R04.edf: missing channels Fz, CPz, POz"), std::string::npos) << msg;
    EXPECT_NE(msg.find("have: Fc5., Fc3."), std::string::npos) << msg;
  }
  try {
    select_channels(rec, {"C3", "Oz", "X9"});
    FAIL() << "no error";
  } catch (const EegError& e) {
    EXPECT_NE(std::string(e.what()).find("missing channel X9"), std::string::npos) << e.what();
  }
}

TEST(Montage, LabelMatchingIgnoresCasePunctuationAndReferences) {
  Recording rec = sine_recording({"C3..", "EEG Cz-REF", "fc3", "T3", "EEG-C4", "c4-A1"}, 250.0, 1.0);
  const Recording out = select_channels(rec, {"C3", "cz", "FC3", "T7", "EEG C4", "EEG-C3"});
  ASSERT_EQ(out.n_channels(), 6);
  const int expect_source[] = {0, 1, 2, 3, 4, 0};
  for (int c = 0; c < 6; ++c) EXPECT_EQ(out.samples.col(c), rec.samples.col(expect_source[c])) << c;
  EXPECT_EQ(out.channels[1].label, "cz");  // the requested names
  EXPECT_EQ(out.events.size(), rec.events.size());
}

// ------------------------------------------------------------------ resampling

TEST(Resample, DownsamplingRemovesWhatWouldAlias) {
  // 500 -> 250 Hz: 150 and 200 Hz lie above the new Nyquist (125 Hz) and would fold onto
  // 100 and 50 Hz; 10 and 90 Hz are in the pass band (below 0.9 x 125 Hz minus the
  // transition) and must stay.
  Recording rec;
  rec.source = "biosemi.bdf";
  rec.sample_rate = 500;
  rec.channels = {{"Cz"}};
  rec.samples.resize(5000, 1);  // (10 s, 1)
  for (Eigen::Index i = 0; i < 5000; ++i) {
    const double t = i / 500.0;
    rec.samples(i, 0) = static_cast<float>(10 * std::sin(2 * kPi * 10 * t) + 5 * std::sin(2 * kPi * 90 * t + 1) +
                                           10 * std::sin(2 * kPi * 150 * t) + 10 * std::sin(2 * kPi * 200 * t + 0.5));
  }
  rec.events = {{code::kTrialStart, 1000, 0, ""}};
  const Recording out = resample(rec, 250);
  ASSERT_EQ(out.n_samples(), 2500);
  EXPECT_EQ(out.events[0].sample, 500);
  const Fit f10 = fit_sine(out, 0, 10, 250, 2250);
  const Fit f90 = fit_sine(out, 0, 90, 250, 2250);
  EXPECT_NEAR(f10.amplitude, 10, 0.1);
  EXPECT_NEAR(f90.amplitude, 5, 0.05);
  EXPECT_LT(std::fabs(wrap(f90.phase - 1)), 0.02);
  // Aliases of 150 and 200 Hz would appear at 100 and 50 Hz.
  EXPECT_LT(fit_sine(out, 0, 100, 250, 2250).amplitude, 0.01);
  EXPECT_LT(fit_sine(out, 0, 50, 250, 2250).amplitude, 0.01);
  // Nothing else is left: subtract the two kept sines.
  double r2 = 0;
  for (Eigen::Index i = 250; i < 2250; ++i) {
    const double t = i / 250.0;
    const double e = out.samples(i, 0) - 10 * std::sin(2 * kPi * 10 * t) - 5 * std::sin(2 * kPi * 90 * t + 1);
    r2 += e * e;
  }
  EXPECT_LT(std::sqrt(r2 / 2000), 0.05);
}

TEST(Resample, NonIntegerRatiosKeepAmplitudeAndTiming) {
  // 512 -> 250 (125/256), 160 -> 250 (25/16), 173.61 -> 250 (no small ratio: direct kernel),
  // and 250 -> 1000 (upsampling by 4).
  for (double rate : {512.0, 160.0, 173.61, 250.0}) {
    const double target = rate == 250.0 ? 1000.0 : 250.0;
    Recording rec = sine_recording({"C3", "C4"}, rate, 12.0, 7.0);
    rec.events = {{code::kTrialStart, static_cast<std::int64_t>(std::llround(3 * rate)), 0, ""}};
    const Recording out = resample(rec, target);
    EXPECT_NEAR(static_cast<double>(out.n_samples()), 12 * target, 1.0) << rate;
    EXPECT_EQ(out.events[0].sample, std::llround(3 * target)) << rate;
    for (int c = 0; c < 2; ++c) {
      const auto n = out.n_samples();
      const Fit f = fit_sine(out, c, 7.0, static_cast<Eigen::Index>(target), n - static_cast<Eigen::Index>(target));
      EXPECT_NEAR(f.amplitude / amplitude_of(c), 1.0, 0.01) << rate;
      EXPECT_LT(std::fabs(wrap(f.phase - phase_of(c))), 0.1 * 2 * kPi * 7 / target) << rate;
      EXPECT_LT(f.residual_rms, 0.005 * amplitude_of(c)) << rate;
    }
  }
}

TEST(Resample, DcPassesExactlyAndEqualRatesAreTheIdentity) {
  Recording rec;
  rec.source = "dc";
  rec.sample_rate = 160;
  rec.channels = {{"Cz"}, {"Pz"}};
  rec.samples = SampleMatrix::Constant(333, 2, 42.5f);
  rec.events = {{code::kNewRun, 333, 0, ""}};  // an event at the very end stays inside
  const Recording out = resample(rec, 250);
  ASSERT_GT(out.n_samples(), 0);
  EXPECT_LT((out.samples.array() - 42.5f).abs().maxCoeff(), 1e-4f);
  EXPECT_LE(out.events[0].sample, out.n_samples());
  const Recording same = resample(out, 250);
  EXPECT_EQ(same.samples, out.samples);
  EXPECT_THROW(resample(rec, 0), EegError);
  EXPECT_THROW(resample(rec, -5), EegError);
}

}  // namespace
