"""The Ray connection every Ray backend shares (evaluation and collection): a ground-floor
module, importing nothing of the library, so neither backend reaches into the other.

``address`` joins a running cluster (``"auto"``, ``"ray://host:10001"``; default: the
``RAY_ADDRESS`` variable); without one, a local Ray with this machine's cores is started once
per process and left running for later work. Ray is the ``ray`` extra.
"""

from __future__ import annotations

import os


def require_ray():
    """The ``ray`` module, or an ImportError that names the extra to install."""
    try:
        import ray
    except ImportError as error:
        raise ImportError("the Ray backend needs Ray: pip install 'kstar-rl[ray]'") from error
    return ray


def connect(address: str | None = None, workers: int = 1):
    """Ray, initialised: ``address`` (or ``RAY_ADDRESS``) joins a cluster; otherwise a local
    one with this machine's cores is started once per process."""
    ray = require_ray()
    if not ray.is_initialized():
        address = address or os.environ.get("RAY_ADDRESS")
        options = {"ignore_reinit_error": True, "include_dashboard": False, "log_to_driver": False}
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(num_cpus=max(workers, os.cpu_count() or 1), **options)
    return ray
