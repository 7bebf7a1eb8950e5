"""The run's random streams: every one is ``numpy.random.default_rng([seed, salt + k])``.

One scenario seed makes a run repeatable bit for bit; each consumer draws from its own stream so
that adding a consumer (a human, a fault) does not shift the others' numbers. The salts are named
here once:

=====================  =======  ==========================================================
stream                 salt     ``k``
=====================  =======  ==========================================================
robot agent            0        the robot id (placement-order tie-breaks, its own draws)
human behaviour        1000     the human id (rests, dwell times)
hand perception        2000     the human id (camera noise)
transport faults       3000     the endpoint's index (delay, loss; multi-process runtime)
agent faults           4000     appended after the robot id (multi-process runtime)
layout jitter          7919     — (randomised trials move every block by up to ±jitter_m)
campaign draw          4242     ``default_rng([seed, trial, 4242])``: a trial's configuration
campaign faults        4243     ``default_rng([seed, trial, 4243])``: a trial's injected fault
=====================  =======  ==========================================================

The negotiation's draw is seeded with ``[seed, round id]`` (:func:`dvmc.negotiation.decide`):
every robot computes the same number without talking.
"""

from __future__ import annotations

import numpy as np

ROBOT_AGENT = 0
HUMAN_BEHAVIOUR = 1000
HAND_PERCEPTION = 2000
TRANSPORT_FAULTS = 3000
AGENT_FAULTS = 4000
LAYOUT_JITTER = 7919
CAMPAIGN_DRAW = 4242
CAMPAIGN_FAULTS = 4243


def stream(seed: int, salt: int, k: int = 0) -> np.random.Generator:
    """The generator ``default_rng([seed, salt + k])`` of one consumer."""
    return np.random.default_rng([seed, salt + k])
