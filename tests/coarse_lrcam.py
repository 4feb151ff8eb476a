"""``python tests/coarse_lrcam.py ARGV``: ``lrcam ARGV`` in a fresh process in which the HJ table
of a robot that has no shipped table is solved on a 21^3 grid (seconds) instead of the 101^3 one
that training and evaluation load (minutes). ``python tests/coarse_lrcam.py -c CODE ARGS`` runs
CODE there instead. The tables are cached where ``LRCAM_CACHE_DIR`` says (a folder of the test
run's own).

tests/test_training_profile.py trains, evaluates and adapts on a robot of its own this way, in
one process of their own: those are long XLA compilations, and in a full run a worker that had
run the ROS tests before has crashed inside one (twice in four runs; never alone)."""

import sys

from lrcam import reachability as R
from lrcam.config import RobotProfile

COARSE_GRID = 21
_real = R.load_table


def _coarse(profile=None, danger_radius=None, grid=101, **kw):
    if (isinstance(profile, RobotProfile) and danger_radius is not None and grid == 101
            and not kw.get("config")
            and not R.is_shipped(profile, danger_radius, R.SolveConfig())):
        return _real(profile, danger_radius, grid=COARSE_GRID, progress=False)
    return _real(profile, danger_radius, grid, **kw)


R.load_table = _coarse

if __name__ == "__main__":
    if sys.argv[1:2] == ["-c"]:
        code, sys.argv = sys.argv[2], ["-c", *sys.argv[3:]]  # as `python -c CODE ARGS` has it
        exec(compile(code, "<coarse_lrcam -c>", "exec"))
    else:
        from lrcam.cli import main

        sys.exit(main(sys.argv[1:]))
