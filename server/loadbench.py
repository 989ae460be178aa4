"""Load benchmark: N concurrent clients poll /state and /traces and toggle the UDE for a while.

    python -m server.loadbench --clients 50 --duration 60
    python -m server.loadbench --mix mixed --clients 40 --duration 180 --twin checkpoint
    python -m server.loadbench --mix churn --clients 40 --duration 180

--mix mixed gives the clients roles: most poll; some push (forces and winds with durations,
then clears), swap the checkpoint by name, toggle the UDE, or download the whole trace ring
(JSON or CSV) every 5-15 s. --mix churn adds, in place of two pollers in twenty, clients that
every few seconds fork a twin of a random variant (UDE off, attitude off, another checkpoint),
end it, reset to a random plant (payload mass, drone mass, cable length) or start a shipped
scenario; every such command must answer within 1 s. --twin forks a twin before the load starts (another checkpoint,
or the UDE off) so that the loop steps two systems. --campaign FILE posts that Monte-Carlo
campaign as the load starts (--campaign-scenarios N to change its N) and reports its wall time
and the loop's missed deadlines while it flew. --scenario NAME flies that shipped scenario (its
timeline of pushes, winds and swaps) while the clients load the service. --client-procs N
spreads the clients over N generator processes.

    python -m server.loadbench --clients 20 --duration 300 --campaign campaigns/figure8_ude.yaml --campaign-scenarios 256
    python -m server.loadbench --clients 50 --duration 55 --scenario dryden_turbulence

Starts its own ``serve`` process on free ports (or targets --url) and runs the clients at a
lower priority than the server (--nice), then prints the loop's real-time factor and missed
deadlines over the run and the request latencies; the last line is JSON. Targets: missed
deadlines <= 1 % of steps, p99 latency < 50 ms. A probe process beside the clients, at the
service's niceness, reads /state one request at a time: its latencies (``latency_ms.probe``)
are the service's own, where the clients' include their wait for the CPU they yield.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import aiohttp
import httpx
import numpy as np

from server.priority import freeze_startup_objects
from server.testing import spawn_serve

PROBE_START_S = 2.0  # the bench's start-up transient
PROBE_EVERY_S = 0.05
SERVE_TRACE_SECONDS = 600.0  # serve --trace-seconds default (server.contract.TRACE_CAPACITY at 100 Hz)

POLL_KINDS = ("state", "traces")
# out of every 20 clients of the mixed run
MIX_ROLES = ("push",) * 2 + ("swap", "toggle") + ("download",) * 2 + ("poll",) * 14
# the churn run: the mixed roles, two of the pollers churning twins, plants and scenarios
CHURN_ROLES = MIX_ROLES[:-2] + ("churn",) * 2
CHURN_EVERY_S = 3.0
CHURN_KINDS = ("fork", "end_twin", "reset_plant", "scenario")
CHURN_SCENARIOS = ("heavy_payload", "figure8_paper", "wind_ramp", "gust_payload_ude_off_then_on")


class _Reply:
    """A timed response, its body read."""

    def __init__(self, status: int, body: bytes):
        self.status, self.body = status, body

    def json(self):
        return json.loads(self.body)


def _session(url: str) -> aiohttp.ClientSession:
    """The HTTP client of the timed requests. aiohttp, not httpx: httpx's ~1.6 ms of Python per
    request, on the service's own 2 cores, was most of the latency that the clients measured (50
    pollers while dryden_turbulence flies, from 5 s on: p50 18-31 ms, p99 77-125 ms with httpx;
    2.7 ms and 17 ms with aiohttp; docs/benchmarks.md)."""
    return aiohttp.ClientSession(base_url=url, timeout=aiohttp.ClientTimeout(total=10.0))


def _timer(c: aiohttp.ClientSession, lat: dict, errors: list):
    """``timed(kind, method, path, **kw)``: the response (body read) if 200, else None; its
    latency goes to lat[kind], a failure to errors."""

    async def timed(kind: str, method: str, path: str, **kw) -> _Reply | None:
        t0 = time.perf_counter()
        try:
            async with c.request(method, path, **kw) as r:
                reply = _Reply(r.status, await r.read())
        except (aiohttp.ClientError, asyncio.TimeoutError) as e:
            errors.append(f"{kind}: {type(e).__name__}")
            return None
        lat.setdefault(kind, []).append(time.perf_counter() - t0)
        if reply.status != 200:
            errors.append(f"{kind}: HTTP {reply.status}")
            return None
        return reply

    return timed


async def _poll_traces(timed, state: _Reply | None, since: float | None) -> float | None:
    """The new rows of /traces since the last poll (the last second at first); returns the new since."""
    if since is None and state is not None:
        since = state.json()["t"] - 1.0
    params = {"signals": "payload_error,ude_T_err"} | ({} if since is None else {"since": since})
    r = await timed("traces", "GET", "/traces", params=params)
    if r is not None and (t := r.json()["t"]):
        since = t[-1]
    return since


async def _client(url: str, *, end: float, interval: float, toggle_every: float, lat: dict[str, list], errors: list):
    async with _session(url) as c:
        timed = _timer(c, lat, errors)
        since = None
        next_toggle = time.monotonic() + random.uniform(0, toggle_every)
        await asyncio.sleep(random.uniform(0, interval))  # spread the clients out
        while time.monotonic() < end:
            since = await _poll_traces(timed, await timed("state", "GET", "/state"), since)
            if time.monotonic() >= next_toggle:
                # off then straight back on: exercises the command queue without flying UDE-less
                await timed("toggle", "POST", "/ude/toggle", json={"enabled": False})
                await timed("toggle", "POST", "/ude/toggle", json={"enabled": True})
                next_toggle += toggle_every
            await asyncio.sleep(interval * random.uniform(0.5, 1.5))


async def _mixed_client(
    url: str,
    role: str,
    *,
    end: float,
    interval: float,
    toggle_every: float,
    names: list[str],
    lat: dict,
    errors: list,
    recoveries: list,
):
    """One client of the mixed run; polls like ``_client`` between its role's actions."""
    rng = random.Random()
    async with _session(url) as c:
        timed = _timer(c, lat, errors)
        every = {"push": 5.0, "swap": 15.0, "toggle": toggle_every, "download": 10.0, "churn": CHURN_EVERY_S}.get(role, 0.0)
        next_act = time.monotonic() + rng.uniform(0, every or 1.0)
        since, pushes = None, 0
        await asyncio.sleep(rng.uniform(0, interval))
        while time.monotonic() < end:
            r = await timed("state", "GET", "/state")
            if r is not None and role == "push" and r.json()["state"] == "out-of-domain":
                # a pile-up of pushes can take the payload out of its domain: fly on, counted
                recoveries.append(r.json()["t"])
                await timed("reset", "POST", "/reset", json={})
                since = None
                continue
            since = await _poll_traces(timed, r, since)
            if role != "poll" and time.monotonic() >= next_act:
                if role == "push":
                    pushes += 1
                    if pushes % 7 == 0:
                        await timed("clear", "DELETE", "/disturbance")
                    elif pushes % 2:
                        force = [round(rng.uniform(-0.5, 0.5), 2) for _ in range(3)]
                        target = rng.choice(["payload", "drone1", "drone2", "drone3"])
                        body = {"force": force, "target": target, "duration_s": rng.uniform(0.3, 1.5), "ramp_s": 0.1}
                        await timed("push", "POST", "/disturbance", json=body)
                    else:
                        wind = [round(rng.uniform(-3.0, 3.0), 1), round(rng.uniform(-3.0, 3.0), 1), 0.0]
                        body = {"wind_velocity": wind, "duration_s": rng.uniform(2.0, 5.0), "ramp_s": 0.5}
                        await timed("wind", "POST", "/disturbance", json=body)
                elif role == "swap":
                    await timed("swap", "POST", "/checkpoints/load", json={"name": rng.choice(names)})
                elif role == "toggle":
                    await timed("toggle", "POST", "/ude/toggle", json={"enabled": False})
                    await timed("toggle", "POST", "/ude/toggle", json={"enabled": True})
                elif role == "download":
                    fmt = rng.choice(["json", "csv"])
                    await timed(f"download_{fmt}", "GET", "/traces", params={"format": fmt})
                elif role == "churn":
                    await _churn(timed, rng, names)
                next_act += every if role != "download" else rng.uniform(5.0, 15.0)
            await asyncio.sleep(interval * rng.uniform(0.5, 1.5))


async def _churn(timed, rng: random.Random, names: list[str]) -> None:
    """One structural change of the churn run, at random."""
    kind = rng.choice(CHURN_KINDS)
    if kind == "fork":
        variant = rng.choice([{"ude_enabled": False}, {"attitude": False}, {"checkpoint": rng.choice(names)}])
        await timed("fork", "POST", "/twin", json={"variant": variant})
    elif kind == "end_twin":
        await timed("end_twin", "DELETE", "/twin")
    elif kind == "reset_plant":
        physical = {"m_p": round(rng.uniform(1.0, 2.0), 3), "m_q": round(rng.uniform(1.3, 1.8), 3), "l": round(rng.uniform(0.9, 1.1), 3)}
        await timed("reset_plant", "POST", "/reset", json={"plant": {"physical": physical}})
    else:
        await timed("scenario", "POST", "/scenario", json={"name": rng.choice(CHURN_SCENARIOS)})


def _client_runs(url: str, part: dict, lat: dict, errors: list, recoveries: list) -> list:
    """The coroutines of one share of the clients. part: end (time.monotonic, one clock for every
    process of the machine), interval, toggle_every, names, and roles (mixed) or count (polls)."""
    kw = {"end": part["end"], "interval": part["interval"], "toggle_every": part["toggle_every"], "lat": lat, "errors": errors}
    if part.get("roles") is not None:
        return [_mixed_client(url, r, names=part["names"], recoveries=recoveries, **kw) for r in part["roles"]]
    return [_client(url, **kw) for _ in range(part["count"])]


def _run_part(url: str, part: dict) -> dict:
    """A share of the clients in a generator process of its own (--client-procs); its latencies
    [s], errors and recoveries as JSON for the first process to merge."""
    lat: dict[str, list] = {}
    errors: list[str] = []
    recoveries: list[float] = []

    async def run():
        await asyncio.gather(*_client_runs(url, part, lat, errors, recoveries))

    asyncio.run(run())
    return {"lat": lat, "errors": errors, "recoveries": recoveries}


def _rss_mb(pid: int) -> float | None:
    """Resident memory of the process and its children (the sim process, the monitor's
    evaluator, campaign workers) [MB]."""
    try:
        with open(f"/proc/{pid}/status") as f:
            own = next((int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS:")), None)
        tasks = os.listdir(f"/proc/{pid}/task")
        kids = [int(c) for task in tasks for c in Path(f"/proc/{pid}/task/{task}/children").read_text().split()]
    except OSError:
        return None
    if own is None:
        return None
    return own + sum(m for k in kids if (m := _rss_mb(k)) is not None)


async def _sample_rss(pid: int, out: list, end: float) -> None:
    t0 = time.monotonic()
    while time.monotonic() < end:
        if (m := _rss_mb(pid)) is not None:
            out.append((time.monotonic() - t0, m))
        await asyncio.sleep(1.0)


async def _follow_campaign(c: httpx.AsyncClient, doc: dict, end: float) -> dict:
    """POST the campaign, poll it until it ends or the load does (then cancel it); the loop's
    counters at the POST and at its end give the missed deadlines while it flew."""
    s0, t0 = (await c.get("/state")).json(), time.perf_counter()
    r = await c.post("/campaigns", json=doc)
    if r.status_code != 202:
        raise RuntimeError(f"POST /campaigns: HTTP {r.status_code}: {r.text[:300]}")
    loc = r.headers["location"]
    st = r.json()
    while st["state"] in ("queued", "running") and time.monotonic() < end:
        await asyncio.sleep(1.0)
        try:
            st = (await c.get(loc)).json()
        except httpx.HTTPError:  # a poll lost to a closed keep-alive connection: the next one counts
            continue
    s1, t1 = (await c.get("/state")).json(), time.perf_counter()
    if st["state"] in ("queued", "running"):
        await c.delete(loc)  # not done within the load: the service is left as it was found
    steps = s1["steps"] - s0["steps"]
    missed = s1["missed_deadlines"] - s0["missed_deadlines"]
    arms = (st.get("summary") or {}).get("arms", {})
    return {
        "state": st["state"],
        "scenarios": st["scenarios"],
        "arms": len(st["arms"]),
        "duration_s": st["duration"],
        "flights_done": st["progress"]["done"],
        "flights": st["progress"]["total"],
        "wall_s": round(t1 - t0, 1),
        "steps": steps,
        "missed_deadlines": missed,
        "missed_fraction": round(missed / max(steps, 1), 4),
        "inside_bound_fraction": {k: a["inside_bound_fraction"] for k, a in arms.items()},
    }


async def _bench(
    url: str,
    *,
    clients: int,
    duration: float,
    interval: float,
    toggle_every: float,
    mix: str = "polls",
    twin: str | None = None,
    pid: int | None = None,
    trace_seconds: float | None = None,
    campaign: dict | None = None,
    scenario: str | None = None,
    client_procs: int = 1,
) -> dict:
    lat: dict[str, list] = {"state": [], "traces": [], "toggle": []}
    errors: list[str] = []
    rss: list[tuple[float, float]] = []
    recoveries: list[float] = []
    async with httpx.AsyncClient(base_url=url, timeout=30.0) as c:
        names = [e["name"] for e in (await c.get("/checkpoints")).json()["checkpoints"]]
        active = (await c.get("/checkpoints")).json()["active"]["name"]
        await c.delete("/twin")
        await c.post("/reset", json={})
        if scenario is not None:  # it flies its timeline while the load runs (and pauses at its end)
            (await c.post("/scenario", json={"name": scenario})).raise_for_status()
        if twin is not None:
            other = next((n for n in names if n != active), active)
            variant = {"checkpoint": other} if twin == "checkpoint" else {"ude_enabled": False}
            (await c.post("/twin", json={"variant": variant})).raise_for_status()
        await asyncio.sleep(2.0)  # past the start-up transient
        s0, w0 = (await c.get("/state")).json(), time.perf_counter()
        end = time.monotonic() + duration
        table = {"mixed": MIX_ROLES, "churn": CHURN_ROLES}.get(mix)
        roles = None if table is None else [table[i % len(table)] for i in range(clients)]
        parts = [
            {
                "end": end, "interval": interval, "toggle_every": toggle_every, "names": names,
                "roles": None if roles is None else roles[k::client_procs], "count": len(range(k, clients, client_procs)),
            }
            for k in range(client_procs)
        ]
        others = [  # at this process's niceness, which they inherit
            subprocess.Popen(
                [sys.executable, "-m", "server.loadbench", "--part", json.dumps({"url": url, **part})],
                stdout=subprocess.PIPE, text=True,
            )
            for part in parts[1:]
        ]
        runs = _client_runs(url, parts[0], lat, errors, recoveries)
        if pid is not None:
            runs.append(_sample_rss(pid, rss, end))
        if campaign is not None:
            runs.append(_follow_campaign(c, campaign, end))
        done = await asyncio.gather(*runs)
        for proc in others:
            out, _ = await asyncio.to_thread(proc.communicate)
            got = json.loads(out)
            for k, v in got["lat"].items():
                lat.setdefault(k, []).extend(v)
            errors += got["errors"]
            recoveries += got["recoveries"]
        s1, w1 = (await c.get("/state")).json(), time.perf_counter()
        twin_state = s1.get("twin")
    steps = s1["steps"] - s0["steps"]
    every = np.asarray([x for v in lat.values() for x in v]) * 1e3
    polls = np.asarray([x for k in POLL_KINDS for x in lat.get(k, [])]) * 1e3
    downloads = np.asarray([x for k, v in lat.items() if k.startswith("download") for x in v]) * 1e3
    def pct(a: np.ndarray, q: float) -> float | None:  # None, not NaN: the summary is JSON
        return round(float(np.percentile(a, q)), 2) if len(a) else None

    memory = None
    if rss:
        # the ring (and a twin's) is allocated and filled at the start; full: every row written
        full_at = (trace_seconds or SERVE_TRACE_SECONDS) + 2.0
        after = [m for t, m in rss if t >= full_at] or [rss[-1][1]]
        memory = {
            "rss_start_mb": round(rss[0][1], 1),
            "rss_when_ring_full_mb": round(after[0], 1),  # the last sample if it never filled
            "rss_max_after_full_mb": round(max(after), 1),
            "rss_end_mb": round(rss[-1][1], 1),
            "ring_full_after_s": full_at,
            # every 30 s: growth past the first minute is what a long run would keep
            "rss_every_30s_mb": [round(m, 1) for t, m in rss if int(t) % 30 == 0],
        }
    return {
        "mix": mix,
        "twin": twin,
        "campaign": done[-1] if campaign is not None else None,
        "twin_alive": None if twin_state is None else twin_state["alive"],
        "resets_after_leaving_domain": len(recoveries),
        "memory": memory,
        "clients": clients,
        "client_procs": client_procs,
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
        # the certificate monitor: None when the service runs without it
        "monitor": None if s1.get("monitor") is None else {
            "rate_hz": round(s1["monitor"]["rate_hz"], 2),
            "evaluations": s1["monitor"]["evaluations"],
            "skipped": s1["monitor"]["skipped"],
        },
        "latency_ms": {
            "p50": pct(every, 50),
            "p99": pct(every, 99),
            "max": pct(every, 100),
            "poll_p99": pct(polls, 99),
            "download_p99": pct(downloads, 99),
            "download_max": pct(downloads, 100),
            "downloads": int(len(downloads)),
            **{f"{k}_p99": pct(np.asarray(v) * 1e3, 99) for k, v in lat.items()},
        },
        # the churn's structural commands: how many, and the slowest answer of each kind
        "churn": {k: {"n": len(lat[k]), "max_ms": pct(np.asarray(lat[k]) * 1e3, 100)} for k in CHURN_KINDS if k in lat} or None,
    }


def _probe(url: str, duration: float) -> dict:
    """One client that reads /state every PROBE_EVERY_S, one request at a time: the service's
    latency without the generator's own queueing (it runs at the service's niceness)."""
    time.sleep(PROBE_START_S)
    lat: dict[str, list] = {}

    async def run():
        async with _session(url) as c:
            timed = _timer(c, lat, [])
            end = time.monotonic() + duration
            while time.monotonic() < end:
                await timed("state", "GET", "/state")
                await asyncio.sleep(PROBE_EVERY_S)

    asyncio.run(run())
    a = np.asarray(lat.get("state", [])) * 1e3
    return {"n": len(a), "p50": round(float(np.percentile(a, 50)), 2) if len(a) else None,
            "p99": round(float(np.percentile(a, 99)), 2) if len(a) else None}


def _read_document(path: str) -> dict:
    import yaml

    text = open(path).read()
    doc = yaml.safe_load(text) if path.endswith((".yaml", ".yml")) else json.loads(text)
    if not isinstance(doc, dict):
        raise ValueError(f"{path} is not a mapping of fields")
    return doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m server.loadbench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of load")
    ap.add_argument("--interval", type=float, default=0.5, help="seconds between one client's polls")
    ap.add_argument("--toggle-every", type=float, default=10.0, help="seconds between one client's UDE toggles")
    ap.add_argument("--url", default=None, help="API of a running service (default: start one)")
    ap.add_argument("--checkpoint", default=None, help="checkpoint the started service flies (default: serve's)")
    ap.add_argument("--no-compile", action="store_true", help="start the service with the eager step")
    ap.add_argument("--no-monitor", action="store_true", help="start the service without the certificate monitor")
    ap.add_argument("--no-sim-process", action="store_true", help="start the service with the loop in a thread of its process")
    ap.add_argument(
        "--mix", choices=("polls", "mixed", "churn"), default="polls",
        help="polls: every client polls and toggles; mixed: roles; churn: mixed with twins, plants and scenarios changing (see above)",
    )
    ap.add_argument("--twin", choices=("checkpoint", "ude"), default=None, help="fork a twin first: another checkpoint, or the UDE off")
    ap.add_argument(
        "--trace-seconds", type=float, default=None, help="the started service's trace ring (serve --trace-seconds), to see it fill"
    )
    ap.add_argument(
        "--scenario", metavar="NAME", default=None, help="fly this shipped scenario (GET /scenarios) under the load; keep --duration within its own"
    )
    ap.add_argument("--campaign", metavar="FILE", default=None, help="post this campaign document (YAML or JSON) as the load starts")
    ap.add_argument("--campaign-scenarios", type=int, default=None, metavar="N", help="the campaign's N instead of the document's")
    ap.add_argument(
        "--nice", type=int, default=10, help="niceness of the load generator itself (the served process keeps its own)"
    )
    ap.add_argument(
        "--probe", metavar="URL", default=None,
        help="only the probe client (one /state at a time) against URL for --duration s; its JSON on stdout (the bench starts one itself)",
    )
    ap.add_argument(
        "--client-procs", type=int, default=1, metavar="N",
        help=(
            "spread the clients over N generator processes (default 1), each at --nice; the clients'"
            " latencies include their process's own wait for the CPU"
        ),
    )
    ap.add_argument("--part", default=None, help=argparse.SUPPRESS)  # one generator process's share (JSON)
    args = ap.parse_args(argv)
    # a full collection over the imports' objects would stall the clients' own loop for 100+ ms
    freeze_startup_objects()
    if args.probe is not None:
        print(json.dumps(_probe(args.probe, args.duration)))
        return 0
    if args.part is not None:
        part = json.loads(args.part)
        print(json.dumps(_run_part(part.pop("url"), part)))
        return 0
    if not (1 <= args.clients <= 1000 and 0 < args.duration <= 3600 and args.interval > 0 and args.toggle_every > 0):
        ap.error("clients 1..1000, duration (0, 3600], interval and toggle-every > 0")
    if not 1 <= args.client_procs <= min(16, args.clients):
        ap.error(f"--client-procs 1..{min(16, args.clients)} (at most one per client, 16 in all)")
    campaign = None
    if args.campaign is not None:
        try:
            campaign = _read_document(args.campaign)
        except (OSError, ValueError) as e:
            ap.error(f"--campaign: {e}")
        if args.campaign_scenarios is not None:
            campaign["scenarios"] = args.campaign_scenarios
    proc = None
    url = args.url
    if url is None:
        serve_args = (["--checkpoint", args.checkpoint] if args.checkpoint else []) + (["--no-compile"] if args.no_compile else [])
        serve_args += ["--no-monitor"] if args.no_monitor else []
        serve_args += ["--no-sim-process"] if args.no_sim_process else []
        serve_args += ["--trace-seconds", str(args.trace_seconds)] if args.trace_seconds else []
        proc, _, url, _ = spawn_serve(*serve_args, timeout=240)  # the compiled step builds first
        # keep draining its output so a chatty server never blocks on a full pipe
        threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
    # the probe keeps this niceness: its latencies are the service's, not the generator's
    probe = subprocess.Popen(
        [sys.executable, "-m", "server.loadbench", "--probe", url, "--duration", str(args.duration)],
        stdout=subprocess.PIPE, text=True,
    )
    # Real clients run elsewhere; on a small machine the generator yields the CPU to the server
    # it measures (its own latencies then include its own waits: pessimistic, not flattering).
    os.nice(args.nice)
    try:
        res = asyncio.run(
            _bench(
                url,
                clients=args.clients,
                duration=args.duration,
                interval=args.interval,
                toggle_every=args.toggle_every,
                mix=args.mix,
                twin=args.twin,
                pid=None if proc is None else proc.pid,
                trace_seconds=args.trace_seconds,
                campaign=campaign,
                scenario=args.scenario,
                client_procs=args.client_procs,
            )
        )
        try:
            res["latency_ms"]["probe"] = json.loads(probe.communicate(timeout=PROBE_START_S + 30)[0])
        except (subprocess.TimeoutExpired, ValueError):
            res["latency_ms"]["probe"] = None
    finally:
        probe.kill()
        if proc is not None:
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
    lat = res["latency_ms"]
    if res["sim_state"] != "running":
        print(f"warning: the run ended {res['sim_state']}: its real-time factor covers a stopped sim")
    print(
        f"{res['clients']} clients in {res['client_procs']} process(es) for {res['duration_s']} s: {res['requests']} requests"
        f" ({res['requests_per_s']}/s), {res['errors']} errors"
    )
    print(
        f"real-time factor {res['rtf']}, missed deadlines {res['missed_deadlines']} of {res['steps']} steps"
        f" ({100 * res['missed_fraction']:.2f} %), lag resets {res['lag_resets']}"
    )
    print(f"latency p50 {lat['p50']} ms, p99 {lat['p99']} ms, max {lat['max']} ms; polls p99 {lat['poll_p99']} ms")
    if (pr := lat["probe"]) is not None:
        print(f"probe (one /state at a time, at the service's niceness): {pr['n']} requests, p50 {pr['p50']} ms, p99 {pr['p99']} ms")
    if res["monitor"]:
        m = res["monitor"]
        print(f"certificate monitor {m['rate_hz']} Hz at the end, {m['evaluations']} evaluations, {m['skipped']} skipped")
    if res["memory"]:
        m = res["memory"]
        print(f"RSS {m['rss_start_mb']} MB at the start, {m['rss_when_ring_full_mb']} MB once the ring was full, {m['rss_end_mb']} MB at the end")
    if (cp := res["campaign"]) is not None:
        print(
            f"campaign ({cp['scenarios']} scenarios x {cp['arms']} arms x {cp['duration_s']:g} s): {cp['state']},"
            f" {cp['flights_done']} / {cp['flights']} flights in {cp['wall_s']} s; missed deadlines while it flew"
            f" {cp['missed_deadlines']} of {cp['steps']} steps ({100 * cp['missed_fraction']:.2f} %)"
        )
    if args.mix == "churn":
        churn = res["churn"] or {}
        print("structural commands: " + ", ".join(f"{k} {v['n']} (slowest {v['max_ms']} ms)" for k, v in churn.items()))
        slowest = max((v["max_ms"] or 0 for v in churn.values()), default=0)
        ok = res["missed_fraction"] <= 0.005 and (lat["poll_p99"] or 0) < 30 and slowest < 1000 and res["errors"] == 0
        print(f"targets (missed <= 0.5 %, poll p99 < 30 ms, every structural command within 1 s, no errors): {'met' if ok else 'NOT met'}")
    elif args.mix == "mixed":
        print(f"{lat['downloads']} full downloads: p99 {lat['download_p99']} ms, max {lat['download_max']} ms")
        ok = (
            res["missed_fraction"] <= 0.005 and (lat["poll_p99"] or 0) < 30 and (lat["download_p99"] or 0) < 250 and res["errors"] == 0
        )
        print(f"targets (missed <= 0.5 %, poll p99 < 30 ms, download p99 < 250 ms, no errors): {'met' if ok else 'NOT met'}")
    else:
        ok = res["missed_fraction"] <= 0.01 and (lat["p99"] or 0) < 50 and res["errors"] == 0
        print(f"targets (missed <= 1 %, p99 < 50 ms, no errors): {'met' if ok else 'NOT met'}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
