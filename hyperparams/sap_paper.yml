# The paper's SAP (Kang, Lee and Oh, IROS 2019) in rl-zoo3's format, with the authors' settings from their code
# and scripts (rllab-snu/soft_action_particle_method), chosen for 1M steps. Use it in place of sap.yml with
#   python -m rl_zoo3.train --algo sap --env HalfCheetah-v4 --conf-file hyperparams/sap_paper.yml
# Its default entry is SAP's PAPER_HYPERPARAMS (sb3_sap.hyperparams reads it from here).
# d_min is a Euclidean distance here (paper, eq. 9). The authors compare the squared distance with their
# min_d, so their min_d 0.3 is d_min sqrt(0.3) = 0.548 and their 0.1 is sqrt(0.1) = 0.316.
# Where the authors searched alpha on a grid and the paper does not say which value won, an entry takes the
# grid's middle.

# The authors' HalfCheetah settings, which they ran Ant with too: N in {128, 64, 16} (128: paper Table I),
# min_d 0.3, alpha in {0.5, 0.1, 0.01}, their "3-layer" Q and random resampling. Their 3-layer Q feeds the action
# into its second layer; the 400-300-300 MLP on (s, a) is the network that the paper's text and Table I describe.
default: &paper
  n_timesteps: !!float 1e6          # authors
  policy: 'MlpPolicy'
  learning_starts: 100              # authors: gradient steps from the first minibatch
  warmup_steps: 10000               # authors: 10,000 steps acting by a uniformly picked particle
  batch_size: 100                   # authors
  learning_rate: !!float 1e-4       # authors
  particle_learning_rate: !!float 1e-2  # authors
  tau: 0.001                        # paper and authors
  gamma: 0.99                       # authors
  ent_coef: 0.1                     # authors' grid {0.5, 0.1, 0.01}
  d_min: 0.548                      # authors' min_d 0.3
  particle_update_interval: 100     # paper and authors
  resampling: 'random'              # authors
  # The paper's 400-300-300 Q (the authors' 3-layer Q), N 128 (the authors' grid, paper Table I), sigma_max 0.1 (the
  # authors': a tenth of the action bound), one critic; acting picks a particle, no refinement, and the means start
  # in the whole box (paper and authors).
  policy_kwargs: "dict(net_arch=[400, 300, 300], n_particles=128, sigma_max=0.1, n_critics=1, refine_steps=0, particle_init_range=1.0)"

HalfCheetah-v4:
  <<: *paper

Ant-v4:
  <<: *paper

# Hopper: N 64, min_d 0.1, alpha in {0.5, 0.2, 0.1}, the authors' "2-layer" Q (matched by 400-300) and DPP
# resampling. Swimmer: the same with N 32.
Hopper-v4: &authors_hopper
  <<: *paper
  ent_coef: 0.2                     # authors' grid {0.5, 0.2, 0.1}
  d_min: 0.316                      # authors' min_d 0.1
  resampling: 'dpp'                 # authors
  # The authors' 2-layer Q and N 64.
  policy_kwargs: "dict(net_arch=[400, 300], n_particles=64, sigma_max=0.1, n_critics=1, refine_steps=0, particle_init_range=1.0)"

Swimmer-v4:
  <<: *authors_hopper
  # N 32 (authors).
  policy_kwargs: "dict(net_arch=[400, 300], n_particles=32, sigma_max=0.1, n_critics=1, refine_steps=0, particle_init_range=1.0)"
