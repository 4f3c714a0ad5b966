# The main job on acrobot: python -m train.dknn --config configs/acrobot.yaml [key=value ...]
# Every key is a field of tsdl_torch.jobs.DkNNConfig (python -m train.dknn --help); the keys not
# given take the library's defaults, and epsilon the thesis's value for the domain (0.13,
# tsdl_torch.envs.THESIS_EPSILON).
env: acrobot
n_episodes: 100
test_episodes: 10
