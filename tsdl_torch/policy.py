"""A goal-conditioned policy network trained from a distance: :class:`GoalPolicy`.

A transition-count distance is a goal-conditioned value, ``V(s, g) = -d(s, g)``. GoalPolicy
fits a network pi(a | s, g) to the dataset's actions by advantage-weighted regression (AWR, as
OGBench's GCIVL, GCIQL and HIQL actors): each sample (s_t, a_t) with a goal g is weighted by
``exp(A / (temperature * h))``, clipped at ``max_weight``, where ``A = d(s_t, g) - h -
d(s_{t+h}, g)`` is what the sample's own episode gains toward g over its next ``h`` steps
(``h = lookahead``; 1 gives ``d(s, g) - 1 - d(s', g)``); or, with ``extraction="ddpgbc"``,
by a critic regressed on the distance's values and climbed with behaviour cloning (DDPG+BC,
as OGBench's GCIQL and QRL actors). At test time it needs the network alone: no distance, no
dataset.
"""
from __future__ import annotations

import contextlib
import numbers
import time

import numpy as np
import torch
from torch import nn

from ._checks import check_choice, check_scalar, check_states
from .checkpoint import load_object, register, save_object
from .distances import L2Distance, check_distance_and_batch

_PARAMS_VERSION = 1
_HEADS = ("tanh_gaussian", "deterministic")
_TARGETS = ("auto", "pool", "direct")
_EXTRACTIONS = ("awr", "ddpgbc")
_EPS = 1e-4  # dataset actions at the bounds, pulled inside for atanh


@register("GoalPolicy")
class GoalPolicy(nn.Module):
    """A goal-conditioned policy network pi(a | s, g) fitted to a distance by AWR.

    ``GoalPolicy(**settings).fit(distance, transitions)``; ``GoalPolicy()`` is valid, and the
    state and action dimensions come from the transitions. Continuous actions (a ``Box``):
    a tanh-squashed Gaussian (state-independent std) or a deterministic tanh output, on
    actions rescaled from the data's range to [-1, 1] and back (PointMaze's are already
    there); discrete actions: a categorical. ``act`` returns the mode unless ``sample=True``.

    Goals of the training samples are drawn as OGBench's ``GCDataset`` draws them: a future
    state of the sample's own episode at a geometric offset (``p_future``, ``discount``), a
    random dataset state (``p_random``), or the sample's own state (``p_self``).

    The distance targets come from one batched call a step:

    * ``targets="direct"`` (the neural quasimetric and L2 under ``"auto"``): the distances of
      the step's (s_t, g) and (s_{t+h}, g) pairs in one call. For the network, the latents of
      every distinct dataset state are computed once at the start (4 bytes a latent
      coordinate: 1 GB at 1M states of 256; without a ``StateTable``), and a step runs its
      head on the 2 x ``batch_size`` pairs: about 1 ms.
    * ``targets="pool"`` (every other distance, the exact graph among them): the goals are drawn
      from a pool of ``pool_size`` dataset states whose distances from every distinct dataset
      state are precomputed (``distance.sources(states).to(pool)``: one reverse search a goal,
      about 0.3 s at 1M states, and 4 bytes a state a goal: 0.5 GB for 128 goals at 1M); a
      step then reads the table. The pool starts with ``4 * refresh_count`` goals; every
      ``refresh_every`` steps, while the searches have taken less than ``refresh_share`` of
      the fit's time, ``refresh_count`` goals are added (until ``pool_size``), then replaced. A future goal is then the pool goal, and the sample a state before it in its
      episode (the geometric offset backward): the same pairs as OGBench's, drawn from the
      goal's end.

    Parameters
    ----------
    hidden : int >= 1
        Width of the hidden layers.
    n_layers : int >= 1
        Hidden layers (GELU).
    fourier : int >= 0
        Random Fourier features (sin, cos of ``2 pi B x``) of the standardised state and goal
        fed beside them, so that the network can change fast across a thin wall; 0: none.
    fourier_scale : float > 0
        Std of their frequencies, in cycles per std of the states.
    action_head : {"tanh_gaussian", "deterministic"}
        For continuous actions: the log-likelihood of the atanh of the action under a
        Gaussian (its Jacobian term does not depend on the network and is left out), or the
        squared error of the tanh output. Ignored for discrete actions.
    extraction : {"awr", "ddpgbc"}
        How the policy is drawn from the distance. "awr": advantage-weighted regression
        (above). "ddpgbc" (continuous actions; OGBench's GCIQL and QRL actors): a critic
        network Q(s, a, g) regresses the distance's value of each sample's action,
        ``-(h + d(s_{t+h}, g))``, and the policy's mode maximises it, normalised by its mean
        magnitude, plus ``bc_weight`` times the squared distance to the dataset action (in the
        [-1, 1] units). It can pick actions no single sample took, where AWR re-weighs the
        data's.
    bc_weight : float >= 0
        The behaviour-cloning weight of "ddpgbc" (OGBench's alpha, in these units). On random
        plane moves 0.03-0.3 let the critic lead and keep the direction; 1.0 mostly clones the
        data, 10 loses the direction.
    temperature : float > 0
        AWR temperature, in transitions per look-ahead step: the weight is
        ``exp(A / (temperature * h))``. 0.1 is GCIVL's alpha = 10 in these units; it beat 0.3
        on PointMaze's validation tasks (100 against 97 %, medium navigate, exact).
    max_weight : float > 0
        Clip of the weights (OGBench: 100). A pair whose advantage is undefined (the goal
        unreachable from s_t and from s_{t+h}) weighs 0.
    lookahead : int >= 1
        ``h``: the steps of the sample's episode its advantage spans (fewer at the episode's
        end: its own count).
    p_future, p_random, p_self : float in [0, 1], summing to 1
        Proportions of the goal kinds (above).
    discount : float in (0, 1)
        The geometric offsets' parameter: offset ~ Geometric(1 - discount), mean
        ``1 / (1 - discount)`` steps.
    targets : {"auto", "pool", "direct"}
        How the distances are computed (above).
    pool_size, refresh_every, refresh_count : int >= 1
    refresh_share : float in [0, 1]
        The pool's search budget (above).
    batch_size : int >= 1
        256: on the CPU a step of the 256 x 2 network costs about 5 ms, so a 600 s fit makes
        about 70,000 of them (OGBench: 1024 a batch, 1M steps on a GPU).
    lr : float > 0
        Adam learning rate (constant).
    steps : int >= 1
        Optimisation steps, unless ``time_limit`` ends the fit first.
    time_limit : float > 0 or None
        Seconds of the whole fit (pool searches and validation included). The default, 600 s,
        keeps a fit on 1M transitions under 15 minutes on 2 CPU cores.
    log_every : int >= 1
        Steps between TensorBoard records of the loss and the advantage statistics.
    eval_every : int >= 1
        Steps between validation runs, with ``eval_env`` given to :meth:`fit`.
    eval_tasks : int >= 1
        Validation tasks (the family's ``validation_tasks``, seed 0) a validation run plays,
        one episode each.
    seed : int >= 0
        Seeds the network's initialisation and the sampling.
    device : str
        Torch device of the fit and of :meth:`act` ("cpu", "cuda").

    Attributes
    ----------
    net_ : torch.nn.Sequential
        The network, from ``[s, g]`` (standardised, with their Fourier features) to the action
        head's outputs.
    discrete_ : bool
    state_dim_, action_dim_ : int
        ``action_dim_`` is the number of actions for discrete actions.
    targets_ : str
        "pool" or "direct": how the fit read the distance.
    steps_ : int
    fit_seconds_, search_seconds_ : float
        Seconds of the fit, and of its pool searches.
    history_ : list of dict
        The logged statistics (``step``, ``loss``, ``adv_mean``, ``adv_std``, ``weight_mean``,
        ``clipped``, ``undefined``; ``validation_success`` where a validation ran).

    Shape:
        ``forward(s, g)``: ``(..., state_dim)`` broadcastable -> the head's outputs
        ``(..., action_dim)`` (the mean before tanh, or the logits).
    """

    def __init__(self, hidden=256, n_layers=2, fourier=0, fourier_scale=1.0,
                 action_head="tanh_gaussian", extraction="awr", bc_weight=0.1,
                 temperature=0.1, max_weight=100.0, lookahead=1,
                 p_future=0.7, p_random=0.3, p_self=0.0, discount=0.99, targets="auto",
                 pool_size=128, refresh_every=50, refresh_count=8, refresh_share=0.25,
                 batch_size=256, lr=1e-3, steps=200_000, time_limit=600.0, log_every=100,
                 eval_every=5000, eval_tasks=20, seed=0, device="cpu"):
        super().__init__()
        I, R = numbers.Integral, numbers.Real
        c = dict(hidden=check_scalar(hidden, "hidden", I, low=1),
                 n_layers=check_scalar(n_layers, "n_layers", I, low=1),
                 fourier=check_scalar(fourier, "fourier", I, low=0),
                 fourier_scale=float(check_scalar(fourier_scale, "fourier_scale", R, low=0,
                                                  low_inclusive=False)),
                 action_head=check_choice(action_head, "action_head", _HEADS),
                 extraction=check_choice(extraction, "extraction", _EXTRACTIONS),
                 bc_weight=float(check_scalar(bc_weight, "bc_weight", R, low=0)),
                 temperature=float(check_scalar(temperature, "temperature", R, low=0,
                                                low_inclusive=False)),
                 max_weight=float(check_scalar(max_weight, "max_weight", R, low=0,
                                               low_inclusive=False)),
                 lookahead=check_scalar(lookahead, "lookahead", I, low=1))
        for name, p in (("p_future", p_future), ("p_random", p_random), ("p_self", p_self)):
            c[name] = float(check_scalar(p, name, R, low=0, high=1))
        if not np.isclose(c["p_future"] + c["p_random"] + c["p_self"], 1.0):
            raise ValueError(f"p_future + p_random + p_self must be 1; got {p_future!r} + "
                             f"{p_random!r} + {p_self!r}")
        c.update(discount=float(check_scalar(discount, "discount", R, low=0, high=1,
                                             low_inclusive=False, high_inclusive=False)),
                 targets=check_choice(targets, "targets", _TARGETS),
                 pool_size=check_scalar(pool_size, "pool_size", I, low=1),
                 refresh_every=check_scalar(refresh_every, "refresh_every", I, low=1),
                 refresh_count=check_scalar(refresh_count, "refresh_count", I, low=1),
                 refresh_share=float(check_scalar(refresh_share, "refresh_share", R, low=0,
                                                  high=1)),
                 batch_size=check_scalar(batch_size, "batch_size", I, low=1),
                 lr=float(check_scalar(lr, "lr", R, low=0, low_inclusive=False)),
                 steps=check_scalar(steps, "steps", I, low=1),
                 time_limit=None if time_limit is None else float(check_scalar(
                     time_limit, "time_limit", R, low=0, low_inclusive=False)),
                 log_every=check_scalar(log_every, "log_every", I, low=1),
                 eval_every=check_scalar(eval_every, "eval_every", I, low=1),
                 eval_tasks=check_scalar(eval_tasks, "eval_tasks", I, low=1),
                 seed=check_scalar(seed, "seed", I, low=0))
        if not isinstance(device, (str, torch.device)):
            raise ValueError(f"device must be a torch device name ('cpu', 'cuda'); got "
                             f"{device!r}")
        c["device"] = str(device)
        self.settings = c
        self.net_ = None

    def extra_repr(self):
        shown = ", ".join(f"{k}={v!r}" for k, v in self.settings.items())
        if self.net_ is None:
            return shown + " (not fitted)"
        kind = "n_actions" if self.discrete_ else "action_dim"
        return f"{shown}, state_dim_={self.state_dim_}, {kind}={self.action_dim_}"

    # -- the network ------------------------------------------------------------------------
    def _build(self, state_dim, action_dim, discrete, mean, std, low, high):
        s = self.settings
        self.state_dim_, self.action_dim_, self.discrete_ = state_dim, action_dim, discrete
        f = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
        self.register_buffer("state_mean_", f(mean))
        self.register_buffer("state_std_", f(std))
        self.register_buffer("action_low_", f(low))
        self.register_buffer("action_high_", f(high))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(s["seed"])
            self.register_buffer("frequencies_", s["fourier_scale"] * torch.randn(
                s["fourier"], 2 * state_dim))
            layers, width = [], 2 * state_dim + 2 * s["fourier"]
            for _ in range(s["n_layers"]):
                layers += [nn.Linear(width, s["hidden"]), nn.GELU()]
                width = s["hidden"]
            layers.append(nn.Linear(width, action_dim))
            self.net_ = nn.Sequential(*layers)
            self.critic_ = None
            if s["extraction"] == "ddpgbc":
                layers, width = [], 2 * state_dim + 2 * s["fourier"] + action_dim
                for _ in range(s["n_layers"]):
                    layers += [nn.Linear(width, s["hidden"]), nn.GELU()]
                    width = s["hidden"]
                layers.append(nn.Linear(width, 1))
                self.critic_ = nn.Sequential(*layers)
        self.log_std_ = nn.Parameter(torch.zeros(0 if discrete else action_dim))
        return self.to(s["device"])

    def _inputs(self, s, g):
        s, g = torch.broadcast_tensors(s, g)
        x = torch.cat([(s - self.state_mean_) / self.state_std_,
                       (g - self.state_mean_) / self.state_std_], dim=-1)
        if len(self.frequencies_):
            phase = 2 * np.pi * x @ self.frequencies_.T
            x = torch.cat([x, torch.sin(phase), torch.cos(phase)], dim=-1)
        return x

    def forward(self, s, g):
        return self.net_(self._inputs(s, g))

    def _nll(self, out, a):
        """Per-row negative log-likelihood (or squared error) of dataset actions ``a``
        (indices, or actions scaled to [-1, 1])."""
        if self.discrete_:
            return nn.functional.cross_entropy(out, a, reduction="none")
        if self.settings["action_head"] == "deterministic":
            return ((torch.tanh(out) - a) ** 2).sum(-1)
        u = torch.atanh(a.clamp(-1 + _EPS, 1 - _EPS))
        log_std = self.log_std_.clamp(-5.0, 2.0)
        return (0.5 * ((u - out) / log_std.exp()) ** 2 + log_std).sum(-1)

    def _scale_actions(self, a):
        span = (self.action_high_ - self.action_low_).clamp(min=1e-12)
        return 2 * (a - self.action_low_) / span - 1

    # -- fitting ----------------------------------------------------------------------------
    def fit(self, distance, transitions, *, writer=None, log_dir=None, eval_env=None,
            progress=False):
        """Fit the network to ``transitions`` by AWR on ``distance``'s gains; returns ``self``.

        Parameters
        ----------
        distance : Distance
            Of the transitions' state dimension (exact, neural, L2, waypoints).
        transitions : Transitions
            Each episode's rows in order (as ``collect`` and the dataset readers give them).
        writer : torch.utils.tensorboard.SummaryWriter, optional
            Receives ``policy/loss``, ``policy/adv_mean``, ``policy/adv_std``,
            ``policy/weight_mean``, ``policy/clipped``, ``policy/undefined`` and
            ``policy/validation_success``.
        log_dir : str or Path, optional
            Make a writer there (closed at the end) when ``writer`` is not given.
        eval_env : str, optional
            An OGBench environment name: every ``eval_every`` steps and at the end, the success
            on ``eval_tasks`` of its family's validation tasks (never an evaluation task).
        progress : bool
            Show a progress bar.
        """
        s = self.settings
        check_distance_and_batch(distance, transitions)
        tr = transitions
        if distance.dim is not None and distance.dim != tr.state_dim:
            raise ValueError(f"distance measures states of {distance.dim} features, but the "
                             f"transitions have state_dim={tr.state_dim}")
        if s["extraction"] == "ddpgbc" and tr.discrete:
            raise ValueError("extraction='ddpgbc' needs continuous actions; got discrete ones "
                             "(use extraction='awr')")
        t_start = time.perf_counter()
        targets = s["targets"]
        if targets == "auto":
            from .quasimetric import QuasimetricDistance
            targets = ("direct" if isinstance(distance, (QuasimetricDistance, L2Distance))
                       else "pool")
        states = np.concatenate([tr.observations, tr.next_observations])
        std = states.std(0)
        if tr.discrete:
            low = high = np.zeros(0)
        else:
            low, high = tr.actions.min(0), tr.actions.max(0)
            high = np.where(high > low, high, low + 1)
        self._build(tr.state_dim, tr.n_actions if tr.discrete else tr.action_dim, tr.discrete,
                    states.mean(0), np.where(std > 0, std, 1.0), low, high)
        self.targets_ = targets
        data = _Samples(self, distance, tr, targets)
        dev = s["device"]
        actions = torch.as_tensor(tr.actions, device=dev)
        actions = actions.long() if tr.discrete else self._scale_actions(actions.float())
        opt = torch.optim.Adam(self.parameters(), lr=s["lr"], foreach=True)
        own = writer is None and log_dir is not None
        if own:
            from torch.utils.tensorboard import SummaryWriter
            writer = SummaryWriter(log_dir=str(log_dir))
        tasks = _validation_tasks(eval_env, s["eval_tasks"]) if eval_env is not None else None
        from tqdm.auto import tqdm
        bar = tqdm(total=s["steps"], desc="GoalPolicy", disable=not progress, leave=False)
        self.history_, self.steps_, stats = [], 0, []
        self._q_scale = None
        limit = s["time_limit"]
        self.train()
        try:
            for step in range(1, s["steps"] + 1):
                data.maybe_refresh(step, time.perf_counter() - t_start)
                rows, S, G, adv, h, d_next = data.batch()
                w = torch.exp(adv / (s["temperature"] * h)).clamp(max=s["max_weight"])
                w = torch.nan_to_num(w, nan=0.0)
                if self.critic_ is None:
                    loss = (w * self._nll(self.forward(S, G), actions[rows])).mean()
                else:
                    loss = self._ddpgbc_loss(S, G, actions[rows], -(h + d_next))
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                self.steps_ = step
                bar.update(1)
                over = limit is not None and time.perf_counter() - t_start >= limit
                last = over or step == s["steps"]
                if step % max(1, s["log_every"] // 10) == 0 or last:  # a sample of the window
                    stats.append(torch.stack([loss.detach(),
                                              *_adv_stats(adv, w, s["max_weight"])]))
                if step % s["log_every"] == 0 or last:
                    rec = dict(zip(("loss", "adv_mean", "adv_std", "weight_mean", "clipped",
                                    "undefined"), torch.stack(stats).mean(0).tolist()))
                    stats = []
                    rec["step"] = step
                    if tasks is not None and (step % s["eval_every"] == 0 or last):
                        rec["validation_success"] = self._validate(eval_env, tasks)
                        self.train()
                    self.history_.append(rec)
                    if writer is not None:
                        for k, v in rec.items():
                            if k != "step":
                                writer.add_scalar(f"policy/{k}", v, step)
                if over:
                    break
        finally:
            bar.close()
            self.eval()
            if own:
                writer.close()
        self.search_seconds_ = data.search_seconds
        self.fit_seconds_ = time.perf_counter() - t_start
        return self

    def _ddpgbc_loss(self, S, G, a, q_target):
        """The critic's regression on the dataset actions' values (finite ones), plus the
        policy's: its mode's critic value, normalised, and the behaviour-cloning term."""
        x = self._inputs(S, G)
        ok = torch.isfinite(q_target)
        if self._q_scale is None and ok.any():  # the critic learns values in this unit
            self._q_scale = float(q_target[ok].abs().median().clamp(min=1.0))
        # unreachable goals (inf) leave the regression; zeros in their place keep inf * 0 out
        # of the gradient
        q_target = torch.where(ok, q_target, 0.0) / (self._q_scale or 1.0)
        q_data = self.critic_(torch.cat([x, a], -1)).squeeze(-1)
        critic = (((q_data - q_target) ** 2) * ok).sum() / ok.sum().clamp(min=1)
        pi = torch.tanh(self.net_(x))
        for p in self.critic_.parameters():  # the policy's gradient leaves the critic alone
            p.requires_grad_(False)
        q_pi = self.critic_(torch.cat([x, pi], -1)).squeeze(-1)
        for p in self.critic_.parameters():
            p.requires_grad_(True)
        actor = -q_pi.mean() / q_pi.abs().mean().detach().clamp(min=1e-6)
        bc = ((pi - a) ** 2).sum(-1).mean()
        return critic + actor + self.settings["bc_weight"] * bc

    def _validate(self, env_name, tasks):
        from .goals import evaluate_goals
        self.eval()
        return evaluate_goals(self, env_name, 1, tasks=tasks)["success"]

    # -- acting -----------------------------------------------------------------------------
    def _check_fitted(self):
        if self.net_ is None:
            raise ValueError("this GoalPolicy is not fitted: call fit(distance, transitions) "
                             "first, or tsdl_torch.load a saved one")

    @torch.inference_mode()
    def act(self, obs, goal, sample=False):
        """The action toward ``goal``: the mode, or a draw with ``sample=True`` (the
        deterministic head's draw is its mode).

        Shape:
            obs ``(d,)``, goal ``(d,)`` -> one action (an int, or a float array
            ``(action_dim,)``); obs ``(n, d)`` with one goal ``(d,)`` or one per row ``(n,
            d)`` (or one state with ``n`` goals) -> ``(n,)`` or ``(n, action_dim)``.
        """
        self._check_fitted()
        one = np.ndim(obs) == 1 and np.ndim(goal) == 1
        S, G = (check_states(np.atleast_2d(np.asarray(x, dtype=np.float64)), name,
                             dim=self.state_dim_) for x, name in ((obs, "obs"), (goal, "goal")))
        if len(S) != len(G) and 1 not in (len(S), len(G)):
            raise ValueError(f"obs and goal must have one row each, or as many rows; got "
                             f"{len(S)} and {len(G)}")
        dev = self.state_mean_.device
        out = self.forward(torch.as_tensor(S, dtype=torch.float32, device=dev),
                   torch.as_tensor(G, dtype=torch.float32, device=dev))
        if self.discrete_:
            a = (torch.distributions.Categorical(logits=out).sample() if sample
                 else out.argmax(-1)).cpu().numpy()
            return int(a[0]) if one else a
        if sample and self.settings["action_head"] == "tanh_gaussian":
            out = out + self.log_std_.clamp(-5.0, 2.0).exp() * torch.randn_like(out)
        a = (torch.tanh(out) + 1) / 2 * (self.action_high_ - self.action_low_) + self.action_low_
        a = a.double().cpu().numpy()
        return a[0] if one else a

    # -- files ------------------------------------------------------------------------------
    def save(self, path):
        """Write the settings and the fitted network to one file (``tsdl_torch.load``)."""
        self._check_fitted()
        save_object(self, path)

    @classmethod
    def load(cls, path, device=None):
        return load_object(cls, path, device)

    def _payload(self):
        return dict(params_version=_PARAMS_VERSION, params=dict(self.settings),
                    dims=dict(state_dim=self.state_dim_, action_dim=self.action_dim_,
                              discrete=self.discrete_, targets=self.targets_),
                    state_dict={k: v.detach().cpu() for k, v in self.state_dict().items()},
                    fit=dict(steps=self.steps_, fit_seconds=self.fit_seconds_,
                             search_seconds=self.search_seconds_))

    @classmethod
    def _from_payload(cls, data, device=None):
        version = data.get("params_version")
        if not isinstance(version, int) or not 1 <= version <= _PARAMS_VERSION:
            raise ValueError(f"GoalPolicy file of parameter version {version!r}: this "
                             f"tsdl_torch reads version 1 to {_PARAMS_VERSION}; upgrade it")
        params = dict(data["params"])
        if device is not None:
            params["device"] = str(device)
        elif not torch.cuda.is_available():
            params["device"] = "cpu"
        new = cls(**params)
        d, sd = data["dims"], data["state_dict"]
        new._build(d["state_dim"], d["action_dim"], d["discrete"], sd["state_mean_"],
                   sd["state_std_"], sd["action_low_"], sd["action_high_"])
        new.load_state_dict(sd)
        new.targets_ = d["targets"]
        f = data.get("fit", {})
        new.steps_, new.fit_seconds_ = f.get("steps", 0), f.get("fit_seconds", 0.0)
        new.search_seconds_, new.history_ = f.get("search_seconds", 0.0), []
        return new.eval()


def _adv_stats(adv, w, max_weight):
    """Mean and std of the finite advantages, mean weight, clipped and undefined fractions."""
    ok = torch.isfinite(adv)
    a = adv[ok] if ok.any() else adv.new_zeros(1)
    return (a.mean(), a.std() if len(a) > 1 else a.new_zeros(()), w.mean(),
            (w >= max_weight).float().mean(), torch.isnan(adv).float().mean())


def _validation_tasks(env_name, n):
    from . import manipulation, mazes
    for module in (mazes, manipulation):
        if env_name in module.ENV_NAMES:
            return module.validation_tasks(env_name, n, seed=0)
    raise ValueError(f"eval_env must be one of {sorted(mazes.ENV_NAMES + manipulation.ENV_NAMES)}"
                     f"; got {env_name!r}")


class _Samples:
    """The training pairs of a fit: sample rows, their goals and advantages (see GoalPolicy)."""

    def __init__(self, policy, distance, tr, targets):
        from .goals import _run_ends
        s = self.s = policy.settings
        self.policy, self.distance, self.targets = policy, distance, targets
        self.threads = torch.get_num_threads()  # the caller's, kept through the searches
        self.rng = np.random.default_rng(s["seed"])
        self.n, dev = len(tr), s["device"]
        self.run_end = _run_ends(tr)
        first = np.r_[True, self.run_end[1:] != self.run_end[:-1]]  # each run's first row
        self.run_start = np.flatnonzero(first)[np.cumsum(first) - 1]
        self.states_np, inv = np.unique(np.concatenate([tr.observations, tr.next_observations]),
                                        axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        self.obs_row, self.next_row = inv[:self.n], inv[self.n:]
        self.states = torch.as_tensor(self.states_np, dtype=torch.float32, device=dev)
        self.search_seconds, self.last_refresh = 0.0, 0
        self.Z = None
        from .quasimetric import QuasimetricDistance
        if (targets == "direct" and isinstance(distance, QuasimetricDistance)
                and distance.table is None):
            self.Z = self._latents(distance)
        if targets == "pool":
            t0 = time.perf_counter()
            self.sources = distance.sources(self.states_np)
            P = min(s["pool_size"], self.n)
            self.pool = self.rng.choice(self.n, P, replace=False)
            self.table = torch.empty((len(self.states_np), P), dtype=torch.float32, device=dev)
            self.filled = min(P, 4 * s["refresh_count"])  # the rest fill at the refreshes
            self._fill(np.arange(self.filled))
            self.search_seconds += time.perf_counter() - t0

    def _fill(self, slots):
        for i in range(0, len(slots), 16):  # 16 goals a call: 128 MB of float64 at 1M states
            part = slots[i:i + 16]
            with self._keep_threads():
                D = self.sources.to(self.states_np[self.obs_row[self.pool[part]]])
            self.table[:, torch.as_tensor(part, device=self.table.device)] = torch.as_tensor(
                D, dtype=torch.float32, device=self.table.device)

    def maybe_refresh(self, step, elapsed):
        s = self.s
        if (self.targets != "pool" or step - self.last_refresh < s["refresh_every"]
                or self.search_seconds > s["refresh_share"] * elapsed):
            return
        t0 = time.perf_counter()
        P, count = len(self.pool), min(s["refresh_count"], len(self.pool))
        if self.filled < P:  # the pool grows first, then its goals are replaced
            slots = np.arange(self.filled, min(P, self.filled + count))
            self.filled += len(slots)
        else:
            slots = self.rng.choice(P, count, replace=False)
            self.pool[slots] = self.rng.integers(0, self.n, count)
        self._fill(slots)
        self.last_refresh = step
        self.search_seconds += time.perf_counter() - t0

    def batch(self):
        """``(rows, states, goals, advantages, h, d(s_{t+h}, g))``: tensors on the fit's
        device."""
        s, rng, B = self.s, self.rng, self.s["batch_size"]
        kind = rng.choice(3, B, p=[s["p_future"], s["p_random"], s["p_self"]])
        offset = rng.geometric(1 - s["discount"], B)
        if self.targets == "pool":  # the goal first, then the sample before it
            slot = rng.integers(0, self.filled, B)
            g_row = self.pool[slot]
            rows = np.where(kind == 0, np.maximum(g_row - offset, self.run_start[g_row]),
                            np.where(kind == 1, rng.integers(0, self.n, B), g_row))
            goal = self.obs_row[g_row]
        else:
            rows = rng.integers(0, self.n, B)
            future = self.next_row[np.minimum(rows + offset - 1, self.run_end[rows])]
            goal = np.where(kind == 0, future, np.where(
                kind == 1, self.obs_row[rng.integers(0, self.n, B)], self.obs_row[rows]))
        ahead = np.minimum(rows + s["lookahead"] - 1, self.run_end[rows])
        h = ahead - rows + 1
        here, there = self.obs_row[rows], self.next_row[ahead]
        dev = self.states.device
        if self.targets == "pool":
            t = torch.as_tensor(np.stack([here, there]), device=dev)
            D = self.table[t, torch.as_tensor(slot, device=dev)]
        else:
            D = self._direct(np.r_[here, there], np.r_[goal, goal]).reshape(2, B)
        ht = torch.as_tensor(h, dtype=torch.float32, device=dev)
        adv = D[0] - ht - D[1]
        return (torch.as_tensor(rows, device=dev), self.states[here], self.states[goal], adv,
                ht, D[1])

    @contextlib.contextmanager
    def _keep_threads(self):
        """numba's OpenMP kernels (the graph's searches, the IQE head on the CPU) set the
        OpenMP thread count that torch shares: 2 after a call with 2 numba threads, under
        torch.set_num_threads(1). The caller's count is restored after each: torch's small
        ops ran 6x slower with the extra thread beside other work."""
        try:
            yield
        finally:
            torch.set_num_threads(self.threads)

    @torch.no_grad()
    def _latents(self, model, chunk=65536):
        """The network distance's latents of every distinct state, once (float32: 1 GB at 1M
        states of 256 latents), so that a step runs the head alone."""
        out = np.empty((len(self.states_np), model.config["latent_dim"]), np.float32)
        for i in range(0, len(out), chunk):
            x = torch.as_tensor(self.states_np[i:i + chunk], dtype=torch.float32,
                                device=model.device)
            out[i:i + chunk] = model.encode(x).float().cpu().numpy()
        return out

    @torch.no_grad()
    def _direct(self, a, b):
        """Distances of the state pairs ``(states[a], states[b])``, in one call."""
        from .quasimetric import QuasimetricDistance
        dist = self.distance
        if self.Z is not None:  # the head on the stored latents
            idx = np.arange(len(a))
            with self._keep_threads():
                D = dist.latent_pairs(self.Z[a].astype(np.float64),
                                      self.Z[b].astype(np.float64), idx, idx)
            return torch.as_tensor(D, dtype=torch.float32, device=self.states.device)
        if isinstance(dist, QuasimetricDistance):
            X = self.states[torch.as_tensor(a, device=self.states.device)].to(dist.device)
            Y = self.states[torch.as_tensor(b, device=self.states.device)].to(dist.device)
            with self._keep_threads():
                return dist(X, Y).float().to(self.states.device)
        ua, ia = np.unique(a, return_inverse=True)
        ub, ib = np.unique(b, return_inverse=True)
        with self._keep_threads():
            D = dist.sources(self.states_np[ua]).pairs(ia.reshape(-1), self.states_np[ub],
                                                      ib.reshape(-1))
        return torch.as_tensor(D, dtype=torch.float32, device=self.states.device)
