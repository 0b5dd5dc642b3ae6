#include "bla_drone/train/bla_trainer.h"
#include "bla_drone/train/threads.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <optional>
#include <set>
#include <sstream>
#include <stdexcept>

#include <nlohmann/json.hpp>

#include "bla_drone/actions/instruction.h"
#include "bla_drone/actions/prompt.h"
#include "bla_drone/common/random.h"
#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "train_util.h"

namespace fs = std::filesystem;

namespace bla::train {

using detail::draw_progress;
using detail::restore;
using detail::snapshot;

namespace {

using Clock = std::chrono::steady_clock;

// Validation samples are drawn with their own stream, apart from the training epochs'
// seed + epoch and from the test's seed.
constexpr std::uint64_t kValidationSeedOffset = 0x5eed0000ULL;
constexpr std::int64_t kDecodeBatch = 64;

nlohmann::json read_json(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw std::invalid_argument(path.string() + ": cannot be read");
  try {
    return nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    throw std::invalid_argument(path.string() + ": not valid JSON (" + e.what() + ")");
  }
}

}  // namespace

ActIds act_token_ids(const bla::lm::Tokenizer& tokenizer, const std::string& tokenizer_path,
                     const std::array<std::string, actions::kTokenValues>& act_tokens) {
  ActIds ids{};
  for (std::size_t k = 0; k < act_tokens.size(); ++k) {
    const auto id = tokenizer.token_id(act_tokens[k]);
    if (!id)
      throw std::invalid_argument(tokenizer_path + ": has no token " + act_tokens[k] +
                                  " (the BLA action vocabulary must be added tokens of the tokenizer)");
    ids[k] = *id;
  }
  return ids;
}

ExampleBuilder::ExampleBuilder(const bla::lm::Tokenizer& tokenizer, const ActIds& act_ids,
                               actions::PromptLayout layout)
    : tokenizer_(tokenizer), act_ids_(act_ids), layout_(layout) {}

const std::vector<std::int64_t>& ExampleBuilder::encode(const std::string& text) {
  auto it = cache_.find(text);
  if (it == cache_.end()) {
    // Special tokens in instruction text stay text: a user cannot type an ACT token.
    const auto ids = tokenizer_.encode(text, /*parse_special=*/false);
    it = cache_.emplace(text, std::vector<std::int64_t>(ids.begin(), ids.end())).first;
  }
  return it->second;
}

BlaExample ExampleBuilder::make(const eval::Sample& s) {
  return make_from(
      s, actions::render_instruction(actions::mapping_at(s.mapping), s.phrasing, s.phrasing_seed, s.clauses), true);
}

BlaExample ExampleBuilder::make_training(const eval::Sample& s) {
  const std::string instruction =
      actions::render_instruction(actions::mapping_at(s.mapping), s.phrasing, s.phrasing_seed, s.clauses);
  if (!(distractor_rate_ > 0)) return make_from(s, instruction, true);
  // Texts with distractors rarely recur: tokenized without filling the cache.
  return make_from(s, actions::insert_distractors(instruction, distractor_words_, s.phrasing_seed, distractor_rate_),
                   false);
}

void ExampleBuilder::set_distractors(std::vector<std::string> words, double rate) {
  if (!(rate >= 0 && rate <= 1)) throw std::invalid_argument("the distractor rate must be in [0, 1]");
  if (rate > 0 && words.empty()) throw std::invalid_argument("distractors: no words to insert");
  distractor_words_ = std::move(words);
  distractor_rate_ = rate;
}

BlaExample ExampleBuilder::make_from(const eval::Sample& s, const std::string& instruction, bool cache) {
  const actions::PromptText text = actions::prompt_text(layout_, instruction);
  const auto ids = [&](const std::string& part) -> std::vector<std::int64_t> {
    if (cache) return encode(part);
    const auto raw = tokenizer_.encode(part, /*parse_special=*/false);
    return {raw.begin(), raw.end()};
  };
  BlaExample ex;
  ex.before_brain = ids(text.before_brain);
  ex.after_brain = ids(text.after_brain);
  for (std::size_t k = 0; k < ex.targets.size(); ++k) ex.targets[k] = act_ids_[s.target[k]];
  return ex;
}

std::vector<std::string> distractor_words(const bla::lm::Tokenizer& tokenizer,
                                          const std::vector<actions::Phrasing>& excluded) {
  std::set<std::string> excluded_words;
  // Every word each excluded style can produce: all 840 mappings, 8 seeds each (a style's
  // random choices follow the seed, so each rendering gets a seed of its own).
  for (actions::Phrasing p : excluded)
    for (int m = 0; m < actions::kNumMappings; ++m)
      for (std::uint64_t k = 0; k < 8; ++k)
        for (const std::string& w : actions::instruction_words(
                 actions::render_instruction(actions::mapping_at(m), p, 8 * static_cast<std::uint64_t>(m) + k)))
          excluded_words.insert(w);
  std::vector<std::string> words;
  for (std::size_t id = 0; id < tokenizer.vocab_size(); ++id) {
    const std::string text = tokenizer.decode({static_cast<std::int32_t>(id)});
    if (text.size() < 3 || text[0] != ' ') continue;
    const std::string word = text.substr(1);
    if (!std::all_of(word.begin(), word.end(), [](char c) { return c >= 'a' && c <= 'z'; })) continue;
    if (actions::is_instruction_keyword(word) || excluded_words.count(word)) continue;
    words.push_back(word);
  }
  return words;
}

BlaOutput bla_forward_shared(BlaModel& model, const torch::Tensor& windows, const std::vector<std::int64_t>& rows,
                             const std::vector<BlaExample>& examples) {
  const auto batch = static_cast<std::int64_t>(examples.size());
  if (rows.size() != examples.size())
    throw std::invalid_argument("BLA forward: " + std::to_string(rows.size()) + " window rows for " +
                                std::to_string(examples.size()) + " examples");
  const EncoderOutput enc = model->encoder->forward(windows);  // tokens (U, 5, 128)
  const auto index = torch::tensor(rows, torch::kInt64);        // (B)
  const auto brain = model->brain_rows(enc.tokens.index_select(0, index),
                                       torch::softmax(enc.logits.index_select(0, index), 1), {});  // (B, 5, hidden)
  const auto embed_ids = [&](const std::vector<std::int64_t>& ids) {
    return model->lm->embed(torch::tensor(ids, torch::kInt64).unsqueeze(0))[0];  // (n, hidden)
  };
  // before | brain | after | a0 a1 (teacher forcing), right-padded with zeros.
  std::vector<torch::Tensor> sequences;
  std::vector<std::int64_t> gather_pos, targets;
  std::int64_t longest = 0;
  for (std::int64_t b = 0; b < batch; ++b) {
    const BlaExample& ex = examples[static_cast<std::size_t>(b)];
    std::vector<std::int64_t> tail = ex.after_brain;
    tail.push_back(ex.targets[0]);
    tail.push_back(ex.targets[1]);
    std::vector<torch::Tensor> parts;
    if (!ex.before_brain.empty()) parts.push_back(embed_ids(ex.before_brain));
    parts.push_back(brain[b]);
    parts.push_back(embed_ids(tail));
    sequences.push_back(torch::cat(parts, 0));  // (T_b, hidden)
    const auto last_prompt =
        static_cast<std::int64_t>(ex.before_brain.size() + ex.after_brain.size()) + brain.size(1) - 1;
    for (int k = 0; k < 3; ++k) {
      gather_pos.push_back(last_prompt + k);
      targets.push_back(ex.targets[static_cast<std::size_t>(k)]);
    }
    longest = std::max(longest, sequences.back().size(0));
  }
  for (auto& s : sequences)
    if (s.size(0) < longest) s = torch::cat({s, torch::zeros({longest - s.size(0), s.size(1)}, s.options())}, 0);
  const auto hidden = model->lm->forward_hidden(torch::stack(sequences, 0));  // (B, T, hidden)
  const auto pos = torch::tensor(gather_pos, torch::kInt64).view({batch, 3});  // (B, 3)
  const auto picked = hidden.gather(1, pos.unsqueeze(-1).expand({batch, 3, hidden.size(2)}));  // (B, 3, hidden)
  BlaOutput out;
  out.action_logits = model->lm->head(picked);  // (B, 3, vocab)
  out.loss = torch::nn::functional::cross_entropy(out.action_logits.reshape({batch * 3, -1}).to(torch::kFloat32),
                                                  torch::tensor(targets, torch::kInt64));
  out.class_logits = enc.logits.index_select(0, index);  // (B, 4)
  return out;
}

std::vector<eval::Decision> decide_bla(BlaModel& model, const SubjectData& data,
                                       const std::vector<eval::Sample>& samples, ExampleBuilder& builder,
                                       const ActIds& act_ids) {
  std::vector<eval::Decision> decisions;
  if (samples.empty()) return decisions;
  torch::NoGradGuard no_grad;
  model->eval();
  // The encoder in eval mode gives a trial the same tokens whatever the mapping: encode each
  // trial once.
  std::map<eval::TrialId, std::int64_t> trial_row;
  std::vector<eval::TrialId> unique;
  for (const auto& s : samples)
    if (trial_row.emplace(s.trial, static_cast<std::int64_t>(unique.size())).second) unique.push_back(s.trial);
  const auto windows = data.gather(unique).first;  // (U, 875, 22)
  std::vector<torch::Tensor> brain_parts, class_parts;
  for (std::int64_t b = 0; b < windows.size(0); b += kDecodeBatch) {
    const auto e = std::min<std::int64_t>(b + kDecodeBatch, windows.size(0));
    const EncoderOutput enc = model->encoder->forward(windows.slice(0, b, e));
    brain_parts.push_back(model->brain_rows(enc.tokens, torch::softmax(enc.logits, 1), {}));  // (n, 5, hidden)
    class_parts.push_back(enc.logits.argmax(1));                                          // (n)
  }
  const auto brain = torch::cat(brain_parts, 0);                // (U, 5, hidden)
  const auto decoded = torch::cat(class_parts, 0).contiguous();  // (U)
  const auto act = torch::tensor(std::vector<std::int64_t>(act_ids.begin(), act_ids.end()), torch::kInt64);
  const auto embed_ids = [&](const std::vector<std::int64_t>& ids) {
    return model->lm->embed(torch::tensor(ids, torch::kInt64).unsqueeze(0))[0];  // (n, hidden)
  };

  decisions.resize(samples.size());
  for (std::size_t begin = 0; begin < samples.size(); begin += kDecodeBatch) {
    const std::size_t end = std::min(samples.size(), begin + static_cast<std::size_t>(kDecodeBatch));
    const auto n = static_cast<std::int64_t>(end - begin);
    std::vector<torch::Tensor> seqs;  // per example (T_b, hidden), grows by the chosen tokens
    std::vector<std::int64_t> last;   // position whose output predicts the next action token
    for (std::size_t i = begin; i < end; ++i) {
      const BlaExample ex = builder.make(samples[i]);
      std::vector<torch::Tensor> parts;
      if (!ex.before_brain.empty()) parts.push_back(embed_ids(ex.before_brain));
      parts.push_back(brain[trial_row.at(samples[i].trial)]);
      if (!ex.after_brain.empty()) parts.push_back(embed_ids(ex.after_brain));
      seqs.push_back(torch::cat(parts, 0));
      last.push_back(seqs.back().size(0) - 1);
    }
    std::vector<std::array<std::int64_t, 3>> chosen(static_cast<std::size_t>(n));
    for (int step = 0; step < actions::kNumTokens; ++step) {
      std::int64_t longest = 0;
      for (const auto& s : seqs) longest = std::max(longest, s.size(0));
      std::vector<torch::Tensor> padded;
      for (const auto& s : seqs)
        padded.push_back(s.size(0) < longest
                             ? torch::cat({s, torch::zeros({longest - s.size(0), s.size(1)}, s.options())}, 0)
                             : s);
      // Right padding: causal attention keeps every real position as it is unpadded.
      const auto hidden = model->lm->forward_hidden(torch::stack(padded, 0));  // (n, T, hidden)
      const auto pos = torch::tensor(last, torch::kInt64);                      // (n)
      const auto picked = hidden.index({torch::arange(n), pos});                 // (n, hidden)
      const auto logits = model->lm->head(picked).index_select(1, act).to(torch::kFloat32);  // (n, 3)
      const auto best = logits.argmax(1).contiguous();                                       // (n)
      for (std::int64_t b = 0; b < n; ++b) {
        const auto value = best[b].item<std::int64_t>();
        chosen[static_cast<std::size_t>(b)][static_cast<std::size_t>(step)] = value;
        if (step + 1 < actions::kNumTokens) {
          auto& s = seqs[static_cast<std::size_t>(b)];
          s = torch::cat({s, embed_ids({act_ids[static_cast<std::size_t>(value)]})}, 0);
          ++last[static_cast<std::size_t>(b)];
        }
      }
    }
    for (std::size_t i = begin; i < end; ++i) {
      const eval::Sample& s = samples[i];
      eval::Decision& d = decisions[i];
      d.true_class = s.trial.label;
      d.decoded_class = static_cast<int>(decoded[trial_row.at(s.trial)].item<std::int64_t>());
      for (int k = 0; k < actions::kNumTokens; ++k)
        d.predicted[static_cast<std::size_t>(k)] =
            static_cast<std::uint8_t>(chosen[i - begin][static_cast<std::size_t>(k)]);
      d.mapping = s.mapping;
      d.held_out_mapping = s.held_out_mapping;
      d.held_out_phrasing = s.held_out_phrasing;
    }
  }
  return decisions;
}

std::vector<eval::Decision> evaluate_bla(BlaModel& model, const SubjectData& data,
                                         const std::vector<eval::TrialId>& trials,
                                         const eval::MappingSplit& mappings, const bla::lm::Tokenizer& tokenizer,
                                         const ActIds& act_ids, actions::PromptLayout layout, int test_per_trial,
                                         std::uint64_t seed) {
  if (test_per_trial < 1) throw std::invalid_argument("test samples per trial must be >= 1");
  ExampleBuilder builder(tokenizer, act_ids, layout);
  return decide_bla(model, data, eval::expand_test(trials, mappings, test_per_trial, seed), builder, act_ids);
}

BlaTrainResult train_bla(BlaModel& model, const SubjectData& data, const eval::TrialSplit& split,
                         const eval::MappingSplit& mappings, const bla::lm::Tokenizer& tokenizer,
                         const ActIds& act_ids, actions::PromptLayout layout, const BlaTrainOptions& options) {
  if (split.train.empty()) throw std::invalid_argument("no training trials");
  if (options.epochs < 1 || options.batch < 1 || options.per_trial < 1 || options.validation_per_trial < 1)
    throw std::invalid_argument("epochs, batch and samples per trial must be >= 1");
  const auto vocab = model->lm->config().vocab_size;
  for (auto id : act_ids)
    if (id < 0 || id >= vocab)
      throw std::invalid_argument("ACT id " + std::to_string(id) + " is outside the LM's vocabulary of " +
                                  std::to_string(vocab));
  set_training_threads(options.threads);
  torch::manual_seed(options.seed);
  if (options.parallel) options.parallel->broadcast_module(*model);  // one start for all ranks
  torch::optim::AdamW optimizer(model->parameters(),
                                torch::optim::AdamWOptions(options.lr).weight_decay(options.weight_decay));
  ExampleBuilder builder(tokenizer, act_ids, layout);
  if (options.distractor_rate > 0)
    builder.set_distractors(distractor_words(tokenizer, mappings.held_out_phrasings), options.distractor_rate);
  const auto validation = split.validation.empty()
                              ? std::vector<eval::Sample>{}
                              : eval::expand_test(split.validation, mappings, options.validation_per_trial,
                                                  options.seed + kValidationSeedOffset);
  BlaTrainResult result;
  std::vector<torch::Tensor> best;
  double best_val = -1;
  bla::common::SplitMix64 shuffle_rng(options.seed);  // epoch shuffles, independent of torch
  double train_seconds = 0;
  std::size_t trained = 0;
  for (int epoch = 1; epoch <= options.epochs; ++epoch) {
    const auto samples = eval::expand_training(split.train, mappings, options.per_trial,
                                               options.seed + static_cast<std::uint64_t>(epoch));
    eval::check_no_leak(split, samples, mappings);
    const std::size_t n = samples.size();
    // Shuffled groups of up to trial_group samples of one trial (expand_training lists a
    // trial's samples one after the other), so a batch holds few distinct trials.
    std::vector<std::vector<std::size_t>> groups;
    for (std::size_t i = 0; i < n; ++i) {
      const bool same_trial = !groups.empty() && samples[groups.back().front()].trial == samples[i].trial &&
                              groups.back().size() < static_cast<std::size_t>(std::max(1, options.trial_group));
      if (same_trial)
        groups.back().push_back(i);
      else
        groups.push_back({i});
    }
    shuffle_rng.shuffle(groups);
    std::vector<std::size_t> order;
    order.reserve(n);
    for (const auto& g : groups) order.insert(order.end(), g.begin(), g.end());
    model->train();
    const auto t0 = Clock::now();
    double loss_sum = 0;
    for (std::size_t begin = 0; begin < n; begin += static_cast<std::size_t>(options.batch)) {
      const std::size_t end = std::min(n, begin + static_cast<std::size_t>(options.batch));
      const std::size_t global = end - begin;
      // This process's share of the global batch (all of it when alone).
      std::vector<std::size_t> mine;
      if (options.parallel) {
        for (std::size_t k : options.parallel->shard(global)) mine.push_back(order[begin + k]);
      } else {
        mine.assign(order.begin() + static_cast<std::ptrdiff_t>(begin), order.begin() + static_cast<std::ptrdiff_t>(end));
      }
      optimizer.zero_grad();
      double batch_loss = 0;
      if (!mine.empty()) {
        std::vector<BlaExample> examples;
        std::vector<eval::TrialId> distinct;
        std::vector<std::int64_t> rows;
        for (std::size_t p : mine) {
          examples.push_back(builder.make_training(samples[p]));
          const auto it = std::find(distinct.begin(), distinct.end(), samples[p].trial);
          rows.push_back(static_cast<std::int64_t>(it - distinct.begin()));
          if (it == distinct.end()) distinct.push_back(samples[p].trial);
        }
        const auto windows = data.gather(distinct).first;  // (U, 875, 22)
        const BlaOutput out = bla_forward_shared(model, windows, rows, examples);
        // The encoder's head stays in the loss, so that the decoder does not decay while the
        // encoder learns from the action tokens.
        std::vector<std::int64_t> labels;
        for (std::size_t p : mine) labels.push_back(samples[p].trial.label);
        const auto head_loss =
            torch::nn::functional::cross_entropy(out.class_logits, torch::tensor(labels, torch::kInt64));
        // Mean over this share x share / global: summed over processes it is the mean
        // loss of the global batch, so the summed gradients equal one process's.
        const double share = static_cast<double>(mine.size()) / static_cast<double>(global);
        ((out.loss + head_loss) * share).backward();
        batch_loss = out.loss.item<double>() * static_cast<double>(mine.size());
      }
      if (options.parallel) {
        options.parallel->allreduce_gradients(model->parameters());
        batch_loss = options.parallel->allreduce_sum(batch_loss);
      }
      optimizer.step();
      loss_sum += batch_loss;
      if (options.progress) draw_progress(epoch, options.epochs, end, n, loss_sum / static_cast<double>(end));
    }
    const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    train_seconds += seconds;
    trained += n;
    std::optional<eval::Metrics> val;
    if (!validation.empty()) val = eval::compute_metrics(decide_bla(model, data, validation, builder, act_ids));
    detail::finish_bla_epoch(model, options, epoch, loss_sum, n, seconds, val ? &*val : nullptr, true, "", result,
                             best_val, best);
  }
  restore(*model, best);
  model->eval();
  result.windows_per_second = train_seconds > 0 ? static_cast<double>(trained) / train_seconds : 0;
  result.seconds_per_epoch = train_seconds / static_cast<double>(options.epochs);
  return result;
}

void detail::finish_bla_epoch(BlaModel& model, const BlaTrainOptions& options, int epoch, double loss_sum,
                              std::size_t n, double seconds, const eval::Metrics* validation, bool selectable,
                              const std::string& note, BlaTrainResult& result, double& best_val,
                              std::vector<torch::Tensor>& best) {
  BlaEpochLog log;
  log.epoch = epoch;
  log.train_loss = loss_sum / static_cast<double>(n);
  log.seconds = seconds;
  if (validation) {
    log.validation_exact = validation->exact_accuracy;
    log.validation_token = validation->token_accuracy;
  }
  result.epochs.push_back(log);
  if (options.progress)
    std::fprintf(stderr, "  val exact %.3f  token %.3f  %.1f s%s\n", log.validation_exact, log.validation_token,
                 seconds, note.c_str());
  if (options.on_epoch) options.on_epoch(epoch, log.train_loss, log.validation_exact, seconds);
  // Model selection by validation only; ties keep the later (longer-trained) epoch.
  if (selectable && (!validation || log.validation_exact >= best_val)) {
    best_val = log.validation_exact;
    result.best_epoch = epoch;
    best = snapshot(*model);
  }
  result.samples_per_epoch = n;
}

void export_bla_language_part(BlaModel& model, const std::string& dir, const std::string& lm_folder,
                              const std::string& projector_file, const std::string& tokenizer_json_path,
                              bla::io::DType lm_dtype) {
  if (!fs::is_regular_file(tokenizer_json_path))
    throw std::invalid_argument(tokenizer_json_path + ": no such tokenizer file");
  torch::NoGradGuard no_grad;
  const fs::path root(dir);
  fs::create_directories(root);
  const fs::path lm_dir = root / lm_folder;
  model->lm->save_pretrained(lm_dir.string(), lm_dtype);
  fs::copy_file(tokenizer_json_path, lm_dir / "tokenizer.json", fs::copy_options::overwrite_existing);
  const fs::path tok_config = fs::path(tokenizer_json_path).parent_path() / "tokenizer_config.json";
  if (fs::is_regular_file(tok_config))
    fs::copy_file(tok_config, lm_dir / "tokenizer_config.json", fs::copy_options::overwrite_existing);

  const int token_dim = model->encoder->shape().token_dim;
  const int hidden = static_cast<int>(model->lm->config().hidden_size);
  const int classes = static_cast<int>(model->projector->class_embedding->options.in_features());
  std::map<std::string, torch::Tensor> params;
  for (const auto& p : model->projector->named_parameters()) params[p.key()] = p.value();
  std::vector<bla::io::TensorData> tensors;
  for (const auto& [name, shape] : policy::projector_tensors(token_dim, hidden, model->brain_input, classes)) {
    const auto it = params.find(name);
    if (it == params.end()) throw std::logic_error("export: the projector has no parameter " + name);
    const auto t = it->second.detach().to(torch::kFloat32).contiguous();
    if (std::vector<std::int64_t>(t.sizes().begin(), t.sizes().end()) != shape)
      throw std::logic_error("export: projector parameter " + name + " is not " + bla::io::shape_to_string(shape));
    tensors.push_back(bla::io::TensorData::from_float(name, bla::io::DType::F32, shape, t.data_ptr<float>(),
                                                      static_cast<std::size_t>(t.numel())));
  }
  bla::io::write_safetensors((root / projector_file).string(), tensors, {{"format", "pt"}});
}

void export_bla_subject(BrainEncoder& encoder, const BlaModel& model, const std::string& dir,
                        policy::BlaManifest manifest) {
  EegInception* inception = inception_network(encoder);
  if (!inception)
    throw std::invalid_argument(std::string("export: the runtime reads EEG-Inception encoders only; this model's "
                                            "encoder is ") +
                                display_name(encoder.arch()));
  torch::NoGradGuard no_grad;
  fs::create_directories(dir);
  export_eeg_inception(*inception, (fs::path(dir) / manifest.encoder).string());
  manifest.token_dim = encoder.shape().token_dim;
  manifest.brain_tokens = encoder.shape().patches;
  manifest.brain_input = model->brain_input;
  manifest.num_classes = static_cast<int>(model->projector->class_embedding->options.in_features());
  policy::write_manifest(dir, manifest);
}

void export_bla(BlaModel& model, const std::string& dir, const std::string& tokenizer_json_path,
                policy::BlaManifest manifest, bla::io::DType lm_dtype) {
  if (!inception_network(*model->encoder))
    throw std::invalid_argument(std::string("export: the runtime reads EEG-Inception encoders only; this model's "
                                            "encoder is ") +
                                display_name(model->encoder->arch()));
  export_bla_language_part(model, dir, manifest.lm, manifest.projector, tokenizer_json_path, lm_dtype);
  export_bla_subject(*model->encoder, model, dir, manifest);
}

std::shared_ptr<BrainEncoder> load_stage1_encoder(const std::string& path, EncoderArch arch) {
  const fs::path p(path);
  if (!fs::exists(p))
    throw std::invalid_argument(path + ": no such encoder checkpoint (a train-encoder model folder or "
                                       "encoder.safetensors)");
  if (fs::is_directory(p)) {
    const fs::path config = p / "config.json";
    if (!fs::is_regular_file(config))
      throw std::invalid_argument(config.string() + ": missing (an EEG-Inception model folder holds config.json "
                                                    "and model.safetensors)");
    const auto j = read_json(config);
    const std::string type = j.contains("model_type") && j["model_type"].is_string()
                                 ? j["model_type"].get<std::string>()
                                 : std::string("(none)");
    if (type != "eeg_inception")
      throw std::invalid_argument(config.string() + ": model_type '" + type +
                                  "' is not an EEG-Inception encoder folder");
    if (arch != EncoderArch::Inception)
      throw std::invalid_argument(config.string() + ": an EEG-Inception encoder, but the architecture asked for is " +
                                  to_string(arch));
    if (!fs::is_regular_file(p / "model.safetensors"))
      throw std::invalid_argument((p / "model.safetensors").string() + ": missing");
    const auto cfg = bla::encoder::read_eeg_inception_config(config.string());
    EncoderOptions options;
    options.input_band_low_hz = cfg.input_band_low_hz;
    options.input_band_high_hz = cfg.input_band_high_hz;
    options.input_scale = cfg.input_scale;
    options.alignment_reference = cfg.alignment_reference;
    options.alignment_shrinkage = cfg.alignment_shrinkage;
    const auto preset = [&](const std::string& name) {
      auto c = bla::encoder::EegInceptionConfig::preset_config(name);
      c.input_band_low_hz = cfg.input_band_low_hz;
      c.input_band_high_hz = cfg.input_band_high_hz;
      c.input_scale = cfg.input_scale;
      c.alignment_reference = cfg.alignment_reference;
      c.alignment_shrinkage = cfg.alignment_shrinkage;
      return c;
    };
    if (cfg == preset("paper"))
      options.inception_preset = "paper";
    else if (cfg == preset("compact"))
      options.inception_preset = "compact";
    else
      throw std::invalid_argument(config.string() + ": not the paper or compact EEG-Inception preset");
    auto encoder = make_encoder(EncoderArch::Inception, options);
    import_eeg_inception(*inception_network(*encoder), p.string());
    return encoder;
  }
  const auto file = bla::io::SafetensorsFile::open(path);
  const auto it = file.metadata().find("arch");
  if (it == file.metadata().end())
    throw std::invalid_argument(path + ": no \"arch\" in the metadata (not an encoder written by train-encoder)");
  EncoderArch stored = arch;
  try {
    stored = encoder_arch_from_string(it->second);
  } catch (const std::invalid_argument&) {
    throw std::invalid_argument(path + ": unknown encoder architecture '" + it->second + "' in the metadata");
  }
  if (stored != arch)
    throw std::invalid_argument(path + ": an encoder of architecture " + to_string(stored) +
                                ", but the architecture asked for is " + to_string(arch));
  auto encoder = make_encoder(arch, {});
  load_encoder_safetensors(*encoder, path);
  return encoder;
}

void check_stage1_split(const std::string& path, eval::Protocol protocol, int subject, std::uint64_t seed) {
  fs::path p = fs::path(path).lexically_normal();
  if (p.filename().empty()) p = p.parent_path();  // "dir/" -> "dir"
  const fs::path run_dir = p.parent_path();
  const fs::path metrics_path = run_dir / "metrics.json";
  if (!fs::is_regular_file(metrics_path)) return;
  const auto m = read_json(metrics_path);
  const auto differs = [&](const std::string& what, const std::string& theirs, const std::string& ours) {
    throw std::invalid_argument(metrics_path.string() + ": the encoder was trained with " + what + " " + theirs +
                                ", this run uses " + ours +
                                "; the stage-1 split would differ (the held-out trials must be the same in "
                                "both stages)");
  };
  if (m.contains("protocol") && m["protocol"].is_string() && m["protocol"] != eval::to_string(protocol))
    differs("protocol", m["protocol"].get<std::string>(), eval::to_string(protocol));
  if (m.contains("subject") && m["subject"].is_number_integer() && m["subject"].get<int>() != subject)
    differs("subject", std::to_string(m["subject"].get<int>()), std::to_string(subject));
  // The seed is in metrics.json or, for runs that do not record it there, in the
  // train-encoder output's summary.json (OUT/<arch>/A0<s>/metrics.json -> OUT/summary.json).
  std::optional<std::uint64_t> stage1_seed;
  if (m.contains("seed") && m["seed"].is_number_unsigned()) stage1_seed = m["seed"].get<std::uint64_t>();
  const fs::path summary = run_dir.parent_path().parent_path() / "summary.json";
  if (!stage1_seed && fs::is_regular_file(summary)) {
    const auto s = read_json(summary);
    if (s.contains("seed") && s["seed"].is_number_unsigned()) stage1_seed = s["seed"].get<std::uint64_t>();
  }
  if (stage1_seed && *stage1_seed != seed) differs("seed", std::to_string(*stage1_seed), std::to_string(seed));
}

Qwen3ForCausalLM make_bla_lm(const std::string& lm, const bla::lm::Tokenizer& tokenizer, const ActIds& act_ids,
                             std::uint64_t seed, int layers, int hidden) {
  const std::int64_t max_act = *std::max_element(act_ids.begin(), act_ids.end());
  if (lm == "tiny") {
    // Rounded up to 64 rows (as the tiny preset's 3,006 tokens -> 3,072).
    const auto vocab = static_cast<std::int64_t>((tokenizer.vocab_size() + 63) / 64 * 64);
    auto config = bla::lm::qwen3_tiny(vocab);
    if (layers > 0) config.num_hidden_layers = layers;
    if (hidden > 0) {
      if (hidden % 64 != 0) throw std::invalid_argument("the tiny LM's width must be a multiple of 64, got " +
                                                        std::to_string(hidden));
      config.hidden_size = hidden;
      config.intermediate_size = 2 * hidden;
      config.num_attention_heads = hidden / 32;
      config.num_key_value_heads = hidden / 64;
    }
    config.validate("qwen3_tiny");
    torch::manual_seed(seed);
    return Qwen3ForCausalLM(config);
  }
  if (!fs::is_regular_file(fs::path(lm) / "config.json"))
    throw std::invalid_argument(lm + "/config.json: missing (--lm takes tiny or a Hugging Face Qwen3 folder)");
  auto model = load_qwen3(lm);
  if (model->config().vocab_size <= max_act)
    throw std::invalid_argument(lm + "/config.json: vocab_size " + std::to_string(model->config().vocab_size) +
                                " does not cover the ACT token id " + std::to_string(max_act) +
                                " (the embedding needs a row per token)");
  return model;
}

}  // namespace bla::train
