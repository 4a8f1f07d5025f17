"""A service call that survives DDS's first-call race.

A request sent just after `service_is_ready()` can reach the server before the server has
matched the client's response reader; the server then logs "failed to send response (timeout)"
and the client waits for ever. Our services (get_geometric_accuracy, set_parameters) are
idempotent, so the remedy is to send again: the request goes out once, then again after
`first_wait` seconds without an answer (the wait doubling up to 8 s), and the first response to
any copy is taken.
"""

from __future__ import annotations

import time
from typing import Callable


def call_service(node, client, request, timeout: float = 30.0, spin: Callable[[float], None] | None = None,
                 first_wait: float = 2.0):
    """The response to `request` on `client` (of `node`), or TimeoutError after `timeout` [s].

    spin(t) runs the node's callbacks for up to t seconds (default: rclpy.spin_once on node).
    """
    if spin is None:
        import rclpy

        spin = lambda t: rclpy.spin_once(node, timeout_sec=t)  # noqa: E731
    deadline = time.monotonic() + timeout
    while not client.service_is_ready():
        if time.monotonic() > deadline:
            raise TimeoutError(f"service {client.srv_name} not available after {timeout:g} s")
        spin(0.05)
    futures, wait = [], first_wait
    try:
        while True:
            futures.append(client.call_async(request))
            resend = time.monotonic() + wait
            while time.monotonic() < resend:
                for f in futures:
                    if f.done():
                        return f.result()
                if time.monotonic() > deadline:
                    raise TimeoutError(f"service {client.srv_name}: no response after {timeout:g} s")
                spin(0.02)
            wait = min(2 * wait, 8.0)
    finally:
        for f in futures:
            if not f.done():
                client.remove_pending_request(f)
