# Defaults of the mapping_server node (private parameters; pipeline.launch loads this inside
# the <node>).

# The mapping active at start, in the instruction language (bla/instruction.h): free text
# naming an action for each of the four motor-imagery classes. One that does not parse stops
# the node with the reason.
default_instruction: "left hand: fly forward; right hand: ascend; feet: hover; tongue: turn left"

# Instructions accepted per second (a burst beyond it is refused with its reason, the mapping
# stays); 0: no limit.
max_changes_per_second: 5

# Not set here: ~last_instruction, the canonical text of the active mapping, written by the
# node at start and after each accepted instruction. A node that starts and finds it
# non-empty (roslaunch respawned it) restores that mapping instead of default_instruction;
# pipeline.launch sets it to "" at each launch.
