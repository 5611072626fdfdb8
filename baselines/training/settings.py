"""The training settings: :class:`PPOSettings` (SB3 PPO) and :class:`TrainSettings` (everything else).

Each field declared with a help text is also a flag of ``scripts/train_sb3.py``
(:mod:`baselines.cli`; ``setting()`` returns a ``dataclasses.field``, which ruff's
RUF009 cannot see where the annotation is not an immutable type).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..cli import setting
from ..imitation import ImitationSettings

BACKENDS = ("vector", "supersuit")
ENCODERS = ("mlp", "slots")
ACTIVATIONS = ("tanh", "relu")


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


@dataclass(frozen=True)
class PPOSettings:
    """SB3 PPO hyper-parameters.  ``n_steps`` is per SB3 env (agent): a rollout holds
    ``n_steps * n_envs * N`` samples, cut into minibatches of ``batch_size``."""

    n_steps: int = setting(64, "rollout steps per agent")
    batch_size: int = setting(4096, "minibatch size (samples)")
    n_epochs: int = setting(5, "epochs over each rollout")
    learning_rate: float = setting(3e-4, "Adam learning rate", flag="--lr")
    gamma: float = setting(0.99, "discount factor")
    gae_lambda: float = setting(0.95, "GAE lambda")
    clip_range: float = setting(0.2, "PPO clip range")
    ent_coef: float = setting(0.0, "entropy coefficient")
    vf_coef: float = setting(0.5, "value-loss coefficient")
    max_grad_norm: float = setting(0.5, "gradient-norm clip")
    net_arch: tuple[int, ...] = setting((64, 64), "hidden layer sizes, comma-separated")
    log_std_init: float = setting(-0.5, "initial log std of the Gaussian policy")
    normalize_reward: bool = setting(True, "do not normalise rewards with VecNormalize", flag="--no-reward-norm")
    encoder: str = setting("mlp", "mlp (SB3's flat MLP) or slots (baselines.encoders.SlotEncoder, "
                           "permutation-invariant neighbour encoder)", choices=ENCODERS)
    activation: str = setting("tanh", "hidden-layer activation (tanh: SB3's default)", choices=ACTIVATIONS)
    target_kl: float | None = setting(None, "SB3 target_kl (early stop of an update's epochs)")

    def __post_init__(self) -> None:
        object.__setattr__(self, "net_arch", tuple(int(h) for h in self.net_arch))
        for name in ("n_steps", "batch_size", "n_epochs"):
            _require(getattr(self, name) >= 1, f"ppo.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("learning_rate", "clip_range", "max_grad_norm"):
            _require(getattr(self, name) > 0, f"ppo.{name} must be > 0, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            _require(0 < getattr(self, name) <= 1, f"ppo.{name} must be in (0, 1], got {getattr(self, name)}")
        _require(self.ent_coef >= 0 and self.vf_coef >= 0, "ppo.ent_coef and ppo.vf_coef must be >= 0")
        _require(bool(self.net_arch) and min(self.net_arch) >= 1,
                 f"ppo.net_arch must be positive layer sizes, got {self.net_arch}")
        _require(self.encoder in ENCODERS, f"ppo.encoder must be one of {ENCODERS}, got {self.encoder!r}")
        _require(self.activation in ACTIVATIONS,
                 f"ppo.activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        _require(self.target_kl is None or self.target_kl > 0, f"ppo.target_kl must be > 0, got {self.target_kl}")


@dataclass(frozen=True)
class TrainSettings:
    """Everything :func:`baselines.training.train` needs besides the output folder.

    ``timesteps``, ``checkpoint_every`` and ``eval_every`` count agent-steps
    (``0`` disables checkpoints / periodic evaluation; a final evaluation always
    runs).  ``n_envs`` is the number of sub-envs (vector) or env copies
    (SuperSuit); ``num_cpus >= 2`` runs SuperSuit copies in worker processes.
    ``eval_scenario`` defaults to ``scenario``; evaluation episodes use the
    scenario's full length unless ``eval_max_cycles`` is given.
    ``time_budget_s`` stops training at the next vec step once that much wall
    time has passed (the model is still saved).
    ``imitation`` (:class:`baselines.imitation.ImitationSettings`) fits the actor
    to a teacher (behaviour cloning + DAgger) before PPO starts; then
    ``timesteps`` may be 0 (imitation only).  The first ``actor_warmup``
    agent-steps of PPO update the critic only, so that the imitated actor is
    not moved by advantages from an untrained value function.  ``init_model``
    loads a saved model's policy weights (actor, critic and ``log_std``) before
    training: PPO fine-tuning of an earlier imitation run.  With ``imitation``,
    the model after each round is also saved as
    ``checkpoints/imitation_round<r>.zip``.
    """

    scenario: Any = setting("random", "scenario name (random, paper_passage, ...) or JSON path")  # noqa: RUF009 (a field)
    timesteps: int = setting(2_000_000, "total agent-steps")
    seed: int = setting(0, "seed of the sub-envs (sub-env k: seed + k) and of SB3")
    backend: str = setting("vector", "vector: the batched vector env; supersuit: PettingZoo + SuperSuit",
                           choices=BACKENDS)
    n_envs: int = setting(64, "sub-envs (each gives N SB3 envs, one per UAV)")
    num_cpus: int = setting(0, "supersuit backend: worker processes (0/1: in-process)")
    max_cycles: int | None = setting(None, "training episode length (default: the scenario's)")
    env_kwargs: Mapping[str, Any] = setting(default_factory=dict)
    cost_penalty: float = setting(0.0, "training reward -= this * info['cost'] (safety shaping)")
    ppo: PPOSettings = setting(default_factory=PPOSettings)  # noqa: RUF009 (a field)
    checkpoint_every: int = setting(1_000_000, "agent-steps between checkpoints (0: off)")
    eval_every: int = setting(500_000, "agent-steps between evaluations (0: end only)")
    eval_scenario: Any = setting(None, "evaluation scenario (default: the training scenario)")  # noqa: RUF009 (a field)
    eval_seed: int = setting(0, "reset seed of the evaluation episode")
    eval_max_cycles: int | None = setting(None, "evaluation episode length (default: the scenario's)")
    torch_threads: int = setting(1, "torch intra-op threads")
    time_budget_s: float | None = setting(None, "stop early after this many minutes of training (the model is "
                                          "still saved)", flag="--time-budget", metavar="MINUTES", scale=60.0)
    progress_bar: bool = setting(True, "no progress bar", flag="--no-progress")
    log_formats: tuple[str, ...] | None = None
    verbose: int = 1
    imitation: ImitationSettings | None = None
    actor_warmup: int = setting(0, "PPO agent-steps that train the critic only")
    init_model: str | None = setting(None, "start from this SB3 model zip's policy weights (e.g. an imitation "
                                     "run's model.zip; same --net-arch/--activation/--encoder)")

    def __post_init__(self) -> None:
        _require(self.backend in BACKENDS, f"backend must be one of {BACKENDS}, got {self.backend!r}")
        _require(self.timesteps >= (0 if self.imitation is not None else 1),
                 f"timesteps must be >= 1 (>= 0 with imitation), got {self.timesteps}")
        _require(self.actor_warmup >= 0, f"actor_warmup must be >= 0, got {self.actor_warmup}")
        _require(self.imitation is None or isinstance(self.imitation, ImitationSettings),
                 f"imitation must be an ImitationSettings or None, got {type(self.imitation).__name__}")
        _require(self.n_envs >= 1, f"n_envs must be >= 1, got {self.n_envs}")
        _require(self.num_cpus >= 0, f"num_cpus must be >= 0, got {self.num_cpus}")
        _require(self.backend == "supersuit" or self.num_cpus <= 1,
                 "num_cpus applies to the supersuit backend only (the vector env steps every sub-env in one call)")
        _require(self.max_cycles is None or self.max_cycles >= 1, f"max_cycles must be >= 1, got {self.max_cycles}")
        _require(np.isfinite(self.cost_penalty) and self.cost_penalty >= 0,
                 f"cost_penalty must be a finite number >= 0, got {self.cost_penalty}")
        _require(self.checkpoint_every >= 0 and self.eval_every >= 0, "checkpoint_every and eval_every must be >= 0")
        _require(self.torch_threads >= 1, f"torch_threads must be >= 1, got {self.torch_threads}")
        _require(self.time_budget_s is None or self.time_budget_s > 0,
                 f"time_budget_s must be > 0, got {self.time_budget_s}")
        _require(isinstance(self.ppo, PPOSettings), f"ppo must be a PPOSettings, got {type(self.ppo).__name__}")
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))

    def replace(self, **changes: Any) -> TrainSettings:
        """A copy with ``changes``; ``ppo`` may be given as a dict of PPOSettings fields to change."""
        ppo = changes.pop("ppo", None)
        if isinstance(ppo, Mapping):
            changes["ppo"] = dataclasses.replace(self.ppo, **ppo)
        elif ppo is not None:
            changes["ppo"] = ppo
        imitation = changes.get("imitation")
        if isinstance(imitation, Mapping):
            changes["imitation"] = dataclasses.replace(self.imitation or ImitationSettings(), **imitation)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["ppo"]["net_arch"] = list(self.ppo.net_arch)
        if self.imitation is not None:
            d["imitation"]["team_sizes"] = list(self.imitation.team_sizes)
            sc = self.imitation.scenario
            d["imitation"]["scenario"] = sc if isinstance(sc, str) else getattr(sc, "name", str(sc))
        for k in ("scenario", "eval_scenario"):
            if not (d[k] is None or isinstance(d[k], str)):
                d[k] = getattr(d[k], "name", str(d[k]))
        return d
