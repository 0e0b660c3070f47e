!!python/object/apply:collections.OrderedDict
- - - gamma
    - 0.999
  - - learning_starts
    - 5000
  - - n_timesteps
    - 50000
  - - policy
    - MlpPolicy
