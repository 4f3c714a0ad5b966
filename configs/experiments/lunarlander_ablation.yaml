# Figure 6.5a only: the four adjacency/weighting schemes of TSDL and L2 on Lunar Lander, with a
# wider epsilon grid than the full profile's. Every key is a field of
# tsdl_torch.experiments.ExperimentConfig (python -m train.experiments --help lists them).
#   python -m train.experiments --config configs/experiments/lunarlander_ablation.yaml
domain: lunarlander
profile: full
methods: [tsdl, tsdl_undirected, tsdl_binary, tsdl_binary_undirected, l2]
epsilon_factors: [0.6, 0.8, 1.0, 1.25, 1.6]
ks: [5]
method_params:
  l2: {k: [3, 5, 10]}    # a list is swept; a single value is fixed
