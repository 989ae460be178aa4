"""Load benchmark: N concurrent clients poll /state and /traces and toggle the UDE for a while.

    python -m server.loadbench --clients 50 --duration 60

Starts its own ``serve`` process on free ports (or targets --url) and runs the clients at a
lower priority than the server (--nice), then prints the loop's real-time factor and missed
deadlines over the run and the request latencies; the last line is JSON. Targets: missed
deadlines <= 1 % of steps, p99 latency < 50 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import signal
import sys
import threading
import time

import httpx
import numpy as np

from server.testing import spawn_serve


async def _client(url: str, *, end: float, interval: float, toggle_every: float, lat: dict[str, list], errors: list):
    async with httpx.AsyncClient(base_url=url, timeout=10.0) as c:

        async def timed(kind: str, method: str, path: str, **kw) -> httpx.Response | None:
            t0 = time.perf_counter()
            try:
                r = await c.request(method, path, **kw)
            except httpx.HTTPError as e:
                errors.append(f"{kind}: {type(e).__name__}")
                return None
            lat[kind].append(time.perf_counter() - t0)
            if r.status_code != 200:
                errors.append(f"{kind}: HTTP {r.status_code}")
                return None
            return r

        since = None
        next_toggle = time.monotonic() + random.uniform(0, toggle_every)
        await asyncio.sleep(random.uniform(0, interval))  # spread the clients out
        while time.monotonic() < end:
            r = await timed("state", "GET", "/state")
            if since is None and r is not None:
                since = r.json()["t"] - 1.0
            params = {"signals": "payload_error,ude_T_err"} | ({} if since is None else {"since": since})
            r = await timed("traces", "GET", "/traces", params=params)
            if r is not None and (t := r.json()["t"]):
                since = t[-1]
            if time.monotonic() >= next_toggle:
                # off then straight back on: exercises the command queue without flying UDE-less
                await timed("toggle", "POST", "/ude/toggle", json={"enabled": False})
                await timed("toggle", "POST", "/ude/toggle", json={"enabled": True})
                next_toggle += toggle_every
            await asyncio.sleep(interval * random.uniform(0.5, 1.5))


async def _bench(url: str, *, clients: int, duration: float, interval: float, toggle_every: float) -> dict:
    lat: dict[str, list] = {"state": [], "traces": [], "toggle": []}
    errors: list[str] = []
    async with httpx.AsyncClient(base_url=url, timeout=10.0) as c:
        await c.post("/reset", json={})
        await asyncio.sleep(2.0)  # past the start-up transient
        s0, w0 = (await c.get("/state")).json(), time.perf_counter()
        end = time.monotonic() + duration
        await asyncio.gather(
            *(
                _client(url, end=end, interval=interval, toggle_every=toggle_every, lat=lat, errors=errors)
                for _ in range(clients)
            )
        )
        s1, w1 = (await c.get("/state")).json(), time.perf_counter()
    steps = s1["steps"] - s0["steps"]
    every = np.asarray([x for v in lat.values() for x in v]) * 1e3
    def pct(a: np.ndarray, q: float) -> float | None:  # None, not NaN: the summary is JSON
        return round(float(np.percentile(a, q)), 2) if len(a) else None

    return {
        "clients": clients,
        "duration_s": round(w1 - w0, 2),
        "requests": int(len(every)),
        "requests_per_s": round(len(every) / (w1 - w0), 1),
        "errors": len(errors),
        "error_kinds": sorted(set(errors))[:10],
        "sim_state": s1["state"],
        "rtf": round((s1["t"] - s0["t"]) / (w1 - w0), 4),
        "steps": steps,
        "missed_deadlines": s1["missed_deadlines"] - s0["missed_deadlines"],
        "missed_fraction": round((s1["missed_deadlines"] - s0["missed_deadlines"]) / max(steps, 1), 4),
        "lag_resets": s1["lag_resets"] - s0["lag_resets"],
        "step_ms": round(s1["step_ms"], 2),
        "latency_ms": {
            "p50": pct(every, 50),
            "p99": pct(every, 99),
            "max": pct(every, 100),
            **{f"{k}_p99": pct(np.asarray(v) * 1e3, 99) for k, v in lat.items()},
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m server.loadbench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of load")
    ap.add_argument("--interval", type=float, default=0.5, help="seconds between one client's polls")
    ap.add_argument("--toggle-every", type=float, default=10.0, help="seconds between one client's UDE toggles")
    ap.add_argument("--url", default=None, help="API of a running service (default: start one)")
    ap.add_argument("--checkpoint", default=None, help="checkpoint the started service flies (default: serve's)")
    ap.add_argument("--no-compile", action="store_true", help="start the service with the eager step")
    ap.add_argument(
        "--nice", type=int, default=10, help="niceness of the load generator itself (the served process keeps its own)"
    )
    args = ap.parse_args(argv)
    if not (1 <= args.clients <= 1000 and 0 < args.duration <= 3600 and args.interval > 0 and args.toggle_every > 0):
        ap.error("clients 1..1000, duration (0, 3600], interval and toggle-every > 0")
    proc = None
    url = args.url
    if url is None:
        serve_args = (["--checkpoint", args.checkpoint] if args.checkpoint else []) + (["--no-compile"] if args.no_compile else [])
        proc, _, url, _ = spawn_serve(*serve_args, timeout=240)  # the compiled step builds first
        # keep draining its output so a chatty server never blocks on a full pipe
        threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
    # Real clients run elsewhere; on a small machine the generator yields the CPU to the server
    # it measures (its own latencies then include its own waits: pessimistic, not flattering).
    os.nice(args.nice)
    try:
        res = asyncio.run(
            _bench(
                url, clients=args.clients, duration=args.duration, interval=args.interval, toggle_every=args.toggle_every
            )
        )
    finally:
        if proc is not None:
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
    lat = res["latency_ms"]
    if res["sim_state"] != "running":
        print(f"warning: the run ended {res['sim_state']}: its real-time factor covers a stopped sim")
    print(
        f"{res['clients']} clients for {res['duration_s']} s: {res['requests']} requests"
        f" ({res['requests_per_s']}/s), {res['errors']} errors"
    )
    print(
        f"real-time factor {res['rtf']}, missed deadlines {res['missed_deadlines']} of {res['steps']} steps"
        f" ({100 * res['missed_fraction']:.2f} %), lag resets {res['lag_resets']}"
    )
    print(f"latency p50 {lat['p50']} ms, p99 {lat['p99']} ms, max {lat['max']} ms")
    ok = res["missed_fraction"] <= 0.01 and (lat["p99"] or 0) < 50 and res["errors"] == 0
    print(f"targets (missed <= 1 %, p99 < 50 ms, no errors): {'met' if ok else 'NOT met'}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
