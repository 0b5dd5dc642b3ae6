// The screen of the cue paradigm as an image (the core of the cue_presenter node's
// `cue/image`, no ROS): black, a white fixation cross, and over it during the cue a red arrow
// pointing left (left hand), right (right hand), down (feet) or up (tongue); an unknown cue
// (783) is a red ring. The run and trial numbers go in the corner.
#pragma once

#include <opencv2/core.hpp>

#include "bla_drone/eeg/cue_paradigm.h"

namespace bla::dashboard {

// A size x size BGR frame.
cv::Mat render_cue(const eeg::CueFrame& frame, int size = 480);

}  // namespace bla::dashboard
