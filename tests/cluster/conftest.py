"""One local Ray instance (2 CPUs, no dashboard) per test module of this folder: it takes 5-15 s to
start, so each module starts it once, by its first test that asks for it, and shuts it down after its
last. (Not ``scope="package"``: this folder is no package, so that scope lasted the whole session and
Ray's idle workers, ~1.3 GB each, stayed up through every later test.)"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def ray_local():
    """The ``ray`` module, connected to a local 2-CPU instance (skip without Ray)."""
    ray = pytest.importorskip("ray", reason="Ray is the optional extra nerfpose[cluster]")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        yield ray
    finally:
        ray.shutdown()
