// `bla eval`: held-out evaluation of an exported BLA model with the runtime (the code the
// live policy runs), on the split the model was trained with, beside the paper's figures.
#include <chrono>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <map>
#include <optional>
#include <set>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <fstream>

#include "bla_drone/actions/instruction.h"
#include "bla_drone/eeg/dataset.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/eval/evaluation.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/policy/policy_eval.h"
#include "support/cli.h"
#include "support/eval_report.h"

using nlohmann::json;
namespace fs = std::filesystem;

namespace {

// The published figures (shared/reference/bla_paper.md), measured with the leaky protocol:
// every window expanded into all 840 instructions before a random 90/10 split.
struct PaperFigure {
  const char* metric;
  double value;
  const char* note;
};
const PaperFigure kPaper[] = {
    {"class_accuracy", 0.627, "EEG-Inception pretraining, mean of 9 subjects, pooled windows"},
    {"token_accuracy", 0.904, "BLA per-token, mean of subjects 1/3/7/8, leaky pooled split"},
};


void print_row(const std::string& name, const bla::eval::Metrics& m) {
  std::cout << std::left << std::setw(20) << name << std::right << std::setw(6) << m.n << std::fixed
            << std::setprecision(3) << std::setw(9) << m.class_accuracy << std::setw(9) << m.exact_accuracy
            << std::setw(9) << m.token_accuracy << std::setw(9) << m.token_floor << std::setw(10)
            << m.fidelity_decoded << std::setw(10) << m.fidelity_true << "\n";
}

}  // namespace

BLA_COMMAND(run_eval, "eval", "held-out evaluation of a BLA model folder with the runtime, beside the paper") {
  bla::tools::ArgParser args(
      "eval",
      "Evaluates an exported BLA model folder (bla train-bla --out) with the inference runtime on\n"
      "the test trials of the split it was trained with (rebuilt from bla.json: protocol, seed,\n"
      "held-out mappings and phrasings). Each test trial is shown with --per-trial mappings, at\n"
      "least half of them held out from training. Prints 4-class, exact 3-token and per-token\n"
      "accuracy (next to the 0.714 floor of always answering ACT_1) and mapping fidelity, overall\n"
      "and on held-out mappings / phrasings, beside the paper's figures.");
  args.option("model", "DIR", "BLA model folder (bla.json, encoder/, lm/, projector.safetensors)", "", true)
      .option("data", "DIR", "data folder with A0<s>T/E (default: the one in bla.json), or synthetic[:SEED]: the\n"
                             "sessions generated in memory as eeg_replay's synthetic sources are (seed 2025)")
      .option("subject", "N", "subject (default: the model's)")
      .option("per-trial", "K", "test samples per trial (default: the model's test_per_trial)")
      .option("format", "f32|bf16|q8", "LM weight format", "f32")
      .option("threads", "N", "threads of the encoder and the LM", "1")
      .flag("restrict", "decode only the four token sequences of each sample's mapping")
      .option("mapping", "TEXT|INDEX",
              "decide every test trial with this one mapping (an instruction or 0..839) instead of\n"
              "--per-trial drawn ones; rendered as the live policy renders it (the model's phrasing)")
      .option("phrasing", "STYLE", "with --mapping: render it in this style (" + bla::actions::phrasing_names() + ")")
      .option("instruction", "TEXT", "decide every test trial with this exact instruction text (its mapping is\n"
                                     "parsed from it; counted as a held-out phrasing)")
      .option("alignment", "session|trained",
              "input alignment of the encoder: re-centred on each session's own trials, or the\n"
              "training session's reference (what a live encoder without a running mean uses)", "session")
      .option("decisions", "FILE", "write every decision as CSV (session, trial, classes, tokens, action)")
      .option("json", "FILE", "write the report (with confusion matrices) as JSON");
  if (!args.parse(argc, argv)) return 0;
  const int threads = static_cast<int>(args.get_int("threads"));
  if (threads < 1 || threads > 256) throw bla::tools::UsageError("--threads must be in 1..256");
  bla::lm::WeightFormat format;
  try {
    format = bla::lm::weight_format_from_string(args.get("format"));
  } catch (const std::exception& e) {
    throw bla::tools::UsageError(e.what());
  }
  const std::string dir = args.get("model");
  const auto start = std::chrono::steady_clock::now();
  bla::policy::PolicyOptions po;
  po.format = format;
  po.threads = threads;
  po.restrict_to_mapping = args.has("restrict");
  auto policy = bla::policy::BlaPolicy::load(dir, po);
  auto encoder = bla::policy::load_encoder(dir, threads);
  auto split = bla::policy::read_training_split(policy.manifest(), (fs::path(dir) / "bla.json").string());
  const std::string data_dir = args.has("data") ? args.get("data") : split.data;
  if (data_dir.empty()) throw bla::tools::UsageError("bla.json names no data folder: give --data DIR");
  if (args.has("subject")) {
    const long s = args.get_int("subject");
    if (s < 1 || s > 9) throw bla::tools::UsageError("--subject must be in 1..9");
    split.subject = static_cast<int>(s);
  }
  if (args.has("per-trial")) {
    const long k = args.get_int("per-trial");
    if (k < 1 || k > 840) throw bla::tools::UsageError("--per-trial must be in 1..840");
    split.test_per_trial = static_cast<int>(k);
  }

  const std::string alignment = args.get("alignment");
  if (alignment != "session" && alignment != "trained")
    throw bla::tools::UsageError("--alignment must be session or trained");
  if (args.has("instruction") && (args.has("mapping") || args.has("phrasing")))
    throw bla::tools::UsageError("--instruction gives the mapping and its phrasing: no --mapping or --phrasing with it");
  if (args.has("phrasing") && !args.has("mapping"))
    throw bla::tools::UsageError("--phrasing needs --mapping (the drawn test samples have their own phrasings)");
  std::optional<bla::actions::Mapping> fixed_mapping;
  std::optional<bla::actions::Phrasing> fixed_phrasing;
  std::string fixed_instruction;
  if (args.has("mapping")) {
    const std::string text = args.get("mapping");
    if (!text.empty() && text.find_first_not_of("0123456789") == std::string::npos) {
      const long index = std::stol(text);
      if (index < 0 || index >= bla::actions::kNumMappings)
        throw bla::tools::UsageError("--mapping index must be in 0..839");
      fixed_mapping = bla::actions::mapping_at(static_cast<std::uint16_t>(index));
    } else {
      const auto parsed = bla::actions::parse_instruction(text);
      if (!parsed.ok()) throw bla::tools::UsageError("--mapping \"" + text + "\": " + parsed.error);
      fixed_mapping = *parsed.mapping;
    }
    try {
      fixed_phrasing = args.has("phrasing") ? bla::actions::phrasing_from_string(args.get("phrasing"))
                                            : policy.manifest().phrasing;
    } catch (const std::invalid_argument& e) {
      throw bla::tools::UsageError(std::string("--phrasing: ") + e.what());
    }
  }
  if (args.has("instruction")) {
    fixed_instruction = args.get("instruction");
    const auto parsed = bla::actions::parse_instruction(fixed_instruction);
    if (!parsed.ok()) throw bla::tools::UsageError("--instruction \"" + fixed_instruction + "\": " + parsed.error);
    fixed_mapping = *parsed.mapping;
  }

  // Every labelled trial of both sessions; the test trials are encoded once each.
  std::vector<bla::eeg::SessionWindows> sessions;
  std::vector<bla::eval::TrialId> trials;
  const bool synthetic = data_dir == "synthetic" || data_dir.rfind("synthetic:", 0) == 0;
  for (char session : {'T', 'E'}) {
    if (synthetic) {
      // The generator of eeg_replay's synthetic:A0<s><T|E> sources, unquantised (a GDF file
      // stores int16), so live decisions on a synthetic replay can be compared one for one.
      bla::eeg::SyntheticOptions so;
      so.seed = data_dir == "synthetic" ? 2025 : std::stoull(data_dir.substr(10));
      if (split.subject == 4 && session == 'T') so.n_eog_runs = 1;
      std::vector<int> labels;
      const auto rec = bla::eeg::synthesize_session(split.subject, session, so, &labels);
      sessions.push_back(bla::eeg::session_windows(rec, split.subject, session, session == 'E' ? labels : std::vector<int>{},
                                                   rec.source));
    } else {
      sessions.push_back(bla::eeg::load_session_windows(data_dir, split.subject, session));
    }
    const auto& s = sessions.back();
    for (std::size_t i = 0; i < s.windows.size(); ++i)
      trials.push_back({split.subject, session, s.trial_index[i], s.labels[i]});
  }
  const auto rebuilt = bla::policy::rebuild_split(split, trials);
  std::vector<bla::eval::Sample> samples;
  if (fixed_mapping) {
    // One sample per test trial, all with the same instruction: what the live policy decides.
    const auto index = bla::actions::mapping_index(*fixed_mapping);
    for (const auto& t : rebuilt.trials.test) {
      bla::eval::Sample s;
      s.trial = t;
      s.mapping = index;
      s.phrasing = fixed_phrasing.value_or(policy.manifest().phrasing);
      s.phrasing_seed = 0;  // as BlaPolicy::set_mapping renders it
      s.target = bla::actions::action_tokens((*fixed_mapping)[static_cast<std::size_t>(t.label)]);
      s.held_out_mapping = rebuilt.mappings.is_held_out(index);
      s.held_out_phrasing = !fixed_instruction.empty() || rebuilt.mappings.is_held_out(s.phrasing);
      samples.push_back(s);
    }
  } else {
    samples = bla::eval::expand_test(rebuilt.trials.test, rebuilt.mappings, split.test_per_trial, split.seed);
  }
  const std::set<bla::eval::TrialId> test_set(rebuilt.trials.test.begin(), rebuilt.trials.test.end());
  std::map<bla::eval::TrialId, bla::policy::EncodedTrial> encoded;
  for (const auto& s : sessions) {
    // An encoder trained with input alignment is re-centred on each session's own trials
    // (no labels), as train-encoder evaluated it.
    if (encoder.config().has_input_alignment() && alignment == "session")
      encoder.set_session_reference(bla::encoder::session_reference(encoder.config(), s.windows));
    for (std::size_t i = 0; i < s.windows.size(); ++i) {
      const bla::eval::TrialId id{split.subject, s.session, s.trial_index[i], s.labels[i]};
      if (!test_set.count(id)) continue;
      const auto& w = s.windows[i];
      if (w.rows() != encoder.config().window_samples() || w.cols() != encoder.config().in_channels)
        throw std::runtime_error(s.path + ": windows are " + std::to_string(w.rows()) + " x " +
                                 std::to_string(w.cols()) + ", the encoder takes " +
                                 std::to_string(encoder.config().window_samples()) + " x " +
                                 std::to_string(encoder.config().in_channels));
      const auto r = encoder.encode(w.data());
      bla::policy::EncodedTrial e;
      e.tokens.assign(r.tokens.data(), r.tokens.data() + r.tokens.size());  // (5, 128) row-major
      e.probabilities.assign(r.probabilities.data(), r.probabilities.data() + r.probabilities.size());  // (4)
      e.decoded_class = r.predicted_class;
      encoded[id] = std::move(e);
    }
  }
  const auto decisions = bla::policy::decide_samples(policy, samples, encoded, fixed_instruction);
  if (args.has("decisions")) {
    std::ofstream csv(args.get("decisions"));
    if (!csv) throw std::runtime_error(args.get("decisions") + ": cannot write");
    std::map<bla::eval::TrialId, std::int64_t> window_end;
    for (const auto& s : sessions)
      for (std::size_t i = 0; i < s.windows.size(); ++i)
        window_end[{split.subject, s.session, s.trial_index[i], s.labels[i]}] = s.window_end_sample[i];
    csv << "session,trial,window_end_sample,true_class,decoded_class,mapping,tokens,action,matched_class,phrasing\n";
    for (std::size_t i = 0; i < samples.size(); ++i) {
      const auto& d = decisions[i];
      const auto action = bla::actions::action_from_tokens(d.predicted);
      int matched = -1;
      const auto m = bla::actions::mapping_at(d.mapping);
      for (int c = 0; c < bla::actions::kNumClasses; ++c)
        if (action && m[static_cast<std::size_t>(c)] == *action) matched = c;
      csv << samples[i].trial.session << "," << samples[i].trial.index << "," << window_end.at(samples[i].trial) << ","
          << d.true_class << ","
          << d.decoded_class << "," << d.mapping << "," << int(d.predicted[0]) << int(d.predicted[1])
          << int(d.predicted[2]) << "," << (action ? bla::actions::action_name(*action) : "unlisted") << ","
          << matched << ","
          << (fixed_instruction.empty() ? bla::actions::to_string(samples[i].phrasing) : "instruction") << "\n";
    }
  }
  const auto report = bla::eval::compute_report(decisions);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();

  const std::string protocol = bla::eval::to_string(split.protocol);
  std::cout << "BLA model " << dir << ": subject A0" << split.subject << ", protocol " << protocol << ", "
            << rebuilt.trials.test.size() << " test trials x " << split.test_per_trial << " samples, "
            << rebuilt.mappings.held_out_mappings.size() << " held-out mappings, held-out phrasings:";
  for (auto p : rebuilt.mappings.held_out_phrasings) std::cout << " " << bla::actions::to_string(p);
  std::cout << (po.restrict_to_mapping ? " (restricted decoding)" : "") << "\n";
  if (fixed_mapping)
    std::cout << "one instruction for every test trial: \""
              << (fixed_instruction.empty()
                      ? bla::actions::render_instruction(*fixed_mapping, *fixed_phrasing, 0)
                      : fixed_instruction)
              << "\"\n";
  std::cout << "encoder alignment: " << alignment << "\n\n";
  std::cout << std::left << std::setw(20) << "samples" << std::right << std::setw(6) << "n" << std::setw(9)
            << "class" << std::setw(9) << "exact" << std::setw(9) << "token" << std::setw(9) << "floor"
            << std::setw(10) << "fid(dec)" << std::setw(10) << "fid(true)" << "\n";
  print_row("all", report.overall);
  print_row("held-out mappings", report.held_out_mappings);
  print_row("held-out phrasings", report.held_out_phrasings);
  print_row("seen", report.seen);
  std::cout << "\nbeside the paper (its figures use a leaky pooled split, see README):\n";
  std::cout << "  4-class accuracy:  paper " << kPaper[0].value << "   ours " << report.overall.class_accuracy
            << " (" << protocol << ", test trials never trained on)\n";
  std::cout << "  per-token accuracy: paper " << kPaper[1].value << "   ours " << report.overall.token_accuracy
            << " (floor " << report.overall.token_floor << ", a policy that follows the decoded class: "
            << report.overall.expected_token_accuracy << ")\n";
  std::cout << "  exact 3-token accuracy (not reported by the paper): " << report.overall.exact_accuracy
            << "; on held-out mappings " << report.held_out_mappings.exact_accuracy << "\n";
  std::cout << std::setprecision(1) << "(" << decisions.size() << " decisions in " << seconds << " s)\n";

  if (args.has("json")) {
    json paper = json::array();
    for (const auto& f : kPaper) paper.push_back({{"metric", f.metric}, {"value", f.value}, {"note", f.note}});
    json held;
    for (auto p : rebuilt.mappings.held_out_phrasings) held.push_back(bla::actions::to_string(p));
    bla::tools::write_json_file(
        {{"model", dir},
         {"data", data_dir},
         {"subject", split.subject},
         {"protocol", protocol},
         {"seed", split.seed},
         {"test_trials", rebuilt.trials.test.size()},
         {"samples", decisions.size()},
         {"held_out_mappings", rebuilt.mappings.held_out_mappings.size()},
         {"held_out_phrasings", held},
         {"restricted", po.restrict_to_mapping},
         {"format", bla::lm::to_string(format)},
         {"overall", bla::tools::metrics_json(report.overall)},
         {"held_out_mapping_samples", bla::tools::metrics_json(report.held_out_mappings)},
         {"held_out_phrasing_samples", bla::tools::metrics_json(report.held_out_phrasings)},
         {"seen_samples", bla::tools::metrics_json(report.seen)},
         {"paper", paper},
         {"seconds", seconds}},
        args.get("json"));
  }
  return 0;
}
