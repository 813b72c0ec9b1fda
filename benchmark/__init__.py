"""The benchmark: experiment specs, the runner that plans, dispatches and executes their runs, renderers, perf.

One job a module: :mod:`~benchmark.spec` (schema, loading, validation), :mod:`~benchmark.plan` (runs
and their identity), :mod:`~benchmark.datasets`, :mod:`~benchmark.weights_policy`,
:mod:`~benchmark.runner` (the driver), :mod:`~benchmark.dispatch` and :mod:`~benchmark.claims` (handing
runs out on a shared store), :mod:`~benchmark.executors`, :mod:`~benchmark.execute` (one run),
:mod:`~benchmark.tracking` (the MLflow store), :mod:`~benchmark.render`, :mod:`~benchmark.tuning`.
Nothing is imported here: the command line reads :mod:`benchmark.settings` at start-up and must stay light.
"""
