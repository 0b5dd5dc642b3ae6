#include "bla_drone/train/brain_cache.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <exception>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <stdexcept>
#include <tuple>

#include "bla_drone/common/random.h"
#include "bla_drone/common/thread_pool.h"
#include "bla_drone/train/replicas.h"
#include "bla_drone/train/threads.h"
#include "train_util.h"

namespace bla::train {

using detail::draw_progress;
using detail::restore;
using detail::snapshot;

namespace {

using Clock = std::chrono::steady_clock;
constexpr std::int64_t kEncodeBatch = 64;
constexpr std::size_t kDecodeBatch = 256;
// Validation samples are drawn with their own stream (as train_bla's).
constexpr std::uint64_t kValidationSeedOffset = 0x5eed0000ULL;

std::string trial_name(const eval::TrialId& t) {
  return "A0" + std::to_string(t.subject) + std::string(1, t.session) + " trial " + std::to_string(t.index);
}

torch::Tensor act_index(const ActIds& act_ids) {
  return torch::tensor(std::vector<std::int64_t>(act_ids.begin(), act_ids.end()), torch::kInt64);  // (3)
}

}  // namespace

torch::Tensor BrainCache::rows(const std::vector<eval::TrialId>& trials) const {
  std::vector<std::int64_t> out;
  out.reserve(trials.size());
  for (const auto& t : trials) {
    const auto it = row.find(t);
    if (it == row.end()) throw std::out_of_range(trial_name(t) + " is not in the brain-token cache");
    out.push_back(it->second);
  }
  return torch::tensor(out, torch::kInt64);
}

void BrainCache::append(const BrainCache& other) {
  if (other.size() == 0) return;
  if (size() == 0) {
    *this = other;
    return;
  }
  if (other.tokens.sizes().slice(1) != tokens.sizes().slice(1) || other.logits.size(1) != logits.size(1))
    throw std::invalid_argument("brain-token cache: rows of another shape cannot be appended");
  const std::int64_t offset = size();
  for (const auto& [t, r] : other.row)
    if (!row.emplace(t, offset + r).second) throw std::invalid_argument(trial_name(t) + " is cached twice");
  tokens = torch::cat({tokens, other.tokens}, 0);
  logits = torch::cat({logits, other.logits}, 0);
  labels = torch::cat({labels, other.labels}, 0);
}

double BrainCache::class_accuracy(const std::vector<eval::TrialId>& trials) const {
  if (trials.empty()) return 0;
  const auto r = rows(trials);
  const auto hits = logits.index_select(0, r).argmax(1).eq(labels.index_select(0, r)).sum().item<double>();
  return hits / static_cast<double>(trials.size());
}

BrainCache cache_brain_tokens(BrainEncoder& encoder, const SubjectData& data,
                              const std::vector<eval::TrialId>& trials) {
  BrainCache cache;
  if (trials.empty()) return cache;
  torch::NoGradGuard no_grad;
  const bool was_training = encoder.is_training();
  encoder.eval();
  const auto [windows, labels] = data.gather(trials);  // (N, 875, 22), (N)
  std::vector<torch::Tensor> token_parts, logit_parts;
  for (std::int64_t b = 0; b < windows.size(0); b += kEncodeBatch) {
    const auto e = std::min<std::int64_t>(b + kEncodeBatch, windows.size(0));
    const EncoderOutput out = encoder.forward(windows.slice(0, b, e));
    token_parts.push_back(out.tokens.to(torch::kFloat32).contiguous());  // (n, patches, token_dim)
    logit_parts.push_back(out.logits.to(torch::kFloat32).contiguous());  // (n, classes)
  }
  encoder.train(was_training);
  cache.tokens = torch::cat(token_parts, 0);
  cache.logits = torch::cat(logit_parts, 0);
  cache.labels = labels.to(torch::kInt64);
  for (std::size_t i = 0; i < trials.size(); ++i) cache.row.emplace(trials[i], static_cast<std::int64_t>(i));
  return cache;
}

PackedPrompts pack_prompts(const std::vector<BlaExample>& examples, int patches,
                           const std::vector<std::vector<std::int64_t>>& appended, int first, int count) {
  const auto batch = static_cast<std::int64_t>(examples.size());
  if (!appended.empty() && appended.size() != examples.size())
    throw std::invalid_argument("pack_prompts: " + std::to_string(appended.size()) + " appended lists for " +
                                std::to_string(examples.size()) + " examples");
  std::int64_t longest = 0;
  for (std::size_t b = 0; b < examples.size(); ++b) {
    const auto& ex = examples[b];
    const auto len = static_cast<std::int64_t>(ex.before_brain.size() + ex.after_brain.size() +
                                               (appended.empty() ? 0 : appended[b].size())) +
                     patches;
    longest = std::max(longest, len);
  }
  PackedPrompts p;
  p.ids = torch::zeros({batch, longest}, torch::kInt64);
  p.brain_at = torch::empty({batch, patches}, torch::kInt64);
  p.predict_at = torch::empty({batch, count}, torch::kInt64);
  auto ids = p.ids.accessor<std::int64_t, 2>();
  auto brain = p.brain_at.accessor<std::int64_t, 2>();
  auto predict = p.predict_at.accessor<std::int64_t, 2>();
  for (std::int64_t b = 0; b < batch; ++b) {
    const auto& ex = examples[static_cast<std::size_t>(b)];
    std::int64_t t = 0;
    for (auto id : ex.before_brain) ids[b][t++] = id;
    for (int k = 0; k < patches; ++k) brain[b][k] = t++;
    for (auto id : ex.after_brain) ids[b][t++] = id;
    const std::int64_t last_prompt = t - 1;
    if (!appended.empty())
      for (auto id : appended[static_cast<std::size_t>(b)]) ids[b][t++] = id;
    for (int k = 0; k < count; ++k) predict[b][k] = last_prompt + first + k;
  }
  return p;
}

torch::Tensor act_logits(BlaModel& model, const PackedPrompts& packed, const torch::Tensor& brain_rows,
                         const ActIds& act_ids) {
  const auto batch = packed.ids.size(0);
  const auto hidden_size = brain_rows.size(2);
  auto embeds = model->lm->embed(packed.ids);  // (B, T, hidden)
  embeds = embeds.scatter(1, packed.brain_at.unsqueeze(-1).expand({batch, packed.brain_at.size(1), hidden_size}),
                          brain_rows.to(embeds.scalar_type()));
  const auto hidden = model->lm->forward_hidden(embeds);  // (B, T, hidden)
  const auto count = packed.predict_at.size(1);
  const auto picked =
      hidden.gather(1, packed.predict_at.unsqueeze(-1).expand({batch, count, hidden_size}));  // (B, count, hidden)
  const auto head = model->lm->head_weight().index_select(0, act_index(act_ids));             // (3, hidden)
  return torch::matmul(picked, head.t()).to(torch::kFloat32);                                  // (B, count, 3)
}

namespace {

// Index of each target among the ACT ids: (B, 3) values 0..2, row-major in `out`.
void act_targets(const BlaExample& ex, const ActIds& act_ids, std::vector<std::int64_t>& out) {
  for (int k = 0; k < 3; ++k) {
    const auto at = std::find(act_ids.begin(), act_ids.end(), ex.targets[static_cast<std::size_t>(k)]);
    if (at == act_ids.end()) throw std::invalid_argument("BLA example: a target is not an ACT id");
    out.push_back(at - act_ids.begin());
  }
}

// Brain rows (B, patches, hidden) for cache rows `rows`, the logits divided by `temperature`.
torch::Tensor cached_brain_rows(BlaModel& model, const BrainCache& cache, const torch::Tensor& rows,
                                const torch::Tensor& temperature) {
  auto logits = cache.logits.index_select(0, rows);  // (B, classes)
  if (temperature.defined()) logits = logits / temperature.unsqueeze(1);
  return model->brain_rows(cache.tokens.index_select(0, rows), torch::softmax(logits, 1),
                           cache.labels.index_select(0, rows));
}

// Twins of a BLA model's projector and LM for the cached loop (the encoder is shared: it is
// frozen and not run), their parameters bound to the model's, and a pool with a thread each.
class CachedReplicas {
 public:
  CachedReplicas(BlaModel& model, int count) : model_(model) {
    if (count < 1) throw std::invalid_argument("replicas must be >= 1, got " + std::to_string(count));
    for (int r = 1; r < count; ++r) {
      BlaModel twin(model->encoder, Qwen3ForCausalLM(model->lm->config(), model->lm->dtype(), /*initialize=*/false));
      twin->brain_input = model->brain_input;
      auto pairs = bind_twin_parameters(*model->projector, *twin->projector);
      const auto lm_pairs = bind_twin_parameters(*model->lm, *twin->lm);
      pairs.insert(pairs.end(), lm_pairs.begin(), lm_pairs.end());
      twins_.push_back({twin, std::move(pairs)});
    }
    if (count > 1) pool_ = std::make_unique<bla::common::ThreadPool>(count);
  }

  int count() const { return static_cast<int>(twins_.size()) + 1; }

  // Runs fn(model_r, r) for r in [0, active) (active <= count()), replica r on its own thread
  // with one LibTorch thread, then adds the twins' gradients to the model's. The first
  // replica's exception is rethrown.
  void run(int active, const std::function<void(BlaModel&, int)>& fn) {
    if (active <= 1) {
      fn(model_, 0);
      return;
    }
    for (int r = 1; r < active; ++r) {
      auto& twin = twins_[static_cast<std::size_t>(r - 1)].module;
      twin->zero_grad();
      twin->train(model_->is_training());
    }
    std::vector<std::exception_ptr> errors(static_cast<std::size_t>(count()));
    pool_->run_per_thread([&](int r) {
      if (r >= active) return;
      at::set_num_threads(1);  // this pool thread's OpenMP team: the replica runs alone on it
      try {
        fn(r == 0 ? model_ : twins_[static_cast<std::size_t>(r - 1)].module, r);
      } catch (...) {
        errors[static_cast<std::size_t>(r)] = std::current_exception();
      }
    });
    for (const auto& e : errors)
      if (e) std::rethrow_exception(e);
    for (int r = 1; r < active; ++r) add_twin_gradients(twins_[static_cast<std::size_t>(r - 1)].parameters);
  }

 private:
  struct Twin {
    BlaModel module;
    TwinParameters parameters;
  };
  BlaModel& model_;
  std::vector<Twin> twins_;
  std::unique_ptr<bla::common::ThreadPool> pool_;
};

}  // namespace

torch::Tensor cached_loss(BlaModel& model, const BrainCache& cache, const torch::Tensor& rows,
                          const std::vector<BlaExample>& examples, const ActIds& act_ids,
                          const torch::Tensor& temperature) {
  const auto batch = static_cast<std::int64_t>(examples.size());
  const auto brain = cached_brain_rows(model, cache, rows, temperature);  // (B, patches, hidden)
  std::vector<std::vector<std::int64_t>> appended;
  std::vector<std::int64_t> targets;
  for (const auto& ex : examples) {
    appended.push_back({ex.targets[0], ex.targets[1]});  // teacher forcing: a0, a1 are inputs
    act_targets(ex, act_ids, targets);
  }
  const auto packed = pack_prompts(examples, static_cast<int>(brain.size(1)), appended, 0, 3);
  const auto out = act_logits(model, packed, brain, act_ids);  // (B, 3, 3)
  return torch::nn::functional::cross_entropy(out.reshape({batch * 3, 3}), torch::tensor(targets, torch::kInt64));
}

namespace {

// shared_prefix_loss over examples each standing for weight[i] identical ones (undefined:
// 1 each): sum_i weight_i CE_i / (3 sum_i weight_i) over their three action tokens.
torch::Tensor weighted_shared_prefix_loss(BlaModel& model, const BrainCache& cache,
                                          const std::vector<std::int64_t>& group_of, const torch::Tensor& rows,
                                          const std::vector<BlaExample>& examples, const ActIds& act_ids,
                                          const torch::Tensor& temperature, const torch::Tensor& weight) {
  const auto n = static_cast<std::int64_t>(examples.size());
  const std::size_t prefix_len = examples.front().before_brain.size();
  std::vector<std::int64_t> prefix_ids;  // (G, P) row-major, one row per group
  std::int64_t groups = 0;
  for (std::size_t i = 0; i < examples.size(); ++i) {
    if (group_of[i] != groups) continue;
    prefix_ids.insert(prefix_ids.end(), examples[i].before_brain.begin(), examples[i].before_brain.end());
    ++groups;
  }
  const auto brain = cached_brain_rows(model, cache, rows, temperature);  // (N, patches, hidden)
  Qwen3KvCache kv;
  kv.set_differentiable(true);
  Qwen3ForwardOptions with_cache;
  with_cache.cache = &kv;
  if (prefix_len > 0) {
    const auto ids = torch::tensor(prefix_ids, torch::kInt64).view({groups, static_cast<std::int64_t>(prefix_len)});
    model->lm->forward_hidden(model->lm->embed(ids), with_cache);  // fills kv with (G, kv_heads, P, head_dim)
    kv.select_batch(torch::tensor(group_of, torch::kInt64));        // -> (N, kv_heads, P, head_dim)
  }
  // The suffixes: brain rows | after_brain | a0 a1, right-padded, continuing the prefixes.
  std::vector<BlaExample> suffixes = examples;
  std::vector<std::vector<std::int64_t>> appended;
  std::vector<std::int64_t> targets;
  for (auto& ex : suffixes) {
    ex.before_brain.clear();
    appended.push_back({ex.targets[0], ex.targets[1]});
    act_targets(ex, act_ids, targets);
  }
  const auto packed = pack_prompts(suffixes, static_cast<int>(brain.size(1)), appended, 0, 3);
  const auto hidden_size = brain.size(2);
  auto embeds = model->lm->embed(packed.ids);  // (N, S, hidden)
  embeds = embeds.scatter(1, packed.brain_at.unsqueeze(-1).expand({n, packed.brain_at.size(1), hidden_size}),
                          brain.to(embeds.scalar_type()));
  const auto hidden = model->lm->forward_hidden(embeds, prefix_len > 0 ? with_cache : Qwen3ForwardOptions{});
  const auto picked = hidden.gather(1, packed.predict_at.unsqueeze(-1).expand({n, 3, hidden_size}));  // (N, 3, hidden)
  const auto head = model->lm->head_weight().index_select(0, act_index(act_ids));                   // (3, hidden)
  const auto logits = torch::matmul(picked, head.t()).to(torch::kFloat32);                          // (N, 3, 3)
  const auto target = torch::tensor(targets, torch::kInt64);                                        // (3N)
  if (!weight.defined()) return torch::nn::functional::cross_entropy(logits.reshape({n * 3, 3}), target);
  const auto per_token = torch::nn::functional::cross_entropy(
      logits.reshape({n * 3, 3}), target, torch::nn::functional::CrossEntropyFuncOptions().reduction(torch::kNone));
  return (per_token.view({n, 3}).sum(1) * weight).sum() / (3.0 * weight.sum());
}

}  // namespace

torch::Tensor shared_prefix_loss(BlaModel& model, const BrainCache& cache, const std::vector<std::int64_t>& group_of,
                                 const torch::Tensor& rows, const std::vector<BlaExample>& examples,
                                 const ActIds& act_ids, const torch::Tensor& temperature) {
  if (group_of.size() != examples.size())
    throw std::invalid_argument("shared_prefix_loss: a group index per example is needed");
  if (examples.empty()) throw std::invalid_argument("shared_prefix_loss: no examples");
  const std::size_t prefix_len = examples.front().before_brain.size();
  std::int64_t groups = 0;
  for (std::size_t i = 0; i < examples.size(); ++i) {
    if (examples[i].before_brain.size() != prefix_len)
      throw std::invalid_argument("shared_prefix_loss: the prefixes of a batch must have one length");
    if (group_of[i] == groups) {
      ++groups;
    } else if (group_of[i] > groups || group_of[i] < 0) {
      throw std::invalid_argument("shared_prefix_loss: groups must be numbered 0, 1, ... in order of appearance");
    }
  }
  if (bla::policy::reads_tokens(model->brain_input))
    return weighted_shared_prefix_loss(model, cache, group_of, rows, examples, act_ids, temperature, {});
  // The LM reads one class row per example (the decoded class, which no temperature changes,
  // or the true class): examples of one group with the same class, after_brain and targets
  // are the same sequence, so each distinct one runs once, weighted by its count. Same loss
  // and gradient as running every copy.
  const auto classes = (model->brain_input == bla::policy::BrainInput::OracleClass
                            ? cache.labels.index_select(0, rows)
                            : cache.logits.index_select(0, rows).argmax(1))
                           .contiguous();  // (N)
  const auto* cls = classes.data_ptr<std::int64_t>();
  std::map<std::tuple<std::int64_t, std::int64_t, std::vector<std::int64_t>, std::array<std::int64_t, 3>>, std::size_t>
      first_of;
  std::vector<std::size_t> kept;
  std::vector<float> counts;
  for (std::size_t i = 0; i < examples.size(); ++i) {
    const auto key = std::make_tuple(group_of[i], cls[i], examples[i].after_brain, examples[i].targets);
    const auto [it, fresh] = first_of.emplace(key, kept.size());
    if (fresh) {
      kept.push_back(i);
      counts.push_back(1.0f);
    } else {
      counts[it->second] += 1.0f;
    }
  }
  if (kept.size() == examples.size())
    return weighted_shared_prefix_loss(model, cache, group_of, rows, examples, act_ids, temperature, {});
  std::vector<BlaExample> unique;
  std::vector<std::int64_t> unique_group;
  std::vector<std::int64_t> picked;
  for (std::size_t i : kept) {
    unique.push_back(examples[i]);
    unique_group.push_back(group_of[i]);  // first copies keep the groups' order of appearance
    picked.push_back(static_cast<std::int64_t>(i));
  }
  const auto index = torch::tensor(picked, torch::kInt64);
  return weighted_shared_prefix_loss(model, cache, unique_group, rows.index_select(0, index), unique, act_ids,
                                     temperature.defined() ? temperature.index_select(0, index) : torch::Tensor(),
                                     torch::tensor(counts));
}

std::vector<double> routing_error_by_style(const std::vector<eval::Sample>& samples,
                                           const std::vector<eval::Decision>& decisions,
                                           const std::vector<actions::Phrasing>& styles) {
  std::vector<double> wrong(styles.size(), 0.0), seen(styles.size(), 0.0);
  for (std::size_t i = 0; i < samples.size(); ++i) {
    const auto at = std::find(styles.begin(), styles.end(), samples[i].phrasing);
    const auto& d = decisions[i];
    if (at == styles.end() || d.decoded_class < 0) continue;
    const auto k = static_cast<std::size_t>(at - styles.begin());
    seen[k] += 1;
    const auto expected = actions::action_tokens(actions::mapping_at(d.mapping)[static_cast<std::size_t>(d.decoded_class)]);
    wrong[k] += d.predicted == expected ? 0.0 : 1.0;
  }
  for (std::size_t k = 0; k < styles.size(); ++k) wrong[k] = seen[k] > 0 ? wrong[k] / seen[k] : 0.0;
  return wrong;
}

std::vector<eval::Decision> decide_bla_cached(BlaModel& model, const BrainCache& cache,
                                              const std::vector<eval::Sample>& samples, ExampleBuilder& builder,
                                              const ActIds& act_ids) {
  std::vector<eval::Decision> decisions(samples.size());
  if (samples.empty()) return decisions;
  torch::NoGradGuard no_grad;
  model->eval();
  const auto patches = static_cast<int>(cache.tokens.size(1));
  // Prompts of one length decode together with a KV cache: the whole prompt once, then one
  // position per chosen token.
  std::vector<BlaExample> examples;
  std::map<std::size_t, std::vector<std::size_t>> by_length;
  for (std::size_t i = 0; i < samples.size(); ++i) {
    examples.push_back(builder.make(samples[i]));
    by_length[examples.back().before_brain.size() + examples.back().after_brain.size()].push_back(i);
  }
  const auto act = act_index(act_ids);
  const auto head = model->lm->head_weight().index_select(0, act);  // (3, hidden)
  for (const auto& [length, members] : by_length) {
    for (std::size_t begin = 0; begin < members.size(); begin += kDecodeBatch) {
      const std::size_t end = std::min(members.size(), begin + kDecodeBatch);
      std::vector<BlaExample> chunk;
      std::vector<eval::TrialId> trials;
      for (std::size_t j = begin; j < end; ++j) {
        chunk.push_back(examples[members[j]]);
        trials.push_back(samples[members[j]].trial);
      }
      const auto n = static_cast<std::int64_t>(chunk.size());
      const auto rows = cache.rows(trials);
      const auto brain = cached_brain_rows(model, cache, rows, {});             // (n, patches, hidden)
      const auto decoded = cache.logits.index_select(0, rows).argmax(1).contiguous();  // (n)
      const auto packed = pack_prompts(chunk, patches, {}, 0, 1);
      auto embeds = model->lm->embed(packed.ids);  // (n, L, hidden)
      embeds = embeds.scatter(1, packed.brain_at.unsqueeze(-1).expand({n, patches, brain.size(2)}),
                              brain.to(embeds.scalar_type()));
      Qwen3KvCache kv;
      Qwen3ForwardOptions with_cache;
      with_cache.cache = &kv;
      auto hidden = model->lm->forward_hidden(embeds, with_cache).select(1, embeds.size(1) - 1);  // (n, hidden)
      std::vector<actions::Tokens> values(static_cast<std::size_t>(n));
      for (int step = 0; step < actions::kNumTokens; ++step) {
        const auto best = torch::matmul(hidden, head.t()).argmax(1).contiguous();  // (n)
        const auto* v = best.data_ptr<std::int64_t>();
        for (std::int64_t b = 0; b < n; ++b)
          values[static_cast<std::size_t>(b)][static_cast<std::size_t>(step)] = static_cast<std::uint8_t>(v[b]);
        if (step + 1 < actions::kNumTokens)
          hidden = model->lm->forward_hidden(model->lm->embed(act.index_select(0, best).unsqueeze(1)), with_cache)
                       .select(1, 0);  // (n, hidden)
      }
      const auto* dec = decoded.data_ptr<std::int64_t>();
      for (std::size_t j = begin; j < end; ++j) {
        const std::size_t i = members[j];
        const eval::Sample& s = samples[i];
        eval::Decision& d = decisions[i];
        d.true_class = s.trial.label;
        d.decoded_class = static_cast<int>(dec[j - begin]);
        d.predicted = values[j - begin];
        d.mapping = s.mapping;
        d.held_out_mapping = s.held_out_mapping;
        d.held_out_phrasing = s.held_out_phrasing;
      }
    }
  }
  return decisions;
}

BlaTrainResult train_bla_cached(BlaModel& model, const BrainCache& cache, const eval::TrialSplit& split,
                                const eval::MappingSplit& mappings, const bla::lm::Tokenizer& tokenizer,
                                const ActIds& act_ids, actions::PromptLayout layout, const BlaTrainOptions& options) {
  if (split.train.empty()) throw std::invalid_argument("no training trials");
  if (options.epochs < 1 || options.batch < 1 || options.per_trial < 1 || options.validation_per_trial < 1 ||
      options.instruction_group < 1)
    throw std::invalid_argument("epochs, batch, samples per trial and the instruction group must be >= 1");
  if (!(options.max_temperature >= 1)) throw std::invalid_argument("the maximum temperature must be >= 1");
  if (options.replicas < 0) throw std::invalid_argument("replicas must be >= 0");
  // Built before the seed: a twin's projector draws its (overwritten) initial weights.
  CachedReplicas replicas(model, options.replicas > 0 ? options.replicas : std::max(1, options.threads));
  set_training_threads(std::max(1, options.threads / replicas.count()));
  torch::manual_seed(options.seed);
  // The encoder is frozen: only the projector (with the class embedding) and the LM learn.
  std::vector<torch::Tensor> params;
  for (auto& p : model->projector->parameters()) params.push_back(p);
  for (auto& p : model->lm->parameters()) params.push_back(p);
  if (options.parallel) {
    options.parallel->broadcast_module(*model->projector);
    options.parallel->broadcast_module(*model->lm);
  }
  torch::optim::AdamW optimizer(params, torch::optim::AdamWOptions(options.lr).weight_decay(options.weight_decay));
  std::vector<double> phrasing_weights;  // per mappings.train_phrasings entry; empty: uniform
  if (!options.phrasing_weights.empty()) {
    for (const auto& [style, weight] : options.phrasing_weights)
      if (std::find(mappings.train_phrasings.begin(), mappings.train_phrasings.end(), style) ==
          mappings.train_phrasings.end())
        throw std::invalid_argument(std::string("phrasing weight for '") + actions::to_string(style) +
                                    "', which is not a training style");
    for (auto style : mappings.train_phrasings) {
      const auto it = options.phrasing_weights.find(style);
      phrasing_weights.push_back(it == options.phrasing_weights.end() ? 1.0 : it->second);
    }
  }
  ExampleBuilder builder(tokenizer, act_ids, layout);
  if (options.distractor_rate > 0)
    builder.set_distractors(distractor_words(tokenizer, mappings.held_out_phrasings), options.distractor_rate);
  const auto validation = split.validation.empty()
                              ? std::vector<eval::Sample>{}
                              : eval::expand_test(split.validation, mappings, options.validation_per_trial,
                                                  options.seed + kValidationSeedOffset);
  // Steps per epoch, for the schedule: batches are whole groups of one prefix length, so the
  // count is known only per epoch; the estimate from the example count is close.
  const double per_epoch = static_cast<double>(split.train.size()) * options.per_trial;
  const double total_steps = std::max(1.0, std::ceil(per_epoch / options.batch) * options.epochs);
  const double warmup = std::max(1.0, 0.05 * total_steps);
  BlaTrainResult result;
  std::vector<torch::Tensor> best;
  double best_val = -1;
  bla::common::SplitMix64 rng(options.seed);  // shuffles and temperatures, independent of torch
  double train_seconds = 0;
  std::size_t trained = 0, step = 0;
  for (int epoch = 1; epoch <= options.epochs; ++epoch) {
    // Clauses per training instruction: 1, 2, 3 during the curriculum, then all four.
    const int clauses = epoch <= options.curriculum_epochs
                            ? 1 + (3 * (epoch - 1)) / std::max(1, options.curriculum_epochs)
                            : actions::kNumClasses;
    const auto groups = eval::expand_training_groups(split.train, mappings, options.per_trial,
                                                     options.instruction_group,
                                                     options.seed + static_cast<std::uint64_t>(epoch), clauses,
                                                     phrasing_weights);
    std::vector<eval::Sample> flat;
    for (const auto& g : groups) flat.insert(flat.end(), g.begin(), g.end());
    eval::check_no_leak(split, flat, mappings);
    // Batches: groups of one prefix length, up to `batch` examples, in shuffled order.
    std::map<std::size_t, std::vector<std::size_t>> by_prefix;
    std::vector<std::vector<BlaExample>> group_examples(groups.size());
    for (std::size_t g = 0; g < groups.size(); ++g) {
      for (const auto& s : groups[g]) {
        BlaExample ex = builder.make_training(s);
        if (options.follow_decoded) {
          const auto decoded = cache.logits[cache.row.at(s.trial)].argmax().item<std::int64_t>();
          const auto tokens =
              actions::action_tokens(actions::mapping_at(s.mapping)[static_cast<std::size_t>(decoded)]);
          for (std::size_t k = 0; k < ex.targets.size(); ++k) ex.targets[k] = act_ids[tokens[k]];
        }
        group_examples[g].push_back(ex);
      }
      by_prefix[group_examples[g].front().before_brain.size()].push_back(g);
    }
    std::vector<std::vector<std::size_t>> batches;
    for (auto& [length, members] : by_prefix) {
      rng.shuffle(members);
      batches.emplace_back();
      std::size_t filled = 0;
      for (std::size_t g : members) {
        if (filled >= static_cast<std::size_t>(options.batch)) {
          batches.emplace_back();
          filled = 0;
        }
        batches.back().push_back(g);
        filled += groups[g].size();
      }
    }
    rng.shuffle(batches);
    model->train();
    const auto t0 = Clock::now();
    double loss_sum = 0;
    std::size_t done = 0;
    const std::size_t n = flat.size();
    for (const auto& batch : batches) {
      std::size_t global = 0;
      for (std::size_t g : batch) global += groups[g].size();
      // This process's share of the batch's groups (all of them when alone).
      std::vector<std::size_t> mine;
      if (options.parallel) {
        for (std::size_t k : options.parallel->shard(batch.size())) mine.push_back(k);
      } else {
        for (std::size_t k = 0; k < batch.size(); ++k) mine.push_back(k);
      }
      ++step;
      const double lr = step <= warmup ? options.lr * static_cast<double>(step) / warmup
                                       : options.lr * 0.5 *
                                             (1.0 + std::cos(M_PI * std::min(1.0, (static_cast<double>(step) - warmup) /
                                                                                      std::max(1.0, total_steps - warmup))));
      for (auto& group : optimizer.param_groups()) static_cast<torch::optim::AdamWOptions&>(group.options()).lr(lr);
      optimizer.zero_grad();
      // Temperatures for every example of the batch, drawn on every rank alike.
      std::vector<std::vector<float>> temperatures;
      for (std::size_t g : batch) {
        temperatures.emplace_back(groups[g].size(), 1.0f);
        if (options.max_temperature > 1)
          for (auto& t : temperatures.back())
            t = static_cast<float>(1.0 + (options.max_temperature - 1.0) * rng.uniform());
      }
      double batch_loss = 0;
      if (!mine.empty()) {
        // Replica r takes groups [n r / active, n (r + 1) / active) of this process's n:
        // contiguous, fixed for given inputs, about equal shares (groups hold up to
        // instruction_group examples each).
        const int active = static_cast<int>(std::min<std::size_t>(replicas.count(), mine.size()));
        const auto first_group = [&](int r) { return mine.size() * static_cast<std::size_t>(r) / active; };
        std::vector<double> losses(static_cast<std::size_t>(active), 0.0);
        replicas.run(active, [&](BlaModel& m, int r) {
          std::vector<BlaExample> examples;
          std::vector<eval::TrialId> trials;
          std::vector<std::int64_t> group_of;
          std::vector<float> temps;
          for (std::size_t j = first_group(r); j < first_group(r + 1); ++j) {
            const std::size_t g = batch[mine[j]];
            for (std::size_t e = 0; e < groups[g].size(); ++e) {
              examples.push_back(group_examples[g][e]);
              trials.push_back(groups[g][e].trial);
              group_of.push_back(static_cast<std::int64_t>(j - first_group(r)));
              temps.push_back(temperatures[mine[j]][e]);
            }
          }
          const auto temperature = options.max_temperature > 1 ? torch::tensor(temps) : torch::Tensor();
          const auto loss = shared_prefix_loss(m, cache, group_of, cache.rows(trials), examples, act_ids, temperature);
          const double share = static_cast<double>(examples.size()) / static_cast<double>(global);
          (loss * share).backward();
          losses[static_cast<std::size_t>(r)] = loss.item<double>() * static_cast<double>(examples.size());
        });
        for (double l : losses) batch_loss += l;
      }
      if (options.parallel) {
        options.parallel->allreduce_gradients(params);
        batch_loss = options.parallel->allreduce_sum(batch_loss);
      }
      // Clipped at norm 1: the loss spikes of a small LM learning to route otherwise undo epochs.
      torch::nn::utils::clip_grad_norm_(params, 1.0);
      optimizer.step();
      loss_sum += batch_loss;
      done += global;
      if (options.progress) draw_progress(epoch, options.epochs, done, n, loss_sum / static_cast<double>(done));
    }
    const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    train_seconds += seconds;
    trained += n;
    std::optional<eval::Metrics> val;
    if (!validation.empty()) {
      const auto decisions = decide_bla_cached(model, cache, validation, builder, act_ids);
      val = eval::compute_metrics(decisions);
      if (options.adapt_phrasing_weights) {
        const auto errors = routing_error_by_style(validation, decisions, mappings.train_phrasings);
        phrasing_weights.resize(mappings.train_phrasings.size());
        std::string line = "  next epoch's styles:";
        for (std::size_t k = 0; k < errors.size(); ++k) {
          const auto it = options.phrasing_weights.find(mappings.train_phrasings[k]);
          phrasing_weights[k] = (it == options.phrasing_weights.end() ? 1.0 : it->second) * (0.1 + errors[k]);
          line += std::string(" ") + actions::to_string(mappings.train_phrasings[k]) + " " +
                  std::to_string(phrasing_weights[k]).substr(0, 5);
        }
        if (options.progress) std::fprintf(stderr, "%s\n", line.c_str());
      }
    }
    // Curriculum epochs train on partial instructions: the selection starts after them.
    detail::finish_bla_epoch(model, options, epoch, loss_sum, n, seconds, val ? &*val : nullptr,
                             epoch > options.curriculum_epochs,
                             clauses < actions::kNumClasses ? "  (curriculum: " + std::to_string(clauses) + " clauses)"
                                                            : std::string(),
                             result, best_val, best);
  }
  restore(*model, best);
  model->eval();
  result.windows_per_second = train_seconds > 0 ? static_cast<double>(trained) / train_seconds : 0;
  result.seconds_per_epoch = train_seconds / static_cast<double>(options.epochs);
  return result;
}

}  // namespace bla::train
