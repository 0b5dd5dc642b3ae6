// `bla train-bla`: stage 2 (brain encoder + projector + Qwen3 fine-tuned jointly on the three
// action tokens) for one subject, on the same trial split as stage 1, with held-out mappings
// and phrasings; writes the metrics and the runtime folder the BLA policy loads.
#ifdef BLA_HAVE_TORCH

#include <torch/torch.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bla_drone/common/paths.h"
#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/train/bla_trainer.h"
#include "bla_drone/train/brain_cache.h"
#include "support/cli.h"
#include "support/train_cli.h"
#include "support/eval_report.h"
#include "support/plots.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// "DIR/inception/A0{s}/model" -> "DIR/inception/A03/model" for subject 3.
std::string subject_path(const std::string& pattern, int subject) {
  std::string out = pattern;
  for (auto at = out.find("{s}"); at != std::string::npos; at = out.find("{s}"))
    out.replace(at, 3, std::to_string(subject));
  return out;
}

std::vector<bla::actions::Phrasing> parse_phrasings(const std::string& text) {
  std::vector<bla::actions::Phrasing> out;
  if (text == "none" || text.empty()) return out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    if (item.empty()) continue;
    try {
      out.push_back(bla::actions::phrasing_from_string(item));
    } catch (const std::invalid_argument& e) {
      throw bla::tools::UsageError(std::string("--held-out-phrasings: ") + e.what());
    }
  }
  return out;
}

// "free=3,terse=0.5" -> {free: 3, terse: 0.5}.
std::map<bla::actions::Phrasing, double> parse_phrasing_weights(const std::string& text) {
  std::map<bla::actions::Phrasing, double> out;
  if (text.empty() || text == "none") return out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    if (item.empty()) continue;
    const auto eq = item.find('=');
    if (eq == std::string::npos)
      throw bla::tools::UsageError("--phrasing-weights: '" + item + "' is not STYLE=WEIGHT");
    bla::actions::Phrasing style;
    try {
      style = bla::actions::phrasing_from_string(item.substr(0, eq));
    } catch (const std::invalid_argument& e) {
      throw bla::tools::UsageError(std::string("--phrasing-weights: ") + e.what());
    }
    char* end = nullptr;
    const std::string number = item.substr(eq + 1);
    const double w = std::strtod(number.c_str(), &end);
    if (number.empty() || *end != '\0' || !(w >= 0) || !std::isfinite(w))
      throw bla::tools::UsageError("--phrasing-weights: the weight of '" + item.substr(0, eq) +
                                   "' must be a number >= 0, got '" + number + "'");
    out[style] = w;
  }
  return out;
}

std::string command_line(int argc, char** argv) {
  std::string s = "bla train-bla";
  for (int i = 1; i < argc; ++i) s += std::string(" ") + argv[i];
  return s;
}

std::string fixed(double v, int digits = 3) {
  std::ostringstream o;
  o << std::fixed << std::setprecision(digits) << v;
  return o.str();
}

std::string utc_now() {
  const std::time_t t = std::time(nullptr);
  char buf[32];
  std::strftime(buf, sizeof(buf), "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&t));
  return buf;
}

std::int64_t count_parameters(torch::nn::Module& m) {
  std::int64_t n = 0;
  for (const auto& p : m.parameters()) n += p.numel();
  return n;
}

}  // namespace

BLA_COMMAND(run_train_bla, "train-bla",
            "stage 2: train projector + Qwen3 on the frozen encoder's cached tokens, export the policy") {
  bla::tools::ArgParser args(
      "train-bla",
      "Stage 2 of the BLA model. By default (stage 2a) the stage-1 encoder is frozen: its brain\n"
      "tokens and class probabilities are computed once per trial and cached, and the projector,\n"
      "a class embedding and a Qwen3 LM are trained on them on the three action tokens (loss on\n"
      "those only, among the three ACT ids; AdamW with warm-up and cosine decay, seeded), so a\n"
      "step costs the LM alone and the encoder head stays exactly as stage 1 left it. What the\n"
      "LM reads at the brain positions is --brain-input: by default the class embedding of the\n"
      "encoder's decoded class, or the projected tokens with it. --finetune-encoder trains the\n"
      "encoder jointly (one subject, its head kept in the loss). --oracle-class is a diagnostic:\n"
      "the true class replaces the EEG, which measures the instruction routing alone; its folder\n"
      "is marked so and the runtime refuses it.\n"
      "With several --subjects one LM and projector are trained over the subjects' own encoders\n"
      "(--encoder with {s} for the subject number). The trials are split exactly as\n"
      "train-encoder splits them (same protocol, fractions and seed); a share of the 840\n"
      "mappings and whole phrasing styles never appear in training. The epoch is selected by\n"
      "exact accuracy on the validation trials. Test metrics: class, exact and per-token\n"
      "accuracy (with the floor of always answering ACT_1), mapping fidelity, overall and on\n"
      "held-out mappings / phrasings / seen ones, per subject.\n"
      "Writes into OUT: the runtime folder the BLA policy loads (bla.json, encoder/, lm/,\n"
      "projector.safetensors; with several subjects OUT/lm, OUT/projector.safetensors and\n"
      "OUT/A0<s>/{bla.json,encoder/}), README.md (the model card), metrics.json and log.csv.");
  bla::tools::add_data_options(args);
  args.option("subject", "N", "subject 1..9 (one subject; see --subjects)", "1")
      .option("subjects", "LIST", "several subjects, e.g. 1-9: one LM and projector over their encoders")
      .option("encoder", "CKPT",
              "stage-1 encoder: a train-encoder EEG-Inception model folder, or encoder.safetensors;\n"
              "{s} is replaced by the subject number (e.g. stage1/inception/A0{s}/model)",
              "", true)
      .option("arch", "NAME", "family of the encoder (only inception exports to the runtime)", "inception")
      .option("brain-input", "tokens|tokens_and_probabilities|tokens_and_decoded_class|decoded_class",
              "what the LM reads at the brain positions: the projected tokens, each plus the class\n"
              "embedding of the encoder's probabilities or of its decoded class (their argmax), or\n"
              "that decoded class's embedding alone",
              "decoded_class")
      .flag("oracle-class", "diagnostic: the LM reads a learned embedding of the TRUE class instead of the EEG")
      .flag("finetune-encoder", "stage 2b: train the encoder jointly (one subject; its head stays in the loss)")
      .option("lm", "tiny|DIR", "tiny (a new qwen3_tiny) or a Hugging Face Qwen3 checkpoint folder", "tiny")
      .option("lm-layers", "N", "tiny LM: decoder layers (0: the preset's 2)", "4")
      .option("lm-hidden", "N", "tiny LM: width, a multiple of 64 (0: the preset's 128)", "0")
      .option("tokenizer", "FILE",
              "tokenizer.json (default: the tiny tokenizer for --lm tiny, DIR/tokenizer.json otherwise)")
      .option("layout", "instruction_first|paper", "where the brain tokens sit in the prompt", "instruction_first")
      .option("protocol", "session|pooled", "how trials are split (as in stage 1)", "session")
      .option("epochs", "N", "training epochs", "20")
      .option("batch", "N", "batch size", "32")
      .option("lr", "X", "AdamW peak learning rate (at 1e-3 the tiny LM does not learn to route by content)", "3e-4")
      .option("max-temperature", "X",
              "cached training: the encoder's logits are divided by a temperature drawn from [1, X]", "2")
      .option("curriculum", "N",
              "cached training: the first N epochs show instructions naming 1, then 2, then 3 classes", "0")
      .option("instruction-group", "N", "cached training: trials that share one instruction (computed once)", "8")
      .option("targets", "decoded|true",
              "cached training: train on the action of the encoder's decoded class (follow the encoder)\n"
              "or of the trial's true class", "decoded")
      .option("distractors", "P",
              "each word gap of a training instruction gets random vocabulary words with probability P\n"
              "(never a word the instruction parser knows, nor one of a held-out style), so the LM learns\n"
              "to ignore the words around classes and actions; 0: off", "0.3")
      .option("phrasing-weights", "LIST",
              "cached training: STYLE=W,... draws training instructions in proportion (unlisted styles: 1),\n"
              "e.g. free=4 for the style that samples the parser's whole grammar", "none")
      .option("adapt-phrasings", "on|off",
              "cached training: after each epoch, weight each training style by 0.1 + its routing error\n"
              "on the validation samples (times its --phrasing-weights weight); off: draw by the weights alone",
              "on")
      .option("seed", "N", "seed of the splits, the initialisation and the shuffles (as in stage 1)", "2025")
      .option("per-trial", "N", "training (mapping, phrasing) pairs per trial and epoch", "16")
      .option("test-per-trial", "N", "test pairs per test trial (at least half held out)", "8")
      .option("held-out-mappings", "F", "fraction of the 840 mappings never trained on (>= 0.1)", "0.1")
      .option("held-out-phrasings", "LIST", "phrasing styles never trained on, comma-separated, or none",
              "verbose,composed")
      .option("validation", "F", "fraction of training trials held out for model selection", "0.1")
      .option("test-fraction", "F", "pooled protocol: fraction of trials for the test", "0.1")
      .option("threads", "N", "LibTorch threads", "2")
      .option("lm-dtype", "bf16|f32", "dtype of the exported LM weights", "bf16")
      .option("out", "DIR", "output folder (becomes the runtime folder)", "", true)
      .option("json", "FILE", "also write metrics.json here")
      .flag("quiet", "no progress bar");
  bla::tools::add_distributed_options(args);
  if (!args.parse(argc, argv)) return 0;

  const std::vector<int> subjects = args.has("subjects")
                                        ? bla::tools::parse_range_list(args.get("subjects"), 1, 9)
                                        : std::vector<int>{static_cast<int>(args.get_int("subject"))};
  for (int s : subjects)
    if (s < 1 || s > 9) throw bla::tools::UsageError("--subject must be 1..9");
  const bool several = subjects.size() > 1;
  const bool oracle = args.has("oracle-class");
  const bool finetune = args.has("finetune-encoder");
  if (finetune && (several || oracle))
    throw bla::tools::UsageError("--finetune-encoder trains one subject's encoder with its EEG (no --subjects list, "
                                 "no --oracle-class)");
  bla::eval::Protocol protocol;
  bla::actions::PromptLayout layout;
  bla::train::EncoderArch arch;
  bla::policy::BrainInput brain_input;
  try {
    protocol = bla::eval::protocol_from_string(args.get("protocol"));
    layout = bla::actions::prompt_layout_from_string(args.get("layout"));
    arch = bla::train::encoder_arch_from_string(args.get("arch"));
    brain_input = bla::policy::brain_input_from_string(args.get("brain-input"));
  } catch (const std::invalid_argument& e) {
    throw bla::tools::UsageError(e.what());
  }
  const bla::eeg::SessionFiles files = bla::tools::session_files(args, protocol);
  if (!files.train_file.empty() && several)
    throw bla::tools::UsageError("--train-file is one subject's session: give --subject N, not --subjects");
  if (brain_input == bla::policy::BrainInput::OracleClass)
    throw bla::tools::UsageError("--brain-input oracle_class: use --oracle-class (a diagnostic, not a policy)");
  if (oracle) brain_input = bla::policy::BrainInput::OracleClass;
  // Stage 2b trains the encoder through the LM's loss, which needs a path from the tokens.
  if (finetune && !bla::policy::reads_tokens(brain_input))
    throw bla::tools::UsageError("--finetune-encoder needs a brain input that reads the tokens (--brain-input "
                                 "tokens_and_probabilities, tokens_and_decoded_class or tokens)");
  bla::io::DType lm_dtype;
  if (args.get("lm-dtype") == "bf16")
    lm_dtype = bla::io::DType::BF16;
  else if (args.get("lm-dtype") == "f32")
    lm_dtype = bla::io::DType::F32;
  else
    throw bla::tools::UsageError("--lm-dtype must be bf16 or f32");
  bla::train::BlaTrainOptions options;
  options.epochs = static_cast<int>(args.get_int("epochs"));
  options.batch = static_cast<int>(args.get_int("batch"));
  options.lr = args.get_double("lr");
  options.seed = static_cast<std::uint64_t>(args.get_int("seed"));
  options.threads = static_cast<int>(args.get_int("threads"));
  options.per_trial = static_cast<int>(args.get_int("per-trial"));
  options.max_temperature = args.get_double("max-temperature");
  options.curriculum_epochs = static_cast<int>(args.get_int("curriculum"));
  options.distractor_rate = args.get_double("distractors");
  if (!(options.distractor_rate >= 0 && options.distractor_rate <= 1))
    throw bla::tools::UsageError("--distractors must be in [0, 1]");
  if (args.get("targets") != "decoded" && args.get("targets") != "true")
    throw bla::tools::UsageError("--targets must be decoded or true");
  // The oracle reads the true class: its targets are the true class's.
  options.follow_decoded = args.get("targets") == "decoded" && !args.has("oracle-class");
  options.instruction_group = static_cast<int>(args.get_int("instruction-group"));
  options.phrasing_weights = parse_phrasing_weights(args.get("phrasing-weights"));
  if (args.get("adapt-phrasings") != "on" && args.get("adapt-phrasings") != "off")
    throw bla::tools::UsageError("--adapt-phrasings must be on or off");
  options.adapt_phrasing_weights = args.get("adapt-phrasings") == "on";
  if (options.curriculum_epochs < 0 || options.curriculum_epochs >= options.epochs)
    throw bla::tools::UsageError("--curriculum must be >= 0 and below --epochs (the selection needs full instructions)");
  if (options.instruction_group < 1) throw bla::tools::UsageError("--instruction-group must be >= 1");
  options.progress = !args.has("quiet");
  const int test_per_trial = static_cast<int>(args.get_int("test-per-trial"));
  const int lm_layers = static_cast<int>(args.get_int("lm-layers"));
  const int lm_hidden = static_cast<int>(args.get_int("lm-hidden"));
  if (options.epochs < 1 || options.batch < 1 || !(options.lr > 0) || options.per_trial < 1 || test_per_trial < 1 ||
      options.threads < 1)
    throw bla::tools::UsageError("--epochs, --batch, --lr, --per-trial, --test-per-trial and --threads must be positive");
  if (!(options.max_temperature >= 1)) throw bla::tools::UsageError("--max-temperature must be >= 1");
  if (lm_layers < 0 || lm_hidden < 0) throw bla::tools::UsageError("--lm-layers and --lm-hidden must be >= 0");
  const double validation_fraction = args.get_double("validation");
  const double test_fraction = args.get_double("test-fraction");
  const double held_out_fraction = args.get_double("held-out-mappings");
  const auto held_out_phrasings = parse_phrasings(args.get("held-out-phrasings"));
  const std::string lm_name = args.get("lm");
  const std::string tokenizer_path = args.has("tokenizer") ? args.get("tokenizer")
                                     : lm_name == "tiny"   ? bla::common::models_dir() + "/tiny_tokenizer/tokenizer.json"
                                                           : (fs::path(lm_name) / "tokenizer.json").string();
  const std::string encoder_pattern = args.get("encoder");
  if (several && encoder_pattern.find("{s}") == std::string::npos)
    throw bla::tools::UsageError("--subjects with several subjects: --encoder needs {s} for the subject number "
                                 "(each subject has its own stage-1 encoder)");

  const bla::train::DistributedOptions dist = bla::tools::distributed_options(args);

  // Everything that can be wrong with the inputs is checked before the (long) training.
  if (!fs::is_regular_file(tokenizer_path)) throw std::invalid_argument(tokenizer_path + ": no such tokenizer file");
  const auto tokenizer = bla::lm::Tokenizer::from_file(tokenizer_path);
  const bla::policy::BlaManifest defaults;
  const auto act_ids = bla::train::act_token_ids(tokenizer, tokenizer_path, defaults.act_tokens);
  struct SubjectRun {
    int subject = 0;
    std::string encoder_path;
    std::shared_ptr<bla::train::BrainEncoder> encoder;
    bla::train::SubjectData data;
    bla::eval::TrialSplit split;
  };
  std::vector<SubjectRun> runs;
  for (int s : subjects) {
    SubjectRun r;
    r.subject = s;
    r.encoder_path = subject_path(encoder_pattern, s);
    bla::train::check_stage1_split(r.encoder_path, protocol, s, options.seed);
    r.encoder = bla::train::load_stage1_encoder(r.encoder_path, arch);
    if (!bla::train::inception_network(*r.encoder))
      throw bla::tools::UsageError(std::string("--arch ") + bla::train::to_string(arch) +
                                   ": the runtime folder needs an EEG-Inception encoder (--arch inception)");
    runs.push_back(std::move(r));
  }
  bla::train::BrainCache cache;
  bla::eval::TrialSplit split;  // all subjects' trials
  for (auto& r : runs) {
    r.data = bla::train::load_subject(files, r.subject);
    // The stage-1 encoder's input preprocessing (band-pass, spatial transform, each session
    // re-centred on its own unlabelled windows): what the runtime encoder sees.
    bla::train::apply_encoder_inputs(r.data, (*bla::train::inception_network(*r.encoder))->config());
    r.split = bla::eval::split_trials(r.data.trials, protocol, validation_fraction, test_fraction, options.seed);
    for (auto* part : {&split.train, &split.validation, &split.test}) {
      const auto& mine = part == &split.train ? r.split.train : part == &split.validation ? r.split.validation : r.split.test;
      part->insert(part->end(), mine.begin(), mine.end());
    }
    if (!finetune) {
      if (options.progress) std::cerr << "caching the A0" << r.subject << " encoder's tokens ..." << std::endl;
      cache.append(bla::train::cache_brain_tokens(*r.encoder, r.data, r.data.trials));
    }
  }
  const auto mappings = bla::eval::split_mappings(held_out_fraction, held_out_phrasings, options.seed);
  auto lm = bla::train::make_bla_lm(lm_name, tokenizer, act_ids, options.seed, lm_name == "tiny" ? lm_layers : 0,
                                    lm_name == "tiny" ? lm_hidden : 0);
  bla::train::BlaModel model(runs.front().encoder, lm);
  model->brain_input = brain_input;
  if (bla::policy::reads_tokens(brain_input) && brain_input != bla::policy::BrainInput::Tokens) {
    // The token path starts silent (fc2 = 0), so the LM first learns to route on the class
    // embedding and the tokens add what they know later: from a random projector the
    // 5 x 128 tokens swamp the class row.
    torch::NoGradGuard no_grad;
    model->projector->fc2->weight.zero_();
    model->projector->fc2->bias.zero_();
  }

  bla::train::DataParallel parallel(dist);
  const bool writer = dist.rank == 0;
  options.parallel = parallel.active() ? &parallel : nullptr;
  options.progress = options.progress && writer;
  // Ranks other than 0 compute the same run and write nothing that stays.
  const fs::path out = writer ? fs::path(args.get("out"))
                              : fs::temp_directory_path() /
                                    ("bla_rank" + std::to_string(dist.rank) + "_" + std::to_string(::getpid()));
  fs::create_directories(out);

  // The stage-1 head on the test trials, before stage 2 (frozen in 2a: unchanged after it).
  std::map<int, double> head_before;
  for (auto& r : runs) {
    auto c = finetune ? bla::train::cache_brain_tokens(*r.encoder, r.data, r.split.test) : bla::train::BrainCache{};
    head_before[r.subject] = (finetune ? c : cache).class_accuracy(r.split.test);
  }

  const std::int64_t params_encoder = count_parameters(*runs.front().encoder);
  // What the policy keeps: with the decoded class alone that is the class embedding only.
  const std::int64_t params_projector =
      !bla::policy::reads_tokens(brain_input) ? model->projector->class_embedding->weight.numel()
          : count_parameters(*model->projector);
  const std::int64_t params_lm = count_parameters(*model->lm);
  std::string subject_names;
  for (int s : subjects) subject_names += (subject_names.empty() ? "A0" : ", A0") + std::to_string(s);
  std::cout << subject_names << ": " << split.train.size() << " train, " << split.validation.size()
            << " validation, " << split.test.size() << " test trials (" << bla::eval::to_string(protocol)
            << "); " << mappings.train_mappings.size() << " train / " << mappings.held_out_mappings.size()
            << " held-out mappings\n"
            << "  encoder " << bla::train::display_name(arch) << " (" << params_encoder << " parameters"
            << (finetune ? ", fine-tuned" : ", frozen, tokens cached") << "), projector " << params_projector
            << ", LM " << lm_name << " (" << params_lm << " parameters); layout " << bla::actions::to_string(layout)
            << "; brain input " << bla::policy::to_string(brain_input) << std::endl;

  std::ofstream log(out / "log.csv");
  log << "epoch,train_loss,validation_exact,seconds\n";
  options.on_epoch = [&](int epoch, double loss, double val_exact, double seconds) {
    log << epoch << "," << loss << "," << val_exact << "," << seconds << "\n" << std::flush;
  };
  const auto train_start = std::chrono::steady_clock::now();
  const auto result =
      finetune ? bla::train::train_bla(model, runs.front().data, split, mappings, tokenizer, act_ids, layout, options)
               : bla::train::train_bla_cached(model, cache, split, mappings, tokenizer, act_ids, layout, options);
  const double train_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - train_start).count();

  // Test decisions per subject: the samples `bla eval` rebuilds from each subject's manifest.
  bla::train::ExampleBuilder builder(tokenizer, act_ids, layout);
  std::vector<bla::eval::Decision> decisions;
  std::map<int, bla::eval::MetricsReport> per_subject;
  std::map<int, double> head_after;
  for (auto& r : runs) {
    const auto samples = bla::eval::expand_test(r.split.test, mappings, test_per_trial, options.seed);
    std::vector<bla::eval::Decision> d;
    if (finetune) {
      d = bla::train::decide_bla(model, r.data, samples, builder, act_ids);
      head_after[r.subject] = bla::train::cache_brain_tokens(*r.encoder, r.data, r.split.test).class_accuracy(r.split.test);
    } else {
      d = bla::train::decide_bla_cached(model, cache, samples, builder, act_ids);
      head_after[r.subject] = cache.class_accuracy(r.split.test);
    }
    per_subject[r.subject] = bla::eval::compute_report(d);
    decisions.insert(decisions.end(), d.begin(), d.end());
  }
  const auto report = bla::eval::compute_report(decisions);

  json held_out_mappings = json::array(), held_phr = json::array(), train_phr = json::array();
  for (auto m : mappings.held_out_mappings) held_out_mappings.push_back(m);
  for (auto p : mappings.held_out_phrasings) held_phr.push_back(bla::actions::to_string(p));
  for (auto p : mappings.train_phrasings) train_phr.push_back(bla::actions::to_string(p));
  json epochs = json::array();
  for (const auto& e : result.epochs)
    epochs.push_back({{"epoch", e.epoch}, {"train_loss", e.train_loss}, {"validation_exact", e.validation_exact},
                      {"validation_token", e.validation_token}, {"seconds", e.seconds}});
  json subjects_json = json::array();
  for (auto& r : runs)
    subjects_json.push_back({{"subject", r.subject},
                             {"encoder", r.encoder_path},
                             {"head_accuracy_stage1", head_before[r.subject]},
                             {"head_accuracy_after", head_after[r.subject]},
                             {"test", bla::tools::report_json(per_subject[r.subject])}});
  json metrics = {{"subject", subjects.front()},
                  {"subjects", subjects},
                  {"protocol", bla::eval::to_string(protocol)},
                  {"seed", options.seed},
                  {"layout", bla::actions::to_string(layout)},
                  {"lm", lm_name},
                  {"lm_layers", model->lm->config().num_hidden_layers},
                  {"lm_hidden", model->lm->config().hidden_size},
                  {"brain_input", bla::policy::to_string(brain_input)},
                  {"targets", finetune ? "true" : options.follow_decoded ? "decoded" : "true"},
                  {"stage", finetune ? "2b (encoder fine-tuned)" : "2a (encoder frozen, cached tokens)"},
                  {"encoder", encoder_pattern},
                  {"arch", bla::train::to_string(arch)},
                  {"best_epoch", result.best_epoch},
                  {"train_windows_per_second", result.windows_per_second},
                  {"train_examples_per_second", result.windows_per_second},
                  {"seconds_per_epoch", result.seconds_per_epoch},
                  {"train_seconds", train_seconds},
                  {"samples_per_epoch", result.samples_per_epoch},
                  {"test_samples", decisions.size()},
                  {"epochs", epochs},
                  {"per_subject", subjects_json},
                  {"test", bla::tools::report_json(report)}};

  json phrasing_weights_json = json::object();
  for (const auto& [style, weight] : options.phrasing_weights) phrasing_weights_json[bla::actions::to_string(style)] = weight;
  // What `bla eval` needs to rebuild the split and the test samples exactly (per subject).
  const auto training_json = [&](const SubjectRun& r) {
    // `bla eval` rebuilds the split from "data" (a folder); a run on files names them
    // instead, and eval then asks for --data.
    const auto absolute = bla::common::absolute_path;
    return json{{"data", absolute(files.dir)},
                {"train_file", absolute(files.train_file)},
                {"test_file", absolute(files.test_file)},
                {"subject", r.subject},
                {"subjects", subjects},
                {"protocol", bla::eval::to_string(protocol)},
                {"seed", options.seed},
                {"validation_fraction", validation_fraction},
                {"test_fraction", test_fraction},
                {"held_out_mapping_fraction", held_out_fraction},
                {"held_out_mappings", held_out_mappings},
                {"held_out_phrasings", held_phr},
                {"train_phrasings", train_phr},
                {"per_trial", options.per_trial},
                {"test_per_trial", test_per_trial},
                {"test_seed", options.seed},
                {"epochs", options.epochs},
                {"best_epoch", result.best_epoch},
                {"batch", options.batch},
                {"lr", options.lr},
                {"distractor_rate", options.distractor_rate},
                {"phrasing_weights", phrasing_weights_json},
                {"adapt_phrasing_weights", options.adapt_phrasing_weights},
                {"lm", lm_name},
                {"brain_input", bla::policy::to_string(brain_input)},
                {"encoder", bla::common::absolute_path(r.encoder_path)},
                {"encoder_arch", bla::train::to_string(arch)},
                {"metrics", bla::tools::report_json(per_subject[r.subject])}};
  };
  bla::policy::BlaManifest manifest;
  manifest.layout = layout;
  // The live policy renders mappings in a style the model was trained on: the paper's if it can.
  manifest.phrasing = mappings.train_phrasings.front();
  for (auto p : mappings.train_phrasings)
    if (p == bla::actions::Phrasing::Paper) manifest.phrasing = p;

  if (!writer) {
    fs::remove_all(out);
    return 0;
  }
  if (several) {
    bla::train::export_bla_language_part(model, out.string(), "lm", "projector.safetensors", tokenizer_path, lm_dtype);
    for (auto& r : runs) {
      auto m = manifest;
      m.lm = "../lm";
      m.projector = "../projector.safetensors";
      m.training_json = training_json(r).dump();
      bla::train::export_bla_subject(*r.encoder, model, (out / ("A0" + std::to_string(r.subject))).string(), m);
    }
  } else {
    manifest.training_json = training_json(runs.front()).dump();
    bla::train::export_bla(model, out.string(), tokenizer_path, manifest, lm_dtype);
  }
  bla::tools::write_json_file(metrics, (out / "metrics.json").string());
  if (args.has("json")) bla::tools::write_json_file(metrics, args.get("json"));
  if (bla::tools::plots_available()) {
    const auto& r = report;
    bla::tools::write_bar_chart(
        (out / "accuracy.png").string(), "BLA " + subject_names + " test (" + bla::eval::to_string(protocol) + ")",
        "accuracy", {"overall", "held-out mappings", "held-out phrasings", "seen"},
        {{"exact", {r.overall.exact_accuracy, r.held_out_mappings.exact_accuracy, r.held_out_phrasings.exact_accuracy,
                    r.seen.exact_accuracy}},
         {"fidelity (decoded)", {r.overall.fidelity_decoded, r.held_out_mappings.fidelity_decoded,
                                 r.held_out_phrasings.fidelity_decoded, r.seen.fidelity_decoded}},
         {"class", {r.overall.class_accuracy, r.held_out_mappings.class_accuracy, r.held_out_phrasings.class_accuracy,
                    r.seen.class_accuracy}}},
        {{"exact chance (1/7)", 1.0 / 7.0}, {"class chance", 0.25}});
  }

  // The model card.
  std::ofstream card(out / "README.md");
  card << "# BLA " << (oracle ? "oracle-class diagnostic" : "policy") << ", " << (several ? "subjects " : "subject ")
       << subject_names << "\n\n";
  if (oracle)
    card << "**Diagnostic, not a policy.** The LM read a learned embedding of each trial's TRUE class in place of "
         << "the EEG (`--oracle-class`): these figures measure the instruction routing alone. The runtime refuses "
         << "this folder (`bla.json` says `\"brain_input\": \"oracle_class\"`).\n\n";
  card << "Brain encoder -> projector -> Qwen3 LM, trained on the three action tokens (loss on those only, "
       << "among the three ACT ids), exported in the runtime's folder format (`bla.json`, `encoder/`, `lm/`, "
       << "`projector.safetensors`"
       << (several ? "; one LM and projector in this folder, each subject's encoder and manifest in `A0<s>/`" : "")
       << ").\n\n"
       << "The LM reads at the brain positions: "
       << (brain_input == bla::policy::BrainInput::Tokens ? "the projected brain tokens (5 x 128)."
           : brain_input == bla::policy::BrainInput::TokensAndProbabilities
               ? "the projected brain tokens (5 x 128), each plus a learned embedding of the encoder head's four "
                 "class probabilities."
           : brain_input == bla::policy::BrainInput::TokensAndDecodedClass
               ? "the projected brain tokens (5 x 128), each plus a learned embedding of the encoder head's decoded "
                 "class (the argmax of its four probabilities, as a one-hot row)."
           : brain_input == bla::policy::BrainInput::DecodedClass
               ? "a learned embedding of the encoder head's decoded class (the argmax of its four probabilities) at "
                 "each of the 5 brain positions; the tokens are not read, so the LM routes the encoder's decision."
               : "the learned embedding of the true class (diagnostic).")
       << "\n\nTrained " << utc_now() << " with\n\n```\n" << command_line(argc, argv) << "\n```\n\n"
       << "| | |\n|---|---|\n"
       << "| data | `" << bla::tools::describe(files) << "`, " << subject_names << " |\n"
       << "| protocol | " << bla::eval::to_string(protocol) << " (" << split.train.size() << " train, "
       << split.validation.size() << " validation, " << split.test.size() << " test trials) |\n"
       << "| seed | " << options.seed << " |\n"
       << "| encoder | " << bla::train::display_name(arch) << ", " << params_encoder << " parameters"
       << (several ? " each" : "") << ", from `" << encoder_pattern << "`; "
       << (finetune ? "fine-tuned jointly, head in the loss" : "frozen (stage 2a, tokens cached once per trial)")
       << " |\n"
       << "| projector | " << params_projector << " parameters |\n"
       << "| LM | " << lm_name << ", " << params_lm << " parameters (hidden " << model->lm->config().hidden_size
       << ", " << model->lm->config().num_hidden_layers << " layers, vocabulary " << model->lm->config().vocab_size
       << "), exported as " << bla::io::to_string(lm_dtype) << " |\n"
       << "| prompt layout | " << bla::actions::to_string(layout) << "; live phrasing "
       << bla::actions::to_string(manifest.phrasing) << " |\n"
       << "| mappings | " << mappings.train_mappings.size() << " trained, " << mappings.held_out_mappings.size()
       << " held out |\n"
       << "| phrasings | trained: " << train_phr.dump() << "; held out: " << held_phr.dump() << " |\n"
       << "| training | " << options.epochs << " epochs (selected: " << result.best_epoch << "), batch "
       << options.batch << ", AdamW peak lr " << options.lr << ", " << options.per_trial << " pairs per trial ("
       << result.samples_per_epoch << " examples an epoch), "
       << (brain_input == bla::policy::BrainInput::TokensAndProbabilities
               ? "logits temperature in [1, " + fixed(options.max_temperature, 1) + "]"
               : std::string("no logits temperature (the LM does not read the probabilities themselves)"))
       << "; " << (options.distractor_rate > 0
                      ? "distractor words at " + fixed(options.distractor_rate, 2) + " of the word gaps of training instructions"
                      : std::string("no distractor words"))
       << "; styles drawn "
       << (options.adapt_phrasing_weights
               ? std::string("after the first epoch in proportion to 0.1 + each style's routing error on validation")
               : std::string("uniformly"))
       << (options.phrasing_weights.empty() ? std::string() : " with weights " + phrasing_weights_json.dump())
       << "; training targets: the action of the "
       << (!finetune && options.follow_decoded ? "encoder's decoded class" : "true class") << "; "
       << fixed(train_seconds, 0) << " s in all, " << fixed(result.windows_per_second, 0)
       << " examples/s on " << options.threads << " thread(s) |\n\n"
       << "Held-out test (" << decisions.size() << " examples, " << test_per_trial
       << " per test trial). Chance: class 0.25; exact 1/7 = 0.143 for the action of a random mapping; "
       << "the token floor is the per-token accuracy of always answering ACT_1.\n\n"
       << "| subset | n | class acc | exact acc | token acc | token floor | fidelity (decoded) | fidelity (true) |\n"
       << "|---|---|---|---|---|---|---|---|\n";
  const std::pair<const char*, const bla::eval::Metrics*> rows[] = {{"overall", &report.overall},
                                                                    {"held-out mappings", &report.held_out_mappings},
                                                                    {"held-out phrasings", &report.held_out_phrasings},
                                                                    {"seen", &report.seen}};
  for (const auto& [name, m] : rows)
    card << "| " << name << " | " << m->n << " | " << fixed(m->class_accuracy) << " | " << fixed(m->exact_accuracy)
         << " | " << fixed(m->token_accuracy) << " | " << fixed(m->token_floor) << " | "
         << fixed(m->fidelity_decoded) << " | " << fixed(m->fidelity_true) << " |\n";
  card << "\nPer subject (all test samples of its session-E trials; encoder head before and after stage 2):\n\n"
       << "| subject | head stage 1 | head after | exact | exact / head | fidelity (decoded) | held-out mappings fidelity "
          "| held-out phrasings fidelity | token | token floor |\n"
       << "|---|---|---|---|---|---|---|---|---|---|\n";
  for (auto& r : runs) {
    const auto& m = per_subject[r.subject];
    card << "| A0" << r.subject << " | " << fixed(head_before[r.subject]) << " | " << fixed(head_after[r.subject])
         << " | " << fixed(m.overall.exact_accuracy) << " | "
         << fixed(head_after[r.subject] > 0 ? m.overall.exact_accuracy / head_after[r.subject] : 0) << " | "
         << fixed(m.overall.fidelity_decoded) << " | " << fixed(m.held_out_mappings.fidelity_decoded) << " | "
         << fixed(m.held_out_phrasings.fidelity_decoded) << " | " << fixed(m.overall.token_accuracy) << " | "
         << fixed(m.overall.token_floor) << " |\n";
  }
  card << "\nPer-epoch training loss and validation exact accuracy are in `log.csv`; every figure, with "
       << "the confusion matrices, in `metrics.json`.\n";

  for (auto& r : runs) {
    const auto& m = per_subject[r.subject];
    std::cout << "A0" << r.subject << ": head " << fixed(head_after[r.subject]) << ", exact "
              << fixed(m.overall.exact_accuracy) << ", fidelity " << fixed(m.overall.fidelity_decoded)
              << " (held-out mappings " << fixed(m.held_out_mappings.fidelity_decoded) << ", phrasings "
              << fixed(m.held_out_phrasings.fidelity_decoded) << "), token " << fixed(m.overall.token_accuracy)
              << " (floor " << fixed(m.overall.token_floor) << ")\n";
  }
  std::cout << "test (" << decisions.size() << " examples): class " << fixed(report.overall.class_accuracy)
            << ", exact " << fixed(report.overall.exact_accuracy) << " (held-out mappings "
            << fixed(report.held_out_mappings.exact_accuracy) << ", held-out phrasings "
            << fixed(report.held_out_phrasings.exact_accuracy) << "), token " << fixed(report.overall.token_accuracy)
            << " (floor " << fixed(report.overall.token_floor) << "), fidelity decoded "
            << fixed(report.overall.fidelity_decoded) << " (held-out mappings "
            << fixed(report.held_out_mappings.fidelity_decoded) << ", held-out phrasings "
            << fixed(report.held_out_phrasings.fidelity_decoded) << ")\n"
            << "selected epoch " << result.best_epoch << ", " << fixed(train_seconds, 0) << " s training, "
            << fixed(result.windows_per_second, 0) << " examples/s\nwrote " << out.string() << std::endl;
  return 0;
}

#endif  // BLA_HAVE_TORCH
