"""The stable import path of the tire model: ``cmpc.tire.fiala`` is :func:`cmpc.physics.tire.fiala`.

The tire model lives in :mod:`cmpc.physics.tire`; this module keeps the public name that users'
scripts import.
"""

from cmpc.physics.tire import *  # noqa: F401,F403
from cmpc.physics.tire import __all__  # noqa: F401
