// `bla train-bla`: stage 2 (brain encoder + projector + Qwen3 fine-tuned jointly on the three
// action tokens) for one subject, on the same trial split as stage 1, with held-out mappings
// and phrasings; writes the metrics and the runtime folder the BLA policy loads.
#ifdef BLA_HAVE_TORCH

#include <torch/torch.h>
#include <unistd.h>

#include <ctime>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bla_drone/lm/config.h"
#include "bla_drone/lm/safetensors.h"
#include "bla_drone/train/bla_trainer.h"
#include "cli.h"
#include "train_cli.h"
#include "eval_report.h"
#include "plots.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {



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
            "stage 2: fine-tune encoder + projector + Qwen3 on the action tokens, export the policy") {
  bla::tools::ArgParser args(
      "train-bla",
      "Fine-tunes a stage-1 brain encoder, the projector and a Qwen3 LM jointly on the three\n"
      "action tokens (loss on those only; AdamW, seeded) for one subject. The trials are split\n"
      "exactly as train-encoder splits them (same protocol, fractions and seed: the held-out\n"
      "trials are the same in both stages); a share of the 840 mappings and whole phrasing\n"
      "styles never appear in training. Each training trial is shown with --per-trial\n"
      "(mapping, phrasing) pairs, drawn afresh every epoch; the epoch is selected by exact\n"
      "accuracy on the validation trials. Test metrics: class, exact and per-token accuracy\n"
      "(with the floor of always answering ACT_1), mapping fidelity, overall and on held-out\n"
      "mappings / phrasings / seen ones.\n"
      "Writes into OUT: the runtime folder (bla.json, encoder/, lm/, projector.safetensors) that\n"
      "the BLA policy loads, README.md (the model card), metrics.json and log.csv.");
  args.option("data", "DIR", "folder with A0<s>T/E.gdf (or .mat) and true_labels/", "", true)
      .option("subject", "N", "subject 1..9", "1")
      .option("encoder", "CKPT",
              "stage-1 encoder: a train-encoder EEG-Inception model folder, or encoder.safetensors", "", true)
      .option("arch", "NAME", "family of the encoder (only inception exports to the runtime)", "inception")
      .option("lm", "tiny|DIR", "tiny (a new qwen3_tiny) or a Hugging Face Qwen3 checkpoint folder", "tiny")
      .option("tokenizer", "FILE",
              "tokenizer.json (default: the tiny tokenizer for --lm tiny, DIR/tokenizer.json otherwise)")
      .option("layout", "instruction_first|paper", "where the brain tokens sit in the prompt", "instruction_first")
      .option("protocol", "session|pooled", "how trials are split (as in stage 1)", "session")
      .option("epochs", "N", "training epochs", "30")
      .option("batch", "N", "batch size", "16")
      .option("lr", "X", "AdamW learning rate", "1e-3")
      .option("seed", "N", "seed of the splits, the initialisation and the shuffles (as in stage 1)", "2025")
      .option("per-trial", "N", "training (mapping, phrasing) pairs per trial and epoch", "8")
      .option("test-per-trial", "N", "test pairs per test trial (at least half held out)", "8")
      .option("held-out-mappings", "F", "fraction of the 840 mappings never trained on (>= 0.1)", "0.1")
      .option("held-out-phrasings", "LIST", "phrasing styles never trained on, comma-separated, or none", "verbose")
      .option("validation", "F", "fraction of training trials held out for model selection", "0.1")
      .option("test-fraction", "F", "pooled protocol: fraction of trials for the test", "0.1")
      .option("threads", "N", "LibTorch threads", "2")
      .option("lm-dtype", "bf16|f32", "dtype of the exported LM weights", "bf16")
      .option("out", "DIR", "output folder (becomes the runtime folder)", "", true)
      .option("json", "FILE", "also write metrics.json here")
      .flag("quiet", "no progress bar");
  bla::tools::add_distributed_options(args);
  if (!args.parse(argc, argv)) return 0;

  const int subject = static_cast<int>(args.get_int("subject"));
  if (subject < 1 || subject > 9) throw bla::tools::UsageError("--subject must be 1..9");
  bla::eval::Protocol protocol;
  bla::actions::PromptLayout layout;
  bla::train::EncoderArch arch;
  try {
    protocol = bla::eval::protocol_from_string(args.get("protocol"));
    layout = bla::actions::prompt_layout_from_string(args.get("layout"));
    arch = bla::train::encoder_arch_from_string(args.get("arch"));
  } catch (const std::invalid_argument& e) {
    throw bla::tools::UsageError(e.what());
  }
  bla::lm::DType lm_dtype;
  if (args.get("lm-dtype") == "bf16")
    lm_dtype = bla::lm::DType::BF16;
  else if (args.get("lm-dtype") == "f32")
    lm_dtype = bla::lm::DType::F32;
  else
    throw bla::tools::UsageError("--lm-dtype must be bf16 or f32");
  bla::train::BlaTrainOptions options;
  options.epochs = static_cast<int>(args.get_int("epochs"));
  options.batch = static_cast<int>(args.get_int("batch"));
  options.lr = args.get_double("lr");
  options.seed = static_cast<std::uint64_t>(args.get_int("seed"));
  options.threads = static_cast<int>(args.get_int("threads"));
  options.per_trial = static_cast<int>(args.get_int("per-trial"));
  options.progress = !args.has("quiet");
  const int test_per_trial = static_cast<int>(args.get_int("test-per-trial"));
  if (options.epochs < 1 || options.batch < 1 || !(options.lr > 0) || options.per_trial < 1 || test_per_trial < 1 ||
      options.threads < 1)
    throw bla::tools::UsageError("--epochs, --batch, --lr, --per-trial, --test-per-trial and --threads must be positive");
  const double validation_fraction = args.get_double("validation");
  const double test_fraction = args.get_double("test-fraction");
  const double held_out_fraction = args.get_double("held-out-mappings");
  const auto held_out_phrasings = parse_phrasings(args.get("held-out-phrasings"));
  const std::string lm_name = args.get("lm");
  const std::string tokenizer_path = args.has("tokenizer") ? args.get("tokenizer")
                                     : lm_name == "tiny"   ? std::string(BLA_MODELS_DIR) + "/tiny_tokenizer/tokenizer.json"
                                                           : (fs::path(lm_name) / "tokenizer.json").string();
  const std::string encoder_path = args.get("encoder");

  const bla::train::DistributedOptions dist = bla::tools::distributed_options(args);

  // Everything that can be wrong with the inputs is checked before the (long) training.
  if (!fs::is_regular_file(tokenizer_path)) throw std::invalid_argument(tokenizer_path + ": no such tokenizer file");
  const auto tokenizer = bla::lm::Tokenizer::from_file(tokenizer_path);
  const bla::policy::BlaManifest defaults;
  const auto act_ids = bla::train::act_token_ids(tokenizer, tokenizer_path, defaults.act_tokens);
  bla::train::check_stage1_split(encoder_path, protocol, subject, options.seed);
  auto encoder = bla::train::load_stage1_encoder(encoder_path, arch);
  if (!bla::train::inception_network(*encoder))
    throw bla::tools::UsageError(std::string("--arch ") + bla::train::to_string(arch) +
                                 ": the runtime folder needs an EEG-Inception encoder (--arch inception)");
  auto data = bla::train::load_subject(args.get("data"), subject);
  // The stage-1 encoder's input preprocessing (band-pass, spatial transform, each session
  // re-centred on its own unlabelled windows): what the runtime encoder sees.
  const auto& enc_config = (*bla::train::inception_network(*encoder))->config();
  bla::train::apply_encoder_inputs(data, enc_config);
  const auto split = bla::eval::split_trials(data.trials, protocol, validation_fraction, test_fraction, options.seed);
  const auto mappings = bla::eval::split_mappings(held_out_fraction, held_out_phrasings, options.seed);
  auto lm = bla::train::make_bla_lm(lm_name, tokenizer, act_ids, options.seed);
  bla::train::BlaModel model(encoder, lm);

  bla::train::DataParallel parallel(dist);
  const bool writer = dist.rank == 0;
  options.parallel = parallel.active() ? &parallel : nullptr;
  options.progress = options.progress && writer;
  // Ranks other than 0 compute the same run and write nothing that stays.
  const fs::path out = writer ? fs::path(args.get("out"))
                              : fs::temp_directory_path() /
                                    ("bla_rank" + std::to_string(dist.rank) + "_" + std::to_string(::getpid()));
  fs::create_directories(out);

  const std::int64_t params_encoder = count_parameters(*encoder);
  const std::int64_t params_projector = count_parameters(*model->projector);
  const std::int64_t params_lm = count_parameters(*model->lm);
  std::cout << "A0" << subject << ": " << split.train.size() << " train, " << split.validation.size()
            << " validation, " << split.test.size() << " test trials (" << bla::eval::to_string(protocol)
            << "); " << mappings.train_mappings.size() << " train / " << mappings.held_out_mappings.size()
            << " held-out mappings\n"
            << "  encoder " << bla::train::display_name(arch) << " (" << params_encoder << " parameters), projector "
            << params_projector << ", LM " << lm_name << " (" << params_lm << " parameters); layout "
            << bla::actions::to_string(layout) << std::endl;

  std::ofstream log(out / "log.csv");
  log << "epoch,train_loss,validation_exact,seconds\n";
  options.on_epoch = [&](int epoch, double loss, double val_exact, double seconds) {
    log << epoch << "," << loss << "," << val_exact << "," << seconds << "\n" << std::flush;
  };
  const auto result =
      bla::train::train_bla(model, data, split, mappings, tokenizer, act_ids, layout, options);
  const auto decisions = bla::train::evaluate_bla(model, data, split.test, mappings, tokenizer, act_ids, layout,
                                                  test_per_trial, options.seed);
  const auto report = bla::eval::compute_report(decisions);

  json held_out_mappings = json::array(), held_phr = json::array(), train_phr = json::array();
  for (auto m : mappings.held_out_mappings) held_out_mappings.push_back(m);
  for (auto p : mappings.held_out_phrasings) held_phr.push_back(bla::actions::to_string(p));
  for (auto p : mappings.train_phrasings) train_phr.push_back(bla::actions::to_string(p));
  json epochs = json::array();
  for (const auto& e : result.epochs)
    epochs.push_back({{"epoch", e.epoch}, {"train_loss", e.train_loss}, {"validation_exact", e.validation_exact},
                      {"validation_token", e.validation_token}, {"seconds", e.seconds}});
  json metrics = {{"subject", subject},
                  {"protocol", bla::eval::to_string(protocol)},
                  {"seed", options.seed},
                  {"layout", bla::actions::to_string(layout)},
                  {"lm", lm_name},
                  {"encoder", encoder_path},
                  {"arch", bla::train::to_string(arch)},
                  {"best_epoch", result.best_epoch},
                  {"train_windows_per_second", result.windows_per_second},
                  {"seconds_per_epoch", result.seconds_per_epoch},
                  {"samples_per_epoch", result.samples_per_epoch},
                  {"test_samples", decisions.size()},
                  {"epochs", epochs},
                  {"test", bla::tools::report_json(report)}};

  // What `bla eval` needs to rebuild the split and the test samples exactly.
  json training = {{"data", fs::absolute(args.get("data")).lexically_normal().string()},
                   {"subject", subject},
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
                   {"lm", lm_name},
                   {"encoder", fs::absolute(encoder_path).lexically_normal().string()},
                   {"encoder_arch", bla::train::to_string(arch)},
                   {"metrics", bla::tools::report_json(report)}};
  bla::policy::BlaManifest manifest;
  manifest.layout = layout;
  // The live policy renders mappings in a style the model was trained on: the paper's if it can.
  manifest.phrasing = mappings.train_phrasings.front();
  for (auto p : mappings.train_phrasings)
    if (p == bla::actions::Phrasing::Paper) manifest.phrasing = p;
  manifest.training_json = training.dump();

  if (!writer) {
    fs::remove_all(out);
    return 0;
  }
  bla::train::export_bla(model, out.string(), tokenizer_path, manifest, lm_dtype);
  bla::tools::write_json_file(metrics, (out / "metrics.json").string());
  if (args.has("json")) bla::tools::write_json_file(metrics, args.get("json"));
  if (bla::tools::plots_available()) {
    const auto& r = report;
    bla::tools::write_bar_chart(
        (out / "accuracy.png").string(), "BLA A0" + std::to_string(subject) + " test (" + bla::eval::to_string(protocol) + ")",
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
  card << "# BLA policy, subject A0" << subject << "\n\n"
       << "Brain encoder -> projector -> Qwen3 LM fine-tuned jointly on the three action tokens "
       << "(loss on those only), exported in the runtime's folder format (`bla.json`, `encoder/`, `lm/`, "
       << "`projector.safetensors`).\n\n"
       << "Trained " << utc_now() << " with\n\n```\n" << command_line(argc, argv) << "\n```\n\n"
       << "| | |\n|---|---|\n"
       << "| data | `" << args.get("data") << "`, subject A0" << subject << " |\n"
       << "| protocol | " << bla::eval::to_string(protocol) << " (" << split.train.size() << " train, "
       << split.validation.size() << " validation, " << split.test.size() << " test trials) |\n"
       << "| seed | " << options.seed << " |\n"
       << "| encoder | " << bla::train::display_name(arch) << ", " << params_encoder << " parameters, from `"
       << encoder_path << "` |\n"
       << "| projector | " << params_projector << " parameters |\n"
       << "| LM | " << lm_name << ", " << params_lm << " parameters (hidden " << model->lm->config().hidden_size
       << ", " << model->lm->config().num_hidden_layers << " layers, vocabulary " << model->lm->config().vocab_size
       << "), exported as " << bla::lm::to_string(lm_dtype) << " |\n"
       << "| prompt layout | " << bla::actions::to_string(layout) << "; live phrasing "
       << bla::actions::to_string(manifest.phrasing) << " |\n"
       << "| mappings | " << mappings.train_mappings.size() << " trained, " << mappings.held_out_mappings.size()
       << " held out |\n"
       << "| phrasings | trained: " << train_phr.dump() << "; held out: " << held_phr.dump() << " |\n"
       << "| training | " << options.epochs << " epochs (selected: " << result.best_epoch << "), batch "
       << options.batch << ", AdamW lr " << options.lr << ", " << options.per_trial << " pairs per trial ("
       << result.samples_per_epoch << " examples an epoch), " << fixed(result.seconds_per_epoch, 1) << " s an epoch on "
       << options.threads << " thread(s) |\n\n"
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
  card << "\nPer-epoch training loss and validation exact accuracy are in `log.csv`; every figure, with "
       << "the confusion matrices, in `metrics.json`.\n";

  std::cout << "test (" << decisions.size() << " examples): class " << fixed(report.overall.class_accuracy)
            << ", exact " << fixed(report.overall.exact_accuracy) << " (held-out mappings "
            << fixed(report.held_out_mappings.exact_accuracy) << ", held-out phrasings "
            << fixed(report.held_out_phrasings.exact_accuracy) << "), token " << fixed(report.overall.token_accuracy)
            << " (floor " << fixed(report.overall.token_floor) << "), fidelity decoded "
            << fixed(report.overall.fidelity_decoded) << "\n"
            << "selected epoch " << result.best_epoch << ", " << fixed(result.seconds_per_epoch, 1) << " s/epoch, "
            << fixed(result.windows_per_second, 0) << " examples/s\nwrote " << out.string() << std::endl;
  return 0;
}

#endif  // BLA_HAVE_TORCH
