"""The one way this package starts Ray (generation and closed-loop sweeps; optional extra)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any

from ipcc_sim.errors import UserError


@contextlib.contextmanager
def ray_session(workers: int) -> Iterator[Any]:
    """Yield the ``ray`` module with a session running.

    Joins the cluster named by ``RAY_ADDRESS`` when set, else starts a local Ray with ``workers``
    CPUs (no dashboard). A session that was already running is used as is and left running; one
    started here is shut down on exit.
    """
    try:
        import ray
    except ImportError:
        raise UserError("backend 'ray' needs the optional extra: pip install 'ipcc-sim[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        if os.environ.get("RAY_ADDRESS"):
            ray.init(log_to_driver=False)
        else:
            ray.init(num_cpus=max(int(workers), 1), log_to_driver=False, include_dashboard=False)
    try:
        yield ray
    finally:
        if started_here:
            ray.shutdown()
