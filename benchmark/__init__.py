"""The benchmark runner, one experiment spec per paper table or figure, renderers and perf benchmarks."""
