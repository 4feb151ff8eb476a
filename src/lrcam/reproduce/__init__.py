"""``lrcam reproduce``: the paper's experiments (Sec. V), regenerated from the shipped policies,
with the paper's numbers beside ours, into a folder (report.md, results.json, figures).

``run(out, Plan(...))`` is the whole of it; ``PARTS`` names the experiments a plan may pick and
``QUICK`` the settings of ``--quick``. Inside: ``lab`` (plan, policies, evaluations),
``experiments`` (one record per part), ``claims``, ``sections``, ``figures`` and ``report``
(presenting the records), ``paper`` (the published numbers), ``runner`` (the order). The
report itself says how each number was made; docs/lrcam.md how the policies were trained.
"""

from lrcam.reproduce.lab import PARTS, QUICK, Plan
from lrcam.reproduce.runner import run

__all__ = ["PARTS", "QUICK", "Plan", "run"]
