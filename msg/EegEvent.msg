# An annotation of the recording (GDF event table entry), published when replay reaches it.
# header.stamp is the acquisition time of the sample where the event starts.
Header header
uint64 sample            # 0-based sample index where the event starts
uint16 code              # GDF event code (768 trial start, 769-772 cues, 783 unknown cue,
                         # 1023 rejected trial, 32766 new run, ...); see WARNING_* below
float32 duration         # seconds (0 if the event has no duration)
string label             # human-readable text, e.g. "cue left_hand", "nan_burst Cz"

# Codes the replay node uses for data-quality warnings. They live only on this topic and
# are never written into GDF files; a subscriber treats them as "do not trust this stretch".
uint16 WARNING_NAN = 61441       # 0xF001: NaN/Inf samples start here, for `duration`
uint16 WARNING_FLAT = 61442      # 0xF002: flat line (zero variance) starts here
