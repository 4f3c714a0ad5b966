# The main job on pendulum: python -m train.dknn --config configs/pendulum.yaml [key=value ...]
# Every key is a field of tsdl_torch.jobs.DkNNConfig (python -m train.dknn --help); the keys not
# given take the library's defaults, and epsilon the thesis's value for the domain (0.06,
# tsdl_torch.envs.THESIS_EPSILON).
env: pendulum
n_episodes: 60
test_episodes: 10
