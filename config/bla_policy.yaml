# Defaults of the bla_policy node (private parameters; pipeline.launch loads this inside the
# <node> and sets `model` from its arg).

# model: the BLA folder (bla.json, encoder/, lm/, projector.safetensors); unset = the
# bundled models/bla_tiny/A01.
format: f32                 # weights of the LM: f32, bf16 or q8 (Q8_0)
threads: 1                  # LM threads; the decision computes only 5 brain positions + 2 steps
restrict_to_mapping: false  # true: decode only the active mapping's four action triples

# Freshness of the input (seconds). Brain tokens whose acquisition stamp is older than
# stale_after are answered with hover instead of an action on an old brain state; without
# any brain tokens for hover_after the watchdog commands hover, hover_rate times a second
# (quadrotor_sim hovers by itself after its command_timeout of 0.5 s).
stale_after: 1.0
hover_after: 2.0
hover_rate: 5.0
