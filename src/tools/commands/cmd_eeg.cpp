// EEG subcommands: bla synth, bla inspect, bla excerpt, bla compare, bla baseline.
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/compare.h"
#include "bla_drone/eeg/csp_lda.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/eeg/dataset.h"
#include "bla_drone/eeg/trials.h"
#include "support/cli.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

void print_written(const std::string& file) { std::cout << "  wrote " << file << std::endl; }

}  // namespace

BLA_COMMAND(run_synth, "synth", "write synthetic BCI IV 2a look-alike sessions (GDF, BNCI .mat, labels)") {
  bla::tools::ArgParser args("synth",
                             "Writes A0<s>T.gdf, A0<s>E.gdf, true_labels/A0<s>E.mat and the BNCI .mat layout\n"
                             "of seeded synthetic motor-imagery subjects (see docs/synthetic_subjects.md).\n"
                             "The same seed gives the same bytes.");
  args.option("out", "DIR", "output folder (created if missing)", "", true)
      .option("subjects", "LIST", "subjects, e.g. 1-9 or 1,3,7-8", "1-9")
      .option("seed", "N", "random seed", "2025")
      .option("formats", "LIST", "gdf, mat or gdf,mat (the BNCI .mat files are ~120 MB a session)", "gdf,mat")
      .option("json", "FILE", "write the list of files as JSON");
  if (!args.parse(argc, argv)) return 0;
  const auto subjects = bla::tools::parse_range_list(args.get("subjects"), 1, 9);
  const long seed = args.get_int("seed");
  if (seed < 0) throw bla::tools::UsageError("--seed must be >= 0");
  bla::eeg::SynthFormats formats{false, false};
  {
    std::stringstream list(args.get("formats"));
    std::string item;
    while (std::getline(list, item, ',')) {
      if (item == "gdf") formats.gdf = true;
      else if (item == "mat") formats.mat = true;
      else throw bla::tools::UsageError("--formats: unknown format '" + item + "' (gdf, mat)");
    }
  }
  std::cout << "bla synth: " << subjects.size() << " subject(s), seed " << seed << " -> "
            << args.get("out") << std::endl;
  const auto result = bla::eeg::write_synthetic_dataset(args.get("out"), subjects,
                                                        static_cast<std::uint64_t>(seed), &print_written, formats);
  if (args.has("json"))
    bla::tools::write_json_file(json{{"out", args.get("out")}, {"seed", seed}, {"subjects", subjects},
                                     {"files", result.files}},
                                args.get("json"));
  return 0;
}

BLA_COMMAND(run_inspect, "inspect", "print header, channels, events and trials of an EEG file") {
  bla::tools::ArgParser args("inspect",
                             "Reads a GDF/EDF/BDF file (libbiosig) or a BNCI .mat file and prints its\n"
                             "header, channels, rate, duration, event counts and trials per class.");
  args.positional("FILE", "recording to inspect")
      .option("labels", "FILE", "true-label file (A0xE.mat, classlabel) for an evaluation session")
      .option("json", "FILE", "also write the summary as JSON ('-' = stdout only JSON)");
  if (!args.parse(argc, argv)) return 0;
  const std::string path = args.positionals().at(0);
  const bla::eeg::Recording rec = bla::eeg::read_recording(path);
  bla::eeg::TrialOptions trial_options;
  trial_options.include_rejected = true;
  if (args.has("labels")) trial_options.true_labels = bla::eeg::read_true_labels(args.get("labels"));
  const auto trials = bla::eeg::extract_trials(rec, trial_options);

  std::map<int, int> event_counts;
  for (const auto& e : rec.events) ++event_counts[e.code];
  std::map<std::string, int> per_class;
  int rejected = 0;
  for (const auto& t : trials) {
    if (t.rejected) ++rejected;
    else ++per_class[t.label >= 0 ? bla::eeg::bci2a::class_name(t.label) : "unknown"];
  }

  json j;
  j["file"] = path;
  j["patient_id"] = rec.patient_id;
  j["recording_id"] = rec.recording_id;
  j["sample_rate"] = rec.sample_rate;
  j["n_samples"] = rec.n_samples();
  j["duration_s"] = rec.duration_seconds();
  j["channels"] = json::array();
  for (const auto& c : rec.channels)
    j["channels"].push_back({{"label", c.label}, {"kind", bla::eeg::to_string(c.kind)}, {"unit", c.unit}});
  j["events"] = json::object();
  for (const auto& [code, n] : event_counts)
    j["events"][std::to_string(code)] = {{"count", n}, {"description", bla::eeg::bci2a::event_description(static_cast<std::uint16_t>(code))}};
  j["trials"] = {{"total", trials.size()}, {"rejected", rejected}, {"per_class", per_class}};

  const bool json_only = args.get("json") == "-";
  if (!json_only) {
    std::cout << path << "\n"
              << "  patient " << rec.patient_id << ", recording " << rec.recording_id << "\n"
              << "  " << rec.n_channels() << " channels at " << rec.sample_rate << " Hz, "
              << rec.n_samples() << " samples (" << std::fixed << std::setprecision(1)
              << rec.duration_seconds() << " s)\n  channels:";
    for (const auto& c : rec.channels)
      std::cout << ' ' << c.label << (c.kind == bla::eeg::ChannelKind::Eeg ? "" : std::string("[") + bla::eeg::to_string(c.kind) + "]");
    std::cout << "\n  events:\n";
    for (const auto& [code, n] : event_counts)
      std::cout << "    " << std::setw(6) << code << "  " << std::setw(5) << n << "  "
                << bla::eeg::bci2a::event_description(static_cast<std::uint16_t>(code)) << "\n";
    std::cout << "  trials: " << trials.size() << " (" << rejected << " rejected)";
    for (const auto& [name, n] : per_class) std::cout << ", " << name << " " << n;
    std::cout << std::endl;
  }
  if (args.has("json")) bla::tools::write_json_file(j, args.get("json"));
  return 0;
}

namespace {

using bla::eeg::load_session_windows;

}  // namespace

BLA_COMMAND(run_excerpt, "excerpt", "cut a recording to a run of its trials (GDF, events kept)") {
  bla::tools::ArgParser args("excerpt",
                             "Writes the stretch of FILE that holds --trials consecutive trials from --first\n"
                             "(1-based, rejected trials counted) as GDF: from --lead seconds before the first\n"
                             "trial's start to the next trial's start, with the events inside it and the\n"
                             "header and channels of FILE. A short calibration session, e.g. for the datafile\n"
                             "device. An evaluation session's true labels (783 cues: --labels, or\n"
                             "true_labels/<stem>.mat beside FILE) are cut the same way and written beside\n"
                             "the output as true_labels/<out stem>.mat, where the replay and the trainers look.");
  args.positional("FILE", "recording (.gdf .edf .bdf .mat)")
      .option("trials", "N", "trials to keep", "", true)
      .option("first", "K", "first trial kept, 1-based", "1")
      .option("lead", "SECONDS", "signal kept before the first trial's start", "1.0")
      .option("labels", "FILE", "true-label file of FILE (default: true_labels/<stem>.mat beside it, if there)")
      .option("out", "FILE", "the GDF file to write (not overwritten)", "", true);
  if (!args.parse(argc, argv)) return 0;
  const long count = args.get_int("trials"), first = args.get_int("first");
  const double lead = args.get_double("lead");
  if (count < 1 || first < 1) throw bla::tools::UsageError("--trials and --first must be >= 1");
  if (!(lead >= 0 && lead <= 60)) throw bla::tools::UsageError("--lead must be in 0..60 s");
  const std::string out = args.get("out");
  if (fs::exists(out)) throw bla::tools::UsageError(out + ": exists (nothing is overwritten)");
  const bla::eeg::Recording rec = bla::eeg::read_recording(args.positionals().at(0));
  const bla::eeg::Recording part =
      bla::eeg::excerpt_trials(rec, static_cast<int>(first - 1), static_cast<int>(count), lead);
  const fs::path in_path = args.positionals().at(0);
  const fs::path labels_in = args.has("labels") ? fs::path(args.get("labels"))
                                                : in_path.parent_path() / "true_labels" / (in_path.stem().string() + ".mat");
  const fs::path labels_out = fs::path(out).parent_path() / "true_labels" / (fs::path(out).stem().string() + ".mat");
  std::vector<int> labels;
  if (args.has("labels") || fs::exists(labels_in)) {
    labels = bla::eeg::read_true_labels(labels_in.string());
    bla::eeg::TrialOptions all_trials;
    all_trials.include_rejected = true;
    all_trials.true_labels = labels;
    bla::eeg::extract_trials(rec, all_trials);  // throws unless one label per trial
    if (fs::exists(labels_out)) throw bla::tools::UsageError(labels_out.string() + ": exists (nothing is overwritten)");
    labels = std::vector<int>(labels.begin() + (first - 1), labels.begin() + (first - 1 + count));
  }
  if (fs::path(out).has_parent_path()) fs::create_directories(fs::path(out).parent_path());
  bla::eeg::write_gdf(part, out);
  if (!labels.empty()) {
    fs::create_directories(labels_out.parent_path());
    bla::eeg::write_true_labels(labels, labels_out.string());
  }
  std::cout << "excerpt: trials " << first << ".." << first + count - 1 << " of " << rec.source << ", "
            << std::fixed << std::setprecision(1) << part.duration_seconds() << " s, " << part.events.size()
            << " events" << std::endl;
  print_written(out);
  if (!labels.empty()) print_written(labels_out.string());
  return 0;
}

BLA_COMMAND(run_compare, "compare", "a recording against the file it was acquired from (samples, events)") {
  bla::tools::ArgParser args("compare",
                             "Compares RECORDED (e.g. what eeg_recorder wrote while a datafile device or the\n"
                             "replay played SOURCE) with SOURCE: channels by label, samples row by row from\n"
                             "the offset, events by code at their samples. Exit status 1 when the round trip\n"
                             "fails: a sample more than --steps int16 steps of the recording off, a source\n"
                             "event missing or a recorded one extra, or source samples missing at the end.");
  args.positional("RECORDED", "the recording")
      .positional("SOURCE", "the file it came from")
      .option("offset", "N|auto", "source sample of the recording's first sample (auto: searched in the first 10 s)", "0")
      .option("tolerance", "N", "samples an event may lie from its source sample", "0")
      .option("steps", "X", "largest sample difference accepted, in int16 steps of the recording", "1")
      .option("json", "FILE", "also write the comparison as JSON ('-' = stdout only JSON)");
  if (!args.parse(argc, argv)) return 0;
  const bla::eeg::Recording recorded = bla::eeg::read_recording(args.positionals().at(0));
  const bla::eeg::Recording source = bla::eeg::read_recording(args.positionals().at(1));
  const long offset = args.get("offset") == "auto" ? -1 : args.get_int("offset");
  const long tolerance = args.get_int("tolerance");
  const double steps = args.get_double("steps");
  if (offset < -1 || tolerance < 0 || !(steps > 0)) throw bla::tools::UsageError("--offset, --tolerance must be >= 0, --steps > 0");
  const bla::eeg::RecordingComparison c = bla::eeg::compare_recordings(
      recorded, source, offset, tolerance, static_cast<std::int64_t>(10 * source.sample_rate));
  const bool ok = c.worst_in_steps <= steps && c.events_missing == 0 && c.events_extra == 0 && c.samples_missing == 0;
  json j{{"recorded", args.positionals().at(0)},
         {"source", args.positionals().at(1)},
         {"offset", c.offset},
         {"samples_compared", c.samples_compared},
         {"samples_missing", c.samples_missing},
         {"channels_compared", c.channels_compared},
         {"channels_missing", c.channels_missing},
         {"worst_difference", c.worst_difference},
         {"worst_in_steps", c.worst_in_steps},
         {"worst_channel", c.worst_channel},
         {"events_source", c.events_source},
         {"events_matched", c.events_matched},
         {"events_missing", c.events_missing},
         {"events_extra", c.events_extra},
         {"worst_event_offset", c.worst_event_offset},
         {"round_trip", ok}};
  if (args.get("json") != "-") {
    std::cout << std::fixed << std::setprecision(4) << "compare: " << c.samples_compared << " samples x "
              << c.channels_compared << " channels from source sample " << c.offset << ", worst difference "
              << c.worst_difference << " (" << c.worst_channel << ", " << std::setprecision(2) << c.worst_in_steps
              << " int16 steps), " << c.samples_missing << " source samples missing; events " << c.events_matched << " of "
              << c.events_source << " at their samples (worst offset " << c.worst_event_offset << "), "
              << c.events_missing << " missing, " << c.events_extra << " extra: round trip "
              << (ok ? "ok" : "FAILED") << std::endl;
    if (!c.channels_missing.empty()) std::cout << "  channels missing: " << c.channels_missing.size() << std::endl;
  }
  if (args.has("json")) bla::tools::write_json_file(j, args.get("json"));
  return ok ? 0 : 1;
}

BLA_COMMAND(run_baseline, "baseline", "CSP+LDA accuracy, session T -> E, for one subject") {
  bla::tools::ArgParser args("baseline",
                             "Trains CSP+LDA (8-30 Hz, 3 filters per side) on session T and reports the\n"
                             "4-class accuracy on session E (true labels from true_labels/A0xE.mat).");
  args.option("data", "DIR", "folder with A0<s>T/E.gdf (or .mat) and true_labels/", "", true)
      .option("subject", "LIST", "subject(s), e.g. 1 or 1-9", "", true)
      .option("scheme", "ovr|pairwise", "multi-class scheme", "ovr")
      .option("json", "FILE", "write the accuracies as JSON");
  if (!args.parse(argc, argv)) return 0;
  const auto subjects = bla::tools::parse_range_list(args.get("subject"), 1, 9);
  bla::eeg::CspLdaOptions options;
  if (args.get("scheme") == "pairwise") options.scheme = bla::eeg::CspLdaOptions::Scheme::Pairwise;
  else if (args.get("scheme") != "ovr") throw bla::tools::UsageError("--scheme must be ovr or pairwise");

  json results = json::array();
  double sum = 0;
  std::cout << "subject  train  test  accuracy (CSP+LDA, session T -> E)" << std::endl;
  for (int s : subjects) {
    const auto train = load_session_windows(args.get("data"), s, 'T');
    const auto test = load_session_windows(args.get("data"), s, 'E');
    bla::eeg::CspLda model(options);
    model.fit(train.windows, train.labels);
    const double acc = model.accuracy(test.windows, test.labels);
    sum += acc;
    std::cout << "  A0" << s << "     " << std::setw(4) << train.windows.size() << "  " << std::setw(4)
              << test.windows.size() << "  " << std::fixed << std::setprecision(3) << acc << std::endl;
    results.push_back({{"subject", s}, {"train_trials", train.windows.size()},
                       {"test_trials", test.windows.size()}, {"accuracy", acc}});
  }
  const double mean = sum / subjects.size();
  if (subjects.size() > 1) std::cout << "  mean            " << std::fixed << std::setprecision(3) << mean << std::endl;
  if (args.has("json"))
    bla::tools::write_json_file(json{{"protocol", "session T -> E"}, {"decoder", "CSP+LDA"},
                                     {"scheme", args.get("scheme")}, {"subjects", results}, {"mean_accuracy", mean}},
                                args.get("json"));
  return 0;
}
