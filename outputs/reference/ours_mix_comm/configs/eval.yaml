env:
  n_robots: 3
  n_objects: 6
  n_neighbours: 2
  heavy_prob: 0.5
  light_mass: 1.0
  heavy_mass: 3.0
  capacity: 1.0
  arena_low: 2.0
  arena_high: 8.0
  goal_center:
  - 5.0
  - 5.0
  goal_radius: 4.0
  robot_speed: 0.25
  object_speed: 0.25
  contact_radius: 0.2
  delivery_tolerance: 0.05
  period: 1.0
  substeps: 10
  horizon: 600
  k_phi: 0.2
  motion_weight: 0.25
  global_comm: true
  observe_priorities: true
  priority_dynamics: true
  action_mode: priority
  compile_kernels: false
  fused_kernel: true
method_defs:
  ours:
    name: ours
    policy: learned
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  ours_es:
    name: ours_es
    policy: learned
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  ours_mappo_es:
    name: ours_mappo_es
    policy: learned
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  ours_mix:
    name: ours_mix
    policy: learned
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  ours_mixp:
    name: ours_mixp
    policy: learned
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  ours_clock:
    name: ours_clock
    policy: learned
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  ours_nolisten:
    name: ours_nolisten
    policy: learned
    global_comm: false
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  local:
    name: local
    policy: learned
    global_comm: false
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  local_mix:
    name: local_mix
    policy: learned
    global_comm: false
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  nocom:
    name: nocom
    policy: learned
    global_comm: false
    observe_priorities: false
    priority_dynamics: true
    stuck_threshold: 1.0
  nocom_mix:
    name: nocom_mix
    policy: learned
    global_comm: false
    observe_priorities: false
    priority_dynamics: true
    stuck_threshold: 1.0
  nodynamics:
    name: nodynamics
    policy: learned
    global_comm: false
    observe_priorities: false
    priority_dynamics: false
    stuck_threshold: 1.0
  nodynamics_mix:
    name: nodynamics_mix
    policy: learned
    global_comm: false
    observe_priorities: false
    priority_dynamics: false
    stuck_threshold: 1.0
  nearest:
    name: nearest
    policy: nearest
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  one:
    name: one
    policy: one
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  nearest_one:
    name: nearest_one
    policy: nearest_one
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  handset:
    name: handset
    policy: handset
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  eager_handset:
    name: eager_handset
    policy: eager_handset
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
  oracle:
    name: oracle
    policy: oracle
    global_comm: true
    observe_priorities: true
    priority_dynamics: true
    stuck_threshold: 1.0
methods:
- ours_mix
- nearest_one
grids:
  A:
    n_robots:
    - 3
    - 6
    n_objects:
    - 4
    - 6
    - 8
    - 10
    heavy_prob:
    - 0.5
  B:
    n_robots:
    - 6
    n_objects:
    - 10
    heavy_prob:
    - 0.0
    - 0.25
    - 0.5
    - 0.75
    - 1.0
trials: 100
seed: 0
train_seeds:
- 0
- 1
- 2
- 3
checkpoint_dir: outputs/reference/ours_mix_comm/checkpoints
run_checkpoint: best
device: cpu
threads: 1
jobs: 2
per_trial: true
action: sample
concentration_scale: null
allow_method_mismatch: false
