// `bla bench train`: training throughput of the LibTorch layer — windows per second of each of
// the nine encoder families (forward + backward + AdamW step on a batch of random windows,
// after warm-up steps) and the seconds per epoch of BLA fine-tuning with the tiny LM on a
// stated workload (random windows, real prompts of the tiny tokenizer).
#ifdef BLA_HAVE_TORCH

#include <torch/torch.h>

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "bench/bench.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/train/brain_cache.h"
#include "bla_drone/train/replicas.h"
#include "bla_drone/train/threads.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/train/bla_trainer.h"
#include "bla_drone/policy/policy.h"
#include "support/cli.h"

using nlohmann::json;

namespace {

using Clock = std::chrono::steady_clock;


// Windows per second of `steps` training steps after `warmup` ones, on one fixed batch, as
// train_encoder steps: `replicas` in-process replicas (EncoderReplicas) on `threads` cores.
double encoder_windows_per_second(bla::train::BrainEncoder& model, int batch, int warmup, int steps, int threads,
                                  int replicas) {
  bla::train::EncoderReplicas group(model, replicas);
  bla::train::set_training_threads(std::max(1, threads / replicas));
  torch::manual_seed(2025);
  const auto x = torch::randn({batch, 875, 22}) * 20.0;         // (B, 875, 22) microvolts
  const auto y = torch::randint(0, 4, {batch}, torch::kInt64);  // (B)
  model.train();
  torch::optim::AdamW optimizer(model.parameters(), torch::optim::AdamWOptions(1e-3));
  const auto step = [&] {
    optimizer.zero_grad();
    group.accumulate(x, y, batch, 0);
    optimizer.step();
  };
  for (int i = 0; i < warmup; ++i) step();
  const auto t0 = Clock::now();
  for (int i = 0; i < steps; ++i) step();
  const double s = std::chrono::duration<double>(Clock::now() - t0).count();
  return static_cast<double>(batch) * steps / s;
}

std::int64_t count_parameters(torch::nn::Module& m) {
  std::int64_t n = 0;
  for (const auto& p : m.parameters()) n += p.numel();
  return n;
}

}  // namespace

BLA_BENCH_TARGET(bench_train, "train", "LibTorch training: windows/s per encoder family, BLA tiny s/epoch") {
  bla::tools::ArgParser args(
      "bench train",
      "Training throughput of the LibTorch layer on random 875 x 22 windows (seed 2025):\n"
      "  encoders: windows per second of each family (forward + backward + AdamW step on a\n"
      "            batch of --batch windows, --steps timed steps after --warmup ones);\n"
      "  BLA:      seconds per epoch of train-bla's loop with the tiny LM and the compact\n"
      "            EEG-Inception on --bla-trials trials x --bla-per-trial (mapping, phrasing)\n"
      "            pairs with the tiny tokenizer's prompts (instruction_first layout).\n"
      "The 1-minute load average is recorded before and after: compare figures of idle runs.");
  args.option("archs", "LIST", "families (mlp, rnn, ..., inception) or all", "all")
      .option("preset", "LIST", "EEG-Inception widths in the encoder rows (paper: 48 filters, compact: 12)",
              "compact,paper")
      .option("inception-conv", "LIST", "EEG-Inception temporal convolutions: fft (the trainer's), direct\n"
              "(LibTorch Conv1d, the previous implementation)", "fft,direct")
      .option("batch", "N", "batch size", "16")
      .option("warmup", "N", "untimed steps first", "2")
      .option("steps", "N", "timed steps", "5")
      .option("threads", "N", "cores (LibTorch threads, shared out over the replicas)", "2")
      .option("replicas", "LIST", "in-process data-parallel replicas per row: auto (the trainer's default: one\n"
              "per thread, one for the transformers, CNN and Sub-CNN) and/or counts, e.g. 1,2", "auto")
      .option("bla-trials", "N", "BLA workload: trials", "64")
      .option("bla-per-trial", "N", "BLA workload: pairs per trial", "4")
      .option("bla-epochs", "N", "BLA epochs timed (the mean is reported)", "2")
      .flag("no-bla", "skip the BLA epoch")
      .option("json", "FILE", "write the results as JSON");
  if (!args.parse(argc, argv)) return 0;
  const int batch = static_cast<int>(args.get_int("batch"));
  const int warmup = static_cast<int>(args.get_int("warmup"));
  const int steps = static_cast<int>(args.get_int("steps"));
  const int threads = static_cast<int>(args.get_int("threads"));
  const int bla_trials = static_cast<int>(args.get_int("bla-trials"));
  const int bla_per_trial = static_cast<int>(args.get_int("bla-per-trial"));
  const int bla_epochs = static_cast<int>(args.get_int("bla-epochs"));
  if (batch < 1 || warmup < 0 || steps < 1 || threads < 1 || bla_trials < 4 || bla_per_trial < 1 || bla_epochs < 1)
    throw bla::tools::UsageError("--batch, --steps, --threads, --bla-per-trial, --bla-epochs must be >= 1, "
                                 "--warmup >= 0, --bla-trials >= 4");
  const std::vector<std::string> presets = bla::tools::split_list(args.get("preset"));
  if (presets.empty()) throw bla::tools::UsageError("--preset: name at least one of paper, compact");
  for (const auto& p : presets)
    if (p != "paper" && p != "compact") throw bla::tools::UsageError("--preset: '" + p + "' is not paper or compact");
  std::vector<bla::train::TemporalConv> temporals;
  for (const auto& c : bla::tools::split_list(args.get("inception-conv"))) {
    if (c == "fft") temporals.push_back(bla::train::TemporalConv::Fft);
    else if (c == "direct") temporals.push_back(bla::train::TemporalConv::Direct);
    else throw bla::tools::UsageError("--inception-conv: '" + c + "' is not fft or direct");
  }
  if (temporals.empty()) throw bla::tools::UsageError("--inception-conv: name fft, direct or both");
  std::vector<int> replica_counts;  // 0: auto
  for (const auto& r : bla::tools::split_list(args.get("replicas"))) {
    if (r == "auto") {
      replica_counts.push_back(0);
      continue;
    }
    char* end = nullptr;
    const long n = std::strtol(r.c_str(), &end, 10);
    if (end == r.c_str() || *end != '\0' || n < 1 || n > 64)
      throw bla::tools::UsageError("--replicas: '" + r + "' is not auto or a count in 1..64");
    replica_counts.push_back(static_cast<int>(n));
  }
  if (replica_counts.empty()) throw bla::tools::UsageError("--replicas: name auto or a count");
  std::vector<bla::train::EncoderArch> archs;
  try {
    if (args.get("archs") == "all")
      archs = bla::train::all_encoder_archs();
    else
      for (const auto& a : bla::tools::split_list(args.get("archs"))) archs.push_back(bla::train::encoder_arch_from_string(a));
  } catch (const std::invalid_argument& e) {
    throw bla::tools::UsageError(std::string("--archs: ") + e.what());
  }
  bla::train::set_training_threads(threads);

  json report = {{"load_average_start", bla::tools::load_average()}, {"threads", threads}, {"batch", batch},
                 {"warmup_steps", warmup}, {"timed_steps", steps}, {"inception_presets", presets},
                 {"encoders", json::array()}};
  std::cout << "bla bench train: " << threads << " thread(s), batch " << batch << ", load average "
            << bla::tools::load_average() << "\n\n  " << std::left << std::setw(30) << "family" << std::right << std::setw(12)
            << "parameters" << std::setw(10) << "replicas" << std::setw(14) << "windows/s\n";
  for (auto arch : archs) {
    // EEG-Inception: one row per width and temporal-convolution implementation, so the FFT
    // path is measured beside the direct Conv1d it replaces, in the same run.
    struct Variant {
      std::string preset;
      bla::train::TemporalConv temporal;
    };
    std::vector<Variant> variants{{presets.front(), bla::train::TemporalConv::Fft}};
    if (arch == bla::train::EncoderArch::Inception) {
      variants.clear();
      for (const auto& p : presets)
        for (auto t : temporals) variants.push_back({p, t});
    }
    for (const auto& v : variants) {
      torch::manual_seed(2025);
      bla::train::EncoderOptions eo;
      eo.inception_preset = v.preset;
      eo.inception_temporal = v.temporal;
      for (int wanted : replica_counts) {
        torch::manual_seed(2025);
        auto model = bla::train::make_encoder(arch, eo);
        const int replicas = wanted > 0 ? wanted : bla::train::default_replicas(*model, threads);
        const double wps = encoder_windows_per_second(*model, batch, warmup, steps, threads, replicas);
        const auto params = count_parameters(*model);
        std::string name = bla::train::display_name(arch);
        json row = {{"arch", bla::train::to_string(arch)}, {"name", name}, {"parameters", params},
                    {"replicas", replicas}, {"windows_per_second", wps}};
        if (arch == bla::train::EncoderArch::Inception) {
          const char* conv = v.temporal == bla::train::TemporalConv::Fft ? "fft" : "direct";
          name += " " + v.preset + " " + conv;
          row["preset"] = v.preset;
          row["temporal_conv"] = conv;
          row["name"] = name;
        }
        std::cout << "  " << std::left << std::setw(30) << name << std::right << std::setw(12) << params
                  << std::setw(10) << replicas << std::setw(13) << std::fixed << std::setprecision(1) << wps
                  << std::endl;
        report["encoders"].push_back(row);
      }
    }
  }

  if (!args.has("no-bla")) {
    // A stand-in subject: random windows, labels cycling through the four classes.
    bla::train::SubjectData data;
    data.subject = 1;
    torch::manual_seed(2025);
    data.windows = torch::randn({bla_trials, 875, 22}) * 20.0;  // (N, 875, 22)
    bla::eval::TrialSplit split;
    for (int i = 0; i < bla_trials; ++i) {
      const bla::eval::TrialId id{1, 'T', i, i % 4};
      data.row[id] = i;
      data.trials.push_back(id);
      split.train.push_back(id);
    }
    const auto mappings = bla::eval::split_mappings(0.1, {bla::actions::Phrasing::Verbose}, 2025);
    const std::string tok_path = bla::common::models_dir() + "/tiny_tokenizer/tokenizer.json";
    const auto tokenizer = bla::lm::Tokenizer::from_file(tok_path);
    const auto act_ids = bla::train::act_token_ids(tokenizer, tok_path);
    bla::train::EncoderOptions eo;
    eo.inception_preset = "compact";
    torch::manual_seed(2025);
    auto encoder = bla::train::make_encoder(bla::train::EncoderArch::Inception, eo);
    bla::train::BlaModel model(encoder, bla::train::make_bla_lm("tiny", tokenizer, act_ids, 2025));
    bla::train::BlaTrainOptions opt;
    opt.epochs = bla_epochs;
    opt.batch = batch;
    opt.per_trial = bla_per_trial;
    opt.threads = threads;
    opt.progress = false;
    const auto r = bla::train::train_bla(model, data, split, mappings, tokenizer, act_ids,
                                         bla::actions::PromptLayout::InstructionFirst, opt);
    const auto params = count_parameters(*model);
    std::cout << "\n  BLA stage 2b (joint: compact EEG-Inception + qwen3_tiny, " << params << " parameters): "
              << bla_trials << " trials x " << bla_per_trial << " = " << r.samples_per_epoch << " examples, "
              << std::setprecision(2) << r.seconds_per_epoch << " s/epoch (" << std::setprecision(1)
              << r.windows_per_second << " examples/s)\n";
    // Stage 2a: the same workload on cached tokens of the frozen encoder, with the tiny
    // preset (2 layers) and train-bla's default LM (4 layers) reading the projected tokens
    // with the class probabilities, and train-bla's default (4 layers reading the decoded
    // class: examples of an instruction group with the same class run once, weighted).
    const auto cache = bla::train::cache_brain_tokens(*encoder, data, data.trials);
    json cached_rows = json::array();
    const std::pair<int, bla::policy::BrainInput> cached_configs[] = {
        {2, bla::policy::BrainInput::TokensAndProbabilities},
        {4, bla::policy::BrainInput::TokensAndProbabilities},
        {4, bla::policy::BrainInput::DecodedClass}};
    for (const auto& [layers, brain_input] : cached_configs) {
      bla::train::BlaModel cached_model(encoder, bla::train::make_bla_lm("tiny", tokenizer, act_ids, 2025, layers));
      cached_model->brain_input = brain_input;
      bla::train::BlaTrainOptions copt = opt;
      copt.batch = std::max(batch, 32);
      copt.max_temperature = 3;
      // train-bla's default targets: the action of the encoder's decoded class.
      copt.follow_decoded = brain_input == bla::policy::BrainInput::DecodedClass;
      const auto c = bla::train::train_bla_cached(cached_model, cache, split, mappings, tokenizer, act_ids,
                                                  bla::actions::PromptLayout::InstructionFirst, copt);
      std::cout << "  BLA stage 2a (cached, qwen3_tiny " << layers << " layers, " << bla::policy::to_string(brain_input)
                << ", batch " << copt.batch << "): " << std::setprecision(2) << c.seconds_per_epoch << " s/epoch ("
                << std::setprecision(1) << c.windows_per_second << " examples/s, " << std::setprecision(1)
                << (r.windows_per_second > 0 ? c.windows_per_second / r.windows_per_second : 0)
                << "x the joint loop)\n";
      cached_rows.push_back({{"lm_layers", layers},
                             {"brain_input", bla::policy::to_string(brain_input)},
                             {"batch", copt.batch},
                             {"seconds_per_epoch", c.seconds_per_epoch},
                             {"examples_per_second", c.windows_per_second}});
    }
    report["bla_cached"] = cached_rows;
    report["bla_tiny"] = {{"workload", std::to_string(bla_trials) + " trials x " + std::to_string(bla_per_trial) +
                                           " pairs, batch " + std::to_string(batch) + ", instruction_first, " +
                                           "compact EEG-Inception + qwen3_tiny"},
                          {"parameters", params},
                          {"examples_per_epoch", r.samples_per_epoch},
                          {"epochs", bla_epochs},
                          {"seconds_per_epoch", r.seconds_per_epoch},
                          {"examples_per_second", r.windows_per_second}};
  }
  report["load_average_end"] = bla::tools::load_average();
  std::cout << "\nload average at the end " << bla::tools::load_average() << std::endl;
  if (args.has("json")) bla::tools::write_bench_json(report, args.get("json"));
  return 0;
}

#endif  // BLA_HAVE_TORCH
