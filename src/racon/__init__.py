"""RACon motion service: retrieval-augmented physics character control."""

import os

# torch's OpenMP threads (libgomp) spin after each parallel region by default, on the cores
# the MuJoCo rollout threads need next; sleeping instead gave training 5-8 % more samples/s
# in three alternating pairs (benchmarks/results/train_throughput_omp_wait_policy.json).
# Read when torch loads libgomp, so it is set before any module of the package imports
# torch; a value the user sets is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
