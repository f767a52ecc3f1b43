"""RACon motion service: retrieval-augmented physics character control."""

import os

# torch's OpenMP threads (libgomp) spin after each parallel region by default, on the cores
# the MuJoCo rollout threads need next; sleeping instead gave training 5-8 % more samples/s
# in three alternating pairs (benchmarks/results/train_throughput_omp_wait_policy.json).
# Read when torch loads libgomp, so it is set before any module of the package imports
# torch; a value the user sets is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# Passive alone makes every parallel region of one MLP call wake its worker anew (1.30 ms
# at batch 256 against 0.83 ms when they spin): a short spin, about 0.1 ms, keeps the
# worker awake across one call and asleep before MuJoCo's threads start; 100,000 spins
# slowed the rollout after it again. Three pairs each of `racon bench sim` and training
# (benchmarks/results/gomp_spincount_ab_2026-12-24.json).
os.environ.setdefault("GOMP_SPINCOUNT", "10000")

__version__ = "0.1.0"
