"""Build of the C extension; everything else is declared in pyproject.toml."""

from setuptools import Extension, setup

EXPM_CORE = "src/cmpc/mpc/_expm_core.h"
INTERP = "src/cmpc/mpc/_interp.h"
BUFFERS = "src/cmpc/mpc/_buffers.h"
FIALA = "src/cmpc/mpc/_fiala.h"

setup(
    ext_modules=[
        # The tree-structured Riccati interior-point QP solver (plain C, called through ctypes).
        # Optional: where it does not compile, cmpc installs without it and uses PIQP.
        # -fno-math-errno: sqrt as one instruction (the solver never reads errno; the same bits,
        # 1-2 % of a solve).
        Extension(
            "cmpc.solvers._treeqp",
            sources=["src/cmpc/solvers/_treeqp.c"],
            extra_compile_args=["-O3", "-fno-math-errno"],
            optional=True,
        ),
        # The batched matrix exponential and the discretization (cmpc/mpc/expm.py and ltv.py have
        # numpy's). The next three C files share four headers (the exponential's arithmetic,
        # numpy's interpolation and NaN rules with the Fiala tangent, the Python buffers' checks); `depends` rebuilds on a change and
        # puts them in the sdist.
        Extension("cmpc.mpc._expm", sources=["src/cmpc/mpc/_expm.c"], depends=[EXPM_CORE],
                  extra_compile_args=["-O3"], optional=True),
        # The step's linearization, discretization, plan interpolation and QP dynamics as Python
        # functions (cmpc/mpc/ckernels.py; numpy's where absent). It links _expm.c for the exponential.
        Extension("cmpc.mpc._step", sources=["src/cmpc/mpc/_step.c", "src/cmpc/mpc/_expm.c"],
                  depends=[EXPM_CORE, INTERP, BUFFERS, FIALA], extra_compile_args=["-O3"], optional=True),
        # The longitudinal step's linearization, coupling and discretization of every stage and its
        # plan shift (cmpc/mpc/longitudinal/kernels.py; numpy's where absent).
        Extension("cmpc.mpc.longitudinal._longstep", sources=["src/cmpc/mpc/longitudinal/_longstep.c"],
                  depends=[EXPM_CORE, INTERP, BUFFERS, FIALA], extra_compile_args=["-O3"], optional=True),
        # The plant's RK4 step (cmpc/sim/plant_kernel.py; numpy's where absent). No contraction of
        # products into sums (an FMA would round differently from numpy's separate operations).
        Extension("cmpc.sim._plant", sources=["src/cmpc/sim/_plant.c"], depends=[BUFFERS, FIALA],
                  extra_compile_args=["-O3", "-ffp-contract=off"], optional=True),
    ]
)
