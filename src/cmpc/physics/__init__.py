"""Physics: the tire, the vehicle (single-track plant), the road and the speed profile.

The ground floor of cmpc. Pure functions and frozen parameter dataclasses; nothing here knows
of optimization, simulation loops or files.
"""
