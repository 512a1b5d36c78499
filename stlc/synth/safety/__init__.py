"""The safety filter (Pb. 3): the discrete-time CBF quadratic program (``cbf``) and its one-robot
fast path compiled by numba (``cbf_jit``)."""
