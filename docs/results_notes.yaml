# Notes on the claims of chapter 6, one entry per claim id, for the last column of
# docs/results.md (python -m train.experiments --report): what was tried
# (parameters, variants) and the likely reason where a claim does not reproduce.
# An entry that is empty or starts with TODO shows as a dash.
cartpole_near_200: TODO
cartpole_close_to_l2: TODO
cartpole_pg_need_more: TODO
catcher_plateau_75: TODO
catcher_ppo_200: TODO
catcher_l2_trpo_flat: TODO
acrobot_l2_ahead: TODO
acrobot_tsdl_surpasses: TODO
pendulum_ahead_every_size: TODO
pendulum_plateau_200: TODO
lunarlander_directed_proportional_best: TODO
lunarlander_only_positive_max: TODO
acrobot_sparsification: TODO
