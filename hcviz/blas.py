"""numpy's BLAS on one thread where the products are small (perception, the simulator's renderer).

Perception's BLAS calls are small: (N, 3) @ (3, 3) transforms of 4 M points, plane distances,
3-column SVDs. OpenBLAS splits them over every core and its threads spin while they wait, so on
the 2-core machine a 51-frame sweep's fusion took 0.43 CPU s on two threads where one thread takes
0.2 s, and under load (the app, a simulator, other jobs) 1.9 s of wall time against 0.43 s. With
one thread each product is the same sequence of operations as before (OpenBLAS splits the rows,
never the 3-long sums), so the results are bit for bit the same (tested). The simulator's renderer measured the same: 2-3x slower frames with helper threads.

The limit is threadpoolctl's (:class:`threadpoolctl.ThreadpoolController`): OpenBLAS has one
process-wide setting, which one thread at a time controls; a block entered while another thread
holds the limit changes nothing and leaves it to that thread to restore. Torch's own threads (the
detector) are not BLAS threads and keep their number.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

_lock = threading.Lock()
_controller: Any = None
_modules = 0
"""``len(sys.modules)`` when the controller was made: it lists the BLAS libraries loaded then, so a
module imported since (SciPy's OpenBLAS comes with ``scipy.linalg``) makes a new one."""


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """numpy's (and SciPy's) BLAS limited to one thread inside the block (see the module docstring)."""
    global _controller, _modules
    with _lock:
        if _controller is None or len(sys.modules) != _modules:  # a BLAS loads with a module
            try:
                from threadpoolctl import ThreadpoolController

                _controller = ThreadpoolController()
            except Exception:  # noqa: BLE001 - unusable here: the products run as they would anyway
                _controller = False
            _modules = len(sys.modules)
        controller = _controller
    if controller is False:
        yield
        return
    with controller.limit(limits=1, user_api="blas"):
        yield
