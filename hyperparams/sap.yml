# SAP hyperparameters in rl-zoo3's format, loaded by `python -m rl_zoo3.train --algo sap` without
# --conf-file. Where each value comes from is said beside it:
#   paper   - Kang, Lee and Oh, IROS 2019
#   authors - their code and scripts (rllab-snu/soft_action_particle_method)
#   zoo     - rl-zoo3's sac.yml for the same task (budget, warm-up)
#   tuned   - a tuning run, with its command
# SAP's class defaults are the default entry's values below; the paper's and the authors' values are
# SAP's PAPER_HYPERPARAMS and the Ant-v4 entry. Every entry lists its values in full, so that the file reads
# on its own and an entry does not change when a class default does.
# d_min is a Euclidean distance here (paper, eq. 9). The authors compare the squared distance with
# their min_d, so their min_d 0.3 is d_min sqrt(0.3) = 0.548 and their 0.1 is sqrt(0.1) = 0.316.
# The authors' "3-layer" Q feeds the action into its second layer; an MLP on (s, a) of 400-300-300 is
# the network the paper's text and Table I describe. Their "2-layer" Q is matched by 400-300.

# What `--algo sap` uses on a task without an entry, and the base of the entries below that were not tuned
# on their own task: HalfCheetah-v4's tuned values (the study below), which learn at short budgets. They are
# SAP's class defaults too. Checked on tasks they were not tuned on: Hopper-v4 and Swimmer-v4 against SAC
# (benchmarks/results/goal.md). The paper-faithful configuration (SAP's PAPER_HYPERPARAMS) is the Ant-v4 entry.
default: &short_budget
  n_timesteps: !!float 1e6          # authors, zoo
  policy: 'MlpPolicy'
  learning_starts: 10000            # authors, zoo
  batch_size: 256                   # tuned on HalfCheetah-v4
  learning_rate: !!float 1.66e-3    # tuned on HalfCheetah-v4
  particle_learning_rate: !!float 1.9e-3  # tuned on HalfCheetah-v4
  tau: 0.0106                       # tuned on HalfCheetah-v4
  gamma: 0.9995                     # tuned on HalfCheetah-v4
  n_particles: 8                    # tuned on HalfCheetah-v4
  # Learned, as SAC's: the tuned fixed 0.073 scored 0.37x SAC on Swimmer-v4 (its rewards are ten times smaller
  # than HalfCheetah's), and "auto" 1.69x; on HalfCheetah-v4 and Hopper-v4, at 50k steps over seeds 0, 10, 20,
  # "auto" gave 3084, 3378, 2151 and 943, 1061, 1018 against 0.073's 2957, 2614, 2746 and 379, 1068, 1337
  # (benchmarks/results/defaults.md).
  ent_coef: 'auto'                  # chosen on Swimmer-v4, checked on HalfCheetah-v4 and Hopper-v4
  d_min: 0.95                       # tuned on HalfCheetah-v4
  sigma_max: 0.058                  # tuned on HalfCheetah-v4
  particle_update_interval: 50      # tuned on HalfCheetah-v4
  n_critics: 2                      # tuned on HalfCheetah-v4
  resampling: 'random'              # authors (HalfCheetah, Ant)
  # Not the study's 400-300-300 Q: at 50k steps over seeds 0, 10, 20 that gave 3343, 2643, 2635 at 44-78
  # steps/s, and 256-256 gives 2957, 2614, 2746 at about 200 (benchmarks/results/diagnosis.md).
  policy_kwargs: "dict(net_arch=[256, 256])"

# Tuned by hand on 2 CPU cores (seeds 0-2, 10 deterministic evaluation episodes at 10k steps),
# `python benchmarks/pendulum_check.py` (benchmarks/results/pendulum.md). tests/test_learning.py trains
# with exactly these values and asserts a mean return of at least -300.
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3       # tuned: the authors' 1e-4 is too slow for a 10k budget
  learning_starts: 1000             # tuned
  batch_size: 256                   # tuned
  tau: 0.01                         # tuned
  n_particles: 16                   # tuned: a 1-D action needs few particles
  ent_coef: 0.1                     # authors' grid {0.5, 0.1, 0.01}
  d_min: 0.05                       # tuned: 16 means on [-1, 1] are about 0.13 apart
  particle_update_interval: 10      # tuned
  # The values below were SAP's class defaults (the authors') when this entry was tuned.
  gamma: 0.99                       # authors
  particle_learning_rate: !!float 1e-2  # authors
  sigma_max: 0.1                    # authors
  n_critics: 1                      # paper
  resampling: 'random'              # authors
  policy_kwargs: "dict(net_arch=[64, 64])"

# The authors' HalfCheetah settings (their script: N in {128, 64, 16}, min_d 0.3, alpha in {0.5, 0.1, 0.01},
# 3-layer Q, random resampling, seeds 0-40); they ran Ant with the same grid. N = 128 is the paper's Table I;
# the paper does not say which alpha of the grid won for it, so this takes the grid's middle. These are SAP's
# PAPER_HYPERPARAMS too: the paper-faithful configuration.
Ant-v4: &authors_halfcheetah
  n_timesteps: !!float 1e6          # authors, zoo
  policy: 'MlpPolicy'
  learning_starts: 10000            # authors, zoo
  batch_size: 100                   # authors
  learning_rate: !!float 1e-4       # authors
  particle_learning_rate: !!float 1e-2  # authors
  tau: 0.001                        # paper and authors
  gamma: 0.99                       # authors
  n_particles: 128                  # authors' grid, paper Table I
  ent_coef: 0.1                     # authors' grid {0.5, 0.1, 0.01}
  d_min: 0.548                      # authors' min_d 0.3
  sigma_max: 0.1                    # authors
  particle_update_interval: 100     # paper and authors
  n_critics: 1                      # paper and authors
  resampling: 'random'              # authors
  policy_kwargs: "dict(net_arch=[400, 300, 300])"  # paper; authors' 3-layer Q

# HalfCheetah: tuned for short budgets by rl-zoo3's optimizer (trial 4 of the study in
# benchmarks/results/tuning.md, 30k steps, values rounded):
#   python -m rl_zoo3.train --algo sap --env HalfCheetah-v4 -n 30000 -optimize --n-trials 40 --sampler tpe
#     --pruner median --n-startup-trials 5 --n-evaluations 3 --eval-episodes 5 --num-threads 1
#     --storage benchmarks/results/tuning/sap-HalfCheetah-v4-30k.log --study-name sap-HalfCheetah-v4-30k
#     -params learning_starts:3000 -f logs --no-optim-plots --seed 1 --device cpu
# Checked at 50k steps against SAC over seeds 0, 10, 20 in benchmarks/results/goal.md. The authors' values
# are the Ant-v4 entry above.
HalfCheetah-v4:
  <<: *short_budget

# Hopper, Walker2d and Humanoid: the default entry, not tuned on these tasks, with zoo's budgets.
# The authors' own settings for 1M steps differ from the Ant-v4 entry's as follows. Hopper: N 64, min_d 0.1
# (d_min 0.316), alpha in {0.5, 0.2, 0.1}, a 2-layer Q (400-300) and DPP resampling. Swimmer: the same with N 32.
Hopper-v4:
  <<: *short_budget

# Swimmer: the default entry. Its alpha learned ("auto") was chosen here: at 50k steps over seeds 0, 10, 20,
# 222, -12, 39 against 43, 15, -4 with the fixed 0.073 tuned on HalfCheetah, and 198, 24, -8 with 0.01; SAC 49,
# 80, 18 (benchmarks/results/swimmer.md). Chosen on those same seeds:
#   python -m benchmarks.run --algos sap --envs Swimmer-v4 --seeds 0 10 20 --budget 50000 --eval-freq 5000
#     -f benchmarks/results/swimmer/ent_coef-auto -params "ent_coef:'auto'"
Swimmer-v4:
  <<: *short_budget

Walker2d-v4:
  <<: *short_budget

Humanoid-v4:
  <<: *short_budget
  n_timesteps: !!float 2e6          # zoo
