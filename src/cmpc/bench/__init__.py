"""``cmpc bench``: solve-time and step-time measurements, with a CVXPY formulation as the baseline."""
