"""Real-time scheduling for the threads that keep the loop's deadlines.

On a loaded machine a step at normal (CFS) priority is preempted now and then for a time slice
of another process: it then takes ~10 ms instead of ~3 and misses its deadline. Under SCHED_FIFO
the sim thread runs the moment its period comes and is not preempted by normal processes.

Linux grants it to root or to a process with CAP_SYS_NICE (``docker run --cap-add SYS_NICE``);
elsewhere the threads keep normal scheduling and ``/state`` says why. SCHED_RESET_ON_FORK keeps
the privilege from the threads and processes these threads start (a compile's workers, the
monitor's evaluator). The kernel's real-time throttling (``kernel.sched_rt_runtime_us``, 95 % by
default) leaves the rest of a core to others even if a step runs away.
"""

from __future__ import annotations

import gc
import os

SIM_PRIORITY = 10  # SCHED_FIFO priority (1-99) of the sim and publish threads; 0: normal scheduling
MIN_CPUS = 2  # on one core a loop that cannot keep up would leave the service 5 % of it
# A sim thread whose steps take more than this share of the period (the eager step, a high speed)
# runs nearly flat out, and would hold a core at real-time priority: it drops to normal
# scheduling until they take less than FIFO_RETURN_DUTY of it again (``server.sim.runner.Runner``
# checks every DUTY_CHECK_STEPS steps). A compiled step with a twin under load takes 30-45 %.
FIFO_MAX_DUTY = 0.8
FIFO_RETURN_DUTY = 0.5
DUTY_CHECK_STEPS = 100
ENV = "SLUNGSIM_SIM_PRIORITY"  # overrides SIM_PRIORITY as the serve default (the test suite's workers set 0)


def default_priority() -> int:
    """SIM_PRIORITY, or the value of $SLUNGSIM_SIM_PRIORITY. ValueError: not an integer in 0-99."""
    raw = os.environ.get(ENV)
    if raw is None:
        return SIM_PRIORITY
    try:
        return check_priority(int(raw))
    except ValueError:
        raise ValueError(f"${ENV}={raw!r}: want an integer in 0-99 (0: normal scheduling)") from None


def check_priority(priority: int) -> int:
    if not 0 <= priority <= 99:
        raise ValueError(f"sim priority {priority} outside 0-99 (0: normal scheduling, 1-99: SCHED_FIFO)")
    return priority


def ask_realtime(priority: int) -> str:
    """Put the calling thread under SCHED_FIFO at ``priority`` (0: leave it as it is).

    Returns how the thread is scheduled, in words: "SCHED_FIFO 10", or "normal" with the reason.
    """
    if priority == 0:
        return "normal (sim priority 0)"
    if not hasattr(os, "sched_setscheduler"):
        return "normal (no SCHED_FIFO on this platform)"
    if (os.cpu_count() or 1) < MIN_CPUS:
        return f"normal (one CPU: a real-time loop needs {MIN_CPUS})"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except PermissionError:
        return "normal (SCHED_FIFO refused: needs root or CAP_SYS_NICE)"
    except OSError as e:
        return f"normal (SCHED_FIFO refused: {e.strerror or e})"
    return f"SCHED_FIFO {priority}"


def drop_realtime(reason: str) -> str:
    """The calling thread back to normal scheduling; returns "normal (reason)"."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError) as e:
        return f"normal? (could not leave SCHED_FIFO: {e})"
    return f"normal ({reason})"


def freeze_startup_objects() -> int:
    """Take the objects alive now out of the cyclic garbage collector's full collections; returns
    how many. A process that has imported torch, pydantic, FastAPI and viser tracks ~414,000
    objects, and a full collection walks all of them with the GIL held: 300-330 ms on the 2-core
    EPYC of docs/benchmarks.md, a stall of the HTTP thread or the sim thread (30 missed steps).
    Under steady load they are rare (none in 55 s of the 50-client bench), but each one would
    cost that; frozen, one takes 0.01 ms. A long-lived process calls this once its start-up
    (imports, the loop's build) is done. Reference counting still frees what they drop; only
    cycles among them are kept."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
