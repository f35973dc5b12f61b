# `make demo`: runtime learning on forest-nav / vehicle with rangefinder perception.
# Six trips of one life in one unknown forest (stones), each at most 120 s of robot time; the
# learner updates once per learning step in the acting thread ("sync") on one torch thread:
# the same numbers on every run of one machine (another CPU can part from them after a
# thousand steps; docs/experiments.md). About 10 minutes on 2 cores. The paper's networks and
# replay (RunConfig defaults) otherwise.
env:
  name: forest-nav
  robot: vehicle
  world: stones
  perception: rangefinder
  max_steps: 2400
loop:
  trips: 6
  learner: sync
  updates_per_step: 1
  warmup_steps: 256
  torch_threads: 1
seed: 0
