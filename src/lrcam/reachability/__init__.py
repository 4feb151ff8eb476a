"""HJ reachability for the relative Dubins game: the pairwise safety value V(x_ij) (the paper's
R_ij), its fast lookup, the optimal avoidance controls and the HJ filter's margin eps.

Typical use::

    from lrcam.config import PROFILES
    from lrcam import reachability as hj

    table = hj.load_table(PROFILES["burger"])          # shipped 101^3 table, no solve
    v, g = hj.value_and_grad(table, x_ij)               # x_ij [..., 3] -> [...], [..., 3]
    w = hj.avoid_turn(table, x_ij, PROFILES["burger"])  # the one-step-optimal avoidance turn
    wall = hj.load_or_solve_obstacle("burger")          # shipped half-plane table, radius d/2
    v_o = hj.obstacle_value(wall, s, phi)               # robot vs a static obstacle feature

See docs/hj.md for the conventions, the grid, the eps choice and the discrete-time rule.
"""

from lrcam.reachability.filter import (
    DROP_LEVELS,
    OPPONENT_LEVELS,
    TURN_LEVELS,
    avoid_turn,
    command_worst_values,
    eps_from_drop,
    filter_eps,
    max_one_step_drop,
    one_step_worst_values,
    optimal_turn,
    pursuer_command_worst_values,
    relative_step,
    worst_case_turn,
)
from lrcam.reachability.lookup import (
    MAX_RELATIVE_M,
    check_states,
    interpolate,
    lookup,
    outside_grid,
    pairwise_values,
    signed_distance,
    value_and_grad,
    values,
)
from lrcam.reachability.obstacle import (
    ObstacleMeta,
    ObstacleSolveConfig,
    ObstacleTable,
    WallDynamics,
    converge_tube,
    load_or_solve_obstacle,
    obstacle_cache_path,
    obstacle_grid,
    obstacle_value,
    read_obstacle_table,
    save_obstacle_table,
    solve_obstacle_value,
)
from lrcam.reachability.pair import Pair, unbounded_reason
from lrcam.reachability.solve import (
    ConvergenceError,
    DomainError,
    SolveConfig,
    SolveResult,
    make_dynamics,
    make_grid,
    solve_value,
)
from lrcam.reachability.store import (
    CacheWarning,
    cache_dir,
    cache_path,
    cache_table,
    cached_file,
    compute_table,
    is_shipped,
    load_pair_table,
    load_table,
    read_user_table,
    shipped_entry,
    shipped_path,
    table_from_result,
)
from lrcam.reachability.table import (
    FORMAT_VERSION,
    TableError,
    TableMeta,
    ValueTable,
    read_table,
    save_table,
)

__all__ = [
    "DROP_LEVELS",
    "FORMAT_VERSION",
    "MAX_RELATIVE_M",
    "OPPONENT_LEVELS",
    "TURN_LEVELS",
    "CacheWarning",
    "ConvergenceError",
    "DomainError",
    "ObstacleMeta",
    "ObstacleSolveConfig",
    "ObstacleTable",
    "Pair",
    "SolveConfig",
    "SolveResult",
    "TableError",
    "TableMeta",
    "ValueTable",
    "WallDynamics",
    "avoid_turn",
    "command_worst_values",
    "pursuer_command_worst_values",
    "cache_dir",
    "cache_path",
    "cache_table",
    "cached_file",
    "check_states",
    "compute_table",
    "converge_tube",
    "eps_from_drop",
    "filter_eps",
    "interpolate",
    "is_shipped",
    "load_or_solve_obstacle",
    "load_pair_table",
    "load_table",
    "lookup",
    "make_dynamics",
    "make_grid",
    "max_one_step_drop",
    "obstacle_cache_path",
    "obstacle_grid",
    "obstacle_value",
    "one_step_worst_values",
    "outside_grid",
    "pairwise_values",
    "optimal_turn",
    "read_obstacle_table",
    "read_table",
    "read_user_table",
    "relative_step",
    "save_obstacle_table",
    "save_table",
    "shipped_entry",
    "shipped_path",
    "signed_distance",
    "solve_obstacle_value",
    "solve_value",
    "table_from_result",
    "unbounded_reason",
    "value_and_grad",
    "values",
    "worst_case_turn",
]
