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
    - sap-grad-res
  - - hyperparams
    - particle_update: naive
      resampling: random
  - - seed
    - 20
  - - variant
    - grad+res
