"""Where a sweep's trials run: a Ray instance started here, or a running cluster at an address.

An address is 'auto' (the cluster this node belongs to), 'host:port' (its head's GCS) or
'ray://host:port' (its Ray Client server). A host:port is probed with a plain TCP connection
first, so an address nobody answers at fails in seconds with one line instead of Ray's retries.
"""

from __future__ import annotations

import re
import socket

PROBE_TIMEOUT_S = 5.0
_ADDRESS = re.compile(r"^(?:ray://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]{1,253}):(?P<port>\d{1,5})$")


class ClusterError(RuntimeError):
    """No Ray to run on; the message is one line naming the address."""


def parse_address(address: str) -> tuple[str, int] | None:
    """(host, port) of a 'host:port' or 'ray://host:port' address, None for 'auto'.

    Raises ValueError for anything else.
    """
    if address == "auto":
        return None
    m = _ADDRESS.match(address)
    if m is None or not 1 <= int(m.group("port")) <= 65535:
        raise ValueError(f"--address {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    return m.group("host").strip("[]"), int(m.group("port"))


def probe(address: str, timeout: float = PROBE_TIMEOUT_S) -> None:
    """Raise ClusterError unless something accepts a TCP connection at the address's host:port
    ('auto' is not probed: Ray finds that cluster itself)."""
    hp = parse_address(address)
    if hp is None:
        return
    host, port = hp
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return
    except OSError as e:
        why = "timed out" if isinstance(e, socket.timeout) else (e.strerror or type(e).__name__).lower()
        raise ClusterError(f"--address {address}: no Ray cluster answers there ({why})") from None


def connect(address: str | None, *, workers: int | None = None):
    """ray, initialised: at ``address``, else a Ray instance of ``workers`` CPUs (default: all)
    started here. Returns (ray, started_here); a process that is already connected keeps its
    connection."""
    if address is not None:
        probe(address)  # before importing ray, which takes seconds
    try:
        import ray
        import ray.tune  # noqa: F401 - fails here, with its own message, when ray[tune] is missing
    except ImportError as e:
        raise ClusterError(f"slungsim sweep needs ray with Tune: pip install 'slungsim[ray]' ({e})") from None
    if ray.is_initialized():
        return ray, False
    kw = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    if address is None:
        ray.init(num_cpus=workers, **kw)
        return ray, True
    try:
        ray.init(address=address, **kw)
    except Exception as e:  # noqa: BLE001 - Ray raises ConnectionError, RuntimeError, its own kinds
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:240]
        hint = " (start one with: ray start --head)" if address == "auto" else ""
        raise ClusterError(f"--address {address}: cannot connect ({type(e).__name__}: {first}){hint}") from None
    return ray, True
