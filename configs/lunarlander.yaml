# The main job on lunarlander: python -m train.dknn --config configs/lunarlander.yaml [key=value ...]
# Every key is a field of tsdl_torch.jobs.DkNNConfig (python -m train.dknn --help); the keys not
# given take the library's defaults, and epsilon the thesis's value for the domain (0.05,
# tsdl_torch.envs.THESIS_EPSILON).
env: lunarlander
n_episodes: 50
test_episodes: 10
