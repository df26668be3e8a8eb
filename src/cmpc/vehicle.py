"""The stable import path of the vehicle model: ``cmpc.vehicle.VehicleParams`` and ``derivatives``.

The single-track plant lives in :mod:`cmpc.physics.vehicle`; this module keeps the public names
that users' scripts import.
"""

from cmpc.physics.vehicle import *  # noqa: F401,F403
from cmpc.physics.vehicle import __all__  # noqa: F401
