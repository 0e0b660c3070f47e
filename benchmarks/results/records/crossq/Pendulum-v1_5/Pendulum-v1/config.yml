!!python/object/apply:collections.OrderedDict
- - - n_timesteps
    - 20000
  - - policy
    - MlpPolicy
  - - policy_delay
    - 2
  - - policy_kwargs
    - dict(net_arch=[256, 256])
