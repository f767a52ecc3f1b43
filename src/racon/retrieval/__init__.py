"""Task-oriented motion retrieval (the paper's section 2.1): kNN indexes over clip keys,
queries from the character state and the goal, stitching, and the Retriever interface.

Pure library: no network code here (the gRPC client is ``racon.api.client``)."""

from racon.retrieval.index import ExactIndex, HnswIndex, HnswSettings, KnnIndex, build_index
from racon.retrieval.query import normalize, raw_query, weighted
from racon.retrieval.retriever import (
    BadQuery,
    DatabaseEntry,
    DatabaseEvent,
    LayoutMismatch,
    LocalRetriever,
    Retrieval,
    RetrievalError,
    Retriever,
    UnknownDatabase,
    clip_values,
)
from racon.retrieval.stitch import (
    Alignment,
    alignment,
    apply_qpos,
    apply_qvel,
    step,
    stitch,
    stitch_qvel,
)

__all__ = [
    "Alignment",
    "BadQuery",
    "DatabaseEntry",
    "DatabaseEvent",
    "ExactIndex",
    "HnswIndex",
    "HnswSettings",
    "KnnIndex",
    "LayoutMismatch",
    "LocalRetriever",
    "Retrieval",
    "RetrievalError",
    "Retriever",
    "UnknownDatabase",
    "alignment",
    "apply_qpos",
    "apply_qvel",
    "build_index",
    "clip_values",
    "normalize",
    "raw_query",
    "step",
    "stitch",
    "stitch_qvel",
    "weighted",
]
