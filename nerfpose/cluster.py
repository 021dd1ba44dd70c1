"""Ray connection helpers shared by the commands that take ``--ray [ADDRESS]`` (eval, leaderboard, pipeline).

Foundation level: imports no stage package, and imports Ray only inside its functions, so that nothing
of the default install imports Ray (it is the optional extra ``nerfpose[cluster]``).

``ADDRESS`` is what ``ray.init(address=...)`` takes: ``auto`` (the cluster this node belongs to, started
with ``ray start``, or ``RAY_ADDRESS``), ``HOST:PORT`` of a head node, or ``ray://HOST:10001`` (Ray
Client). ``local`` (what a bare ``--ray`` gives) starts a new local cluster sized to this machine. When
the calling process is already connected (``ray.init`` done by a test or a notebook), that connection
is used and left open.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

from nerfpose.errors import InputError

log = logging.getLogger(__name__)

#: What a bare ``--ray`` means: a new local cluster sized to this machine.
LOCAL = "local"


def import_ray():
    """The ``ray`` module, or an :class:`InputError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray needs Ray, which is not installed", field="ray",
                         hint="pip install 'nerfpose[cluster]'") from None
    return ray


def add_ray_argument(parser, what: str) -> None:
    """``--ray [ADDRESS]`` on a command's parser (``args.ray``: None without the flag, ``local`` bare)."""
    parser.add_argument("--ray", nargs="?", const=LOCAL, default=None, metavar="ADDRESS",
                        help=f"{what} as Ray tasks: bare for a local cluster sized to this machine, 'auto' for "
                             "the cluster this node is part of (`ray start`), or HOST:PORT / ray://HOST:10001 "
                             "(needs nerfpose[cluster])")


@contextlib.contextmanager
def connected(address: str | None) -> Iterator[object]:
    """Connect to Ray for the duration of a ``with`` block; yields the ``ray`` module.

    A connection this call opened is shut down at the end; one that was already open is kept.
    Raises :class:`InputError` when Ray is missing or the address cannot be reached.
    """
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    kwargs = {"include_dashboard": False} if address in (None, "", LOCAL) else {}
    addr = LOCAL if address in (None, "") else address
    try:
        ray.init(address=addr, log_to_driver=True, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise InputError(f"cannot connect to the Ray cluster at '{addr}': {e}", field="ray",
                         hint="on the head node: `ray start --head`; then --ray auto or --ray HEAD_IP:6379") from None
    log.info("Ray: %s", {k: v for k, v in ray.cluster_resources().items() if k in ("CPU", "GPU")})
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_gpus(ray) -> float:
    """GPUs the connected cluster has in all (0.0 without any)."""
    return float(ray.cluster_resources().get("GPU", 0.0))
