# SAP hyperparameters in rl-zoo3's format, loaded by `python -m rl_zoo3.train --algo sap` without
# --conf-file. The entries were tuned at short budgets (50k steps or less) and serve every budget: the million
# study (benchmarks/results/million) runs HalfCheetah-v4's and Swimmer-v4's at 1M. The paper's and the authors'
# settings (chosen for 1M steps) are in sap_paper.yml beside this file. Where each value comes from is said beside it:
#   paper   - Kang, Lee and Oh, IROS 2019
#   authors - their code and scripts (rllab-snu/soft_action_particle_method)
#   zoo     - rl-zoo3's sac.yml for the same task (budget, warm-up)
#   tuned   - a tuning run, with its command (CHANGELOG.md's list of studies says where its records are)
# SAP's class defaults are the default entry's values below. Every entry lists its values in full, so that the
# file reads on its own and an entry does not change when a class default does.
# d_min is a Euclidean distance here (paper, eq. 9).

# What `--algo sap` uses on a task without an entry, and the base of the entries below that were not tuned
# on their own task: HalfCheetah-v4's tuned values, with the authors' gamma. They are SAP's class defaults too.
default: &default_entry
  n_timesteps: !!float 1e6          # authors, zoo
  policy: 'MlpPolicy'
  learning_starts: 10000            # zoo; the authors' warm-up (their gradient steps start at 100)
  batch_size: 256                   # tuned on HalfCheetah-v4
  learning_rate: !!float 1.66e-3    # tuned on HalfCheetah-v4
  particle_learning_rate: !!float 1.9e-3  # tuned on HalfCheetah-v4
  tau: 0.0106                       # tuned on HalfCheetah-v4
  gamma: 0.99                       # authors, zoo; with 0.9995 HalfCheetah-v4 falls at 290k (the million study)
  ent_coef: 'auto'                  # as SAC's; chosen on Swimmer-v4, checked on HalfCheetah-v4 and Hopper-v4
  d_min: 'auto'                     # follows N, the dimension and particle_init_range (0.475 on HalfCheetah-v4)
  particle_update_interval: 50      # tuned on HalfCheetah-v4
  resampling: 'random'              # authors (HalfCheetah, Ant)
  # The policy's settings: net_arch SAC's, chosen over the paper's 400-300-300 for speed; n_particles 8, sigma_max
  # 0.058 and n_critics 2 tuned on HalfCheetah-v4; beyond the paper, chosen on the 7-task suite: acting refines the
  # particle (refine_steps 5, refine_step_size 0.1) and the means start in half the box (particle_init_range 0.5,
  # Ant-v4's control cost).
  policy_kwargs: "dict(net_arch=[256, 256], n_particles=8, sigma_max=0.058, n_critics=2, refine_steps=5, refine_step_size=0.1, particle_init_range=0.5)"

# Tuned by hand on 2 CPU cores (seeds 0-2, 10 deterministic evaluation episodes at 10k steps).
# tests/test_learning.py trains with exactly these values and asserts a mean return of at least -300.
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3       # tuned: the authors' 1e-4 is too slow for a 10k budget
  learning_starts: 1000             # tuned
  batch_size: 256                   # tuned
  tau: 0.01                         # tuned
  ent_coef: 0.1                     # authors' grid {0.5, 0.1, 0.01}
  d_min: 0.05                       # tuned: 16 means on [-1, 1] are about 0.13 apart
  particle_update_interval: 10      # tuned
  gamma: 0.99                       # authors
  particle_learning_rate: !!float 1e-2  # authors
  resampling: 'random'              # authors
  # n_particles 16 tuned (a 1-D action needs few particles), sigma_max 0.1 the authors', n_critics 1 the paper's; the
  # paper's particle policy (refine_steps 0) with the means in the whole box (particle_init_range 1.0).
  policy_kwargs: "dict(net_arch=[64, 64], n_particles=16, sigma_max=0.1, n_critics=1, refine_steps=0, particle_init_range=1.0)"

# HalfCheetah: tuned for short budgets by rl-zoo3's optimizer (30k steps, values rounded):
#   python -m rl_zoo3.train --algo sap --env HalfCheetah-v4 -n 30000 -optimize --n-trials 40 --sampler tpe
#     --pruner median --n-startup-trials 5 --n-evaluations 3 --eval-episodes 5 --num-threads 1
#     --storage sap-HalfCheetah-v4-30k.log --study-name sap-HalfCheetah-v4-30k
#     -params learning_starts:3000 -f logs --no-optim-plots --seed 1 --device cpu
HalfCheetah-v4:
  <<: *default_entry

# The other tasks: the default entry, not tuned on them, with zoo's budgets (Swimmer-v4 with one value of its own).
Hopper-v4:
  <<: *default_entry

# Swimmer-v4: its reward comes from a slow gait, which a horizon of 100 steps does not see (zoo's SAC entry has
# gamma 0.999).
Swimmer-v4:
  <<: *default_entry
  gamma: 0.9995                     # seed 0 at 50k: 147.1, 0.99 44.4; held-out 30/40: 49.8, 28.7, 0.99 45.2, 44.4

Walker2d-v4:
  <<: *default_entry

Ant-v4:
  <<: *default_entry

Humanoid-v4:
  <<: *default_entry
  n_timesteps: !!float 2e6          # zoo
