// `bla encode`: runs an EEG-Inception model folder over the trials of a recording and prints
// each trial's predicted class and class probabilities (JSON adds the brain tokens).
#include <chrono>
#include <cstdio>
#include <iomanip>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/montage.h"
#include "bla_drone/eeg/trials.h"
#include "bla_drone/encoder/eeg_inception.h"
#include "support/cli.h"

using nlohmann::json;
namespace bci2a = bla::eeg::bci2a;

BLA_COMMAND(run_encode, "encode", "EEG-Inception: class probabilities (and brain tokens) of a recording's trials") {
  bla::tools::ArgParser args("encode",
                             "Encodes the trial windows (2.5-6.0 s after each trial start, the 22 EEG channels of\n"
                             "BCI IV 2a picked by label, resampled to 250 Hz when needed) with an EEG-Inception\n"
                             "model folder (config.json + model.safetensors). Prints per trial the predicted\n"
                             "class and the 4 probabilities, and the true class when known (cue codes, or\n"
                             "--labels for evaluation sessions). --json adds the 5 x 128 tokens.");
  args.option("model", "DIR", "EEG-Inception model folder", "", true)
      .option("data", "FILE", "recording (.gdf, .edf, .bdf or BNCI .mat)", "", true)
      .option("labels", "FILE", "true-label file of the session (A0xE.mat, variable classlabel)")
      .option("trial", "N", "encode only trial N (0-based, session order, rejected trials counted)")
      .option("threads", "N", "encoder threads", "1")
      .option("alignment", "session|trained", "encoders with input alignment: re-centre on this recording's\n"
              "trials (unlabelled, rejected ones left out) or keep the training session's", "session")
      .option("json", "FILE", "write per-trial results and tokens as JSON");
  if (!args.parse(argc, argv)) return 0;
  const long threads = args.get_int("threads");
  if (threads < 1 || threads > 256) throw bla::tools::UsageError("--threads must be in 1..256");
  long only = -1;
  if (args.has("trial")) {
    only = args.get_int("trial");
    if (only < 0) throw bla::tools::UsageError("--trial must be >= 0");
  }
  const std::string data_path = args.get("data"), model_dir = args.get("model");

  auto encoder = bla::encoder::EegInceptionEncoder::load(model_dir, static_cast<int>(threads));
  const std::string alignment = args.get("alignment");
  if (alignment != "session" && alignment != "trained") throw bla::tools::UsageError("--alignment must be session or trained");
  const auto& cfg = encoder.config();
  if (cfg.in_channels != bci2a::kNumEegChannels)
    throw std::runtime_error(model_dir + ": model takes " + std::to_string(cfg.in_channels) +
                             " channels, the BCI IV 2a montage has " + std::to_string(bci2a::kNumEegChannels));

  // The 22 EEG channels in the BCI IV 2a order, at 250 Hz (EOG dropped).
  const bla::eeg::Recording rec = bla::eeg::to_bci2a_montage(bla::eeg::read_recording(data_path), false);
  bla::eeg::TrialOptions topt;
  topt.include_rejected = true;
  if (args.has("labels")) topt.true_labels = bla::eeg::read_true_labels(args.get("labels"));
  const auto all = bla::eeg::extract_trials(rec, topt);
  if (all.empty()) throw std::runtime_error(data_path + ": no trials (no 768 events)");
  std::vector<bla::eeg::Trial> trials;
  if (only >= 0) {
    if (only >= static_cast<long>(all.size()))
      throw std::runtime_error(data_path + ": trial " + std::to_string(only) + " out of range (" +
                               std::to_string(all.size()) + " trials)");
    trials.push_back(all[static_cast<std::size_t>(only)]);
  } else {
    trials = all;
  }

  const double length_s = cfg.window_samples() / bci2a::kSampleRate;
  const std::int64_t per_window = static_cast<std::int64_t>(cfg.window_samples()) * cfg.in_channels;
  std::vector<float> windows(trials.size() * static_cast<std::size_t>(per_window));
  for (std::size_t i = 0; i < trials.size(); ++i) {
    const bla::eeg::SampleMatrix w = bla::eeg::trial_window(rec, trials[i], bci2a::kWindowStart, length_s);
    if (w.rows() != cfg.window_samples() || w.cols() != cfg.in_channels)
      throw std::runtime_error(data_path + ": trial window is " + std::to_string(w.rows()) + " x " +
                               std::to_string(w.cols()) + ", the model takes " + std::to_string(cfg.window_samples()) +
                               " x " + std::to_string(cfg.in_channels));
    std::copy(w.data(), w.data() + per_window, windows.data() + i * per_window);
  }
  const std::size_t n = trials.size();
  std::string aligned_on;
  if (cfg.has_input_alignment() && alignment == "session") {
    std::vector<bla::eeg::SampleMatrix> session;
    for (const auto& t : all)
      if (!t.rejected) session.push_back(bla::eeg::trial_window(rec, t, bci2a::kWindowStart, length_s));
    encoder.set_session_reference(bla::encoder::session_reference(cfg, session));
    aligned_on = std::to_string(session.size()) + " unlabelled trials of this recording";
  } else if (cfg.has_input_alignment()) {
    aligned_on = "the training session";
  }
  std::vector<float> tokens(n * static_cast<std::size_t>(cfg.patches) * cfg.token_dim), probs(n * cfg.num_classes);
  const auto t0 = std::chrono::steady_clock::now();
  encoder.encode_batch(windows.data(), static_cast<std::int64_t>(n), tokens.data(), probs.data());
  const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();

  auto name_of = [&](int k) { return k >= 0 && k < bci2a::kNumClasses ? bci2a::class_name(k) : "class" + std::to_string(k); };
  std::cout << "bla encode: " << model_dir << " (" << cfg.preset << ", F = " << cfg.filters << ") on " << data_path
            << ": " << n << " trial(s), " << std::fixed << std::setprecision(2) << ms / static_cast<double>(n)
            << " ms per window\n";
  if (!aligned_on.empty()) std::cout << "input alignment: re-centred on " << aligned_on << "\n";
  json jt = json::array();
  int labelled = 0, correct = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const float* p = probs.data() + i * cfg.num_classes;
    int best = 0;
    for (int k = 1; k < cfg.num_classes; ++k)
      if (p[k] > p[best]) best = k;
    const auto& t = trials[i];
    std::ostringstream line;
    line << "trial " << std::setw(3) << t.index_in_session << "  predicted " << std::left << std::setw(10)
         << name_of(best) << std::right << "  p =";
    line << std::fixed << std::setprecision(3);
    for (int k = 0; k < cfg.num_classes; ++k) line << " " << p[k];
    if (t.label >= 0) {
      line << "  true " << name_of(t.label) << (t.label == best ? "" : "  (wrong)");
      if (!t.rejected) {
        ++labelled;
        correct += t.label == best;
      }
    }
    if (t.rejected) line << "  [rejected]";
    std::cout << line.str() << "\n";
    json tok = json::array();
    for (int q = 0; q < cfg.patches; ++q) {
      const float* row = tokens.data() + (i * cfg.patches + q) * cfg.token_dim;
      tok.push_back(std::vector<float>(row, row + cfg.token_dim));
    }
    jt.push_back({{"trial", t.index_in_session}, {"start_sample", t.start_sample}, {"run", t.run},
                  {"rejected", t.rejected}, {"true_class", t.label},
                  {"true_label", t.label >= 0 ? json(name_of(t.label)) : json()}, {"predicted_class", best},
                  {"predicted_label", name_of(best)}, {"probabilities", std::vector<float>(p, p + cfg.num_classes)},
                  {"tokens", tok}});
  }
  if (labelled > 0)
    std::cout << "accuracy " << std::fixed << std::setprecision(3) << static_cast<double>(correct) / labelled << " ("
              << correct << " / " << labelled << " labelled, not rejected)\n";
  if (args.has("json")) {
    json j;
    j["model"] = model_dir;
    j["preset"] = cfg.preset;
    j["filters"] = cfg.filters;
    j["data"] = data_path;
    j["labels"] = args.has("labels") ? json(args.get("labels")) : json();
    j["window"] = {{"start_s", bci2a::kWindowStart}, {"length_s", length_s}};
    j["classes"] = std::vector<std::string>(bci2a::kClassNames.begin(), bci2a::kClassNames.end());
    j["ms_per_window"] = ms / static_cast<double>(n);
    j["labelled"] = labelled;
    j["accuracy"] = labelled > 0 ? json(static_cast<double>(correct) / labelled) : json();
    j["trials"] = jt;
    bla::tools::write_json_file(j, args.get("json"));
  }
  return 0;
}
