"""Many independent runs at once on Ray (``pip install lrcam[cluster]``): scoreboard cells and
reproduction parts as Ray tasks, training sweeps as Ray Tune trials.

:mod:`~lrcam.cluster.jobs` (the hook the scoreboard and ``lrcam reproduce`` dispatch their cells
through; the single-process default; no Ray), :mod:`~lrcam.cluster.session` (a local Ray on
127.0.0.1 or the user's cluster), :mod:`~lrcam.cluster.tasks` (cells as Ray tasks),
:mod:`~lrcam.cluster.sweep` (the runs of a sweep, their state and summary; no Ray) and
:mod:`~lrcam.cluster.tune` (the sweep on Ray Tune). Nothing is imported here, so the packages
that use the hook do not load Ray. docs/cluster.md is the reference.
"""
