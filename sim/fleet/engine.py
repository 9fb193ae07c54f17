"""The fleet code's names for the one engine: ``sim.engine`` steps every mission, ``sim.model.ModelArrays``
is the one arrays type (``FleetArrays``) and ``sim.model.model_arrays`` builds it (``fleet_arrays``).

Kept so that the fleet learners' modules (``sim.fleet.dqn``, ``tabular``, ``reproduce``, ``policies``)
import unchanged while they are being reworked; new code imports ``sim.engine`` and ``sim.model``.
"""

from __future__ import annotations

from sim.engine import (  # noqa: F401
    KIND_ACTIONS,
    KIND_LOWEST_FIRST,
    KIND_MOST_FIRST,
    KIND_NETWORK,
    KIND_RANDOM,
    KIND_STATIC,
    KIND_TABLE,
    KIND_TOUR,
    NO_NET,
    collect_kernel,
    episode_uniform,
    evaluate_kernel,
    joint_available,
    kernel_args,
    net_flat,
    run_episode,
    train_kernel,
)
from sim.model import MOB_PATH, MOB_STATIC, MOB_WALK, NEVER  # noqa: F401
from sim.model import ModelArrays as FleetArrays  # noqa: F401
from sim.model import model_arrays as fleet_arrays  # noqa: F401
