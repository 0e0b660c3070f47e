# SAP hyperparameters in rl-zoo3's format. Where each value comes from is said beside it:
# "paper" (Kang, Lee and Oh, IROS 2019), "authors" (their scripts), or a tuning run with its command.

# Tuned by hand on 2 CPU cores (seeds 0-2, 10 deterministic evaluation episodes at 10k steps:
# -144, -147, -182), with `python benchmarks/pendulum_check.py`. tests/test_learning.py trains with
# exactly these values and asserts a mean return of at least -300.
Pendulum-v1:
  n_timesteps: 10000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3      # tuned: the authors' 1e-4 is too slow for a 10k budget
  learning_starts: 1000            # tuned
  batch_size: 256                  # tuned
  tau: 0.01                        # tuned
  n_particles: 16                  # tuned: a 1-D action needs few particles
  ent_coef: 0.1                    # authors' grid {0.5, 0.1, 0.01}
  d_min: 0.05                      # tuned: 16 means on [-1, 1] are about 0.13 apart
  particle_update_interval: 10     # tuned
  policy_kwargs: "dict(net_arch=[64, 64])"
