"""Foreign traffic on a run's bus: another rig, and intruders.

Another rig (a tick of another run id, a second tick stream) ends a run: `ForeignRigError`.
"""

from __future__ import annotations


class ForeignRigError(RuntimeError):
    """Another rig's traffic on this run's bus: the run stops, naming what was heard."""
