// `bla attach-encoder`: a trained BLA's language part (LM + projector) with a new subject's
// encoder, as one self-contained runtime folder. The quick model of a calibration session:
// train the encoder on the subject's recording (minutes), keep the instruction router.
//
// Only valid where the LM reads the encoder's decision and not its tokens (brain_input
// "decoded_class"): the LM then sees one of four class embeddings whatever encoder produced
// the class, so any encoder with the same classes drives it as it drove the one it was
// trained with. A model that reads tokens learned that encoder's token space: refused.
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>

#include "bla_drone/common/paths.h"
#include "bla_drone/encoder/eeg_inception.h"
#include "bla_drone/policy/policy.h"
#include "support/cli.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// The encoder's metrics.json next to (or one folder above) its runtime folder, when
// `bla train-encoder` wrote one: the card then states the figures it was trained to.
json encoder_metrics(const fs::path& encoder_dir) {
  for (const fs::path& p : {encoder_dir / "metrics.json", encoder_dir.parent_path() / "metrics.json"}) {
    std::ifstream in(p);
    if (!in) continue;
    try {
      return json::parse(in);
    } catch (const json::exception&) {
      return json::object();
    }
  }
  return json::object();
}

}  // namespace

BLA_COMMAND(run_attach_encoder, "attach-encoder",
            "a trained BLA's LM with a new subject's encoder, as one runtime folder") {
  bla::tools::ArgParser args(
      "attach-encoder",
      "Writes OUT: the language part (lm/, projector.safetensors) of the BLA model --bla and the\n"
      "EEG-Inception encoder --encoder (e.g. train-encoder's OUT/inception/A01/model) as encoder/,\n"
      "with bla.json and a model card: a runtime folder for `pipeline.launch model:=OUT`, `bla eval`\n"
      "and `bla encode`. Only for models whose LM reads the encoder's decided class\n"
      "(brain_input decoded_class, the default of `bla train-bla`): such an LM routes the class of\n"
      "any encoder with the same classes. A model that reads the encoder's tokens is refused:\n"
      "train it again with `bla train-bla --encoder ENCODER`.");
  args.option("bla", "DIR", "a BLA model folder (bla.json), e.g. models/bla_tiny/A01", "", true)
      .option("encoder", "DIR", "an EEG-Inception runtime folder (config.json + model.safetensors)", "", true)
      .option("out", "DIR", "the folder to write (must not exist, or be empty)", "", true);
  if (!args.parse(argc, argv)) return 0;

  const fs::path bla_dir = args.get("bla"), encoder_dir = args.get("encoder"), out = args.get("out");
  const bla::policy::BlaManifest source = bla::policy::read_manifest(bla_dir.string());
  if (source.brain_input != bla::policy::BrainInput::DecodedClass)
    throw bla::tools::UsageError(
        (bla_dir / "bla.json").string() + ": brain_input is '" + bla::policy::to_string(source.brain_input) +
        "': its LM reads the encoder's " +
        (bla::policy::reads_tokens(source.brain_input) ? "tokens" : "input") +
        ", which a new encoder changes; only a decoded_class model takes another encoder "
        "(train one with `bla train-bla --encoder " + encoder_dir.string() + "`)");

  const auto encoder_config = bla::encoder::read_eeg_inception_config((encoder_dir / "config.json").string());
  const std::string where = (encoder_dir / "config.json").string() + ": ";
  if (encoder_config.num_classes != source.num_classes)
    throw bla::tools::UsageError(where + "the encoder decides " + std::to_string(encoder_config.num_classes) +
                                 " classes, the model's LM routes " + std::to_string(source.num_classes));
  if (encoder_config.patches != source.brain_tokens || encoder_config.token_dim != source.token_dim)
    throw bla::tools::UsageError(where + "the encoder gives " + std::to_string(encoder_config.patches) + " x " +
                                 std::to_string(encoder_config.token_dim) + " tokens, the model expects " +
                                 std::to_string(source.brain_tokens) + " x " + std::to_string(source.token_dim));
  if (!fs::exists(encoder_dir / "model.safetensors"))
    throw bla::tools::UsageError((encoder_dir / "model.safetensors").string() + ": no such file");
  if (fs::exists(out) && !(fs::is_directory(out) && fs::is_empty(out)))
    throw bla::tools::UsageError(out.string() + ": exists and is not an empty folder (nothing is overwritten)");

  // The new folder holds its own copies: it stays valid when the sources move or change.
  fs::create_directories(out);
  const fs::path lm_source = bla_dir / source.lm, projector_source = bla_dir / source.projector;
  fs::copy(lm_source, out / "lm", fs::copy_options::recursive);
  fs::copy_file(projector_source, out / "projector.safetensors");
  fs::create_directories(out / "encoder");
  fs::copy_file(encoder_dir / "config.json", out / "encoder" / "config.json");
  fs::copy_file(encoder_dir / "model.safetensors", out / "encoder" / "model.safetensors");

  bla::policy::BlaManifest manifest = source;
  manifest.encoder = "encoder";
  manifest.lm = "lm";
  manifest.projector = "projector.safetensors";
  const json language_training = json::parse(source.training_json);
  const json metrics = encoder_metrics(encoder_dir);
  // The sources as the manifest and the card name them.
  const std::string bla_source = bla::common::absolute_path(bla_dir.string());
  const std::string encoder_source = bla::common::absolute_path(encoder_dir.string());
  manifest.training_json = json{{"attached",
                                 {{"bla", bla_source},
                                  {"lm", bla::common::absolute_path(lm_source.string())},
                                  {"encoder", encoder_source},
                                  {"encoder_metrics", metrics}}},
                                {"language_part_training", language_training}}
                               .dump();
  bla::policy::write_manifest(out.string(), manifest);

  std::ofstream card(out / "README.md");
  card << "# BLA policy: an attached encoder\n\n"
       << "The language part (Qwen3 LM `lm/`, `projector.safetensors`) of `" << bla_source
       << "`, with the EEG-Inception encoder of `" << encoder_source << "` (`encoder/`), joined by "
       << "`bla attach-encoder`. The LM reads the encoder's decided class (`brain_input: decoded_class`), "
       << "so it routes this encoder's decisions through the instruction as it routed the encoder it was "
       << "trained with: the flight follows this encoder's accuracy.\n\n";
  if (metrics.contains("test_accuracy"))
    card << "Encoder test accuracy (its `metrics.json`): " << metrics["test_accuracy"].dump() << ".\n\n";
  card << "The language part's own training and figures: `language_part_training` in `bla.json` and the "
       << "card of `" << bla_source << "`.\n";
  std::cout << "attach-encoder: wrote " << out.string() << " (lm and projector of " << bla_dir.string()
            << ", encoder " << encoder_dir.string() << ")\n";
  return 0;
}
