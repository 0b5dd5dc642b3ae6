#include "bla_drone/dashboard/dashboard.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <complex>
#include <cstdio>
#include <limits>
#include <opencv2/imgproc.hpp>

namespace bla::dashboard {

namespace {

const cv::Scalar kBackground(28, 28, 28);
const cv::Scalar kPanel(44, 44, 44);
const cv::Scalar kText(235, 235, 235);
const cv::Scalar kDim(150, 150, 150);
const cv::Scalar kTrace(120, 220, 120);
const cv::Scalar kBar(200, 140, 60);       // a class bar
const cv::Scalar kPredicted(60, 200, 60);  // the predicted class's bar
const cv::Scalar kTrue(0, 220, 255);       // the true class marker (yellow)
const cv::Scalar kMu(230, 160, 60);
const cv::Scalar kBeta(90, 110, 240);
const cv::Scalar kWarn(60, 60, 240);
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;

// Lower-case without punctuation: "EEG-C3" and "c3" are the same electrode.
std::string key(const std::string& label) {
  std::string out;
  for (unsigned char c : label)
    if (std::isalnum(c)) out.push_back(static_cast<char>(std::tolower(c)));
  if (out.size() > 3 && out.compare(0, 3, "eeg") == 0) out.erase(0, 3);
  return out;
}

void text(cv::Mat& frame, const std::string& s, cv::Point at, double scale = 0.45,
          const cv::Scalar& color = kText, int thickness = 1) {
  cv::putText(frame, s, at, kFont, scale, color, thickness, cv::LINE_AA);
}

std::string fmt(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

// Text cut to fit `width` pixels at `scale`.
std::string fit(const std::string& s, int width, double scale) {
  std::string out = s;
  int base = 0;
  while (!out.empty() && cv::getTextSize(out, kFont, scale, 1, &base).width > width) out.pop_back();
  if (out.size() < s.size() && out.size() > 3) out.replace(out.size() - 3, 3, "...");
  return out;
}

const char* kShortClass[] = {"left", "right", "feet", "tongue"};

}  // namespace

Dashboard::Dashboard(DashboardOptions options) : options_(std::move(options)) {
  if (options_.width < 480 || options_.height < 270)
    throw DashboardError("dashboard frame must be at least 480 x 270, got " + std::to_string(options_.width) +
                         " x " + std::to_string(options_.height));
  if (options_.channels.empty()) throw DashboardError("dashboard needs at least one EEG channel to show");
  if (!(options_.seconds > 0) || !(options_.band_seconds > 0) || !(options_.sample_rate > 0))
    throw DashboardError("dashboard spans and rate must be > 0");
  rate_ = options_.sample_rate;
  capacity_ = static_cast<std::size_t>(std::ceil(std::max(options_.seconds, options_.band_seconds) * rate_));
  traces_.assign(options_.channels.size(), {});
}

void Dashboard::add_samples(const std::vector<float>& data, std::size_t n_samples,
                            const std::vector<std::string>& labels, double sample_rate) {
  const std::size_t cols = labels.size();
  if (data.size() != n_samples * cols)
    throw DashboardError("EEG chunk: " + std::to_string(data.size()) + " values for " +
                         std::to_string(n_samples) + " samples x " + std::to_string(cols) + " channels");
  if (!(sample_rate > 0)) throw DashboardError("EEG chunk: sample rate must be > 0");
  if (std::fabs(sample_rate - rate_) > 1e-6 * rate_) {
    // Another rate: the time axis changes, the history does not carry over.
    rate_ = sample_rate;
    capacity_ =
        static_cast<std::size_t>(std::ceil(std::max(options_.seconds, options_.band_seconds) * rate_));
    for (auto& t : traces_) t.clear();
  }
  for (std::size_t k = 0; k < options_.channels.size(); ++k) {
    int col = -1;
    for (std::size_t c = 0; c < cols && col < 0; ++c)
      if (labels[c] == options_.channels[k]) col = static_cast<int>(c);
    for (std::size_t c = 0; c < cols && col < 0; ++c)
      if (key(labels[c]) == key(options_.channels[k])) col = static_cast<int>(c);
    std::deque<float>& trace = traces_[k];
    for (std::size_t r = 0; r < n_samples; ++r)
      trace.push_back(col < 0 ? std::numeric_limits<float>::quiet_NaN()
                              : data[r * cols + static_cast<std::size_t>(col)]);
    while (trace.size() > capacity_) trace.pop_front();
  }
  samples_seen_ += static_cast<std::int64_t>(n_samples);
}

void Dashboard::set_tokens(const TokensView& tokens) {
  tokens_ = tokens;
  score_.on_window(tokens.window_end_sample, tokens.window_kind == "cue", tokens.true_class, tokens.predicted_class);
}
void Dashboard::set_mapping(const MappingView& mapping) { mapping_ = mapping; }
void Dashboard::set_action(const ActionView& action) {
  action_ = action;
  // Scored against the mapping shown, when its four actions are known names.
  if (mapping_ && mapping_->actions.size() == static_cast<std::size_t>(actions::kNumClasses) &&
      action.window_end_sample > 0) {
    actions::Mapping m{};
    bool known = true;
    for (int c = 0; c < actions::kNumClasses && known; ++c) {
      const auto a = actions::action_from_name(mapping_->actions[static_cast<std::size_t>(c)]);
      known = a.has_value();
      if (a) m[static_cast<std::size_t>(c)] = *a;
    }
    if (known) score_.on_decision(action.window_end_sample, m, actions::action_from_name(action.action));
  }
}
void Dashboard::set_status(const std::string& status) { status_ = status; }

// ---------------------------------------------------------------------------- layout

cv::Rect Dashboard::eeg_rect() const {
  const int w = options_.width, h = options_.height;
  return {8, 30, w * 5 / 8 - 12, h * 6 / 10 - 34};
}
cv::Rect Dashboard::band_rect() const {
  const cv::Rect e = eeg_rect();
  return {e.x, e.y + e.height + 8, e.width, options_.height - (e.y + e.height + 8) - 8};
}
cv::Rect Dashboard::probability_slot(int i) const {
  const int x0 = options_.width * 5 / 8 + 4, w = options_.width - x0 - 8;
  const int top = 30 + 26, bottom = 30 + options_.height * 4 / 10 - 40;
  const int slot = w / 4;
  return {x0 + i * slot + slot / 6, top, slot * 2 / 3, bottom - top};
}
cv::Rect Dashboard::mapping_rect() const {
  const int x0 = options_.width * 5 / 8 + 4, w = options_.width - x0 - 8;
  const int y0 = 30 + options_.height * 4 / 10 + 8;
  return {x0, y0, w, options_.height * 25 / 100};
}
cv::Rect Dashboard::action_rect() const {
  const cv::Rect m = mapping_rect();
  const int y0 = m.y + m.height + 8;
  return {m.x, y0, m.width, options_.height - y0 - 8};
}

// ---------------------------------------------------------------------------- band power

std::vector<BandPower> Dashboard::band_powers() const {
  std::vector<BandPower> out;
  const std::size_t n = static_cast<std::size_t>(std::llround(options_.band_seconds * rate_));
  for (std::size_t k = 0; k < traces_.size(); ++k) {
    BandPower bp;
    bp.channel = options_.channels[k];
    const std::deque<float>& t = traces_[k];
    if (t.size() >= n && n >= 16) {
      std::vector<double> x(t.end() - static_cast<std::ptrdiff_t>(n), t.end());
      double sum = 0;
      std::size_t finite = 0;
      for (double v : x)
        if (std::isfinite(v)) sum += v, ++finite;
      // More than a quarter missing: no estimate worth showing.
      if (finite * 4 >= n * 3) {
        const double mean = sum / static_cast<double>(finite);
        double w2 = 0;
        for (std::size_t i = 0; i < n; ++i) {
          const double w = 0.5 - 0.5 * std::cos(2 * M_PI * static_cast<double>(i) / static_cast<double>(n));
          x[i] = std::isfinite(x[i]) ? (x[i] - mean) * w : 0.0;  // Hann, missing samples as the mean
          w2 += w * w;
        }
        // One-sided periodogram bins: P_k = 2 |X_k|^2 / (N * sum w^2), summed over a band
        // gives the band's mean power in uV^2 (Parseval).
        const auto band = [&](double f0, double f1) {
          double p = 0;
          const double df = rate_ / static_cast<double>(n);
          for (std::size_t b = static_cast<std::size_t>(std::ceil(f0 / df));
               b <= static_cast<std::size_t>(std::floor(f1 / df)) && b < n / 2; ++b) {
            std::complex<double> acc = 0;
            const double step = -2 * M_PI * static_cast<double>(b) / static_cast<double>(n);
            for (std::size_t i = 0; i < n; ++i) acc += x[i] * std::polar(1.0, step * static_cast<double>(i));
            p += 2 * std::norm(acc) / (static_cast<double>(n) * w2);
          }
          return p;
        };
        bp.mu = band(8, 12);
        bp.beta = band(13, 30);
        bp.valid = true;
      }
    }
    out.push_back(bp);
  }
  return out;
}

// ---------------------------------------------------------------------------- drawing

void Dashboard::draw_eeg(cv::Mat& frame) const {
  const cv::Rect r = eeg_rect();
  cv::rectangle(frame, r, kPanel, cv::FILLED);
  text(frame, "EEG (" + fmt("%.0f", options_.seconds) + " s)", {r.x + 6, r.y + 16}, 0.45, kDim);
  const int lanes = static_cast<int>(traces_.size());
  const int lane_h = (r.height - 20) / lanes;
  const std::size_t span = static_cast<std::size_t>(std::llround(options_.seconds * rate_));
  for (int k = 0; k < lanes; ++k) {
    const int top = r.y + 20 + k * lane_h, mid = top + lane_h / 2;
    cv::line(frame, {r.x + 50, mid}, {r.x + r.width - 4, mid}, cv::Scalar(70, 70, 70), 1);
    text(frame, options_.channels[k], {r.x + 6, mid + 5});
    const std::deque<float>& t = traces_[k];
    const std::size_t n = std::min(t.size(), span);
    if (n < 2) continue;
    const std::size_t first = t.size() - n;
    // Scale: the largest finite deviation from the finite mean fills the lane.
    double sum = 0, dev = 0;
    std::size_t finite = 0;
    bool any_bad = false;
    for (std::size_t i = first; i < t.size(); ++i) {
      if (std::isfinite(t[i])) {
        sum += t[i];
        ++finite;
      } else {
        any_bad = true;
      }
    }
    if (finite == 0) {
      text(frame, "no data", {r.x + 60, mid - 4}, 0.45, kWarn);
      continue;
    }
    const double mean = sum / static_cast<double>(finite);
    for (std::size_t i = first; i < t.size(); ++i)
      if (std::isfinite(t[i])) dev = std::max(dev, std::fabs(t[i] - mean));
    const double half = lane_h * 0.45;
    const double scale = dev > 1e-9 ? half / dev : 0.0;
    const double x0 = r.x + 50, width = r.width - 54;
    // Newest sample at the right edge; x by position in the span.
    const auto px = [&](std::size_t i) {
      const double age = static_cast<double>(t.size() - 1 - i);
      return cv::Point(
          static_cast<int>(std::lround(x0 + width * (1.0 - age / static_cast<double>(span - 1)))),
          static_cast<int>(std::lround(mid - (t[i] - mean) * scale)));
    };
    for (std::size_t i = first + 1; i < t.size(); ++i)
      if (std::isfinite(t[i - 1]) && std::isfinite(t[i]))
        cv::line(frame, px(i - 1), px(i), kTrace, 1, cv::LINE_AA);
    text(frame, fmt("+-%.0f uV", dev), {r.x + r.width - 80, top + 14}, 0.38, kDim);
    if (any_bad) text(frame, "NaN", {r.x + 6, mid + 20}, 0.4, kWarn);
  }
}

void Dashboard::draw_bands(cv::Mat& frame) const {
  const cv::Rect r = band_rect();
  cv::rectangle(frame, r, kPanel, cv::FILLED);
  text(frame, "band power (last " + fmt("%.0f", options_.band_seconds) + " s, dB uV^2)", {r.x + 6, r.y + 16},
       0.45, kDim);
  text(frame, "mu 8-12 Hz", {r.x + r.width - 200, r.y + 16}, 0.4, kMu);
  text(frame, "beta 13-30 Hz", {r.x + r.width - 110, r.y + 16}, 0.4, kBeta);
  const std::vector<BandPower> bands = band_powers();
  const int groups = static_cast<int>(bands.size());
  const int gw = (r.width - 20) / groups;
  const int top = r.y + 26, bottom = r.y + r.height - 22;
  constexpr double kLow = -10, kHigh = 30;  // dB range of the bars
  for (int g = 0; g < groups; ++g) {
    const int x = r.x + 10 + g * gw;
    text(frame, bands[g].channel, {x + gw / 2 - 10, r.y + r.height - 6});
    if (!bands[g].valid) {
      text(frame, "n/a", {x + gw / 2 - 12, (top + bottom) / 2}, 0.45, kDim);
      continue;
    }
    const double values[2] = {bands[g].mu, bands[g].beta};
    for (int b = 0; b < 2; ++b) {
      const double db = 10 * std::log10(std::max(values[b], 1e-12));
      const double f = std::clamp((db - kLow) / (kHigh - kLow), 0.0, 1.0);
      const int bx = x + gw / 6 + b * (gw / 3), bw = gw / 4;
      const int bh = static_cast<int>(std::lround(f * (bottom - top - 14)));
      cv::rectangle(frame, cv::Rect(bx, bottom - bh, bw, bh), b == 0 ? kMu : kBeta, cv::FILLED);
      text(frame, fmt("%.1f", db), {bx, bottom - bh - 3}, 0.35, kText);
    }
  }
}

void Dashboard::draw_probabilities(cv::Mat& frame) const {
  const int x0 = options_.width * 5 / 8 + 4, w = options_.width - x0 - 8;
  const cv::Rect panel(x0, 30, w, options_.height * 4 / 10);
  cv::rectangle(frame, panel, kPanel, cv::FILLED);
  std::string title = "class probabilities";
  if (tokens_) title += " (" + tokens_->window_kind + " @" + std::to_string(tokens_->window_end_sample) + ")";
  text(frame, fit(title, w - 12, 0.45), {x0 + 6, 46}, 0.45, kDim);
  for (int i = 0; i < 4; ++i) {
    const cv::Rect slot = probability_slot(i);
    cv::rectangle(frame, slot, cv::Scalar(60, 60, 60), cv::FILLED);
    double p = 0;
    if (tokens_ && i < static_cast<int>(tokens_->probabilities.size()) &&
        std::isfinite(tokens_->probabilities[i]))
      p = std::clamp(static_cast<double>(tokens_->probabilities[i]), 0.0, 1.0);
    const int bh = static_cast<int>(std::lround(p * slot.height));
    const bool predicted = tokens_ && tokens_->predicted_class == i;
    if (bh > 0)
      cv::rectangle(frame, cv::Rect(slot.x, slot.y + slot.height - bh, slot.width, bh),
                    predicted ? kPredicted : kBar, cv::FILLED);
    text(frame, kShortClass[i], {slot.x - 2, slot.y + slot.height + 14}, 0.42,
         predicted ? kPredicted : kText);
    if (tokens_) text(frame, fmt("%.2f", p), {slot.x, slot.y + slot.height + 28}, 0.38, kDim);
    if (tokens_ && tokens_->true_class == i) {
      // A yellow triangle left of the slot, at the top: the trial's cue.
      const std::vector<cv::Point> tri{
          {slot.x - 9, slot.y}, {slot.x - 2, slot.y + 6}, {slot.x - 9, slot.y + 12}};
      cv::fillConvexPoly(frame, tri, kTrue, cv::LINE_AA);
      text(frame, "true", {slot.x, slot.y - 4}, 0.38, kTrue);
    }
  }
  if (!tokens_) text(frame, "waiting for bla/brain_tokens", {x0 + 10, 30 + panel.height / 2}, 0.45, kDim);
}

void Dashboard::draw_mapping(cv::Mat& frame) const {
  const cv::Rect r = mapping_rect();
  cv::rectangle(frame, r, kPanel, cv::FILLED);
  if (!mapping_) {
    text(frame, "mapping: waiting for bla/mapping", {r.x + 6, r.y + 18}, 0.45, kDim);
    return;
  }
  text(frame, "mapping #" + std::to_string(mapping_->index), {r.x + 6, r.y + 18}, 0.45, kDim);
  const int line = std::max(14, (r.height - 26) / 4);
  for (std::size_t i = 0; i < mapping_->classes.size() && i < 4; ++i) {
    const std::string a = i < mapping_->actions.size() ? mapping_->actions[i] : "?";
    const bool active = action_ && action_->mi_class == mapping_->classes[i];
    text(frame, fit(mapping_->classes[i] + "  ->  " + a, r.width - 12, 0.48),
         {r.x + 10, r.y + 26 + static_cast<int>(i + 1) * line - 4}, 0.48, active ? kPredicted : kText);
  }
}

void Dashboard::draw_action(cv::Mat& frame) const {
  const cv::Rect r = action_rect();
  cv::rectangle(frame, r, kPanel, cv::FILLED);
  int y = r.y + 20;
  if (!action_) {
    text(frame, "action: waiting for bla/action", {r.x + 6, y}, 0.45, kDim);
  } else {
    std::string tokens = "[";
    for (std::size_t i = 0; i < action_->tokens.size(); ++i)
      tokens += (i ? "," : "") + std::to_string(action_->tokens[i]);
    tokens += "]";
    text(frame, fit("action: " + action_->action + " " + tokens, r.width - 12, 0.55), {r.x + 6, y}, 0.55,
         kText, 1);
    y += 20;
    text(frame,
         fit("class: " + (action_->mi_class.empty() ? std::string("none") : action_->mi_class), r.width - 12,
             0.45),
         {r.x + 6, y});
  }
  y += 20;
  std::string cls = "predicted: ";
  cls += tokens_ && tokens_->predicted_class >= 0 && tokens_->predicted_class < 4
             ? kShortClass[tokens_->predicted_class]
             : "-";
  cls += "   true: ";
  cls +=
      tokens_ && tokens_->true_class >= 0 && tokens_->true_class < 4 ? kShortClass[tokens_->true_class] : "-";
  text(frame, cls, {r.x + 6, y});
  y += 20;
  std::string lat = "encode " + (tokens_ ? fmt("%.1f ms", tokens_->encode_ms) : std::string("-"));
  lat += "  policy " + (action_ ? fmt("%.1f ms", action_->policy_ms) : std::string("-"));
  text(frame, fit(lat, r.width - 12, 0.45), {r.x + 6, y});
  y += 20;
  text(frame,
       "end-to-end " + (action_ && action_->end_to_end_ms >= 0 ? fmt("%.1f ms", action_->end_to_end_ms)
                                                               : std::string("-")),
       {r.x + 6, y});
  y += 20;
  text(frame, fit(score_.summary(), r.width - 12, 0.45), {r.x + 6, y}, 0.45,
       score_.scored() > 0 && score_.exact() > eval::LiveScore::kChance ? kText : kDim);
}

void Dashboard::render(cv::Mat& frame) const {
  frame.create(options_.height, options_.width, CV_8UC3);
  frame.setTo(kBackground);
  std::string head = "bla_drone dashboard   samples " + std::to_string(samples_seen_);
  if (!status_.empty()) head += "   " + status_;
  text(frame, fit(head, options_.width - 16, 0.5), {8, 20}, 0.5, kText);
  draw_eeg(frame);
  draw_bands(frame);
  draw_probabilities(frame);
  draw_mapping(frame);
  draw_action(frame);
}

cv::Mat Dashboard::render() const {
  cv::Mat frame;
  render(frame);
  return frame;
}

}  // namespace bla::dashboard
