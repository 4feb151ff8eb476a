"""The safety layer's rules around a learned network, below both ``policies`` and ``training``.

- :mod:`~lrcam.shield.config`: :class:`~lrcam.shield.config.ShieldConfig`, the shield's rule
  and whether stationary robots are its obstacles (no JAX import: the CLI reads it for its help).
- :mod:`~lrcam.shield.guard`: :func:`~lrcam.shield.guard.apply`, the one entry: the shield a
  config names, on one step; the commands of each rule.
- :mod:`~lrcam.shield.frame`: the HJ frame of a batch (x_ij and V_ij of every pair), the most
  critical neighbour; what the HJ baselines read too.
- :mod:`~lrcam.shield.air3d`: the shield against neighbours taken as air3d players.
- :mod:`~lrcam.shield.static`: the shield with stationary neighbours as obstacles (discs and
  the walls between them).
- :mod:`~lrcam.shield.gate`: who opens LR-CAM's gate, and the circling hand-back.
"""
