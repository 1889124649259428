"""
The Gymnasium wrappers of ADRQN's inputs (their public home; they are defined in :mod:`sb3_adrqn.common.wrappers`,
the bottom layer that the networks and the env snapshots build on): :class:`FlickerObservation` (the paper's
flickering frames), :class:`PrevActionWrapper` (the ``a_{t-1}`` of each ``(a_{t-1}, o_t)`` pair) and
:class:`BinaryToImage` (MinAtar's boolean frames as images), with the observation keys they use.
"""

from sb3_adrqn.common.wrappers import (
    OBS_KEY,
    PREV_ACTION_KEY,
    PREV_REWARD_KEY,
    BinaryToImage,
    FlickerObservation,
    PrevActionWrapper,
    check_flicker_prob,
    check_probability,
)

__all__ = [
    "OBS_KEY",
    "PREV_ACTION_KEY",
    "PREV_REWARD_KEY",
    "BinaryToImage",
    "FlickerObservation",
    "PrevActionWrapper",
    "check_flicker_prob",
    "check_probability",
]
