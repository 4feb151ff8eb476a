"""The scoreboard: every safety layer on one fixed matrix of scenes (``lrcam scoreboard``).

:mod:`~lrcam.scoreboard.matrix` (the rows), :mod:`~lrcam.scoreboard.run` (one saved cell per
row and policy), :mod:`~lrcam.scoreboard.report` (tables and heat map) and
:mod:`~lrcam.scoreboard.board` (the command). docs/scoreboard.md is the reference.
"""

from lrcam.scoreboard.board import run_scoreboard
from lrcam.scoreboard.matrix import DEFAULT_POLICIES, Row, rows
from lrcam.scoreboard.run import Settings

__all__ = ["DEFAULT_POLICIES", "Row", "Settings", "rows", "run_scoreboard"]
