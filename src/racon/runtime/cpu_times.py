"""The machine's CPU time by kind (Linux ``/proc/stat``), to tell a benchmark run slowed by
the machine from one slowed by the code.

This VM's speed moves by a factor of two to three within minutes (docs/controller.md,
*Measured here*), while a bare 30 Hz timer loop keeps waking on time: sleeping threads do
not notice that the hypervisor gives the cores to other machines. ``steal`` counts that
time, and ``idle`` what the run left unused.
"""

from __future__ import annotations

from pathlib import Path

FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
PROC_STAT = Path("/proc/stat")


def cpu_times(path: Path = PROC_STAT) -> dict[str, int] | None:
    """All CPUs' time by kind since boot, in clock ticks; None where there is no such file."""
    try:
        first = path.read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if not first or first[0] != "cpu" or len(first) < 1 + len(FIELDS):
        return None
    return dict(zip(FIELDS, map(int, first[1 : 1 + len(FIELDS)]), strict=True))


def cpu_shares(before: dict[str, int] | None, after: dict[str, int] | None) -> dict | None:
    """Each kind's share of the CPU time between two ``cpu_times`` readings (they sum to
    1), or None when either reading is missing or no time passed."""
    if before is None or after is None:
        return None
    spent = {k: after[k] - before[k] for k in FIELDS}
    total = sum(spent.values())
    if total <= 0:
        return None
    return {k: round(v / total, 4) for k, v in spent.items()}
