"""Performance benchmarks of the CLUE-AI model (``nox -s perf``): not unit tests, measured runs."""
