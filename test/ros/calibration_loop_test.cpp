// The calibration loop end to end, as a user runs it: scripts/calibration_loop plays the first
// 24 trials of synthetic A05T through eegdev's datafile device in real time while cue_presenter
// shows that file's cues, eeg_recorder writes the session, an encoder is trained on the
// recording alone, attached to the bundled language part, and flown on session E. The script
// judges itself; this test judges again from the files it left:
//   - the recording round-trips: every sample of the device file within one int16 step, from
//     the first sample, none missing; every event at its sample, none extra; the same trials
//     with the same labels; the subject and session in the header;
//   - the encoder was trained on the recording (nothing else) and beats chance on the 250+
//     trials of session E it never saw (binomial p < 1e-3);
//   - the flight: decisions on the 48 E trials whose actions are the mapping's for the true
//     class more often than chance (p < 1e-2).
// A gtest, not a rostest: the script starts its own master, as a user's shell would. Built
// with LibTorch (the training step); scripts/test runs it beside the other tests.
#include <gtest/gtest.h>

#include <sys/wait.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "bla_drone/eeg/compare.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/trials.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

json read_json(const fs::path& p) {
  std::ifstream in(p);
  if (!in) return json();
  return json::parse(in, nullptr, false);
}

// P(X >= k), X ~ Binomial(n, p): how often chance does this well.
double binomial_tail(int k, int n, double p) {
  double total = 0;
  for (int i = k; i <= n; ++i)
    total += std::exp(std::lgamma(n + 1.0) - std::lgamma(i + 1.0) - std::lgamma(n - i + 1.0) + i * std::log(p) +
                      (n - i) * std::log1p(-p));
  return total;
}

// Runs a shell command, its output into `log`; the exit status (-1: killed).
int run(const std::string& command, const fs::path& log) {
  const int raw = std::system((command + " >" + log.string() + " 2>&1").c_str());
  return WIFEXITED(raw) ? WEXITSTATUS(raw) : -1;
}

std::string text_of(const fs::path& p) {
  std::ifstream in(p);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

}  // namespace

TEST(CalibrationLoop, RecordsTrainsOnTheRecordingAndFliesAboveChance) {
  const fs::path out = fs::temp_directory_path() / ("bla_calibration_loop_" + std::to_string(::getpid()));
  fs::remove_all(out);
  fs::create_directories(out);
  const fs::path log = out / "script.log";
  const std::string script = std::string(BLA_SOURCE_DIR) + "/scripts/calibration_loop";
  const int status = run(script + " --no-build --subject 5 --trials 24 --fly-trials 48 --speed 5 --out " + out.string(), log);
  const std::string output = text_of(log);
  std::printf("%s", output.c_str());
  EXPECT_EQ(status, 0) << output;

  // ---- the round trip, from the two files
  const fs::path device_file = out / "device" / "A05T_24.gdf";
  const fs::path recording_file = out / "recording" / "A05T.gdf";
  ASSERT_TRUE(fs::exists(recording_file)) << output;
  const bla::eeg::Recording device = bla::eeg::read_recording(device_file.string());
  const bla::eeg::Recording recording = bla::eeg::read_recording(recording_file.string());
  EXPECT_EQ(recording.patient_id, "A05");
  EXPECT_EQ(recording.recording_id, "T");
  EXPECT_EQ(recording.n_channels(), device.n_channels());
  const bla::eeg::RecordingComparison c = bla::eeg::compare_recordings(recording, device, 0, 0);
  std::printf("round trip: %lld samples x %d channels, worst %.4f uV (%.2f int16 steps), %lld missing; events %d of %d, "
              "%d missing, %d extra\n",
              static_cast<long long>(c.samples_compared), c.channels_compared, c.worst_difference, c.worst_in_steps,
              static_cast<long long>(c.samples_missing), c.events_matched, c.events_source, c.events_missing,
              c.events_extra);
  EXPECT_EQ(c.channels_compared, device.n_channels());
  EXPECT_EQ(c.samples_missing, 0);
  EXPECT_EQ(c.samples_compared, device.n_samples());
  EXPECT_LE(c.worst_in_steps, 1.0);
  EXPECT_GT(c.events_source, 48);  // 24 trial starts, 24 cues, the run marker
  EXPECT_EQ(c.events_matched, c.events_source);
  EXPECT_EQ(c.events_extra, 0);
  const auto recorded_trials = bla::eeg::extract_trials(recording);
  const auto device_trials = bla::eeg::extract_trials(device);
  ASSERT_EQ(recorded_trials.size(), 24u);
  ASSERT_EQ(device_trials.size(), 24u);
  for (std::size_t i = 0; i < recorded_trials.size(); ++i) {
    EXPECT_EQ(recorded_trials[i].label, device_trials[i].label) << i;
    EXPECT_EQ(recorded_trials[i].start_sample, device_trials[i].start_sample) << i;
  }

  // ---- the encoder: the recording its only training data, session E its test
  const json metrics = read_json(out / "stage1" / "inception" / "A05" / "metrics.json");
  ASSERT_TRUE(metrics.is_object()) << output;
  EXPECT_EQ(metrics["train_session"], recording_file.string()) << metrics.dump();
  EXPECT_EQ(metrics["test_session"], (out / "data" / "A05E.gdf").string()) << metrics.dump();
  const int train_trials = metrics["train_trials"].get<int>();
  const int test_trials = metrics["test_trials"].get<int>();
  const double accuracy = metrics["test_accuracy"].get<double>();
  EXPECT_LE(train_trials, 24);
  EXPECT_GE(test_trials, 250);
  const double p_test = binomial_tail(static_cast<int>(std::lround(accuracy * test_trials)), test_trials, 0.25);
  std::printf("encoder: %d training trials, test accuracy %.3f on %d E trials (p under chance %.2g)\n", train_trials,
              accuracy, test_trials, p_test);
  EXPECT_LT(p_test, 1e-3);

  // ---- the attached model and its flight
  const json manifest = read_json(out / "model" / "bla.json");
  EXPECT_EQ(manifest["brain_input"], "decoded_class");
  EXPECT_EQ(manifest["encoder"], "encoder");
  const json monitor = read_json(out / "monitor.json");
  ASSERT_TRUE(monitor.is_object()) << output;
  EXPECT_EQ(monitor["trials"].get<int>(), 48);
  const int scored = monitor["score"]["scored_windows"].get<int>();
  const double exact = monitor["score"]["exact"].get<double>();
  const double p_flight = binomial_tail(static_cast<int>(std::lround(exact * scored)), scored, 0.25);
  std::printf("flight: exact %.3f of %d cue windows (p under chance %.2g), fidelity %.3f\n", exact, scored, p_flight,
              monitor["score"]["fidelity"].get<double>());
  EXPECT_GE(scored, 40);
  EXPECT_LT(p_flight, 1e-2);
  EXPECT_GT(monitor["score"]["fidelity"].get<double>(), 0.9);  // the LM follows the new encoder

  if (!HasFailure()) fs::remove_all(out);
}
