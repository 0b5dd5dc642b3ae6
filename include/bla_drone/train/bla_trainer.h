// Stage 2 of the BLA paper: fine-tuning brain encoder + projector + Qwen3 jointly on the
// three action tokens, on the same trial split as stage 1 (bla/evaluation.h), with held-out
// mappings and phrasings; leak-free evaluation with greedy decoding restricted to the ACT
// tokens; and the export into the runtime's folder format (bla/policy.h).
#pragma once

#include <torch/torch.h>

#include <array>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "bla_drone/eval/evaluation.h"
#include "bla_drone/lm/tokenizer.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/train/bla_model.h"
#include "bla_drone/train/distributed.h"
#include "bla_drone/train/encoder_trainer.h"

namespace bla::train {

// The ids of <ACT_0>, <ACT_1>, <ACT_2>.
using ActIds = std::array<std::int64_t, actions::kTokenValues>;

// Looks the manifest's act token strings up in the tokenizer; throws std::invalid_argument
// naming `tokenizer_path` and the missing token.
ActIds act_token_ids(const bla::lm::Tokenizer& tokenizer, const std::string& tokenizer_path,
                     const std::array<std::string, actions::kTokenValues>& act_tokens = {"<ACT_0>", "<ACT_1>",
                                                                                          "<ACT_2>"});

// Turns samples into tokenized examples: the prompt text of the layout around the brain
// tokens (each part encoded on its own, special tokens as plain text) and the act ids of the
// target. Identical texts are tokenized once (the instruction of a mapping and phrasing
// recurs across trials and epochs).
class ExampleBuilder {
 public:
  ExampleBuilder(const bla::lm::Tokenizer& tokenizer, const ActIds& act_ids, actions::PromptLayout layout);
  BlaExample make(const eval::Sample& sample);
  // A training example: as make(), with distractor words inserted into the instruction
  // (actions::insert_distractors, seeded by the sample's phrasing seed, so the samples of an
  // instruction group keep one text) when set_distractors gave a rate above 0.
  BlaExample make_training(const eval::Sample& sample);
  void set_distractors(std::vector<std::string> words, double rate);
  std::size_t cached_texts() const { return cache_.size(); }

 private:
  BlaExample make_from(const eval::Sample& sample, const std::string& instruction, bool cache);
  const std::vector<std::int64_t>& encode(const std::string& text);
  bla::lm::Tokenizer tokenizer_;
  ActIds act_ids_;
  actions::PromptLayout layout_;
  std::map<std::string, std::vector<std::int64_t>> cache_;
  std::vector<std::string> distractor_words_;
  double distractor_rate_ = 0;
};

// The distractor words of a tokenizer: its whole-word tokens (a space and two or more
// lower-case letters: " the", " data") that the instruction parser gives no meaning
// (actions::is_instruction_keyword) and that no phrasing style of `excluded` uses in any of
// its renderings, so a held-out style's words stay unseen in training.
std::vector<std::string> distractor_words(const bla::lm::Tokenizer& tokenizer,
                                          const std::vector<actions::Phrasing>& excluded);

struct BlaTrainOptions {
  int epochs = 30;
  int batch = 16;
  double lr = 1e-3;
  double weight_decay = 0.01;  // AdamW's default
  std::uint64_t seed = 2025;
  int threads = 2;             // at::set_num_threads
  int per_trial = 8;           // training samples (mapping, phrasing) per trial and epoch
  int validation_per_trial = 4;  // validation samples per validation trial (expand_test)
  // Samples of one trial are batched in groups of up to this many, and the encoder runs once
  // per distinct trial of a batch: the encoder (EEG-Inception above all) dominates the cost of
  // a step, so this divides it by up to the group size. 1: every sample on its own.
  int trial_group = 4;
  // Cached training (train_bla_cached) only: each example's cached head logits are divided
  // by a temperature drawn uniformly from [1, max_temperature] before the softmax, so the
  // LM meets the flatter probabilities of unseen trials (the encoder is sure of its own
  // training trials). 1: no augmentation.
  double max_temperature = 1.0;
  // Cached training only: training examples come in groups of up to this many trials that
  // share one instruction, whose prompt prefix the LM computes once for the group.
  int instruction_group = 8;
  // Cached training only: in-process replicas of the projector and the LM, each on its own
  // thread with one LibTorch thread, each taking a share of every batch's instruction groups
  // (the LM's small matrices gain nothing from two threads in one product; two replicas
  // nearly halve a step). Their gradients are summed: the same update as one model on the
  // whole batch, up to the order of the floating-point sums. 0: one per thread.
  int replicas = 0;
  // Cached training only: a training group's phrasing style is drawn with these weights
  // (styles not listed: 1), so that styles hard to read get more of the epoch. A weighted
  // style must be a training style.
  std::map<actions::Phrasing, double> phrasing_weights;
  // Cached training only: from the second epoch on, each training style's weight is
  // (its weight above) x (0.1 + its routing error on the validation samples of the last
  // epoch: 1 - fidelity against the decoded class), so the epoch goes where the LM still
  // misreads. The first epoch draws by the weights alone: the easy styles are what the LM
  // learns to route on first.
  bool adapt_phrasing_weights = false;
  // Cached training only, a curriculum: during the first curriculum_epochs epochs the
  // training instructions name only some classes (1, then 2, then 3 clauses, in equal
  // shares of those epochs; the group's trials are of those classes), so the LM learns to
  // read an action before it learns to pick the clause of the brain's class. 0: off.
  int curriculum_epochs = 0;
  // Cached training only: the target of a training example is the action the mapping gives
  // the encoder's decoded class (its argmax on the trial) instead of the trial's true class,
  // so the LM learns to follow the encoder, the one thing it can do better than chance
  // (exact accuracy = fidelity x the encoder's accuracy); the true labels of training trials
  // then only select the epoch. Uses no test trial.
  bool follow_decoded = false;
  // Training instructions get distractor words (distractor_words) inserted at each word gap
  // with this probability (actions::insert_distractors); validation and test never do.
  // 0: off.
  double distractor_rate = 0;
  bool progress = true;        // a progress bar on stderr
  // Data-parallel group (null: this process alone); each global batch is shared out.
  DataParallel* parallel = nullptr;
  // Called after every epoch: loss over the epoch's samples, exact accuracy on validation.
  std::function<void(int epoch, double train_loss, double validation_exact, double seconds)> on_epoch;
};

struct BlaEpochLog {
  int epoch = 0;
  double train_loss = 0;
  double validation_exact = 0;   // all three tokens right (mapping[true class])
  double validation_token = 0;   // per token
  double seconds = 0;            // training only (not the validation pass)
};

struct BlaTrainResult {
  std::vector<BlaEpochLog> epochs;
  int best_epoch = 0;                 // by validation exact accuracy (last epoch without validation)
  double windows_per_second = 0;      // training examples per second (forward + backward + step)
  double seconds_per_epoch = 0;       // mean training seconds of an epoch
  std::size_t samples_per_epoch = 0;  // training examples of an epoch
};

namespace detail {
// What both BLA trainers do at the end of an epoch: the epoch's log (validation figures from
// `validation` when given), the progress line (with `note`), on_epoch, and the selection by
// validation exact accuracy (ties keep the later epoch; skipped when not `selectable`), whose
// weights go into `best`.
void finish_bla_epoch(BlaModel& model, const BlaTrainOptions& options, int epoch, double loss_sum, std::size_t n,
                      double seconds, const eval::Metrics* validation, bool selectable, const std::string& note,
                      BlaTrainResult& result, double& best_val, std::vector<torch::Tensor>& best);
}  // namespace detail

// Stage 2b. Trains every parameter (encoder, projector, LM) with AdamW, on the action tokens
// loss plus the encoder head's cross-entropy (which keeps the decoder from decaying), on
// split.train expanded with
// eval::expand_training(split.train, mappings, per_trial, seed + epoch) (fresh draws every
// epoch; check_no_leak on each), selects the epoch by exact accuracy on split.validation
// (expand_test, fixed seed) and leaves the selected weights in `model` (eval mode).
// Same seed, same data, same start -> same result.
BlaTrainResult train_bla(BlaModel& model, const SubjectData& data, const eval::TrialSplit& split,
                         const eval::MappingSplit& mappings, const bla::lm::Tokenizer& tokenizer,
                         const ActIds& act_ids, actions::PromptLayout layout, const BlaTrainOptions& options);

// BlaModelImpl::forward's loss (same sequences, same positions) with the encoder run once
// per distinct window: windows (U, 875, 22), rows[b] in [0, U) the window of examples[b].
BlaOutput bla_forward_shared(BlaModel& model, const torch::Tensor& windows, const std::vector<std::int64_t>& rows,
                             const std::vector<BlaExample>& examples);

// Greedy decoding (eval mode, no grad) of the samples: three tokens, each the best of the
// three ACT ids given the prompt and the model's own earlier choices; decoded_class is the
// argmax of the encoder head.
std::vector<eval::Decision> decide_bla(BlaModel& model, const SubjectData& data,
                                       const std::vector<eval::Sample>& samples, ExampleBuilder& builder,
                                       const ActIds& act_ids);

// The test trials expanded with eval::expand_test(trials, mappings, test_per_trial, seed),
// decided by decide_bla.
std::vector<eval::Decision> evaluate_bla(BlaModel& model, const SubjectData& data,
                                         const std::vector<eval::TrialId>& trials,
                                         const eval::MappingSplit& mappings, const bla::lm::Tokenizer& tokenizer,
                                         const ActIds& act_ids, actions::PromptLayout layout, int test_per_trial,
                                         std::uint64_t seed);

// Writes the runtime folder (bla/policy.h): DIR/encoder (EEG-Inception only: other families
// throw std::invalid_argument naming the family), DIR/lm (save_pretrained in `lm_dtype` plus
// tokenizer.json, and tokenizer_config.json when it sits next to it), DIR/projector.safetensors
// (F32) and DIR/bla.json (`manifest`, token_dim and brain_tokens from the encoder).
void export_bla(BlaModel& model, const std::string& dir, const std::string& tokenizer_json_path,
                policy::BlaManifest manifest, bla::io::DType lm_dtype = bla::io::DType::BF16);

// The two halves of export_bla, for one LM and projector shared by per-subject encoders:
// DIR/<lm_folder> (LM + tokenizer) and DIR/<projector_file>; and a subject's folder DIR
// (encoder/ and bla.json, whose lm and projector may point elsewhere, e.g. "../lm").
void export_bla_language_part(BlaModel& model, const std::string& dir, const std::string& lm_folder,
                              const std::string& projector_file, const std::string& tokenizer_json_path,
                              bla::io::DType lm_dtype = bla::io::DType::BF16);
void export_bla_subject(BrainEncoder& encoder, const BlaModel& model, const std::string& dir,
                        policy::BlaManifest manifest);

// A stage-1 encoder of family `arch`: `path` is a train-encoder EEG-Inception model folder
// (config.json with model_type eeg_inception + model.safetensors) or, for any family, an
// encoder.safetensors with the architecture in its metadata. Throws std::invalid_argument
// naming the file for a missing file or another architecture (LmError for bad tensors).
std::shared_ptr<BrainEncoder> load_stage1_encoder(const std::string& path, EncoderArch arch);

// The stage-1 metrics.json next to the encoder (parent folder of `path`), if there is one:
// throws std::invalid_argument when its protocol, subject or seed differ from this run's
// (the held-out trials of both stages must be the same).
void check_stage1_split(const std::string& path, eval::Protocol protocol, int subject, std::uint64_t seed);

// The LM: "tiny" -> a new qwen3_tiny (vocabulary = the tokenizer's, rounded up to 64)
// initialised under torch::manual_seed(seed); otherwise a Hugging Face checkpoint folder
// (load_qwen3). Throws std::invalid_argument when the embedding rows do not cover the ACT ids.
// For "tiny", layers > 0 and hidden > 0 replace the preset's 2 layers and width 128 (heads of
// 32 dimensions, half as many key/value heads, MLP twice the width).
Qwen3ForCausalLM make_bla_lm(const std::string& lm, const bla::lm::Tokenizer& tokenizer, const ActIds& act_ids,
                             std::uint64_t seed, int layers = 0, int hidden = 0);

}  // namespace bla::train
