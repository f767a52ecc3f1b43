"""Benchmark: how much longer the controller's step takes when another thread of the same
process runs Python, as the gRPC event loop does while it converts and sends frames.

The serving step (``Controller.tick``: retrieval policy, batched retrieval, control policy,
``mujoco.rollout``, falls, frames) releases the GIL inside MuJoCo, torch and hnswlib, and
must take it back after each of those calls. Beside a thread that holds the GIL, each
take-back can wait up to the interpreter's switch interval (5 ms). This measures the step
alone and beside a thread that converts the step's frames to their gRPC messages
(``event_to_proto``) in a loop, at two duty cycles, in alternating rounds:

    python benchmarks/gil_contention.py [--checkpoint models/racon/last.safetensors]

It writes ``benchmarks/results/gil_contention.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch

from racon.api.controller_convert import event_to_proto
from racon.database import registry
from racon.retrieval.retriever import local_retriever
from racon.serving.bench import machine, open_random_sessions
from racon.serving.controller import Controller, ControllerConfig

OUT = Path(__file__).parent / "results" / "gil_contention.json"


class FrameConverter(threading.Thread):
    """Converts ``frames`` to protobuf, busy for ``duty`` of each 33 ms period."""

    def __init__(self, frames, duty: float) -> None:
        super().__init__(daemon=True)
        self.frames, self.duty = frames, duty
        self.stop = threading.Event()
        self.converted = 0

    def run(self) -> None:
        period = 1 / 30
        while not self.stop.is_set():
            start = time.perf_counter()
            while time.perf_counter() - start < self.duty * period:
                for f in self.frames:
                    event_to_proto(f)
                self.converted += len(self.frames)
            if self.duty < 1:
                time.sleep(max(0.0, period - (time.perf_counter() - start)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="models/racon/last.safetensors")
    ap.add_argument("--slots", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()

    torch.set_num_threads(1)  # the controller's default (TORCH_THREADS)
    names = ("locomotion", "cartwheel", "zombie")
    dbs = {n: registry.load(n) for n in names}
    ctl = Controller(dbs, local_retriever(dbs), ControllerConfig(slots=args.slots, threads=2))
    ctl.load_checkpoint(args.checkpoint)
    open_random_sessions(ctl, names, (0.5, 3.0))
    for _ in range(10):
        result = ctl.tick()  # warm-up: first retrievals, torch kernels
    frames = [f for _, f in result.frames]

    conditions = {"alone": None, "beside_converter_45pct": 0.45, "beside_converter_100pct": 1.0}
    step_ms: dict[str, list[float]] = {c: [] for c in conditions}
    converted: dict[str, int] = dict.fromkeys(conditions, 0)
    for _ in range(args.rounds):
        for name, duty in conditions.items():
            other = None if duty is None else FrameConverter(frames, duty)
            if other is not None:
                other.start()
            for _ in range(args.steps):
                t0 = time.perf_counter()
                ctl.tick()
                step_ms[name].append(1e3 * (time.perf_counter() - t0))
            if other is not None:
                other.stop.set()
                other.join()
                converted[name] += other.converted
    ctl.close_all()

    alone = float(np.mean(step_ms["alone"]))
    summary = {
        "benchmark": "gil_contention",
        "characters": args.slots,
        "checkpoint": args.checkpoint,
        "rounds": args.rounds,
        "steps_per_round": args.steps,
        "switch_interval_ms": 1e3 * sys.getswitchinterval(),
        "step_ms": {
            name: {
                "mean": round(float(np.mean(v)), 2),
                "p50": round(float(np.percentile(v, 50)), 2),
                "p90": round(float(np.percentile(v, 90)), 2),
                "ratio_to_alone": round(float(np.mean(v)) / alone, 2),
            }
            for name, v in step_ms.items()
        },
        "frames_converted_per_s_beside": {
            name: round(n / (args.rounds * args.steps * np.mean(step_ms[name]) / 1e3))
            for name, n in converted.items()
            if conditions[name] is not None
        },
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d"),
    }
    print(json.dumps(summary["step_ms"], indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=1) + "\n")


if __name__ == "__main__":
    main()
