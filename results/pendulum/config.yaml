add_methods: null
backend: process
domain: pendulum
epsilon_factors: null
first_seed: 0
k_size: null
ks: null
method_params:
  l2:
    k: 5
  tsdl:
    k: 5
methods: null
n_seeds: null
n_workers: null
plots: true
profile: full
progress: true
ray_address: null
results_root: results
resume: true
run_root: runs
sizes: null
tensorboard: true
test_episodes: null
test_seed: 10000
