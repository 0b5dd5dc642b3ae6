# The active class -> action mapping (latched on bla/mapping).
string instruction   # canonical text, e.g. "left hand: fly forward; right hand: ascend; ..."
string[] classes     # left_hand, right_hand, feet, tongue
string[] actions     # their actions, in class order (forward, backward, turn_left, turn_right, ascend, descend, hover)
uint16 index         # 0..839 (bla/actions.h)
