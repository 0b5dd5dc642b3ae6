// The Graz motor-imagery paradigm of BCI IV 2a as a schedule: runs of trials, each a fixation
// cross at t = 0 s (768), an arrow cue at t = 2 s for 1.25 s (769..772), imagery until
// t = 6 s, then a randomised break of 1.5..2.5 s; the classes balanced and shuffled in each
// run; a 32766 at each run start. Times are seconds from the schedule's origin (the first
// sample the presenter saw, or sample 0 of the recording the schedule was read from). The
// timing constants are those of bci_iv_2a.h, shared with the synthetic generator.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

struct CueParadigmOptions {
  int runs = 6;              // >= 1
  int trials_per_run = 48;   // a positive multiple of 4 (the classes balanced in each run)
  std::uint64_t seed = 1;
  double start_delay = 0.0;  // s from the origin to the first run's 32766
};

struct CueTrial {
  int run = 0;               // 0-based
  double start = 0;          // s, the 768 (fixation cross)
  int class_index = 0;       // 0..3 (left hand, right hand, feet, tongue); -1 unknown (783)
  double break_after = 0;    // s of blank screen after the imagery ends (t = 6 s)
};

struct CueSchedule {
  std::vector<double> run_starts;  // s, one 32766 each
  std::vector<CueTrial> trials;    // in time order
  double end = 0;                  // s, when the last run is over
};

// A seeded schedule: the same options give the same schedule on every machine. Throws
// std::invalid_argument naming the option at fault.
CueSchedule make_cue_schedule(const CueParadigmOptions& options);

// The schedule a recording followed, from its events (32766 runs, 768 trials and the cue
// that follows each within the trial, 783 or none = class -1), times = sample / sample_rate.
// Throws EegError naming the recording when it has no 768 event.
CueSchedule cue_schedule_from_events(const std::vector<Event>& events, double sample_rate,
                                     const std::string& source);

// One GDF event of the schedule, at its time.
struct CueMarker {
  double time = 0;           // s from the origin
  std::uint16_t code = 0;    // 32766, 768, 769..772 or 783
  double duration = 0;       // s: 6 for a 768, 1.25 for a cue, 0 for 32766
  int trial = -1;            // index into CueSchedule::trials, -1 for a run start
};

// Every marker of the schedule in time order (a run's 32766 before its first 768, a trial's
// 768 before its cue).
std::vector<CueMarker> cue_markers(const CueSchedule& schedule);

// What the screen shows at a moment of the schedule.
struct CueFrame {
  enum class Display { Blank, Fixation, Arrow } display = Display::Blank;
  int class_index = -1;      // the arrow's class while display == Arrow
  int trial = -1;            // the trial under way (fixation, cue, imagery), else -1
  int run = -1;              // the run under way, else -1 (before the first, after the end)
};

// Blank before a trial and in its break; fixation cross from its start to t = 6 s; the arrow
// (over the cross) during [2, 3.25) s.
CueFrame cue_frame_at(const CueSchedule& schedule, double t);

}  // namespace bla::eeg
