!!python/object/apply:collections.OrderedDict
- - - algo
    - sap
  - - budget
    - 50000
  - - env_id
    - Swimmer-v4
  - - eval_episodes
    - 10
  - - eval_freq
    - 5000
  - - folder
    - sap
  - - hyperparams
    - batch_size: 256
      d_min: 0.95
      ent_coef: 0.073
      gamma: 0.9995
      learning_rate: 0.00166
      n_critics: 2
      n_particles: 8
      particle_learning_rate: 0.0019
      particle_update_interval: 50
      policy_kwargs:
        net_arch:
        - 256
        - 256
      resampling: random
      sigma_max: 0.058
      tau: 0.0106
  - - seed
    - 0
  - - variant
    - default
