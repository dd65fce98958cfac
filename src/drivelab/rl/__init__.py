"""Deep reinforcement learning on drivelab's environments (the source paper's §5–6).

- :mod:`~drivelab.rl.agents`: the agents by name (``qlearning``, ``dqn-waypoints``, ``dqn-flatten``,
  ``dqn-cnn``, ``dqn-pre-cnn``, ``dqn-avoid``, ``ppo-teacher``, ``sac``) and one hyper-parameter dataclass per algorithm;
- :mod:`~drivelab.rl.qlearning`: tabular Q-learning on a discretised (d, φ, v) state;
- :mod:`~drivelab.rl.networks`: Stable-Baselines3 feature extractors (the paper's CNN, a cloned PilotNet's trunk, vectors);
- :mod:`~drivelab.rl.dqn`: DQN/Double DQN, SAC and PPO built on Stable-Baselines3, with a sized, checked replay buffer;
- :mod:`~drivelab.rl.envs`: environment factories (vectorised; the ``pretrained`` observation);
- :mod:`~drivelab.rl.foreign`: gymnasium envs other than LaneFollow-v0 (CarRacing) and ``drivelab rl score``;
- :mod:`~drivelab.rl.runfolder`: the run folder: layout, run.json, policies saved and loaded (safetensors + JSON);
- :mod:`~drivelab.rl.options`: :class:`~drivelab.rl.options.TrainOptions`, one training call, and its checks;
- :mod:`~drivelab.rl.train`: :func:`~drivelab.rl.train.train`, which runs one of the two loops,
  :mod:`~drivelab.rl.train_qlearning` and :mod:`~drivelab.rl.train_sb3`, on what they share
  (:mod:`~drivelab.rl.session`: resume, episode rows, clock, checkpoints; :mod:`~drivelab.rl.learning_curve`);
- :mod:`~drivelab.rl.validate`: validation during training and the best checkpoint;
- :mod:`~drivelab.rl.sweep`: ``drivelab rl sweep``, agents × seeds × hyper-parameters as Ray Tune trials of ``train()``;
- :mod:`~drivelab.rl.pilot`: a trained run as a :class:`drivelab.types.Pilot` for the evaluator.

The modules form layers (``pyproject.toml``'s second import-linter contract): the sweep above the trainer, the trainer above
validation, validation above the pilot, the run folder's format at the bottom.

Nothing here is imported by ``import drivelab``; torch and SB3 load on first use.
"""
