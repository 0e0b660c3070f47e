!!python/object/apply:collections.OrderedDict
- - - algo
    - sap
  - - budget
    - 50000
  - - env_id
    - HalfCheetah-v4
  - - eval_episodes
    - 10
  - - eval_freq
    - 5000
  - - folder
    - sap-n128
  - - hyperparams
    - d_min: 0.548
      n_particles: 128
  - - seed
    - 10
  - - variant
    - n128
