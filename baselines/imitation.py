"""Imitation of a teacher policy (the MPC baseline) into an SB3 actor (docs/model.md §Learned policy).

Behaviour cloning with noise injected into the executed actions (DART, Laskey
et al. 2017), then DAgger rounds (Ross et al. 2011):

1. the teacher flies episodes of ``scenario`` (the ``random`` family by
   default) with a team size drawn from ``team_sizes``; every agent's
   observation is stored with the teacher's action, while the executed action
   gets Gaussian noise of std ``noise`` (in the ``[-1, 1]`` scaled units) so
   that the data covers the states just off the teacher's path;
2. the actor (features extractor, policy MLP and action head of the SB3
   policy; the critic and ``log_std`` are left alone) is fitted to the mean
   action by mean squared error; with ``close_weight > 1`` the samples whose
   nearest other UAV is closer than ``close_distance`` weigh that much more
   (the near misses, where an action error becomes a separation violation,
   are a small share of the data);
3. each DAgger round flies the learner for a share ``learner_share`` of the
   agents (the others fly the teacher, so the team stays near the teacher's
   formation), the teacher labels every state, and the actor is refitted on
   all the data so far.

Timing: all of it runs on one core; the teacher costs about 1.3 ms per step
for 8 UAVs, and :func:`imitate` returns the wall time of each phase.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_env import FormationEnv
from formation_env.families import family_names

from .cli import setting
from .learned import stack_observations
from .sb3_policy import ActionScaling

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class ImitationSettings:
    """What :func:`imitate` does (samples count agent-steps)."""

    teacher: str = "mpc"  #: a baselines.policies spec (the CLI's --imitate)
    #: [m] an ``mpc`` teacher's hard separation margin above d1 (None: the MPC's own, 3 m).  A wider one
    #: leaves the learner's action error room before d1 (docs/model.md §Learned policy).
    teacher_separation_margin: float | None = setting(None, "[m] an mpc teacher's separation margin above d1 "
                                                      "(default: the MPC's, 3)")
    #: [m] an ``mpc`` teacher's hard clearance to the obstacles (None: the MPC's own, 2 m).
    teacher_obstacle_margin: float | None = setting(None, "[m] an mpc teacher's obstacle clearance "
                                                    "(default: the MPC's, 2)")
    scenario: Any = "random"  #: the CLI takes the training's --scenario
    team_sizes: tuple[int, ...] = setting((6, 8, 12, 14, 20), "team sizes drawn for the teacher's episodes (10 and "
                                          "16, the evaluation sizes, are left out by default)")
    samples: int = setting(1_200_000, "teacher-flown agent-steps (round 0)", flag="--imitation-samples")
    noise: float = setting(0.1, "std of the noise on the executed teacher action, scaled units (DART)",
                           flag="--dart-noise")
    dagger_rounds: int = setting(2, "DAgger rounds after behaviour cloning")
    dagger_samples: int = setting(800_000, "agent-steps per DAgger round")
    learner_share: float = setting(0.7, "fraction of agents the learner flies in a DAgger round")
    epochs: int = setting(8, "fit epochs per round", flag="--imitation-epochs")
    batch_size: int = setting(1024, "fit minibatch size", flag="--imitation-batch-size")
    learning_rate: float = setting(1e-3, "Adam learning rate, cosine-annealed to 0 over each fit",
                                   flag="--imitation-lr")
    holdout: int = setting(20_000, "agent-steps held out to report the validation loss", flag="--imitation-holdout")
    close_weight: float = setting(1.0, "fit loss weight of the samples whose nearest other UAV is closer than "
                                  "--close-distance (1: plain MSE)")
    close_distance: float = setting(15.0, "[m] nearest-UAV distance below which --close-weight applies")
    layouts: int | None = setting(1000, "a family scenario (random, broad, ...): draw the layouts from seeds "
                                  "0..K-1 (the env's default pool has 16)", flag="--imitation-layouts", metavar="K")

    def __post_init__(self) -> None:
        object.__setattr__(self, "team_sizes", tuple(int(n) for n in self.team_sizes))
        bad = [k for k in ("samples", "epochs", "batch_size") if getattr(self, k) < 1]
        bad += [k for k in ("dagger_rounds", "dagger_samples", "holdout") if getattr(self, k) < 0]
        if self.layouts is not None and self.layouts < 1:
            bad.append("layouts")
        bad += [k for k in ("noise", "learning_rate", "close_distance")
                if not (np.isfinite(getattr(self, k)) and getattr(self, k) >= 0)]
        if not (np.isfinite(self.close_weight) and self.close_weight > 0):
            bad.append("close_weight")
        margins = [k for k in ("teacher_separation_margin", "teacher_obstacle_margin") if getattr(self, k) is not None]
        bad += [k for k in margins if not (np.isfinite(getattr(self, k)) and getattr(self, k) >= 0)]
        if margins and self.teacher != "mpc":
            raise ValueError(f"{', '.join(margins)} apply to the mpc teacher only, not {self.teacher!r}")
        if not 0.0 <= self.learner_share <= 1.0:
            bad.append("learner_share")
        if not self.team_sizes or min(self.team_sizes) < 2:
            bad.append("team_sizes")
        if bad:
            raise ValueError(f"invalid ImitationSettings value(s) for: {', '.join(bad)}")


Learner = Callable[[F32], F32]  # (N, D) observations -> (N, 2) scaled actions


def make_env(s: ImitationSettings, num_uavs: int, env_kwargs: Mapping[str, Any] | None = None) -> FormationEnv:
    """An env of the imitation's scenario; ``env_kwargs`` (the training's: weights, ...) apply too."""
    kw = {k: v for k, v in (env_kwargs or {}).items() if k != "num_uavs"}
    if isinstance(s.scenario, str) and s.scenario in family_names() and s.layouts is not None:
        kw.setdefault("random_pool", range(s.layouts))  # the training's own pool wins
    return FormationEnv(s.scenario, num_uavs=num_uavs, **kw)


def make_teacher(s: ImitationSettings, env: FormationEnv) -> Any:
    """The teacher policy of ``s`` for ``env``: its spec, an ``mpc`` one with the margins of ``s``."""
    from .policies import make_policy, mpc_policy

    margins = {k: v for k, v in (("separation_margin", s.teacher_separation_margin),
                                 ("obstacle_margin", s.teacher_obstacle_margin)) if v is not None}
    if not margins:
        return make_policy(s.teacher, env)
    from .uav_mpc import UAVMPCSettings

    return mpc_policy(env, settings=UAVMPCSettings(**margins))


def collect(s: ImitationSettings, samples: int, seed: int, learner: Learner | None = None,
            envs: dict[int, FormationEnv] | None = None,
            env_kwargs: Mapping[str, Any] | None = None) -> tuple[F32, F32, F32, dict[str, float]]:
    """``(obs, teacher actions in [-1, 1], nearest-UAV distances [m], stats)`` of at least ``samples``
    agent-steps (the distance is the env's ``nearest_distance`` info of the observed state).

    Episode ``e`` draws its team size and its reset seed from ``seed``; with a
    ``learner``, a share ``s.learner_share`` of the agents (drawn each step)
    executes the learner's action, the others the teacher's (with DART noise).
    ``envs`` caches one env per team size between calls.
    """
    rng = np.random.default_rng(seed)
    envs = {} if envs is None else envs
    obs, act, near = [], [], []
    n = episodes = 0
    while n < samples:
        N = int(rng.choice(s.team_sizes))
        if N not in envs:
            envs[N] = make_env(s, N, env_kwargs)
        env = envs[N]
        box = env.action_space(env.possible_agents[0])
        scale, obs_dim = ActionScaling(box.low, box.high), env.observation_space(env.possible_agents[0]).shape[0]
        ep_seed = int(rng.integers(2**31))
        o, info = env.reset(seed=ep_seed)
        teacher = make_teacher(s, env)
        teacher.reset(ep_seed)
        while env.agents:
            agents, x = stack_observations(o, obs_dim)
            u_env = teacher.act(o)
            u = scale.to_normalized(np.stack([u_env[a] for a in agents]))  # elementwise: as per agent
            obs.append(x)
            act.append(u)
            near.append(np.array([info[a]["nearest_distance"] for a in agents], np.float32))
            run = np.clip(u + s.noise * rng.standard_normal(u.shape), -1.0, 1.0)
            if learner is not None:
                mine = rng.random(len(agents)) < s.learner_share
                run = np.where(mine[:, None], learner(x), run)
            o, _, _, _, info = env.step(dict(zip(agents, scale.to_env(run), strict=True)))
            n += len(agents)
        episodes += 1
    return (np.concatenate(obs), np.concatenate(act), np.concatenate(near),
            {"episodes": episodes, "agent_steps": n})


def sample_weights(s: ImitationSettings, near: F32) -> F32 | None:
    """The fit's per-sample loss weights (None: all 1): ``close_weight`` below ``close_distance``."""
    if s.close_weight == 1.0:
        return None
    return np.where(near < s.close_distance, s.close_weight, 1.0).astype(np.float32)


def actor_parameters(policy: Any) -> list[Any]:
    """The parameters that map an observation to the mean action (not the critic's head, not
    log_std).  A features extractor shared with the critic is included: fitting it moves the
    critic's input too (SB3 sets ``pi_features_extractor`` to the shared one)."""
    return [*policy.pi_features_extractor.parameters(), *policy.mlp_extractor.policy_net.parameters(),
            *policy.action_net.parameters()]


def mean_action(policy: Any, obs: Any) -> Any:
    """The Gaussian policy's mean for a float tensor of observations (before clipping)."""
    return policy.action_net(policy.mlp_extractor.forward_actor(policy.pi_features_extractor(obs)))


def fit(policy: Any, obs: F32, act: F32, s: ImitationSettings, seed: int,
        log: Callable[[str], None] = print, weights: F32 | None = None) -> list[dict[str, float]]:
    """Fit the actor's mean to ``act`` by MSE (Adam, cosine schedule); one row per epoch.

    ``weights`` (per sample) make it a weighted MSE, normalized by the batch's weight sum; the
    reported MSEs stay unweighted.

    The holdout (``s.holdout`` single agent-steps, drawn anew at each fit from all the data)
    measures the fit, not generalization: its neighbouring steps and, after round 0,
    states an earlier fit saw are in the training set.
    """
    import torch

    rng = np.random.default_rng(seed)
    hold = rng.choice(len(obs), min(s.holdout, len(obs) // 10), replace=False)
    train_idx = np.setdiff1d(np.arange(len(obs)), hold)
    O, A = torch.as_tensor(obs), torch.as_tensor(act)
    W = None if weights is None else torch.as_tensor(weights)
    params = actor_parameters(policy)
    opt = torch.optim.Adam(params, lr=s.learning_rate)
    per_epoch = max(len(train_idx) // s.batch_size, 1)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, s.epochs * per_epoch)
    policy.set_training_mode(True)
    rows = []
    for epoch in range(s.epochs):
        perm = rng.permutation(train_idx)
        total = 0.0
        for i in range(per_epoch):
            b = perm[i * s.batch_size:(i + 1) * s.batch_size]
            err = ((mean_action(policy, O[b]) - A[b]) ** 2).mean(1)
            loss = err.mean() if W is None else (W[b] * err).sum() / W[b].sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(err.detach().mean())
        with torch.no_grad():
            val = float(((mean_action(policy, O[hold]).clamp(-1, 1) - A[hold]) ** 2).mean()) if len(hold) else None
        rows.append({"epoch": epoch, "train_mse": total / per_epoch, "holdout_mse": val})
        log(f"  epoch {epoch}: train mse {total / per_epoch:.4f}, holdout mse {val}")
    policy.set_training_mode(False)
    return rows


def learner_of(policy: Any) -> Learner:
    """The deterministic (clipped mean) action of an SB3 policy as a numpy function."""
    import torch

    def act(x: F32) -> F32:
        with torch.no_grad():
            return mean_action(policy, torch.as_tensor(x)).clamp(-1, 1).numpy()

    return act


def imitate(policy: Any, s: ImitationSettings, seed: int = 0, log: Callable[[str], None] = print,
            env_kwargs: Mapping[str, Any] | None = None,
            evaluate: Callable[[], dict[str, Any]] | None = None) -> dict[str, Any]:
    """Round 0 (teacher + DART noise) and ``s.dagger_rounds`` DAgger rounds into ``policy``'s actor.

    Returns per round the collection stats, wall times, fit history and, when
    ``evaluate`` is given, what it returns after the round's fit.
    """
    envs: dict[int, FormationEnv] = {}
    data: list[tuple[F32, F32, F32]] = []
    rounds: list[dict[str, Any]] = []
    for r in range(s.dagger_rounds + 1):
        t0 = time.perf_counter()
        learner = None if r == 0 else learner_of(policy)
        o, a, near, stats = collect(s, s.samples if r == 0 else s.dagger_samples, seed + 1000 * r, learner, envs,
                                    env_kwargs)
        data.append((o, a, near))
        t1 = time.perf_counter()
        log(f"imitation round {r}: {stats['agent_steps']} agent-steps in {stats['episodes']} episodes "
            f"({t1 - t0:.0f} s); fitting on {sum(len(d[0]) for d in data)}")
        o, a, near = (np.concatenate([d[k] for d in data]) for k in range(3))
        hist = fit(policy, o, a, s, seed + 1000 * r + 1, log, sample_weights(s, near))
        rounds.append({**stats, "collect_s": t1 - t0, "fit_s": time.perf_counter() - t1, "fit": hist})
        if evaluate is not None:
            rounds[-1]["eval"] = evaluate()
            log(f"  evaluation after round {r}: {rounds[-1]['eval']}")
    return {"rounds": rounds, "wall_s": sum(x["collect_s"] + x["fit_s"] for x in rounds)}

