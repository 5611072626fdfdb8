"""Policies for formation_env, in one place: the registry ``baselines.policies.make_policy``
(``mpc``, ``mpc_eq19``, ``random``, ``pursuit``, ``sb3:PATH``, ``rllib:CHECKPOINT_DIR``),
the UAV MPC (``uav_mpc``), trained-model loaders (``sb3_policy``, ``rllib_policy``) and SB3
training (``training``).  This package builds on ``formation_env``; never the reverse."""
