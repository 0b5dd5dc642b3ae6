# The encoder's output for one EEG window.
# header.stamp is the acquisition stamp of the window's last sample (carried from eeg/raw,
# never rewritten), so every later stage can report its latency.
Header header
uint64 window_end_sample       # index of the window's last sample in the stream
uint16 n_tokens                # 5
uint16 dim                     # 128
float32[] embeddings           # n_tokens x dim, row-major
float32[] class_probabilities  # 4: left_hand, right_hand, feet, tongue (the encoder head)
int8 predicted_class           # argmax of class_probabilities
int8 true_class                # the cue of the trial when an event named it, -1 unknown
string window_kind             # "cue" (2.5-6.0 s after a trial start) or "sliding"
float32 encode_ms              # time the encoder took
