import json
import warnings

import pytest
import yaml

from tsdl_torch.config import load_config, parse_args
from tsdl_torch.jobs import DkNNConfig
from train import dknn as main_job


def test_main_job_end_to_end(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(dict(env="cartpole", n_episodes=8, epsilon=0.25, k=3,
                                       test_episodes=2, run_root=str(tmp_path / "runs"),
                                       run_name="tiny", progress=False)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        assert main_job.main(["--config", str(cfg), "gamma=0.95"]) == 0
    run = tmp_path / "runs" / "tiny"
    metrics = json.loads((run / "metrics.json").read_text())
    resolved = yaml.safe_load((run / "config.yaml").read_text())
    assert resolved["gamma"] == 0.95 and resolved["k_landmark"] == 5  # defaults filled in
    for m in ("tsdl", "l2"):
        assert 8 <= metrics[m]["mean"] <= 200 and len(metrics[m]["returns"]) == 2
        assert metrics[m]["converged"]
    assert metrics["graph"]["nodes"] > 0 and (run / "transitions.npz").exists()

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    acc = EventAccumulator(str(run)).Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"graph/nodes", "graph/edges", "tsdl/value_iteration_residual", "test/tsdl_mean",
            "test/l2_mean", "time/tsdl_fit_seconds"} <= tags
    residuals = acc.Scalars("tsdl/value_iteration_residual")
    assert len(residuals) == metrics["tsdl"]["value_iterations"] > 1
    assert "hyperparameters" in "".join(acc.Tags()["tensors"])


def test_default_run_folder_name(tmp_path):
    cfg = load_config(DkNNConfig, overrides=[f"run_root={tmp_path}", "env=acrobot", "seed=3"])
    from tsdl_torch.jobs.runlog import Run
    run = Run(cfg, "acrobot", "dknn")
    run.writer.close()
    name = run.dir.name.split("__")
    assert name[:3] == ["acrobot", "dknn", "3"] and name[3].isdigit()


@pytest.mark.parametrize("overrides,match", [
    (["epsilon=0"], "'epsilon' must be > 0; got 0"),
    (["k=0"], "'k' must be >= 1; got 0"),
    (["gamma=1.0"], "'gamma' must be < 1.0; got 1.0"),
    (["k=five"], "'k' must be of type int"),
    (["weighting=heat"], r"'weighting' must be one of \['proportional', 'binary', 'l2'\]"),
    (["methods=[tsdl, ppo]"], "'methods' must be a list of one of"),
    (["epsilonn=0.1"], "unknown config key 'epsilonn'"),
    (["k"], "must have the form key=value"),
])
def test_bad_config_values(overrides, match):
    with pytest.raises(ValueError, match=match):
        load_config(DkNNConfig, overrides=overrides)


def test_unknown_key_in_yaml_and_cli_exit(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("env: cartpole\nlearning_rate: 0.1\n")
    with pytest.raises(ValueError, match="unknown config key 'learning_rate'.*allowed keys"):
        load_config(DkNNConfig, cfg)
    with pytest.raises(SystemExit):
        parse_args(DkNNConfig, ["--config", str(cfg)])
    assert "learning_rate" in capsys.readouterr().err


def test_shipped_configs_load_with_the_thesis_epsilon():
    from pathlib import Path

    from tsdl_torch.jobs.config import epsilon_for
    eps = dict(cartpole=0.25, catcher=0.19, acrobot=0.13, pendulum=0.06, lunarlander=0.05)
    for name, e in eps.items():
        cfg = load_config(DkNNConfig, Path(__file__).parents[1] / "configs" / f"{name}.yaml")
        assert cfg.env == name and cfg.epsilon is None and epsilon_for(cfg) == e
    cfg = load_config(DkNNConfig, overrides=["env=CartPole-v1"])  # no thesis value to take
    with pytest.raises(ValueError, match="'epsilon' has no default for env 'CartPole-v1'"):
        epsilon_for(cfg)
    assert epsilon_for(load_config(DkNNConfig, overrides=["env=CartPole-v1", "epsilon=0.3"])) == 0.3


def test_main_job_saves_policies_that_load_and_act(tmp_path):
    import gymnasium as gym
    import numpy as np

    import tsdl_torch as T
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        assert main_job.main(["env=cartpole", "n_episodes=6", "test_episodes=1",
                              f"run_root={tmp_path}", "run_name=r", "progress=false"]) == 0
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    for method in ("tsdl", "l2"):
        assert metrics[method]["policy"] == str(tmp_path / "r" / f"policy_{method}.pt")
    # the README's three lines
    policy = T.load(tmp_path / "r" / "policy_tsdl.pt")
    obs, _ = gym.make("tsdl/CartPole-v0").reset(seed=0)
    action = policy.act(obs)
    assert action in (0, 1) and isinstance(action, int)
    assert isinstance(policy.distance, T.GraphDistance)
    tr = T.Transitions.load(tmp_path / "r" / "transitions.npz")
    refit = T.DkNN(T.GraphDistance(T.TSDLGraph.build(tr, 0.25)), tr).fit()
    X = tr.observations[:20] + 0.01
    np.testing.assert_array_equal(policy.q_values(X), refit.q_values(X))
