"""checkerpose.eval: orchestrates the stages — metrics, the Cramér–Rao bound, the Monte Carlo, the CLI.

Nothing imports eval. Modules: :mod:`~checkerpose.eval.metrics`, :mod:`~checkerpose.eval.crlb`,
:mod:`~checkerpose.eval.montecarlo`, :mod:`~checkerpose.eval.cli` (the ``checkerpose`` command).
"""
