"""The paper's published numbers (Sec. V), as data: the report sets ours beside them.

Tables I to IV give values, keyed here by table, row and (Tables II-IV) team size N. Fig. 2 and 3
are plots without values; their text's claims are the thresholds under ``fig2`` (LR-CAM stays
above 0.90 at every N and beats the classical baseline hj-mip by at least 30 points).
"""

from __future__ import annotations

from typing import Any

PAPER: dict[str, dict[str, Any]] = {
    # Table I: success on the unseen 8-robot task (one value per row, radius not stated).
    "table1": {"all neighbours": 0.85, "6 most critical": 0.91},
    # Table II: success, HJ reward against the distance reward, N = 4, 5, 6.
    "table2": {"hj": {4: 0.99, 5: 0.93, 6: 0.91}, "distance": {4: 0.89, 5: 0.86, 6: 0.75}},
    # Table III: restrictiveness, the same two policies.
    "table3": {"hj": {4: 0.46, 5: 0.45, 6: 0.48}, "distance": {4: 0.54, 5: 0.54, 6: 0.48}},
    # Table IV: success, a history of observations against a single step.
    "table4": {"history": {4: 0.99, 5: 0.93, 6: 0.91}, "single": {4: 0.82, 5: 0.58, 6: 0.56}},
    # Fig. 2's text: the lowest success of LR-CAM, its least margin over hj-mip.
    "fig2": {"min_success": 0.90, "min_margin_over_hj_mip": 0.30},
}
