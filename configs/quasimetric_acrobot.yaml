# The neural quasimetric on Acrobot (100 random episodes, about 50,000 states), 10 minutes.
#   python -m train.quasimetric --config configs/quasimetric_acrobot.yaml
# Every key is a field of tsdl_torch.jobs.QuasimetricJobConfig; the model and training keys not
# given take the library's defaults (QuasimetricDistance, TrainConfig), epsilon the thesis's.
env: acrobot
n_episodes: 100
steps: 6000
time_limit: 600
eval_every: 500
threads: 2
dknn_test_episodes: 10
