"""The learned LR-CAM agent, below both its users: ``policies.lrcam`` (deployment) and
``training`` (rollouts and updates) import it; it imports neither.

- :mod:`~lrcam.learned.observation`: a robot's frame (neighbours sorted by V, most critical last);
- :mod:`~lrcam.learned.model`: the LSTM-VAE encoder/decoder, actor and critic (Flax);
- :mod:`~lrcam.learned.agent`: the acting core (memory of latents and actions, one decision);
- :mod:`~lrcam.learned.checkpoint`: policy checkpoints (msgpack, validated on read).

Reasons and measurements: docs/results/lrcam-history.md.
"""
