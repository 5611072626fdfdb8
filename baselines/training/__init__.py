"""Train PPO with one policy shared by all UAVs (parameter sharing), on the batched vector env by default.

``train(TrainSettings(...), out)`` builds one of two env stacks:

- ``backend="vector"`` (default)::

      formation_env.vector.FormationVectorEnv(n_envs)      (B sub-envs x N UAVs, one batched step)
        -> baselines.sb3_vec.SB3VecEnv                     (B*N SB3 envs, actions in [-1, 1])
        -> VecMonitor (DIR/monitor.csv: raw return and summed cost per agent-episode)
        -> VecNormalize(norm_obs=False, norm_reward=True)  (optional)

- ``backend="supersuit"``, PettingZoo's SB3 tutorial recipe::

      FormationEnv -> ScaledActionEnv (copy k seeded seed + k) -> supersuit.vector.MarkovVectorEnv
        -> SuperSuit's concatenation of the n_envs copies (num_cpus workers) -> VecMonitor -> VecNormalize

and trains SB3's PPO on it with checkpoints, an evaluation callback on the
J_d yardstick (:func:`formation_env.evaluation.run_episode` on a fixed seed)
and csv/stdout (+ TensorBoard when installed) logs.  Timesteps are
*agent*-steps: one env step of ``N`` UAVs in ``n_envs`` copies counts ``N * n_envs``.

Speed: the PPO update is the bottleneck (SB3 on a zero-cost dummy env of the
same shape runs at roughly the same rate, see ``scripts/benchmark.py --only
train``), so the defaults use large rollouts and 4096-sample minibatches.
Torch runs on ``torch_threads`` (default 1) intra-op threads: on a busy
2-core machine, 2 OpenMP threads made one update ~60x slower.  Also export
``OMP_NUM_THREADS=1`` before starting Python, so the OpenMP pool itself starts small.

Seeding: sub-env (or SuperSuit copy) ``k`` is reset with ``seed + k`` and SB3's
``set_random_seed(seed)`` runs before the model is built: the same seed gives
the same rollouts and the same parameters.

``imitation`` (:class:`baselines.imitation.ImitationSettings`) first fits the
actor to a teacher, by default the ``mpc`` baseline (behaviour cloning with
DART noise, then DAgger rounds; docs/model.md §Learned policy); with
``timesteps=0`` that is all the training.  The shipped model is made this way.

``cost_penalty`` subtracts ``cost_penalty * info["cost"]`` (the Safety-Gymnasium
cost: near miss closer than d1, UAV inside an obstacle) from the training reward
only; evaluations and ``monitor.csv``'s ``raw_return`` use the env's reward.

Files in ``DIR``: ``model.zip``, ``formation_sb3.json`` (the action scaling, the
observation layout and the training settings, read by :class:`baselines.sb3_policy.SB3Policy`),
``best_model.zip`` (best evaluation return), ``checkpoints/``, ``progress.csv``
(and, with imitation, ``imitation.json`` and ``imitation_curve.png``)
(SB3 logger), ``monitor.csv``, ``evaluations.json``, ``vecnormalize.pkl``
(reward-normalisation statistics, to resume training), ``training_curve.png``
and ``training_summary.json`` (``agent_steps_per_s``, ``wall_s``, ``env_share``, ...).

Modules: :mod:`.settings` (the settings, which also generate the CLI's flags),
:mod:`.supersuit_env` (the SuperSuit stack), :mod:`.callbacks`, :mod:`.run`
(:func:`train` and the env stack), :mod:`.monitor` (reading ``monitor.csv``) and
:mod:`.plots` (the figures); everything is re-exported here.
"""

from .callbacks import (
    EVAL_KEYS,
    ActorWarmupCallback,
    EnvTimeCallback,
    EpisodeCostCallback,
    FormationEvalCallback,
    TimeBudgetCallback,
)
from .monitor import read_monitor
from .plots import plot_imitation_curve, plot_training_curve
from .run import (
    IMITATION_FILE,
    SUMMARY_FILE,
    TrainResult,
    available_log_formats,
    build_env,
    make_model,
    make_vector_vec_env,
    policy_kwargs,
    progress_bar_available,
    train,
)
from .settings import ACTIVATIONS, BACKENDS, ENCODERS, PPOSettings, TrainSettings
from .supersuit_env import ScaledActionEnv, make_supersuit_vec_env

__all__ = [
    "ACTIVATIONS", "BACKENDS", "ENCODERS", "EVAL_KEYS", "IMITATION_FILE", "SUMMARY_FILE", "ActorWarmupCallback",
    "EnvTimeCallback", "EpisodeCostCallback", "FormationEvalCallback", "PPOSettings", "ScaledActionEnv",
    "TimeBudgetCallback", "TrainResult", "TrainSettings", "available_log_formats", "build_env", "make_model",
    "make_supersuit_vec_env", "make_vector_vec_env", "plot_imitation_curve", "plot_training_curve", "policy_kwargs",
    "progress_bar_available", "read_monitor", "train",
]
