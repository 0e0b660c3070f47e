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
    - learning_starts: 100
      warmup_steps: 10000
  - - seed
    - 0
  - - variant
    - default
