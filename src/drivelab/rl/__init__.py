"""Deep reinforcement learning on drivelab's environments (the source paper's §5–6).

- :mod:`~drivelab.rl.agents`: the agents by name (``qlearning``, ``dqn-waypoints``, ``dqn-flatten``,
  ``dqn-cnn``, ``dqn-pre-cnn``, ``sac``) and one hyper-parameter dataclass per algorithm;
- :mod:`~drivelab.rl.qlearning`: tabular Q-learning on a discretised (d, φ, v) state;
- :mod:`~drivelab.rl.networks`: Stable-Baselines3 feature extractors (the paper's CNN, a cloned PilotNet's trunk, vectors);
- :mod:`~drivelab.rl.dqn`: DQN/Double DQN and SAC built on Stable-Baselines3, with a sized, checked replay buffer;
- :mod:`~drivelab.rl.envs`: environment factories (vectorised; the ``pretrained`` observation);
- :mod:`~drivelab.rl.train`: the training loop with checkpoints (safetensors + JSON), resume and a learning curve;
- :mod:`~drivelab.rl.pilot`: a trained run as a :class:`drivelab.types.Pilot` for the evaluator.

Nothing here is imported by ``import drivelab``; torch and SB3 load on first use.
"""
