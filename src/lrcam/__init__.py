"""lrcam: least-restrictive multi-robot collision avoidance (after the LR-CAM paper).

Robots run their own default controllers; lrcam takes over only when a collision is coming.
"""

__version__ = "0.1.0"

# The CLI's XLA_FLAGS where the user sets none (lrcam.cli; the test suite uses the same): one XLA
# CPU thread and XLA's older CPU runtime (docs/performance.md, "XLA's CPU runtime"). Here, in a
# module that imports nothing, so that a process can set it before JAX loads.
XLA_FLAGS = ("--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1 "
             "--xla_cpu_use_thunk_runtime=false")
