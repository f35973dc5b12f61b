env:
  name: forest-nav
  robot: vehicle
  world: stones
  action_mode: twist
  perception: rangefinder
  max_steps: 2400
  world_per_episode: false
  world_schedule:
  - - stones
    - 5
  - - leaves
    - 5
  - - rocky_path
    - 5
  unknown_unknowns: true
  reset_mode: random
  safety_bounds: {}
coordinator:
  trigger: set
  epsilon: 1.0
  dwell: 10
  horizon: 20
  hysteresis: 0.0
  stall: true
  stall_patience: 5.0
  stall_progress: 0.5
  stall_resume: 1.0
  stall_setback: 0.5
  stall_escalate: 1.0
  stall_finish: 4.0
agent:
  hidden:
  - 512
  - 256
  - 128
  actor_lr: 0.0001
  critic_lr: 0.001
  gamma: 0.99
  tau: 0.005
  noise_sigma: 0.1
  blend: true
  blend_k: 8
  blend_band: 1.0
  device: auto
replay:
  capacity: 1000000
  batch_size: 256
  rational_share: 0.25
  sampler: cognitive
  num_families: 10
  family_criterion: 1.0
  decay: 0.5
  storage: memory
  buffers: dual
  learn_rational: true
  split_rule: fixed
  rho1: 10.0
  rho2: 0.1
  rational_rule: all
loop:
  episodes: 15
  updates_per_step: 1
  warmup_steps: 256
  checkpoint_every: 1
  learner: sync
  record: false
  camera_every: 0
  torch_threads: 1
seed: 2
