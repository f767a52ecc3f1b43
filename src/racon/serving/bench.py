"""The controller's benchmarks (``racon bench sim``, ``racon bench serve``), as functions.

``sim``: character control steps per second of simulation with policy inference (control
observation, controller MLP, PD targets, ``BatchSim.step``: ``mujoco.rollout`` and forward
kinematics) as a ratio to raw ``mujoco.rollout`` stepping of the same model from the same
states with the same PD targets; and of the whole physics-mode serving step (retrieval
policy, batched retrieval and stitching, falls and respawns, frames as well). Measured in
alternating rounds in the same run, so that a background load hits all of them alike.

``serve``: a controller process with N concurrent Drive streams at 30 Hz; per frame, how
late it left the server (its lateness histogram) and how late it reached the client, next
to a bare 30 Hz asyncio timer loop run as its own process at the same time (this VM
stalls by itself); goal-to-frame latency (goal sent until a frame echoes it) and the time
until the character's velocity turns to a new goal's heading.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np

from racon.runtime.cpu_times import cpu_shares, cpu_times
from racon.runtime.ports import free_port

PERIOD_S = 1.0 / 30.0

# A bare 30 Hz loop: how late asyncio.sleep wakes up here, nothing else running in it.
BARE_LOOP = r"""
import asyncio, json, sys, time
async def main(seconds):
    period, late = 1 / 30, []
    due = time.monotonic()
    end = due + seconds
    while due < end:
        due += period
        delay = due - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        late.append(time.monotonic() - due)
    print(json.dumps(late))
asyncio.run(main(float(sys.argv[1])))
"""


def percentiles(values, qs=(50, 90, 99, 99.9)) -> dict:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {}
    out = {f"p{q:g}": round(float(np.percentile(v, q)) * 1e3, 3) for q in qs}
    out["max"] = round(float(v.max()) * 1e3, 3)
    return out  # milliseconds


def machine() -> dict:
    load = os.getloadavg()
    return {
        "cpus": os.cpu_count(),
        "loadavg_1m_at_start": round(load[0], 2),
        "python": sys.version.split()[0],
    }


def machine_speed(characters: int = 64, control_steps: int = 20, threads: int = 2) -> float:
    """Raw MuJoCo control steps per second of a fixed workload: the humanoid dropped from
    its zero pose, no control, ``characters`` at once on ``threads`` threads; the median of
    three runs (about 0.3 s in all).

    This VM's speed moves by a factor of two within the hour with little CPU steal to show
    for it, so a serving run reports the speed measured just before and after it."""
    import mujoco
    from mujoco import rollout

    from racon.sim.batch import STATE_SPEC, SimConfig
    from racon.sim.humanoid import load_model

    model = load_model()
    data = mujoco.MjData(model)
    state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    mujoco.mj_getState(model, data, state, STATE_SPEC)
    states = np.repeat(state[None], characters, axis=0)
    substeps = round(1.0 / (SimConfig().control_hz * model.opt.timestep))
    ctrl = np.zeros((characters, substeps * control_steps, model.nu))
    with rollout.Rollout(nthread=threads) as runner:
        datas = [mujoco.MjData(model) for _ in range(threads)]
        runner.rollout(model, datas, states, ctrl[:, :substeps])  # warm up
        elapsed = []
        for _ in range(3):
            t0 = time.perf_counter()
            runner.rollout(model, datas, states, ctrl)
            elapsed.append(time.perf_counter() - t0)
    return characters * control_steps / float(np.median(elapsed))


# --- simulation throughput ----------------------------------------------------------------


def random_policy(controller, hidden=(512, 256), seed: int = 0):
    """An untrained policy of the training config's sizes (inference costs the same)."""
    import torch

    from racon.database.features import LOCOMOTION_V1
    from racon.rl.checkpoint import Policy
    from racon.rl.networks import GaussianPolicy, RetrievalPolicy

    torch.manual_seed(seed)
    ctrl = GaussianPolicy(controller.control_dim, controller.env.sim.nu, list(hidden), -1.5).eval()
    retr = RetrievalPolicy(controller.retrieval_dim, LOCOMOTION_V1.width, list(hidden), -1.0).eval()
    return Policy(
        ctrl=ctrl, retr=retr, version="bench-untrained", path="", env_settings={}, generation=1
    )


def open_random_sessions(
    ctl,
    databases: tuple[str, ...],
    speeds_mps: tuple[float, float],
    seed: int = 0,
    count: int | None = None,
) -> None:
    """Open ``count`` sessions on ``ctl`` (every slot by default): a random heading, a
    speed drawn from ``speeds_mps``, the databases in turn."""
    from racon.serving.goals import GoalInput

    rng = np.random.default_rng(seed)
    for k in range(ctl.capacity if count is None else count):
        ctl.open(
            GoalInput(
                direction_rad=float(rng.uniform(-np.pi, np.pi)),
                speed_mps=float(rng.uniform(*speeds_mps)),
                database=databases[k % len(databases)],
            )
        )


def bench_sim(
    slots: int = 256,
    rounds: int = 6,
    steps: int = 60,
    threads: int = 2,
    torch_threads: int = 2,
    databases: tuple[str, ...] = ("locomotion", "cartwheel"),
    hidden: tuple[int, ...] = (512, 256),
) -> dict:
    import torch
    from mujoco import rollout

    from racon.database import registry
    from racon.retrieval.retriever import local_retriever
    from racon.serving.controller import Controller, ControllerConfig

    torch.set_num_threads(torch_threads)
    dbs = {n: registry.load(n) for n in databases}
    ctl = Controller(dbs, local_retriever(dbs), ControllerConfig(slots=slots, threads=threads))
    ctl.policy = random_policy(ctl, hidden)
    open_random_sessions(ctl, databases, (0.0, 2.0))
    env, sim = ctl.env, ctl.env.sim
    runner = rollout.Rollout(nthread=threads)
    datas = [__import__("mujoco").MjData(sim.model) for _ in range(threads)]
    out_state = np.empty((slots, sim.substeps, sim.state.shape[1]))
    for _ in range(5):
        ctl.tick()  # warm up (first retrievals, torch kernels)
    full, sim_policy, raw = [], [], []
    cpu_before = cpu_times()
    phases = {"retrievals_per_step": [], "falls_per_step": []}
    for _ in range(rounds):
        # 1. The whole serving step: retrieval policy, batched retrieval and stitching,
        #    controller, physics, forward kinematics, falls and respawns, frames.
        t0 = time.perf_counter()
        for _ in range(steps):
            res = ctl.tick()
            phases["retrievals_per_step"].append(res.retrievals)
            phases["falls_per_step"].append(res.falls)
        full.append(slots * steps / (time.perf_counter() - t0))
        # 2. Simulation with policy inference: observation, controller, PD targets,
        #    BatchSim.step (rollout + kinematics), each step from this round's states.
        state = sim.state.copy()
        t0 = time.perf_counter()
        for _ in range(steps):
            sim.state[:] = state
            actions = ctl.policy.control_actions(env.control_observation())
            sim.step(env.pd_targets(actions))
        sim_policy.append(slots * steps / (time.perf_counter() - t0))
        # 3. Raw MuJoCo: the same states and PD targets rolled out again, nothing else.
        sim.state[:] = state
        sim.update_kinematics()
        ctrl = env.pd_targets(ctl.policy.control_actions(env.control_observation()))[:, None, :]
        t0 = time.perf_counter()
        for _ in range(steps):
            runner.rollout(
                sim.model,
                datas,
                state,
                ctrl,
                nstep=sim.substeps,
                initial_warmstart=sim.warmstart,
                state=out_state,
            )
        raw.append(slots * steps / (time.perf_counter() - t0))
    runner.close()
    ctl.close_all()
    full_m, sp_m, raw_m = (float(np.median(v)) for v in (full, sim_policy, raw))
    return {
        "benchmark": "sim_throughput",
        "characters": slots,
        "substeps_per_control_step": sim.substeps,
        "physics_dt_s": float(sim.model.opt.timestep),
        "mujoco_threads": threads,
        "torch_threads": torch_threads,
        "policy_hidden": list(hidden),
        "databases": list(databases),
        "rounds": rounds,
        "steps_per_round": steps,
        "raw_rollout_control_steps_per_s": round(raw_m),
        "sim_with_policy_control_steps_per_s": round(sp_m),
        "ratio": round(sp_m / raw_m, 3),
        "target_ratio": 0.7,
        "full_serving_step_control_steps_per_s": round(full_m),
        "full_serving_step_ratio": round(full_m / raw_m, 3),
        "per_round": {
            "full_step": [round(v) for v in full],
            "sim_with_policy": [round(v) for v in sim_policy],
            "raw": [round(v) for v in raw],
        },
        "mean_retrievals_per_step": round(float(np.mean(phases["retrievals_per_step"])), 1),
        "falls": int(np.sum(phases["falls_per_step"])),
        "cpu_during_run": cpu_shares(cpu_before, cpu_times()),
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d"),
    }


# --- serving -------------------------------------------------------------------------------


def _histogram_share(metrics_text: str, name: str, le: str) -> tuple[float, float]:
    """(count at or below bucket ``le``, total count) of a Prometheus histogram."""
    below = total = 0.0
    for line in metrics_text.splitlines():
        if line.startswith(f'{name}_bucket{{le="{le}"}}'):
            below = float(line.split()[-1])
        elif line.startswith(f"{name}_count"):
            total = float(line.split()[-1])
    return below, total


def _metric(metrics_text: str, name: str) -> float:
    for line in metrics_text.splitlines():
        if line.startswith(name + " ") or line.startswith(name + "{"):
            return float(line.split()[-1])
    return 0.0


def gc_pause_summary(metrics_text: str) -> dict | None:
    """Per generation: the collections since the server began serving (warm-up included),
    their summed pause, and the bound of the histogram bucket that holds the longest.
    None for a server without the metric (an older checkout's, in serve_ab.py), whose
    collections were not counted rather than zero."""
    from prometheus_client.parser import text_string_to_metric_families

    out = {
        str(g): {"collections": 0, "total_ms": 0.0, "longest_at_most_ms": None} for g in range(3)
    }
    highest: dict[str, float] = {}
    families = [
        f
        for f in text_string_to_metric_families(metrics_text)
        if f.name == "racon_controller_gc_pause_seconds"
    ]
    if not families:
        return None
    for family in families:
        for sample in family.samples:  # buckets come in rising order of their bound
            g = sample.labels.get("generation")
            if g not in out:
                continue
            if sample.name.endswith("_count"):
                out[g]["collections"] = int(sample.value)
            elif sample.name.endswith("_sum"):
                out[g]["total_ms"] = round(sample.value * 1e3, 3)
            elif sample.name.endswith("_bucket") and sample.value > highest.get(g, 0.0):
                # The cumulative count last rises at the longest pause's bucket.
                highest[g] = sample.value
                le = sample.labels["le"]
                out[g]["longest_at_most_ms"] = "inf" if le == "+Inf" else round(float(le) * 1e3, 3)
    return out


async def _drive_clients(
    target: str, streams: int, seconds: float, databases: list[str], goal_every_s: float
) -> dict:
    import grpc

    from racon.api.controller_client import ControllerClient, goal_request

    channels = max(1, streams // 25)
    clients = [ControllerClient(target) for _ in range(channels)]
    for c in clients:
        await c.__aenter__()
    stats = [{"late": [], "ticks": [], "dropped": 0} for _ in range(streams)]
    probe = {"goal_latency": [], "turn_latency": []}
    stop = asyncio.Event()

    async def one(k: int) -> None:
        client = clients[k % channels]
        queue: asyncio.Queue = asyncio.Queue()
        db = databases[k % len(databases)]
        direction = (k * 0.7) % (2 * math.pi)
        await queue.put(
            goal_request(database=db, direction_rad=direction, speed_mps=1.0, goal_id=1)
        )

        async def requests():
            while True:
                item = await queue.get()
                if item is None:
                    return
                yield item

        call = client.drive(requests())
        s = stats[k]
        sent: dict[int, tuple[float, float]] = {}
        next_goal = time.monotonic() + goal_every_s
        goal_id = 1
        turning: tuple[int, float, float] | None = None
        try:
            async for resp in call:
                now_unix = time.time()
                if not resp.HasField("frame"):
                    continue
                f = resp.frame
                s["late"].append(now_unix - f.scheduled_unix_s)
                s["ticks"].append(f.tick)
                s["dropped"] = f.frames_dropped
                if k == 0:  # the probe stream: a new heading every goal_every_s
                    if f.goal.goal_id in sent:
                        t_sent, new_dir = sent.pop(f.goal.goal_id)
                        probe["goal_latency"].append(time.monotonic() - t_sent)
                        turning = (f.goal.goal_id, t_sent, new_dir)
                    if turning is not None:
                        v = f.root_velocity_mps
                        heading_err = abs(
                            math.atan2(
                                math.sin(math.atan2(v[1], v[0]) - turning[2]),
                                math.cos(math.atan2(v[1], v[0]) - turning[2]),
                            )
                        )
                        if math.hypot(v[0], v[1]) > 0.3 and heading_err < math.radians(30):
                            probe["turn_latency"].append(time.monotonic() - turning[1])
                            turning = None
                    if time.monotonic() >= next_goal:
                        goal_id += 1
                        direction = (direction + math.pi / 2) % (2 * math.pi)
                        sent[goal_id] = (time.monotonic(), direction)
                        await queue.put(
                            goal_request(direction_rad=direction, speed_mps=1.0, goal_id=goal_id)
                        )
                        next_goal += goal_every_s
                if stop.is_set():
                    break
        except grpc.aio.AioRpcError as exc:
            s["error"] = f"{exc.code().name}: {exc.details()}"
        finally:
            call.cancel()

    tasks = [asyncio.create_task(one(k)) for k in range(streams)]
    await asyncio.sleep(seconds)
    stop.set()
    await asyncio.wait(tasks, timeout=10)
    for c in clients:
        await c.close()
    return {"streams": stats, "probe": probe}


def bench_serve(
    streams: int = 100,
    seconds: float = 20.0,
    warmup_s: float = 3.0,
    databases: tuple[str, ...] = ("locomotion", "cartwheel", "zombie"),
    checkpoint: str | None = None,
    goal_every_s: float = 1.0,
    step_lead: bool = True,
    sim_process: bool | None = None,
    gc_freeze: bool | None = None,
) -> dict:
    from racon.serving.settings import ControllerSettings

    defaults = ControllerSettings.model_fields  # None: the server's own default
    sim_process = defaults["sim_process"].default if sim_process is None else sim_process
    gc_freeze = defaults["gc_freeze"].default if gc_freeze is None else gc_freeze
    port, metrics_port = free_port(), free_port()
    env = {
        **os.environ,
        "RACON_CONTROLLER_PORT": str(port),
        "RACON_CONTROLLER_METRICS_PORT": str(metrics_port),
        "RACON_CONTROLLER_SLOTS": str(streams),
        "RACON_CONTROLLER_DATABASES": ",".join(databases),
        "RACON_CONTROLLER_LOG_LEVEL": "WARNING",
        "RACON_CONTROLLER_STEP_LEAD": str(step_lead).lower(),
        "RACON_CONTROLLER_SIM_PROCESS": str(sim_process).lower(),
        "RACON_CONTROLLER_GC_FREEZE": str(gc_freeze).lower(),
    }
    if checkpoint:
        env["RACON_CONTROLLER_CHECKPOINT"] = str(checkpoint)
    server = subprocess.Popen(
        [sys.executable, "-c", "from racon.cli import app; app()", "controller", "serve"], env=env
    )
    target = f"127.0.0.1:{port}"
    try:
        from racon.api.controller_client import wait_healthy

        if not asyncio.run(wait_healthy(target, timeout_s=120)):
            raise RuntimeError("the controller did not become healthy")
        bare = subprocess.Popen(
            [sys.executable, "-c", BARE_LOOP, str(seconds + warmup_s)],
            stdout=subprocess.PIPE,
            text=True,
        )
        speed_before = machine_speed()
        cpu_before = cpu_times()
        result = asyncio.run(
            _drive_clients(target, streams, seconds + warmup_s, list(databases), goal_every_s)
        )
        cpu = cpu_shares(cpu_before, cpu_times())
        speed_after = machine_speed()
        bare_late = json.loads(bare.communicate(timeout=60)[0])
        metrics_text = (
            urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=5)
            .read()
            .decode()
        )
    finally:
        server.terminate()
        server.wait(timeout=30)
    warm_frames = round(warmup_s * 30)
    late, expected, received, dropped, errors = [], 0, 0, 0, []
    for s in result["streams"]:
        ticks = s["ticks"][warm_frames:]
        lat = s["late"][warm_frames:]
        late += lat
        received += len(ticks)
        if ticks:
            expected += ticks[-1] - ticks[0] + 1
        dropped += s["dropped"]
        if "error" in s:
            errors.append(s["error"])
    late = np.asarray(late)
    on_time = int((late <= PERIOD_S).sum())
    bare_late = np.asarray(bare_late[warm_frames:])
    le = f"{PERIOD_S}"
    srv_below, srv_total = _histogram_share(
        metrics_text, "racon_controller_frame_lateness_seconds", _bucket_label(le)
    )
    step_below, step_total = _histogram_share(
        metrics_text, "racon_controller_step_seconds", _bucket_label(le)
    )
    probe = result["probe"]
    return {
        "benchmark": "serve",
        "streams": streams,
        "seconds_measured": seconds,
        "warmup_s": warmup_s,
        "mode": "physics" if checkpoint else "kinematic",
        "step_lead": step_lead,
        "sim_process": sim_process,
        "gc_freeze": gc_freeze,
        "databases": list(databases),
        "client": {
            "frames_received": received,
            "frames_due": expected,
            "share_received_within_one_period_of_schedule": round(on_time / max(expected, 1), 4),
            "share_of_received_within_one_period": round(on_time / max(received, 1), 4),
            "lateness_ms": percentiles(late),
            "frames_dropped_for_slow_reading": dropped,
            "stream_errors": errors[:5],
        },
        "server": {
            "share_sent_within_one_period_of_schedule": round(srv_below / max(srv_total, 1), 4),
            "frames_sent": int(srv_total),
            "steps_within_one_period": round(step_below / max(step_total, 1), 4),
            "mean_step_ms": round(
                1e3
                * _metric(metrics_text, "racon_controller_step_seconds_sum")
                / max(_metric(metrics_text, "racon_controller_step_seconds_count"), 1),
                3,
            ),
            "ticks_skipped": int(_metric(metrics_text, "racon_controller_ticks_skipped_total")),
            "retrievals": int(_metric(metrics_text, "racon_controller_retrievals_total")),
            "gc_pauses": gc_pause_summary(metrics_text),
        },
        "bare_30hz_loop": {
            "share_within_one_period": round(float((bare_late <= PERIOD_S).mean()), 4),
            "oversleep_ms": percentiles(bare_late),
        },
        "goal_to_frame_latency_ms": percentiles(probe["goal_latency"], (50, 90, 99)),
        "goal_changes": len(probe["goal_latency"]),
        "turn_90deg_to_velocity_within_30deg_ms": percentiles(probe["turn_latency"], (50, 90)),
        "cpu_during_run": cpu,
        "raw_mujoco_control_steps_per_s_before_after": [round(speed_before), round(speed_after)],
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d"),
    }


def _bucket_label(le: str) -> str:
    """The label prometheus-client writes for a bucket bound (repr of the float)."""
    return repr(float(le))


def write(result: dict, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1) + "\n")
    return path
