"""The offline simulator: the compiled kernel, the runners on the paper, physical and flight
models, and Monte Carlo campaigns. No network."""
