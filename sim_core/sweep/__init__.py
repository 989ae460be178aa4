"""Sweeps: a Ray Tune search over the N-CCM training settings, ranked by held-out certification.

- ``spec``: the sweep document (pydantic; JSON or YAML) and each trial's draws;
- ``trial``: one trial as a Tune function (train with per-epoch reports, then certify);
- ``cluster``: a local Ray instance or a cluster at an address;
- ``results``: the ranked table, the best checkpoint and its card;
- ``run``: the driver (``run_sweep``).

ray is imported only when a sweep runs.
"""

from sim_core.sweep.cluster import ClusterError
from sim_core.sweep.run import run_sweep
from sim_core.sweep.spec import Sweep, SweepError, load, parse

__all__ = ["ClusterError", "Sweep", "SweepError", "load", "parse", "run_sweep"]
