// The live dashboard as an image: the core of the `dashboard` node, with no ROS in it. It is
// fed plain structs (EEG samples, the encoder's class probabilities, the active mapping, the
// last action) and renders one BGR frame:
//
//   +--------------------------------------+----------------------+
//   | EEG: scrolling C3, Cz, C4 (last 5 s)  | class probabilities  |
//   |                                      | (predicted, true)    |
//   +--------------------------------------+----------------------+
//   | mu / beta band power (C3, Cz, C4)     | mapping: 4 lines     |
//   |                                      | last action, latency |
//   +--------------------------------------+----------------------+
//
// Non-finite samples (a NaN burst) break the trace instead of poisoning its scale, and are
// left out of the band powers.
#pragma once

#include <array>
#include <cstdint>
#include <deque>
#include <opencv2/core.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "bla_drone/common/error.h"
#include "bla_drone/eval/live_score.h"

namespace bla::dashboard {

class DashboardError : public bla::Error {
 public:
  using bla::Error::Error;
};

struct DashboardOptions {
  int width = 960;
  int height = 540;
  std::vector<std::string> channels{"C3", "Cz", "C4"};  // traces and band powers, by label
  double seconds = 5.0;                                 // span of the scrolling traces
  double band_seconds = 2.0;                            // span of the band-power estimate
  double sample_rate = 250.0;                           // rate assumed until samples say otherwise
};

// The last brain-token message.
struct TokensView {
  std::vector<float> probabilities;  // left_hand, right_hand, feet, tongue
  int predicted_class = -1;
  int true_class = -1;      // -1 unknown
  std::string window_kind;  // "cue" / "sliding"
  std::uint64_t window_end_sample = 0;
  double encode_ms = 0;
};

struct MappingView {
  std::vector<std::string> classes;  // left_hand ...
  std::vector<std::string> actions;  // in class order
  std::string instruction;
  int index = -1;
};

struct ActionView {
  std::string action;       // forward ... or "unlisted"
  std::vector<int> tokens;  // 3 values 0..2
  std::string mi_class;
  int mapping_index = -1;
  double policy_ms = 0;
  double end_to_end_ms = -1;  // acquisition of the window's last sample -> now; < 0 unknown
  std::uint64_t window_end_sample = 0;  // of the EEG window decided on (0: the watchdog's hover)
};

// Mean power (uV^2) of a band, over the last band_seconds.
struct BandPower {
  std::string channel;
  double mu = 0;    // 8-12 Hz
  double beta = 0;  // 13-30 Hz
  bool valid = false;
};

class Dashboard {
 public:
  // Throws DashboardError for a frame smaller than 480 x 270, no channels, a bad span.
  explicit Dashboard(DashboardOptions options = {});

  // A chunk: (n_samples, labels.size()) row-major samples in uV. Channels not shown are
  // ignored; a chunk lacking a shown channel draws that trace as missing. Throws
  // DashboardError when data.size() != n_samples * labels.size() or the rate is not positive.
  void add_samples(const std::vector<float>& data, std::size_t n_samples,
                   const std::vector<std::string>& labels, double sample_rate);
  void set_tokens(const TokensView& tokens);
  void set_mapping(const MappingView& mapping);
  void set_action(const ActionView& action);
  // The live exact accuracy and fidelity of the decisions so far (bla/live_policy.h).
  const eval::LiveScore& score() const { return score_; }
  // A line shown in the status bar (e.g. "waiting for eeg/raw").
  void set_status(const std::string& status);

  // Renders the frame (height, width, CV_8UC3, BGR).
  cv::Mat render() const;
  void render(cv::Mat& frame) const;

  std::vector<BandPower> band_powers() const;
  std::int64_t samples_seen() const { return samples_seen_; }
  const DashboardOptions& options() const { return options_; }

  // The layout, for tests and overlays: the trace area, the bar of class i (its full-height
  // slot), the mapping and action text areas.
  cv::Rect eeg_rect() const;
  cv::Rect band_rect() const;
  cv::Rect probability_slot(int class_index) const;
  cv::Rect mapping_rect() const;
  cv::Rect action_rect() const;

 private:
  void draw_eeg(cv::Mat& frame) const;
  void draw_bands(cv::Mat& frame) const;
  void draw_probabilities(cv::Mat& frame) const;
  void draw_mapping(cv::Mat& frame) const;
  void draw_action(cv::Mat& frame) const;

  DashboardOptions options_;
  double rate_;
  std::size_t capacity_ = 0;
  std::vector<std::deque<float>> traces_;  // per shown channel, the last `seconds`
  std::int64_t samples_seen_ = 0;
  std::optional<TokensView> tokens_;
  std::optional<MappingView> mapping_;
  std::optional<ActionView> action_;
  eval::LiveScore score_;
  std::string status_;
};

}  // namespace bla::dashboard
