"""Benchmark helpers: random-weight policies (`policies`), interleaved timing (`timing`), result files (`results`)
and the renderer of the results tables in the docs (`render`)."""
