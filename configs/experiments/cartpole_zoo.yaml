# CartPole: the thesis's PPO/TRPO settings against the RL Baselines3 Zoo's tuned ones (10 seeds,
# so both action permutations of CartPole get 5 each), with a sweep of PPO's rollout length.
#   python -m train.experiments --config configs/experiments/cartpole_zoo.yaml
# Every key is a field of tsdl_torch.experiments.ExperimentConfig.
domain: cartpole
profile: full
methods: [tsdl, ppo, trpo, ppo_zoo, trpo_zoo]
method_params:
  ppo: {hparams: [{n_steps: 64}, {n_steps: 128}, {n_steps: 256}]}  # a list is swept
