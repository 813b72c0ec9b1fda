"""``python -m benchmark.perf [--frames N ...]``: run the CLUE-AI performance benchmark."""

from benchmark.perf.model import main

main()
