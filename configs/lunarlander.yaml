# lunarlander: thesis epsilon 0.05 (chapter 6). Every key is a field of tsdl_torch.config.DkNNConfig.
env: lunarlander
n_episodes: 50
seed: 0
epsilon: 0.05
weighting: proportional
directed: true
standardize: false
k: 5
gamma: 0.99
k_landmark: 5
methods: [tsdl, l2]
test_episodes: 10
test_seed: 10000
