"""
The Gymnasium wrappers of ADRQN's inputs (their public home; they are defined in :mod:`sb3_adrqn.common.wrappers`,
the bottom layer that the networks and the env snapshots build on): :class:`FlickerObservation` (the paper's
flickering frames), :class:`PrevActionWrapper` (the ``a_{t-1}`` of each ``(a_{t-1}, o_t)`` pair; :class:`VecPrevAction`
adds it to a ``VecEnv`` built without it) and :class:`BinaryToImage` (MinAtar's boolean frames as images), with the
observation keys they use.
"""

from sb3_adrqn.common import wrappers as _common
from sb3_adrqn.common.wrappers import *  # noqa: F403  (every name of sb3_adrqn.common.wrappers.__all__)

__all__ = list(_common.__all__)
