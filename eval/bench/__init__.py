"""Speed and memory benchmarks (commands, run by hand; they print tables): python -m eval.bench.<name> --help."""
