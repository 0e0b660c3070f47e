!!python/object/apply:collections.OrderedDict
- - - algo
    - sap
  - - budget
    - 30000
  - - env_id
    - HalfCheetah-v4
  - - eval_episodes
    - 10
  - - eval_freq
    - 5000
  - - folder
    - sap
  - - hyperparams
    - learning_rate: 0.0003
      particle_learning_rate: 0.001
      refine_steps: 5
      tau: 0.005
  - - seed
    - 0
  - - variant
    - default
