"""The process that flies one campaign for the service (started by ``server.campaigns.jobs``).

It flies on one torch thread (and at the lower priority the service gives it as it starts), so
that the service's real-time loop keeps its deadlines, and sends back counts only: ("running", None) once the document is accepted,
("steps", k) as scenario-steps fly, then ("done", None) or ("failed", reason). Its results are
the files ``run_campaign`` writes into its folder; no trace is kept.
"""

from __future__ import annotations

import os
import signal


def work(doc: dict, folder: str, models_dir: str, conn, *, shard: int) -> None:
    """Fly campaign ``doc`` (a validated document as JSON types) into ``folder``; report on ``conn``."""
    # Ctrl-C in a terminal reaches the whole process group; the service stops this process itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A bare checkpoint name that is also a file in the service's working folder would be taken
    # as that path; in the campaign's own fresh folder nothing is, so names mean the models folder.
    os.chdir(folder)
    try:
        import torch

        from sim_core.campaign import parse, run_campaign

        torch.set_num_threads(1)
        campaign = parse(doc, models_dir=models_dir)
        conn.send(("running", None))
        progress = lambda k: conn.send(("steps", int(k)))  # noqa: E731
        run_campaign(campaign, folder, models_dir=models_dir, shard=shard, progress=progress, figure=False)
        conn.send(("done", None))
    except (BrokenPipeError, EOFError):
        return  # the service is gone: nobody to report to, and nothing to keep flying for
    except Exception as e:  # noqa: BLE001 - any failure is reported as one line, not a traceback
        text = (str(e).strip().splitlines() or [""])[0][:300]
        try:
            conn.send(("failed", f"{type(e).__name__}: {text}" if text else type(e).__name__))
        except (BrokenPipeError, EOFError):
            pass
    finally:
        conn.close()
