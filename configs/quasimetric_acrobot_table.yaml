# The neural quasimetric on Acrobot with a state table: the default encoder for 4 minutes, then
# a 64-coordinate latent per training state for 6 minutes (docs/design.md, "The state table").
# k-nearest search and DkNN use the encoder, as without the table.
# Every key is a field of tsdl_torch.jobs.QuasimetricJobConfig.
env: acrobot
n_episodes: 100
steps: 100000
time_limit: 240
table: true
table_dim: 64
table_steps: 100000
table_time_limit: 360
eval_every: 1000  # evaluations take time from the table's 6 minutes
threads: 2
dknn_test_episodes: 10
