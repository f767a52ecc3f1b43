"""Conversion between numpy/library values and the racon.v1 messages (at the edge only)."""

from __future__ import annotations

import numpy as np
from google.protobuf import json_format

from racon.api.v1 import retriever_pb2 as pb
from racon.database.features import LOCOMOTION_V1
from racon.retrieval.retriever import (
    BadQuery,
    DatabaseEntry,
    DatabaseEvent,
    LayoutMismatch,
    Retrieval,
)

EVENT_KINDS = {
    "existing": pb.DATABASE_EVENT_KIND_EXISTING,
    "registered": pb.DATABASE_EVENT_KIND_REGISTERED,
    "removed": pb.DATABASE_EVENT_KIND_REMOVED,
}
EVENT_NAMES = {v: k for k, v in EVENT_KINDS.items()}


def floats(values) -> np.ndarray:
    """A repeated float field as a float32 array."""
    return np.fromiter(values, dtype=np.float32, count=len(values))


def layout_name(name: str) -> str:
    return name or LOCOMOTION_V1.name


# --- requests -------------------------------------------------------------------------------


def retrieve_request(
    database: str,
    query: np.ndarray,
    weights: np.ndarray | None,
    k: int,
    layout: str,
    include_frames: bool = False,
) -> pb.RetrieveRequest:
    return pb.RetrieveRequest(
        database=database,
        feature_layout=layout,
        query=np.asarray(query, dtype=np.float32).ravel().tolist(),
        weights=[] if weights is None else np.asarray(weights, np.float32).ravel().tolist(),
        k=k,
        include_frames=include_frames,
    )


def batch_request(
    database: str, queries: np.ndarray, weights: np.ndarray | None, k: int, layout: str
) -> pb.RetrieveBatchRequest:
    queries = np.asarray(queries, dtype=np.float32)
    if queries.ndim == 1:
        queries = queries[None, :]
    return pb.RetrieveBatchRequest(
        database=database,
        feature_layout=layout,
        num_queries=queries.shape[0],
        queries=queries.ravel().tolist(),
        weights=[] if weights is None else np.asarray(weights, np.float32).ravel().tolist(),
        k=k,
    )


def batch_arrays(
    request: pb.RetrieveBatchRequest, width: int
) -> tuple[np.ndarray, np.ndarray | None]:
    """Queries (N, D) and weights from a batch request; D is taken from the data so that a
    wrong width is reported as such by the retriever."""
    flat = floats(request.queries)
    n = request.num_queries
    if n == 0:
        if flat.size % width:
            raise LayoutMismatch(
                f"{flat.size} query values are not a whole number of rows of width {width}; "
                "give num_queries"
            )
        n = flat.size // width
    if n == 0 or flat.size % n:
        raise BadQuery(f"{flat.size} query values cannot be {n} rows")
    queries = flat.reshape(n, flat.size // n)
    weights = None
    if len(request.weights):
        w = floats(request.weights)
        weights = w.reshape(queries.shape) if w.size == queries.size else w
    return queries, weights


# --- responses ------------------------------------------------------------------------------


def retrieve_response(result: Retrieval, clips: list[pb.ClipFrames] | None = None):
    return pb.RetrieveResponse(
        database=result.database,
        database_version=result.version,
        clip_ids=result.ids[0].tolist(),
        squared_distances=result.distances[0].tolist(),
        clips=clips or [],
    )


def batch_response(result: Retrieval) -> pb.RetrieveBatchResponse:
    n, k = result.ids.shape
    return pb.RetrieveBatchResponse(
        database=result.database,
        database_version=result.version,
        num_queries=n,
        k=k,
        clip_ids=result.ids.ravel().tolist(),
        squared_distances=result.distances.ravel().tolist(),
    )


def retrieval_from_response(resp: pb.RetrieveResponse) -> Retrieval:
    return Retrieval(
        ids=np.array(resp.clip_ids, dtype=np.int64)[None, :],
        distances=floats(resp.squared_distances)[None, :],
        database=resp.database,
        version=int(resp.database_version),
    )


def retrieval_from_batch(resp: pb.RetrieveBatchResponse) -> Retrieval:
    shape = (resp.num_queries, resp.k)
    return Retrieval(
        ids=np.array(resp.clip_ids, dtype=np.int64).reshape(shape),
        distances=floats(resp.squared_distances).reshape(shape),
        database=resp.database,
        version=int(resp.database_version),
    )


def clip_frames(entry: DatabaseEntry, ids: np.ndarray) -> list[pb.ClipFrames]:
    db = entry.db
    frames = db.clip_frame_indices(np.asarray(ids, dtype=np.int64))
    return [
        pb.ClipFrames(
            clip_id=int(i),
            num_frames=db.clip_frames,
            fps=db.fps,
            qpos=db.qpos[f].ravel().tolist(),
            qvel=db.qvel[f].ravel().tolist(),
        )
        for i, f in zip(ids, frames, strict=True)
    ]


def frames_from_proto(clips) -> tuple[np.ndarray, np.ndarray]:
    """qpos (N, F, 35) and qvel (N, F, 34) of ClipFrames messages."""
    qpos = np.stack([floats(c.qpos).reshape(c.num_frames, 35) for c in clips])
    qvel = np.stack([floats(c.qvel).reshape(c.num_frames, 34) for c in clips])
    return qpos, qvel


def database_info(info: dict) -> pb.DatabaseInfo:
    """From ``DatabaseEntry.info()``."""
    s = info["summary"]
    msg = pb.DatabaseInfo(
        name=info["name"],
        version=info["version"],
        num_clips=info["clips"],
        feature_layout=info["layout"],
        feature_width=info["feature_width"],
        clip_frames=s["clip_frames"],
        fps=s["fps"],
        duration_s=s["duration_s"],
        registered_unix_s=info["registered_at"],
        index_build_s=info["index_build_s"],
        licences=s["licences"],
    )
    msg.summary.update(s)
    return msg


def info_from_proto(msg: pb.DatabaseInfo) -> dict:
    """The same dict as ``DatabaseEntry.info()`` (summary numbers come back as floats where
    JSON cannot tell; ints are restored for the top-level counts)."""
    summary = json_format.MessageToDict(msg.summary)
    for key in ("clips", "motions", "frames", "clip_frames", "stride", "format_version"):
        if key in summary:
            summary[key] = int(summary[key])
    return {
        "name": msg.name,
        "version": int(msg.version),
        "clips": int(msg.num_clips),
        "layout": msg.feature_layout,
        "feature_width": int(msg.feature_width),
        "registered_at": msg.registered_unix_s,
        "index_build_s": msg.index_build_s,
        "summary": summary,
    }


def database_event(event: DatabaseEvent) -> pb.DatabaseEvent:
    msg = pb.DatabaseEvent(kind=EVENT_KINDS[event.kind], name=event.name, version=event.version)
    if event.info is not None:
        msg.database.CopyFrom(database_info(event.info))
    return msg
