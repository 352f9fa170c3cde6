"""Benchmarks that print figures, above the services: they start the stack, or parts of it,
and time it (docs/performance.md#the-bench-package).

``mazebot bench NAME`` runs one (:mod:`.cli`; ``mazebot bench --help`` lists them); each
benchmark here also runs as ``python -m mazebot.bench.NAME``. The benchmarks of one package's
core alone stay with their package (``mazebot bench sim``: :mod:`mazebot.sim.bench`,
``mazebot bench range``: :mod:`mazebot.services.range_detect.bench`).
"""
