"""LiDAR odometry backends behind one interface (`base.Backend`): kiss-icp (default) and rko-lio.

`make_backend(params, context)` builds the one `params.backend` names; each module imports its library lazily.
"""

from __future__ import annotations

from stages.odometry.backends.base import Backend, BackendContext, make_backend

__all__ = ["Backend", "BackendContext", "make_backend"]
