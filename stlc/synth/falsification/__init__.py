"""Falsification: search the scenario's uncertainty for the episodes where a controller breaks
its spec (``space``: the search space; ``loops``: the closed loops; ``optimizers``: uniform, CMA-ES,
gradient; ``search``: the loop that spends the budget)."""
