# Defaults of the eeg_replay node (private parameters; the launch file's args override them).
source: "synthetic:A01T"
speed: 1.0
chunk_size: 10
loop: false
start_offset: 0.0
channels: ""
seed: 2025
# True classes of an evaluation session (cues 783): "auto" (a synthetic E session's own, or
# true_labels/<name>.mat beside the file), "none", or a BNCI true-labels .mat path.
true_labels: "auto"
# Data-quality warnings (eeg/events with WARNING_NAN / WARNING_FLAT)
flat_seconds: 0.2     # a channel constant for this long is reported as a flat line
frame_id: ""
wait_for_subscribers: 0.0   # seconds to wait for subscribers before the clock starts
