# Notes on the claims of chapter 6, one entry per claim id, for the last column of
# docs/results.md (python -m train.experiments --report): what was tried
# (parameters, variants) and the likely reason where a claim does not reproduce.
# An entry that is empty or starts with TODO shows as a dash.
cartpole_near_200: "Quick profile (2 seeds, 10 test episodes). bench/cartpole_returns.py (3 seeds x 20 test episodes) gives 166.1, 192.7, 195.2 at 50, 100, 200 episodes."
cartpole_close_to_l2: "As in the thesis: L2-DkNN 167.1, 193.1, 197.5 at 50, 100, 200 episodes (bench/cartpole_returns.py)."
cartpole_pg_need_more: "Quick profile only; with 2 seeds TRPO reaches the level at n = 100 in one lucky pair of runs. The full profile (10 seeds) decides."
catcher_plateau_75: "The quick grid (5, 20, 50, 100, 200) with 2 seeds and 10 test episodes per policy (returns are +-1, so one test episode moves the mean by 0.2) is too coarse to place a plateau; the full profile runs 9 sizes x 10 seeds x 100 test episodes."
catcher_ppo_200: TODO
catcher_l2_trpo_flat: "L2-DkNN improves here because our Catcher observation is scaled (positions / 64, velocity / 12.1), so L2 is meaningful; the thesis's PLE state was in pixels, where L2 is dominated by the positions."
acrobot_l2_ahead: TODO
acrobot_tsdl_surpasses: "Tried: the thesis's epsilon 0.13 (the quick profile does not sweep it) and the normalized-aggregation variant (no better: -351.8 at n = 100). Likely reasons: sizes stop at 100 here (the thesis saw the crossing late), and with -1 rewards gamma^d shrinks a neighbour's value towards 0, so graph-distant neighbours look better; the full profile sweeps epsilon."
pendulum_ahead_every_size: TODO
pendulum_plateau_200: TODO
lunarlander_directed_proportional_best: TODO
lunarlander_only_positive_max: "PPO's positive mean max-return comes from one of 2 seeds (quick profile); the full profile has 10."
acrobot_sparsification: "eta = 0.06 keeps 94 % of our Acrobot states (the thesis: 28 %): the thesis's state scale for eta must have differed; eta = 0.3 keeps 23 % (11,421 of 50,086)."
