"""One local Ray instance (2 CPUs, no dashboard) for all the tests of this folder: it takes 5-15 s to
start, so it is started once, by the first test that asks for it, and shut down after the last."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="package")
def ray_local():
    """The ``ray`` module, connected to a local 2-CPU instance (skip without Ray)."""
    ray = pytest.importorskip("ray", reason="Ray is the optional extra nerfpose[cluster]")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        yield ray
    finally:
        ray.shutdown()
