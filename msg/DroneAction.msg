# One decision of the policy (or a hand-made command) for the quadrotor.
# header.stamp is the acquisition stamp of the EEG window the decision descends from (never
# rewritten), so the simulator can report the end-to-end latency.
Header header
uint64 window_end_sample   # last sample index of that EEG window (0 if none)
uint8[] tokens             # 3 values 0..2: [horizontal, yaw, vertical] (ACT_0, ACT_1, ACT_2)
string action              # forward, backward, turn_left, turn_right, ascend, descend, hover or "unlisted"
string mi_class            # the class whose mapping this action matches (left_hand ...), "" if none
uint16 mapping_index       # 0..839, the mapping active when the decision was made
float32 policy_ms          # time the policy took
