"""Command-line tools (suggest, benchmarks, plots, soak, speed); they may import every layer."""
