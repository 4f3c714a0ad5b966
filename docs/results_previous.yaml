# The verdicts of the report before issue 20's runs (k fixed at 5, Acrobot's epsilon grid up to
# 0.26, the neural row from 60-second fits on CartPole and Acrobot only). The report shows them
# beside the new verdicts (python -m train.experiments --report).
label: "before the k sweep (k = 5)"
verdicts:
  cartpole_near_200: "yes"
  cartpole_close_to_l2: "yes"
  cartpole_pg_need_more: "yes"
  catcher_plateau_75: "no"
  catcher_ppo_200: partly
  catcher_l2_trpo_flat: "no"
  acrobot_l2_ahead: "yes"
  acrobot_tsdl_surpasses: "no"
  pendulum_ahead_every_size: "no"
  pendulum_plateau_200: partly
  lunarlander_directed_proportional_best: "no"
  lunarlander_only_positive_max: partly
  acrobot_sparsification: partly
