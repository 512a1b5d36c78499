"""Episodes: the ``Synthesizer`` that runs any method with the CBF filter, the dynamics and the
scenario's draws (``runner``), and warm worker processes (``workers``)."""
