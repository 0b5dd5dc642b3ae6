# Defaults of the eeg_encoder node (private parameters). `model` is set by the launch file:
# a BLA model folder (its encoder/ is used) or an EEG-Inception folder (config.json with
# model_type eeg_inception); without it the node loads the bundled models/bla_tiny/A01.
mode: "cue"              # "cue": 2.5-6.0 s after each trial start | "sliding": the last 3.5 s every `hop`
hop: 0.5                 # s between sliding windows
threads: 1               # encoder threads
include_rejected: false  # cue mode: also encode trials marked 1023 (rejected)
# Windows holding any of these are skipped with a warning, never encoded:
flat_seconds: 1.0        # a channel within flat_tolerance for this long is flat (dead electrode)
flat_tolerance: 0.001    # uV, max - min of a flat stretch
buffer_seconds: 12.0     # EEG history kept (must hold a 3.5 s window)
frame_id: ""
# Encoders trained with input alignment (config.json input_alignment) are re-centred on the
# session being decoded: "running" uses the mean covariance of the windows seen so far once
# alignment_min_windows have been seen (until then the training session's); "trained" keeps
# the training session's reference.
alignment: "running"
alignment_min_windows: 8
