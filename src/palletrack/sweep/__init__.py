"""Validation at scale: hundreds of randomized unloading runs on a local pool or Ray.

- :mod:`.spec`: the sweep spec (YAML: per config key a distribution; faults with a probability);
- :mod:`.sampling`: run i's draw from (sweep seed, i), validated by the config loader;
- :mod:`.feasibility`: the rule stated up front (a surface needing more tilt than the range);
- :mod:`.execute`: one run in a worker, its failure recorded as outcome ``error``;
- :mod:`.local_pool`, :mod:`.ray_tasks`: the backends (per-run time limit, crashes survived);
- :mod:`.store`: the results (JSON Lines, appended per run; resume);
- :mod:`.runner`: :func:`run_sweep`; :mod:`.report`, :mod:`.plots`: :func:`write_report`;
- :mod:`.cli`: ``palletrack sweep`` and ``palletrack sweep-report``.

Nothing heavy is imported here: worker processes import this package first.
"""
