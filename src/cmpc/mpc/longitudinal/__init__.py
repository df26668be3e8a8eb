"""The longitudinal MPC: steering and speed planned together (docs/design.md, "Speed and braking").

:mod:`~cmpc.mpc.longitudinal.model` linearizes and discretizes the six-state model
``[uy, r, dpsi, e, ux, s]`` with the input ``[delta, fx]``; :mod:`~cmpc.mpc.longitudinal.rows`
turns road edges, obstacles and the lead vehicle into bounds on the predicted state;
:mod:`~cmpc.mpc.longitudinal.qp` states the contingency QP as a tree;
:mod:`~cmpc.mpc.longitudinal.controller` runs the receding-horizon loop;
:mod:`~cmpc.mpc.longitudinal.kernels` runs the step's stage models, plan shift and QP assembly in
C where the extension is built (docs/design.md, "The longitudinal step in C").
"""
