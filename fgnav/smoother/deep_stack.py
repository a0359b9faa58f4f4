"""GTSAM calls over a whole run's Bayes tree, run on a thread whose stack fits the tree's depth.

GTSAM 4.3 indexes the cliques of a new Bayes tree by a recursion over the tree
(``BayesTree::fillNodesIndex``), one stack frame per level. A run's tree is about as deep as the run is long:
a day of 1 s keyframes (86,400 of them, six variables each) overflows the main thread's 8 MiB stack in the batch
smoother's first elimination (a segmentation fault, measured). The batch solve, the iSAM2 restarts over the whole
run and their marginals therefore run on a thread with a stack of ``STACK_BASE_BYTES`` plus
``STACK_PER_KEYFRAME_BYTES`` per keyframe (virtual memory: only the pages the recursion touches are resident).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TypeVar

__all__ = ["call_with_deep_stack", "stack_bytes"]

T = TypeVar("T")

#: Stack of the thread below the per-keyframe part (the Python frames and GTSAM's other calls)
STACK_BASE_BYTES = 64 * 2**20
#: Per keyframe: a few levels of the Bayes tree per keyframe at a few hundred bytes per frame, with margin
STACK_PER_KEYFRAME_BYTES = 8 * 2**10


def stack_bytes(n_keyframes: int) -> int:
    """Thread stack (bytes, a multiple of 64 KiB) for GTSAM's recursions over a run of ``n_keyframes``."""
    size = STACK_BASE_BYTES + STACK_PER_KEYFRAME_BYTES * max(int(n_keyframes), 0)
    return -(-size // 2**16) * 2**16


def call_with_deep_stack(n_keyframes: int, fn: Callable[..., T], *args, **kwargs) -> T:
    """``fn(*args, **kwargs)`` on a thread with :func:`stack_bytes` of stack; its result, or its exception
    re-raised here."""
    out: dict = {}

    def target() -> None:
        try:
            out["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            out["error"] = exc

    previous = threading.stack_size(stack_bytes(n_keyframes))
    try:
        worker = threading.Thread(target=target, name="fgnav-deep-stack")
        worker.start()
    finally:
        threading.stack_size(previous)
    worker.join()
    if "error" in out:
        raise out["error"]
    return out["value"]
