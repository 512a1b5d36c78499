"""The planners behind ``methods.METHODS``: the reference problems and their batched optimizer
(``reference``), the ``direct`` and ``mpc`` planners (``gradient``), the exact MILP, its
linearised seeds and the margin stage (``milp``), the aimed guesses (``guesses``) and the numpy
and numba loops (``fastplan``)."""
