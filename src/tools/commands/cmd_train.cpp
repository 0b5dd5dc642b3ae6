// `bla train-encoder`: stage 1 (brain encoders with the 4-class head), per subject, one
// family or all nine, with the leak-free trial split of bla/evaluation.h.
#ifdef BLA_HAVE_TORCH

#include <torch/torch.h>

#include <chrono>
#include <cstring>
#include <filesystem>
#include <unistd.h>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>

#include "bla_drone/common/paths.h"
#include "bla_drone/eeg/csp_lda.h"
#include "bla_drone/train/encoder_trainer.h"
#include "support/cli.h"
#include "support/train_cli.h"
#include "support/plots.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// --quick: one epoch of each phase on at most this many windows, enough to show that every
// family runs end to end (loading, pretraining, fine-tuning, export, test, figures).
constexpr int kQuickEpochs = 1;
constexpr int kQuickWindowsPerEpoch = 128;

struct RunResult {
  bla::train::EncoderArch arch;
  int subject;
  bla::train::EncoderTrainResult result;
  std::string weights;
};

// CSP+LDA on exactly the same training and test trials (the baseline of the figures).
double csp_lda_accuracy(const bla::train::SubjectData& data, const bla::eval::TrialSplit& split) {
  const auto windows_of = [&](const std::vector<bla::eval::TrialId>& ids, std::vector<int>& labels) {
    std::vector<bla::eeg::SampleMatrix> out;
    for (const auto& t : ids) {
      const auto row = data.row.at(t);
      const auto w = data.windows[row].contiguous();
      bla::eeg::SampleMatrix m(875, 22);
      std::memcpy(m.data(), w.data_ptr<float>(), sizeof(float) * 875 * 22);
      out.push_back(m);
      labels.push_back(t.label);
    }
    return out;
  };
  std::vector<int> train_labels, test_labels;
  auto train = windows_of(split.train, train_labels);
  const auto validation = windows_of(split.validation, train_labels);
  train.insert(train.end(), validation.begin(), validation.end());  // CSP needs no selection
  const auto test = windows_of(split.test, test_labels);
  bla::eeg::CspLda model;
  try {
    model.fit(train, train_labels);
  } catch (const std::invalid_argument& e) {
    // A short session (a few calibration trials) can lack the two trials per class CSP needs:
    // the encoder still trains; the figure is absent (NaN, null in JSON).
    std::cerr << "A0" << data.subject << ": no CSP+LDA baseline: " << e.what() << std::endl;
    return std::numeric_limits<double>::quiet_NaN();
  }
  return model.accuracy(test, test_labels);
}

}  // namespace

BLA_COMMAND(run_train_encoder, "train-encoder",
            "stage 1: train brain encoders (9 families) per subject, leak-free split") {
  bla::tools::ArgParser args(
      "train-encoder",
      "Trains a brain encoder with the 4-class head on each subject (AdamW, seeded), selects\n"
      "the epoch on validation trials and reports the accuracy on held-out test trials.\n"
      "Protocol 'session' trains on T and tests on E; 'pooled' is the paper's 90/10 split,\n"
      "by trial. Writes per run DIR/<arch>/A0<s>/: the weights (EEG-Inception in the runtime's\n"
      "folder format, others as safetensors), log.csv, metrics.json; and DIR/summary.json,\n"
      "DIR/comparison.csv and figures (PNG) with the CSP+LDA baseline.\n"
      "The defaults are the recipe that matches CSP+LDA on the synthetic subjects (README):\n"
      "8-30 Hz band-pass, Euclidean alignment of each session (for E on its unlabelled\n"
      "trials), per-channel standardisation fitted on training trials, 0.5 s training crops,\n"
      "label smoothing 0.1, cosine learning rate, and with several subjects a pretraining on\n"
      "all their training trials before each subject's fine-tuning. --band none --align none\n"
      "--standardize none --crop 0 --label-smoothing 0 --schedule constant --pretrain-epochs 0\n"
      "is the paper's plain training on raw microvolts.");
  bla::tools::add_data_options(args);
  args.option("subjects", "LIST", "subjects, e.g. 1-9 or 1,3,7,8 (with --train-file: the one number its\n"
              "outputs are named after, A0<s>)", "1")
      .option("arch", "NAME|all",
              "mlp, rnn, lstm, gru, cnn, subcnn, transformer, subtransformer, inception, or all",
              "inception")
      .option("preset", "paper|compact", "EEG-Inception width (48 or 12 filters)", "compact")
      .option("band", "LOW,HIGH|none", "band-pass the windows (Hz; recorded in the EEG-Inception config, which the\n"
              "runtime then applies too); none: raw microvolts as in the paper", "8,30")
      .option("align", "ea|none", "Euclidean alignment of each session on its own unlabelled trials (He & Wu\n"
              "2019; for E unsupervised, no labels used)", "ea")
      .option("align-shrinkage", "A", "shrink the alignment reference towards the identity: (1-A) R + A tr(R)/C I", "0.1")
      .option("standardize", "channel|none", "per-channel scale fitted on the training trials", "channel")
      .option("crop", "SECONDS", "training crops: each epoch a random shift of up to this much each way", "0.5")
      .option("label-smoothing", "X", "cross-entropy label smoothing", "0.1")
      .option("weight-decay", "X", "AdamW weight decay", "0.01")
      .option("dropout", "P", "EEG-Inception: dropout after every module while training", "0")
      .option("schedule", "cosine|constant", "learning-rate schedule over the epochs", "cosine")
      .option("pretrain-epochs", "N", "with several subjects: first train one model on all their training\n"
              "trials for N epochs, then fine-tune it per subject (0: each subject from scratch)", "15")
      .option("finetune-lr", "X", "learning rate of the per-subject fine-tuning after pretraining", "3e-4")
      .option("protocol", "session|pooled", "how trials are split", "session")
      .option("epochs", "N", "training epochs (per subject; after pretraining, of the fine-tuning)", "15")
      .option("batch", "N", "batch size", "16")
      .option("lr", "X", "AdamW learning rate", "1e-3")
      .option("seed", "N", "seed of the split, the initialisation and the shuffles", "2025")
      .option("validation", "F", "fraction of training trials held out for model selection", "0.1")
      .option("test-fraction", "F", "pooled protocol: fraction of trials for the test", "0.1")
      .option("threads", "N", "cores to use (LibTorch threads, shared out over the replicas)", "2")
      .option("replicas", "N|auto", "in-process data parallelism: N replicas of the model, each on its share of\n"
              "every batch on threads / N cores (EEG-Inception's BatchNorm uses the whole batch's\n"
              "statistics, CNN's each replica's); auto: one per thread, one for the families with\n"
              "dropout (transformers, --dropout) or torch's BatchNorm (CNN, Sub-CNN)", "auto")
      .option("out", "DIR", "output folder", "", true)
      .option("json", "FILE", "also write the summary JSON here")
      .flag("quiet", "no progress bar")
      .flag("quick", "smoke-run preset: 1 pretraining and 1 fine-tuning epoch of at most 128\n"
                     "windows each (--epochs / --pretrain-epochs given explicitly still win)");
  bla::tools::add_distributed_options(args);
  if (!args.parse(argc, argv)) return 0;
  const auto started = std::chrono::steady_clock::now();

  std::vector<bla::train::EncoderArch> archs;
  try {
    if (args.get("arch") == "all")
      archs = bla::train::all_encoder_archs();
    else
      archs = {bla::train::encoder_arch_from_string(args.get("arch"))};
  } catch (const std::invalid_argument& e) {
    throw bla::tools::UsageError(e.what());
  }
  bla::eval::Protocol protocol;
  try {
    protocol = bla::eval::protocol_from_string(args.get("protocol"));
  } catch (const std::invalid_argument& e) {
    throw bla::tools::UsageError(e.what());
  }
  if (args.get("preset") != "paper" && args.get("preset") != "compact")
    throw bla::tools::UsageError("--preset must be paper or compact");
  const auto subjects = bla::tools::parse_range_list(args.get("subjects"), 1, 9);
  const bla::eeg::SessionFiles files = bla::tools::session_files(args, protocol);
  if (!files.train_file.empty() && subjects.size() != 1)
    throw bla::tools::UsageError("--train-file is one subject's session: give one --subjects number");
  double band_low = 0, band_high = 0;
  if (args.get("band") != "none") {
    const std::string b = args.get("band");
    const auto comma = b.find(',');
    try {
      if (comma == std::string::npos) throw std::invalid_argument(b);
      band_low = std::stod(b.substr(0, comma));
      band_high = std::stod(b.substr(comma + 1));
    } catch (const std::exception&) {
      throw bla::tools::UsageError("--band must be LOW,HIGH in Hz, e.g. 8,30 (got '" + b + "')");
    }
    if (band_low < 0 || band_high < 0 || band_high >= 125 || (band_low > 0 && band_high > 0 && band_low >= band_high))
      throw bla::tools::UsageError("--band: need 0 <= LOW < HIGH < 125 Hz");
  }
  bla::train::InputOptions inputs;
  inputs.band_low_hz = band_low;
  inputs.band_high_hz = band_high;
  if (args.get("align") != "ea" && args.get("align") != "none") throw bla::tools::UsageError("--align must be ea or none");
  inputs.align = args.get("align") == "ea";
  inputs.align_shrinkage = args.get_double("align-shrinkage");
  if (inputs.align_shrinkage < 0 || inputs.align_shrinkage > 1) throw bla::tools::UsageError("--align-shrinkage must be in [0, 1]");
  if (args.get("standardize") != "channel" && args.get("standardize") != "none")
    throw bla::tools::UsageError("--standardize must be channel or none");
  inputs.standardize = args.get("standardize") == "channel";
  if (args.get("schedule") != "cosine" && args.get("schedule") != "constant")
    throw bla::tools::UsageError("--schedule must be cosine or constant");
  const double crop_seconds = args.get_double("crop");
  const double dropout = args.get_double("dropout");
  // --quick shortens training only: the recipe and the split stay those of the full run.
  const bool quick = args.has("quick");
  const int pretrain_epochs =
      quick && !args.has("pretrain-epochs") ? kQuickEpochs : static_cast<int>(args.get_int("pretrain-epochs"));
  const double finetune_lr = args.get_double("finetune-lr");
  if (pretrain_epochs < 0 || finetune_lr <= 0) throw bla::tools::UsageError("--pretrain-epochs must be >= 0 and --finetune-lr > 0");
  if (dropout < 0 || dropout >= 1) throw bla::tools::UsageError("--dropout must be in [0, 1)");
  if (crop_seconds < 0 || crop_seconds > 1.0) throw bla::tools::UsageError("--crop must be in 0..1 s");
  bla::train::EncoderTrainOptions options;
  options.crop = static_cast<int>(std::lround(crop_seconds * 250.0));
  options.label_smoothing = args.get_double("label-smoothing");
  options.weight_decay = args.get_double("weight-decay");
  options.cosine = args.get("schedule") == "cosine";
  if (options.label_smoothing < 0 || options.label_smoothing >= 1 || options.weight_decay < 0)
    throw bla::tools::UsageError("--label-smoothing must be in [0, 1) and --weight-decay >= 0");
  options.epochs = quick && !args.has("epochs") ? kQuickEpochs : static_cast<int>(args.get_int("epochs"));
  if (quick) options.max_windows_per_epoch = kQuickWindowsPerEpoch;
  options.batch = static_cast<int>(args.get_int("batch"));
  options.lr = args.get_double("lr");
  options.seed = static_cast<std::uint64_t>(args.get_int("seed"));
  options.threads = static_cast<int>(args.get_int("threads"));
  if (args.get("replicas") != "auto") {
    options.replicas = static_cast<int>(args.get_int("replicas"));
    if (options.replicas < 1) throw bla::tools::UsageError("--replicas: give a count >= 1 or auto");
  }
  options.progress = !args.has("quiet");
  if (options.epochs < 1 || options.batch < 1 || options.lr <= 0)
    throw bla::tools::UsageError("--epochs, --batch and --lr must be positive");
  const bla::train::DistributedOptions dist = bla::tools::distributed_options(args);
  bla::train::DataParallel parallel(dist);
  const bool writer = dist.rank == 0;
  options.parallel = parallel.active() ? &parallel : nullptr;
  options.progress = options.progress && writer;
  // Ranks other than 0 compute the same run and write nothing.
  const fs::path out = writer ? fs::path(args.get("out")) : fs::temp_directory_path() /
                                    ("bla_rank" + std::to_string(dist.rank) + "_" + std::to_string(::getpid()));
  fs::create_directories(out);

  std::vector<RunResult> runs;
  std::map<int, double> baseline;
  // The files a run read (absolute; "" for a session there is none of), in its metrics.
  const auto session_path = [&](int subject, char session) {
    return bla::common::absolute_path(files.path(subject, session));
  };
  json summary = {{"protocol", bla::eval::to_string(protocol)}, {"seed", options.seed},
                  {"epochs", options.epochs}, {"quick", quick}, {"batch", options.batch}, {"lr", options.lr},
                  {"threads", options.threads}, {"replicas", args.get("replicas")},
                  {"band_hz", {band_low, band_high}},
                  {"recipe", {{"preset", args.get("preset")}, {"align", args.get("align")},
                              {"align_shrinkage", inputs.align_shrinkage}, {"standardize", args.get("standardize")},
                              {"crop_seconds", crop_seconds}, {"label_smoothing", options.label_smoothing},
                              {"weight_decay", options.weight_decay}, {"schedule", args.get("schedule")},
                              {"dropout", dropout}, {"pretrain_epochs", pretrain_epochs > 0 && subjects.size() > 1 ? pretrain_epochs : 0},
                              {"finetune_lr", finetune_lr}}},
                  {"runs", json::array()}};
  // Every subject loaded and prepared first (one split per subject, shared by every family
  // and by the BLA stage after it).
  std::vector<bla::train::SubjectData> datas;
  std::vector<bla::eval::TrialSplit> splits;
  for (int s : subjects) {
    auto data = bla::train::load_subject(files, s, options.crop);
    const auto split = bla::eval::split_trials(data.trials, protocol, args.get_double("validation"),
                                               args.get_double("test-fraction"), options.seed);
    baseline[s] = csp_lda_accuracy(data, split);  // on the raw windows (it filters 8-30 Hz itself)
    // Every family sees the same prepared windows.
    bla::train::prepare_inputs(data, split, inputs);
    std::cout << "A0" << s << ": " << split.train.size() << " train, " << split.validation.size()
              << " validation, " << split.test.size() << " test trials; CSP+LDA " << std::fixed
              << std::setprecision(3) << baseline[s] << std::endl;
    datas.push_back(std::move(data));
    splits.push_back(split);
  }
  const bool pretrain = pretrain_epochs > 0 && subjects.size() > 1;
  // Progress on stderr, one line per family and subject, with the time since the command
  // started (loading included): stdout keeps the results only.
  const std::size_t total_runs = archs.size() * subjects.size();
  const auto progress_line = [&](const std::string& what) {
    if (!writer) return;
    const double minutes =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count() / 60.0;
    std::cerr << "[" << runs.size() << "/" << total_runs << " runs, " << std::fixed << std::setprecision(1)
              << minutes << " min] " << what << std::endl;
  };
  for (auto arch : archs) {
    // Multi-subject pretraining: one model on the training (and validation) trials of every
    // listed subject, each prepared with its own inputs; no evaluation-session trial.
    std::shared_ptr<bla::train::BrainEncoder> pretrained;
    if (pretrain) {
      const auto pooled = bla::train::pool_subjects(datas);
      bla::eval::TrialSplit pooled_split;
      for (const auto& sp : splits) {
        pooled_split.train.insert(pooled_split.train.end(), sp.train.begin(), sp.train.end());
        pooled_split.validation.insert(pooled_split.validation.end(), sp.validation.begin(), sp.validation.end());
      }
      torch::manual_seed(options.seed);
      bla::train::EncoderOptions eo;
      eo.inception_preset = args.get("preset");
      bla::train::record_inputs(pooled, eo);
      pretrained = bla::train::make_encoder(arch, eo);
      auto pre_options = options;
      pre_options.epochs = pretrain_epochs;
      progress_line(std::string(bla::train::display_name(arch)) + ": pretraining on all subjects");
      std::cout << "  " << bla::train::display_name(arch) << ": pretraining on " << pooled_split.train.size()
                << " training trials of " << subjects.size() << " subjects" << std::endl;
      const auto r = bla::train::train_encoder(*pretrained, pooled, pooled_split, pre_options);
      std::cout << "    pooled validation accuracy " << std::setprecision(3)
                << r.epochs[static_cast<std::size_t>(r.best_epoch - 1)].validation_accuracy << " (epoch "
                << r.best_epoch << ")" << std::endl;
    }
    for (std::size_t si = 0; si < subjects.size(); ++si) {
      const int s = subjects[si];
      const auto& data = datas[si];
      const auto& split = splits[si];
      const fs::path dir = out / bla::train::to_string(arch) / ("A0" + std::to_string(s));
      fs::create_directories(dir);
      torch::manual_seed(options.seed);
      bla::train::EncoderOptions eo;
      eo.inception_preset = args.get("preset");
      bla::train::record_inputs(data, eo);
      eo.inception_dropout = dropout;
      auto model = bla::train::make_encoder(arch, eo);
      if (pretrained) bla::train::copy_encoder_state(*pretrained, *model);
      std::ofstream log(dir / "log.csv");
      log << "epoch,train_loss,train_accuracy,validation_accuracy\n";
      auto epoch_options = options;
      if (pretrained) epoch_options.lr = finetune_lr;
      epoch_options.on_epoch = [&](int epoch, double loss, double train_acc, double val_acc) {
        log << epoch << "," << loss << "," << train_acc << "," << val_acc << "\n" << std::flush;
      };
      progress_line(std::string(bla::train::display_name(arch)) + " A0" + std::to_string(s));
      std::cout << "  A0" << s << " " << bla::train::display_name(arch) << std::endl;
      RunResult run{arch, s, bla::train::train_encoder(*model, data, split, epoch_options), ""};
      if (auto* inception = bla::train::inception_network(*model)) {
        run.weights = (dir / "model").string();
        bla::train::export_eeg_inception(*inception, run.weights);
      } else {
        run.weights = (dir / "encoder.safetensors").string();
        bla::train::save_encoder_safetensors(*model, run.weights, {{"arch", bla::train::to_string(arch)}});
      }
      json metrics = {{"arch", bla::train::to_string(arch)}, {"subject", s},
                      {"protocol", bla::eval::to_string(protocol)}, {"test_accuracy", run.result.test_accuracy},
                      {"best_epoch", run.result.best_epoch}, {"test_confusion", run.result.test_confusion},
                      {"train_windows_per_second", run.result.windows_per_second},
                      {"csp_lda_accuracy", baseline[s]}, {"weights", run.weights},
                      {"train_trials", split.train.size()}, {"test_trials", split.test.size()},
                      {"train_session", session_path(s, 'T')}, {"test_session", session_path(s, 'E')},
                      {"pretrained_on_subjects", pretrain ? json(subjects) : json()}};
      bla::tools::write_json_file(metrics, (dir / "metrics.json").string());
      summary["runs"].push_back(metrics);
      std::cout << "    test accuracy " << std::setprecision(3) << run.result.test_accuracy << " (CSP+LDA "
                << baseline[s] << ", epoch " << run.result.best_epoch << ", " << std::setprecision(0)
                << run.result.windows_per_second << " windows/s)" << std::endl;
      runs.push_back(std::move(run));
    }
  }

  progress_line("done");
  // Comparison table and figures.
  std::ofstream csv(out / "comparison.csv");
  csv << "arch";
  for (int s : subjects) csv << ",A0" << s;
  csv << ",mean\n";
  std::vector<std::string> family_names;
  std::vector<double> family_means;
  std::vector<bla::tools::BarSeries> per_subject;
  for (auto arch : archs) {
    csv << bla::train::to_string(arch);
    bla::tools::BarSeries series{bla::train::display_name(arch), {}};
    double sum = 0;
    for (int s : subjects) {
      for (const auto& r : runs)
        if (r.arch == arch && r.subject == s) {
          csv << "," << r.result.test_accuracy;
          series.values.push_back(r.result.test_accuracy);
          sum += r.result.test_accuracy;
        }
    }
    const double mean = sum / static_cast<double>(subjects.size());
    csv << "," << mean << "\n";
    family_names.push_back(bla::train::display_name(arch));
    family_means.push_back(mean);
    per_subject.push_back(series);
  }
  double baseline_mean = 0;
  csv << "csp_lda";
  bla::tools::BarSeries baseline_series{"CSP+LDA", {}};
  for (int s : subjects) {
    csv << "," << baseline[s];
    baseline_series.values.push_back(baseline[s]);
    baseline_mean += baseline[s];
  }
  baseline_mean /= static_cast<double>(subjects.size());
  csv << "," << baseline_mean << "\n";
  per_subject.push_back(baseline_series);
  summary["csp_lda_mean"] = baseline_mean;
  if (bla::tools::plots_available()) {
    std::vector<std::string> subject_names;
    for (int s : subjects) subject_names.push_back("A0" + std::to_string(s));
    const std::string protocol_name = bla::eval::to_string(protocol);
    bla::tools::write_bar_chart((out / "accuracy_by_family.png").string(),
                                "Test accuracy by encoder family (mean over subjects, protocol " +
                                    protocol_name + ")",
                                "accuracy", family_names, {{"mean accuracy", family_means}},
                                {{"chance", 0.25}, {"CSP+LDA", baseline_mean}});
    bla::tools::write_bar_chart((out / "accuracy_by_subject.png").string(),
                                "Test accuracy by subject (protocol " + protocol_name + ")", "accuracy",
                                subject_names, per_subject, {{"chance", 0.25}});
    summary["figures"] = {(out / "accuracy_by_family.png").string(), (out / "accuracy_by_subject.png").string()};
  }
  bla::tools::write_json_file(summary, (out / "summary.json").string());
  if (args.has("json")) bla::tools::write_json_file(summary, args.get("json"));
  if (writer) {
    std::cout << "wrote " << (out / "comparison.csv").string() << std::endl;
  } else {
    fs::remove_all(out);
  }
  return 0;
}

#endif  // BLA_HAVE_TORCH
