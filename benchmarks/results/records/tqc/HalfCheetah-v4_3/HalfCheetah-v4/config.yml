!!python/object/apply:collections.OrderedDict
- - - learning_starts
    - 5000
  - - n_timesteps
    - 50000
  - - policy
    - MlpPolicy
