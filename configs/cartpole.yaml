# The main job on cartpole: python -m train.dknn --config configs/cartpole.yaml [key=value ...]
# Every key is a field of tsdl_torch.jobs.DkNNConfig (python -m train.dknn --help); the keys not
# given take the library's defaults, and epsilon the thesis's value for the domain (0.25,
# tsdl_torch.envs.THESIS_EPSILON).
env: cartpole
n_episodes: 200
test_episodes: 20
