# The neural quasimetric on Acrobot (100 random episodes, about 50,000 states).
# Every key is a field of tsdl_torch.config.QuasimetricJobConfig.
env: acrobot
n_episodes: 100
seed: 0
epsilon: 0.13
head: iqe
latent_dim: 256
hidden: 256
n_layers: 3
loss: log
steps: 6000
time_limit: 600
eval_every: 500
threads: 2
dknn_test_episodes: 10
