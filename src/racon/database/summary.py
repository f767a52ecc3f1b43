"""Summaries of a database for people (`racon db inspect`) and machines (`--json`)."""

from __future__ import annotations

import numpy as np

from racon.database.clipdb import ClipDatabase

SPEED_BINS = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 8.0)
TURN_BINS_DEG = (-360.0, -90.0, -45.0, -15.0, -5.0, 5.0, 15.0, 45.0, 90.0, 360.0)


def clip_speeds(db: ClipDatabase) -> np.ndarray:
    return np.linalg.norm(db.keys[:, db.layout.slices()["clip_avg_vel"]], axis=1)


def clip_turns_deg(db: ClipDatabase) -> np.ndarray:
    """Heading change over each clip, degrees (positive = to the left)."""
    return np.degrees(db.keys[:, db.layout.slices()["heading_change"]][:, 0])


def _histogram(values: np.ndarray, bins: tuple[float, ...]) -> list[dict]:
    counts, edges = np.histogram(np.clip(values, bins[0], bins[-1]), bins=bins)
    return [
        {"from": float(a), "to": float(b), "clips": int(c)}
        for a, b, c in zip(edges[:-1], edges[1:], counts, strict=True)
    ]


def summarize(db: ClipDatabase) -> dict:
    speeds = clip_speeds(db)
    turns = clip_turns_deg(db)
    m = db.manifest
    return {
        "name": db.name,
        "description": m.get("description", ""),
        "format_version": m["format_version"],
        "created": m.get("created"),
        "clips": db.num_clips,
        "motions": int(m["num_motions"]),
        "frames": int(m["num_frames"]),
        "duration_s": float(m["duration_s"]),
        "clip_frames": db.clip_frames,
        "stride": int(m["stride"]),
        "fps": db.fps,
        "feature_layout": db.layout.name,
        "feature_width": db.layout.width,
        "speed_mps": {
            "min": float(speeds.min()),
            "median": float(np.median(speeds)),
            "max": float(speeds.max()),
            "histogram": _histogram(speeds, SPEED_BINS),
        },
        "turn_deg_per_clip": {
            "min": float(turns.min()),
            "max": float(turns.max()),
            "left_clips": int((turns > 15).sum()),
            "right_clips": int((turns < -15).sum()),
            "histogram": _histogram(turns, TURN_BINS_DEG),
        },
        "licences": sorted(m.get("licences", {})),
        "derived_by_project": m.get("derived_by_project", []),
        "sources": len(m.get("sources", [])),
    }
